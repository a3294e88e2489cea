#![no_main]
use libfuzzer_sys::fuzz_target;

// A BOP dataset's JSON files from one input: the parts between 0xFF bytes are camera.json,
// scene_camera.json, scene_gt.json, scene_gt_info.json and models_info.json of a one-scene
// dataset in a per-process temp folder.
fuzz_target!(|data: &[u8]| {
    let root = std::env::temp_dir().join(format!("posepipe-fuzz-bop-{}", std::process::id()));
    let scene = root.join("test/000000");
    std::fs::create_dir_all(&scene).unwrap();
    std::fs::create_dir_all(root.join("models")).unwrap();
    let files = [
        root.join("camera.json"),
        scene.join("scene_camera.json"),
        scene.join("scene_gt.json"),
        scene.join("scene_gt_info.json"),
        root.join("models/models_info.json"),
    ];
    let mut parts = data.split(|b| *b == 0xFF);
    for f in &files {
        match parts.next() {
            Some(p) => std::fs::write(f, p).unwrap(),
            None => {
                let _ = std::fs::remove_file(f);
            }
        }
    }
    let Ok(ds) = posepipe_datasets::bop::Dataset::open(&root) else {
        return;
    };
    if let Ok(s) = ds.scene("test", 0) {
        for f in s.frames.values() {
            for o in &f.objects {
                if let Some([_, _, w, h]) = o.bbox_visib {
                    assert!(w >= 0 && h >= 0);
                }
            }
        }
    }
    let _ = ds.models_info();
});
