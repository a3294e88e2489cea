//! UW readers on the real files in `../shared/data/uw/`.

use std::collections::BTreeSet;

use posepipe_cloud::{rgbd, shared_data};
use posepipe_datasets::uw;

#[test]
fn table_1_labels_match_source_md() {
    let Some(path) = shared_data::file("uw/rgbd-scenes/table/table_1.mat") else {
        return;
    };
    let frames = uw::read_scene_labels(&path).unwrap();
    assert_eq!(frames.len(), 125);
    assert!(frames[0].is_empty(), "frame 1 has no boxes");
    assert_eq!(frames.iter().filter(|f| !f.is_empty()).count(), 124);
    assert_eq!(frames.iter().map(Vec::len).sum::<usize>(), 740);
    let instances: BTreeSet<String> = frames
        .iter()
        .flatten()
        .map(uw::UwBox::instance_name)
        .collect();
    let expected = [
        "bowl_2",
        "cap_1",
        "cap_4",
        "cereal_box_4",
        "coffee_mug_1",
        "coffee_mug_4",
        "flashlight_3",
        "soda_can_4",
    ];
    assert_eq!(instances, expected.iter().map(|s| s.to_string()).collect());
    for b in frames.iter().flatten() {
        let [x, y, w, h] = b.xywh();
        assert!(
            x >= 0 && y >= 0 && w > 0 && h > 0 && x + w <= 640 && y + h <= 480,
            "{b:?}"
        );
    }
}

#[test]
fn crops_sit_where_loc_txt_says() {
    let Some(root) = shared_data::dir() else {
        return;
    };
    let cropped = root.join("uw/rgbd-cropped-dataset");
    let mut checked = 0;
    for cat in std::fs::read_dir(&cropped).unwrap() {
        let cat = cat.unwrap().path();
        for inst in std::fs::read_dir(&cat).unwrap() {
            let inst = inst.unwrap().path();
            let rel = inst.strip_prefix(&cropped).unwrap().to_owned();
            let mut names: Vec<String> = std::fs::read_dir(&inst)
                .unwrap()
                .filter_map(|e| {
                    e.unwrap()
                        .file_name()
                        .to_string_lossy()
                        .strip_suffix("_loc.txt")
                        .map(str::to_owned)
                })
                .collect();
            names.sort();
            for name in names {
                let crop = uw::object_view(&inst, &name, false).unwrap();
                let full_dir = root.join("uw/rgbd-uncropped-dataset").join(&rel);
                let full = uw::object_view(&full_dir, &name, true).unwrap();
                assert_eq!(crop.origin, full.origin, "{name}");
                let (c_rgb, f_rgb) = (
                    rgbd::load_rgb(&crop.rgb).unwrap(),
                    rgbd::load_rgb(&full.rgb).unwrap(),
                );
                let (c_d, f_d) = (
                    rgbd::load_depth_png(&crop.depth).unwrap(),
                    rgbd::load_depth_png(&full.depth).unwrap(),
                );
                let (ox, oy) = crop.origin;
                for row in 0..c_rgb.height {
                    for col in 0..c_rgb.width {
                        let ci = (row * c_rgb.width + col) as usize;
                        let fi = ((row + oy) * f_rgb.width + col + ox) as usize;
                        assert_eq!(c_rgb.data[ci], f_rgb.data[fi], "{name} rgb at {col},{row}");
                        assert_eq!(c_d.data[ci], f_d.data[fi], "{name} depth at {col},{row}");
                    }
                }
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 10);
}

#[test]
fn corrupt_label_files_are_errors() {
    let Some(path) = shared_data::file("uw/rgbd-scenes/table/table_1.mat") else {
        return;
    };
    let bytes = std::fs::read(&path).unwrap();
    let dir = std::env::temp_dir().join(format!("posepipe-uw-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty.mat", Vec::new()),
        ("header_only.mat", bytes[..128].to_vec()),
        ("cut.mat", bytes[..bytes.len() / 2].to_vec()),
        ("garbage.mat", {
            let mut b = bytes.clone();
            for x in &mut b[140..400] {
                *x ^= 0x5a;
            }
            b
        }),
        ("not_mat.mat", b"hello".repeat(40)),
    ];
    for (name, data) in cases {
        let p = dir.join(name);
        std::fs::write(&p, data).unwrap();
        let err = uw::read_scene_labels(&p).unwrap_err().to_string();
        assert!(err.contains(name), "{err}");
    }
}

#[test]
fn labelled_crops_of_the_real_uw_layouts() {
    use posepipe_datasets::crops::{list, Format, Selection};
    let Some(uw) = posepipe_cloud::shared_data::dir().map(|d| d.join("uw")) else {
        return;
    };
    let objects = uw.join("rgbd-cropped-dataset");
    assert_eq!(Format::detect(&objects), Format::UwObject);
    let l = list(&objects, Format::UwObject, &Selection::default()).unwrap();
    assert_eq!(l.images.len(), 10);
    let labels: std::collections::BTreeSet<_> =
        l.images.iter().map(|i| i.boxes[0].label.clone()).collect();
    assert_eq!(
        labels.into_iter().collect::<Vec<_>>(),
        ["apple_1", "ball_1", "bowl_1", "cell_phone_1"]
    );

    let scenes = uw.join("rgbd-scenes/table");
    assert_eq!(Format::detect(&scenes), Format::UwScenes);
    let all = list(&scenes, Format::UwScenes, &Selection::default()).unwrap();
    // Frames 5, 30, 51, 110 are on disk with boxes (frame 1 has none); 120 labelled are not.
    let frames: Vec<u32> = all.images.iter().map(|i| i.frame).collect();
    assert_eq!(frames, [5, 30, 51, 110]);
    assert_eq!(all.missing.len(), 124 - 4);
    let some = list(
        &scenes,
        Format::UwScenes,
        &Selection {
            frames: Some((1, 40)),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(
        some.images.iter().map(|i| i.frame).collect::<Vec<_>>(),
        [5, 30]
    );
    assert!(some.images[0].boxes.iter().all(|b| b.label.contains('_')));
}
