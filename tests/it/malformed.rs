//! The malformed-input regression corpus (tests/data/malformed/FORMAT/*): every file goes through FORMAT's reader,
//! which must return an error that names the file: never Ok, never a panic, never a hang (10 s each), whatever the
//! bytes. The corpus holds the reproductions of issue 12 and what the fuzzers (fuzz/, scripts/fuzz) found.

use posemble::io::{bop, detections, models, models_info, npy, results_csv};
use posemble::nets::weights;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

/// The most one reader may take on one corpus file before it counts as a hang.
const HANG_LIMIT: Duration = Duration::from_secs(10);

/// FORMAT's reader on `path`: Ok(()) when it accepted the file, Err(message) when it refused it.
fn read_as(format: &str, path: &Path) -> Result<(), String> {
    let msg = |e: posemble::Error| e.to_string();
    match format {
        "ply" | "obj" => models::load_mesh(path).map(drop).map_err(msg),
        "models_info" => models_info::read_models_info(path).map(drop).map_err(msg),
        "scene_camera" => bop::read_scene_camera(path).map(drop).map_err(msg),
        "scene_gt" => bop::read_scene_gt(path).map(drop).map_err(msg),
        "scene_gt_info" => bop::read_scene_gt_info(path).map(drop).map_err(msg),
        "targets" => bop::read_targets(path).map(drop).map_err(msg),
        "results_csv" => results_csv::read_results_csv(path).and_then(|r| results_csv::check_times(&r)).map_err(msg),
        "detections" => detections::read_detections(path)
            .and_then(|dets| {
                dets.iter().filter_map(|d| d.segmentation.as_ref()).try_for_each(|rle| rle.to_mask().map(drop))
            })
            .map_err(msg),
        "npy" => npy::read_npy_f32(path).map(drop).map_err(msg),
        "safetensors" | "ckpt" => {
            weights::read_state_dict(path).and_then(|_| weights::load_member(path)).map(drop).map_err(msg)
        }
        other => panic!("tests/data/malformed/{other}/: no reader for this folder (add one to malformed::read_as)"),
    }
}

/// Corpus files: everything under tests/data/malformed/FORMAT/ except notes and the scripts that made them.
fn corpus() -> Vec<(String, PathBuf)> {
    let root = crate::common::data("malformed");
    let mut files = Vec::new();
    for dir in std::fs::read_dir(&root).expect("tests/data/malformed exists") {
        let dir = dir.expect("corpus folder").path();
        if !dir.is_dir() {
            continue;
        }
        let format = dir.file_name().expect("folder name").to_string_lossy().into_owned();
        for f in std::fs::read_dir(&dir).expect("corpus folder readable") {
            let f = f.expect("corpus file").path();
            let name = f.file_name().expect("file name").to_string_lossy().into_owned();
            if f.is_file() && !name.ends_with(".md") && !name.starts_with("make_") {
                files.push((format.clone(), f));
            }
        }
    }
    files.sort();
    files
}

#[test]
fn every_malformed_input_is_an_error_naming_its_file() {
    let files = corpus();
    assert!(files.len() >= 20, "the corpus holds {} files; issue 12's reproductions alone are more", files.len());
    let mut failures = Vec::new();
    for (format, path) in &files {
        let (tx, rx) = mpsc::channel();
        let (format_t, path_t) = (format.clone(), path.clone());
        // A thread per file: a panic is caught as the thread's result, a hang as a receive timeout.
        std::thread::spawn(move || {
            let outcome = std::panic::catch_unwind(|| read_as(&format_t, &path_t));
            let _ = tx.send(outcome);
        });
        let shown = path.strip_prefix(crate::common::data("")).unwrap_or(path).display().to_string();
        match rx.recv_timeout(HANG_LIMIT) {
            Err(_) => failures.push(format!("{shown}: no answer within {HANG_LIMIT:?} (hang)")),
            Ok(Err(_)) => failures.push(format!("{shown}: the reader panicked")),
            Ok(Ok(Ok(()))) => failures.push(format!("{shown}: accepted, but it is malformed")),
            Ok(Ok(Err(message))) => {
                let name = path.file_name().expect("file name").to_string_lossy();
                if !message.contains(name.as_ref()) {
                    failures.push(format!("{shown}: the error does not name the file: {message}"));
                }
            }
        }
    }
    eprintln!("malformed corpus: {} files, {} failures", files.len(), failures.len());
    assert!(failures.is_empty(), "{} of {} corpus files:\n{}", failures.len(), files.len(), failures.join("\n"));
}
