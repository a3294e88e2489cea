//! Catching up: through the processes a track's coarse pose comes back frames after the
//! sighting it was computed on. A hand-held camera moves meanwhile, so ICP from that pose on
//! the newest frame starts too far off and loses the track again (at 30 Hz most tracks went
//! this way). Instead the sightings a track could not follow while it waited are kept, and
//! once its pose is back the refiner follows them in order, each from the pose before (a
//! frame's motion, as any follow), until the track is at its newest sighting; only then
//! does a new sighting follow from it. Those frames were reported already (`awaiting_track`),
//! so a catch-up's pose goes to the track only (`Tracked::CatchUp`).
//!
//! Rules ([`Backlog`] on the classifier's side, [`Chains`] on the refiner's; pure state):
//! - A track is *behind* from the moment its coarse job goes out (new, a retry, a recovery)
//!   until a pose reaches its newest sighting; meanwhile each of its sightings is kept (at
//!   most [`MAX_KEPT`], the oldest dropped) and reported `awaiting_track`.
//! - Its coarse answer, a pose of frame `k`, drops the kept sightings up to `k`; the rest go
//!   out as they may ([`Backlog::take`]; the caller bounds the catch-ups in flight over all
//!   tracks, as the follow queue is shared with the frames' own follows): the two after the
//!   pose (the chain's velocity), then every [`STRIDE`]th frame, and always the newest
//!   kept. The first starts from the track's prediction, each after it from the refiner's
//!   own pose of the one before ([`CONTINUE`]; the follow queue keeps their order), so
//!   none waits for an answer. Once every kept sighting went out, new sightings follow as
//!   usual (reported) but still from the refiner's chain, until the last catch-up's answer
//!   catches the track up.
//! - A coarse miss, a lost catch-up or the track's end drops its kept sightings: the track
//!   waits for its retry as after any failure. Answers of catch-ups sent before a miss are
//!   ignored.

use std::collections::{BTreeMap, HashMap, VecDeque};

use nalgebra::Matrix4;
use posepipe_ipc::msg::JobHeader;
use posepipe_registration::transform::from_row_major;

use crate::track::constant_velocity;

/// Sightings kept a track at most: a second of a 30 Hz camera (a coarse answer later than
/// that starts its catch-up from a gap, which the first follow may not bridge).
pub const MAX_KEPT: usize = 30;

/// The start of a catch-up that continues from the refiner's pose of the track's catch-up
/// before it (row-major; all zeros, which no pose is).
pub const CONTINUE: [f64; 16] = [0.0; 16];

/// Frames between catch-ups at most once the chain has its velocity: the sightings between
/// are dropped (their frames were reported), so a catch-up costs a third of the frames it
/// crosses.
pub const STRIDE: u64 = 3;

/// A sighting kept while its track was behind: its job (frame, box, trace) and its points.
#[derive(Debug, Clone, PartialEq)]
pub struct Kept {
    pub header: JobHeader,
    pub points: Vec<f32>,
}

#[derive(Debug)]
struct Behind {
    kept: VecDeque<Kept>,
    /// The frame of its pose (the coarse answer) once known, then of the last catch-up sent.
    from: Option<u64>,
    /// Catch-ups sent since the coarse answer.
    sent: u32,
    /// Every kept sighting went out: new ones follow as usual, from the chain.
    drained: bool,
}

/// A catch-up to send: the track, its kept sighting, and whether it continues the refiner's
/// chain (else it starts from the track's prediction).
#[derive(Debug, PartialEq)]
pub struct CatchUp {
    pub track: u64,
    pub kept: Kept,
    pub continues: bool,
}

/// The tracks that are behind and what they kept.
#[derive(Debug, Default)]
pub struct Backlog {
    /// By track id (catch-ups go out in this order).
    behind: BTreeMap<u64, Behind>,
}

impl Backlog {
    /// Track `id`'s coarse job went out: its sightings are kept from now on.
    pub fn wait(&mut self, id: u64) {
        let b = Behind {
            kept: VecDeque::new(),
            from: None,
            sent: 0,
            drained: false,
        };
        self.behind.insert(id, b);
    }

    /// Whether track `id` waits for its pose or catches up (its sightings are kept).
    pub fn is_behind(&self, id: u64) -> bool {
        self.behind.get(&id).is_some_and(|b| !b.drained)
    }

    /// Whether track `id`'s catch-ups all went out and the last one's answer is not in: its
    /// sightings follow as usual, but from the refiner's chain ([`CONTINUE`]), the newest
    /// pose there.
    pub fn is_draining(&self, id: u64) -> bool {
        self.behind.get(&id).is_some_and(|b| b.drained)
    }

    /// Keeps a sighting of track `id` if it is behind (true); false when it is not.
    pub fn keep(&mut self, id: u64, header: JobHeader, points: Vec<f32>) -> bool {
        let Some(b) = self.behind.get_mut(&id).filter(|b| !b.drained) else {
            return false;
        };
        if b.kept.len() == MAX_KEPT {
            b.kept.pop_front();
        }
        b.kept.push_back(Kept { header, points });
        true
    }

    /// Track `id`'s coarse answer, a pose of frame `seq`, came back; with nothing kept
    /// since, the track is caught up at once.
    pub fn coarse_answered(&mut self, id: u64, seq: u64) {
        let Some(b) = self.behind.get_mut(&id) else {
            return;
        };
        if b.from.is_some() {
            return;
        }
        b.from = Some(seq);
        while b.kept.front().is_some_and(|k| k.header.seq <= seq) {
            b.kept.pop_front();
        }
        if b.kept.is_empty() {
            self.behind.remove(&id);
        }
    }

    /// Whether a catch-up of track `id`'s frame `seq` was sent since its coarse answer (an
    /// answer from before a miss and a new coarse job is none).
    pub fn is_current(&self, id: u64, seq: u64) -> bool {
        self.behind
            .get(&id)
            .is_some_and(|b| b.sent > 0 && b.from.is_some_and(|last| seq <= last))
    }

    /// A catch-up of track `id`'s frame `seq` held: the last, once all went out, catches the
    /// track up (the follows after it start from the track's own pose again).
    pub fn held(&mut self, id: u64, seq: u64) {
        if self
            .behind
            .get(&id)
            .is_some_and(|b| b.drained && b.from == Some(seq))
        {
            self.behind.remove(&id);
        }
    }

    /// Up to `max` catch-ups to send now, track by track, each track's in frame order.
    pub fn take(&mut self, mut max: usize) -> Vec<CatchUp> {
        let mut out = Vec::new();
        for (&id, b) in self.behind.iter_mut() {
            let Some(mut from) = b.from else {
                continue;
            };
            while max > 0 {
                let Some(k) = b.kept.pop_front() else {
                    break;
                };
                let seq = k.header.seq;
                let pick = b.sent < 2 || b.kept.is_empty() || seq - from >= STRIDE;
                if !pick {
                    continue;
                }
                out.push(CatchUp {
                    track: id,
                    kept: k,
                    continues: b.sent > 0,
                });
                from = seq;
                b.sent += 1;
                max -= 1;
            }
            b.from = Some(from);
            b.drained = b.kept.is_empty() && b.sent > 0;
        }
        out
    }

    /// Forgets track `id`'s kept sightings (a miss, a lost catch-up, its end).
    pub fn forget(&mut self, id: u64) {
        self.behind.remove(&id);
    }

    /// Keeps only the tracks `live` says still exist.
    pub fn retain(&mut self, mut live: impl FnMut(u64) -> bool) {
        self.behind.retain(|&id, _| live(id));
    }

    /// Sightings kept over all tracks (not yet sent).
    #[cfg(test)]
    fn len(&self) -> usize {
        self.behind.values().map(|b| b.kept.len()).sum()
    }
}

/// Chains further back than this many frames are forgotten (their tracks caught up long ago).
const CHAIN_HORIZON_FRAMES: u64 = 3000;

/// The refiner's side: each track's last catch-up that held, which the next starts from.
#[derive(Debug, Default)]
pub struct Chains {
    /// By track: the frame and pose, and the catch-up's before it in the same chain (its
    /// frame and pose).
    last: HashMap<u64, Link>,
}

#[derive(Debug, Clone, Copy)]
struct Link {
    seq: u64,
    pose: Matrix4<f64>,
    previous: Option<(u64, Matrix4<f64>)>,
}

impl Chains {
    /// Where catch-up `h` starts: its own start, or for [`CONTINUE`] the constant-velocity
    /// prediction from the track's last catch-up that held; `None` when there is none (the
    /// one before it was lost).
    pub fn start(&self, h: &JobHeader) -> Option<Matrix4<f64>> {
        if h.start != CONTINUE {
            return Some(from_row_major(&h.start));
        }
        let l = self.last.get(&h.track_id)?;
        let previous = l.previous.as_ref().map(|(at, p)| (p, l.seq - at));
        (l.seq < h.seq).then(|| constant_velocity(&l.pose, previous, h.seq - l.seq))
    }

    /// Catch-up `h` held at `camera_from_model`.
    pub fn held(&mut self, h: &JobHeader, camera_from_model: Matrix4<f64>) {
        let previous = match self.last.get(&h.track_id) {
            Some(l) if h.start == CONTINUE && l.seq < h.seq => Some((l.seq, l.pose)),
            _ => None,
        };
        let link = Link {
            seq: h.seq,
            pose: camera_from_model,
            previous,
        };
        self.last.insert(h.track_id, link);
        let horizon = h.seq.saturating_sub(CHAIN_HORIZON_FRAMES);
        self.last.retain(|_, l| l.seq >= horizon);
    }

    /// Catch-up `h` lost its track: the ones after it have nothing to start from.
    pub fn lost(&mut self, h: &JobHeader) {
        self.last.remove(&h.track_id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(seq: u64) -> JobHeader {
        JobHeader {
            seq,
            ..Default::default()
        }
    }

    fn seqs(c: &[CatchUp]) -> Vec<(u64, u64, bool)> {
        c.iter()
            .map(|c| (c.track, c.kept.header.seq, c.continues))
            .collect()
    }

    #[test]
    fn a_late_pose_is_carried_through_the_kept_sightings_without_waiting_for_answers() {
        let mut b = Backlog::default();
        assert!(!b.keep(7, header(1), vec![]), "not behind: nothing kept");
        b.wait(7);
        for seq in 1..=9 {
            assert!(b.keep(7, header(seq), vec![seq as f32]));
        }
        assert!(b.take(8).is_empty(), "its coarse job is out");
        // The coarse pose of frame 1 came back: frame 1 needs no follow; 2 and 3 give the
        // chain its velocity, then every third, and the newest.
        b.coarse_answered(7, 1);
        let c = b.take(3);
        assert_eq!(seqs(&c), vec![(7, 2, false), (7, 3, true), (7, 6, true)]);
        assert_eq!(c[0].kept.points, vec![2.0]);
        assert!(b.keep(7, header(10), vec![]));
        assert!(b.is_current(7, 6) && !b.is_current(7, 9));
        b.held(7, 6);
        assert!(b.is_behind(7), "kept sightings are left");
        assert_eq!(seqs(&b.take(8)), vec![(7, 9, true), (7, 10, true)]);
        // All went out: new sightings follow as usual, from the refiner's chain.
        assert!(!b.is_behind(7) && b.is_draining(7));
        assert!(!b.keep(7, header(11), vec![]));
        b.held(7, 9);
        assert!(b.is_draining(7), "not the last sent");
        b.held(7, 10);
        assert!(!b.is_draining(7) && !b.is_behind(7), "caught up");
        // A coarse answer with nothing kept since catches up at once.
        b.wait(8);
        b.keep(8, header(3), vec![]);
        b.coarse_answered(8, 3);
        assert!(!b.is_behind(8));
    }

    #[test]
    fn catch_ups_share_the_budget_and_a_miss_forgets() {
        let mut b = Backlog::default();
        for id in [1, 2, 3] {
            b.wait(id);
            for seq in 10..13 {
                b.keep(id, header(seq), vec![]);
            }
            b.coarse_answered(id, 9);
        }
        let c = b.take(4);
        assert_eq!(
            seqs(&c),
            vec![(1, 10, false), (1, 11, true), (1, 12, true), (2, 10, false)]
        );
        assert!(b.take(0).is_empty());
        // A miss, then a new coarse job: the old catch-ups' answers are none of the new one's.
        b.forget(2);
        b.wait(2);
        assert!(!b.is_current(2, 10) && b.is_current(1, 12));
        b.retain(|id| id != 3);
        assert!(!b.is_behind(3) && b.is_behind(2));
    }

    #[test]
    fn at_most_max_kept_sightings_a_track_the_oldest_dropped() {
        let mut b = Backlog::default();
        b.wait(1);
        for seq in 0..(MAX_KEPT as u64 + 5) {
            b.keep(1, header(seq), vec![]);
        }
        assert_eq!(b.len(), MAX_KEPT);
        b.coarse_answered(1, 0);
        assert_eq!(b.take(1)[0].kept.header.seq, 5);
    }

    #[test]
    fn a_catch_up_after_the_first_follows_from_the_refiners_own_poses() {
        use posepipe_registration::transform::to_row_major;
        let at = |x: f64| Matrix4::new_translation(&nalgebra::Vector3::new(x, 0.0, 1.0));
        let job = |seq: u64, start: Option<Matrix4<f64>>| JobHeader {
            seq,
            track_id: 4,
            start: start.map_or(CONTINUE, |s| to_row_major(&s)),
            ..Default::default()
        };
        let mut c = Chains::default();
        assert_eq!(c.start(&job(3, None)), None, "nothing to continue from");
        let first = job(3, Some(at(0.0)));
        assert_eq!(c.start(&first), Some(at(0.0)));
        c.held(&first, at(0.01));
        // No velocity from one pose: the next starts where the last held.
        assert_eq!(c.start(&job(4, None)), Some(at(0.01)));
        c.held(&job(4, None), at(0.02));
        let fifth = c.start(&job(5, None)).unwrap();
        assert!((fifth - at(0.03)).norm() < 1e-12, "1 cm a frame: {fifth}");
        // Over a gap: the motion a frame, from poses three frames apart.
        c.held(&job(7, None), at(0.035));
        let ninth = c.start(&job(9, None)).unwrap();
        assert!(
            (ninth - at(0.045)).norm() < 1e-12,
            "0.5 cm a frame: {ninth}"
        );
        c.lost(&job(9, None));
        assert_eq!(c.start(&job(10, None)), None, "the one before was lost");
    }
}
