//! JSON helpers shared by the BOP scene files and detections.rs: error context, typed field getters, the id-keyed
//! top level, and a tiny writer with the toolkit's `save_json` layout.

use crate::{Error, Result};
use serde_json::{Map, Value};
use std::collections::BTreeSet;
use std::path::Path;

/// Where in a file a value sits, for error messages: `image "3", gt 2`.
pub(crate) struct Ctx<'a> {
    pub(crate) path: &'a Path,
    pub(crate) loc: String,
}

impl Ctx<'_> {
    pub(crate) fn err(&self, field: &str, msg: impl Into<String>) -> Error {
        let f =
            if self.loc.is_empty() { format!("field \"{field}\"") } else { format!("{}, field \"{field}\"", self.loc) };
        Error::parse(self.path, f, msg)
    }

    pub(crate) fn err_here(&self, msg: impl Into<String>) -> Error {
        Error::parse(self.path, if self.loc.is_empty() { "top level".to_string() } else { self.loc.clone() }, msg)
    }

    /// Wraps a validation error (Intrinsics/Pose) so it also names the file and field.
    pub(crate) fn wrap(&self, field: &str, e: Error) -> Error {
        self.err(field, e.to_string())
    }
}

/// A short rendering of a JSON value for messages.
pub(crate) fn describe(v: &Value) -> String {
    let kind = match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    };
    let mut s = v.to_string();
    if s.len() > 40 {
        let mut cut = 37;
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push_str("...");
    }
    format!("{kind} ({s})")
}

/// Reads a scene JSON, targets or camera file; a key given twice in one object (e.g. an image id) is an error
/// ([`crate::io::json_strict`]), as serde_json alone would keep the last one silently.
pub(crate) fn read_json(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    crate::io::json_strict::parse_json_strict(path, &bytes)
}

pub(crate) fn parse_json_bytes(path: &Path, bytes: &[u8]) -> Result<Value> {
    serde_json::from_slice(bytes).map_err(|e| Error::parse(path, "JSON", e.to_string()))
}

pub(crate) fn as_object<'v>(ctx: &Ctx, v: &'v Value, what: &str) -> Result<&'v Map<String, Value>> {
    v.as_object().ok_or_else(|| ctx.err_here(format!("expected {what}, got {}", describe(v))))
}

pub(crate) fn field<'v>(ctx: &Ctx, obj: &'v Map<String, Value>, key: &str) -> Result<&'v Value> {
    obj.get(key).ok_or_else(|| ctx.err(key, "missing"))
}

pub(crate) fn get_f64(ctx: &Ctx, key: &str, v: &Value) -> Result<f64> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => Err(ctx.err(key, format!("expected a number, got {}", describe(v)))),
    }
}

pub(crate) fn get_u64(ctx: &Ctx, key: &str, v: &Value) -> Result<u64> {
    v.as_u64().ok_or_else(|| ctx.err(key, format!("expected a non-negative integer, got {}", describe(v))))
}

pub(crate) fn get_u32(ctx: &Ctx, key: &str, v: &Value) -> Result<u32> {
    let x = get_u64(ctx, key, v)?;
    u32::try_from(x).map_err(|_| ctx.err(key, format!("{x} does not fit in 32 bits")))
}

/// A list of exactly `n` numbers.
pub(crate) fn get_f64s(ctx: &Ctx, key: &str, v: &Value, n: usize) -> Result<Vec<f64>> {
    let arr = v.as_array().ok_or_else(|| ctx.err(key, format!("expected {n} numbers, got {}", describe(v))))?;
    if arr.len() != n {
        return Err(ctx.err(key, format!("expected {n} numbers, got {}", arr.len())));
    }
    arr.iter()
        .enumerate()
        .map(|(i, x)| match x.as_f64() {
            Some(f) if f.is_finite() => Ok(f),
            _ => Err(ctx.err(key, format!("element {i}: expected a number, got {}", describe(x)))),
        })
        .collect()
}

pub(crate) fn get_i32x4(ctx: &Ctx, key: &str, v: &Value) -> Result<[i32; 4]> {
    let arr = v.as_array().ok_or_else(|| ctx.err(key, format!("expected 4 integers, got {}", describe(v))))?;
    if arr.len() != 4 {
        return Err(ctx.err(key, format!("expected 4 integers, got {}", arr.len())));
    }
    let mut out = [0i32; 4];
    for (i, x) in arr.iter().enumerate() {
        out[i] = x
            .as_i64()
            .and_then(|y| i32::try_from(y).ok())
            .ok_or_else(|| ctx.err(key, format!("element {i}: expected a 32-bit integer, got {}", describe(x))))?;
    }
    Ok(out)
}

/// An image/object id written as a JSON key: decimal digits only.
pub(crate) fn parse_id_key(path: &Path, key: &str) -> Result<u32> {
    if key.is_empty() || !key.bytes().all(|b| b.is_ascii_digit()) {
        return Err(Error::parse(path, format!("key \"{key}\""), "expected an integer image id"));
    }
    key.parse::<u32>().map_err(|_| Error::parse(path, format!("key \"{key}\""), "image id does not fit in 32 bits"))
}

/// The top-level `{"IMID": …}` object, keys parsed, duplicates (e.g. "3" and "03") rejected.
pub(crate) fn keyed_by_image<'v>(path: &Path, root: &'v Value) -> Result<Vec<(u32, &'v Value)>> {
    let obj = root.as_object().ok_or_else(|| {
        Error::parse(path, "top level", format!("expected an object keyed by image id, got {}", describe(root)))
    })?;
    let mut seen = BTreeSet::new();
    let mut out = Vec::with_capacity(obj.len());
    for (k, v) in obj {
        let id = parse_id_key(path, k)?;
        if !seen.insert(id) {
            return Err(Error::parse(path, format!("key \"{k}\""), format!("image id {id} appears twice")));
        }
        out.push((id, v));
    }
    Ok(out)
}

/// A tiny JSON value with a fixed key order, written like Python's `json.dumps(v, sort_keys=True)`.
pub(crate) enum J {
    F(f64),
    I(i64),
    Arr(Vec<J>),
    Obj(Vec<(&'static str, J)>),
}

impl J {
    pub(crate) fn floats(xs: &[f64]) -> J {
        J::Arr(xs.iter().map(|&x| J::F(x)).collect())
    }

    /// Appends the JSON text; errors on non-finite floats (JSON has no NaN/Infinity).
    pub(crate) fn write(&self, out: &mut String, what: &str) -> Result<()> {
        match self {
            J::F(x) => {
                let n = serde_json::Number::from_f64(*x)
                    .ok_or_else(|| Error::invalid(what, format!("non-finite value {x} cannot be written to JSON")))?;
                out.push_str(&n.to_string());
            }
            J::I(i) => out.push_str(&i.to_string()),
            J::Arr(xs) => {
                out.push('[');
                for (i, x) in xs.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    x.write(out, what)?;
                }
                out.push(']');
            }
            J::Obj(kv) => {
                out.push('{');
                for (i, (k, v)) in kv.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    out.push('"');
                    out.push_str(k);
                    out.push_str("\": ");
                    v.write(out, what)?;
                }
                out.push('}');
            }
        }
        Ok(())
    }
}

/// The toolkit's `save_json` layout for a dict keyed by id.
pub(crate) fn write_keyed(path: &Path, entries: Vec<(u32, J)>) -> Result<()> {
    let mut s = String::from("{\n");
    let n = entries.len();
    for (i, (id, v)) in entries.into_iter().enumerate() {
        s.push_str(&format!("  \"{id}\": "));
        v.write(&mut s, &path.display().to_string())?;
        if i + 1 != n {
            s.push(',');
        }
        s.push('\n');
    }
    s.push('}');
    write_file(path, s.as_bytes())
}

/// The toolkit's `save_json` layout for a list.
pub(crate) fn write_list(path: &Path, entries: Vec<J>) -> Result<()> {
    let s = list_text(path, entries)?;
    write_file(path, s.as_bytes())
}

pub(crate) fn list_text(path: &Path, entries: Vec<J>) -> Result<String> {
    let mut s = String::from("[\n");
    let n = entries.len();
    for (i, v) in entries.into_iter().enumerate() {
        s.push_str("  ");
        v.write(&mut s, &path.display().to_string())?;
        if i + 1 != n {
            s.push(',');
        }
        s.push('\n');
    }
    s.push(']');
    Ok(s)
}

pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
    }
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}
