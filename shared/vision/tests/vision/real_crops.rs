//! The real UW RGB-D Object crops through the whole stage-1 path: list, CNN features,
//! standardize, logistic regression, held-out accuracy. The set is tiny (4 instances, 2-3
//! views each), so this checks the path, not the number.

use crate::common;

use posepipe_datasets::crops::{list, Format, Selection};
use posepipe_vision::classifier::ClassifierModel;
use posepipe_vision::features::FeatureSet;
use posepipe_vision::logreg::LogRegParams;
use posepipe_vision::Backbone;

#[test]
fn uw_object_crops_one_view_per_instance_held_out() {
    let Some(_) = common::models_dir() else {
        return;
    };
    let Some(data) = posepipe_cloud::shared_data::dir() else {
        return;
    };
    let listing = list(
        &data.join("uw/rgbd-cropped-dataset"),
        Format::UwObject,
        &Selection::default(),
    )
    .unwrap();
    for name in ["lite0", "lite0-int8", "mobilenetv2"] {
        let mut backbone = Backbone::from_name(name, 2).unwrap();
        let set = FeatureSet::extract(&mut backbone, name, &listing).unwrap();
        assert!(set.failures.is_empty(), "{:?}", set.failures);
        assert_eq!((set.len(), set.dim), (10, 1000));
        let (train, held) = set.hold_out_per_label(1);
        assert_eq!((train.len(), held.len()), (6, 4));
        let (model, report) = ClassifierModel::train(
            &train.rows,
            &train.labels,
            train.backbone.clone().unwrap(),
            "uw",
            &LogRegParams::default(),
        )
        .unwrap();
        assert!(report.converged);
        let correct = (0..held.len())
            .filter(|&i| model.labels[model.predict(held.row(i)).best().0] == held.labels[i])
            .count();
        println!("{name}: held-out accuracy {correct}/4 on real UW crops");
        assert!(correct >= 2, "{name}: {correct}/4 held-out views correct");

        // The saved file round-trips and predicts the same.
        let path = std::env::temp_dir().join(format!("pp-clf-{name}-{}.json", std::process::id()));
        model.save(&path).unwrap();
        let loaded = ClassifierModel::load(&path).unwrap();
        assert!(
            loaded == model,
            "the classifier file does not round-trip exactly"
        );
        std::fs::write(&path, b"{\"format\": \"something else\"}").unwrap();
        let e = ClassifierModel::load(&path).unwrap_err().to_string();
        assert!(
            e.contains(path.file_name().unwrap().to_str().unwrap()),
            "{e}"
        );
        std::fs::remove_file(&path).ok();
    }
}
