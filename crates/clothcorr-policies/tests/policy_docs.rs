//! docs/policies.md documents every preset and every key of every policy (a new key or preset
//! without a row there fails here).

use clothcorr_policies::config::{PolicyConfig, presets, resolve};

#[test]
fn every_preset_and_key_is_documented() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/policies.md");
    let doc = std::fs::read_to_string(path).expect("docs/policies.md is shipped");
    for preset in presets().unwrap() {
        assert!(
            doc.contains(&format!("| `{}` |", preset.name)),
            "preset {} in policies.md",
            preset.name
        );
        let config = resolve(&preset.name, &[]).unwrap().config;
        assert!(doc.contains(&format!("`{}`", config.label())), "label of {}", preset.name);
        let kinds_with_keys = matches!(
            config,
            PolicyConfig::Ffan(_) | PolicyConfig::Hac(_) | PolicyConfig::OracleFlow(_)
        );
        for key in config.to_table().keys().filter(|k| *k != "policy") {
            assert!(
                kinds_with_keys && doc.contains(&format!("| `{key}` |")),
                "{} key `{key}` has a row in docs/policies.md",
                config.kind()
            );
        }
    }
}
