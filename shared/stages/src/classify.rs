//! Stage 1 on a frame: every carried box is cropped, run through the CNN and classified by the
//! logistic regression (or, with the classifier disabled, takes the ground-truth instance:
//! the paper's oracle).

use posepipe_cloud::rgbd::RgbImage;
use posepipe_ipc::msg::{FrameHeader, RUNNERS_UP};
use posepipe_vision::{Classifier, PixelBox};

use crate::objects::FrameObjects;
use crate::track::{Labels, Recall};
use posepipe_config::Config;
use posepipe_vision::{ClassifierError, InferenceError};

/// The config's classifier, or `None` when stage 1 is disabled.
pub fn load_classifier(cfg: &Config) -> Result<Option<Classifier>, ClassifierError> {
    if !cfg.classifier.enabled {
        return Ok(None);
    }
    Ok(Some(Classifier::load(
        &cfg.classifier.model,
        cfg.classifier.threads,
    )?))
}

/// Stage 1's answer for a box: the likeliest instance and its probability, and the next
/// likeliest (most likely first; instance 0 where the classifier knows fewer), which stage 2
/// registers too where stage 1 is unsure (`coarse.verify_below`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Answer {
    pub obj_id: u32,
    pub score: f32,
    pub runners_up: [(u32, f32); RUNNERS_UP],
}

impl From<(u32, f32)> for Answer {
    /// An answer without runners-up (the oracle's, or a label kept from an earlier frame).
    fn from((obj_id, score): (u32, f32)) -> Answer {
        Answer {
            obj_id,
            score,
            runners_up: [(0, 0.0); RUNNERS_UP],
        }
    }
}

/// A box's answer; `None` when it could not be classified.
pub type Prediction = Option<Answer>;

/// Per object, the predicted instance and its probability (`None`: the box could not be
/// cropped, or its label is not an instance id), or, when there is no classifier, the
/// annotated instance with probability 1 (instance 0 with probability 0 for a proposal).
pub fn predict(
    classifier: Option<&mut Classifier>,
    h: &FrameHeader,
    rgb_bytes: &[u8],
    objects: &FrameObjects,
) -> Result<Vec<Prediction>, InferenceError> {
    let objects = &objects.objects;
    let Some(c) = classifier else {
        return Ok(objects
            .iter()
            .map(|o| Some((o.gt.obj_id, if o.gt.obj_id == 0 { 0.0 } else { 1.0 }).into()))
            .collect());
    };
    if objects.is_empty() {
        return Ok(Vec::new());
    }
    let boxes: Vec<PixelBox> = objects
        .iter()
        .map(|o| {
            let [x, y, w, hh] = o.bbox.map(i64::from);
            PixelBox::new(x, y, w, hh)
        })
        .collect();
    let image = RgbImage {
        width: h.width,
        height: h.height,
        data: rgb_bytes
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect(),
    };
    Ok(c.classify(&image, &boxes)?
        .into_iter()
        .map(|p| {
            p.ok().and_then(|p| {
                let id = |cls: usize| c.label(cls).parse::<u32>().ok();
                let (cls, score) = p.best();
                let mut answer = Answer::from((id(cls)?, score as f32));
                let others = p.scores[1..]
                    .iter()
                    .filter_map(|&(k, s)| Some((id(k)?, s as f32)));
                for (slot, other) in answer.runners_up.iter_mut().zip(others) {
                    *slot = other;
                }
                Some(answer)
            })
        })
        .collect())
}

/// Stage 1 on a frame with tracking ([`predict_unlabelled`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Stage1 {
    /// Per object, as [`predict`] (`None` also for an unclassified box).
    pub predictions: Vec<Prediction>,
    /// Boxes that went through stage 1.
    pub classified: usize,
    /// Indices of boxes left for a later frame by `classify_per_frame`.
    pub unclassified: Vec<usize>,
}

/// [`predict`] with tracking: a box that continues a labelled one keeps its instance
/// ([`Labels::recall`]); of the others, at most `track.classify_per_frame` (0: all) go
/// through stage 1, new
/// boxes first in frame order, then a due reclassification (which otherwise keeps its label);
/// the answers are remembered.
pub fn predict_unlabelled(
    classifier: Option<&mut Classifier>,
    labels: &mut Labels,
    h: &FrameHeader,
    rgb_bytes: &[u8],
    objects: &FrameObjects,
    likeness: Option<&[f32]>,
) -> Result<Stage1, InferenceError> {
    labels.begin_frame(h.scene_id, h.seq);
    let recalls: Vec<Recall> = objects
        .objects
        .iter()
        .map(|o| labels.recall(o.gt.obj_id, o.bbox, h.seq))
        .collect();
    let mut new: Vec<usize> = (0..recalls.len())
        .filter(|&i| recalls[i] == Recall::New)
        .collect();
    if let Some(l) = likeness {
        // Stable: equal likeness keeps frame order.
        new.sort_by(|&a, &b| l[b].total_cmp(&l[a]));
    }
    let due = (0..recalls.len()).filter(|&i| matches!(recalls[i], Recall::Due(_)));
    let mut chosen: Vec<usize> = new.into_iter().chain(due).collect();
    let budget = labels.budget();
    let unclassified = if budget > 0 && chosen.len() > budget {
        chosen.split_off(budget)
    } else {
        Vec::new()
    };
    chosen.sort_unstable();
    let todo = FrameObjects {
        objects: chosen.iter().map(|&i| objects.objects[i].clone()).collect(),
        ..Default::default()
    };
    let fresh = predict(classifier, h, rgb_bytes, &todo)?;
    let mut predictions: Vec<Prediction> = recalls
        .iter()
        .map(|r| match *r {
            Recall::Kept(p) | Recall::Due(p) => Some(p.into()),
            Recall::New => None,
        })
        .collect();
    for (&i, p) in chosen.iter().zip(fresh) {
        let o = &objects.objects[i];
        if let Some(p) = p {
            labels.remember(o.gt.obj_id, o.bbox, (p.obj_id, p.score), h.seq);
        }
        predictions[i] = p;
    }
    let mut unclassified: Vec<usize> = unclassified
        .into_iter()
        .filter(|&i| recalls[i] == Recall::New)
        .collect();
    unclassified.sort_unstable();
    Ok(Stage1 {
        predictions,
        classified: chosen.len(),
        unclassified,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::FrameObject;
    use posepipe_config::TrackParams;
    use posepipe_ipc::msg::GtObject;

    fn boxes(n: u32) -> FrameObjects {
        FrameObjects {
            objects: (1..=n)
                .map(|id| FrameObject {
                    bbox: [id as i32 * 60, 0, 50, 50],
                    pixels: None,
                    gt: GtObject {
                        obj_id: id,
                        ..Default::default()
                    },
                })
                .collect(),
            ..Default::default()
        }
    }

    #[test]
    fn the_budget_classifies_new_boxes_in_turn_and_due_ones_after() {
        let mut labels = Labels::new(TrackParams {
            classify_per_frame: Some(1),
            reclassify_every_n_frames: Some(3),
            ..Default::default()
        });
        let objects = boxes(3);
        // Without a classifier stage 1 answers the annotated instance (probability 1).
        let mut frame = |seq: u64| {
            let h = FrameHeader {
                seq,
                ..Default::default()
            };
            predict_unlabelled(None, &mut labels, &h, &[], &objects, None).unwrap()
        };
        let s = frame(0);
        assert_eq!(s.predictions, [Some((1, 1.0).into()), None, None]);
        assert_eq!((s.classified, s.unclassified), (1, vec![1, 2]));
        let s = frame(1);
        assert_eq!(
            s.predictions,
            [Some((1, 1.0).into()), Some((2, 1.0).into()), None]
        );
        assert_eq!((s.classified, s.unclassified), (1, vec![2]));
        let s = frame(2);
        assert_eq!((s.classified, s.unclassified.len()), (1, 0));
        assert!(s.predictions.iter().all(Option::is_some));
        // Box 1 is due at frame 3, box 2 at 4; one a frame, each keeping its label meanwhile.
        for seq in 3..=5 {
            let s = frame(seq);
            assert_eq!((s.classified, s.unclassified.len()), (1, 0), "frame {seq}");
            assert!(s.predictions.iter().all(Option::is_some));
        }
    }

    #[test]
    fn with_a_likeness_the_likeliest_new_box_goes_first() {
        let mut labels = Labels::new(TrackParams {
            classify_per_frame: Some(1),
            ..Default::default()
        });
        let h = FrameHeader::default();
        let s = predict_unlabelled(
            None,
            &mut labels,
            &h,
            &[],
            &boxes(3),
            Some(&[0.1, 0.7, 0.7]),
        )
        .unwrap();
        assert_eq!(
            s.predictions,
            [None, Some((2, 1.0).into()), None],
            "a tie keeps frame order"
        );
        assert_eq!(s.unclassified, [0, 2]);
    }
}
