//! `worker eval --pred PRED.npy --gt gt_depths.npz` (Monodepth2's evaluate_depth.py on saved files),
//! checked against metrics worked out in this file from the protocol's rules.

use std::io::Write;
use std::path::{Path, PathBuf};

use mdd_common::data::DepthMap;
use mdd_common::evaluate_saved::{evaluate_saved_files, load_gt_depths, SavedEvalError};
use mdd_common::metrics::{DepthMetrics, EvalOptions, EvalSplit};
use mdd_common::npy::{to_npy_bytes, write_npy, NpyArray, NpyData, NpyError};

// The ground truth is given both as one float32 N×H×W array and as the numpy object array of
// differently sized maps (its pickle written opcode by opcode in numpy 1's protocol-3 and numpy 2's
// protocol-4 forms), and also as read from files real numpy 1.26 and 2.4 wrote
// (`tests/fixtures/make_gt_fixture.py`). Constant predicted disparities make the resized prediction
// constant, so each image's valid pixels, scale and metrics follow from the ground truth alone.

// ---------------------------------------------------------------------------------------------------------
// The ground truth of make_gt_fixture.py, rebuilt from its formulas.

fn map_a() -> DepthMap {
    let (h, w) = (10, 30);
    let mut data = vec![50.0f32; h * w];
    for y in 4..9 {
        for x in 1..28 {
            data[y * w + x] = (4 + (3 * x + 5 * y) % 7) as f32;
        }
    }
    data[5 * w + 10] = 0.0;
    data[6 * w + 12] = 85.0;
    data[7 * w + 14] = 0.0005;
    DepthMap { h, w, data }
}

fn map_b() -> DepthMap {
    let (h, w) = (8, 20);
    let mut data = vec![30.0f32; h * w];
    for y in 3..7 {
        for x in 0..19 {
            data[y * w + x] = 2.0 + 1.5 * ((x + 2 * y) % 5) as f32;
        }
    }
    data[4 * w + 5] = 0.0;
    DepthMap { h, w, data }
}

fn scaled(m: &DepthMap, s: f32) -> DepthMap {
    DepthMap {
        h: m.h,
        w: m.w,
        data: m.data.iter().map(|v| v * s).collect(),
    }
}

// ---------------------------------------------------------------------------------------------------------
// Expected values, from the protocol's rules.

/// The Garg crop (rows, columns), worked out by hand: int(0.40810811·10) = 4, int(0.99189189·10) = 9,
/// int(0.03594771·30) = 1, int(0.96405229·30) = 28; for 8×20: 3, 7, 0, 19.
fn garg(h: usize, w: usize) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    match (h, w) {
        (10, 30) => (4..9, 1..28),
        (8, 20) => (3..7, 0..19),
        other => panic!("no hand-worked crop for {other:?}"),
    }
}

fn valid_gt(m: &DepthMap, split: EvalSplit) -> Vec<f64> {
    let (rows, cols) = garg(m.h, m.w);
    let mut out = Vec::new();
    for y in 0..m.h {
        for x in 0..m.w {
            let g = f64::from(m.data[y * m.w + x]);
            let keep = match split {
                // numpy compares the float32 map with the Python floats 1e-3 and 80 in float32: the 0.001 m
                // pixel of 2·A (2 × 0.0005) equals float32(1e-3) and is not valid.
                EvalSplit::Eigen => {
                    rows.contains(&y)
                        && cols.contains(&x)
                        && (g as f32) > 1e-3f32
                        && (g as f32) < 80.0f32
                }
                _ => g > 0.0,
            };
            if keep {
                out.push(g);
            }
        }
    }
    out
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// The seven metrics of one image whose prediction is `p` at every valid pixel.
fn metrics_const(gt: &[f64], p: f64) -> [f64; 7] {
    let n = gt.len() as f64;
    let mean = |f: &dyn Fn(f64) -> f64| gt.iter().map(|&g| f(g)).sum::<f64>() / n;
    let thresh = |g: f64| (g / p).max(p / g);
    [
        mean(&|g| (g - p).abs() / g),
        mean(&|g| (g - p).powi(2) / g),
        mean(&|g| (g - p).powi(2)).sqrt(),
        mean(&|g| (g.ln() - p.ln()).powi(2)).sqrt(),
        mean(&|g| f64::from(u8::from(thresh(g) < 1.25))),
        mean(&|g| f64::from(u8::from(thresh(g) < 1.25f64.powi(2)))),
        mean(&|g| f64::from(u8::from(thresh(g) < 1.25f64.powi(3)))),
    ]
}

/// Mean over images; `depths[i]` is image i's constant predicted depth (1/disparity).
fn expected(gt: &[DepthMap], depths: &[f64], opts: &EvalOptions) -> ([f64; 7], Vec<f64>) {
    let mut sum = [0.0; 7];
    let mut ratios = Vec::new();
    for (m, &d) in gt.iter().zip(depths) {
        let g = valid_gt(m, opts.split);
        let mut p = d * opts.scale;
        if opts.median_scaling {
            // The prediction is constant, so its median is p and the scaled prediction is median(gt).
            let r = median(&g) / p;
            ratios.push(r);
            p *= r;
        }
        let p = p.clamp(1e-3, 80.0);
        for (s, v) in sum.iter_mut().zip(metrics_const(&g, p)) {
            *s += v;
        }
    }
    (sum.map(|s| s / gt.len() as f64), ratios)
}

fn assert_metrics(got: &DepthMetrics, want: [f64; 7], what: &str) {
    for (i, (g, w)) in got.to_array().iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-5 * w.abs().max(1.0),
            "{what}: metric {i}: got {g}, want {w} (all: {got:?} vs {want:?})"
        );
    }
}

// ---------------------------------------------------------------------------------------------------------
// Hand-made files.

/// A temporary folder, removed when dropped.
struct TempDir(tempfile::TempDir);

impl TempDir {
    fn new(tag: &str) -> Self {
        TempDir(
            tempfile::Builder::new()
                .prefix(&format!("mdd-eval-saved-{tag}-"))
                .tempdir()
                .expect("temp dir"),
        )
    }
    fn path(&self, name: &str) -> PathBuf {
        self.0.path().join(name)
    }
}

/// Two predictions of 5×15 constant disparities 0.1 and 0.25 (depths 10 m and 4 m), optionally N×1×H×W.
fn write_pred(path: &Path, with_channel: bool) {
    let mut data = vec![0.1f32; 75];
    data.extend(vec![0.25f32; 75]);
    let shape = if with_channel {
        vec![2, 1, 5, 15]
    } else {
        vec![2, 5, 15]
    };
    write_npy(
        path,
        &NpyArray::new("pred", shape, NpyData::F32(data)).expect("array"),
    )
    .expect("write pred");
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
        .join(name)
}

/// An `.npz` holding `member` with the given `.npy` bytes (deflated, as np.savez_compressed does).
fn write_npz_member(path: &Path, member: &str, npy: &[u8]) {
    let file = std::fs::File::create(path).expect("create npz");
    let mut zip = zip::ZipWriter::new(file);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    zip.start_file(format!("{member}.npy"), opts)
        .expect("member");
    zip.write_all(npy).expect("write member");
    zip.finish().expect("finish npz");
}

/// The plain layout: one float32 N×H×W array.
fn write_plain_gt(path: &Path, maps: &[DepthMap]) {
    let (h, w) = (maps[0].h, maps[0].w);
    let data: Vec<f32> = maps.iter().flat_map(|m| m.data.iter().copied()).collect();
    let a = NpyArray::new("data", vec![maps.len(), h, w], NpyData::F32(data)).expect("array");
    write_npz_member(path, "data", &to_npy_bytes(&a));
}

/// A `.npy` header (version 1.0) padded so that the data starts at a multiple of 64.
fn npy_header(descr: &str, shape: &str) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let unpadded = 10 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&((dict.len() + pad + 1) as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    out
}

#[derive(Clone, Copy, PartialEq)]
enum Style {
    /// numpy 1.x: protocol 3, GLOBAL, BINPUT, BINUNICODE.
    Numpy1,
    /// numpy 2.x: protocol 4, FRAME, SHORT_BINUNICODE + STACK_GLOBAL, MEMOIZE.
    Numpy2,
}

/// What to write for the element arrays (to make files numpy would not write, or would write for other data).
struct Elements<'a> {
    kind: &'a str,
    byteorder: &'a str,
    /// Bytes per element value.
    size: usize,
    reconstruct_module: &'a str,
}

const F32_ELEMENTS: Elements<'static> = Elements {
    kind: "f4",
    byteorder: "<",
    size: 4,
    reconstruct_module: "",
};

/// Writes a pickle opcode by opcode, in the order numpy's `ndarray.__reduce__` produces for an object array.
struct Pickler {
    style: Style,
    out: Vec<u8>,
    memo: u8,
}

impl Pickler {
    fn op(&mut self, b: &[u8]) {
        self.out.extend_from_slice(b);
    }
    /// Memoizes the top of the stack; returns its memo index.
    fn put(&mut self) -> u8 {
        let i = self.memo;
        match self.style {
            Style::Numpy1 => self.op(&[b'q', i]),
            Style::Numpy2 => self.op(&[0x94]),
        }
        self.memo += 1;
        i
    }
    fn get(&mut self, i: u8) {
        self.op(&[b'h', i]);
    }
    fn str(&mut self, s: &str) -> u8 {
        match self.style {
            Style::Numpy1 => {
                self.op(b"X");
                self.op(&(s.len() as u32).to_le_bytes());
            }
            Style::Numpy2 => self.op(&[0x8c, s.len() as u8]),
        }
        self.op(s.as_bytes());
        self.put()
    }
    fn global(&mut self, module: &str, name: &str) -> u8 {
        match self.style {
            Style::Numpy1 => self.op(format!("c{module}\n{name}\n").as_bytes()),
            Style::Numpy2 => {
                self.str(module);
                self.str(name);
                self.op(&[0x93]);
            }
        }
        self.put()
    }
    fn bytes(&mut self, b: &[u8]) -> u8 {
        if b.len() < 256 {
            self.op(&[b'C', b.len() as u8]);
        } else {
            self.op(b"B");
            self.op(&(b.len() as u32).to_le_bytes());
        }
        self.op(b);
        self.put()
    }
    fn int(&mut self, v: i64) {
        match v {
            0..=255 => self.op(&[b'K', v as u8]),
            256..=65535 => {
                self.op(b"M");
                self.op(&(v as u16).to_le_bytes());
            }
            _ => {
                self.op(b"J");
                self.op(&(v as i32).to_le_bytes());
            }
        }
    }
    /// `dtype(kind, False, True)` with state `(3, order, None, None, None, -1, -1, flags)`; the `numpy.dtype`
    /// global is written the first time and referred to by its memo index after that, as pickle does.
    fn dtype(&mut self, dtype_global: &mut Option<u8>, kind: &str, order: &str, flags: i64) -> u8 {
        match *dtype_global {
            Some(g) => self.get(g),
            None => *dtype_global = Some(self.global("numpy", "dtype")),
        }
        self.str(kind);
        self.op(&[0x89, 0x88, 0x87]); // False, True, TUPLE3
        self.put();
        self.op(b"R");
        let d = self.put();
        self.op(b"(");
        self.int(3);
        self.str(order);
        self.op(b"NNN");
        self.int(-1);
        self.int(-1);
        self.int(flags);
        self.op(b"t");
        self.put();
        self.op(b"b");
        d
    }
}

/// The `.npy` bytes of an object array of 2-D maps, as numpy writes them (or with `elements` changed).
fn object_npy(
    maps: &[DepthMap],
    style: Style,
    elements: &Elements,
    foreign_global: bool,
) -> Vec<u8> {
    let mut p = Pickler {
        style,
        out: Vec::new(),
        memo: 0,
    };
    let core = match (style, elements.reconstruct_module) {
        (_, m) if !m.is_empty() => m,
        (Style::Numpy1, _) => "numpy.core.multiarray",
        (Style::Numpy2, _) => "numpy._core.multiarray",
    };
    let reconstruct = if foreign_global {
        p.global("os", "system")
    } else {
        p.global(core, "_reconstruct")
    };
    let ndarray = p.global("numpy", "ndarray");
    p.int(0);
    p.op(&[0x85]);
    p.put();
    let b_code = p.bytes(b"b");
    p.op(&[0x87]);
    p.put();
    p.op(b"R");
    p.put();
    p.op(b"(");
    p.int(1);
    p.int(maps.len() as i64);
    p.op(&[0x85]);
    p.put();
    let mut dtype_global = None;
    p.dtype(&mut dtype_global, "O8", "|", 63);
    p.op(&[0x89]); // not Fortran
    p.op(b"]");
    p.put();
    p.op(b"(");
    let mut elem_dtype = None;
    for m in maps {
        p.get(reconstruct);
        p.get(ndarray);
        p.int(0);
        p.op(&[0x85]);
        p.put();
        p.get(b_code);
        p.op(&[0x87]);
        p.put();
        p.op(b"R");
        p.put();
        p.op(b"(");
        p.int(1);
        p.int(m.h as i64);
        p.int(m.w as i64);
        p.op(&[0x86]);
        p.put();
        match elem_dtype {
            // numpy refers back to the dtype memoized before its BUILD.
            Some(d) => p.get(d),
            None => {
                elem_dtype = Some(p.dtype(&mut dtype_global, elements.kind, elements.byteorder, 0))
            }
        }
        p.op(&[0x89]);
        let raw: Vec<u8> = match elements.size {
            4 => m.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            _ => m
                .data
                .iter()
                .flat_map(|v| f64::from(*v).to_le_bytes())
                .collect(),
        };
        p.bytes(&raw);
        p.op(b"t");
        p.put();
        p.op(b"b");
    }
    p.op(b"e");
    p.op(b"t");
    p.put();
    p.op(b"b.");

    let mut pickle = Vec::new();
    match style {
        Style::Numpy1 => pickle.extend_from_slice(&[0x80, 3]),
        Style::Numpy2 => {
            pickle.extend_from_slice(&[0x80, 4, 0x95]);
            pickle.extend_from_slice(&(p.out.len() as u64).to_le_bytes());
        }
    }
    pickle.extend_from_slice(&p.out);
    let mut npy = npy_header("|O", &format!("({},)", maps.len()));
    npy.extend_from_slice(&pickle);
    npy
}

fn write_object_gt(path: &Path, maps: &[DepthMap], style: Style) {
    write_npz_member(path, "data", &object_npy(maps, style, &F32_ELEMENTS, false));
}

// ---------------------------------------------------------------------------------------------------------
// Tests.

const DEPTHS: [f64; 2] = [10.0, 4.0];

fn run_case(gt_path: &Path, gt: &[DepthMap], opts: EvalOptions, what: &str) {
    let dir = TempDir::new("pred");
    let pred = dir.path("pred.npy");
    write_pred(&pred, false);
    let got = evaluate_saved_files(&pred, gt_path, &opts).unwrap_or_else(|e| panic!("{what}: {e}"));
    let (want, ratios) = expected(gt, &DEPTHS, &opts);
    assert_eq!(got.per_image.len(), 2, "{what}");
    assert_metrics(&got.mean, want, what);
    match (got.ratios, opts.median_scaling) {
        (Some(r), true) => {
            let med = median(&ratios);
            let norm: Vec<f64> = ratios.iter().map(|v| v / med).collect();
            let mean = norm.iter().sum::<f64>() / 2.0;
            let std = (norm.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 2.0).sqrt();
            assert!(
                (r.median - med).abs() < 1e-5 * med,
                "{what}: ratio median {} vs {med}",
                r.median
            );
            assert!(
                (r.std - std).abs() < 1e-5,
                "{what}: ratio std {} vs {std}",
                r.std
            );
        }
        (None, false) => {}
        (r, m) => panic!("{what}: ratios {r:?} with median scaling {m}"),
    }
}

#[test]
fn object_layout_eigen_and_other_both_pickle_styles() {
    let gt = [map_a(), map_b()];
    for style in [Style::Numpy1, Style::Numpy2] {
        let dir = TempDir::new("object");
        let path = dir.path("gt_depths.npz");
        write_object_gt(&path, &gt, style);
        let loaded = load_gt_depths(&path).expect("object gt");
        assert_eq!(loaded, gt.to_vec());
        for split in [
            EvalSplit::Eigen,
            EvalSplit::Other,
            EvalSplit::EigenBenchmark,
        ] {
            run_case(
                &path,
                &gt,
                EvalOptions::mono(split),
                &format!("object {split:?} mono"),
            );
        }
        run_case(
            &path,
            &gt,
            EvalOptions::stereo(EvalSplit::Eigen),
            "object eigen stereo",
        );
    }
}

#[test]
fn plain_layout_eigen_and_other() {
    let gt = [map_a(), scaled(&map_a(), 2.0)];
    let dir = TempDir::new("plain");
    let path = dir.path("gt_depths.npz");
    write_plain_gt(&path, &gt);
    assert_eq!(load_gt_depths(&path).expect("plain gt"), gt.to_vec());
    for split in [EvalSplit::Eigen, EvalSplit::Other] {
        run_case(
            &path,
            &gt,
            EvalOptions::mono(split),
            &format!("plain {split:?} mono"),
        );
        run_case(
            &path,
            &gt,
            EvalOptions::stereo(split),
            &format!("plain {split:?} stereo"),
        );
        run_case(
            &path,
            &gt,
            EvalOptions::metric(split),
            &format!("plain {split:?} unscaled"),
        );
    }
}

#[test]
fn numbers_of_evaluate_depth_py_itself() {
    // The mean errors numpy 2.4 printed running evaluate_depth.py's per-image loop (mask, Garg crop, scale,
    // median ratio, clamp, compute_errors, mean) on these maps, with cv2.resize of a constant disparity map
    // replaced by the constant map it returns.
    let object = [map_a(), map_b()];
    let plain = [map_a(), scaled(&map_a(), 2.0)];
    let cases: [(&[DepthMap], EvalOptions, [f64; 7]); 4] = [
        (
            &object,
            EvalOptions::mono(EvalSplit::Eigen),
            [
                0.3923124223947525,
                0.9897575676441193,
                2.0511451959609985,
                0.40254518389701843,
                0.3159090909090909,
                0.7318181818181818,
                0.9,
            ],
        ),
        (
            &object,
            EvalOptions::mono(EvalSplit::Other),
            [
                170.28398513793945,
                8467.6402053833,
                23.029826164245605,
                1.4271266460418701,
                0.540070675837698,
                0.540070675837698,
                0.5417429166403736,
            ],
        ),
        (
            &object,
            EvalOptions::stereo(EvalSplit::Eigen),
            [
                5.9588048458099365,
                217.6688690185547,
                31.895928382873535,
                1.877932608127594,
                0.0,
                0.0,
                0.0,
            ],
        ),
        (
            &plain,
            EvalOptions::metric(EvalSplit::Other),
            [
                40.89565563201904,
                397.9744338989258,
                51.220295906066895,
                1.978393018245697,
                0.061872909698996656,
                0.1254180602006689,
                0.15719063545150502,
            ],
        ),
    ];
    for (i, (gt, opts, want)) in cases.iter().enumerate() {
        let dir = TempDir::new(&format!("numpy-{i}"));
        let (pred, gt_path) = (dir.path("pred.npy"), dir.path("gt.npz"));
        write_pred(&pred, false);
        if gt[0].h == gt[1].h {
            write_plain_gt(&gt_path, gt);
        } else {
            write_object_gt(&gt_path, gt, Style::Numpy1);
        }
        let got = evaluate_saved_files(&pred, &gt_path, opts).expect("evaluate");
        assert_metrics(&got.mean, *want, &format!("case {i}"));
        // And this file's own rule-by-rule computation agrees.
        assert_metrics(
            &got.mean,
            expected(gt, &DEPTHS, opts).0,
            &format!("case {i} (rules)"),
        );
    }
    // Monodepth2's " Scaling ratios | med: 0.975 | std: 0.282" for the first case.
    let dir = TempDir::new("numpy-ratio");
    let (pred, gt_path) = (dir.path("pred.npy"), dir.path("gt.npz"));
    write_pred(&pred, false);
    write_object_gt(&gt_path, &object, Style::Numpy2);
    let r = evaluate_saved_files(&pred, &gt_path, &EvalOptions::mono(EvalSplit::Eigen))
        .expect("evaluate")
        .ratios
        .expect("median scaling");
    assert!(
        (r.median - 0.975).abs() < 1e-6 && (r.std - 0.28205127).abs() < 1e-6,
        "{r:?}"
    );
}

#[test]
fn files_written_by_real_numpy_1_and_2_read_the_same() {
    let gt = [map_a(), map_b()];
    for name in ["gt_depths_numpy1.npz", "gt_depths_numpy2.npz"] {
        let path = fixture(name);
        assert_eq!(
            load_gt_depths(&path).unwrap_or_else(|e| panic!("{name}: {e}")),
            gt.to_vec(),
            "{name}"
        );
        run_case(&path, &gt, EvalOptions::mono(EvalSplit::Eigen), name);
    }
}

#[test]
fn predictions_with_a_channel_axis_are_accepted() {
    let gt = [map_a(), map_b()];
    let dir = TempDir::new("channel");
    let (pred, gt_path) = (dir.path("pred.npy"), dir.path("gt.npz"));
    write_pred(&pred, true);
    write_object_gt(&gt_path, &gt, Style::Numpy2);
    let got = evaluate_saved_files(&pred, &gt_path, &EvalOptions::mono(EvalSplit::Eigen))
        .expect("N×1×H×W");
    assert_metrics(
        &got.mean,
        expected(&gt, &DEPTHS, &EvalOptions::mono(EvalSplit::Eigen)).0,
        "channel axis",
    );
}

#[test]
fn count_mismatch_and_missing_member_are_explained() {
    let dir = TempDir::new("errors");
    let pred = dir.path("pred.npy");
    write_pred(&pred, false);
    let one = dir.path("one.npz");
    write_plain_gt(&one, &[map_a()]);
    let err = evaluate_saved_files(&pred, &one, &EvalOptions::default()).unwrap_err();
    assert!(
        matches!(err, SavedEvalError::Count { pred: 2, gt: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("one.npz"), "{err}");

    let other = dir.path("other.npz");
    write_npz_member(
        &other,
        "depths",
        &to_npy_bytes(&NpyArray::new("d", vec![1], NpyData::F32(vec![1.0])).unwrap()),
    );
    let err = load_gt_depths(&other).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("\"data\"") && msg.contains("depths"), "{msg}");
}

fn object_error(maps: &[DepthMap], style: Style, elements: &Elements, foreign: bool) -> String {
    let dir = TempDir::new("bad-object");
    let path = dir.path("gt.npz");
    write_npz_member(&path, "data", &object_npy(maps, style, elements, foreign));
    match load_gt_depths(&path) {
        Err(SavedEvalError::Npy(e @ NpyError::ObjectArray { .. })) => e.to_string(),
        other => panic!("expected an object-array error, got {other:?}"),
    }
}

#[test]
fn anything_but_numpy_float32_maps_is_refused_by_name() {
    let maps = [map_a(), map_b()];
    let msg = object_error(&maps, Style::Numpy2, &F32_ELEMENTS, true);
    assert!(msg.contains("os.system"), "{msg}");
    let f8 = Elements {
        kind: "f8",
        size: 8,
        ..F32_ELEMENTS
    };
    let msg = object_error(&maps, Style::Numpy1, &f8, false);
    assert!(msg.contains("f8") && msg.contains("float32"), "{msg}");
    let big = Elements {
        byteorder: ">",
        ..F32_ELEMENTS
    };
    let msg = object_error(&maps, Style::Numpy2, &big, false);
    assert!(msg.contains(">f4"), "{msg}");
    let other_module = Elements {
        reconstruct_module: "numpy.ma.core",
        ..F32_ELEMENTS
    };
    let msg = object_error(&maps, Style::Numpy1, &other_module, false);
    assert!(msg.contains("numpy.ma.core._reconstruct"), "{msg}");

    // A truncated pickle.
    let mut npy = object_npy(&maps, Style::Numpy1, &F32_ELEMENTS, false);
    npy.truncate(npy.len() - 40);
    let dir = TempDir::new("truncated");
    let path = dir.path("gt.npz");
    write_npz_member(&path, "data", &npy);
    let msg = load_gt_depths(&path).unwrap_err().to_string();
    assert!(msg.contains("truncated") && msg.contains("gt.npz"), "{msg}");
}
