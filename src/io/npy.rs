//! `.npy` arrays (NumPy format 1.0/2.0, via the `npyz` crate): the interchange format for embeddings, depth and
//! coordinate maps that Python tooling reads directly.
//!
//! Takes/gives a shape (`Vec<usize>`, C order) and the flat row-major data. Writing always produces C order with
//! the machine's (little-endian) byte order, e.g. descr `'<f4'`; reading accepts either byte order and Fortran
//! order (transposed to C order on load). The element type must match exactly: reading an `'<f8'` file as f32 is
//! an error, not a silent conversion. Shape/length mismatches are [`Error::shape`].

use crate::{Error, Result};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

/// Element types this module reads and writes; `DESCR` is NumPy's little-endian dtype string, for messages.
pub trait NpyElement: npyz::AutoSerialize + npyz::Deserialize + Copy + 'static {
    /// e.g. `"<f4"`.
    const DESCR: &'static str;
}

impl NpyElement for f32 {
    const DESCR: &'static str = "<f4";
}
impl NpyElement for f64 {
    const DESCR: &'static str = "<f8";
}
impl NpyElement for u8 {
    const DESCR: &'static str = "|u1";
}
impl NpyElement for u16 {
    const DESCR: &'static str = "<u2";
}
impl NpyElement for i32 {
    const DESCR: &'static str = "<i4";
}

fn product(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
}

/// The longest header accepted (format 1.0 allows 65 535 bytes; 2.0/3.0 headers this long hold nothing real).
pub const MAX_HEADER_BYTES: usize = 1 << 20;
/// The deepest bracket nesting accepted in a header: `{'shape': (…)}` is 2, a structured dtype's list of tuples 4.
pub const MAX_HEADER_NESTING: usize = 4;

/// Checks the header's frame before npyz parses it: magic, version, a length within the file and
/// [`MAX_HEADER_BYTES`], bracket nesting ≤ [`MAX_HEADER_NESTING`] (npyz's literal parser takes time exponential
/// in the nesting depth: a 193-byte header of 70 nested `[` ran for minutes), and a shape whose element count
/// fits in the file (both found by `fuzz/` npy).
fn check_header(path: &Path, mut file: impl std::io::Read, file_len: Option<u64>) -> Result<()> {
    let bad = |msg: String| Error::parse(path, "header", msg);
    let mut head = [0u8; 12];
    let mut got = 0;
    while got < head.len() {
        match file.read(&mut head[got..]).map_err(|e| Error::io(path, e))? {
            0 => break,
            n => got += n,
        }
    }
    if got < 10 || &head[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file (no \\x93NUMPY magic)".into()));
    }
    let (len, start) = match head[6] {
        1 => (u16::from_le_bytes([head[8], head[9]]) as usize, 10),
        2 | 3 if got == 12 => (u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize, 12),
        v => return Err(bad(format!("format version {v}.{} (1.0, 2.0 or 3.0 expected)", head[7]))),
    };
    if len > MAX_HEADER_BYTES {
        return Err(bad(format!("{len} bytes long, more than the {MAX_HEADER_BYTES} accepted")));
    }
    let mut text = head[start..got].to_vec();
    text.truncate(len);
    let rest = len - text.len();
    let mut tail = Vec::new();
    file.take(rest as u64).read_to_end(&mut tail).map_err(|e| Error::io(path, e))?;
    if tail.len() < rest {
        return Err(bad(format!("truncated: the header says {len} bytes, the file ends before")));
    }
    text.extend_from_slice(&tail);
    let (mut depth, mut quote) = (0usize, None::<u8>);
    for &c in &text {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, b'\'' | b'"') => quote = Some(c),
            (None, b'(' | b'[' | b'{') => {
                depth += 1;
                if depth > MAX_HEADER_NESTING {
                    return Err(bad(format!("brackets nested deeper than {MAX_HEADER_NESTING}")));
                }
            }
            (None, b')' | b']' | b'}') => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    // npyz multiplies the shape's dimensions unchecked (a panic under overflow checks, a wrapped length
    // otherwise): every element takes at least a byte, so the product must not exceed the file's length.
    let text = String::from_utf8_lossy(&text);
    if let Some(dims) =
        text.split_once("'shape'").and_then(|(_, r)| r.split_once('(')).and_then(|(_, r)| r.split_once(')'))
    {
        let file_bytes = file_len.unwrap_or(u64::MAX);
        let mut n: u64 = 1;
        for d in dims.0.split(',').map(str::trim).filter(|d| !d.is_empty()) {
            let Ok(d) = d.parse::<u64>() else { break };
            n = n.saturating_mul(d);
        }
        if n > file_bytes {
            return Err(Error::parse(
                path,
                "shape",
                format!("({}) has {n} elements or more, but the file has {file_bytes} B", dims.0.trim()),
            ));
        }
    }
    Ok(())
}

/// Writes `data` (row-major, C order) with the given shape; errors when the shape's product ≠ `data.len()`.
pub fn write_npy<T: NpyElement>(path: impl AsRef<Path>, shape: &[usize], data: &[T]) -> Result<()> {
    let path = path.as_ref();
    let n = product(shape).ok_or_else(|| Error::invalid("npy shape", format!("{shape:?} overflows")))?;
    if n != data.len() {
        return Err(Error::shape(format!("data for {}", path.display()), &[n], &[data.len()]));
    }
    let shape_u64: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::new(file);
    {
        use npyz::WriterBuilder;
        let mut writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&shape_u64)
            .writer(&mut w)
            .begin_nd()
            .map_err(|e| Error::io(path, e))?;
        writer.extend(data.iter().copied()).map_err(|e| Error::io(path, e))?;
        writer.finish().map_err(|e| Error::io(path, e))?;
    }
    w.flush().map_err(|e| Error::io(path, e))
}

/// Reads an array of element type `T`: (shape, row-major data). A different dtype in the file is an error naming
/// both dtypes.
pub fn read_npy<T: NpyElement>(path: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<T>)> {
    let path = path.as_ref();
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().ok().filter(|m| m.is_file()).map(|m| m.len());
    check_header(path, &mut file, file_len)?;
    std::io::Seek::rewind(&mut file).map_err(|e| Error::io(path, e))?;
    let npy = npyz::NpyFile::new(BufReader::new(file)).map_err(|e| Error::parse(path, "header", e.to_string()))?;
    let shape: Vec<usize> = npy
        .shape()
        .iter()
        .map(|&d| usize::try_from(d))
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Error::parse(path, "shape", "dimension does not fit in usize"))?;
    // A header may claim any shape: refuse one the file cannot hold before reading (nothing is allocated for it).
    let n = product(&shape).ok_or_else(|| Error::parse(path, "shape", format!("{shape:?} overflows")))?;
    let file_bytes = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    if (n as u64).saturating_mul(std::mem::size_of::<T>() as u64) > file_bytes {
        return Err(Error::parse(
            path,
            "shape",
            format!("{shape:?} needs {n} elements of {} B, but the file has {file_bytes} B", std::mem::size_of::<T>()),
        ));
    }
    let order = npy.order();
    let dtype = npy.dtype();
    let reader = npy.data::<T>().map_err(|e| {
        Error::parse(path, "descr", format!("expected dtype {}, got {} ({e})", T::DESCR, dtype.descr()))
    })?;
    let data: Vec<T> = reader.collect::<std::io::Result<_>>().map_err(|e| Error::parse(path, "data", e.to_string()))?;
    if data.len() != n {
        return Err(Error::shape(format!("data in {}", path.display()), &[n], &[data.len()]));
    }
    let data = match order {
        npyz::Order::C => data,
        npyz::Order::Fortran => fortran_to_c(&shape, &data),
    };
    Ok((shape, data))
}

/// Reads an array and checks its shape; a different shape is [`Error::shape`].
pub fn read_npy_shaped<T: NpyElement>(path: impl AsRef<Path>, expected: &[usize]) -> Result<Vec<T>> {
    let path = path.as_ref();
    let (shape, data) = read_npy::<T>(path)?;
    if shape != expected {
        return Err(Error::shape(format!("array in {}", path.display()), expected, &shape));
    }
    Ok(data)
}

/// Reorders Fortran-order (first index fastest) data into C order (last index fastest).
fn fortran_to_c<T: Copy>(shape: &[usize], data: &[T]) -> Vec<T> {
    let nd = shape.len();
    let mut f_stride = vec![1usize; nd];
    for k in 1..nd {
        f_stride[k] = f_stride[k - 1] * shape[k - 1];
    }
    let mut out = Vec::with_capacity(data.len());
    let mut idx = vec![0usize; nd];
    for _ in 0..data.len() {
        let off: usize = idx.iter().zip(&f_stride).map(|(i, s)| i * s).sum();
        out.push(data[off]);
        for k in (0..nd).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

/// Writes an f32 array (descr `'<f4'`).
pub fn write_npy_f32(path: impl AsRef<Path>, shape: &[usize], data: &[f32]) -> Result<()> {
    write_npy(path, shape, data)
}

/// Reads an f32 array (descr `'<f4'` or `'>f4'` only): (shape, row-major data).
pub fn read_npy_f32(path: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<f32>)> {
    read_npy(path)
}

/// Errors naming `path` and the first flat index of a non-finite value in `data`.
pub fn check_finite(path: impl AsRef<Path>, data: &[f32]) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Error::parse(path, "data", format!("non-finite value {} at flat index {i}", data[i]))),
        None => Ok(()),
    }
}

/// Reads a normalised network input crop: a (3, H, H) f32 array with H a multiple of 32 in 32..=1024
/// ([`crate::geometry::crop::MAX_CROP_RES_PX`]) and every value finite. Returns (data, H); every error names
/// the file.
pub fn read_npy_crop_f32(path: impl AsRef<Path>) -> Result<(Vec<f32>, usize)> {
    let path = path.as_ref();
    let max = crate::geometry::crop::MAX_CROP_RES_PX as usize;
    let (shape, data) = read_npy_f32(path)?;
    if shape.len() != 3 || shape[0] != 3 || shape[1] != shape[2] {
        return Err(Error::parse(path, "shape", format!("{shape:?}: expected (3, H, H)")));
    }
    let res = shape[1];
    if res == 0 || res % 32 != 0 || res > max {
        return Err(Error::parse(
            path,
            "shape",
            format!("{shape:?}: the crop side H = {res} must be a multiple of 32 in 32..={max} (the U-Net's need)"),
        ));
    }
    check_finite(path, &data)?;
    Ok((data, res))
}

/// Reads an (n, 3) f32 array of points with every value finite. Returns (data, n); every error names the file.
pub fn read_npy_points_f32(path: impl AsRef<Path>) -> Result<(Vec<f32>, usize)> {
    let path = path.as_ref();
    let (shape, data) = read_npy_f32(path)?;
    if shape.len() != 2 || shape[1] != 3 {
        return Err(Error::parse(path, "shape", format!("{shape:?}: expected (n, 3)")));
    }
    check_finite(path, &data)?;
    Ok((data, shape[0]))
}
