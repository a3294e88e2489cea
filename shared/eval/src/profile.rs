//! `posepipe profile`: per-stage and per-hop latency from the traces the sink wrote.
//!
//! Each object line's trace holds the monotonic time at every point it passed. Between two
//! consecutive points it passed, the time is a *stage* (in -> out of one process: work, and
//! for jobs the wait for a free worker) or a *hop* (out of one process -> into the next:
//! iceoryx2 transfer plus the reader's polling and queueing). Reported as p50/p95/p99/max in
//! milliseconds with the sample count; throughput comes from `summary.json`.

use std::collections::BTreeMap;
use std::path::Path;

use posepipe_ipc::msg::Point;
use serde_json::Value;

/// Why traces could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path} line {line}: {source}")]
    Line {
        path: std::path::PathBuf,
        line: usize,
        source: serde_json::Error,
    },
}

/// One span's samples, milliseconds.
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    pub name: String,
    pub hop: bool,
    pub ms: Vec<f64>,
}

impl Span {
    /// Nearest-rank percentile of the sorted samples.
    pub fn percentile(&self, p: f64) -> f64 {
        let mut v = self.ms.clone();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            return f64::NAN;
        }
        let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
        v[rank.min(v.len()) - 1]
    }
}

fn is_in(p: Point) -> bool {
    matches!(
        p,
        Point::ClassifierIn | Point::WorkerIn | Point::RefinerIn | Point::SinkIn
    )
}

/// Spans from trace objects `{point_name: ns}`, in pipeline order; plus end to end.
pub fn spans(traces: &[Value]) -> Vec<Span> {
    let mut by_name: BTreeMap<(usize, String), Span> = BTreeMap::new();
    for t in traces {
        let present: Vec<(Point, u64)> = Point::ALL
            .iter()
            .filter_map(|p| t.get(p.name()).and_then(Value::as_u64).map(|ns| (*p, ns)))
            .collect();
        for w in present.windows(2) {
            let ((a, ta), (b, tb)) = (w[0], w[1]);
            if a == Point::Capture && b == Point::SourceSent {
                continue;
            }
            let name = format!("{} -> {}", a.name(), b.name());
            by_name
                .entry((a as usize * 16 + b as usize, name.clone()))
                .or_insert_with(|| Span {
                    name,
                    hop: is_in(b),
                    ms: Vec::new(),
                })
                .ms
                .push(tb.saturating_sub(ta) as f64 / 1e6);
        }
        if let (Some(first), Some(last)) = (present.first(), present.last()) {
            if last.0 == Point::SinkIn {
                by_name
                    .entry((usize::MAX, "end to end (capture -> sink)".into()))
                    .or_insert_with(|| Span {
                        name: "end to end (capture -> sink)".into(),
                        hop: false,
                        ms: Vec::new(),
                    })
                    .ms
                    .push(last.1.saturating_sub(first.1) as f64 / 1e6);
            }
        }
    }
    by_name.into_values().collect()
}

/// Reads the object lines of `results.jsonl` of a sink folder (or the file itself).
pub fn read_records(path: &Path) -> Result<Vec<Value>, ProfileError> {
    let file = if path.is_dir() {
        path.join("results.jsonl")
    } else {
        path.to_owned()
    };
    let text = std::fs::read_to_string(&file).map_err(|source| ProfileError::Io {
        path: file.clone(),
        source,
    })?;
    text.lines()
        .enumerate()
        .map(|(i, line)| {
            serde_json::from_str(line).map_err(|source| ProfileError::Line {
                path: file.clone(),
                line: i + 1,
                source,
            })
        })
        .collect()
}

/// The traces of [`read_records`].
pub fn read_traces(path: &Path) -> Result<Vec<Value>, ProfileError> {
    Ok(read_records(path)?
        .into_iter()
        .filter_map(|mut v| v.get_mut("trace").map(Value::take))
        .collect())
}

/// The table `posepipe profile` prints.
pub fn table(spans: &[Span]) -> String {
    let mut s = format!(
        "{:40} {:>5} {:>6} {:>9} {:>9} {:>9} {:>9}\n",
        "span (ms)", "kind", "n", "p50", "p95", "p99", "max"
    );
    for sp in spans {
        s += &format!(
            "{:40} {:>5} {:>6} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
            sp.name,
            if sp.hop { "hop" } else { "stage" },
            sp.ms.len(),
            sp.percentile(50.0),
            sp.percentile(95.0),
            sp.percentile(99.0),
            sp.percentile(100.0)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn spans_and_percentiles_of_known_traces() {
        let traces: Vec<Value> = (1..=100u64)
            .map(|i| {
                json!({"capture": 0u64, "source_sent": 0u64, "classifier_in": 1_000_000 * i,
                       "classifier_out": 1_000_000 * i + 500_000, "sink_in": 1_000_000 * i + 600_000})
            })
            .collect();
        let s = spans(&traces);
        let hop = s
            .iter()
            .find(|s| s.name == "source_sent -> classifier_in")
            .unwrap();
        assert!(hop.hop);
        assert_eq!(hop.percentile(50.0), 50.0);
        assert_eq!(hop.percentile(99.0), 99.0);
        assert_eq!(hop.percentile(100.0), 100.0);
        let stage = s
            .iter()
            .find(|s| s.name == "classifier_in -> classifier_out")
            .unwrap();
        assert!(!stage.hop && stage.ms.iter().all(|m| (*m - 0.5).abs() < 1e-9));
        let e2e = s.iter().find(|s| s.name.starts_with("end to end")).unwrap();
        assert_eq!(e2e.percentile(100.0), 100.6);
    }
}
