//! .npy / .npz writing and reading.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;

use mdd_common::npy::{
    from_npy_bytes, parse_header, read_npz_from, to_npy_bytes, write_npz_to, NpyArray, NpyData,
    NpyError,
};

#[test]
fn npy_header_is_numpy_format() {
    let a = NpyArray::new(
        "a",
        vec![2, 3],
        NpyData::F32(vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.5]),
    )
    .expect("array");
    let bytes = to_npy_bytes(&a);
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + header_len) % 64, 0);
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).expect("ascii");
    assert!(header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
    assert!(header.ends_with('\n'));
    assert_eq!(bytes.len(), 10 + header_len + 24);
    assert_eq!(&bytes[bytes.len() - 4..], &5.5f32.to_le_bytes());
    assert_eq!(from_npy_bytes(&bytes, "a").expect("read"), a);
}

#[test]
fn one_dimensional_and_u8_arrays() {
    let a = NpyArray::new("m", vec![4], NpyData::U8(vec![0, 1, 2, 255])).expect("array");
    let bytes = to_npy_bytes(&a);
    let h = parse_header(&bytes, "m").expect("header");
    assert_eq!(h.descr, "|u1");
    assert_eq!(h.shape, vec![4]);
    let text = String::from_utf8_lossy(&bytes[10..h.data_offset]).to_string();
    assert!(text.contains("'shape': (4,)"), "{text}");
    assert_eq!(from_npy_bytes(&bytes, "m").expect("read"), a);
}

#[test]
fn unsupported_and_bad_input_are_errors() {
    let mut bytes =
        to_npy_bytes(&NpyArray::new("a", vec![1], NpyData::F32(vec![1.0])).expect("array"));
    let pos = bytes.windows(3).position(|w| w == b"<f4").expect("descr");
    bytes[pos + 2] = b'8';
    assert!(matches!(
        from_npy_bytes(&bytes, "x.npy"),
        Err(NpyError::UnsupportedDtype { .. })
    ));
    assert!(matches!(
        from_npy_bytes(b"hello", "x.npy"),
        Err(NpyError::Format { .. })
    ));
    assert!(NpyArray::new("a", vec![2, 2], NpyData::F32(vec![1.0])).is_err());
}

#[test]
fn npz_round_trip_is_deterministic() {
    let mut arrays = BTreeMap::new();
    arrays.insert(
        "data".to_string(),
        NpyArray::new(
            "data",
            vec![2, 2, 3],
            NpyData::F32((0..12).map(|i| i as f32 * 0.5).collect()),
        )
        .expect("array"),
    );
    arrays.insert(
        "ids".to_string(),
        NpyArray::new("ids", vec![3], NpyData::U8(vec![7, 8, 9])).expect("array"),
    );
    let write = || {
        write_npz_to(Cursor::new(Vec::new()), &arrays, Path::new("mem.npz"))
            .expect("write")
            .into_inner()
    };
    let a = write();
    let b = write();
    assert_eq!(a, b);
    assert_eq!(&a[..4], b"PK\x03\x04");
    let back = read_npz_from(Cursor::new(a), Path::new("mem.npz")).expect("read");
    assert_eq!(back, arrays);
}
