//! The results of a sweep, from the job statuses a coordinator lists: per row and branch, each metric's mean ±
//! sd over seeds (test evaluation, or the newest validation with `--split val`), the jobs' states and the
//! sweep's wall time. `coordinator report` prints it; `coordinator sweep` prints it when the sweep ends.

use crate::commands::client::{branch_name, state_name};
use crate::sweep::spec::{summarise, summary_markdown, MemberResult, SummaryLine};
use mdd_api::pb;
use serde::Serialize;
use std::collections::BTreeMap;

/// Which evaluation of each branch a report uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// The final evaluation on the held-out test list (what tables report).
    Test,
    /// The newest evaluation on the validation list (what hyperparameters are chosen on).
    Val,
}

#[derive(Serialize, Clone, Debug)]
pub struct SweepReport {
    pub sweep: String,
    pub split: Split,
    pub jobs: usize,
    /// Jobs per state.
    pub states: BTreeMap<String, usize>,
    /// From the first job's submission to the last job's last update, seconds.
    pub wall_s: f64,
    /// Row names in submission order.
    pub rows: Vec<String>,
    pub lines: Vec<SummaryLine>,
    /// Jobs whose branch has no evaluation of the asked-for split (job id and branch).
    pub missing: Vec<String>,
}

impl SweepReport {
    /// Build the report of `sweep` from a job listing; `None` when no job belongs to it.
    pub fn build(sweep: &str, jobs: &[pb::JobStatus], split: Split) -> Option<SweepReport> {
        let mine: Vec<&pb::JobStatus> = jobs
            .iter()
            .filter(|j| j.sweep.as_ref().is_some_and(|m| m.sweep == sweep))
            .collect();
        if mine.is_empty() {
            return None;
        }
        let mut rows: Vec<String> = Vec::new();
        let mut states: BTreeMap<String, usize> = BTreeMap::new();
        let mut results = Vec::new();
        let mut missing = Vec::new();
        for j in &mine {
            let m = j.sweep.as_ref().expect("filtered on sweep");
            if !rows.contains(&m.row) {
                rows.push(m.row.clone());
            }
            *states.entry(state_name(j.state).to_string()).or_default() += 1;
            for b in &j.branches {
                let eval = match split {
                    Split::Test => b.test.as_ref(),
                    Split::Val => b.last_val.as_ref(),
                };
                match eval {
                    Some(e) => results.push(MemberResult {
                        row: m.row.clone(),
                        seed: m.seed,
                        branch: branch_name(b.branch).to_string(),
                        metrics: e.metrics.iter().map(|(k, v)| (k.clone(), *v)).collect(),
                    }),
                    None => missing.push(format!("{} ({})", j.job_id, branch_name(b.branch))),
                }
            }
        }
        let first = mine.iter().map(|j| j.created_unix_ms).min().unwrap_or(0);
        let last = mine.iter().map(|j| j.updated_unix_ms).max().unwrap_or(0);
        let lines = summarise(&rows, &results);
        Some(SweepReport {
            sweep: sweep.to_string(),
            split,
            jobs: mine.len(),
            states,
            wall_s: (last - first).max(0) as f64 / 1000.0,
            rows,
            lines,
            missing,
        })
    }

    /// Markdown: a heading line, the table, and what is missing.
    pub fn markdown(&self) -> String {
        let states: Vec<String> = self
            .states
            .iter()
            .map(|(s, n)| format!("{n} {s}"))
            .collect();
        let mut out = format!(
            "Sweep `{}`: {} jobs ({}), {:.1} min wall time; {} metrics, mean ± sd over seeds, best mean in bold.\n\n",
            self.sweep,
            self.jobs,
            states.join(", "),
            self.wall_s / 60.0,
            match self.split {
                Split::Test => "test",
                Split::Val => "validation",
            }
        );
        out.push_str(&summary_markdown(&self.lines));
        if !self.missing.is_empty() {
            out.push_str(&format!(
                "\nNo {} evaluation yet: {}\n",
                match self.split {
                    Split::Test => "test",
                    Split::Val => "validation",
                },
                self.missing.join(", ")
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(id: &str, row: &str, seed: u64, branches: &[(pb::Branch, f64)]) -> pb::JobStatus {
        pb::JobStatus {
            job_id: id.into(),
            state: pb::JobState::Succeeded as i32,
            created_unix_ms: 1_000,
            updated_unix_ms: 61_000,
            sweep: Some(pb::SweepMember {
                sweep: "s".into(),
                row: row.into(),
                seed,
            }),
            branches: branches
                .iter()
                .map(|(b, abs_rel)| pb::BranchStatus {
                    branch: *b as i32,
                    test: Some(pb::EvalPoint {
                        metrics: [("abs_rel".to_string(), *abs_rel)].into_iter().collect(),
                        ..Default::default()
                    }),
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        }
    }

    #[test]
    fn groups_by_row_and_branch_in_submission_order() {
        let jobs = vec![
            status(
                "j1",
                "D",
                0,
                &[(pb::Branch::Sup, 0.2), (pb::Branch::Unsup, 0.3)],
            ),
            status("j2", "base", 0, &[(pb::Branch::Unsup, 0.4)]),
            status(
                "j3",
                "D",
                1,
                &[(pb::Branch::Sup, 0.4), (pb::Branch::Unsup, 0.5)],
            ),
            pb::JobStatus {
                job_id: "other".into(),
                ..Default::default()
            },
        ];
        let r = SweepReport::build("s", &jobs, Split::Test).unwrap();
        assert_eq!(r.jobs, 3);
        assert_eq!(r.rows, vec!["D".to_string(), "base".to_string()]);
        assert_eq!(r.lines.len(), 3);
        assert!((r.lines[0].stats["abs_rel"].mean - 0.3).abs() < 1e-12);
        assert_eq!(r.lines[1].branch, "unsup");
        assert!((r.lines[1].stats["abs_rel"].mean - 0.4).abs() < 1e-12);
        assert_eq!(r.wall_s, 60.0);
        assert_eq!(r.states["succeeded"], 3);
        assert!(r.missing.is_empty());
        let v = SweepReport::build("s", &jobs, Split::Val).unwrap();
        assert_eq!(v.missing.len(), 5);
        assert!(SweepReport::build("nope", &jobs, Split::Test).is_none());
        assert!(r.markdown().contains("3 jobs (3 succeeded), 1.0 min"));
    }

    #[test]
    fn the_markdown_table_has_each_row_and_branch_once() {
        // Two rows of mutual jobs over two seeds each, as `coordinator report` lists them.
        let both = [(pb::Branch::Sup, 0.2), (pb::Branch::Unsup, 0.3)];
        let jobs: Vec<pb::JobStatus> = [
            ("j1", "D", 1),
            ("j2", "D", 2),
            ("j3", "UT", 1),
            ("j4", "UT", 2),
        ]
        .iter()
        .map(|(id, row, seed)| status(id, row, *seed, &both))
        .collect();
        let md = SweepReport::build("s", &jobs, Split::Test)
            .unwrap()
            .markdown();
        let table: Vec<&str> = md.lines().filter(|l| l.starts_with("| ")).collect();
        assert_eq!(
            table
                .iter()
                .map(|l| l.split(" | ").take(3).collect::<Vec<_>>().join(" | "))
                .collect::<Vec<_>>(),
            [
                "| row | branch | seeds",
                "| D | sup | 2",
                "| D | unsup | 2",
                "| UT | sup | 2",
                "| UT | unsup | 2"
            ],
            "{md}"
        );
    }
}
