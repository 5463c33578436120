//! BOP19 pose results CSV (spec: shared/spec/bop.md §7.1).
//!
//! Takes/gives lines `scene_id,im_id,obj_id,score,R,t,time`: R is 9 space-separated floats (row-major), t is 3
//! space-separated floats in mm, time is seconds for the whole image (−1 when unknown). The header line is
//! optional when reading and always written. Reading is strict: every error names the file, the line (1-based)
//! and the field; numbers must be finite, |t| ≤ [`MAX_ABS_T_MM`], time ≤ [`MAX_TIME_S`], |score| ≤
//! [`MAX_ABS_SCORE`]. R is checked to be a rotation (within
//! [`crate::io::bop::FILE_R_ORTHONORMAL_TOL`]). Writing uses Rust's
//! shortest round-trip float formatting, so read(write(x)) == x bit for bit. [`check_times`] applies the BOP
//! rule that all lines of one image carry the same time (within 0.001 s).

use crate::io::bop::write_file;
use crate::{Error, Pose, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// The header line.
pub const HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";

/// Largest time difference between lines of one image that BOP accepts, seconds.
pub const TIME_TOLERANCE_S: f64 = 0.001;

/// Largest |t| component accepted, mm (1000 km): far beyond any camera's range, small enough that squared
/// distances in the pose errors stay finite.
pub const MAX_ABS_T_MM: f64 = 1e9;

/// Largest time accepted, seconds (about 31 years): the per-image mean of the evaluation stays finite.
/// Negative times mean "unknown" (BOP writes −1) and are kept as they are.
pub const MAX_TIME_S: f64 = 1e9;

/// Largest |score| accepted: scores are only ranked, but a mean of them must stay finite.
pub const MAX_ABS_SCORE: f64 = 1e300;

/// One pose estimate: what the evaluation scores.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseResult {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Confidence, higher is better (free range).
    pub score: f64,
    /// Model → camera pose (R row-major in the file, t in mm).
    pub pose: Pose,
    /// Time spent on the whole image, seconds; −1 when unknown.
    pub time_s: f64,
}

fn parse_floats(path: &Path, line_no: usize, name: &str, s: &str, n: usize) -> Result<Vec<f64>> {
    let err = |msg: String| Error::parse(path, format!("line {line_no}, field \"{name}\""), msg);
    let parts: Vec<&str> = s.split_whitespace().collect();
    if parts.len() != n {
        return Err(err(format!("expected {n} numbers, got {}", parts.len())));
    }
    parts
        .iter()
        .enumerate()
        .map(|(i, p)| match p.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(err(format!("element {i}: expected a finite number, got \"{p}\""))),
        })
        .collect()
}

fn parse_id(path: &Path, line_no: usize, name: &str, s: &str) -> Result<u32> {
    let t = s.trim();
    if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
        return Err(Error::parse(
            path,
            format!("line {line_no}, field \"{name}\""),
            format!("expected a non-negative integer, got \"{t}\""),
        ));
    }
    t.parse::<u32>().map_err(|_| {
        Error::parse(path, format!("line {line_no}, field \"{name}\""), format!("{t} does not fit in 32 bits"))
    })
}

/// Parses CSV text; `path` names the source in errors. Blank lines are skipped; CRLF is accepted.
pub fn parse_results_csv(path: impl AsRef<Path>, text: &str) -> Result<Vec<PoseResult>> {
    let path = path.as_ref();
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = if i == 0 { raw.trim_start_matches('\u{feff}').trim() } else { raw.trim() };
        if line.is_empty() || (i == 0 && line.replace(' ', "") == HEADER) {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 7 {
            return Err(Error::parse(
                path,
                format!("line {line_no}"),
                format!("expected 7 comma-separated fields ({HEADER}), got {}", fields.len()),
            ));
        }
        let one = |name: &str, s: &str| -> Result<f64> {
            match s.trim().parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(x),
                _ => Err(Error::parse(
                    path,
                    format!("line {line_no}, field \"{name}\""),
                    format!("expected a finite number, got \"{}\"", s.trim()),
                )),
            }
        };
        let r = parse_floats(path, line_no, "R", fields[4], 9)?;
        let t = parse_floats(path, line_no, "t", fields[5], 3)?;
        if let Some(x) = t.iter().find(|x| x.abs() > MAX_ABS_T_MM) {
            return Err(Error::parse(
                path,
                format!("line {line_no}, field \"t\""),
                format!("{x} mm is beyond the limit of ±{MAX_ABS_T_MM:e} mm"),
            ));
        }
        let score = one("score", fields[3])?;
        if score.abs() > MAX_ABS_SCORE {
            return Err(Error::parse(
                path,
                format!("line {line_no}, field \"score\""),
                format!("{score} is beyond the limit of ±{MAX_ABS_SCORE:e}"),
            ));
        }
        let time_s = one("time", fields[6])?;
        if time_s > MAX_TIME_S {
            return Err(Error::parse(
                path,
                format!("line {line_no}, field \"time\""),
                format!("{time_s} s is beyond the limit of {MAX_TIME_S:e} s"),
            ));
        }
        let pose = Pose::from_bop(&r, &t)
            .map_err(|e| Error::parse(path, format!("line {line_no}, field \"R\""), e.to_string()))?;
        out.push(PoseResult {
            scene_id: parse_id(path, line_no, "scene_id", fields[0])?,
            im_id: parse_id(path, line_no, "im_id", fields[1])?,
            obj_id: parse_id(path, line_no, "obj_id", fields[2])?,
            score,
            pose,
            time_s,
        });
    }
    Ok(out)
}

/// Reads a results CSV file.
pub fn read_results_csv(path: impl AsRef<Path>) -> Result<Vec<PoseResult>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8(bytes).map_err(|e| Error::parse(path, "text", format!("not UTF-8: {e}")))?;
    parse_results_csv(path, &text)
}

/// Shortest round-trip formatting (`{:?}`: always has a '.' or an exponent, e.g. `1.0`, `1e-7`).
fn fmt(x: f64) -> String {
    format!("{x:?}")
}

/// The CSV text (header + one line per result, '\n'-terminated). Errors on non-finite numbers.
pub fn results_csv_text(results: &[PoseResult]) -> Result<String> {
    let mut s = String::with_capacity(64 + results.len() * 200);
    s.push_str(HEADER);
    s.push('\n');
    for (i, r) in results.iter().enumerate() {
        let rm = r.pose.r_row_major();
        let all = rm.iter().chain(r.pose.t_mm.iter()).chain([&r.score, &r.time_s]);
        if all.into_iter().any(|x| !x.is_finite()) {
            return Err(Error::invalid(format!("result {i}"), "non-finite score, R, t or time cannot be written"));
        }
        let rs: Vec<String> = rm.iter().map(|&x| fmt(x)).collect();
        let ts: Vec<String> = r.pose.t_mm.iter().map(|&x| fmt(x)).collect();
        s.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            r.scene_id,
            r.im_id,
            r.obj_id,
            fmt(r.score),
            rs.join(" "),
            ts.join(" "),
            fmt(r.time_s)
        ));
    }
    Ok(s)
}

/// Writes a results CSV (deterministic bytes; see [`results_csv_text`]).
pub fn write_results_csv(path: impl AsRef<Path>, results: &[PoseResult]) -> Result<()> {
    let text = results_csv_text(results)?;
    write_file(path.as_ref(), text.as_bytes())
}

/// Checks the BOP rule that every result of one image has the same time (within [`TIME_TOLERANCE_S`]); the error
/// names the image and the two results (0-based indices) that disagree.
pub fn check_times(results: &[PoseResult]) -> Result<()> {
    let mut first: BTreeMap<(u32, u32), (usize, f64)> = BTreeMap::new();
    for (i, r) in results.iter().enumerate() {
        let key = (r.scene_id, r.im_id);
        match first.get(&key) {
            None => {
                first.insert(key, (i, r.time_s));
            }
            Some(&(j, t0)) => {
                if (r.time_s - t0).abs() > TIME_TOLERANCE_S {
                    return Err(Error::invalid(
                        "results time",
                        format!(
                            "scene {} image {}: result {i} has time {} s but result {j} has {} s (BOP requires one \
                             time per image, within {TIME_TOLERANCE_S} s)",
                            r.scene_id, r.im_id, r.time_s, t0
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}
