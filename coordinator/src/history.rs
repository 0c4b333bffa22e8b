//! A job's history as a table, for pandas, spreadsheets and terminals: the training points (one row per branch
//! and step; a column per loss term, then the learning rate and timings) and the evaluations (one row per
//! split, step and branch; a column per metric). `coordinator history` builds it from the gRPC history and
//! prints it as text or CSV; the dashboard builds it from the store and serves the CSV.

use crate::store::records::{EvalRecord, MetricRecord};
use mdd_api::pb;
use mdd_common::metrics::DEPTH_METRIC_NAMES;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

/// One training point, from the store or the wire.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingPoint {
    pub branch: String,
    pub step: u64,
    pub losses: BTreeMap<String, f64>,
    pub lr: f64,
    pub step_ms: f64,
    pub exchange_ms: f64,
    pub non_finite: bool,
    pub at_ms: i64,
}

/// One evaluation, from the store or the wire.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    pub branch: String,
    pub split: String,
    pub step: u64,
    pub metrics: BTreeMap<String, f64>,
    pub images: u32,
    pub at_ms: i64,
}

impl From<&MetricRecord> for TrainingPoint {
    fn from(m: &MetricRecord) -> Self {
        TrainingPoint {
            branch: m.branch.as_str().to_string(),
            step: m.step,
            losses: m.losses.clone(),
            lr: m.lr,
            step_ms: m.step_ms,
            exchange_ms: m.exchange_ms,
            non_finite: m.non_finite,
            at_ms: m.at_ms,
        }
    }
}

impl From<&pb::MetricPoint> for TrainingPoint {
    fn from(m: &pb::MetricPoint) -> Self {
        TrainingPoint {
            branch: crate::commands::client::branch_name(m.branch).to_string(),
            step: m.step,
            losses: m.losses.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            lr: m.lr,
            step_ms: m.step_ms,
            exchange_ms: m.exchange_ms,
            non_finite: m.non_finite,
            at_ms: m.at_unix_ms,
        }
    }
}

impl From<&EvalRecord> for Evaluation {
    fn from(e: &EvalRecord) -> Self {
        Evaluation {
            branch: e.branch.as_str().to_string(),
            split: e.split.as_str().to_string(),
            step: e.step,
            metrics: e.metrics.clone(),
            images: e.images,
            at_ms: e.at_ms,
        }
    }
}

impl From<&pb::EvalPoint> for Evaluation {
    fn from(e: &pb::EvalPoint) -> Self {
        Evaluation {
            branch: crate::commands::client::branch_name(e.branch).to_string(),
            split: e.split.clone(),
            step: e.step,
            metrics: e.metrics.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            images: e.images,
            at_ms: e.at_unix_ms,
        }
    }
}

/// One cell.
#[derive(Clone, Debug, PartialEq)]
pub enum Cell {
    Text(String),
    Int(i128),
    Real(f64),
    Empty,
}

/// A header and rows of cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<Cell>>,
}

/// sup before unsup, then anything else by name.
fn branch_order(b: &str) -> (u8, &str) {
    match b {
        "sup" => (0, b),
        "unsup" => (1, b),
        _ => (2, b),
    }
}

/// Every loss term that occurs: `total` first, then by name.
fn loss_columns(points: &[TrainingPoint]) -> Vec<String> {
    let all: BTreeSet<&String> = points.iter().flat_map(|p| p.losses.keys()).collect();
    let (mut out, rest): (Vec<&String>, Vec<&String>) =
        all.into_iter().partition(|k| k.as_str() == "total");
    out.extend(rest);
    out.into_iter().cloned().collect()
}

/// Every metric that occurs: Monodepth2's seven in their order, then the others by name.
fn metric_columns(evals: &[Evaluation]) -> Vec<String> {
    let all: BTreeSet<&String> = evals.iter().flat_map(|e| e.metrics.keys()).collect();
    let mut out: Vec<String> = DEPTH_METRIC_NAMES
        .iter()
        .filter(|k| all.iter().any(|a| a == *k))
        .map(|k| k.to_string())
        .collect();
    out.extend(
        all.into_iter()
            .filter(|k| !DEPTH_METRIC_NAMES.contains(&k.as_str()))
            .cloned(),
    );
    out
}

/// The training points by branch and step.
pub fn training(points: &[TrainingPoint]) -> Table {
    let terms = loss_columns(points);
    let mut header = vec!["branch".to_string(), "step".to_string()];
    header.extend(terms.iter().cloned());
    header.extend(
        ["lr", "step_ms", "exchange_ms", "non_finite", "at_unix_ms"]
            .iter()
            .map(|s| s.to_string()),
    );
    let mut sorted: Vec<&TrainingPoint> = points.iter().collect();
    sorted
        .sort_by(|a, b| (branch_order(&a.branch), a.step).cmp(&(branch_order(&b.branch), b.step)));
    let rows = sorted
        .into_iter()
        .map(|p| {
            let mut row = vec![Cell::Text(p.branch.clone()), Cell::Int(p.step.into())];
            row.extend(
                terms
                    .iter()
                    .map(|t| p.losses.get(t).map_or(Cell::Empty, |v| Cell::Real(*v))),
            );
            row.extend([
                Cell::Real(p.lr),
                Cell::Real(p.step_ms),
                Cell::Real(p.exchange_ms),
                Cell::Int(p.non_finite.into()),
                Cell::Int(p.at_ms.into()),
            ]);
            row
        })
        .collect();
    Table { header, rows }
}

/// The evaluations: validation before test, then by step and branch.
pub fn evaluations(evals: &[Evaluation]) -> Table {
    let metrics = metric_columns(evals);
    let mut header = vec![
        "split".to_string(),
        "step".to_string(),
        "branch".to_string(),
    ];
    header.extend(metrics.iter().cloned());
    header.extend(["images", "at_unix_ms"].iter().map(|s| s.to_string()));
    let split_order = |s: &str| match s {
        "val" => 0,
        "test" => 1,
        _ => 2,
    };
    let mut sorted: Vec<&Evaluation> = evals.iter().collect();
    sorted.sort_by(|a, b| {
        (split_order(&a.split), a.step, branch_order(&a.branch)).cmp(&(
            split_order(&b.split),
            b.step,
            branch_order(&b.branch),
        ))
    });
    let rows = sorted
        .into_iter()
        .map(|e| {
            let mut row = vec![
                Cell::Text(e.split.clone()),
                Cell::Int(e.step.into()),
                Cell::Text(e.branch.clone()),
            ];
            row.extend(
                metrics
                    .iter()
                    .map(|m| e.metrics.get(m).map_or(Cell::Empty, |v| Cell::Real(*v))),
            );
            row.extend([Cell::Int(e.images.into()), Cell::Int(e.at_ms.into())]);
            row
        })
        .collect();
    Table { header, rows }
}

/// A CSV field: quoted when it holds a comma, a quote or a line break (RFC 4180).
fn csv_field(out: &mut String, s: &str) {
    if s.contains([',', '"', '\n', '\r']) {
        out.push('"');
        out.push_str(&s.replace('"', "\"\""));
        out.push('"');
    } else {
        out.push_str(s);
    }
}

impl Cell {
    /// Exact: reals as the shortest text that reads back to the same number (`1e-5`, `NaN`, `inf`).
    fn exact(&self) -> String {
        match self {
            Cell::Text(s) => s.clone(),
            Cell::Int(i) => i.to_string(),
            Cell::Real(v) => format!("{v:?}"),
            Cell::Empty => String::new(),
        }
    }

    /// For people: reals to 4 significant digits.
    fn short(&self) -> String {
        match self {
            Cell::Real(v) if *v == 0.0 => "0".to_string(),
            Cell::Real(v) if v.is_finite() && (v.abs() < 1e-3 || v.abs() >= 1e6) => {
                format!("{v:.3e}")
            }
            Cell::Real(v) if v.is_finite() => {
                let decimals = (3.0 - v.abs().log10().floor()).clamp(0.0, 6.0) as usize;
                format!("{v:.decimals$}")
            }
            Cell::Empty => "-".to_string(),
            other => other.exact(),
        }
    }
}

impl Table {
    /// RFC 4180 CSV with a header row and CRLF line ends.
    pub fn csv(&self) -> String {
        let mut out = String::new();
        let line = |out: &mut String, cells: &mut dyn Iterator<Item = String>| {
            for (i, c) in cells.enumerate() {
                if i > 0 {
                    out.push(',');
                }
                csv_field(out, &c);
            }
            out.push_str("\r\n");
        };
        line(&mut out, &mut self.header.iter().cloned());
        for r in &self.rows {
            line(&mut out, &mut r.iter().map(Cell::exact));
        }
        out
    }

    /// Aligned columns for a terminal.
    pub fn text(&self) -> String {
        let cells: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| r.iter().map(Cell::short).collect())
            .collect();
        let widths: Vec<usize> = (0..self.header.len())
            .map(|i| {
                cells
                    .iter()
                    .map(|r| r[i].chars().count())
                    .chain([self.header[i].chars().count()])
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let mut out = String::new();
        let mut line = |row: &[String]| {
            let parts: Vec<String> = row
                .iter()
                .zip(&widths)
                .enumerate()
                .map(|(i, (c, w))| {
                    // Names left-aligned, numbers right-aligned.
                    if i == 0 || (self.header[i] == "branch") || (self.header[i] == "split") {
                        format!("{c:<w$}")
                    } else {
                        format!("{c:>w$}")
                    }
                })
                .collect();
            let _ = writeln!(out, "{}", parts.join("  ").trim_end());
        };
        line(&self.header);
        for r in &cells {
            line(r);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(branch: &str, step: u64, losses: &[(&str, f64)]) -> TrainingPoint {
        TrainingPoint {
            branch: branch.into(),
            step,
            losses: losses.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            lr: 1e-4,
            step_ms: 812.5,
            exchange_ms: 0.25,
            non_finite: false,
            at_ms: 1_700_000_000_000,
        }
    }

    #[test]
    fn training_points_are_one_row_per_branch_and_step_with_every_term() {
        let points = [
            point("unsup", 0, &[("total", 0.5), ("L_U,u", 0.4)]),
            point("sup", 1, &[("total", 2.0), ("L_S,u", -1.25)]),
            point("sup", 0, &[("total", f64::NAN), ("L_S,u", 1e-20)]),
        ];
        let t = training(&points);
        assert_eq!(
            t.header,
            [
                "branch",
                "step",
                "total",
                "L_S,u",
                "L_U,u",
                "lr",
                "step_ms",
                "exchange_ms",
                "non_finite",
                "at_unix_ms"
            ]
        );
        let csv = t.csv();
        let lines: Vec<&str> = csv.split("\r\n").collect();
        // The term with a comma in its name is quoted; a term a branch lacks is empty; reals read back exactly.
        assert_eq!(
            lines[0],
            "branch,step,total,\"L_S,u\",\"L_U,u\",lr,step_ms,exchange_ms,non_finite,at_unix_ms"
        );
        assert_eq!(
            lines[1],
            "sup,0,NaN,1e-20,,0.0001,812.5,0.25,0,1700000000000"
        );
        assert_eq!(
            lines[2],
            "sup,1,2.0,-1.25,,0.0001,812.5,0.25,0,1700000000000"
        );
        assert_eq!(
            lines[3],
            "unsup,0,0.5,,0.4,0.0001,812.5,0.25,0,1700000000000"
        );
        assert_eq!((lines.len(), lines[4]), (5, ""));
        let text = t.text();
        let head: Vec<&str> = text.lines().next().unwrap().split_whitespace().collect();
        assert_eq!(head[..3], ["branch", "step", "total"], "{text}");
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(text.contains("0.5000"), "{text}");
        assert!(
            text.contains("1.000e-20") && text.contains("812.5"),
            "{text}"
        );
    }

    #[test]
    fn evaluations_put_validation_first_and_depth_metrics_in_monodepth2_order() {
        let e = |split: &str, step, branch: &str| Evaluation {
            branch: branch.into(),
            split: split.into(),
            step,
            metrics: [("ause", 0.05), ("a1", 0.8), ("abs_rel", 0.1)]
                .iter()
                .map(|(k, v)| (k.to_string(), *v))
                .collect(),
            images: 697,
            at_ms: 5,
        };
        let t = evaluations(&[
            e("test", 8, "unsup"),
            e("val", 8, "sup"),
            e("val", 0, "unsup"),
        ]);
        assert_eq!(
            t.header,
            [
                "split",
                "step",
                "branch",
                "abs_rel",
                "a1",
                "ause",
                "images",
                "at_unix_ms"
            ]
        );
        let csv = t.csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[1], "val,0,unsup,0.1,0.8,0.05,697,5");
        assert_eq!(lines[2], "val,8,sup,0.1,0.8,0.05,697,5");
        assert_eq!(lines[3], "test,8,unsup,0.1,0.8,0.05,697,5");
    }

    #[test]
    fn csv_fields_with_quotes_and_line_breaks_are_quoted() {
        let mut out = String::new();
        csv_field(&mut out, "a \"b\"\nc");
        assert_eq!(out, "\"a \"\"b\"\"\nc\"");
        let mut plain = String::new();
        csv_field(&mut plain, "total");
        assert_eq!(plain, "total");
    }
}
