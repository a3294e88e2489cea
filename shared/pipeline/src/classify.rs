//! Stage 1 on a frame: every carried box is cropped, run through the CNN and classified by the
//! logistic regression (or, with the classifier disabled, takes the ground-truth instance:
//! the paper's oracle).

use posepipe_cloud::rgbd::RgbImage;
use posepipe_ipc::msg::FrameHeader;
use posepipe_vision::{Classifier, PixelBox};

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

/// Per carried box of the header, the predicted instance and its probability (`None`: the box
/// could not be cropped, or its label is not an instance id), or the ground-truth instance
/// with probability 1 when there is no classifier.
pub fn predict(
    classifier: Option<&mut Classifier>,
    h: &FrameHeader,
    rgb_bytes: &[u8],
) -> Result<Vec<Option<(u32, f32)>>, StageError> {
    let gt = h.objects();
    let Some(c) = classifier else {
        return Ok(gt.iter().map(|g| Some((g.obj_id, 1.0))).collect());
    };
    let boxes: Vec<PixelBox> = gt
        .iter()
        .map(|g| {
            let [x, y, w, hh] = g.bbox.map(i64::from);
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
                c.label(cls).parse::<u32>().ok().map(|id| (id, score as f32))
            })
        })
        .collect())
}
