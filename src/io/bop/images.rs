//! Images of a scene: rgb/gray PNG or JPEG → RGB8, 16-bit depth PNG × depth_scale → mm, masks; their writers and
//! their paths inside a scene folder.

use super::json::write_file;
use super::{DepthImage, Mask};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

// Images

fn color_name(c: image::ColorType) -> &'static str {
    use image::ColorType as C;
    match c {
        C::L8 => "8-bit grey",
        C::La8 => "8-bit grey+alpha",
        C::Rgb8 => "8-bit RGB",
        C::Rgba8 => "8-bit RGBA",
        C::L16 => "16-bit grey",
        C::La16 => "16-bit grey+alpha",
        C::Rgb16 => "16-bit RGB",
        C::Rgba16 => "16-bit RGBA",
        C::Rgb32F => "32-bit float RGB",
        C::Rgba32F => "32-bit float RGBA",
        _ => "an unsupported colour type",
    }
}

pub(crate) fn decode_image(path: &Path) -> Result<image::DynamicImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    image::load_from_memory(&bytes).map_err(|e| Error::parse(path, "image", e.to_string()))
}

fn encode_png(path: &Path, img: image::DynamicImage) -> Result<()> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png).map_err(|e| Error::parse(path, "PNG encoding", e.to_string()))?;
    write_file(path, buf.get_ref())
}

/// (width, height) in px of an image file, from its header only: to check that depth and masks match the rgb.
pub fn image_size_px(path: impl AsRef<Path>) -> Result<(u32, u32)> {
    let path = path.as_ref();
    let r = image::ImageReader::open(path).map_err(|e| Error::io(path, e))?;
    let r = r.with_guessed_format().map_err(|e| Error::io(path, e))?;
    r.into_dimensions().map_err(|e| Error::parse(path, "image", e.to_string()))
}

/// Reads an rgb/ or gray/ image (PNG or JPEG, any colour type) as RGB8; grey is replicated to three channels.
pub fn read_rgb(path: impl AsRef<Path>) -> Result<image::RgbImage> {
    Ok(decode_image(path.as_ref())?.to_rgb8())
}

/// Writes an RGB8 image as PNG.
pub fn write_rgb_png(path: impl AsRef<Path>, img: &image::RgbImage) -> Result<()> {
    encode_png(path.as_ref(), image::DynamicImage::ImageRgb8(img.clone()))
}

/// Reads a 16-bit single-channel depth PNG and multiplies by `depth_scale` to get mm (0 stays 0 = no
/// measurement). Any other format (8-bit, RGB, …) is an error naming the file.
pub fn read_depth_mm(path: impl AsRef<Path>, depth_scale: f64) -> Result<DepthImage> {
    let path = path.as_ref();
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(Error::invalid(
            format!("depth_scale for {}", path.display()),
            format!("must be finite and > 0, got {depth_scale}"),
        ));
    }
    let img = decode_image(path)?;
    let image::DynamicImage::ImageLuma16(buf) = img else {
        return Err(Error::parse(
            path,
            "depth",
            format!("expected a 16-bit grey PNG, got {}", color_name(img.color())),
        ));
    };
    let (w, h) = buf.dimensions();
    let depth_mm = buf.into_raw().into_iter().map(|d| (d as f64 * depth_scale) as f32).collect();
    DepthImage::new(w, h, depth_mm)
}

/// Writes depth in mm as a 16-bit grey PNG storing round(mm / depth_scale). 0 stays 0 (no measurement).
/// Values that are negative, non-finite, or above 65535 after scaling and rounding are an **error** naming the
/// pixel (not silently saturated: a clipped depth would pass for a real measurement).
pub fn write_depth_png(path: impl AsRef<Path>, depth: &DepthImage, depth_scale: f64) -> Result<()> {
    let path = path.as_ref();
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(Error::invalid(
            format!("depth_scale for {}", path.display()),
            format!("must be finite and > 0, got {depth_scale}"),
        ));
    }
    let (w, h) = depth.size_px();
    if depth.depth_mm.len() != w as usize * h as usize {
        return Err(Error::shape("depth image", &[h as usize, w as usize], &[depth.depth_mm.len()]));
    }
    let mut raw = Vec::with_capacity(depth.depth_mm.len());
    for (i, &d) in depth.depth_mm.iter().enumerate() {
        let q = (d as f64 / depth_scale).round();
        if !d.is_finite() || d < 0.0 || q > 65535.0 {
            let (u, v) = (i % w as usize, i / w as usize);
            return Err(Error::invalid(
                format!("depth for {}", path.display()),
                format!(
                    "pixel (u={u}, v={v}) = {d} mm is not storable as a 16-bit value with depth_scale {depth_scale} \
                     (range 0..={} mm)",
                    65535.0 * depth_scale
                ),
            ));
        }
        raw.push(q as u16);
    }
    let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, raw)
        .ok_or_else(|| Error::shape("depth image", &[h as usize, w as usize], &[depth.depth_mm.len()]))?;
    encode_png(path, image::DynamicImage::ImageLuma16(buf))
}

/// Reads a mask PNG (8-bit grey, or 1/2/4-bit grey which the decoder expands); nonzero = inside.
pub fn read_mask(path: impl AsRef<Path>) -> Result<Mask> {
    let path = path.as_ref();
    let img = decode_image(path)?;
    let image::DynamicImage::ImageLuma8(buf) = img else {
        return Err(Error::parse(path, "mask", format!("expected an 8-bit grey PNG, got {}", color_name(img.color()))));
    };
    let (w, h) = buf.dimensions();
    Mask::new(w, h, buf.into_raw().into_iter().map(|x| x != 0).collect())
}

/// Writes a mask as an 8-bit grey PNG with 255 inside and 0 outside (as the toolkit does).
pub fn write_mask_png(path: impl AsRef<Path>, mask: &Mask) -> Result<()> {
    let path = path.as_ref();
    let (w, h) = mask.size_px();
    let raw: Vec<u8> = mask.data.iter().map(|&b| if b { 255 } else { 0 }).collect();
    let n = raw.len();
    let buf =
        image::GrayImage::from_raw(w, h, raw).ok_or_else(|| Error::shape("mask", &[h as usize, w as usize], &[n]))?;
    encode_png(path, image::DynamicImage::ImageLuma8(buf))
}

// ---------------------------------------------------------------------------------------------------------------
// Paths

/// `SCENE/depth/IMID.png`.
pub fn depth_path(scene_dir: impl AsRef<Path>, im_id: u32) -> PathBuf {
    scene_dir.as_ref().join("depth").join(format!("{im_id:06}.png"))
}

/// `SCENE/mask_visib/IMID_GTID.png` (visible part) or `SCENE/mask/IMID_GTID.png` (whole silhouette).
pub fn mask_path(scene_dir: impl AsRef<Path>, im_id: u32, gt_id: usize, visib: bool) -> PathBuf {
    let sub = if visib { "mask_visib" } else { "mask" };
    scene_dir.as_ref().join(sub).join(format!("{im_id:06}_{gt_id:06}.png"))
}

/// The colour image of `im_id`: the first of rgb/IMID.png, rgb/IMID.jpg, gray/IMID.png, gray/IMID.jpg that exists.
pub fn rgb_path(scene_dir: impl AsRef<Path>, im_id: u32) -> Result<PathBuf> {
    let d = scene_dir.as_ref();
    for sub in ["rgb", "gray"] {
        for ext in ["png", "jpg"] {
            let p = d.join(sub).join(format!("{im_id:06}.{ext}"));
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    let p = d.join("rgb").join(format!("{im_id:06}.png"));
    Err(Error::io(
        p,
        std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("no rgb/ or gray/ image (.png or .jpg) for image {im_id}"),
        ),
    ))
}
