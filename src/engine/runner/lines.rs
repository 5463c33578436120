//! `OUT/images.jsonl`, read back: every line is checked field by field (errors name the file and the 1-based
//! line), so that a resumed run never turns a damaged or foreign line into CSV rows; and the CSVs written from
//! the lines.

use super::pose_from_json;
use crate::io::results_csv::{write_results_csv, PoseResult};
use crate::{Error, Pose, Result};
use serde_json::Value;
use std::io::BufRead;
use std::path::{Path, PathBuf};

/// One finished image, as the CSVs need it.
#[derive(Clone, Debug)]
pub(crate) struct ImageLine {
    /// 1-based line in images.jsonl (as read).
    pub(crate) line_no: usize,
    pub(crate) scene_id: u32,
    pub(crate) im_id: u32,
    pub(crate) time_s: f64,
    pub(crate) dets: Vec<DetLine>,
    /// The line itself, written back unchanged.
    pub(crate) value: Value,
}

/// One detection of a line: its object, the member rows (member, score, pose) and the ensemble row.
#[derive(Clone, Debug)]
pub(crate) struct DetLine {
    pub(crate) obj_id: u32,
    pub(crate) members: Vec<(usize, f64, Pose)>,
    pub(crate) mean: Option<(f64, Pose)>,
}

fn err(path: &Path, line_no: usize, field: &str, msg: impl Into<String>) -> Error {
    Error::parse(path, format!("line {line_no}, field \"{field}\""), msg)
}

fn get_u32(path: &Path, line_no: usize, v: &Value, field: &str) -> Result<u32> {
    v.get(field)
        .and_then(Value::as_u64)
        .and_then(|x| u32::try_from(x).ok())
        .ok_or_else(|| err(path, line_no, field, "expected a 32-bit non-negative integer"))
}

/// A finite number, or None for JSON null (the writer's "no score").
fn get_opt_f64(path: &Path, line_no: usize, v: &Value, field: &str) -> Result<Option<f64>> {
    match v.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(x) => match x.as_f64() {
            Some(f) if f.is_finite() => Ok(Some(f)),
            _ => Err(err(path, line_no, field, "expected a finite number or null")),
        },
    }
}

/// Parses and checks one line written by [`super::image_json`] for an engine of `members` members.
pub(crate) fn parse_line(path: &Path, line_no: usize, v: Value, members: usize) -> Result<ImageLine> {
    if !v.is_object() {
        return Err(Error::parse(path, format!("line {line_no}"), "expected a JSON object"));
    }
    let scene_id = get_u32(path, line_no, &v, "scene_id")?;
    let im_id = get_u32(path, line_no, &v, "im_id")?;
    let m = v.get("members").and_then(Value::as_u64);
    if m != Some(members as u64) {
        return Err(err(path, line_no, "members", format!("expected {members} (this run's ensemble), got {m:?}")));
    }
    let time_s = get_opt_f64(path, line_no, &v, "time_s")?
        .ok_or_else(|| err(path, line_no, "time_s", "expected a finite number"))?;
    let list = v
        .get("detections")
        .and_then(Value::as_array)
        .ok_or_else(|| err(path, line_no, "detections", "expected a list"))?;
    let mut dets = Vec::with_capacity(list.len());
    for (j, d) in list.iter().enumerate() {
        let f = |k: &str| format!("detections[{j}].{k}");
        let obj_id = d
            .get("obj_id")
            .and_then(Value::as_u64)
            .and_then(|x| u32::try_from(x).ok())
            .ok_or_else(|| err(path, line_no, &f("obj_id"), "expected a 32-bit non-negative integer"))?;
        let mut rows = Vec::new();
        let ms = d
            .get("members")
            .and_then(Value::as_array)
            .ok_or_else(|| err(path, line_no, &f("members"), "expected a list"))?;
        for (k, me) in ms.iter().enumerate() {
            let fm = format!("detections[{j}].members[{k}]");
            let mi = me
                .get("member")
                .and_then(Value::as_u64)
                .filter(|&x| x < members as u64)
                .ok_or_else(|| err(path, line_no, &format!("{fm}.member"), format!("expected 0..{members}")))?;
            let score = get_opt_f64(path, line_no, me, "score")
                .map_err(|_| err(path, line_no, &format!("{fm}.score"), "expected a finite number or null"))?;
            let pose = match me.get("pose") {
                None | Some(Value::Null) => None,
                Some(p) => Some(pose_from_json(p, path, &format!("line {line_no}, {fm}.pose"))?),
            };
            if let (Some(score), Some(pose)) = (score, pose) {
                rows.push((mi as usize, score, pose));
            }
        }
        let score = get_opt_f64(path, line_no, d, "score")
            .map_err(|_| err(path, line_no, &f("score"), "expected a finite number or null"))?;
        let mean = match (d.get("ensemble"), score) {
            (None | Some(Value::Null), _) => None,
            (Some(e), Some(score)) => {
                let mp = e.get("mean_pose").ok_or_else(|| err(path, line_no, &f("ensemble.mean_pose"), "missing"))?;
                Some((score, pose_from_json(mp, path, &format!("line {line_no}, detections[{j}].ensemble.mean_pose"))?))
            }
            (Some(_), None) => None,
        };
        dets.push(DetLine { obj_id, members: rows, mean });
    }
    Ok(ImageLine { line_no, scene_id, im_id, time_s, dets, value: v })
}

/// Reads the lines of an earlier run. Only the **last** line may be unparseable (a run interrupted mid-write):
/// it is dropped; an unparseable line before it is an error naming the line. Fields are checked by [`parse_line`].
pub(crate) fn read_lines(path: &Path, members: usize) -> Result<Vec<ImageLine>> {
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut raw: Vec<(usize, String)> = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|e| Error::io(path, e))?;
        if !line.trim().is_empty() {
            raw.push((i + 1, line));
        }
    }
    let n = raw.len();
    let mut out = Vec::with_capacity(n);
    for (k, (line_no, line)) in raw.into_iter().enumerate() {
        match serde_json::from_str::<Value>(&line) {
            Ok(v) => out.push(parse_line(path, line_no, v, members)?),
            Err(_) if k + 1 == n => {}
            Err(e) => {
                return Err(Error::parse(
                    path,
                    format!("line {line_no}"),
                    format!("not JSON ({e}) and not the last line"),
                ))
            }
        }
    }
    Ok(out)
}

/// Writes OUT/members/member_NN.csv and OUT/ensemble_mean.csv from the lines; gives (member CSVs, ensemble CSV,
/// detections, detections with a mean).
pub(crate) fn write_csvs(
    out: &Path,
    done: &[&ImageLine],
    members: usize,
) -> Result<(Vec<PathBuf>, PathBuf, usize, usize)> {
    let mut per_member: Vec<Vec<PoseResult>> = vec![Vec::new(); members];
    let mut mean = Vec::new();
    let (mut n_dets, mut n_mean) = (0, 0);
    for l in done {
        let (scene_id, im_id, time_s) = (l.scene_id, l.im_id, l.time_s);
        for d in &l.dets {
            n_dets += 1;
            let obj_id = d.obj_id;
            for &(mi, score, pose) in &d.members {
                if let Some(rows) = per_member.get_mut(mi) {
                    rows.push(PoseResult { scene_id, im_id, obj_id, score, pose, time_s });
                }
            }
            if let Some((score, pose)) = d.mean {
                mean.push(PoseResult { scene_id, im_id, obj_id, score, pose, time_s });
                n_mean += 1;
            }
        }
    }
    let dir = out.join("members");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut paths = Vec::new();
    for (m, rows) in per_member.iter().enumerate() {
        let p = dir.join(format!("member_{m:02}.csv"));
        write_results_csv(&p, rows)?;
        paths.push(p);
    }
    let e = out.join("ensemble_mean.csv");
    write_results_csv(&e, &mean)?;
    Ok((paths, e, n_dets, n_mean))
}
