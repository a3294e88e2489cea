//! Instance classification accuracy overall, per scene (the paper's per-scene table) and per
//! instance (recall of each true label).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// One classified box: its group (scene), true label and predicted label (`None`: the box
/// could not be classified, which counts as wrong).
#[derive(Debug, Clone, PartialEq)]
pub struct Classified {
    pub scene: String,
    pub truth: String,
    pub predicted: Option<String>,
}

/// Correct out of total.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Count {
    pub correct: usize,
    pub total: usize,
    pub accuracy: f64,
}

impl Count {
    pub fn add(&mut self, ok: bool) {
        self.total += 1;
        self.correct += ok as usize;
        self.accuracy = self.correct as f64 / self.total as f64;
    }
}

/// Accuracy overall, by scene and by true instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Accuracy {
    pub overall: Count,
    pub per_scene: BTreeMap<String, Count>,
    pub per_instance: BTreeMap<String, Count>,
}

impl Accuracy {
    pub fn of(items: &[Classified]) -> Accuracy {
        let mut a = Accuracy::default();
        for c in items {
            let ok = c.predicted.as_deref() == Some(c.truth.as_str());
            a.overall.add(ok);
            a.per_scene.entry(c.scene.clone()).or_default().add(ok);
            a.per_instance.entry(c.truth.clone()).or_default().add(ok);
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(scene: &str, truth: &str, predicted: Option<&str>) -> Classified {
        Classified {
            scene: scene.into(),
            truth: truth.into(),
            predicted: predicted.map(Into::into),
        }
    }

    #[test]
    fn counts_by_hand() {
        let a = Accuracy::of(&[
            c("1", "mug", Some("mug")),
            c("1", "can", Some("mug")),
            c("2", "can", Some("can")),
            c("2", "mug", None),
        ]);
        assert_eq!((a.overall.correct, a.overall.total), (2, 4));
        assert_eq!(a.overall.accuracy, 0.5);
        assert_eq!(a.per_scene["1"].accuracy, 0.5);
        assert_eq!(a.per_instance["can"].correct, 1);
        assert_eq!(a.per_instance["mug"].total, 2);
        assert_eq!(Accuracy::of(&[]).overall.total, 0);
    }
}
