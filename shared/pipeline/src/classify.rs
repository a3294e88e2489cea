//! Stage 1 on a frame: every carried box is cropped, run through the CNN and classified by the
//! logistic regression (or, with the classifier disabled, takes the ground-truth instance:
//! the paper's oracle).

use posepipe_cloud::rgbd::RgbImage;
use posepipe_ipc::msg::FrameHeader;
use posepipe_vision::{Classifier, PixelBox};

use crate::plan::FrameObjects;
use crate::track::Labels;
use crate::{Config, StageError};

/// The config's classifier, or `None` when stage 1 is disabled.
pub fn load_classifier(cfg: &Config) -> Result<Option<Classifier>, StageError> {
    if !cfg.classifier.enabled {
        return Ok(None);
    }
    Ok(Some(Classifier::load(
        &cfg.classifier.model,
        cfg.classifier.threads,
    )?))
}

/// A box's predicted instance and its probability.
pub type Prediction = Option<(u32, f32)>;

/// Per object, the predicted instance and its probability (`None`: the box could not be
/// cropped, or its label is not an instance id), or, when there is no classifier, the
/// annotated instance with probability 1 (instance 0 with probability 0 for a proposal).
pub fn predict(
    classifier: Option<&mut Classifier>,
    h: &FrameHeader,
    rgb_bytes: &[u8],
    objects: &FrameObjects,
) -> Result<Vec<Prediction>, StageError> {
    let objects = &objects.objects;
    let Some(c) = classifier else {
        return Ok(objects
            .iter()
            .map(|o| Some((o.gt.obj_id, if o.gt.obj_id == 0 { 0.0 } else { 1.0 })))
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
                let (cls, score) = p.best();
                c.label(cls)
                    .parse::<u32>()
                    .ok()
                    .map(|id| (id, score as f32))
            })
        })
        .collect())
}

/// [`predict`] with tracking: a box that continues a labelled one keeps its instance
/// ([`Labels::recall`]), the others go through stage 1 and are remembered. Also how many
/// went through stage 1.
pub fn predict_unlabelled(
    classifier: Option<&mut Classifier>,
    labels: &mut Labels,
    h: &FrameHeader,
    rgb_bytes: &[u8],
    objects: &FrameObjects,
) -> Result<(Vec<Prediction>, usize), StageError> {
    labels.begin_frame(h.scene_id, h.seq);
    let kept: Vec<Prediction> = objects
        .objects
        .iter()
        .map(|o| labels.recall(o.gt.obj_id, o.bbox, h.seq))
        .collect();
    let todo = FrameObjects {
        objects: objects
            .objects
            .iter()
            .zip(&kept)
            .filter(|(_, k)| k.is_none())
            .map(|(o, _)| o.clone())
            .collect(),
        ..Default::default()
    };
    let mut fresh = predict(classifier, h, rgb_bytes, &todo)?.into_iter();
    let predictions = objects
        .objects
        .iter()
        .zip(kept)
        .map(|(o, k)| {
            k.or_else(|| {
                let p = fresh.next().flatten();
                if let Some(p) = p {
                    labels.remember(o.gt.obj_id, o.bbox, p, h.seq);
                }
                p
            })
        })
        .collect();
    Ok((predictions, todo.objects.len()))
}
