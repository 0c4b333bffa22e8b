//! How many samples of a split were skipped, and why.

use std::collections::BTreeMap;
use std::fmt;

use super::error::DataError;

/// The outcome of a pass over a split: kept samples and skipped ones grouped by reason.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkipReport {
    /// Lines looked at.
    pub total: usize,
    /// Lines kept.
    pub kept: usize,
    /// For each reason category: how many lines, and the first error's full message.
    pub skipped: BTreeMap<String, (usize, String)>,
}

impl SkipReport {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn keep(&mut self) {
        self.total += 1;
        self.kept += 1;
    }

    pub fn skip(&mut self, err: &DataError) {
        self.total += 1;
        let entry = self
            .skipped
            .entry(err.category().to_string())
            .or_insert_with(|| (0, err.to_string()));
        entry.0 += 1;
    }

    pub fn skipped_count(&self) -> usize {
        self.total - self.kept
    }

    /// Logs the report: a warning when anything was skipped, else an info line.
    pub fn log(&self, what: &str) {
        if self.skipped_count() == 0 {
            tracing::info!("{what}: all {} samples usable", self.total);
        } else {
            tracing::warn!("{what}: {self}");
        }
    }
}

impl fmt::Display for SkipReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} of {} samples usable, {} skipped",
            self.kept,
            self.total,
            self.skipped_count()
        )?;
        for (reason, (count, example)) in &self.skipped {
            write!(f, "; {count} × {reason} (e.g. {example})")?;
        }
        Ok(())
    }
}
