//! A writer of the Prometheus text exposition format (version 0.0.4): `# HELP` and `# TYPE` once per metric
//! family, then its samples with escaped label values. A family without samples is left out (as Prometheus'
//! own client libraries do for label vectors with no children).

use crate::state::histogram::HistogramSnapshot;
use std::fmt::Write;

/// The content type of the text format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

#[derive(Default)]
pub struct Exposition {
    out: String,
    /// The header of the family begun last, until its first sample.
    header: Option<String>,
}

/// A label value with `\`, `"` and newlines escaped.
fn escape(v: &str) -> String {
    let mut s = String::with_capacity(v.len());
    for c in v.chars() {
        match c {
            '\\' => s.push_str("\\\\"),
            '"' => s.push_str("\\\""),
            '\n' => s.push_str("\\n"),
            c => s.push(c),
        }
    }
    s
}

/// A sample value: Prometheus spells the non-finite ones `NaN`, `+Inf`, `-Inf`.
fn value(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{v}")
    }
}

fn labels(pairs: &[(&str, &str)]) -> String {
    if pairs.is_empty() {
        return String::new();
    }
    let inner: Vec<String> = pairs
        .iter()
        .map(|(k, v)| format!("{k}=\"{}\"", escape(v)))
        .collect();
    format!("{{{}}}", inner.join(","))
}

impl Exposition {
    /// Start a family: `kind` is gauge, counter or histogram.
    pub fn family(&mut self, name: &str, kind: &str, help: &str) {
        let help = help.replace('\\', "\\\\").replace('\n', "\\n");
        self.header = Some(format!("# HELP {name} {help}\n# TYPE {name} {kind}\n"));
    }

    pub fn sample(&mut self, name: &str, label_pairs: &[(&str, &str)], v: f64) {
        if let Some(header) = self.header.take() {
            self.out.push_str(&header);
        }
        let _ = writeln!(self.out, "{name}{} {}", labels(label_pairs), value(v));
    }

    /// The `_bucket`, `_sum` and `_count` samples of a histogram family.
    pub fn histogram(&mut self, name: &str, label_pairs: &[(&str, &str)], h: &HistogramSnapshot) {
        for (le, n) in &h.buckets {
            let le = value(*le);
            let mut with_le: Vec<(&str, &str)> = label_pairs.to_vec();
            with_le.push(("le", &le));
            self.sample(&format!("{name}_bucket"), &with_le, *n as f64);
        }
        self.sample(&format!("{name}_sum"), label_pairs, h.sum);
        self.sample(&format!("{name}_count"), label_pairs, h.count as f64);
    }

    pub fn finish(self) -> String {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::histogram::Histogram;

    #[test]
    fn families_samples_and_escapes() {
        let mut e = Exposition::default();
        e.family("mdd_job_loss", "gauge", "Latest loss.");
        e.sample(
            "mdd_job_loss",
            &[("term", "L_S,u'"), ("name", "a \"b\"\\\n")],
            0.5,
        );
        e.sample("mdd_up", &[], f64::NAN);
        e.family("mdd_empty", "gauge", "No samples: not written.");
        let text = e.finish();
        assert_eq!(
            text,
            "# HELP mdd_job_loss Latest loss.\n# TYPE mdd_job_loss gauge\n\
             mdd_job_loss{term=\"L_S,u'\",name=\"a \\\"b\\\"\\\\\\n\"} 0.5\nmdd_up NaN\n"
        );
    }

    #[test]
    fn histograms_end_with_inf_sum_and_count() {
        let h = Histogram::new(vec![0.5]);
        h.observe(0.25);
        h.observe(2.0);
        let mut e = Exposition::default();
        e.histogram("lat", &[], &h.snapshot());
        assert_eq!(
            e.finish(),
            "lat_bucket{le=\"0.5\"} 1\nlat_bucket{le=\"+Inf\"} 2\nlat_sum 2.25\nlat_count 2\n"
        );
    }
}
