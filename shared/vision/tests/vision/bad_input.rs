//! Bad models, boxes and images: a clear error naming the file or box, the rest still done.

use crate::common;

use posepipe_vision::{Backbone, BackboneConfig, BoxError, LoadError, PixelBox};

fn lite0_config() -> BackboneConfig {
    BackboneConfig::load(posepipe_vision::home::backbone_config_path("lite0")).unwrap()
}

#[test]
fn missing_and_corrupt_model_files_are_named() {
    let Some(_) = common::models_dir() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("pp-badmodel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    let mut config = lite0_config();
    config.model = dir.join("absent.onnx");
    let e = Backbone::load(config.clone(), 1).err().unwrap();
    assert!(matches!(e, LoadError::MissingModel(_)), "{e}");
    assert!(e.to_string().contains("absent.onnx"));

    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"this is not a protobuf").unwrap();
    config.model = corrupt;
    let e = Backbone::load(config.clone(), 1).err().unwrap();
    assert!(matches!(e, LoadError::Model { .. }), "{e}");
    assert!(e.to_string().contains("corrupt.onnx"), "{e}");

    let mut wrong_output = lite0_config();
    wrong_output.output = "probabilities".into();
    let e = Backbone::load(wrong_output, 1).err().unwrap();
    assert!(
        e.to_string().contains("probabilities") && e.to_string().contains("logits"),
        "{e}"
    );

    let e = Backbone::from_name(dir.join("nothing.toml").to_str().unwrap(), 1)
        .err()
        .unwrap();
    assert!(e.to_string().contains("nothing.toml"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_boxes_get_their_own_error_and_the_rest_is_classified() {
    let Some(_) = common::models_dir() else {
        return;
    };
    let photos = posepipe_vision::home::home().join("wheels/unpacked/skimage/data");
    let image = posepipe_cloud::rgbd::load_color(photos.join("coffee.png")).unwrap();
    let mut backbone = Backbone::from_name("lite0", 1).unwrap();
    let boxes = [
        PixelBox::new(0, 0, 0, 10),
        PixelBox::whole(&image),
        PixelBox::new(500, 300, 200, 200),
        PixelBox::new(100, 100, 200, 200),
    ];
    let out = backbone.features(&image, &boxes).unwrap();
    assert!(matches!(out[0], Err(BoxError::Empty(_))));
    assert!(matches!(out[2], Err(BoxError::OutsideImage { .. })));
    assert!(out[2].as_ref().unwrap_err().to_string().contains("600x400"));
    assert_eq!(out[1].as_ref().unwrap().len(), 1000);
    assert_eq!(out[3].as_ref().unwrap().len(), 1000);
    // The good boxes' features equal those computed without the bad ones.
    let clean = backbone.features(&image, &[boxes[1], boxes[3]]).unwrap();
    for (a, b) in [(&out[1], &clean[0]), (&out[3], &clean[1])] {
        let d = a
            .as_ref()
            .unwrap()
            .iter()
            .zip(b.as_ref().unwrap())
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(d < 1e-3, "{d}");
    }
}

#[test]
fn grey_and_16_bit_images_are_refused_by_the_colour_loader() {
    let dir = std::env::temp_dir().join(format!("pp-badimg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let grey = dir.join("grey.png");
    image::GrayImage::from_pixel(8, 8, image::Luma([100]))
        .save(&grey)
        .unwrap();
    let deep = dir.join("deep.png");
    image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_pixel(8, 8, image::Rgb([1, 2, 3]))
        .save(&deep)
        .unwrap();
    for path in [&grey, &deep] {
        let e = posepipe_cloud::rgbd::load_color(path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(path.file_name().unwrap().to_str().unwrap()) && e.contains("RGB"),
            "{e}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
