//! Stage 1's answer checked by registration. Where the classifier is unsure (its top probability
//! under `coarse.verify_below`), or its instance's views do not register at all, stage 2
//! registers its runners-up too (`JobHeader::runners_up`) and keeps the instance whose
//! registration explains the box best: stage 1's probability times
//! the refined fit (fitness x colour agreement) times how well the registered view fills the
//! box ([`box_overlap`]). A crop holds whatever the box holds: a flashlight in front of a cereal
//! box reads as the box to the CNN, but the box's views land on it only where the crop has box
//! behind the flashlight, and then spill far past the crop's edges.

use posepipe_ipc::msg::JobHeader;
use posepipe_registration::icp::IcpParams;
use posepipe_registration::transform::{apply, Transform};

/// Stage 1's runners-up under this probability are not worth a registration.
pub const MIN_RUNNER_UP_SCORE: f32 = 0.01;

/// When and how stage 2 checks stage 1's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Verify {
    /// Stage 1's top probability under which its runners-up are registered too.
    pub below: f32,
    /// How many of them, most likely first.
    pub runners_up: usize,
    /// The ICP that scores each instance's coarse pose (stage 3's, without the turn search).
    pub icp: IcpParams,
}

impl Verify {
    /// Stage 1's runners-up worth registering for job `h`, most likely first: none for a
    /// track's job (a track keeps its instance; the tracking rules doubt and reclassify it).
    pub fn runners_up(&self, h: &JobHeader) -> Vec<(u32, f32)> {
        if h.tracking != 0 {
            return Vec::new();
        }
        h.runners_up
            .iter()
            .zip(h.runner_up_scores)
            .take(self.runners_up)
            .filter(|&(&id, p)| id != 0 && id != h.obj_id && p >= MIN_RUNNER_UP_SCORE)
            .map(|(&id, p)| (id, p))
            .collect()
    }

    /// Whether stage 1 is too unsure of job `h`'s instance to register it alone.
    pub fn unsure(&self, h: &JobHeader) -> bool {
        h.score < self.below
    }
}

/// The rectangle `[u0, v0, u1, v1]` the points cover on the normalized image plane (x/z, y/z;
/// points at or behind the camera left out), `None` when none is in front.
fn extent<'a>(points: impl Iterator<Item = [f32; 3]> + 'a) -> Option<[f64; 4]> {
    points
        .filter(|p| p[2] > 0.0 && p.iter().all(|v| v.is_finite()))
        .map(|p| (p[0] as f64 / p[2] as f64, p[1] as f64 / p[2] as f64))
        .fold(None, |acc: Option<[f64; 4]>, (u, v)| {
            Some(match acc {
                None => [u, v, u, v],
                Some([u0, v0, u1, v1]) => [u0.min(u), v0.min(v), u1.max(u), v1.max(v)],
            })
        })
}

/// Intersection over union of the image rectangles that the `view` points moved by
/// `camera_from_view` and the `scene` crop's points cover (camera frame, metres): 1 where the
/// registered view fills the box exactly, near 0 where it lies beside it or dwarfs it. The
/// normalized image plane needs no intrinsics; a crop is a box of pixels, or a proposal's mask.
pub fn box_overlap(view: &[[f32; 3]], camera_from_view: &Transform, scene: &[[f32; 3]]) -> f64 {
    let (Some(a), Some(b)) = (
        extent(view.iter().map(|p| apply(camera_from_view, p))),
        extent(scene.iter().copied()),
    ) else {
        return 0.0;
    };
    let area = |r: [f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let inter = area([
        a[0].max(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].min(b[3]),
    ]);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_ipc::msg::Tracked;
    use posepipe_registration::transform::from_axis_angle;

    fn square(cx: f32, cy: f32, half: f32, z: f32) -> Vec<[f32; 3]> {
        let n = 10;
        (0..=n)
            .flat_map(|i| (0..=n).map(move |j| (i, j)))
            .map(|(i, j)| {
                let f = |k: i32| -half + 2.0 * half * k as f32 / n as f32;
                [cx + f(i), cy + f(j), z]
            })
            .collect()
    }

    #[test]
    fn a_view_that_fills_the_box_overlaps_fully_and_one_beside_or_larger_less() {
        let scene = square(0.0, 0.0, 0.05, 1.0);
        let id = Transform::identity();
        assert!((box_overlap(&scene, &id, &scene) - 1.0).abs() < 1e-9);
        // Moved half its width sideways: a third of the union.
        let beside = from_axis_angle([0.0, 0.0, 1.0], 0.0, [0.05, 0.0, 0.0]);
        assert!((box_overlap(&scene, &beside, &scene) - 1.0 / 3.0).abs() < 1e-6);
        // Twice as wide and tall, centred: a quarter.
        let large = square(0.0, 0.0, 0.1, 1.0);
        assert!((box_overlap(&large, &id, &scene) - 0.25).abs() < 1e-6);
        // The same square twice as far looks half as wide: a quarter again.
        let far = square(0.0, 0.0, 0.05, 2.0);
        assert!((box_overlap(&far, &id, &scene) - 0.25).abs() < 1e-6);
        // Behind the camera or empty: nothing.
        let behind = square(0.0, 0.0, 0.05, -1.0);
        assert_eq!(box_overlap(&behind, &id, &scene), 0.0);
        assert_eq!(box_overlap(&[], &id, &scene), 0.0);
    }

    #[test]
    fn runners_up_worth_registering_and_never_for_a_track() {
        let mut v = Verify {
            below: 0.9,
            runners_up: 2,
            icp: IcpParams::default(),
        };
        let mut h = JobHeader {
            obj_id: 4,
            score: 0.95,
            runners_up: [7, 2],
            runner_up_scores: [0.04, 0.005],
            ..Default::default()
        };
        assert!(!v.unsure(&h));
        assert_eq!(v.runners_up(&h), [(7, 0.04)], "2 is too unlikely");
        h.score = 0.6;
        assert!(v.unsure(&h));
        h.runners_up = [7, 0];
        h.runner_up_scores[1] = 0.3;
        assert_eq!(v.runners_up(&h), [(7, 0.04)], "instance 0 is none");
        h.runners_up = [2, 7];
        h.runner_up_scores = [0.3, 0.2];
        assert_eq!(v.runners_up(&h), [(2, 0.3), (7, 0.2)]);
        v.runners_up = 1;
        assert_eq!(v.runners_up(&h), [(2, 0.3)]);
        h.tracking = Tracked::New as u32;
        assert!(v.runners_up(&h).is_empty());
    }
}
