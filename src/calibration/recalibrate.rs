//! Recalibration of the ensemble's Gaussians: fit on a calibration split, apply anywhere. Takes the per-detection
//! records of the calibration split; gives a [`Recalibration`] (written as JSON, read back by
//! [`Recalibration::read`]) and, on a held-out split, UCS and NLL before and after.
//!
//! - **Scale** (per representation, and for the so(3) and 3-D translation Gaussians): σ' = s·σ minimising the
//!   Gaussian NLL over the calibration split. d/ds Σ (ln s + z²/(2s²)) = 0 gives the closed form s² = mean(z²),
//!   z = (y − μ)/σ over every component of the representation; for k-dimensional Gaussians (Σ' = s²Σ),
//!   s² = Σ d² / Σ k with d² the squared Mahalanobis distance (k = 3, or 2 for the rotation of an object with a
//!   continuous symmetry).
//! - **Isotonic** (optional; Kuleshov et al. 2018, Alg. 1): the CDF values u_t = F_t(y_t) of the calibration
//!   split are mapped through R(u) = P̂(u) = share of u_s ≤ u. Kuleshov fits R by isotonic regression of P̂(u_t) on
//!   u_t; P̂ is already non-decreasing in u, so that regression is P̂ itself, stored as at most
//!   [`MAX_ISOTONIC_KNOTS`] knots and interpolated linearly (R(0) = 0, R(1) = 1). It recalibrates CDF values (the
//!   reliability diagram and UCS), not σ, so NLL is reported for the scale only.
//! - Applying a fitted file to an engine run's per-detection output ([`recalibrate_images_jsonl`]) scales each
//!   detection's `ensemble.std` per representation and keeps the raw values beside.

use super::detections::{by_domain, DetectionRecord, ScaleSet};
use super::metrics::nll_gaussian;
use super::so3::pit_ucs;
use super::so3_report::{cdf_values, pooled_triples, Pick};
use super::stable::residual_over_std;
use super::std_normal_cdf;
use crate::ensemble::{Components, Representation};
use crate::{Error, Result};
use serde::Serialize;
use serde_json::{json, Map, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::Path;

/// `format` of a recalibration file.
pub const FORMAT: &str = "posemble-recalibration";

/// `version` of a recalibration file.
pub const VERSION: u64 = 1;

/// Most knots of an isotonic map (a 1001-point ECDF is within 10⁻³ of the full one).
pub const MAX_ISOTONIC_KNOTS: usize = 1001;

/// The 3-D targets besides the representations.
pub const SO3_ROTATION: &str = "so3_rotation";
/// The 3-D translation target.
pub const TRANSLATION_3D: &str = "translation_3d";

/// Every target name: the representations in [`Representation::ALL`] order, then the two 3-D Gaussians.
pub fn target_names() -> Vec<&'static str> {
    let mut v: Vec<&'static str> = Representation::ALL.iter().map(|r| r.name()).collect();
    v.extend([SO3_ROTATION, TRANSLATION_3D]);
    v
}

/// Which detections calibrate: `half` (every other image in (scene, image) order, the first included),
/// `scenes:A,B,…` (those scenes), or `all` (every detection; the held-out report is then in-sample).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Selection {
    /// Even-ranked images.
    Half,
    /// These scene ids.
    Scenes(BTreeSet<u32>),
    /// Everything.
    All,
}

impl Selection {
    /// Parses `half`, `all` or `scenes:1,2,…`; the error names `what` (the CLI option).
    pub fn parse(what: &str, s: &str) -> Result<Selection> {
        match s {
            "half" => return Ok(Selection::Half),
            "all" => return Ok(Selection::All),
            _ => {}
        }
        let list = s.strip_prefix("scenes:").ok_or_else(|| {
            Error::invalid(what, format!("expected \"half\", \"all\" or \"scenes:ID,ID,…\", got \"{s}\""))
        })?;
        let mut ids = BTreeSet::new();
        for part in list.split(',') {
            let id = part
                .trim()
                .parse::<u32>()
                .map_err(|_| Error::invalid(what, format!("scene id \"{part}\" is not a non-negative integer")))?;
            ids.insert(id);
        }
        Ok(Selection::Scenes(ids))
    }

    /// The option's text form.
    pub fn text(&self) -> String {
        match self {
            Selection::Half => "half".into(),
            Selection::All => "all".into(),
            Selection::Scenes(ids) => {
                format!("scenes:{}", ids.iter().map(u32::to_string).collect::<Vec<_>>().join(","))
            }
        }
    }

    /// (calibration, held-out) records. With [`Selection::All`] both are every record.
    pub fn partition<'a>(
        &self,
        records: &'a [DetectionRecord],
    ) -> (Vec<&'a DetectionRecord>, Vec<&'a DetectionRecord>) {
        let images: BTreeSet<(u32, u32)> = records.iter().map(|r| (r.instance.scene_id, r.instance.im_id)).collect();
        let rank: BTreeMap<(u32, u32), usize> = images.into_iter().enumerate().map(|(i, k)| (k, i)).collect();
        let is_cal = |r: &DetectionRecord| match self {
            Selection::All => true,
            Selection::Half => rank[&(r.instance.scene_id, r.instance.im_id)] % 2 == 0,
            Selection::Scenes(ids) => ids.contains(&r.instance.scene_id),
        };
        let cal: Vec<_> = records.iter().filter(|r| is_cal(r)).collect();
        let held: Vec<_> = match self {
            Selection::All => records.iter().collect(),
            _ => records.iter().filter(|r| !is_cal(r)).collect(),
        };
        (cal, held)
    }
}

/// A monotone map of CDF values, linear between knots (u ascending, p non-decreasing, from (0, 0) to (1, 1)).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IsotonicMap {
    /// Knot abscissae, strictly increasing in [0, 1].
    pub u: Vec<f64>,
    /// Knot values, non-decreasing in [0, 1].
    pub p: Vec<f64>,
}

impl IsotonicMap {
    /// The empirical CDF of `u` (values in [0, 1]) as knots at its distinct values (at most
    /// [`MAX_ISOTONIC_KNOTS`], evenly spaced in rank when there are more).
    pub fn fit(what: &str, u: &[f64]) -> Result<IsotonicMap> {
        if u.is_empty() {
            return Err(Error::invalid(what, "no CDF values to fit an isotonic map to"));
        }
        if let Some(i) = u.iter().position(|v| !(0.0..=1.0).contains(v)) {
            return Err(Error::invalid(format!("{what}[{i}]"), format!("must lie in [0, 1], got {}", u[i])));
        }
        let mut s = u.to_vec();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        // The last index of every tie group: P̂(s[i]) = (i + 1)/n there.
        let ends: Vec<usize> = (0..n).filter(|&i| i + 1 == n || s[i + 1] > s[i]).collect();
        let picked: Vec<usize> = if ends.len() <= MAX_ISOTONIC_KNOTS - 2 {
            ends
        } else {
            let m = MAX_ISOTONIC_KNOTS - 2;
            let mut v: Vec<usize> = (0..m).map(|j| ends[j * (ends.len() - 1) / (m - 1)]).collect();
            v.dedup();
            v
        };
        let (mut ku, mut kp) = (vec![0.0], vec![0.0]);
        for i in picked {
            let (x, y) = (s[i], (i + 1) as f64 / n as f64);
            if x > *ku.last().unwrap_or(&0.0) {
                ku.push(x);
                kp.push(y);
            } else if let Some(last) = kp.last_mut() {
                *last = last.max(y); // u = 0 exactly: P̂(0) > 0
            }
        }
        if *ku.last().unwrap_or(&0.0) < 1.0 {
            ku.push(1.0);
            kp.push(1.0);
        }
        Ok(IsotonicMap { u: ku, p: kp })
    }

    /// R(u), linear between knots, clamped to [0, 1].
    pub fn apply(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        let j = self.u.partition_point(|&x| x < u);
        if j == 0 {
            return self.p[0];
        }
        if j >= self.u.len() {
            return *self.p.last().unwrap_or(&1.0);
        }
        let (x0, x1, y0, y1) = (self.u[j - 1], self.u[j], self.p[j - 1], self.p[j]);
        (y0 + (y1 - y0) * (u - x0) / (x1 - x0)).clamp(0.0, 1.0)
    }

    fn validate(&self, path: &Path, field: &str) -> Result<()> {
        let bad = |m: String| Error::parse(path, field, m);
        if self.u.len() != self.p.len() || self.u.len() < 2 {
            return Err(bad(format!("u and p need the same length ≥ 2, got {} and {}", self.u.len(), self.p.len())));
        }
        if self.u.len() > MAX_ISOTONIC_KNOTS {
            return Err(bad(format!("{} knots, at most {MAX_ISOTONIC_KNOTS}", self.u.len())));
        }
        for i in 0..self.u.len() {
            let (u, p) = (self.u[i], self.p[i]);
            if !(0.0..=1.0).contains(&u) || !(0.0..=1.0).contains(&p) {
                return Err(bad(format!("knot {i} = ({u}, {p}) is not in [0, 1]²")));
            }
            if i > 0 && (u <= self.u[i - 1] || p < self.p[i - 1]) {
                return Err(bad(format!("knot {i}: u must increase and p must not decrease")));
            }
        }
        if self.u[0] != 0.0 || self.u[self.u.len() - 1] != 1.0 {
            return Err(bad("knots must run from u = 0 to u = 1".into()));
        }
        Ok(())
    }
}

/// The per-target CDF values u of `recs` under scale `s` (s = 1: the raw Gaussians).
fn target_cdfs(recs: &[&DetectionRecord], target: usize, s: f64) -> Result<Vec<f64>> {
    if target < Representation::ALL.len() {
        let (p, sd, y) = pooled_triples(recs, target);
        Ok((0..p.len()).map(|i| std_normal_cdf(-residual_over_std(p[i], sd[i] * s, y[i]))).collect())
    } else {
        let pick = if target == Representation::ALL.len() { Pick::Rotation } else { Pick::Translation };
        let (_, d2) = cdf_values(recs, pick)?;
        Ok(recs.iter().zip(d2).map(|(r, d)| pick.of(r).0.cdf(d / (s * s))).collect())
    }
}

/// Mean NLL per entry (per component, or per detection for the 3-D Gaussians) under scale `s`.
fn target_nll(recs: &[&DetectionRecord], target: usize, s: f64) -> Result<f64> {
    if target < Representation::ALL.len() {
        let (p, sd, y) = pooled_triples(recs, target);
        let sd: Vec<f64> = sd.iter().map(|v| v * s).collect();
        nll_gaussian(&p, &sd, &y)
    } else {
        let pick = if target == Representation::ALL.len() { Pick::Rotation } else { Pick::Translation };
        let mut sum = 0.0;
        for r in recs {
            let (g, x) = pick.of(r);
            sum += g.scaled(s).nll(x)?;
        }
        Ok(sum / recs.len() as f64)
    }
}

/// The NLL-optimal scale of one target over `recs`, and the entries it was fitted on.
fn fit_target(recs: &[&DetectionRecord], target: usize) -> Result<(f64, usize)> {
    let name = target_names()[target];
    let (sum, n, count) = if target < Representation::ALL.len() {
        let (p, sd, y) = pooled_triples(recs, target);
        ((0..p.len()).map(|i| residual_over_std(p[i], sd[i], y[i]).powi(2)).sum::<f64>(), p.len(), p.len())
    } else {
        let pick = if target == Representation::ALL.len() { Pick::Rotation } else { Pick::Translation };
        let (_, d2) = cdf_values(recs, pick)?;
        // s² = Σ d² / Σ k: the NLL optimum when the dimensions k differ (3, or 2 under a continuous symmetry).
        let dims: usize = recs.iter().map(|r| pick.of(r).0.dims()).sum();
        (d2.iter().sum::<f64>(), dims, d2.len())
    };
    if n == 0 {
        return Ok((1.0, 0)); // nothing to fit (every σ of this representation was 0): left unscaled, entries 0
    }
    let s = (sum / n as f64).sqrt();
    if !(s.is_finite() && s > 0.0) {
        return Err(Error::invalid(
            format!("recalibration of {name}"),
            format!("the fitted scale {s} is not finite and > 0 (every target exactly at its mean?)"),
        ));
    }
    Ok((s, count))
}

/// Fitted scales (and isotonic maps) with what they were fitted on.
#[derive(Clone, Debug, PartialEq)]
pub struct Recalibration {
    /// The scales.
    pub scales: ScaleSet,
    /// Per target name, the isotonic map of the raw CDF values (empty when not fitted).
    pub isotonic: BTreeMap<String, IsotonicMap>,
    /// The calibration split (`half`, `scenes:…`, `all`).
    pub selection: String,
    /// Calibration detections.
    pub detections: usize,
    /// Per target name, the entries the scale was fitted on.
    pub entries: BTreeMap<String, usize>,
}

impl Recalibration {
    /// Fits every target's scale (and, with `isotonic`, its isotonic map) on `cal`. A target without entries (every
    /// σ of a representation 0) keeps s = 1 with `entries` 0.
    pub fn fit(cal: &[&DetectionRecord], selection: &str, isotonic: bool) -> Result<Recalibration> {
        if cal.is_empty() {
            return Err(Error::invalid(
                "recalibration",
                format!("the calibration split \"{selection}\" holds no detection"),
            ));
        }
        let mut scales = ScaleSet::IDENTITY;
        let mut entries = BTreeMap::new();
        let mut maps = BTreeMap::new();
        for (t, name) in target_names().into_iter().enumerate() {
            let (s, n) = fit_target(cal, t)?;
            match t {
                t if t < 5 => scales.components[t] = s,
                5 => scales.so3_rotation = s,
                _ => scales.translation_3d = s,
            }
            entries.insert(name.to_string(), n);
            if isotonic && n > 0 {
                maps.insert(name.to_string(), IsotonicMap::fit(name, &target_cdfs(cal, t, 1.0)?)?);
            }
        }
        Ok(Recalibration { scales, isotonic: maps, selection: selection.into(), detections: cal.len(), entries })
    }

    /// The scale of target `t` (index into [`target_names`]).
    pub fn scale(&self, t: usize) -> f64 {
        match t {
            t if t < 5 => self.scales.components[t],
            5 => self.scales.so3_rotation,
            _ => self.scales.translation_3d,
        }
    }

    /// The file's JSON (sorted keys).
    pub fn to_json(&self) -> Value {
        let scales: Map<String, Value> =
            target_names().iter().enumerate().map(|(t, n)| (n.to_string(), json!(self.scale(t)))).collect();
        json!({
            "format": FORMAT, "version": VERSION, "selection": self.selection, "calibration_detections": self.detections,
            "entries": self.entries, "scales": scales, "isotonic": self.isotonic,
            "definition": "sigma' = scale * sigma per representation (every component) and for the so(3) and 3-D \
                           translation Gaussians (covariance * scale^2); isotonic maps take the raw CDF values",
        })
    }

    /// Reads a file written by [`Recalibration::to_json`]; errors name the file and the field.
    pub fn read(path: impl AsRef<Path>) -> Result<Recalibration> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let v: Value = serde_json::from_str(&text).map_err(|e| Error::parse(path, "json", e.to_string()))?;
        if v.get("format").and_then(Value::as_str) != Some(FORMAT) {
            return Err(Error::parse(path, "format", format!("expected \"{FORMAT}\"")));
        }
        if v.get("version").and_then(Value::as_u64) != Some(VERSION) {
            return Err(Error::parse(path, "version", format!("expected {VERSION}")));
        }
        let sc = v
            .get("scales")
            .and_then(Value::as_object)
            .ok_or_else(|| Error::parse(path, "scales", "missing or not an object"))?;
        let mut scales = ScaleSet::IDENTITY;
        for (t, name) in target_names().into_iter().enumerate() {
            let field = format!("scales.{name}");
            let s = sc
                .get(name)
                .and_then(Value::as_f64)
                .ok_or_else(|| Error::parse(path, &field, "missing or not a number"))?;
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::parse(path, field, format!("a scale must be finite and > 0, got {s}")));
            }
            match t {
                t if t < 5 => scales.components[t] = s,
                5 => scales.so3_rotation = s,
                _ => scales.translation_3d = s,
            }
        }
        if let Some(k) = sc.keys().find(|k| !target_names().contains(&k.as_str())) {
            return Err(Error::parse(
                path,
                format!("scales.{k}"),
                format!("unknown target (known: {:?})", target_names()),
            ));
        }
        let mut isotonic = BTreeMap::new();
        if let Some(iso) = v.get("isotonic").and_then(Value::as_object) {
            for (name, m) in iso {
                let field = format!("isotonic.{name}");
                if !target_names().contains(&name.as_str()) {
                    return Err(Error::parse(path, field, "unknown target"));
                }
                let nums = |k: &str| -> Result<Vec<f64>> {
                    let a = m
                        .get(k)
                        .and_then(Value::as_array)
                        .ok_or_else(|| Error::parse(path, format!("{field}.{k}"), "missing or not an array"))?;
                    a.iter()
                        .enumerate()
                        .map(|(i, x)| {
                            x.as_f64().ok_or_else(|| Error::parse(path, format!("{field}.{k}[{i}]"), "not a number"))
                        })
                        .collect()
                };
                let map = IsotonicMap { u: nums("u")?, p: nums("p")? };
                map.validate(path, &field)?;
                isotonic.insert(name.clone(), map);
            }
        }
        let entries = v
            .get("entries")
            .and_then(Value::as_object)
            .map(|o| o.iter().filter_map(|(k, x)| x.as_u64().map(|n| (k.clone(), n as usize))).collect())
            .unwrap_or_default();
        Ok(Recalibration {
            scales,
            isotonic,
            selection: v.get("selection").and_then(Value::as_str).unwrap_or("").to_string(),
            detections: v.get("calibration_detections").and_then(Value::as_u64).unwrap_or(0) as usize,
            entries,
        })
    }

    /// An ensemble's per-component standard deviations with each representation's scale applied (for
    /// [`crate::ensemble::EnsembleStats::std`]).
    pub fn scaled_std(&self, std: &Components) -> Components {
        fn times<const N: usize>(xs: &[f64; N], s: f64) -> [f64; N] {
            xs.map(|x| x * s)
        }
        let s = |rep| self.scales.of(rep);
        Components {
            rotation_matrix: times(&std.rotation_matrix, s(Representation::RotationMatrix)),
            quaternion: times(&std.quaternion, s(Representation::Quaternion)),
            euler_xyz_rad: times(&std.euler_xyz_rad, s(Representation::EulerXyz)),
            rotvec_rad: times(&std.rotvec_rad, s(Representation::Rotvec)),
            translation_mm: times(&std.translation_mm, s(Representation::Translation)),
        }
    }
}

/// One target's calibration before and after, on a held-out set.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TargetReport {
    /// Representation name, `so3_rotation` or `translation_3d`.
    pub target: String,
    /// The fitted scale s.
    pub scale: f64,
    /// Entries (components, or detections for the 3-D Gaussians).
    pub count: usize,
    /// UCS of the raw Gaussians.
    pub ucs_before: f64,
    /// UCS with σ' = s·σ.
    pub ucs_scaled: f64,
    /// UCS of the isotonic-recalibrated CDF values; None without an isotonic map.
    pub ucs_isotonic: Option<f64>,
    /// Mean NLL of the raw Gaussians (nats per entry).
    pub nll_before: f64,
    /// Mean NLL with σ' = s·σ.
    pub nll_scaled: f64,
}

/// The held-out report of one domain.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeldOutReport {
    /// "in_domain", "out_of_domain" or "all".
    pub domain: String,
    /// Held-out detections.
    pub detections: usize,
    /// Per target.
    pub targets: Vec<TargetReport>,
}

/// UCS and NLL before and after `recal` on `held` (per domain; empty domains left out).
pub fn evaluate_recalibration(
    held: &[&DetectionRecord],
    recal: &Recalibration,
    step_p: f64,
) -> Result<Vec<HeldOutReport>> {
    let owned: Vec<DetectionRecord> = held.iter().map(|r| (*r).clone()).collect();
    let mut out = Vec::new();
    for (name, recs) in by_domain(&owned) {
        if recs.is_empty() {
            continue;
        }
        let mut targets = Vec::new();
        for (t, tn) in target_names().into_iter().enumerate() {
            let s = recal.scale(t);
            let raw = target_cdfs(&recs, t, 1.0)?;
            if raw.is_empty() {
                continue;
            }
            let ucs_isotonic = match recal.isotonic.get(tn) {
                Some(m) => Some(pit_ucs(&raw.iter().map(|&u| m.apply(u)).collect::<Vec<_>>(), step_p)?.ucs),
                None => None,
            };
            targets.push(TargetReport {
                target: tn.to_string(),
                scale: s,
                count: raw.len(),
                ucs_before: pit_ucs(&raw, step_p)?.ucs,
                ucs_scaled: pit_ucs(&target_cdfs(&recs, t, s)?, step_p)?.ucs,
                ucs_isotonic,
                nll_before: target_nll(&recs, t, 1.0)?,
                nll_scaled: target_nll(&recs, t, s)?,
            });
        }
        out.push(HeldOutReport { domain: name.to_string(), detections: recs.len(), targets });
    }
    Ok(out)
}

/// Applies `recal` to an engine run's `images.jsonl`: per detection with an `ensemble`, `ensemble.std.REP` is
/// multiplied by REP's scale, the raw values kept as `ensemble.std_uncalibrated` and the scales as
/// `ensemble.std_scales`; written to `output` line by line (sorted keys). Gives the detections changed. Errors
/// name the file and the line.
pub fn recalibrate_images_jsonl(recal: &Recalibration, input: &Path, output: &Path) -> Result<usize> {
    let text = std::fs::read_to_string(input).map_err(|e| Error::io(input, e))?;
    if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let scales: Map<String, Value> =
        Representation::ALL.iter().map(|&r| (r.name().to_string(), json!(recal.scales.of(r)))).collect();
    let mut buf = Vec::with_capacity(text.len() + text.len() / 4);
    let mut changed = 0usize;
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let at = |f: String| format!("line {}: {f}", i + 1);
        let mut v: Value =
            serde_json::from_str(line).map_err(|e| Error::parse(input, at("json".into()), e.to_string()))?;
        let dets = v
            .get_mut("detections")
            .and_then(Value::as_array_mut)
            .ok_or_else(|| Error::parse(input, at("detections".into()), "missing or not an array"))?;
        for (d, det) in dets.iter_mut().enumerate() {
            let Some(ens) = det.get_mut("ensemble").and_then(Value::as_object_mut) else { continue };
            let raw = ens
                .get("std")
                .cloned()
                .ok_or_else(|| Error::parse(input, at(format!("detections[{d}].ensemble.std")), "missing"))?;
            let mut scaled = Map::new();
            for rep in Representation::ALL {
                let f = format!("detections[{d}].ensemble.std.{}", rep.name());
                let xs = raw
                    .get(rep.name())
                    .and_then(Value::as_array)
                    .ok_or_else(|| Error::parse(input, at(f.clone()), "missing or not an array"))?;
                let s = recal.scales.of(rep);
                let ys = xs
                    .iter()
                    .enumerate()
                    .map(|(k, x)| {
                        x.as_f64()
                            .filter(|x| x.is_finite() && *x >= 0.0)
                            .map(|x| json!(x * s))
                            .ok_or_else(|| Error::parse(input, at(format!("{f}[{k}]")), "not a finite number ≥ 0"))
                    })
                    .collect::<Result<Vec<_>>>()?;
                scaled.insert(rep.name().to_string(), Value::Array(ys));
            }
            ens.insert("std_uncalibrated".into(), raw);
            ens.insert("std".into(), Value::Object(scaled));
            ens.insert("std_scales".into(), Value::Object(scales.clone()));
            changed += 1;
        }
        serde_json::to_writer(&mut buf, &v).map_err(|e| Error::invalid(output.display().to_string(), e.to_string()))?;
        buf.push(b'\n');
    }
    let mut f = std::fs::File::create(output).map_err(|e| Error::io(output, e))?;
    f.write_all(&buf).map_err(|e| Error::io(output, e))?;
    Ok(changed)
}
