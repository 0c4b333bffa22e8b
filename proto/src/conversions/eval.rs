//! An evaluation's scalars as they travel (`EvalPoint.metrics`): the depth metrics under their names
//! (`mdd_common::metrics::DEPTH_METRIC_NAMES`), and the uncertainty's AUSE / AURG when a branch has them.

use mdd_common::metrics::DepthMetrics;
use std::collections::HashMap;

/// The metrics map of an `EvalPoint`.
pub fn eval_metrics(
    depth: &DepthMetrics,
    ause: Option<f64>,
    aurg: Option<f64>,
) -> HashMap<String, f64> {
    depth
        .named()
        .chain(ause.map(|v| ("ause", v)))
        .chain(aurg.map(|v| ("aurg", v)))
        .map(|(k, v)| (k.to_string(), v))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mdd_common::metrics::DEPTH_METRIC_NAMES;

    #[test]
    fn the_depth_metrics_travel_under_their_names() {
        let m = DepthMetrics::from_array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]);
        let map = eval_metrics(&m, Some(0.05), None);
        assert_eq!(map.len(), 8);
        for (name, v) in DEPTH_METRIC_NAMES.into_iter().zip(m.to_array()) {
            assert_eq!(map[name], v, "{name}");
        }
        assert_eq!(map["ause"], 0.05);
        assert!(!map.contains_key("aurg"));
    }
}
