//! The dashboard's sample rows as the store keeps them, so that the gallery survives a restart: one record per
//! (job, step) holding the row's pictures as PNG bytes. A record is binary (a JSON header, then the PNGs one
//! after another) rather than JSON, which would triple the pictures' size.

use crate::store::sled_store::SledStore;
use crate::store::StoreError;
use bytes::Bytes;
use serde::{Deserialize, Serialize};

/// The sled tree of sample rows.
const TREE: &str = "sample_rows";
/// The first bytes of every record, with the layout's version.
const MAGIC: &[u8; 8] = b"mdd-row1";

/// One picture of a stored row.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredImage {
    /// `input`, `sup_depth`, … (the dashboard's image kinds).
    pub kind: String,
    pub width: u32,
    pub height: u32,
    pub png: Bytes,
}

/// A stored sample row.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredRow {
    pub job_id: String,
    pub step: u64,
    pub generation: u64,
    pub sample_id: String,
    pub at_ms: i64,
    pub input_step: Option<u64>,
    pub images: Vec<StoredImage>,
}

/// Where a stored row is and what it costs, for the byte budget.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredRowInfo {
    pub job_id: String,
    pub step: u64,
    /// The record's size.
    pub bytes: u64,
    pub at_ms: i64,
}

#[derive(Serialize, Deserialize)]
struct Header {
    job_id: String,
    step: u64,
    generation: u64,
    sample_id: String,
    at_ms: i64,
    input_step: Option<u64>,
    images: Vec<ImageHeader>,
}

#[derive(Serialize, Deserialize)]
struct ImageHeader {
    kind: String,
    width: u32,
    height: u32,
    bytes: u64,
}

/// Sample rows by (job, step): a row of a step replaces the one stored for it (a resumed run's).
pub trait SampleRowStore {
    /// Store a row (not flushed at once: the periodic flush and shutdown carry it); returns its size in bytes.
    fn put_sample_row(&self, row: &StoredRow) -> Result<u64, StoreError>;
    /// A job's rows in step order.
    fn sample_rows(&self, job_id: &str) -> Result<Vec<StoredRow>, StoreError>;
    /// Every stored row's place and size, without its pictures' bytes copied out.
    fn sample_row_infos(&self) -> Result<Vec<StoredRowInfo>, StoreError>;
    fn delete_sample_row(&self, job_id: &str, step: u64) -> Result<(), StoreError>;
    /// Delete every row of a job (when the job goes); returns how many there were.
    fn delete_sample_rows(&self, job_id: &str) -> Result<usize, StoreError>;
}

fn key(job_id: &str, step: u64) -> String {
    format!("{job_id}/{step:020}")
}

fn corrupt(key: &[u8], detail: &str) -> StoreError {
    StoreError::Schema(format!(
        "sample row {} is corrupt ({detail}); the data directory may have been edited by hand",
        String::from_utf8_lossy(key)
    ))
}

fn backend(op: &'static str) -> impl FnOnce(sled::Error) -> StoreError {
    move |source| StoreError::Backend {
        op: op.to_string(),
        source,
    }
}

/// The record of `row`.
pub fn encode(row: &StoredRow) -> Vec<u8> {
    let header = Header {
        job_id: row.job_id.clone(),
        step: row.step,
        generation: row.generation,
        sample_id: row.sample_id.clone(),
        at_ms: row.at_ms,
        input_step: row.input_step,
        images: row
            .images
            .iter()
            .map(|i| ImageHeader {
                kind: i.kind.clone(),
                width: i.width,
                height: i.height,
                bytes: i.png.len() as u64,
            })
            .collect(),
    };
    let json = serde_json::to_vec(&header).expect("a row header always serialises");
    let pictures: usize = row.images.iter().map(|i| i.png.len()).sum();
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + json.len() + pictures);
    out.extend_from_slice(MAGIC);
    let len = u32::try_from(json.len()).expect("a row header is far below 4 GiB");
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(&json);
    for i in &row.images {
        out.extend_from_slice(&i.png);
    }
    out
}

/// The header of a record and where its pictures start.
fn decode_header(key: &[u8], value: &[u8]) -> Result<(Header, usize), StoreError> {
    let rest = value
        .strip_prefix(MAGIC.as_slice())
        .ok_or_else(|| corrupt(key, "not a sample row record"))?;
    let len_bytes: [u8; 4] = rest
        .get(..4)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(|| corrupt(key, "cut short"))?;
    let len = u32::from_be_bytes(len_bytes) as usize;
    let start = MAGIC.len() + 4;
    let end = start
        .checked_add(len)
        .filter(|&e| e <= value.len())
        .ok_or_else(|| corrupt(key, "its header runs past its end"))?;
    let header: Header =
        serde_json::from_slice(&value[start..end]).map_err(|source| StoreError::Corrupt {
            key: String::from_utf8_lossy(key).into_owned(),
            source,
        })?;
    let pictures = header
        .images
        .iter()
        .try_fold(0u64, |sum, i| sum.checked_add(i.bytes));
    if pictures != Some((value.len() - end) as u64) {
        return Err(corrupt(key, "its pictures do not fill it"));
    }
    Ok((header, end))
}

/// The row a record holds; the pictures share the record's buffer.
pub fn decode(key: &[u8], value: Bytes) -> Result<StoredRow, StoreError> {
    let (header, mut at) = decode_header(key, &value)?;
    let mut images = Vec::with_capacity(header.images.len());
    for i in header.images {
        // decode_header checked that the sizes add up to the record's length.
        let end = at + i.bytes as usize;
        images.push(StoredImage {
            kind: i.kind,
            width: i.width,
            height: i.height,
            png: value.slice(at..end),
        });
        at = end;
    }
    Ok(StoredRow {
        job_id: header.job_id,
        step: header.step,
        generation: header.generation,
        sample_id: header.sample_id,
        at_ms: header.at_ms,
        input_step: header.input_step,
        images,
    })
}

impl SampleRowStore for SledStore {
    fn put_sample_row(&self, row: &StoredRow) -> Result<u64, StoreError> {
        let bytes = encode(row);
        let size = bytes.len() as u64;
        self.tree(TREE)?
            .insert(key(&row.job_id, row.step), bytes)
            .map_err(backend("write sample row"))?;
        Ok(size)
    }

    fn sample_rows(&self, job_id: &str) -> Result<Vec<StoredRow>, StoreError> {
        self.tree(TREE)?
            .scan_prefix(format!("{job_id}/"))
            .map(|kv| {
                let (k, v) = kv.map_err(backend("scan sample rows"))?;
                decode(&k, Bytes::copy_from_slice(&v))
            })
            .collect()
    }

    fn sample_row_infos(&self) -> Result<Vec<StoredRowInfo>, StoreError> {
        self.tree(TREE)?
            .iter()
            .map(|kv| {
                let (k, v) = kv.map_err(backend("scan sample rows"))?;
                let (h, _) = decode_header(&k, &v)?;
                Ok(StoredRowInfo {
                    job_id: h.job_id,
                    step: h.step,
                    bytes: v.len() as u64,
                    at_ms: h.at_ms,
                })
            })
            .collect()
    }

    fn delete_sample_row(&self, job_id: &str, step: u64) -> Result<(), StoreError> {
        self.tree(TREE)?
            .remove(key(job_id, step))
            .map_err(backend("delete sample row"))?;
        Ok(())
    }

    fn delete_sample_rows(&self, job_id: &str) -> Result<usize, StoreError> {
        let tree = self.tree(TREE)?;
        let keys: Vec<sled::IVec> = tree
            .scan_prefix(format!("{job_id}/"))
            .keys()
            .collect::<Result<_, _>>()
            .map_err(backend("scan sample rows"))?;
        for k in &keys {
            tree.remove(k).map_err(backend("delete sample row"))?;
        }
        Ok(keys.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(job_id: &str, step: u64, fill: u8) -> StoredRow {
        StoredRow {
            job_id: job_id.into(),
            step,
            generation: 2,
            sample_id: "2011_09_26_drive_0001/0000000005".into(),
            at_ms: 1_700_000_000_000 + step as i64,
            input_step: Some(step.saturating_sub(1)),
            images: vec![
                StoredImage {
                    kind: "input".into(),
                    width: 48,
                    height: 32,
                    png: Bytes::from(vec![fill; 7]),
                },
                StoredImage {
                    kind: "sup_depth".into(),
                    width: 96,
                    height: 64,
                    png: Bytes::from(vec![fill.wrapping_add(1); 11]),
                },
            ],
        }
    }

    #[test]
    fn rows_survive_a_reopen_in_step_order_and_go_with_their_job() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = SledStore::open(dir.path()).unwrap();
            assert_eq!(s.put_sample_row(&row("job-1", 12, 1)).unwrap(), {
                encode(&row("job-1", 12, 1)).len() as u64
            });
            s.put_sample_row(&row("job-1", 3, 2)).unwrap();
            s.put_sample_row(&row("job-10", 1, 3)).unwrap();
            // A resumed run's row of a stored step replaces it.
            s.put_sample_row(&row("job-1", 3, 4)).unwrap();
            crate::store::Store::flush(&s).unwrap();
        }
        let s = SledStore::open(dir.path()).unwrap();
        let rows = s.sample_rows("job-1").unwrap();
        assert_eq!(rows, vec![row("job-1", 3, 4), row("job-1", 12, 1)]);
        let mut infos = s.sample_row_infos().unwrap();
        infos.sort_by(|a, b| (&a.job_id, a.step).cmp(&(&b.job_id, b.step)));
        let size = encode(&row("job-1", 3, 4)).len() as u64;
        assert_eq!(
            infos[0],
            StoredRowInfo {
                job_id: "job-1".into(),
                step: 3,
                bytes: size,
                at_ms: 1_700_000_000_003
            }
        );
        assert_eq!(infos.len(), 3);
        s.delete_sample_row("job-1", 12).unwrap();
        assert_eq!(s.sample_rows("job-1").unwrap().len(), 1);
        // job-1's rows only, not job-10's.
        assert_eq!(s.delete_sample_rows("job-1").unwrap(), 1);
        assert!(s.sample_rows("job-1").unwrap().is_empty());
        assert_eq!(s.sample_rows("job-10").unwrap().len(), 1);
    }

    #[test]
    fn a_record_is_its_header_then_its_pictures() {
        let r = row("job-1", 5, 9);
        let bytes = encode(&r);
        assert_eq!(&bytes[..8], b"mdd-row1");
        let len = u32::from_be_bytes(bytes[8..12].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[12..12 + len]).unwrap();
        assert_eq!(header["images"][1]["bytes"], 11);
        assert_eq!(header["input_step"], 4);
        // The pictures follow the header, in order: 7 bytes of 9, then 11 of 10.
        assert_eq!(&bytes[12 + len..], [vec![9u8; 7], vec![10u8; 11]].concat());
        assert_eq!(decode(b"k", Bytes::from(bytes)).unwrap(), r);
    }

    #[test]
    fn corrupt_records_are_refused_naming_their_key() {
        let good = encode(&row("job-1", 5, 9));
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"not a row".to_vec(), "not a sample row record"),
            (good[..10].to_vec(), "cut short"),
            // A header length past the end.
            (
                [&good[..8], &u32::MAX.to_be_bytes()[..], &good[12..]].concat(),
                "runs past its end",
            ),
            // One picture byte missing, one too many.
            (good[..good.len() - 1].to_vec(), "do not fill it"),
            ([&good[..], &[0u8][..]].concat(), "do not fill it"),
        ];
        for (bytes, want) in cases {
            let err = decode(b"job-1/5", Bytes::from(bytes))
                .unwrap_err()
                .to_string();
            assert!(err.contains(want) && err.contains("job-1/5"), "{err}");
        }
        // Sizes that overflow when added up.
        let mut r = row("job-1", 5, 9);
        r.images.truncate(1);
        let mut bytes = encode(&r);
        let len = u32::from_be_bytes(bytes[8..12].try_into().unwrap()) as usize;
        let mut header: serde_json::Value = serde_json::from_slice(&bytes[12..12 + len]).unwrap();
        header["images"] = serde_json::json!([
            {"kind": "input", "width": 1, "height": 1, "bytes": u64::MAX},
            {"kind": "input", "width": 1, "height": 1, "bytes": 8},
        ]);
        let json = serde_json::to_vec(&header).unwrap();
        bytes = [
            &MAGIC[..],
            &(json.len() as u32).to_be_bytes()[..],
            &json[..],
            &[0u8; 7][..],
        ]
        .concat();
        let err = decode(b"k", Bytes::from(bytes)).unwrap_err().to_string();
        assert!(err.contains("do not fill it"), "{err}");
    }
}
