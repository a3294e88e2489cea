//! The live pipeline on a recording without annotations: a TUM-style folder (rgb.txt and
//! depth.txt with timestamps) made from the fixture's frames, boxes found in depth, poses
//! registered; a corrupt depth image and a missing one are skipped, counted, and the run goes
//! on; a frame without depth gives no objects and its reason is counted.

use posepipe_system_tests::*;

#[test]
fn a_tum_recording_runs_with_detected_boxes_and_bad_pairs_are_skipped() {
    let f = fixture();
    let Some(classifier) = &f.classifier else {
        panic!("models missing (run deploy/setup.sh): detected boxes need the classifier");
    };
    let rec = f.dir.join("tum");
    std::fs::create_dir_all(rec.join("rgb")).unwrap();
    std::fs::create_dir_all(rec.join("depth")).unwrap();
    let scene = f.dir.join("synth/test/000000");
    let (mut rgb_txt, mut depth_txt) = (String::from("# colour\n"), String::from("# depth\n"));
    let mut good = 0;
    for (i, entry) in std::fs::read_dir(scene.join("rgb"))
        .unwrap()
        .flatten()
        .enumerate()
    {
        let name = entry.file_name().to_string_lossy().into_owned();
        std::fs::copy(entry.path(), rec.join("rgb").join(&name)).unwrap();
        std::fs::copy(
            scene.join("depth").join(&name),
            rec.join("depth").join(&name),
        )
        .unwrap();
        let t = 100.0 + i as f64 / 30.0;
        rgb_txt += &format!("{t:.6} rgb/{name}\n");
        depth_txt += &format!("{:.6} depth/{name}\n", t + 0.004);
        good += 1;
    }
    // A corrupt depth image, and a pair whose depth file is missing.
    let first = std::fs::read_dir(rec.join("rgb"))
        .unwrap()
        .flatten()
        .next()
        .unwrap()
        .path();
    std::fs::copy(&first, rec.join("rgb/corrupt.png")).unwrap();
    std::fs::write(rec.join("depth/corrupt.png"), b"not a png").unwrap();
    std::fs::copy(&first, rec.join("rgb/orphan.png")).unwrap();
    rgb_txt += "200.000000 rgb/corrupt.png\n201.000000 rgb/orphan.png\n";
    depth_txt += "200.001000 depth/corrupt.png\n201.001000 depth/orphan.png\n";
    // A readable pair with no depth at all (a covered sensor).
    let (w, h) = image::image_dimensions(&first).unwrap();
    image::ImageBuffer::<image::Luma<u16>, _>::new(w, h)
        .save(rec.join("depth/blank.png"))
        .unwrap();
    std::fs::copy(&first, rec.join("rgb/blank.png")).unwrap();
    rgb_txt += "202.000000 rgb/blank.png\n";
    depth_txt += "202.001000 depth/blank.png\n";
    std::fs::write(rec.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(rec.join("depth.txt"), depth_txt).unwrap();

    let run = "tum-detected";
    let cfg = config(run, "");
    edit_config(
        &cfg,
        "[source]\n",
        "[source]\nformat = \"tum\"\ncamera = { fx = 570.3, fy = 570.3, cx = 319.5, cy = 239.5, depth_scale_m = 0.001 }\n",
    );
    edit_config(
        &cfg,
        "[classifier]\n",
        "[detector]\nkind = \"depth\"\n[classifier]\n",
    );
    edit_config(
        &cfg,
        &format!("dataset = \"{}\"", f.dir.join("synth").display()),
        &format!("dataset = \"{}\"", rec.display()),
    );
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains(&classifier.display().to_string()), "{text}");
    assert_success(&launch(&cfg));
    let s = summary(run);
    assert_eq!(s["frames_sent"], good + 1, "{s}");
    assert_eq!(s["frames_skipped_at_source"], 2, "{s}");
    assert_eq!(s["frames_received"], good + 1, "{s}");
    assert_eq!(s["frames_without_objects"]["no_valid_depth"], 1, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    let lines = results(run);
    assert!(!lines.is_empty(), "{s}");
    // Proposals, not annotations: no ground truth, and poses found for most of them.
    assert!(lines.iter().all(|l| l["gt_obj_id"] == 0), "{lines:?}");
    let found = lines.iter().filter(|l| l["status"] == "found").count();
    assert!(found * 2 >= lines.len(), "{found} of {} found", lines.len());
}
