//! Latency percentiles of a run that may never end, in bounded memory: a histogram of
//! logarithmic bins (1% wide, 1 us to about 20 min), so a p50/p99 is within 1% of the
//! sample's, whatever the number of samples.

use serde::{Deserialize, Serialize};

/// The smallest latency binned apart (smaller ones share the first bin), in nanoseconds.
const FLOOR_NS: f64 = 1e3;
/// Each bin is this much wider than the one before.
const GROWTH: f64 = 1.01;
/// Bins: up to 1e3 * 1.01^2100 ns, about 20 minutes (longer ones share the last bin).
const BINS: usize = 2100;

/// Counts of latencies by bin.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Vec<u64>,
    n: u64,
    max_ns: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: vec![0; BINS],
            n: 0,
            max_ns: 0,
        }
    }
}

/// What a run's summary says of a latency.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Samples.
    pub n: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

fn bin(ns: u64) -> usize {
    let x = (ns as f64).max(FLOOR_NS) / FLOOR_NS;
    ((x.ln() / GROWTH.ln()) as usize).min(BINS - 1)
}

/// The upper edge of bin `i`, in nanoseconds.
fn upper_ns(i: usize) -> f64 {
    FLOOR_NS * GROWTH.powi(i as i32 + 1)
}

impl Histogram {
    pub fn add(&mut self, ns: u64) {
        self.counts[bin(ns)] += 1;
        self.n += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// The nearest-rank `p`-th percentile (0 < p <= 100), as its bin's upper edge (never
    /// above the largest sample); `None` without samples.
    pub fn percentile_ns(&self, p: f64) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let rank = ((p / 100.0) * self.n as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        let i = self
            .counts
            .iter()
            .position(|&c| {
                seen += c;
                seen >= rank
            })
            .unwrap_or(BINS - 1);
        Some(upper_ns(i).min(self.max_ns as f64))
    }

    /// p50, p99 and the largest, for the summary; `None` without samples.
    pub fn percentiles(&self) -> Option<Percentiles> {
        let ms = |ns: f64| ns / 1e6;
        Some(Percentiles {
            n: self.n,
            p50_ms: ms(self.percentile_ns(50.0)?),
            p99_ms: ms(self.percentile_ns(99.0)?),
            max_ms: ms(self.max_ns as f64),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_within_one_percent_of_the_exact_ones() {
        let mut h = Histogram::default();
        assert!(h.percentiles().is_none());
        // 1..=1000 ms: p50 is 500 ms, p99 990 ms.
        for ms in 1..=1000u64 {
            h.add(ms * 1_000_000);
        }
        let p = h.percentiles().unwrap();
        assert_eq!(p.n, 1000);
        assert!((p.p50_ms / 500.0 - 1.0).abs() < 0.01, "{p:?}");
        assert!((p.p99_ms / 990.0 - 1.0).abs() < 0.01, "{p:?}");
        assert_eq!(p.max_ms, 1000.0);
        // Tiny and huge ones land in the end bins, never out of bounds.
        h.add(0);
        h.add(u64::MAX);
        assert_eq!(h.percentiles().unwrap().n, 1002);
        let mut one = Histogram::default();
        one.add(42_000_000);
        let p = one.percentiles().unwrap();
        assert!(p.p50_ms <= 42.0 && p.p50_ms > 41.5, "{p:?}");
    }
}
