#![no_main]
use libfuzzer_sys::fuzz_target;

// A classifier file (the regression weights and the backbone it names) from a temp path.
fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("posepipe-fuzz-classifier-{}.json", std::process::id()));
    std::fs::write(&path, data).unwrap();
    let _ = posepipe_vision::classifier::ClassifierModel::load(&path);
});
