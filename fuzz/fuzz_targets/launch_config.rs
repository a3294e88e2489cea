#![no_main]
use libfuzzer_sys::fuzz_target;

// The launch config goes through a file path (errors name it); a config that loads (and so
// passed its own checks) survives a round trip through TOML.
fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("posepipe-fuzz-config-{}.toml", std::process::id()));
    std::fs::write(&path, data).unwrap();
    if let Ok(cfg) = posepipe_config::Config::load(&path) {
        let text = toml::to_string(&cfg).unwrap();
        std::fs::write(&path, text).unwrap();
        assert_eq!(posepipe_config::Config::load(&path).unwrap(), cfg);
    }
});
