//! Shared test helpers: replayable seeds (suite seed from POSEMBLE_TEST_SEED, mixed with the test name).
#![allow(dead_code)]

use std::path::PathBuf;

/// The seed for a test: a hash of the suite seed and the test's name; printed so a failure can be replayed.
pub fn seed(test_name: &str) -> u64 {
    let suite: u64 = std::env::var("POSEMBLE_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(20261215);
    let s = posemble::rng::seed_from_name(test_name) ^ suite.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    eprintln!("[seed] {test_name}: {s} (suite seed {suite}; set POSEMBLE_TEST_SEED to change)");
    s
}

/// Path under tests/data.
pub fn data(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(rel)
}

/// Path under assets/.
pub fn asset(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets").join(rel)
}

/// A fresh temporary directory for a test.
pub fn tmp_dir(test_name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("posemble-test-{}-{}", test_name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// A 1-image synthetic BOP set written into a fresh temp dir: the 3 shipped T-LESS-like parts (3 objects), at
/// 320×240 with LM-O's K halved, `seed` for every random choice (shared by the engine and query-calibration tests).
pub fn tless_dataset_320x240(test_name: &str, seed: u64) -> PathBuf {
    use posemble::synth::{synthesize, SynthConfig};
    let dir = tmp_dir(test_name);
    let models = posemble::io::models::ModelSet::load(asset("models/tless_like")).expect("models");
    let mut cfg = SynthConfig { scenes: 1, images_per_scene: 1, seed, ..Default::default() };
    cfg.scene.objects_per_image = (3, 3);
    let k = cfg.scene.k;
    cfg.scene.k = posemble::Intrinsics::new(k.fx * 0.5, k.fy * 0.5, (k.cx + 0.5) * 0.5 - 0.5, (k.cy + 0.5) * 0.5 - 0.5)
        .expect("K");
    cfg.scene.width = 320;
    cfg.scene.height = 240;
    synthesize(crate::gpu_shared::ctx(), crate::gpu_shared::renderer(), &models, &cfg, &dir, |_, _| {}).expect("synth");
    dir
}
