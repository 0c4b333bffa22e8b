//! Sweeps: one submission that queues several jobs differing only in named fields (an ablation), and the
//! summary of their results as mean ± spread over seeds.
//!
//! A sweep file is TOML:
//!
//! ```toml
//! [sweep]
//! name = "ablation"
//! seeds = [0, 1]            # every row runs once per seed (the job's `seed`)
//!
//! [base]                    # a whole job spec, as in a job file
//! kind = "mutual"
//! [base.schedule]
//! steps = 400
//!
//! [[row]]
//! name = "D"
//! set = { "loss.unprojected_filtering" = false, "sup.augment.instance_noise" = false }
//! ```
//!
//! A row's `set` names the fields it changes by their dotted path in the job spec (nested tables are merged
//! too). Every expanded job is parsed and validated as a job spec before any is stored, so a bad row refuses
//! the whole sweep, naming the row and the field.

use mdd_common::metrics::{DEPTH_METRIC_LOWER_IS_BETTER, DEPTH_METRIC_NAMES};
use mdd_common::spec::{JobSpec, SpecError, MAX_SPEC_BYTES};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// Largest sweep text accepted, in bytes.
pub const MAX_SWEEP_BYTES: usize = 256 * 1024;
/// Most rows, seeds and jobs of one sweep.
pub const MAX_ROWS: usize = 64;
pub const MAX_SEEDS: usize = 16;
pub const MAX_JOBS: usize = 256;

/// The `[sweep]` table.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
struct SweepHeader {
    name: String,
    #[serde(default = "default_seeds")]
    seeds: Vec<u64>,
    #[serde(default)]
    description: String,
}

fn default_seeds() -> Vec<u64> {
    vec![0]
}

#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
struct RowSpec {
    name: String,
    #[serde(default)]
    description: String,
    #[serde(default)]
    set: toml::Table,
}

#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    sweep: SweepHeader,
    #[serde(default)]
    base: toml::Table,
    #[serde(default)]
    row: Vec<RowSpec>,
}

/// Which sweep, row and seed a job belongs to.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SweepMember {
    pub sweep: String,
    pub row: String,
    pub seed: u64,
}

/// One job of an expanded sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepJob {
    pub member: SweepMember,
    /// The job spec as TOML, ready for submission (every default filled in).
    pub spec_toml: String,
    pub spec: JobSpec,
}

/// A parsed and expanded sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    pub name: String,
    pub description: String,
    pub seeds: Vec<u64>,
    /// Row names in file order, with their descriptions.
    pub rows: Vec<(String, String)>,
    /// Rows × seeds, row-major (row 0 seed 0, row 0 seed 1, …).
    pub jobs: Vec<SweepJob>,
}

/// Whether TOML text is a sweep file (has a top-level `[sweep]` table) rather than a job file.
pub fn is_sweep(text: &str) -> bool {
    text.parse::<toml::Table>()
        .map(|t| t.contains_key("sweep"))
        .unwrap_or(false)
}

fn valid_ident(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 48
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_+".contains(c))
}

/// Longest `set` path a refusal shows.
const SHOWN_PATH_CHARS: usize = 96;

fn shown_path(path: &str) -> String {
    match path.char_indices().nth(SHOWN_PATH_CHARS) {
        Some((end, _)) => format!("{}…", &path[..end]),
        None => path.to_string(),
    }
}

/// The dotted names of the job spec's tables (`dataset`, `sup`, `sup.augment`, …): those of the default
/// spec's TOML, and `encoder`, which is written only when set.
fn spec_tables() -> BTreeSet<String> {
    fn walk(prefix: &str, table: &toml::Table, out: &mut BTreeSet<String>) {
        for (k, v) in table {
            if let toml::Value::Table(t) = v {
                let name = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                walk(&name, t, out);
                out.insert(name);
            }
        }
    }
    let mut out = BTreeSet::from(["encoder".to_string()]);
    let default = toml::Table::try_from(JobSpec::default()).expect("the default spec is a table");
    walk("", &default, &mut out);
    out
}

/// Set `path` (dotted, under the spec tables `prefix`) in `table` to `value`, merging tables. Every
/// component but the last must name one of the spec's tables, so nothing deeper than the spec itself is ever
/// built (a made-up last key is refused, by name, when the expanded spec is parsed).
fn set_path(
    table: &mut toml::Table,
    prefix: &str,
    path: &str,
    value: toml::Value,
    tables: &BTreeSet<String>,
) -> Result<(), String> {
    let parts: Vec<&str> = path.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("'{}' has an empty component", shown_path(path)));
    }
    let mut at = prefix.to_string();
    for part in &parts[..parts.len() - 1] {
        if !at.is_empty() {
            at.push('.');
        }
        at.push_str(part);
        if !tables.contains(&at) {
            return Err(format!(
                "'{}': '{}' is not a table of the job spec (its tables: {})",
                shown_path(path),
                shown_path(&at),
                tables.iter().cloned().collect::<Vec<_>>().join(", ")
            ));
        }
    }
    let mut cur = table;
    for part in &parts[..parts.len() - 1] {
        let next = cur
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match next {
            toml::Value::Table(t) => t,
            _ => {
                return Err(format!(
                    "'{}': '{part}' is a value, not a table",
                    shown_path(path)
                ))
            }
        };
    }
    let last = parts[parts.len() - 1];
    let full = if at.is_empty() {
        last.to_string()
    } else {
        format!("{at}.{last}")
    };
    match value {
        // A table for one of the spec's tables merges key by key (each key a path of its own).
        toml::Value::Table(new) if tables.contains(&full) => {
            let existing = cur
                .entry(last.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let toml::Value::Table(existing) = existing else {
                return Err(format!(
                    "'{}': the base sets '{}' to a value, not a table",
                    shown_path(path),
                    shown_path(&full)
                ));
            };
            for (k, v) in new {
                set_path(existing, &full, &k, v, tables)?;
            }
        }
        value => {
            cur.insert(last.to_string(), value);
        }
    }
    Ok(())
}

impl Sweep {
    /// Parse a sweep file, expand its rows × seeds into job specs and validate each (`data_roots` as in
    /// [`JobSpec::validate`]). Any error names the row and the field.
    pub fn from_toml(text: &str, data_roots: &[std::path::PathBuf]) -> Result<Sweep, SpecError> {
        if text.len() > MAX_SWEEP_BYTES {
            return Err(SpecError::new(
                "<sweep>",
                format!(
                    "is {} bytes; at most {MAX_SWEEP_BYTES} are accepted",
                    text.len()
                ),
            ));
        }
        let file: SweepFile =
            toml::from_str(text).map_err(|e| SpecError::new("<sweep>", e.message().to_string()))?;
        let h = &file.sweep;
        if !valid_ident(&h.name) {
            return Err(SpecError::new(
                "sweep.name",
                format!("'{}': must be 1 to 48 letters, digits, - _ or +", h.name),
            ));
        }
        if h.seeds.is_empty() || h.seeds.len() > MAX_SEEDS {
            return Err(SpecError::new(
                "sweep.seeds",
                format!("must list 1 to {MAX_SEEDS} seeds"),
            ));
        }
        let mut seen = BTreeSet::new();
        if let Some(s) = h.seeds.iter().find(|s| !seen.insert(**s)) {
            return Err(SpecError::new(
                "sweep.seeds",
                format!("seed {s} is listed twice"),
            ));
        }
        if file.row.is_empty() || file.row.len() > MAX_ROWS {
            return Err(SpecError::new(
                "row",
                format!("a sweep needs 1 to {MAX_ROWS} [[row]] tables"),
            ));
        }
        if file.row.len() * h.seeds.len() > MAX_JOBS {
            return Err(SpecError::new(
                "row",
                format!(
                    "{} rows × {} seeds is more than {MAX_JOBS} jobs",
                    file.row.len(),
                    h.seeds.len()
                ),
            ));
        }
        if file.base.contains_key("seed") || file.base.contains_key("name") {
            return Err(SpecError::new(
                "base",
                "must not set `name` or `seed`: the sweep names its jobs and sets their seeds from sweep.seeds",
            ));
        }
        let tables = spec_tables();
        let mut names = BTreeSet::new();
        let mut jobs = Vec::with_capacity(file.row.len() * h.seeds.len());
        for (i, row) in file.row.iter().enumerate() {
            let at = |field: &str| format!("row[{i}] ({}).{field}", row.name);
            if !valid_ident(&row.name) {
                return Err(SpecError::new(
                    format!("row[{i}].name"),
                    format!("'{}': must be 1 to 48 letters, digits, - _ or +", row.name),
                ));
            }
            if !names.insert(row.name.clone()) {
                return Err(SpecError::new(
                    format!("row[{i}].name"),
                    format!("'{}' names two rows", row.name),
                ));
            }
            let mut table = file.base.clone();
            for (path, value) in &row.set {
                if path == "seed" || path == "name" {
                    return Err(SpecError::new(
                        at(&format!("set.{path}")),
                        "the sweep sets names and seeds itself",
                    ));
                }
                set_path(&mut table, "", path, value.clone(), &tables)
                    .map_err(|m| SpecError::new(at(&format!("set.{}", shown_path(path))), m))?;
            }
            for &seed in &h.seeds {
                let mut t = table.clone();
                t.insert(
                    "name".into(),
                    toml::Value::String(format!("{}.{}.s{seed}", h.name, row.name)),
                );
                let seed_value = i64::try_from(seed).map_err(|_| {
                    SpecError::new("sweep.seeds", format!("{seed} is larger than 2^63"))
                })?;
                t.insert("seed".into(), toml::Value::Integer(seed_value));
                let text = toml::to_string(&t).map_err(|e| {
                    SpecError::new(at("set"), format!("cannot be written back as TOML: {e}"))
                })?;
                if text.len() > MAX_SPEC_BYTES {
                    return Err(SpecError::new(
                        at("set"),
                        "the expanded job spec is too large",
                    ));
                }
                // The merged spec is parsed like a job file: a bad key or value of the row is named by its path.
                let spec = JobSpec::from_toml(&text)
                    .map_err(|e| SpecError::new(at(&e.field), e.message))?;
                spec.validate(data_roots)
                    .map_err(|e| SpecError::new(at(&e.field), e.message))?;
                jobs.push(SweepJob {
                    member: SweepMember {
                        sweep: h.name.clone(),
                        row: row.name.clone(),
                        seed,
                    },
                    spec_toml: spec.to_toml(),
                    spec,
                });
            }
        }
        Ok(Sweep {
            name: h.name.clone(),
            description: h.description.clone(),
            seeds: h.seeds.clone(),
            rows: file
                .row
                .iter()
                .map(|r| (r.name.clone(), r.description.clone()))
                .collect(),
            jobs,
        })
    }
}

/// The evaluation of one branch of one sweep job, as input to [`summarise`].
#[derive(Clone, Debug, PartialEq)]
pub struct MemberResult {
    pub row: String,
    pub seed: u64,
    pub branch: String,
    pub metrics: BTreeMap<String, f64>,
}

/// Mean and spread of one metric over seeds.
#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Stat {
    pub mean: f64,
    /// Sample standard deviation over seeds (n − 1); 0 with one seed.
    pub sd: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Stat {
    pub fn of(values: &[f64]) -> Option<Stat> {
        let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Some(Stat {
            mean,
            sd,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            n,
        })
    }
}

/// One line of a sweep summary: a row's branch over its seeds.
#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct SummaryLine {
    pub row: String,
    pub branch: String,
    pub seeds: Vec<u64>,
    pub stats: BTreeMap<String, Stat>,
    /// Columns whose best mean this line holds.
    pub best: Vec<String>,
}

/// The metric columns of a summary, in order, and whether lower is better: the depth metrics, then AUSE.
pub fn summary_columns() -> impl Iterator<Item = (&'static str, bool)> {
    DEPTH_METRIC_NAMES
        .into_iter()
        .zip(DEPTH_METRIC_LOWER_IS_BETTER)
        .chain([("ause", true)])
}

/// Group results by (row, branch) in the order of `rows` (sup before unsup), with mean ± sd per metric and
/// the best mean of each column marked.
pub fn summarise(rows: &[String], results: &[MemberResult]) -> Vec<SummaryLine> {
    let mut lines: Vec<SummaryLine> = Vec::new();
    for row in rows {
        for branch in ["sup", "unsup"] {
            let mine: Vec<&MemberResult> = results
                .iter()
                .filter(|r| &r.row == row && r.branch == branch)
                .collect();
            if mine.is_empty() {
                continue;
            }
            let mut seeds: Vec<u64> = mine.iter().map(|r| r.seed).collect();
            seeds.sort_unstable();
            let keys: std::collections::BTreeSet<&String> =
                mine.iter().flat_map(|r| r.metrics.keys()).collect();
            let stats = keys
                .into_iter()
                .filter_map(|k| {
                    let v: Vec<f64> = mine
                        .iter()
                        .filter_map(|r| r.metrics.get(k).copied())
                        .collect();
                    Stat::of(&v).map(|s| (k.clone(), s))
                })
                .collect();
            lines.push(SummaryLine {
                row: row.clone(),
                branch: branch.to_string(),
                seeds,
                stats,
                best: vec![],
            });
        }
    }
    for (col, lower) in summary_columns() {
        let best = lines
            .iter()
            .filter_map(|l| l.stats.get(col).map(|s| s.mean))
            .reduce(|a, b| if (a < b) == lower { a } else { b });
        if let Some(best) = best {
            for l in &mut lines {
                if l.stats.get(col).map(|s| s.mean) == Some(best) {
                    l.best.push(col.to_string());
                }
            }
        }
    }
    lines
}

/// A summary as a Markdown table: `mean ± sd` per cell, the best mean of each column in bold.
pub fn summary_markdown(lines: &[SummaryLine]) -> String {
    let mut out = String::from("| row | branch | seeds |");
    for (c, lower) in summary_columns() {
        out.push_str(&format!(" {c} {} |", if lower { "↓" } else { "↑" }));
    }
    out.push_str("\n|---|---|---|");
    for _ in summary_columns() {
        out.push_str("---|");
    }
    out.push('\n');
    for l in lines {
        out.push_str(&format!("| {} | {} | {} |", l.row, l.branch, l.seeds.len()));
        for (c, _) in summary_columns() {
            let cell = match l.stats.get(c) {
                Some(s) => {
                    let digits = if matches!(c, "sq_rel" | "rmse") { 3 } else { 4 };
                    let text = format!("{:.*} ± {:.*}", digits, s.mean, digits, s.sd);
                    if l.best.iter().any(|b| b == c) {
                        format!("**{text}**")
                    } else {
                        text
                    }
                }
                None => "—".into(),
            };
            out.push_str(&format!(" {cell} |"));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const SWEEP: &str = r#"
[sweep]
name = "abl"
seeds = [3, 4]

[base]
kind = "mutual"
[base.dataset]
width = 128
height = 64
[base.schedule]
steps = 10

[[row]]
name = "unsup_only"
set = { kind = "unsup_only" }

[[row]]
name = "D"
set = { "loss.unprojected_filtering" = false, "sup.augment.instance_noise" = false }

[[row]]
name = "UT"
[row.set.loss]
distill_variant = "ut"
"#;

    #[test]
    fn expands_rows_times_seeds_with_only_the_named_fields_changed() {
        let s = Sweep::from_toml(SWEEP, &[]).unwrap();
        assert_eq!(s.jobs.len(), 6);
        assert_eq!(s.jobs[0].member.row, "unsup_only");
        assert_eq!(s.jobs[0].member.seed, 3);
        assert_eq!(s.jobs[1].member.seed, 4);
        assert_eq!(s.jobs[0].spec.name, "abl.unsup_only.s3");
        assert_eq!(s.jobs[1].spec.seed, 4);
        assert_eq!(s.jobs[0].spec.kind, mdd_common::spec::JobKind::UnsupOnly);
        let d = &s.jobs[2].spec;
        assert!(!d.loss.unprojected_filtering);
        assert!(!d.sup.augment.instance_noise);
        // Everything else is the base's, including the sup branch's other augmentation values.
        assert_eq!(d.schedule.steps, 10);
        assert_eq!(d.dataset.width, 128);
        assert_eq!(d.sup.augment.flip, JobSpec::default().sup.augment.flip);
        let ut = &s.jobs[4].spec;
        assert_eq!(
            ut.loss.distill_variant,
            mdd_common::spec::DistillVariant::Ut
        );
        assert!(ut.loss.unprojected_filtering);
        // Two jobs of the same row differ only in name and seed.
        let mut a = s.jobs[4].spec.clone();
        let b = s.jobs[5].spec.clone();
        a.seed = b.seed;
        a.name = b.name.clone();
        assert_eq!(a, b);
        assert!(is_sweep(SWEEP));
        assert!(!is_sweep("name = \"x\"\n"));
    }

    #[test]
    fn refuses_bad_rows_naming_row_and_field() {
        let bad = SWEEP.replace("\"ut\"", "\"utx\"");
        let e = Sweep::from_toml(&bad, &[]).unwrap_err();
        assert!(e.field.starts_with("row[2] (UT)"), "{e}");
        assert_eq!(e.field, "row[2] (UT).loss.distill_variant", "{e}");
        assert!(e.message.contains("unknown variant `utx`"), "{e}");
        let bad = SWEEP.replace("steps = 10", "steps = \"ten\"");
        let e = Sweep::from_toml(&bad, &[]).unwrap_err();
        assert_eq!(e.field, "row[0] (unsup_only).schedule.steps", "{e}");
        assert!(e.message.contains("invalid type"), "{e}");
        let bad = SWEEP.replace("kind = \"unsup_only\"", "kindd = \"unsup_only\"");
        let e = Sweep::from_toml(&bad, &[]).unwrap_err();
        assert_eq!(e.field, "row[0] (unsup_only).kindd", "{e}");
        let bad = SWEEP.replace("steps = 10", "steps = 0");
        let e = Sweep::from_toml(&bad, &[]).unwrap_err();
        assert!(e.field.ends_with("schedule.steps"), "{e}");
        let bad = SWEEP.replace("name = \"D\"", "name = \"UT\"");
        assert!(Sweep::from_toml(&bad, &[])
            .unwrap_err()
            .message
            .contains("two rows"));
        let bad = SWEEP.replace("seeds = [3, 4]", "seeds = [3, 3]");
        assert_eq!(
            Sweep::from_toml(&bad, &[]).unwrap_err().field,
            "sweep.seeds"
        );
        let bad = SWEEP.replace("name = \"abl\"", "name = \"a/b\"");
        assert_eq!(Sweep::from_toml(&bad, &[]).unwrap_err().field, "sweep.name");
        let bad = SWEEP.replace("[base]\n", "[base]\nseed = 1\n");
        assert_eq!(Sweep::from_toml(&bad, &[]).unwrap_err().field, "base");
        let bad = SWEEP.replace("\"loss.unprojected_filtering\"", "\"kind.x\"");
        assert!(Sweep::from_toml(&bad, &[])
            .unwrap_err()
            .message
            .contains("not a table"));
        assert!(Sweep::from_toml("[sweep]\nname = \"x\"\n", &[]).is_err());
        assert!(Sweep::from_toml("[sweep]\nname = \"x\"\nbogus = 1\n", &[]).is_err());
    }

    #[test]
    fn set_paths_must_name_the_specs_tables_before_anything_is_built() {
        // The probe's 4 KB file: a 2000-component path. Refused by its first component, in a thread with the
        // 2 MiB stack a tokio worker has, before any table is built.
        let deep = vec!["a"; 2000].join(".");
        let text = SWEEP.replace("\"loss.unprojected_filtering\"", &format!("\"{deep}\""));
        let e = std::thread::Builder::new()
            .stack_size(2 << 20)
            .spawn(move || Sweep::from_toml(&text, &[]).unwrap_err())
            .unwrap()
            .join()
            .expect("the deep path must not overflow the stack");
        assert!(
            e.message.contains("'a' is not a table of the job spec"),
            "{e}"
        );
        assert!(e.field.len() < 200 && e.message.len() < 600, "{e}");
        // Deep paths under real tables stop at the spec's depth.
        for (path, named) in [
            ("sup.augment.flip.x", "'sup.augment.flip'"),
            ("loss.mu_s.a.b", "'loss.mu_s'"),
            ("model.a.b", "'model.a'"),
        ] {
            let text = SWEEP.replace("\"loss.unprojected_filtering\"", &format!("\"{path}\""));
            let e = Sweep::from_toml(&text, &[]).unwrap_err();
            assert!(e.message.contains(named), "{path}: {e}");
        }
        // A table value merges under the spec's tables only, and a dotted key inside it is a path too.
        let nested = SWEEP.replace(
            "[row.set.loss]\ndistill_variant = \"ut\"",
            "[row.set.sup]\n\"augment.flip\" = false\n[row.set.sup.augment]\np_flip = 0.25",
        );
        let s = Sweep::from_toml(&nested, &[]).unwrap();
        let ut = &s.jobs[4].spec;
        assert!(!ut.sup.augment.flip);
        assert_eq!(ut.sup.augment.p_flip, 0.25);
        let bad = SWEEP.replace(
            "[row.set.loss]\ndistill_variant",
            "[row.set.loss.x]\ndistill_variant",
        );
        let e = Sweep::from_toml(&bad, &[]).unwrap_err();
        assert!(e.to_string().contains("loss.x"), "{e}");
        // Every table of the spec is known, `encoder` included.
        let tables = spec_tables();
        for t in [
            "dataset",
            "model",
            "schedule",
            "loss",
            "sup",
            "sup.augment",
            "unsup.augment",
            "encoder",
        ] {
            assert!(tables.contains(t), "{t}: {tables:?}");
        }
    }

    #[test]
    fn the_benchmark_sweeps_expand() {
        use mdd_common::spec::{DistillVariant, JobKind};
        let s = Sweep::from_toml(include_str!("../../../benchmarks/ablation.toml"), &[]).unwrap();
        let rows: Vec<&str> = s.rows.iter().map(|(r, _)| r.as_str()).collect();
        assert_eq!(
            rows,
            [
                "unsup_only",
                "sup_only",
                "combined",
                "D",
                "D+M",
                "N",
                "D+M+N",
                "UT",
                "UWT"
            ]
        );
        assert!(s.seeds.len() >= 2);
        let of = |row: &str| &s.jobs.iter().find(|j| j.member.row == row).unwrap().spec;
        let (d, dm, n, full) = (of("D"), of("D+M"), of("N"), of("D+M+N"));
        assert_eq!(of("unsup_only").kind, JobKind::UnsupOnly);
        assert_eq!(of("sup_only").kind, JobKind::SupOnly);
        assert_eq!(of("combined").kind, JobKind::Combined);
        let dmn = |j: &JobSpec| {
            (
                j.loss.distill,
                j.loss.unprojected_filtering,
                j.sup.augment.instance_noise,
            )
        };
        assert_eq!(dmn(d), (true, false, false));
        assert_eq!(dmn(dm), (true, true, false));
        assert_eq!(dmn(n), (false, false, true));
        assert_eq!(dmn(full), (true, true, true));
        assert_eq!(full.loss.distill_variant, DistillVariant::Uw);
        assert_eq!(of("UT").loss.distill_variant, DistillVariant::Ut);
        assert_eq!(of("UWT").loss.distill_variant, DistillVariant::Uwt);
        // Held-out test drives: two of them, after the validation drive.
        assert_eq!(full.dataset.test_drives, 2);
        let m = Sweep::from_toml(include_str!("../../../benchmarks/filter_m.toml"), &[]).unwrap();
        // The M sweep shares the ablation's data and schedule.
        let m0 = &m.jobs[0].spec;
        assert_eq!(m0.dataset, full.dataset);
        assert_eq!(m0.schedule, full.schedule);
        assert_eq!(m0.model, full.model);
        // The old reports were scored on the dense depth: their files keep that protocol.
        assert_eq!(full.eval.protocol, mdd_common::spec::EvalProtocol::Dense);
    }

    #[test]
    fn the_distillation_validation_sweep_expands_on_the_kitti_like_base() {
        use mdd_common::spec::{DistillError, EvalProtocol, SparseKind};
        let s =
            Sweep::from_toml(include_str!("../../../benchmarks/distill_val.toml"), &[]).unwrap();
        let of = |row: &str| &s.jobs.iter().find(|j| j.member.row == row).unwrap().spec;
        let base = of("D+M+N");
        assert_eq!(base.eval.protocol, EvalProtocol::Kitti);
        assert_eq!(base.dataset.sparse, SparseKind::Annotated);
        assert_eq!(base.dataset.native_scale, 2);
        assert!(!base.loss.distill_signal_mask && base.loss.distill_warmup == 0);
        assert!(of("signal_mask").loss.distill_signal_mask);
        assert_eq!(of("warmup").loss.distill_warmup, 40);
        assert!(of("relconf").loss.distill_relative_confidence);
        assert_eq!(of("relative").loss.distill_error, DistillError::Relative);
        let all = &of("all").loss;
        assert!(all.distill_signal_mask && all.distill_relative_confidence);
        assert_eq!((all.distill_warmup, all.distill_ramp), (40, 20));
    }

    #[test]
    fn the_kitti_like_tables_share_the_base_m_and_the_chosen_distillation() {
        use mdd_common::spec::{DistillError, DistillVariant, EvalProtocol, JobKind};
        let m =
            Sweep::from_toml(include_str!("../../../benchmarks/filter_m_kitti.toml"), &[]).unwrap();
        let t4 =
            Sweep::from_toml(include_str!("../../../benchmarks/table4_kitti.toml"), &[]).unwrap();
        let parts = Sweep::from_toml(
            include_str!("../../../benchmarks/components_kitti.toml"),
            &[],
        )
        .unwrap();
        let of = |s: &Sweep, row: &str| {
            s.jobs
                .iter()
                .find(|j| j.member.row == row)
                .unwrap()
                .spec
                .clone()
        };
        let chosen = |l: &mdd_common::spec::LossSpec| {
            l.distill_error == DistillError::Relative
                && l.distill_signal_mask
                && l.distill_relative_confidence
                && (l.distill_warmup, l.distill_ramp) == (40, 20)
        };
        // M is chosen with the chosen distillation on the same data, scored on the validation drive's protocol.
        let m10 = of(&m, "M10");
        assert!(chosen(&m10.loss) && m10.loss.filter_m == 10.0);
        assert_eq!(of(&m, "M0_3").loss.filter_m, 0.3);
        // Table 4: the same data as the M sweep, 600 steps, 3 seeds, M = 10; UW plain, the chosen row not.
        let uw = of(&t4, "DMN_UW");
        let best = of(&t4, "DMN_chosen");
        assert_eq!(uw.dataset, m10.dataset);
        assert_eq!(uw.eval.protocol, EvalProtocol::Kitti);
        assert_eq!((uw.schedule.steps, t4.jobs.len()), (600, 12));
        assert!(!chosen(&uw.loss) && uw.loss.filter_m == 10.0);
        assert!(chosen(&best.loss) && best.loss.filter_m == 10.0);
        assert_eq!(of(&t4, "sup_only").kind, JobKind::SupOnly);
        // The components: the chosen distillation, D without M and N, N without distillation.
        let d = of(&parts, "D");
        assert_eq!(d.dataset, uw.dataset);
        assert_eq!(d.schedule, uw.schedule);
        assert!(chosen(&d.loss) && !d.loss.unprojected_filtering && !d.sup.augment.instance_noise);
        assert!(!of(&parts, "N").loss.distill);
        assert!(of(&parts, "D+M").loss.unprojected_filtering);
        // Table 3: UT and UWT on the same base as Table 4's UW rows, each plain and with the chosen options.
        let t3 =
            Sweep::from_toml(include_str!("../../../benchmarks/table3_kitti.toml"), &[]).unwrap();
        assert_eq!(t3.jobs.len(), 12);
        for (row, variant, with_chosen) in [
            ("UT_plain", DistillVariant::Ut, false),
            ("UWT_plain", DistillVariant::Uwt, false),
            ("UT_chosen", DistillVariant::Ut, true),
            ("UWT_chosen", DistillVariant::Uwt, true),
        ] {
            let spec = of(&t3, row);
            assert_eq!(spec.dataset, uw.dataset, "{row}");
            assert_eq!(spec.schedule, uw.schedule, "{row}");
            assert_eq!(spec.eval, uw.eval, "{row}");
            assert_eq!(spec.loss.distill_variant, variant, "{row}");
            assert_eq!(chosen(&spec.loss), with_chosen, "{row}");
            assert_eq!(spec.loss.filter_m, 10.0, "{row}");
            let table4_twin = if with_chosen { &best } else { &uw };
            let same_but_variant = mdd_common::spec::LossSpec {
                distill_variant: table4_twin.loss.distill_variant,
                ..spec.loss.clone()
            };
            assert_eq!(&same_but_variant, &table4_twin.loss, "{row}");
        }
    }

    fn result(row: &str, seed: u64, branch: &str, abs_rel: f64, a1: f64) -> MemberResult {
        MemberResult {
            row: row.into(),
            seed,
            branch: branch.into(),
            metrics: [("abs_rel".to_string(), abs_rel), ("a1".to_string(), a1)]
                .into_iter()
                .collect(),
        }
    }

    #[test]
    fn summary_by_hand() {
        let rows = vec!["base".to_string(), "D".to_string()];
        let results = vec![
            result("D", 0, "unsup", 0.10, 0.90),
            result("base", 0, "unsup", 0.20, 0.80),
            result("base", 1, "unsup", 0.30, 0.70),
            result("D", 1, "unsup", 0.16, 0.86),
            result("D", 0, "sup", 0.12, 0.95),
        ];
        let lines = summarise(&rows, &results);
        assert_eq!(lines.len(), 3);
        assert_eq!(
            (lines[0].row.as_str(), lines[0].branch.as_str()),
            ("base", "unsup")
        );
        assert_eq!(
            (lines[1].row.as_str(), lines[1].branch.as_str()),
            ("D", "sup")
        );
        let base = lines[0].stats["abs_rel"];
        // mean (0.2 + 0.3)/2 = 0.25; sd = sqrt(((0.05)² + (0.05)²)/1) = 0.0707…
        assert!((base.mean - 0.25).abs() < 1e-12);
        assert!((base.sd - 0.05 * 2f64.sqrt()).abs() < 1e-12);
        assert_eq!((base.min, base.max, base.n), (0.2, 0.3, 2));
        let d_sup = lines[1].stats["abs_rel"];
        assert_eq!((d_sup.mean, d_sup.sd, d_sup.n), (0.12, 0.0, 1));
        // Best abs_rel mean: D sup 0.12 (D unsup 0.13, base 0.25); best a1: D sup 0.95.
        assert!((lines[2].stats["abs_rel"].mean - 0.13).abs() < 1e-12);
        assert!(lines[1].best.contains(&"abs_rel".to_string()));
        assert!(!lines[2].best.contains(&"abs_rel".to_string()));
        assert!(lines[1].best.contains(&"a1".to_string()));
        assert!(!lines[0].best.contains(&"abs_rel".to_string()));
        let md = summary_markdown(&lines);
        assert!(
            md.contains("| base | unsup | 2 | 0.2500 ± 0.0707 | — | — | — | 0.7500 ± 0.0707 |"),
            "{md}"
        );
        assert!(md.contains("**0.1200 ± 0.0000**"), "{md}");
    }
}
