//! The shipped config files parse, validate and equal what they claim.

#![allow(clippy::unwrap_used)]

use sacmoe_core::config::RawConfig;

#[test]
fn shipped_configs_are_valid() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            RawConfig::from_toml(&text, &path.display().to_string()).unwrap().validate().unwrap();
            seen += 1;
        }
    }
    assert!(seen >= 1);
    let text = std::fs::read_to_string(format!("{dir}/sac-pendulum.toml")).unwrap();
    assert_eq!(
        RawConfig::from_toml(&text, "sac-pendulum.toml").unwrap(),
        RawConfig::default(),
        "the file documents the defaults"
    );
}

#[test]
fn the_racetrack_config_documents_the_racetrack_defaults() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let text = std::fs::read_to_string(format!("{dir}/sac-moe-racetrack.toml")).unwrap();
    let cfg = RawConfig::from_toml(&text, "sac-moe-racetrack.toml").unwrap();
    assert_eq!(cfg.env.racetrack, sacmoe_core::config::RacetrackOptions::default());
    assert_eq!(cfg.moe, sacmoe_core::config::MoeConfig::default());
}
