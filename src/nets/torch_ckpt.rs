//! Reads PyTorch checkpoints (`torch.save`'s zip archive: `<root>/data.pkl` + `<root>/data/<key>` storages)
//! without Python: a small unpickler (module `pickle`) for the subset torch.save and Lightning emit (protocols 2–5:
//! dicts, lists, tuples, strings, ints, floats, globals, REDUCE/NEWOBJ/BUILD of unknown classes kept as inert
//! objects, `torch._utils._rebuild_tensor_v2` / `_rebuild_parameter` with persistent storage ids). Gives the float
//! tensors of `state_dict` (or of the top-level dict when there is no `state_dict` key) and `hyper_parameters` as
//! JSON. Nothing in the pickle is executed: unknown callables become data.
//!
//! Every size, offset and stride read from the file is checked (checked arithmetic) before it is used, and every
//! allocation is bounded before it is made: see the `MAX_*` constants. The pickle's value graph must be acyclic
//! and at most [`MAX_DEPTH`] containers deep; nothing walks or drops it recursively.

mod pickle;
mod value;
mod write;

pub use pickle::MAX_STACK;
pub use value::MAX_DEPTH;
pub use write::{write_surfemb_ckpt, HyperValue, FC_CLASSES, LIGHTNING_VERSION};

use super::state_dict::{StateDict, Tensor};
use crate::{Error, Result};
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use value::Value;

/// Largest `data.pkl` read (SurfEmb's and Lightning's are under 1 MB: about 150 bytes per tensor).
pub const MAX_PICKLE_BYTES: u64 = 16 << 20;
/// Most storage bytes read from one checkpoint, all entries together (a 30-object SurfEmb member holds ~0.85 GB).
pub const MAX_STORAGE_BYTES: u64 = 2 << 30;
/// A compressed storage entry may inflate to at most this many times its compressed size plus
/// [`INFLATE_SLACK_BYTES`]. torch.save stores entries uncompressed; a re-zipped float tensor shrinks little.
pub const MAX_INFLATE_RATIO: u64 = 64;
/// See [`MAX_INFLATE_RATIO`] (lets small all-zero tensors, which compress ~1000×, through).
pub const INFLATE_SLACK_BYTES: u64 = 1 << 20;
/// Most elements one tensor may have beyond its storage's element count: a stride-0 (expanded) view may repeat
/// elements, but only up to 16 Mi elements (64 MiB as f32).
pub const MAX_BROADCAST_ELEMS: usize = 1 << 24;
/// Most elements decoded from one checkpoint, all tensors together (2 GiB as f32; ~2.5× a 30-object member).
pub const MAX_DECODED_ELEMS: usize = 1 << 29;

/// What a checkpoint holds that posemble uses.
#[derive(Debug)]
pub struct Checkpoint {
    /// Float tensors by key (non-float tensors such as `num_batches_tracked` are converted to f32 too).
    pub state_dict: StateDict,
    /// `hyper_parameters` as JSON (null when absent), best effort for exotic values.
    pub hyper_parameters: serde_json::Value,
}

fn elem_bytes(dtype: &str) -> usize {
    match dtype {
        "f64" | "i64" => 8,
        "f32" | "i32" => 4,
        "f16" | "bf16" | "i16" => 2,
        _ => 1,
    }
}

/// The entries of a dict, or of an object that keeps them as items (OrderedDict, AttributeDict) or in its BUILD
/// state (followed iteratively; the graph is acyclic and at most [`value::MAX_DEPTH`] deep by then).
fn dict_items(v: &Value) -> Option<Vec<(Value, Value)>> {
    let mut v = v.clone();
    for _ in 0..=value::MAX_DEPTH {
        let next = match &v {
            Value::Dict(d) => return Some(d.borrow().0.clone()),
            Value::Object(o) => {
                let o = o.borrow();
                if !o.items.0.is_empty() {
                    return Some(o.items.0.clone());
                }
                o.state.clone()?
            }
            _ => return None,
        };
        v = next;
    }
    None
}

/// The value of `key` (the last one, as Python's dict keeps it).
fn get<'v>(items: &'v [(Value, Value)], key: &str) -> Option<&'v Value> {
    items.iter().rev().find(|(k, _)| matches!(k, Value::Str(s) if &**s == key)).map(|(_, v)| v)
}

fn to_json(v: &Value, depth: usize) -> serde_json::Value {
    use serde_json::Value as J;
    if depth > 16 {
        return J::String("…".into());
    }
    match v {
        Value::None | Value::Mark => J::Null,
        Value::Bool(b) => J::Bool(*b),
        Value::Int(i) => J::from(*i),
        Value::Float(f) => serde_json::Number::from_f64(*f).map_or(J::Null, J::Number),
        Value::Str(s) => J::String(s.to_string()),
        Value::Bytes(n) => J::String(format!("<{n} bytes>")),
        Value::Tuple(t) => J::Array(t.0.iter().map(|x| to_json(x, depth + 1)).collect()),
        Value::List(l) => J::Array(l.borrow().0.iter().map(|x| to_json(x, depth + 1)).collect()),
        Value::Global(g) => J::String(format!("{}.{}", g.0, g.1)),
        Value::Storage(_) | Value::Tensor(_) => J::String("<tensor>".into()),
        Value::Dict(_) | Value::Object(_) => match dict_items(v) {
            Some(items) => J::Object(
                items
                    .iter()
                    .map(|(k, x)| {
                        let key = match k {
                            Value::Str(s) => s.to_string(),
                            other => to_json(other, depth + 1).to_string(),
                        };
                        (key, to_json(x, depth + 1))
                    })
                    .collect(),
            ),
            None => match v {
                Value::Object(_) => J::String(format!("<{}>", v.describe())),
                _ => J::Null,
            },
        },
    }
}

/// Element `idx` of a storage as f32; `idx` is below the storage's length (checked by the caller).
fn convert(bytes: &[u8], dtype: &str, idx: usize) -> f32 {
    let eb = elem_bytes(dtype);
    let b = &bytes[idx * eb..(idx + 1) * eb];
    match dtype {
        "f32" => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        "f64" => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32,
        "i64" => i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32,
        "i32" => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
        "i16" => i16::from_le_bytes([b[0], b[1]]) as f32,
        "bf16" => f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16),
        "f16" => f16_to_f32(u16::from_le_bytes([b[0], b[1]])),
        _ => b[0] as f32,
    }
}

/// IEEE half → single (exact).
fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let e = ((h >> 10) & 0x1f) as i32;
    let m = (h & 0x3ff) as f32;
    sign * match e {
        0 => m * (2f32).powi(-24),
        31 => {
            if m == 0.0 {
                f32::INFINITY
            } else {
                f32::NAN
            }
        }
        _ => (1.0 + m / 1024.0) * (2f32).powi(e - 15),
    }
}

type Zip = zip::ZipArchive<std::io::BufReader<std::fs::File>>;

/// Reads one archive entry of at most `limit` bytes (inflated), never allocating more than the entry holds. With
/// `ratio`, a compressed entry is also held to [`MAX_INFLATE_RATIO`].
fn read_entry(zip: &mut Zip, path: &Path, name: &str, limit: u64, ratio: bool) -> Result<Vec<u8>> {
    let f = zip.by_name(name).map_err(|e| Error::parse(path, name, e.to_string()))?;
    let (size, packed) = (f.size(), f.compressed_size());
    let limit = if !ratio || f.compression() == zip::CompressionMethod::Stored {
        limit
    } else {
        limit.min(packed.saturating_mul(MAX_INFLATE_RATIO).saturating_add(INFLATE_SLACK_BYTES))
    };
    if size > limit {
        return Err(Error::parse(path, name, format!("entry of {size} bytes exceeds the limit of {limit} bytes")));
    }
    // Reserve what the header claims only up to what a stored entry can hold in the file; read the rest as it comes.
    let mut buf = Vec::with_capacity(usize::try_from(size.min(packed).min(limit)).unwrap_or(0));
    f.take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|e| Error::parse(path, name, format!("truncated or corrupt: {e}")))?;
    if buf.len() as u64 != size {
        return Err(Error::parse(path, name, format!("entry holds {} bytes, its header says {size}", buf.len())));
    }
    Ok(buf)
}

/// The highest element index a tensor view addresses (`offset + Σ (size_i − 1)·stride_i`) and its element count,
/// or `None` on overflow. A view with a zero dimension addresses nothing (`Some((None, 0))`).
fn view_extent(t: &value::TensorRef) -> Option<(Option<usize>, usize)> {
    if t.size.contains(&0) {
        return Some((None, 0));
    }
    let numel = t.size.iter().try_fold(1usize, |a, &n| a.checked_mul(n))?;
    let last =
        t.size.iter().zip(&t.stride).try_fold(t.offset, |a, (&n, &st)| a.checked_add((n - 1).checked_mul(st)?))?;
    Some((Some(last), numel))
}

/// Reads a PyTorch zip checkpoint: its `state_dict` (or the top-level dict of tensors) and `hyper_parameters`.
pub fn read_checkpoint(path: impl AsRef<Path>) -> Result<Checkpoint> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| Error::parse(path, "zip", format!("not a readable PyTorch zip checkpoint: {e}")))?;
    let pkl_name = zip
        .file_names()
        .find(|n| n.ends_with("/data.pkl") || *n == "data.pkl")
        .map(str::to_string)
        .ok_or_else(|| Error::parse(path, "data.pkl", "archive has no data.pkl (not a torch.save file)"))?;
    let root = pkl_name.strip_suffix("data.pkl").unwrap_or("").to_string();
    if zip.file_names().any(|n| n == format!("{root}byteorder")) {
        let bo = read_entry(&mut zip, path, &format!("{root}byteorder"), 64, false)?;
        if bo.trim_ascii() != b"little" {
            return Err(Error::parse(
                path,
                "byteorder",
                format!("{:?}: only little-endian is supported", String::from_utf8_lossy(&bo)),
            ));
        }
    }
    let pkl = read_entry(&mut zip, path, &pkl_name, MAX_PICKLE_BYTES, false)?;
    let top = pickle::unpickle(&pkl, path)?;
    let items = dict_items(&top).ok_or_else(|| Error::parse(path, "data.pkl", "top level is not a dict"))?;
    let hyper_parameters = get(&items, "hyper_parameters").map_or(serde_json::Value::Null, |v| to_json(v, 0));
    let sd_items = match get(&items, "state_dict") {
        Some(v) => dict_items(v).ok_or_else(|| Error::parse(path, "state_dict", "not a dict"))?,
        None => items,
    };
    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut storage_bytes = 0u64;
    let mut decoded = 0usize;
    let mut state_dict = StateDict::new();
    for (k, v) in sd_items {
        let key = match k {
            Value::Str(s) => s.to_string(),
            _ => continue,
        };
        let t = match v {
            Value::Tensor(t) => t,
            _ => continue, // non-tensor entries (none in SurfEmb's state dicts)
        };
        let s = &t.storage;
        if !storages.contains_key(&s.key) {
            let name = format!("{root}data/{}", s.key);
            let bytes =
                read_entry(&mut zip, path, &name, MAX_STORAGE_BYTES - storage_bytes, true).map_err(|e| match e {
                    Error::Parse { path, field, msg } => {
                        Error::parse(path, field, format!("{msg} (storage of tensor {key}; MAX_STORAGE_BYTES in all)"))
                    }
                    e => e,
                })?;
            storage_bytes += bytes.len() as u64;
            storages.insert(s.key.clone(), bytes);
        }
        let bytes = &storages[&s.key];
        let avail = (bytes.len() / elem_bytes(s.dtype)).min(s.numel);
        let bad = |msg: String| Error::parse(path, key.as_str(), msg);
        let (last, numel) = view_extent(&t).ok_or_else(|| {
            bad(format!(
                "tensor size {:?}, stride {:?}, offset {} overflow the address range (storage data/{} holds {avail})",
                t.size, t.stride, t.offset, s.key
            ))
        })?;
        if let Some(last) = last.filter(|&l| l >= avail) {
            return Err(bad(format!(
                "tensor size {:?}, stride {:?}, offset {} reaches element {last} of storage data/{} holding {avail}",
                t.size, t.stride, t.offset, s.key
            )));
        }
        if numel > avail.saturating_add(MAX_BROADCAST_ELEMS) {
            return Err(bad(format!(
                "tensor size {:?} has {numel} elements from a storage of {avail}: more than \
                 {MAX_BROADCAST_ELEMS} repeated elements (limit MAX_BROADCAST_ELEMS)",
                t.size
            )));
        }
        decoded = decoded.saturating_add(numel);
        if decoded > MAX_DECODED_ELEMS {
            return Err(bad(format!("more than {MAX_DECODED_ELEMS} tensor elements in all (limit MAX_DECODED_ELEMS)")));
        }
        let mut data = Vec::with_capacity(numel);
        let mut idx = vec![0usize; t.size.len()];
        for _ in 0..numel {
            // Each term is at most the checked `last`, so neither the products nor the sum can overflow.
            let flat = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
            data.push(convert(bytes, s.dtype, flat));
            for d in (0..idx.len()).rev() {
                idx[d] += 1;
                if idx[d] < t.size[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        state_dict.insert(key, Tensor { shape: t.size.clone(), data });
    }
    Ok(Checkpoint { state_dict, hyper_parameters })
}
