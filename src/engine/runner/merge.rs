//! `posemble merge`: joins the folders of a run's shards into the folder the whole run writes — run.json without
//! the shard, `images.jsonl` with each image's line as its shard wrote it, in the run's image order, and the member
//! and ensemble CSVs made from those lines by the runner's own writer — so the merged folder is byte for byte the
//! single-process run's (its wall-clock fields, `time_s`/`timings` and the CSVs' `time`, aside: they are the
//! shards' own). Checked first, before anything is written: one configuration (run.json less `shard`, the member
//! count and the run's image list of `shard.json`), no shard still being written, no image in two folders, every
//! image of the run present (the missing ones named, with the shard that should hold them). [`finished_run`]
//! reads a finished run folder back, for the reports.

use super::lines::{read_lines, write_csvs, ImageLine};
use super::lock::{self, LOCK_FILE};
use super::shard::{first_difference, Shard, ShardFile, SHARD_FILE};
use super::RunSummary;
use crate::engine::StageTimings;
use crate::io::json_strict::parse_json_strict;
use crate::{Error, Result};
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// How many missing images an error lists by name.
const MISSING_LISTED: usize = 10;

/// One shard folder of a merge.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MergedShard {
    /// The folder.
    pub dir: PathBuf,
    /// Its shard.
    pub shard: Shard,
    /// Images it gave to the merge.
    pub images: usize,
}

/// What [`merge_runs`] wrote.
#[derive(Clone, Debug, Serialize)]
pub struct MergeSummary {
    /// The merged run, as [`super::run_dataset`] would summarise it (every image resumed, none run now).
    pub run: RunSummary,
    /// The shard folders, in the order given.
    pub shards: Vec<MergedShard>,
    /// Lines of images outside the run's image list, left out (a shard once run with a larger `--max-images`
    /// keeps those lines, and the whole run's CSVs leave them out too).
    pub lines_left_out: usize,
}

/// A finished run's folder, read back by [`finished_run`].
#[derive(Clone, Debug)]
pub struct FinishedRun {
    /// Its CSVs and counts (no timings: those of the images run are in its lines).
    pub summary: RunSummary,
    /// The dataset it ran on (run.json's `dataset`, canonical where it ran).
    pub dataset: PathBuf,
    /// The split (run.json's `split`).
    pub split: String,
}

/// One shard folder, read and checked.
struct ShardDir {
    dir: PathBuf,
    run_json: PathBuf,
    /// run.json less `shard`.
    config: Value,
    file: ShardFile,
}

fn read_json(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_json_strict(path, &bytes)
}

/// Refuses a folder a run is writing (or a killed run left): its lines may not be complete.
fn check_unlocked(dir: &Path) -> Result<()> {
    let lock = dir.join(LOCK_FILE);
    if lock.exists() {
        return Err(Error::invalid(
            lock.display().to_string(),
            "a run is writing to this folder, or one was killed: finish the run (rerun it: it resumes) first",
        ));
    }
    Ok(())
}

fn read_shard_dir(dir: &Path) -> Result<ShardDir> {
    let run_json = dir.join("run.json");
    if !run_json.is_file() {
        return Err(Error::invalid(dir.display().to_string(), "not a run folder: it has no run.json"));
    }
    check_unlocked(dir)?;
    let mut config = read_json(&run_json)?;
    let file = ShardFile::read(dir)?.ok_or_else(|| {
        Error::invalid(
            dir.join(SHARD_FILE).display().to_string(),
            "missing: not a shard's folder (`posemble infer --shard I/N` writes it); a whole run needs no merge",
        )
    })?;
    let named = config.as_object_mut().and_then(|m| m.remove("shard"));
    let named: Option<Shard> = named.and_then(|v| serde_json::from_value(v).ok());
    if named != Some(file.shard) {
        return Err(Error::parse(
            &run_json,
            "shard",
            format!("{named:?}, but {SHARD_FILE} says shard {}: the folder mixes two runs", file.shard),
        ));
    }
    Ok(ShardDir { dir: dir.to_path_buf(), run_json, config, file })
}

/// Checks that `s` belongs to the same run as `first`: configuration, members and image list.
fn check_same_run(first: &ShardDir, s: &ShardDir) -> Result<()> {
    if let Some((field, here, there)) = first_difference(&s.config, &first.config) {
        return Err(Error::parse(
            &s.run_json,
            field,
            format!(
                "{here} here but {there} in {}: the shards of one merge must come from one configuration",
                first.run_json.display()
            ),
        ));
    }
    let shard_json = s.dir.join(SHARD_FILE);
    if s.file.members != first.file.members {
        return Err(Error::parse(
            &shard_json,
            "members",
            format!("{} here but {} in {}", s.file.members, first.file.members, first.dir.join(SHARD_FILE).display()),
        ));
    }
    if s.file.images != first.file.images {
        return Err(Error::parse(
            &shard_json,
            "images",
            format!(
                "{} images here but {} other ones in {} (did the shards run with different --max-images?)",
                s.file.images.len(),
                first.file.images.len(),
                first.dir.join(SHARD_FILE).display()
            ),
        ));
    }
    Ok(())
}

/// Where a missing image should have come from: the folder whose shard holds it, or the shard that is absent.
fn missing_from(position: usize, shards: &[ShardDir]) -> String {
    match shards.iter().find(|s| s.file.shard.holds(position)) {
        Some(s) => format!("shard {} in {}, not yet run", s.file.shard, s.dir.display()),
        None => {
            let n = shards.first().map_or(1, |s| s.file.shard.count());
            format!("shard {}/{n}, not given", position % n as usize)
        }
    }
}

/// Merges shard folders (`dirs`, any order) into `out` (created; a folder holding a different run is refused, a
/// merge of the same run is redone). See the module doc for what is checked.
pub fn merge_runs(dirs: &[PathBuf], out: &Path) -> Result<MergeSummary> {
    if dirs.is_empty() {
        return Err(Error::invalid("merge", "no shard folders given"));
    }
    let canon = |p: &Path| std::fs::canonicalize(p).ok();
    let mut shards: Vec<ShardDir> = Vec::with_capacity(dirs.len());
    for dir in dirs {
        if canon(dir).is_some() && canon(dir) == canon(out) {
            return Err(Error::invalid(
                out.display().to_string(),
                "the output is one of the shard folders: merge into a new one",
            ));
        }
        let s = read_shard_dir(dir)?;
        if let Some(first) = shards.first() {
            check_same_run(first, &s)?;
        }
        if let Some(twin) = shards.iter().find(|t| t.file.shard == s.file.shard) {
            return Err(Error::invalid(
                dir.display().to_string(),
                format!("holds shard {}, as {} does: give each shard once", s.file.shard, twin.dir.display()),
            ));
        }
        shards.push(s);
    }
    let (members, order) = (shards[0].file.members, shards[0].file.images.clone());
    let position: BTreeMap<(u32, u32), usize> = order.iter().enumerate().map(|(p, &k)| (k, p)).collect();
    let mut slots: Vec<Option<(usize, ImageLine)>> = vec![None; order.len()];
    let mut counts = vec![0usize; shards.len()];
    let mut lines_left_out = 0;
    for (d, s) in shards.iter().enumerate() {
        let jsonl = s.dir.join("images.jsonl");
        for l in read_lines(&jsonl, members)? {
            let key = (l.scene_id, l.im_id);
            let Some(&p) = position.get(&key) else {
                lines_left_out += 1;
                continue;
            };
            let at = format!("line {}", l.line_no);
            if !s.file.shard.holds(p) {
                return Err(Error::parse(
                    &jsonl,
                    at,
                    format!("scene {} image {} is not an image of shard {}", key.0, key.1, s.file.shard),
                ));
            }
            if let Some((e, _)) = &slots[p] {
                let other = shards[*e].dir.join("images.jsonl");
                return Err(Error::parse(
                    &jsonl,
                    at,
                    format!(
                        "scene {} image {} is also in {}: no image may be in two shards (or twice in one)",
                        key.0,
                        key.1,
                        other.display()
                    ),
                ));
            }
            counts[d] += 1;
            slots[p] = Some((d, l));
        }
    }
    let missing: Vec<usize> = slots.iter().enumerate().filter(|(_, s)| s.is_none()).map(|(p, _)| p).collect();
    if !missing.is_empty() {
        let named: Vec<String> = missing
            .iter()
            .take(MISSING_LISTED)
            .map(|&p| format!("scene {} image {} ({})", order[p].0, order[p].1, missing_from(p, &shards)))
            .collect();
        let more = if missing.len() > MISSING_LISTED { ", …" } else { "" };
        return Err(Error::invalid(
            "merge",
            format!(
                "{} of the run's {} images are in no shard folder: {}{more}. Run (or resume) those shards, then merge \
                 again",
                missing.len(),
                order.len(),
                named.join("; ")
            ),
        ));
    }
    let lines: Vec<ImageLine> = slots.into_iter().flatten().map(|(_, l)| l).collect();
    let run = write_merged(out, &shards[0].config, &lines, members)?;
    let shards =
        shards.iter().zip(counts).map(|(s, images)| MergedShard { dir: s.dir.clone(), shard: s.file.shard, images });
    Ok(MergeSummary { run, shards: shards.collect(), lines_left_out })
}

/// Writes the merged folder: run.json, images.jsonl (through a temporary file, renamed), the CSVs.
fn write_merged(out: &Path, config: &Value, lines: &[ImageLine], members: usize) -> Result<RunSummary> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    if out.join(SHARD_FILE).exists() {
        return Err(Error::invalid(out.display().to_string(), "holds a shard of a run: merge into a new folder"));
    }
    let _lock = lock::take(out)?;
    let run_json = out.join("run.json");
    if run_json.is_file() {
        if let Some((field, was, now)) = first_difference(&read_json(&run_json)?, config) {
            return Err(Error::invalid(
                run_json.display().to_string(),
                format!("this folder holds another run ({field}: {was} there, {now} in the shards): merge elsewhere"),
            ));
        }
    }
    std::fs::write(&run_json, config.to_string()).map_err(|e| Error::io(&run_json, e))?;
    let jsonl = out.join("images.jsonl");
    let tmp = out.join("images.jsonl.merging");
    {
        let f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut w = std::io::BufWriter::new(f);
        for l in lines {
            writeln!(w, "{}", l.value).map_err(|e| Error::io(&tmp, e))?;
        }
        w.flush().map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::rename(&tmp, &jsonl).map_err(|e| Error::io(&jsonl, e))?;
    let refs: Vec<&ImageLine> = lines.iter().collect();
    let (member_csvs, ensemble_csv, detections, detections_with_mean) = write_csvs(out, &refs, members)?;
    Ok(RunSummary {
        images: lines.len(),
        images_resumed: lines.len(),
        detections,
        detections_with_mean,
        member_csvs,
        ensemble_csv,
        images_jsonl: jsonl,
        timings: StageTimings::default(),
        images_run_now: 0,
        shard: Shard::WHOLE,
    })
}

/// A finished run's folder read back (a whole run or a merge): its member CSVs (`members/member_NN.csv` from 00
/// on), the ensemble CSV and the counts of its images.jsonl — what the reports ([`crate::report::run_reports`])
/// take. A shard's folder is refused (its reports would count the other shards' images as misses), as is a
/// folder a run is writing.
pub fn finished_run(dir: &Path) -> Result<FinishedRun> {
    let run_json = dir.join("run.json");
    if !run_json.is_file() {
        return Err(Error::invalid(dir.display().to_string(), "not a run folder: it has no run.json"));
    }
    let config = read_json(&run_json)?;
    let text = |k: &str| {
        config.get(k).and_then(Value::as_str).map(str::to_string).ok_or_else(|| Error::parse(&run_json, k, "missing"))
    };
    let (dataset, split) = (PathBuf::from(text("dataset")?), text("split")?);
    if let Some(f) = ShardFile::read(dir)? {
        return Err(Error::invalid(
            dir.display().to_string(),
            format!("holds shard {} of a run: merge the shards first (posemble merge)", f.shard),
        ));
    }
    check_unlocked(dir)?;
    let member_csvs: Vec<PathBuf> =
        (0..).map(|m| dir.join("members").join(format!("member_{m:02}.csv"))).take_while(|p| p.is_file()).collect();
    if member_csvs.is_empty() {
        return Err(Error::invalid(
            dir.join("members").join("member_00.csv").display().to_string(),
            "missing: not a finished run (a run writes its CSVs when it ends)",
        ));
    }
    let ensemble_csv = dir.join("ensemble_mean.csv");
    if !ensemble_csv.is_file() {
        return Err(Error::invalid(ensemble_csv.display().to_string(), "missing: not a finished run"));
    }
    let images_jsonl = dir.join("images.jsonl");
    if !images_jsonl.is_file() {
        return Err(Error::invalid(images_jsonl.display().to_string(), "missing: not a run folder"));
    }
    let lines = read_lines(&images_jsonl, member_csvs.len())?;
    let summary = RunSummary {
        images: lines.len(),
        images_resumed: lines.len(),
        detections: lines.iter().map(|l| l.dets.len()).sum(),
        detections_with_mean: lines.iter().flat_map(|l| &l.dets).filter(|d| d.mean.is_some()).count(),
        member_csvs,
        ensemble_csv,
        images_jsonl,
        timings: StageTimings::default(),
        images_run_now: 0,
        shard: Shard::WHOLE,
    };
    Ok(FinishedRun { summary, dataset, split })
}
