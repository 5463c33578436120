//! BOP `models_info.json`: takes the file (object id → diameter, 3D bounding box, optional discrete and
//! continuous symmetries, all in mm) and gives a map id → [`ModelInfo`]; takes such a map and gives the file in
//! BOP's own layout (`{` / one `  "ID": {sorted keys}` line per object, ids in numeric order / `}`), so files
//! written here diff cleanly against the toolkit's. A wrong field, or a key given twice (at the top level or in an
//! entry), is an [`Error::Parse`] naming the file, the object id and the field. The bounding box (`min_*`,
//! `size_*`) may be absent, as BOP's tools need only the diameter and the symmetries: such fields are listed in
//! [`ModelInfo::missing`] and [`ModelInfo::fill_missing`] computes them from the mesh (`io::models::ModelSet`
//! does, with a log note). [`read_models_info_partial`] also lets the diameter be absent, for callers that have the
//! mesh.

use super::json_strict::parse_json_strict;
use crate::geometry::{ContinuousSymmetry, Mesh, Pose, Symmetries};
use crate::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use serde_json::{Map, Value};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// What BOP knows about one object model: the evaluation needs the diameter (thresholds) and the symmetries
/// (MSSD/MSPD/VSD minimise over them); the bounding box places the model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelInfo {
    /// Largest distance between two model vertices, mm (`diameter`).
    pub diameter_mm: f64,
    /// Minimum corner of the axis-aligned 3D bounding box, mm (`min_x`, `min_y`, `min_z`).
    pub min_mm: [f64; 3],
    /// Extent of the bounding box, mm (`size_x`, `size_y`, `size_z`).
    pub size_mm: [f64; 3],
    /// Declared symmetries (`symmetries_discrete`, `symmetries_continuous`); empty when none.
    pub symmetries: Symmetries,
    /// The fields the file did not give (`"diameter"`, `"min_x"`, … `"size_z"`), in that order; their values are
    /// 0 until [`ModelInfo::fill_missing`] computes them from the mesh. Empty for a complete entry.
    pub missing: Vec<&'static str>,
}

/// The fields of an entry that can be computed from the mesh, in file order.
const MESH_FIELDS: [&str; 7] = ["diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"];

/// Tolerance on |RᵀR − I| for a discrete symmetry's rotation: BOP files carry about 6 significant digits.
const ROTATION_TOL: f64 = 1e-4;

impl ModelInfo {
    /// The bounding box from `mesh`'s vertices with the given diameter (no symmetries), as BOP's
    /// `calc_model_info.py` fills it. Errors on an empty mesh or a non-finite/negative diameter.
    pub fn from_mesh(mesh: &Mesh, diameter_mm: f64) -> Result<Self> {
        if mesh.positions_mm.is_empty() {
            return Err(Error::invalid("mesh", "no vertices to take a bounding box of"));
        }
        if !diameter_mm.is_finite() || diameter_mm < 0.0 {
            return Err(Error::invalid("diameter_mm", format!("{diameter_mm} is not a finite length ≥ 0")));
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &mesh.positions_mm {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        if lo.iter().chain(&hi).any(|v| !v.is_finite()) {
            return Err(Error::invalid("mesh", "non-finite vertex position"));
        }
        Ok(ModelInfo {
            diameter_mm,
            min_mm: lo,
            size_mm: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
            symmetries: Symmetries::default(),
            missing: Vec::new(),
        })
    }

    /// Computes the fields listed in [`ModelInfo::missing`] from `mesh` (bounding box from the vertices, as
    /// `calc_model_info.py` does; the diameter by [`Mesh::diameter_mm`]) and clears the list. Returns the fields
    /// it filled (empty when the entry was complete, and then the mesh is not looked at).
    pub fn fill_missing(&mut self, mesh: &Mesh) -> Result<Vec<&'static str>> {
        if self.missing.is_empty() {
            return Ok(Vec::new());
        }
        let needs_diameter = self.missing.contains(&"diameter");
        let diameter_mm = if needs_diameter { mesh.diameter_mm()? } else { self.diameter_mm };
        let computed = Self::from_mesh(mesh, diameter_mm)?;
        for &f in &self.missing {
            match f {
                "diameter" => self.diameter_mm = computed.diameter_mm,
                "min_x" => self.min_mm[0] = computed.min_mm[0],
                "min_y" => self.min_mm[1] = computed.min_mm[1],
                "min_z" => self.min_mm[2] = computed.min_mm[2],
                "size_x" => self.size_mm[0] = computed.size_mm[0],
                "size_y" => self.size_mm[1] = computed.size_mm[1],
                "size_z" => self.size_mm[2] = computed.size_mm[2],
                _ => {}
            }
        }
        Ok(std::mem::take(&mut self.missing))
    }

    /// [`ModelInfo::from_mesh`] with BOP's diameter computed from the vertices ([`Mesh::diameter_mm`]), for a
    /// model that has no models_info entry yet.
    pub fn compute(mesh: &Mesh) -> Result<Self> {
        Self::from_mesh(mesh, mesh.diameter_mm()?)
    }

    /// Maximum corner of the bounding box, mm (min + size).
    pub fn max_mm(&self) -> [f64; 3] {
        [self.min_mm[0] + self.size_mm[0], self.min_mm[1] + self.size_mm[1], self.min_mm[2] + self.size_mm[2]]
    }
}

/// Reads `models_info.json` into id → info. The diameter is required; absent bounding-box fields are listed in
/// [`ModelInfo::missing`].
pub fn read_models_info(path: impl AsRef<Path>) -> Result<BTreeMap<u32, ModelInfo>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_models_info(&text, path)
}

/// [`read_models_info`] that also lets the diameter be absent (listed in [`ModelInfo::missing`]), for callers
/// that load the meshes and call [`ModelInfo::fill_missing`].
pub fn read_models_info_partial(path: impl AsRef<Path>) -> Result<BTreeMap<u32, ModelInfo>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_entries(&text, path, false)
}

/// Parses models_info JSON text (diameter required); `path` names the file in errors.
pub fn parse_models_info(text: &str, path: &Path) -> Result<BTreeMap<u32, ModelInfo>> {
    parse_entries(text, path, true)
}

fn parse_entries(text: &str, path: &Path, need_diameter: bool) -> Result<BTreeMap<u32, ModelInfo>> {
    let root = parse_json_strict(path, text.as_bytes())?;
    let Value::Object(root) = root else {
        return Err(Error::parse(path, "top level", "expected an object keyed by object id"));
    };
    let mut out = BTreeMap::new();
    for (key, value) in &root {
        let id: u32 = key.trim().parse().map_err(|_| {
            Error::parse(path, format!("key \"{key}\""), "expected an object id (a non-negative integer)")
        })?;
        let ctx = Ctx { path, id };
        let Value::Object(obj) = value else {
            return Err(ctx.err("", "expected an object"));
        };
        let info = parse_one(&ctx, obj, need_diameter)?;
        if out.insert(id, info).is_some() {
            return Err(ctx.err("", "object id given twice"));
        }
    }
    Ok(out)
}

struct Ctx<'a> {
    path: &'a Path,
    id: u32,
}

impl Ctx<'_> {
    fn err(&self, field: &str, msg: impl Into<String>) -> Error {
        let f =
            if field.is_empty() { format!("obj {}", self.id) } else { format!("obj {}: field \"{field}\"", self.id) };
        Error::parse(self.path, f, msg)
    }
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn number(ctx: &Ctx, field: &str, v: Option<&Value>) -> Result<f64> {
    match v {
        None => Err(ctx.err(field, "missing")),
        Some(Value::Number(n)) => match n.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(ctx.err(field, "expected a finite number")),
        },
        Some(other) => Err(ctx.err(field, format!("expected a number, got {}", type_name(other)))),
    }
}

fn numbers(ctx: &Ctx, field: &str, v: &Value, len: usize) -> Result<Vec<f64>> {
    let Value::Array(a) = v else {
        return Err(ctx.err(field, format!("expected an array of {len} numbers, got {}", type_name(v))));
    };
    if a.len() != len {
        return Err(ctx.err(field, format!("expected {len} numbers, got {}", a.len())));
    }
    a.iter().enumerate().map(|(i, x)| number(ctx, &format!("{field}[{i}]"), Some(x))).collect()
}

fn parse_one(ctx: &Ctx, obj: &Map<String, Value>, need_diameter: bool) -> Result<ModelInfo> {
    let mut missing = Vec::new();
    // A field the mesh can give: absent → listed (0 for now); present → a finite number.
    let mut optional = |field: &'static str| -> Result<f64> {
        match obj.get(field) {
            None if field != "diameter" || !need_diameter => {
                missing.push(field);
                Ok(0.0)
            }
            v => number(ctx, field, v),
        }
    };
    let [d, min_x, min_y, min_z, size_x, size_y, size_z] = MESH_FIELDS.map(&mut optional);
    let (diameter_mm, min_mm, size_mm) = (d?, [min_x?, min_y?, min_z?], [size_x?, size_y?, size_z?]);
    // Every BOP threshold is a fraction of the diameter: a given diameter must be a length > 0.
    if !missing.contains(&"diameter") && diameter_mm <= 0.0 {
        return Err(
            ctx.err("diameter", format!("{diameter_mm} is not a length > 0 (BOP's thresholds are fractions of it)"))
        );
    }
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        if size_mm[k] < 0.0 {
            return Err(ctx.err(&format!("size_{axis}"), format!("{} is negative", size_mm[k])));
        }
    }
    let mut symmetries = Symmetries::default();
    if let Some(v) = obj.get("symmetries_discrete") {
        let f = "symmetries_discrete";
        let Value::Array(list) = v else {
            return Err(ctx.err(f, format!("expected an array of 16-number arrays, got {}", type_name(v))));
        };
        for (i, m) in list.iter().enumerate() {
            let fi = format!("{f}[{i}]");
            let m = numbers(ctx, &fi, m, 16).map_err(|e| match e {
                // Say what the 16 numbers are.
                Error::Parse { path, field, msg } if msg.starts_with("expected 16") => {
                    Error::Parse { path, field, msg: format!("{msg} (a row-major 4×4 rigid transform)") }
                }
                e => e,
            })?;
            symmetries.discrete.push(rigid_from_row_major(ctx, &fi, &m)?);
        }
    }
    if let Some(v) = obj.get("symmetries_continuous") {
        let f = "symmetries_continuous";
        let Value::Array(list) = v else {
            return Err(ctx.err(f, format!("expected an array of {{axis, offset}} objects, got {}", type_name(v))));
        };
        for (i, s) in list.iter().enumerate() {
            let fi = format!("{f}[{i}]");
            let Value::Object(s) = s else {
                return Err(ctx.err(&fi, format!("expected an {{axis, offset}} object, got {}", type_name(s))));
            };
            let get = |k: &str| {
                s.get(k)
                    .ok_or_else(|| ctx.err(&format!("{fi}.{k}"), "missing"))
                    .and_then(|v| numbers(ctx, &format!("{fi}.{k}"), v, 3))
            };
            let axis = get("axis")?;
            let offset = get("offset")?;
            let axis = Vector3::new(axis[0], axis[1], axis[2]);
            if axis.norm() < 1e-9 {
                return Err(ctx.err(&format!("{fi}.axis"), "zero-length axis"));
            }
            symmetries
                .continuous
                .push(ContinuousSymmetry { axis, offset_mm: Vector3::new(offset[0], offset[1], offset[2]) });
        }
    }
    Ok(ModelInfo { diameter_mm, min_mm, size_mm, symmetries, missing })
}

fn rigid_from_row_major(ctx: &Ctx, field: &str, m: &[f64]) -> Result<Pose> {
    let last = [m[12], m[13], m[14], m[15]];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(ctx.err(field, format!("not a rigid transform: the last row is {last:?}, expected [0, 0, 0, 1]")));
    }
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > ROTATION_TOL {
        return Err(ctx.err(
            field,
            format!(
                "not a rigid transform: rotation part not orthonormal (max |RᵀR − I| = {err:.2e} > {ROTATION_TOL:.0e})"
            ),
        ));
    }
    if r.determinant() <= 0.0 {
        return Err(ctx.err(field, "not a rigid transform: rotation part is a reflection (det < 0)"));
    }
    Ok(Pose::new(r, Vector3::new(m[3], m[7], m[11])))
}

/// Formats `models` in BOP's layout (`bop_toolkit_lib.inout.save_json`: objects in id order, one line each, keys
/// sorted, `", "` and `": "` separators). Numbers with an integral value are written as integers (as in the
/// published T-LESS file), others in Python's shortest round-trip `repr`; no trailing newline.
pub fn models_info_to_string(models: &BTreeMap<u32, ModelInfo>) -> Result<String> {
    let mut s = String::from("{\n");
    for (k, (id, info)) in models.iter().enumerate() {
        if !info.missing.is_empty() {
            return Err(Error::invalid(
                format!("models_info obj {id}"),
                format!("{} not known (ModelInfo::fill_missing computes them from the mesh)", info.missing.join(", ")),
            ));
        }
        let num = |x: f64, what: &str| -> Result<String> {
            if x.is_finite() {
                Ok(py_number(x))
            } else {
                Err(Error::invalid(format!("models_info obj {id} {what}"), format!("{x} is not finite")))
            }
        };
        let _ = write!(s, "  \"{id}\": {{\"diameter\": {}", num(info.diameter_mm, "diameter")?);
        for (j, a) in ["x", "y", "z"].iter().enumerate() {
            let _ = write!(s, ", \"min_{a}\": {}", num(info.min_mm[j], "min")?);
        }
        for (j, a) in ["x", "y", "z"].iter().enumerate() {
            let _ = write!(s, ", \"size_{a}\": {}", num(info.size_mm[j], "size")?);
        }
        let sym = &info.symmetries;
        let list = |v: &[f64]| -> Result<String> {
            let parts: Result<Vec<String>> = v.iter().map(|&x| num(x, "symmetry")).collect();
            Ok(format!("[{}]", parts?.join(", ")))
        };
        if !sym.continuous.is_empty() {
            let items: Result<Vec<String>> = sym
                .continuous
                .iter()
                .map(|c| {
                    Ok(format!(
                        "{{\"axis\": {}, \"offset\": {}}}",
                        list(c.axis.as_slice())?,
                        list(c.offset_mm.as_slice())?
                    ))
                })
                .collect();
            let _ = write!(s, ", \"symmetries_continuous\": [{}]", items?.join(", "));
        }
        if !sym.discrete.is_empty() {
            let items: Result<Vec<String>> = sym
                .discrete
                .iter()
                .map(|p| {
                    let r = &p.r;
                    let t = &p.t_mm;
                    list(&[
                        r[(0, 0)],
                        r[(0, 1)],
                        r[(0, 2)],
                        t[0],
                        r[(1, 0)],
                        r[(1, 1)],
                        r[(1, 2)],
                        t[1],
                        r[(2, 0)],
                        r[(2, 1)],
                        r[(2, 2)],
                        t[2],
                        0.0,
                        0.0,
                        0.0,
                        1.0,
                    ])
                })
                .collect();
            let _ = write!(s, ", \"symmetries_discrete\": [{}]", items?.join(", "));
        }
        s.push('}');
        if k + 1 != models.len() {
            s.push(',');
        }
        s.push('\n');
    }
    s.push('}');
    Ok(s)
}

/// Writes `models` to `path` in BOP's layout ([`models_info_to_string`]).
pub fn write_models_info(path: impl AsRef<Path>, models: &BTreeMap<u32, ModelInfo>) -> Result<()> {
    let path = path.as_ref();
    let s = models_info_to_string(models)?;
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// `x` as JSON: an integer when integral (|x| < 2^53), else Python's `repr(float)` (shortest round trip,
/// exponent form below 1e-4 or from 1e16 on, e.g. `1e-05`, `1.5e+16`).
fn py_number(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 9_007_199_254_740_992.0 {
        return format!("{}", x as i64);
    }
    // Shortest round-trip digits and exponent from Rust's `{:e}` ("-3.5865e1").
    let e = format!("{x:e}");
    let (mant, exp) = e.split_once('e').unwrap_or((e.as_str(), "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let (neg, mant) = match mant.strip_prefix('-') {
        Some(m) => (true, m),
        None => (false, mant),
    };
    let digits: String = mant.chars().filter(|c| c.is_ascii_digit()).collect();
    let sign = if neg { "-" } else { "" };
    if !(-4..16).contains(&exp) {
        let m = if digits.len() > 1 { format!("{}.{}", &digits[..1], &digits[1..]) } else { digits.clone() };
        let es = if exp < 0 { '-' } else { '+' };
        return format!("{sign}{m}e{es}{:02}", exp.abs());
    }
    if exp < 0 {
        format!("{sign}0.{}{digits}", "0".repeat((-exp - 1) as usize))
    } else {
        let point = exp as usize + 1;
        if digits.len() > point {
            format!("{sign}{}.{}", &digits[..point], &digits[point..])
        } else {
            format!("{sign}{digits}{}.0", "0".repeat(point - digits.len()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::py_number;

    #[test]
    fn python_repr() {
        for (x, s) in [
            (269.573, "269.573"),
            (-35.865, "-35.865"),
            (0.0001, "0.0001"),
            (0.00001, "1e-05"),
            (1.5e-5, "1.5e-05"),
            (4096.0, "4096"),
            (1.5e16, "1.5e+16"),
            (1.25e17, "1.25e+17"),
            (0.1, "0.1"),
            (-0.999964, "-0.999964"),
            (1e300, "1e+300"),
            (123456.789, "123456.789"),
            (-0.0, "0"),
        ] {
            assert_eq!(py_number(x), s, "{x}");
        }
    }
}
