//! The range of every numeric key of the launch config, checked in one place: [`check`] runs in
//! `Config::load`, so `posepipe launch --dry-run` and every process refuse the same values
//! with the same message (`refine.turns.step_deg must be in [1, 180] or 0 (off), got 1e-9`).
//! The ranges keep each stage finite: a period the clock can hold, a turn list that fits in
//! memory, a RANSAC that ends, a queue that passes something.

/// What a key may hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    /// `[lo, hi]`.
    In(f64, f64),
    /// `(lo, hi]`: sizes, scales and focal lengths, which must be above `lo`.
    Above(f64, f64),
    /// 0 (off, or no limit) or `[lo, hi]`.
    OffOr(f64, f64),
}

impl Range {
    pub fn contains(self, x: f64) -> bool {
        match self {
            Range::In(lo, hi) => (lo..=hi).contains(&x),
            Range::Above(lo, hi) => x > lo && x <= hi,
            Range::OffOr(lo, hi) => x == 0.0 || (lo..=hi).contains(&x),
        }
    }
}

impl std::fmt::Display for Range {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Range::In(lo, hi) => write!(f, "in [{lo}, {hi}]"),
            Range::Above(lo, hi) => write!(f, "in ({lo}, {hi}]"),
            Range::OffOr(lo, hi) => write!(f, "in [{lo}, {hi}] or 0 (off)"),
        }
    }
}

const ID: Range = Range::In(0.0, u32::MAX as f64);
const SEED: Range = Range::In(0.0, i64::MAX as f64);
const METRES: Range = Range::Above(0.0, 10.0);
const RATIO: Range = Range::In(0.0, 1.0);
/// One hour, in milliseconds.
const HOUR_MS: f64 = 3_600_000.0;

/// Every numeric key with its range; `*` stands for any one key (the queues). The unit test
/// `every_numeric_key_has_a_range` walks the config and fails on a key missing here.
pub const RANGES: &[(&str, Range)] = &[
    // The period 1/fps must be a duration the clock holds (1e-300 panicked the source).
    ("source.fps", Range::OffOr(0.001, 1000.0)),
    ("source.loops", ID),
    ("source.start_frame", ID),
    ("source.max_frames", ID),
    ("source.camera.fx", Range::Above(0.0, 1e5)),
    ("source.camera.fy", Range::Above(0.0, 1e5)),
    ("source.camera.cx", Range::In(-1e5, 1e5)),
    ("source.camera.cy", Range::In(-1e5, 1e5)),
    ("source.camera.depth_scale_m", Range::Above(0.0, 1.0)),
    ("detector.depth.sample_stride", Range::In(1.0, 64.0)),
    ("detector.depth.plane_iterations", Range::In(1.0, 1e6)),
    ("detector.depth.plane_distance_m", METRES),
    ("detector.depth.max_tilt_deg", Range::In(0.0, 90.0)),
    ("detector.depth.margin_m", Range::In(0.0, 10.0)),
    ("detector.depth.max_height_m", METRES),
    ("detector.depth.extent_margin_m", Range::In(0.0, 10.0)),
    ("detector.depth.continuity_m", METRES),
    ("detector.depth.continuity_rel", RATIO),
    ("detector.depth.min_points", Range::In(1.0, 1e7)),
    ("detector.depth.min_size_m", Range::In(0.0, 10.0)),
    ("detector.depth.max_size_m", METRES),
    ("detector.depth.merge_overlap", Range::In(0.0, 10.0)),
    ("detector.depth.merge_gap_m", Range::In(0.0, 10.0)),
    ("detector.depth.merge_growth", Range::In(1.0, 10.0)),
    ("detector.depth.top_face_m", Range::In(0.0, 10.0)),
    ("detector.depth.top_face_gap_m", Range::In(0.0, 10.0)),
    ("detector.depth.support_m", METRES),
    (
        "detector.depth.attached_above_m",
        Range::In(0.0, f64::INFINITY),
    ),
    ("detector.depth.crease_arm_px", Range::In(0.0, 256.0)),
    ("detector.depth.crease_depth", Range::Above(0.0, 100.0)),
    ("detector.depth.bridge_px", Range::In(0.0, 64.0)),
    ("detector.depth.seed", SEED),
    ("classifier.threads", Range::In(1.0, 256.0)),
    ("classifier.min_score", RATIO),
    ("prepare.voxel_m", Range::Above(0.0, 1.0)),
    ("prepare.normal_radius_m", Range::Above(0.0, 1.0)),
    ("prepare.fpfh_radius_m", Range::Above(0.0, 1.0)),
    ("prepare.min_points", Range::In(0.0, 1e7)),
    ("coarse.workers", Range::In(0.0, 64.0)),
    ("coarse.seed", SEED),
    ("coarse.every_n_frames", Range::In(1.0, 1e6)),
    ("coarse.every_ms", Range::In(0.0, HOUR_MS)),
    ("coarse.verify_below", RATIO),
    (
        "coarse.verify_runners_up",
        Range::In(0.0, posepipe_ipc::msg::RUNNERS_UP as f64),
    ),
    ("coarse.ransac.max_correspondence_m", Range::Above(0.0, 1.0)),
    ("coarse.ransac.edge_length_ratio", RATIO),
    // The paper's budget is 4M draws; a confidence above 1 never lets RANSAC stop early.
    ("coarse.ransac.max_iterations", Range::In(1.0, 1e7)),
    ("coarse.ransac.confidence", RATIO),
    ("coarse.ransac.max_validation", Range::In(1.0, 1e7)),
    ("coarse.ransac.min_inliers", Range::In(3.0, 1e6)),
    (
        "coarse.ransac.candidates",
        Range::In(1.0, posepipe_ipc::msg::MAX_CANDIDATES as f64),
    ),
    ("coarse.fgr.max_correspondence_m", Range::Above(0.0, 1.0)),
    ("coarse.fgr.division_factor", Range::Above(1.0, 100.0)),
    ("coarse.fgr.iterations", Range::In(1.0, 1e5)),
    ("coarse.fgr.tuple_scale", Range::Above(0.0, 1.0)),
    ("coarse.fgr.max_tuples", Range::In(1.0, 1e7)),
    ("coarse.fgr.min_inliers", Range::In(3.0, 1e6)),
    ("coarse.fgr.runs", Range::In(1.0, 1000.0)),
    ("coarse.fgr.confident_inliers", Range::In(0.0, 1e6)),
    (
        "coarse.fgr.candidates",
        Range::In(1.0, posepipe_ipc::msg::MAX_CANDIDATES as f64),
    ),
    ("refine.icp.max_correspondence_m", Range::Above(0.0, 1.0)),
    ("refine.icp.relative_fitness", RATIO),
    ("refine.icp.relative_rmse", RATIO),
    ("refine.icp.max_iterations", Range::In(1.0, 1e5)),
    (
        "refine.icp.update_rotation_rad",
        Range::In(0.0, std::f64::consts::PI),
    ),
    ("refine.icp.update_translation_m", Range::In(0.0, 10.0)),
    ("refine.icp.lambda_geometric", RATIO),
    ("refine.icp.damping", Range::In(0.0, 1e6)),
    // 360 / step turns about each axis: 1e-9 asked for a 4 GiB list.
    ("refine.turns.step_deg", Range::OffOr(1.0, 180.0)),
    ("refine.turns.min_overlap_ratio", RATIO),
    ("refine.turns.refine", Range::In(0.0, 64.0)),
    ("refine.turns.max_points", Range::In(1.0, 1e6)),
    ("sink.max_open_frames", Range::In(1.0, 1e6)),
    // A queue of depth 0 passes nothing (tracking processed 0 of 5 frames and exited 0).
    ("queues.*.depth", Range::In(1.0, 1024.0)),
    ("supervise.grace_ms", Range::In(0.0, HOUR_MS)),
    // The workers beat every 100 ms.
    ("supervise.worker_timeout_ms", Range::In(200.0, HOUR_MS)),
    ("supervise.stall_ms", Range::In(0.0, HOUR_MS)),
    ("track.check_every_n_frames", Range::In(1.0, 1e6)),
    ("track.check_every_s", Range::OffOr(1e-3, 1e6)),
    ("track.min_fitness", RATIO),
    ("track.max_rmse_m", METRES),
    ("track.max_jump_m", METRES),
    ("track.max_jump_deg", Range::Above(0.0, 180.0)),
    ("track.match_iou", RATIO),
    ("track.match_distance_m", METRES),
    ("track.max_missed_frames", Range::In(0.0, 1e6)),
    ("track.icp_damping", Range::In(0.0, 1e6)),
    ("track.follow_voxel_m", Range::In(0.0, 1.0)),
    ("track.follow_normal_radius_m", Range::In(0.0, 1.0)),
    ("track.reclassify_every_n_frames", Range::In(0.0, 1e6)),
    ("track.classify_per_frame", Range::In(0.0, 1e6)),
    ("track.max_retry_wait_n_frames", Range::In(1.0, 1e6)),
    ("track.check_margin", Range::In(0.0, 10.0)),
];

/// Whether dotted `key` is one `pattern` names (`*` stands for any one key).
fn matches(pattern: &str, key: &str) -> bool {
    let (mut p, mut k) = (pattern.split('.'), key.split('.'));
    loop {
        match (p.next(), k.next()) {
            (None, None) => return true,
            (Some(a), Some(b)) if a == "*" || a == b => {}
            _ => return false,
        }
    }
}

/// The range of a dotted key, if it has one.
pub fn range_of(key: &str) -> Option<Range> {
    RANGES
        .iter()
        .find(|(pattern, _)| matches(pattern, key))
        .map(|&(_, r)| r)
}

/// Every numeric value of `config` (the launch config, as it serializes) with its dotted key
/// (an unset option has none).
pub fn numeric_keys(config: &impl serde::Serialize) -> Result<Vec<(String, f64)>, String> {
    let value = toml::Value::try_from(config)
        .map_err(|e| format!("a value cannot be written as TOML: {e}"))?;
    let mut out = Vec::new();
    walk(&value, "", &mut out);
    Ok(out)
}

fn walk(v: &toml::Value, key: &str, out: &mut Vec<(String, f64)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                walk(v, &key, out);
            }
        }
        toml::Value::Integer(i) => out.push((key.to_owned(), *i as f64)),
        toml::Value::Float(x) => out.push((key.to_owned(), *x)),
        _ => {}
    }
}

/// The first numeric key outside its range, as the message a user reads.
pub fn check(config: &impl serde::Serialize) -> Result<(), String> {
    for (key, x) in numeric_keys(config)? {
        if let Some(r) = range_of(&key) {
            if !r.contains(x) {
                return Err(format!("{key} must be {r}, got {}", number(x)));
            }
        }
    }
    Ok(())
}

/// `x` as a user would write it: 2, 0.5, 1e-300 (not 300 zeros), NaN.
fn number(x: f64) -> String {
    if x == 0.0 || (1e-4..1e15).contains(&x.abs()) || !x.is_finite() {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Config;
    use rand::{Rng, SeedableRng};

    /// The default config with every optional section set, so every key appears.
    fn full() -> Config {
        let mut c = Config::default();
        c.source.camera = Some(crate::Camera {
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
            depth_scale_m: 0.001,
        });
        c.prepare.voxel_m = Some(0.01);
        c.prepare.normal_radius_m = Some(0.02);
        c.prepare.fpfh_radius_m = Some(0.05);
        c.coarse.ransac.max_validation = Some(500);
        c.track.classify_per_frame = Some(1);
        c.track.reclassify_every_n_frames = Some(30);
        c
    }

    #[test]
    fn every_numeric_key_has_a_range_and_the_defaults_are_in_it() {
        let keys = numeric_keys(&full()).unwrap();
        assert!(keys.len() > 80, "{}", keys.len());
        for (key, x) in &keys {
            let r = range_of(key).unwrap_or_else(|| panic!("{key} has no range in RANGES"));
            assert!(r.contains(*x), "the default {key} = {x} is not {r}");
        }
        // And no range names a key the config does not have.
        for (pattern, _) in RANGES {
            assert!(
                keys.iter().any(|(k, _)| matches(pattern, k)),
                "{pattern} matches no key"
            );
        }
        assert!(check(&full()).is_ok());
    }

    /// Each key set to extreme and random values through the TOML a user writes: the config
    /// is refused with a message naming the key, or it is in range and accepted. Never a
    /// panic.
    #[test]
    fn extreme_and_random_values_of_every_key_are_refused_or_in_range() {
        let keys = numeric_keys(&full()).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let extremes = [
            "0",
            "-1",
            "1",
            "1e-300",
            "1e-9",
            "0.5",
            "1e300",
            "-1e300",
            "nan",
            "inf",
            "-inf",
            "9223372036854775807",
            "-9223372036854775808",
            "4294967296",
        ];
        for (key, _) in &keys {
            let mut values: Vec<String> = extremes.iter().map(|s| s.to_string()).collect();
            for _ in 0..20 {
                let x: f64 = rng.random_range(-3.0..12.0);
                values.push(format!(
                    "{}",
                    10f64.powf(x) * if rng.random_bool(0.2) { -1.0 } else { 1.0 }
                ));
                values.push(format!("{}", rng.random_range(-5i64..2000)));
            }
            for v in &values {
                let toml = set(key, v);
                let parsed = toml::from_str::<Config>(&toml);
                let Ok(c) = parsed else {
                    continue; // a float for an integer key, a negative for an unsigned one
                };
                let x = numeric_keys(&c)
                    .unwrap()
                    .into_iter()
                    .find(|(k, _)| k == key)
                    .map(|(_, x)| x)
                    .unwrap();
                let r = range_of(key).unwrap();
                match check(&c) {
                    Ok(()) => assert!(r.contains(x), "{key} = {v} accepted"),
                    Err(e) => {
                        assert!(!r.contains(x), "{key} = {v} refused: {e}");
                        assert!(e.starts_with(key.as_str()), "{key} = {v}: {e}");
                    }
                }
            }
        }
    }

    /// A config text setting dotted `key` to `value` in the full config.
    fn set(key: &str, value: &str) -> String {
        let mut table = toml::Value::try_from(full()).unwrap();
        let mut parts: Vec<&str> = key.split('.').collect();
        let last = parts.pop().unwrap();
        let mut t = &mut table;
        for p in parts {
            t = t.get_mut(p).unwrap();
        }
        t.as_table_mut()
            .unwrap()
            .insert(last.into(), toml::Value::String("@@".into()));
        toml::to_string(&table).unwrap().replace("\"@@\"", value)
    }

    #[test]
    fn the_issues_values_are_named_in_the_error() {
        for (key, value, needle) in [
            (
                "source.fps",
                "1e-300",
                "source.fps must be in [0.001, 1000] or 0 (off), got 1e-300",
            ),
            (
                "refine.turns.step_deg",
                "1e-9",
                "refine.turns.step_deg must be in [1, 180] or 0 (off), got 1e-9",
            ),
            (
                "coarse.ransac.confidence",
                "2.0",
                "coarse.ransac.confidence must be in [0, 1], got 2",
            ),
            (
                "coarse.ransac.max_iterations",
                "9223372036854775807",
                "coarse.ransac.max_iterations must be in [1, 10000000]",
            ),
            (
                "queues.follow.depth",
                "0",
                "queues.follow.depth must be in [1, 1024], got 0",
            ),
        ] {
            let c: Config = toml::from_str(&set(key, value)).unwrap();
            let e = check(&c).unwrap_err();
            assert!(e.contains(needle), "{e}");
        }
    }
}
