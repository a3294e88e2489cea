//! Coloured ICP against Open3D 0.20's `registration_colored_icp` on a real coloured pair (made
//! by scripts/colored_icp_reference.py, whose outputs are in tests/data/colored_icp_open3d.json):
//! the same first step (the photometric and geometric terms, the colour gradients), and the
//! same end where Open3D converges.

use std::collections::BTreeMap;

use posepipe_registration::colored::color_gradients;
use posepipe_registration::icp::{icp_with_colors, Colors, IcpMethod, IcpParams};
use posepipe_registration::transform::{pose_error, Transform};
use posepipe_registration::NeighborIndex;
use serde::Deserialize;

#[derive(Deserialize)]
struct Result {
    transformation: [[f64; 4]; 4],
    fitness: f64,
}

#[derive(Deserialize)]
struct Expected {
    source_points: usize,
    target_points: usize,
    start: [[f64; 4]; 4],
    colored: BTreeMap<String, BTreeMap<String, Result>>,
}

use crate::common::colored_pair::pair;

fn mat(m: &[[f64; 4]; 4]) -> Transform {
    Transform::from_fn(|r, c| m[r][c])
}

#[test]
fn colored_icp_matches_open3d() {
    let Some((source, target)) = pair() else {
        panic!("the shared data folder (../shared/data) is needed");
    };
    let exp: Expected =
        serde_json::from_str(include_str!("../data/colored_icp_open3d.json")).unwrap();
    assert_eq!(
        (source.len(), target.len()),
        (exp.source_points, exp.target_points)
    );
    assert!(source.colors.is_some() && target.colors.is_some());
    let index = NeighborIndex::new(&target.points);
    let start = mat(&exp.start);
    for (max_d, runs) in &exp.colored {
        let max_d: f64 = max_d.parse().unwrap();
        let gradients = color_gradients(
            &target.points,
            target.normals.as_deref().unwrap(),
            target.colors.as_deref().unwrap(),
            &index,
            (2.0 * max_d) as f32,
            30,
        );
        let colors = Colors {
            source: source.colors.as_deref().unwrap(),
            target: target.colors.as_deref().unwrap(),
            target_gradients: &gradients,
        };
        for (iterations, o3d) in runs {
            let params = IcpParams {
                method: IcpMethod::Colored,
                max_correspondence_m: max_d,
                max_iterations: iterations.parse().unwrap(),
                ..Default::default()
            };
            let r = icp_with_colors(
                &source.points,
                &target.points,
                target.normals.as_deref(),
                &index,
                Some(colors),
                &start,
                &params,
            )
            .unwrap();
            let (deg, m) = pose_error(&mat(&o3d.transformation), &r.target_from_source);
            eprintln!(
                "max_d {max_d}, {iterations} iterations: ours vs Open3D {deg:.4} deg, {:.3} mm; fitness {:.4} vs {:.4}",
                m * 1e3,
                r.fitness,
                o3d.fitness
            );
            if iterations == "1" {
                // One Gauss-Newton step from the same start and correspondences: the same
                // objective gives the same step, up to the inputs' rounding (our voxel colours
                // are 8-bit, Open3D's are float means): within 1% of the step.
                let (step_deg, step_m) = pose_error(&start, &mat(&o3d.transformation));
                assert!(
                    deg < 0.01 * step_deg + 0.01 && m < 0.01 * step_m + 1e-4,
                    "{deg} deg {m} m for a step of {step_deg} deg {step_m} m"
                );
                assert!((r.fitness - o3d.fitness).abs() < 0.01);
            } else if o3d.fitness > 0.99 {
                // Where Open3D converges, to the same pose.
                assert!(deg < 0.05 && m < 5e-4, "{deg} deg {m} m");
                assert!((r.fitness - o3d.fitness).abs() < 0.01);
            }
        }
    }
}
