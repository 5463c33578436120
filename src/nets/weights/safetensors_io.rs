//! safetensors files: read (float32, float64 and `num_batches_tracked` int64) and written (float32) with a header in
//! a fixed key order, so that the same tensors always give the same bytes.

use crate::nets::state_dict::{StateDict, Tensor};
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Opens `path` for reading only if it is a regular file (a device such as /dev/zero never ends), with its size.
pub(super) fn regular_file(path: &Path) -> Result<(std::fs::File, u64)> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = f.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::parse(path, "file", "not a regular file"));
    }
    Ok((f, meta.len()))
}

/// Reads a safetensors file (float32 tensors; other dtypes are errors naming the key). The safetensors crate
/// checks the header (at most 100 MB, offsets contiguous, shape products with checked arithmetic, every tensor's
/// bytes inside the file), so nothing here is larger than the file.
pub fn read_safetensors(path: impl AsRef<Path>) -> Result<StateDict> {
    use std::io::Read;
    let path = path.as_ref();
    let (f, len) = regular_file(path)?;
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    f.take(len).read_to_end(&mut bytes).map_err(|e| Error::io(path, e))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| Error::parse(path, "header", e.to_string()))?;
    let mut views = st.tensors();
    views.sort_by(|a, b| a.0.cmp(&b.0)); // the first bad tensor named is the same on every run
    let mut sd = StateDict::new();
    for (name, view) in views {
        let data: Vec<f32> = match view.dtype() {
            safetensors::Dtype::F32 => {
                view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
            }
            safetensors::Dtype::F64 => view
                .data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
                .collect(),
            // Its element count is bounded by the file: the crate checked that it has 8 bytes per element.
            safetensors::Dtype::I64 if name.ends_with("num_batches_tracked") => vec![0.0; view.data().len() / 8],
            d => return Err(Error::parse(path, name, format!("dtype {d:?} (float32 expected)"))),
        };
        sd.insert(name, Tensor { shape: view.shape().to_vec(), data });
    }
    Ok(sd)
}

/// JSON text of a string, a map of strings or a shape (none of which can fail to serialise).
fn json<T: serde::Serialize + ?Sized>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| Error::invalid("safetensors header", e.to_string()))
}

/// The safetensors header for float32 tensors `sd` (sorted by key, data contiguous in that order) and `metadata`
/// (sorted by key), as the safetensors crate lays it out but in a fixed key order: the crate takes the metadata as
/// a HashMap, whose order changes from run to run, so the same weights would not give the same bytes.
fn safetensors_header(sd: &StateDict, metadata: &BTreeMap<String, String>) -> Result<Vec<u8>> {
    let mut parts = Vec::new();
    if !metadata.is_empty() {
        parts.push(format!("\"__metadata__\":{}", json(metadata)?));
    }
    let mut offset = 0usize;
    for (k, t) in sd {
        let numel = t.shape.iter().try_fold(1usize, |a, &n| a.checked_mul(n));
        if numel != Some(t.data.len()) {
            return Err(Error::shape(format!("tensor {k}"), &[t.data.len()], &t.shape));
        }
        let end = offset + 4 * t.data.len();
        parts.push(format!(
            "{}:{{\"dtype\":\"F32\",\"shape\":{},\"data_offsets\":[{offset},{end}]}}",
            json(k)?,
            json(&t.shape)?
        ));
        offset = end;
    }
    let mut header = format!("{{{}}}", parts.join(",")).into_bytes();
    header.resize(header.len().next_multiple_of(8), b' '); // the crate pads to 8 bytes with spaces too
    Ok(header)
}

/// Writes float32 tensors as safetensors (keys sorted), with `metadata` in the header; the same input gives the
/// same bytes.
pub fn write_safetensors(path: impl AsRef<Path>, sd: &StateDict, metadata: BTreeMap<String, String>) -> Result<()> {
    use std::io::Write;
    let path = path.as_ref();
    let header = safetensors_header(sd, &metadata)?;
    let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = std::io::BufWriter::new(f);
    w.write_all(&(header.len() as u64).to_le_bytes()).map_err(|e| Error::io(path, e))?;
    w.write_all(&header).map_err(|e| Error::io(path, e))?;
    for t in sd.values() {
        w.write_all(bytemuck::cast_slice(&t.data)).map_err(|e| Error::io(path, e))?;
    }
    w.flush().map_err(|e| Error::io(path, e))
}
