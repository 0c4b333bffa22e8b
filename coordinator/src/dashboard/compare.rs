//! The comparison of several jobs (an ablation): one row of final metrics per job — the test evaluation of its
//! final branch, or its newest validation when it has no test yet — with the best value of each column marked.
//! The final branch is the unsup one when the job trains it (the paper takes the unsup network as the final
//! model), else sup; a caller may ask for one branch instead.

use crate::store::records::{EvalRecord, EvalSplit, JobRecord};
use crate::sweep::spec::{summarise, MemberResult, SummaryLine};
use mdd_common::metrics::{DEPTH_METRIC_LOWER_IS_BETTER, DEPTH_METRIC_NAMES};
use mdd_common::spec::Branch;
use serde::Serialize;
use std::collections::BTreeMap;

/// The metric columns, in order, and whether lower is better: the depth metrics, then the uncertainty's
/// AUSE and AURG. The pages take them from the JSON API.
pub fn columns() -> Vec<(&'static str, bool)> {
    DEPTH_METRIC_NAMES
        .into_iter()
        .zip(DEPTH_METRIC_LOWER_IS_BETTER)
        .chain([("ause", true), ("aurg", false)])
        .collect()
}

/// Which branch's metrics a row shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BranchChoice {
    /// unsup when the job has it, else sup.
    Final,
    Only(Branch),
}

impl std::str::FromStr for BranchChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "" | "final" => Ok(BranchChoice::Final),
            other => other
                .parse::<Branch>()
                .map(BranchChoice::Only)
                .map_err(|_| format!("branch '{other}': expected final, sup or unsup")),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareRow {
    pub job_id: String,
    pub name: String,
    pub kind: &'static str,
    pub state: &'static str,
    /// The branch shown; `None` when the job does not train the asked-for branch.
    pub branch: Option<Branch>,
    /// "test" or "val"; `None` when the branch has no evaluation yet.
    pub split: Option<&'static str>,
    pub step: Option<u64>,
    pub metrics: BTreeMap<String, f64>,
    /// Columns in which this row holds the best value.
    pub best: Vec<&'static str>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// (metric, lower is better).
    pub columns: Vec<(&'static str, bool)>,
    pub rows: Vec<CompareRow>,
    /// For a sweep: per row and branch, mean ± sd over seeds (test, else newest validation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<Vec<SummaryLine>>,
    /// Every sweep the coordinator knows, for the page's picker.
    pub sweeps: Vec<String>,
}

/// A sweep's jobs grouped by row and branch: each branch's test evaluation (its newest validation while it
/// has none), mean ± sd over seeds. Rows in submission order.
pub fn sweep_summary(jobs: &[JobRecord]) -> Vec<SummaryLine> {
    let mut order: Vec<&JobRecord> = jobs.iter().filter(|j| j.sweep.is_some()).collect();
    order.sort_by(|a, b| a.id.cmp(&b.id));
    let mut rows: Vec<String> = Vec::new();
    let mut results = Vec::new();
    for j in order {
        let m = j.sweep.as_ref().expect("filtered on sweep");
        if !rows.contains(&m.row) {
            rows.push(m.row.clone());
        }
        for &b in j.branches() {
            if let Some(e) = j.test.get(b).or_else(|| j.last_val.get(b)) {
                results.push(MemberResult {
                    row: m.row.clone(),
                    seed: m.seed,
                    branch: b.as_str().to_string(),
                    metrics: e.metrics.clone().into_iter().collect(),
                });
            }
        }
    }
    summarise(&rows, &results)
}

/// The branch a row of `job` shows.
fn pick_branch(job: &JobRecord, choice: BranchChoice) -> Option<Branch> {
    let branches = job.branches();
    match choice {
        BranchChoice::Only(b) => branches.contains(&b).then_some(b),
        BranchChoice::Final => branches
            .iter()
            .copied()
            .find(|b| *b == Branch::Unsup)
            .or_else(|| branches.first().copied()),
    }
}

fn row_of(job: &JobRecord, choice: BranchChoice) -> CompareRow {
    let branch = pick_branch(job, choice);
    let eval: Option<&EvalRecord> =
        branch.and_then(|b| job.test.get(b).or_else(|| job.last_val.get(b)));
    CompareRow {
        job_id: job.id.clone(),
        name: job.name.clone(),
        kind: job.kind.as_str(),
        state: job.state.as_str(),
        branch,
        split: eval.map(|e| match e.split {
            EvalSplit::Test => "test",
            EvalSplit::Val => "val",
        }),
        step: eval.map(|e| e.step),
        metrics: eval
            .map(|e| {
                e.metrics
                    .iter()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(k, v)| (k.clone(), *v))
                    .collect()
            })
            .unwrap_or_default(),
        best: vec![],
    }
}

/// One row per job, in the order given, with the best of each column marked (every row that ties it).
pub fn compare(jobs: &[JobRecord], choice: BranchChoice) -> Comparison {
    let mut rows: Vec<CompareRow> = jobs.iter().map(|j| row_of(j, choice)).collect();
    let columns = columns();
    for &(name, lower_better) in &columns {
        let values = rows.iter().filter_map(|r| r.metrics.get(name).copied());
        let best = if lower_better {
            values.reduce(f64::min)
        } else {
            values.reduce(f64::max)
        };
        if let Some(best) = best {
            for r in &mut rows {
                if r.metrics.get(name) == Some(&best) {
                    r.best.push(name);
                }
            }
        }
    }
    Comparison {
        columns,
        rows,
        summary: None,
        sweeps: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::records::{JobState, PerBranch};
    use mdd_common::spec::JobKind;

    fn eval(branch: Branch, split: EvalSplit, step: u64, m: &[(&str, f64)]) -> EvalRecord {
        EvalRecord {
            job_id: String::new(),
            branch,
            step,
            split,
            metrics: m.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            images: 10,
            at_ms: 0,
        }
    }

    fn job(id: &str, kind: JobKind) -> JobRecord {
        JobRecord {
            id: id.into(),
            name: format!("{id}-name"),
            kind,
            spec_toml: String::new(),
            steps_total: 10,
            state: JobState::Succeeded,
            message: String::new(),
            created_ms: 0,
            updated_ms: 0,
            generation: 1,
            runs: vec![],
            exchanges: 0,
            progress: PerBranch::default(),
            last_val: PerBranch::default(),
            test: PerBranch::default(),
            sweep: None,
        }
    }

    #[test]
    fn the_columns_are_the_depth_metrics_then_the_uncertainty_ones() {
        let c = columns();
        let names: Vec<&str> = c.iter().map(|(n, _)| *n).collect();
        assert_eq!(names[..7], DEPTH_METRIC_NAMES);
        assert_eq!(names[7..], ["ause", "aurg"]);
        assert_eq!(c[3], ("rmse_log", true));
        assert_eq!(c[6], ("a3", false));
        assert_eq!(c[8], ("aurg", false));
    }

    #[test]
    fn best_values_are_the_lowest_errors_and_highest_accuracies() {
        // Mutual: test of unsup (abs_rel .10, a1 .88); its sup test is better but not the final model.
        let mut mutual = job("job-1", JobKind::Mutual);
        mutual.test.set(
            Branch::Unsup,
            eval(
                Branch::Unsup,
                EvalSplit::Test,
                10,
                &[("abs_rel", 0.10), ("a1", 0.88), ("ause", 0.02)],
            ),
        );
        mutual.test.set(
            Branch::Sup,
            eval(
                Branch::Sup,
                EvalSplit::Test,
                10,
                &[("abs_rel", 0.05), ("a1", 0.95)],
            ),
        );
        // Monodepth2 baseline, still running: newest validation (abs_rel .12, a1 .90).
        let mut unsup = job("job-2", JobKind::UnsupOnly);
        unsup.last_val.set(
            Branch::Unsup,
            eval(
                Branch::Unsup,
                EvalSplit::Val,
                6,
                &[("abs_rel", 0.12), ("a1", 0.90), ("ause", f64::NAN)],
            ),
        );
        // Supervised only: its final branch is sup; no evaluation yet.
        let sup = job("job-3", JobKind::SupOnly);
        let c = compare(&[mutual.clone(), unsup, sup.clone()], BranchChoice::Final);
        assert_eq!(c.rows.len(), 3);
        let r = &c.rows;
        assert_eq!(
            (r[0].branch, r[0].split, r[0].step),
            (Some(Branch::Unsup), Some("test"), Some(10))
        );
        assert_eq!((r[1].split, r[1].step), (Some("val"), Some(6)));
        assert_eq!((r[2].branch, r[2].split), (Some(Branch::Sup), None));
        // abs_rel: 0.10 < 0.12 → job-1; a1: 0.90 > 0.88 → job-2; ause: only job-1 has a finite one.
        assert_eq!(r[0].best, vec!["abs_rel", "ause"]);
        assert_eq!(r[1].best, vec!["a1"]);
        assert!(r[2].best.is_empty());
        assert!(!r[1].metrics.contains_key("ause"), "NaN is no value");

        // Asking for sup: job-1 shows its sup test and wins both; job-2 has no sup branch.
        let c = compare(
            &[mutual, job("job-2", JobKind::UnsupOnly), sup],
            BranchChoice::Only(Branch::Sup),
        );
        assert_eq!(c.rows[0].best, vec!["abs_rel", "a1"]);
        assert_eq!(c.rows[1].branch, None);
        assert_eq!(c.rows[2].branch, Some(Branch::Sup));
    }

    #[test]
    fn ties_mark_every_row_and_choices_parse() {
        let mut a = job("a", JobKind::UnsupOnly);
        let mut b = job("b", JobKind::UnsupOnly);
        for j in [&mut a, &mut b] {
            j.test.set(
                Branch::Unsup,
                eval(Branch::Unsup, EvalSplit::Test, 10, &[("rmse", 4.0)]),
            );
        }
        let c = compare(&[a, b], BranchChoice::Final);
        assert!(c.rows.iter().all(|r| r.best == vec!["rmse"]));
        assert_eq!("".parse::<BranchChoice>(), Ok(BranchChoice::Final));
        assert_eq!(
            "sup".parse::<BranchChoice>(),
            Ok(BranchChoice::Only(Branch::Sup))
        );
        assert!("both".parse::<BranchChoice>().unwrap_err().contains("both"));
    }
}
