//! The decisions of the pipeline, made in one place for both ways it runs (the processes and
//! `posepipe_pipeline::inprocess`): which frames a source sends, which objects a frame has (the
//! dataset's boxes, or proposals from depth: [`crate::objects`]), and what happens to each
//! object once stage 1 has spoken.
//!
//! Per object, in this order (the first that applies):
//! 0. `unclassified`: tracking, and stage 1's per-frame budget (`track.classify_per_frame`)
//!    went to other boxes of the frame: it is classified in a later one;
//! 1. `bad_box`: stage 1 could not use the box (outside the image, no area);
//! 2. `classified_only`: coarse registration is off, or target mode is on and the predicted
//!    instance is not the target;
//! 3. `unknown`: stage 1's top probability is under `classifier.min_score`;
//! 4. `not_in_database`: the predicted instance has no stored views;
//! 5. `skipped_cadence`: the same object (predicted instance and index in the frame) was
//!    registered fewer than `every_n_frames` frames or `every_ms` ms ago;
//! 6. `no_points`: fewer than `prepare.min_points` scene points in its box (a proposal: under
//!    its mask);
//! 7. `dispatched`: its scene points become a registration job (and the cadence restarts).

use std::collections::{HashMap, HashSet};

use posepipe_detect::Empty;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::{
    Detection, Detections, EmptyFrame, FrameHeader, JobHeader, ObjectState, Trace, MAX_OBJECTS,
    RUNNERS_UP,
};
use posepipe_modeldb::ModelDb;

use crate::classify::Prediction;
use crate::crop::{box_cloud, pixels_cloud, JOB_STRIDE};
use crate::cue::Chromaticity;
use crate::objects::{frame_objects, FrameObjects};
use crate::track::Labels;
use posepipe_config::Config;
use posepipe_config::{DetectorStage, Source};

/// Which frames of a split a source sends: `loops` passes (0: forever) in replay order
/// (scenes ascending, images ascending), the first pass from `start_frame`, at most
/// `max_frames` sent (0: no limit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSelection {
    pub loops: u32,
    pub start_frame: usize,
    pub max_frames: usize,
}

impl FrameSelection {
    pub fn of(source: &Source) -> FrameSelection {
        FrameSelection {
            loops: source.loops,
            start_frame: source.start_frame,
            max_frames: source.max_frames,
        }
    }

    /// Indices into the split's `total` frames, in the order they are offered (an unreadable
    /// frame is skipped by the caller and does not count as sent).
    pub fn order(&self, total: usize) -> impl Iterator<Item = usize> {
        let (loops, start) = (self.loops, self.start_frame);
        let passes = if total == 0 {
            0
        } else if loops == 0 {
            u32::MAX
        } else {
            loops
        };
        (0..passes).flat_map(move |pass| {
            let first = if pass == 0 { start.min(total) } else { 0 };
            first..total
        })
    }

    /// True once `sent` frames are all that may be sent.
    pub fn enough(&self, sent: u64) -> bool {
        self.max_frames != 0 && sent >= self.max_frames as u64
    }
}

/// When each object was last registered, for the cadence rule.
#[derive(Debug, Clone)]
pub struct Cadence {
    every_n_frames: u64,
    every_ns: u64,
    /// (predicted instance, index in the frame) -> (seq, ns) of its last registration.
    last: HashMap<(u32, u32), (u64, u64)>,
}

impl Cadence {
    pub fn new(every_n_frames: u64, every_ms: u64) -> Cadence {
        Cadence {
            every_n_frames: every_n_frames.max(1),
            every_ns: every_ms.saturating_mul(1_000_000),
            last: HashMap::new(),
        }
    }

    /// The config's cadence; tracking schedules coarse registration itself: no cadence skips.
    pub fn of(cfg: &Config) -> Cadence {
        if cfg.track.enabled {
            Cadence::new(1, 0)
        } else {
            Cadence::new(cfg.coarse.every_n_frames, cfg.coarse.every_ms)
        }
    }

    fn due(&self, key: (u32, u32), seq: u64, now_ns: u64) -> bool {
        self.last.get(&key).is_none_or(|&(s, t)| {
            seq >= s.saturating_add(self.every_n_frames)
                && now_ns.saturating_sub(t) >= self.every_ns
        })
    }
}

/// What the object rules need besides the frame.
#[derive(Debug, Clone)]
pub struct Rules {
    /// Coarse registration runs.
    pub coarse: bool,
    /// Instances with stored views (`None`: not checked).
    pub known: Option<HashSet<u32>>,
    pub min_points: usize,
    /// Stage 1 probability under which an object is `unknown`.
    pub min_score: f32,
    /// `Detections::stages` bits.
    pub stages: u32,
    /// Target mode: the one instance registered.
    pub target: Option<u32>,
    /// Target mode: the target's stored colours, to classify the likeliest new box first.
    pub target_colours: Option<Chromaticity>,
}

impl Rules {
    /// The config's rules; `db` (the model database, when coarse registration runs) says
    /// which instances are known and what the target looks like.
    pub fn of(cfg: &Config, db: Option<&ModelDb>) -> Result<Rules, crate::TargetError> {
        let target = resolve_target(cfg)?;
        Ok(Rules {
            coarse: cfg.coarse.enabled,
            known: db.map(|db| db.objects.iter().map(|o| o.id).collect()),
            min_points: cfg.prepare.min_points,
            min_score: cfg.classifier.min_score,
            stages: posepipe_config::topology::Topology::of(cfg).stage_bits(),
            target,
            target_colours: db
                .zip(target)
                .and_then(|(db, t)| crate::cue::of_instance(db, t)),
        })
    }
}

/// The model id of the config's `target`: a number as it is, a name looked up in the BOP
/// dataset's `object_names.json`.
pub fn resolve_target(cfg: &Config) -> Result<Option<u32>, crate::TargetError> {
    let Some(name) = cfg.target.as_deref() else {
        return Ok(None);
    };
    if let Ok(id) = name.parse::<u32>() {
        return Ok(Some(id));
    }
    let names = match cfg.source.format {
        posepipe_config::SourceFormat::Bop => {
            posepipe_datasets::bop::Dataset::open(&cfg.source.dataset)?.object_names()
        }
        _ => Default::default(),
    };
    names
        .iter()
        .find(|(_, n)| n.as_str() == name)
        .map(|(id, _)| Some(*id))
        .ok_or_else(|| {
            let known: Vec<&str> = names.values().map(String::as_str).collect();
            crate::TargetError::Unknown(format!(
                "target `{name}` is not a model id nor an instance name of {} (names: {})",
                cfg.source.dataset.display(),
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            ))
        })
}

/// A registration job the plan asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedJob {
    pub obj_index: u32,
    pub obj_id: u32,
    pub score: f32,
    /// Stage 1's runners-up (`classify::Answer`), for stage 2's verification.
    pub runners_up: [(u32, f32); RUNNERS_UP],
    /// Scene points in the box with their colours (`crop::JOB_STRIDE` floats a point).
    pub points: Vec<f32>,
}

impl PlannedJob {
    /// The job's header as the `seq`-th of `frame` (`job_id` and `attempt` left to the
    /// dispatcher).
    pub fn header(&self, seq: u64, frame: &FrameHeader, trace: Trace) -> JobHeader {
        let mut h = JobHeader {
            seq,
            scene_id: frame.scene_id,
            im_id: frame.im_id,
            intrinsics: frame.intrinsics,
            obj_index: self.obj_index,
            obj_id: self.obj_id,
            score: self.score,
            trace,
            ..Default::default()
        };
        for (k, &(id, p)) in self.runners_up.iter().enumerate() {
            (h.runners_up[k], h.runner_up_scores[k]) = (id, p);
        }
        h
    }
}

/// A frame's objects with their states, and the jobs to dispatch.
#[derive(Debug, Clone)]
pub struct FramePlan {
    pub detections: Detections,
    pub jobs: Vec<PlannedJob>,
}

/// What the classifier does with a frame, in one call for the process and the in-process
/// runner: the frame's objects ([`frame_objects`]), stage 1 on them (with `labels`, tracking:
/// only on the boxes that need it, within its budget), the plan; the detections' `classify_ns` covers the objects
/// and stage 1, `classified` counts the boxes stage 1 ran on. `payload` is the frame's RGB8 then depth bytes.
#[allow(clippy::too_many_arguments)]
pub fn classify_and_plan(
    classifier: Option<&mut posepipe_vision::Classifier>,
    labels: Option<&mut Labels>,
    detector: &DetectorStage,
    h: &FrameHeader,
    payload: &[u8],
    rules: &Rules,
    cadence: &mut Cadence,
) -> Result<FramePlan, posepipe_vision::InferenceError> {
    let (rgb, depth) =
        payload.split_at((h.width as usize * h.height as usize * 3).min(payload.len()));
    let t0 = now_ns();
    let objects = frame_objects(h, depth, detector);
    let stage1 = match labels {
        Some(labels) if classifier.is_some() => {
            let likeness = rules
                .target_colours
                .as_ref()
                .map(|t| crate::cue::likeness(t, h, rgb, &objects.objects));
            crate::classify::predict_unlabelled(
                classifier,
                labels,
                h,
                rgb,
                &objects,
                likeness.as_deref(),
            )?
        }
        _ => {
            let ran = classifier.is_some();
            let predictions = crate::classify::predict(classifier, h, rgb, &objects)?;
            let classified = if ran { predictions.len() } else { 0 };
            crate::classify::Stage1 {
                predictions,
                classified,
                unclassified: Vec::new(),
            }
        }
    };
    let classify_ns = now_ns() - t0;
    let mut plan = plan_frame(
        h,
        rgb,
        depth,
        &objects,
        &stage1.predictions,
        rules,
        cadence,
        now_ns(),
    );
    // Rule 0: no prediction because the budget went to other boxes, not a bad box.
    for &i in &stage1.unclassified {
        if let Some(d) = plan.detections.objects.get_mut(i) {
            d.state = ObjectState::Unclassified as u32;
        }
    }
    plan.detections.classify_ns = classify_ns;
    plan.detections.classified = stage1.classified as u64;
    Ok(plan)
}

/// Decides every object of a frame (see the module docs for the rules). `predictions` are
/// stage 1's (instance, probability) per object, `None` for an unusable box; `rgb` and
/// `depth` are the frame's colour and depth bytes.
#[allow(clippy::too_many_arguments)]
pub fn plan_frame(
    h: &FrameHeader,
    rgb: &[u8],
    depth: &[u8],
    objects: &FrameObjects,
    predictions: &[Prediction],
    rules: &Rules,
    cadence: &mut Cadence,
    now_ns: u64,
) -> FramePlan {
    let carried = &objects.objects[..objects.objects.len().min(MAX_OBJECTS)];
    let mut d = Detections {
        seq: h.seq,
        scene_id: h.scene_id,
        im_id: h.im_id,
        count: carried.len() as u32,
        overflow: objects.overflow,
        stages: rules.stages,
        empty: objects.empty.map_or(0, |e| {
            (match e {
                Empty::NoValidDepth => EmptyFrame::NoValidDepth,
                Empty::NoPlane => EmptyFrame::NoPlane,
                Empty::NothingOnSurface => EmptyFrame::NothingOnSurface,
            }) as u32
        }),
        trace: h.trace,
        ..Default::default()
    };
    let mut jobs = Vec::new();
    for (i, o) in carried.iter().enumerate() {
        let mut det = Detection {
            obj_index: i as u32,
            bbox: o.bbox,
            gt: o.gt,
            ..Default::default()
        };
        let state = match predictions.get(i).copied().flatten() {
            None => ObjectState::BadBox,
            Some(answer) => {
                let (obj_id, score) = (answer.obj_id, answer.score);
                (det.obj_id, det.score) = (obj_id, score);
                let key = (obj_id, i as u32);
                if !rules.coarse || rules.target.is_some_and(|t| t != obj_id) {
                    ObjectState::ClassifiedOnly
                } else if score < rules.min_score {
                    ObjectState::Unknown
                } else if rules.known.as_ref().is_some_and(|k| !k.contains(&obj_id)) {
                    ObjectState::NotInDatabase
                } else if !cadence.due(key, h.seq, now_ns) {
                    ObjectState::SkippedCadence
                } else {
                    let points = match &o.pixels {
                        Some(px) => pixels_cloud(h, rgb, depth, px),
                        None => box_cloud(h, rgb, depth, o.bbox),
                    };
                    if points.len() / JOB_STRIDE < rules.min_points {
                        ObjectState::NoPoints
                    } else {
                        cadence.last.insert(key, (h.seq, now_ns));
                        jobs.push(PlannedJob {
                            obj_index: i as u32,
                            obj_id,
                            score,
                            runners_up: answer.runners_up,
                            points,
                        });
                        ObjectState::Dispatched
                    }
                }
            }
        };
        det.state = state as u32;
        d.objects[i] = det;
    }
    FramePlan {
        detections: d,
        jobs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classify::Answer;
    use crate::objects::FrameObject;
    use posepipe_ipc::msg::GtObject;

    fn frame(seq: u64, n: usize) -> (FrameHeader, Vec<u8>) {
        let mut h = FrameHeader {
            seq,
            width: 4,
            height: 4,
            intrinsics: [1.0, 1.0, 2.0, 2.0],
            depth_scale_m: 0.001,
            gt_count: n as u32,
            ..Default::default()
        };
        for g in h.gt.iter_mut().take(n) {
            *g = GtObject {
                obj_id: 1,
                bbox: [0, 0, 4, 4],
                ..Default::default()
            };
        }
        let depth = [0xe8, 0x03].repeat(16); // 1000 mm everywhere
        (h, depth)
    }

    fn rules(known: &[u32]) -> Rules {
        Rules {
            coarse: true,
            known: Some(known.iter().copied().collect()),
            min_points: 10,
            min_score: 0.0,
            stages: 7,
            target: None,
            target_colours: None,
        }
    }

    fn gt(h: &FrameHeader) -> FrameObjects {
        frame_objects(h, &[], &DetectorStage::default())
    }

    fn states(p: &FramePlan) -> Vec<ObjectState> {
        p.detections
            .objects()
            .iter()
            .map(|d| ObjectState::from_u32(d.state).unwrap())
            .collect()
    }

    #[test]
    fn each_rule_in_its_order() {
        let (h, depth) = frame(0, 4);
        let preds =
            [None, Some((2, 0.9)), Some((1, 0.8)), Some((1, 0.7))].map(|p| p.map(Answer::from));
        // The frame's four annotated boxes under `rules`, with a fresh cadence.
        let plan = |rules: &Rules| {
            plan_frame(
                &h,
                &[0; 48],
                &depth,
                &gt(&h),
                &preds,
                rules,
                &mut Cadence::new(1, 0),
                0,
            )
        };
        let p = plan(&rules(&[1]));
        use ObjectState::*;
        assert_eq!(states(&p), [BadBox, NotInDatabase, Dispatched, Dispatched]);
        assert_eq!(p.jobs.len(), 2);
        assert_eq!(p.jobs[0].points.len(), 16 * JOB_STRIDE);
        let strict = Rules {
            min_points: 17,
            ..rules(&[1])
        };
        assert_eq!(states(&plan(&strict))[2], NoPoints);
        let off = Rules {
            coarse: false,
            ..rules(&[1])
        };
        let p = plan(&off);
        assert_eq!(
            states(&p),
            [BadBox, ClassifiedOnly, ClassifiedOnly, ClassifiedOnly]
        );
        assert!(p.jobs.is_empty());
        let picky = Rules {
            min_score: 0.75,
            ..rules(&[1])
        };
        assert_eq!(
            states(&plan(&picky)),
            [BadBox, NotInDatabase, Dispatched, Unknown]
        );
        // A proposal registers the points under its mask only.
        let masked = FrameObjects {
            objects: vec![FrameObject {
                bbox: [0, 0, 4, 4],
                pixels: Some(vec![0, 1, 5]),
                gt: GtObject::default(),
            }],
            ..Default::default()
        };
        let few = Rules {
            min_points: 3,
            ..rules(&[1])
        };
        let p = plan_frame(
            &h,
            &[0; 48],
            &depth,
            &masked,
            &[Some((1, 1.0).into())],
            &few,
            &mut Cadence::new(1, 0),
            0,
        );
        assert_eq!(p.jobs[0].points.len(), 3 * JOB_STRIDE);
        assert_eq!(p.detections.objects()[0].bbox, [0, 0, 4, 4]);
    }

    #[test]
    fn cadence_by_frames_and_by_time() {
        let mut c = Cadence::new(2, 0);
        let preds = [Some((1, 1.0).into())];
        let mut dispatched = Vec::new();
        for seq in 0..5 {
            let (h, depth) = frame(seq, 1);
            let p = plan_frame(
                &h,
                &[0; 48],
                &depth,
                &gt(&h),
                &preds,
                &rules(&[1]),
                &mut c,
                0,
            );
            dispatched.push(!p.jobs.is_empty());
        }
        assert_eq!(dispatched, [true, false, true, false, true]);
        let mut c = Cadence::new(1, 10);
        let (h0, depth) = frame(0, 1);
        let (h1, _) = frame(1, 1);
        assert_eq!(
            plan_frame(
                &h0,
                &[0; 48],
                &depth,
                &gt(&h0),
                &preds,
                &rules(&[1]),
                &mut c,
                0
            )
            .jobs
            .len(),
            1
        );
        assert!(plan_frame(
            &h1,
            &[0; 48],
            &depth,
            &gt(&h1),
            &preds,
            &rules(&[1]),
            &mut c,
            5_000_000
        )
        .jobs
        .is_empty());
        assert_eq!(
            plan_frame(
                &h1,
                &[0; 48],
                &depth,
                &gt(&h1),
                &preds,
                &rules(&[1]),
                &mut c,
                10_000_000
            )
            .jobs
            .len(),
            1
        );
    }

    #[test]
    fn an_untrusted_count_is_clamped() {
        let (mut h, depth) = frame(0, 2);
        h.gt_count = 1000;
        h.overflow = 3;
        let p = plan_frame(
            &h,
            &[0; 48],
            &depth,
            &gt(&h),
            &[],
            &rules(&[1]),
            &mut Cadence::new(1, 0),
            0,
        );
        assert_eq!(p.detections.count as usize, MAX_OBJECTS);
        assert_eq!(p.detections.overflow, 3);
    }

    #[test]
    fn frame_selection() {
        let s = |loops, start_frame| FrameSelection {
            loops,
            start_frame,
            max_frames: 0,
        };
        assert_eq!(s(1, 0).order(3).collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!(s(2, 2).order(3).collect::<Vec<_>>(), [2, 0, 1, 2]);
        assert_eq!(
            s(0, 0).order(2).take(5).collect::<Vec<_>>(),
            [0, 1, 0, 1, 0]
        );
        assert_eq!(s(0, 0).order(0).count(), 0);
        assert_eq!(s(1, 9).order(3).count(), 0);
        let m = FrameSelection {
            max_frames: 2,
            ..s(1, 0)
        };
        assert!(!m.enough(1) && m.enough(2));
    }
}
