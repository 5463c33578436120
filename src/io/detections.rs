//! BOP default detections / BOP22 COCO-style detection results (spec: shared/spec/bop.md §7.2).
//!
//! Takes a JSON list of `{scene_id, image_id, category_id, score, bbox: [x, y, w, h], segmentation?: RLE,
//! time?}`, plain or gzip-compressed (recognised by the gzip magic bytes, not the file name), and gives
//! [`Detection`]s. Boxes are kept as f64 pixels exactly as written: they may be fractional and may extend past the
//! image (they are amodal), but their width and height must be > 0 (an error names the file, the detection and
//! `bbox`). The JSON may be at most [`MAX_DETECTIONS_JSON_BYTES`] (plain or inflated) and a mask at most
//! [`MAX_RLE_PIXELS`]. Segmentations are COCO RLE ([`Rle`]): runs over the mask in column-major (Fortran)
//! order starting with a run of zeros, either as a list of counts or as COCO's compressed string; both decode to
//! the same [`Rle`], and [`Rle::from_mask`] produces the uncompressed form exactly as bop_toolkit's
//! `binary_mask_to_rle`. [`write_detections`] writes the list back (optionally gzipped), deterministically.

use crate::io::bop::{
    as_object, describe, field, get_f64, get_f64s, get_u32, list_text, parse_json_bytes, write_file, Ctx, Mask, J,
};
use crate::{Error, Result};
use serde_json::Value;
use std::io::{Read, Write};
use std::path::Path;

/// A COCO run-length-encoded mask, uncompressed: `counts` alternate zeros/ones over the mask in column-major order,
/// starting with zeros (0 when the top-left pixel is set); they sum to `height_px * width_px`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rle {
    /// Mask height, px (COCO `size[0]`).
    pub height_px: u32,
    /// Mask width, px (COCO `size[1]`).
    pub width_px: u32,
    /// Run lengths, zeros first.
    pub counts: Vec<u64>,
}

impl Rle {
    /// Checks that the mask has at most [`MAX_RLE_PIXELS`] pixels and that the counts cover exactly
    /// height × width of them.
    pub fn validate(&self) -> Result<()> {
        let n = self.height_px as u64 * self.width_px as u64;
        if n > MAX_RLE_PIXELS {
            return Err(Error::invalid(
                "RLE",
                format!("size {}×{} is more than {MAX_RLE_PIXELS} pixels", self.height_px, self.width_px),
            ));
        }
        let sum: u64 = self.counts.iter().fold(0u64, |a, &c| a.saturating_add(c));
        if sum != n {
            return Err(Error::invalid(
                "RLE",
                format!("counts sum to {sum} but size {}×{} has {n} pixels", self.height_px, self.width_px),
            ));
        }
        Ok(())
    }

    /// Encodes a mask (the uncompressed form of bop_toolkit's `binary_mask_to_rle`).
    pub fn from_mask(mask: &Mask) -> Rle {
        let (w, h) = (mask.width_px as usize, mask.height_px as usize);
        let mut counts = Vec::new();
        let mut cur = false;
        let mut run = 0u64;
        for u in 0..w {
            for v in 0..h {
                let b = mask.data.get(v * w + u).copied().unwrap_or(false);
                if b != cur {
                    counts.push(run);
                    run = 0;
                    cur = b;
                }
                run += 1;
            }
        }
        counts.push(run);
        Rle { height_px: mask.height_px, width_px: mask.width_px, counts }
    }

    /// Decodes to a row-major mask; errors when the counts do not cover the mask exactly.
    pub fn to_mask(&self) -> Result<Mask> {
        self.validate()?;
        let (w, h) = (self.width_px as usize, self.height_px as usize);
        let mut data = vec![false; w * h];
        let mut idx = 0usize; // column-major index
        let mut val = false;
        for &c in &self.counts {
            if val {
                for k in idx..idx + c as usize {
                    let (u, v) = (k / h, k % h);
                    data[v * w + u] = true;
                }
            }
            idx += c as usize;
            val = !val;
        }
        Mask::new(self.width_px, self.height_px, data)
    }

    /// Pixels inside (sum of the odd-indexed runs).
    pub fn area_px(&self) -> u64 {
        self.counts.iter().skip(1).step_by(2).sum()
    }

    /// Decodes COCO's compressed counts string (pycocotools `rleFrString`): 5-bit groups, little-endian, '0'-based
    /// characters, 0x20 = more groups follow, 0x10 in the last group = negative; counts after the second are
    /// stored as differences to the count two places earlier.
    pub fn from_coco_string(s: &str, height_px: u32, width_px: u32) -> Result<Rle> {
        let bytes = s.as_bytes();
        let mut counts: Vec<u64> = Vec::new();
        let mut p = 0usize;
        while p < bytes.len() {
            let mut x: i64 = 0;
            let mut k = 0u32;
            loop {
                let b = bytes[p];
                if !(48..48 + 64).contains(&b) {
                    return Err(Error::invalid(
                        "RLE counts",
                        format!("character {:?} at {p} is not a COCO RLE digit", b as char),
                    ));
                }
                let c = (b - 48) as i64;
                if k >= 12 {
                    return Err(Error::invalid("RLE counts", format!("run at character {p} is too long")));
                }
                x |= (c & 0x1f) << (5 * k);
                p += 1;
                k += 1;
                let more = c & 0x20 != 0;
                if !more {
                    if c & 0x10 != 0 {
                        x |= -1i64 << (5 * k);
                    }
                    break;
                }
                if p >= bytes.len() {
                    return Err(Error::invalid("RLE counts", "string ends in the middle of a run"));
                }
            }
            let m = counts.len();
            if m > 2 {
                x = x
                    .checked_add(counts[m - 2] as i64)
                    .ok_or_else(|| Error::invalid("RLE counts", format!("run {m} overflows")))?;
            }
            if x < 0 {
                return Err(Error::invalid("RLE counts", format!("run {m} is negative ({x})")));
            }
            counts.push(x as u64);
        }
        let rle = Rle { height_px, width_px, counts };
        rle.validate()?;
        Ok(rle)
    }

    /// Encodes the counts as COCO's compressed string (pycocotools `rleToString`), the inverse of
    /// [`Rle::from_coco_string`].
    pub fn to_coco_string(&self) -> String {
        let mut s = String::new();
        for i in 0..self.counts.len() {
            let mut x = self.counts[i] as i64;
            if i > 2 {
                x -= self.counts[i - 2] as i64;
            }
            loop {
                let mut c = x & 0x1f;
                x >>= 5;
                let more = if c & 0x10 != 0 { x != -1 } else { x != 0 };
                if more {
                    c |= 0x20;
                }
                s.push((c as u8 + 48) as char);
                if !more {
                    break;
                }
            }
        }
        s
    }
}

/// One detection: which object, where (amodal box, optional modal mask), how confident, and how long it took.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Scene id.
    pub scene_id: u32,
    /// Image id (JSON `image_id`).
    pub im_id: u32,
    /// Object id (JSON `category_id`).
    pub obj_id: u32,
    /// Confidence, higher is better (free range).
    pub score: f64,
    /// Amodal box [x, y, w, h] in px; (x, y) is the top-left corner; may be fractional or leave the image.
    pub bbox_px: [f64; 4],
    /// Modal (visible-part) mask, when given.
    pub segmentation: Option<Rle>,
    /// Detection time for the image, seconds, when given.
    pub time_s: Option<f64>,
}

/// The largest detections JSON read, bytes: the plain file, or what a `.json.gz` inflates to (1 GiB; BOP's
/// default detections with masks are a few hundred MB at most). A gzip bomb stops at this size with an error.
pub const MAX_DETECTIONS_JSON_BYTES: u64 = 1 << 30;

/// The largest RLE mask, pixels (16384², the largest render size): a mask's `size` cannot ask for more.
pub const MAX_RLE_PIXELS: u64 = 1 << 28;

/// Reads a detections file, plain JSON or gzip (by magic bytes 1f 8b), of at most
/// [`MAX_DETECTIONS_JSON_BYTES`] of JSON.
pub fn read_detections(path: impl AsRef<Path>) -> Result<Vec<Detection>> {
    read_detections_limited(path, MAX_DETECTIONS_JSON_BYTES)
}

/// [`read_detections`] with another bound on the JSON size, bytes (plain file size, or inflated size for gzip):
/// the gzip stream is inflated through `take(max_json_bytes + 1)`, so memory stays bounded by the limit.
pub fn read_detections_limited(path: impl AsRef<Path>, max_json_bytes: u64) -> Result<Vec<Detection>> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut raw = Vec::new();
    // Plain JSON or compressed, the file itself is never larger than the JSON it may hold.
    file.take(max_json_bytes.saturating_add(1)).read_to_end(&mut raw).map_err(|e| Error::io(path, e))?;
    let too_big = |what: &str| {
        Error::parse(
            path,
            "size",
            format!("{what} more than {max_json_bytes} bytes of JSON (the limit for detections)"),
        )
    };
    let bytes = if raw.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::new();
        flate2::read::MultiGzDecoder::new(&raw[..])
            .take(max_json_bytes.saturating_add(1))
            .read_to_end(&mut out)
            .map_err(|e| Error::parse(path, "gzip", format!("corrupt or truncated gzip stream: {e}")))?;
        if out.len() as u64 > max_json_bytes {
            return Err(too_big("the gzip stream inflates to"));
        }
        out
    } else {
        if raw.len() as u64 > max_json_bytes {
            return Err(too_big("the file holds"));
        }
        raw
    };
    parse_detections(path, &bytes)
}

/// Parses detections JSON text; `path` names the source in errors.
pub fn parse_detections(path: impl AsRef<Path>, json: &[u8]) -> Result<Vec<Detection>> {
    let path = path.as_ref();
    let root = parse_json_bytes(path, json)?;
    let list = root.as_array().ok_or_else(|| {
        Error::parse(path, "top level", format!("expected a list of detections, got {}", describe(&root)))
    })?;
    list.iter()
        .enumerate()
        .map(|(i, v)| {
            let ctx = Ctx { path, loc: format!("detection {i}") };
            let obj = as_object(&ctx, v, "an object with scene_id, image_id, category_id, score, bbox")?;
            let b = get_f64s(&ctx, "bbox", field(&ctx, obj, "bbox")?, 4)?;
            if !(b[2] > 0.0 && b[3] > 0.0) {
                return Err(ctx.err("bbox", format!("width and height must be > 0, got [x, y, w, h] = {b:?}")));
            }
            let segmentation = match obj.get("segmentation") {
                None | Some(Value::Null) => None,
                Some(s) => Some(parse_rle(&ctx, s)?),
            };
            let time_s = match obj.get("time") {
                None | Some(Value::Null) => None,
                Some(t) => Some(get_f64(&ctx, "time", t)?),
            };
            Ok(Detection {
                scene_id: get_u32(&ctx, "scene_id", field(&ctx, obj, "scene_id")?)?,
                im_id: get_u32(&ctx, "image_id", field(&ctx, obj, "image_id")?)?,
                obj_id: get_u32(&ctx, "category_id", field(&ctx, obj, "category_id")?)?,
                score: get_f64(&ctx, "score", field(&ctx, obj, "score")?)?,
                bbox_px: [b[0], b[1], b[2], b[3]],
                segmentation,
                time_s,
            })
        })
        .collect()
}

fn parse_rle(ctx: &Ctx, v: &Value) -> Result<Rle> {
    let f = "segmentation";
    let obj = v.as_object().ok_or_else(|| ctx.err(f, format!("expected an RLE object, got {}", describe(v))))?;
    let size = obj.get("size").ok_or_else(|| ctx.err("segmentation.size", "missing"))?;
    let hw = size
        .as_array()
        .filter(|a| a.len() == 2)
        .ok_or_else(|| ctx.err("segmentation.size", format!("expected [height, width], got {}", describe(size))))?;
    let h = get_u32(ctx, "segmentation.size", &hw[0])?;
    let w = get_u32(ctx, "segmentation.size", &hw[1])?;
    let counts = obj.get("counts").ok_or_else(|| ctx.err("segmentation.counts", "missing"))?;
    let rle = match counts {
        Value::String(s) => {
            Rle::from_coco_string(s, h, w).map_err(|e| ctx.err("segmentation.counts", e.to_string()))?
        }
        Value::Array(a) => {
            let counts = a
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    c.as_u64().ok_or_else(|| {
                        ctx.err(
                            "segmentation.counts",
                            format!("element {i}: expected a non-negative integer, got {}", describe(c)),
                        )
                    })
                })
                .collect::<Result<Vec<u64>>>()?;
            Rle { height_px: h, width_px: w, counts }
        }
        other => {
            return Err(ctx.err("segmentation.counts", format!("expected a list or a string, got {}", describe(other))))
        }
    };
    rle.validate().map_err(|e| ctx.err("segmentation.counts", e.to_string()))?;
    Ok(rle)
}

fn detection_json(d: &Detection) -> J {
    let mut kv = vec![
        ("bbox", J::floats(&d.bbox_px)),
        ("category_id", J::I(d.obj_id as i64)),
        ("image_id", J::I(d.im_id as i64)),
        ("scene_id", J::I(d.scene_id as i64)),
        ("score", J::F(d.score)),
    ];
    if let Some(r) = &d.segmentation {
        kv.push((
            "segmentation",
            J::Obj(vec![
                ("counts", J::Arr(r.counts.iter().map(|&c| J::I(c as i64)).collect())),
                ("size", J::Arr(vec![J::I(r.height_px as i64), J::I(r.width_px as i64)])),
            ]),
        ));
    }
    if let Some(t) = d.time_s {
        kv.push(("time", J::F(t)));
    }
    J::Obj(kv)
}

/// Writes detections as a JSON list (one entry per line, keys sorted, RLE uncompressed), gzip-compressed when
/// `gzip` is true (gzip header without timestamp, so the bytes are deterministic). Non-finite numbers and boxes
/// with w or h ≤ 0 are errors.
pub fn write_detections(path: impl AsRef<Path>, detections: &[Detection], gzip: bool) -> Result<()> {
    let path = path.as_ref();
    for (i, d) in detections.iter().enumerate() {
        let [_, _, w, h] = d.bbox_px;
        if !(w > 0.0 && h > 0.0) {
            return Err(Error::invalid(format!("detection {i} bbox"), format!("width {w} and height {h} must be > 0")));
        }
        if let Some(r) = &d.segmentation {
            r.validate().map_err(|e| Error::invalid(format!("detection {i} segmentation"), e.to_string()))?;
        }
    }
    let text = list_text(path, detections.iter().map(detection_json).collect())?;
    if gzip {
        let mut enc = flate2::GzBuilder::new().mtime(0).write(Vec::new(), flate2::Compression::default());
        enc.write_all(text.as_bytes()).map_err(|e| Error::io(path, e))?;
        let bytes = enc.finish().map_err(|e| Error::io(path, e))?;
        write_file(path, &bytes)
    } else {
        write_file(path, text.as_bytes())
    }
}
