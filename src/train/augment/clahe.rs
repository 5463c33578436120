//! albumentations' `CLAHE`: OpenCV's contrast-limited adaptive histogram equalisation (clahe.cpp) on the L
//! channel of `COLOR_RGB2LAB`, 8 × 8 tiles.
//!
//! When the size is not a multiple of the grid, OpenCV pads the bottom and right with `BORDER_REFLECT_101` for
//! the histograms, by `8 − size % 8` in both directions (a full 8 in a direction that divides evenly). Each
//! tile's histogram is clipped at `max(1, ⌊clip·area/256⌋)`, the excess spread evenly with the remainder on every
//! `⌊256/remainder⌋`-th bin, and the cumulative sum scaled by 255/area; pixels interpolate the four nearest
//! tile LUTs bilinearly in f32.

use super::lab::{lab_to_rgb, rgb_to_lab};
use super::{reflect101, sat_u8_f32};
use image::RgbImage;

/// `cv2.createCLAHE(clip_limit, (tiles_x, tiles_y)).apply(src)` on a `w × h` uint8 plane.
pub fn clahe_gray(src: &[u8], w: usize, h: usize, clip_limit: f64, tiles: (usize, usize)) -> Vec<u8> {
    assert_eq!(src.len(), w * h, "CLAHE input is not {w}×{h}");
    let (tx_n, ty_n) = tiles;
    let (ext_w, ext_h) =
        if w % tx_n == 0 && h % ty_n == 0 { (w, h) } else { (w + tx_n - w % tx_n, h + ty_n - h % ty_n) };
    let (tile_w, tile_h) = (ext_w / tx_n, ext_h / ty_n);
    let area = tile_w * tile_h;
    let lut_scale = 255.0f32 / area as f32;
    let clip = if clip_limit > 0.0 { ((clip_limit * area as f64 / 256.0) as i64).max(1) } else { 0 };
    let mut luts = vec![[0u8; 256]; tx_n * ty_n];
    for (k, lut) in luts.iter_mut().enumerate() {
        let (ty, tx) = (k / tx_n, k % tx_n);
        let mut hist = [0i64; 256];
        for yy in ty * tile_h..(ty + 1) * tile_h {
            let sy = reflect101(yy as i64, h);
            for xx in tx * tile_w..(tx + 1) * tile_w {
                hist[src[sy * w + reflect101(xx as i64, w)] as usize] += 1;
            }
        }
        if clip > 0 {
            clip_histogram(&mut hist, clip);
        }
        let mut sum = 0i64;
        for (l, &c) in lut.iter_mut().zip(&hist) {
            sum += c;
            *l = sat_u8_f32(sum as f32 * lut_scale);
        }
    }
    interpolate(src, w, h, &luts, (tx_n, ty_n), (tile_w, tile_h))
}

/// Clip at `clip` and redistribute the excess as OpenCV does.
fn clip_histogram(hist: &mut [i64; 256], clip: i64) {
    let mut clipped = 0;
    for c in hist.iter_mut() {
        if *c > clip {
            clipped += *c - clip;
            *c = clip;
        }
    }
    let batch = clipped / 256;
    let mut residual = clipped - batch * 256;
    for c in hist.iter_mut() {
        *c += batch;
    }
    if residual != 0 {
        let step = (256 / residual).max(1) as usize;
        let mut i = 0;
        while i < 256 && residual > 0 {
            hist[i] += 1;
            i += step;
            residual -= 1;
        }
    }
}

/// Bilinear blend of the four tile LUTs around each pixel (tile centres at (t + ½)·size).
fn interpolate(
    src: &[u8],
    w: usize,
    h: usize,
    luts: &[[u8; 256]],
    (tx_n, ty_n): (usize, usize),
    (tile_w, tile_h): (usize, usize),
) -> Vec<u8> {
    let inv_tw = 1.0f32 / tile_w as f32;
    let inv_th = 1.0f32 / tile_h as f32;
    let cols: Vec<(usize, usize, f32, f32)> = (0..w)
        .map(|x| {
            let txf = x as f32 * inv_tw - 0.5;
            let tx1 = txf.floor() as i64;
            let xa = txf - tx1 as f32;
            (tx1.max(0) as usize, (tx1 + 1).min(tx_n as i64 - 1) as usize, xa, 1.0 - xa)
        })
        .collect();
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        let tyf = y as f32 * inv_th - 0.5;
        let ty1 = tyf.floor() as i64;
        let ya = tyf - ty1 as f32;
        let ya1 = 1.0 - ya;
        let plane1 = ty1.max(0) as usize * tx_n;
        let plane2 = (ty1 + 1).min(ty_n as i64 - 1) as usize * tx_n;
        for (x, &(tx1, tx2, xa, xa1)) in cols.iter().enumerate() {
            let v = src[y * w + x] as usize;
            let top = luts[plane1 + tx1][v] as f32 * xa1 + luts[plane1 + tx2][v] as f32 * xa;
            let bottom = luts[plane2 + tx1][v] as f32 * xa1 + luts[plane2 + tx2][v] as f32 * xa;
            out[y * w + x] = sat_u8_f32(top * ya1 + bottom * ya);
        }
    }
    out
}

/// albumentations' `F.clahe` on RGB: `RGB2LAB`, CLAHE (8 × 8 tiles) on L, `LAB2RGB`.
pub fn clahe_rgb(img: &mut RgbImage, clip_limit: f64) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut lab: Vec<[u8; 3]> = img.pixels().map(|p| rgb_to_lab(p[0], p[1], p[2])).collect();
    let l: Vec<u8> = lab.iter().map(|p| p[0]).collect();
    let l_eq = clahe_gray(&l, w, h, clip_limit, (8, 8));
    for (p, &le) in lab.iter_mut().zip(&l_eq) {
        p[0] = le;
    }
    for (dst, p) in img.pixels_mut().zip(&lab) {
        dst.0 = lab_to_rgb(p[0], p[1], p[2]);
    }
}
