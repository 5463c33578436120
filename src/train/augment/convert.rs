//! OpenCV colour conversions the augmentations need, with OpenCV's arithmetic: RGB→grey and RGB↔HSV on
//! uint8 (H in [0, 180)), RGB↔HLS on f32 (H in degrees). CIE Lab is in [`super::lab`].

use super::sat_u8_f32;
use std::sync::OnceLock;

/// `COLOR_RGB2GRAY` on uint8 with OpenCV 4+'s 15-bit weights: `(9798·R + 19235·G + 3735·B + 2¹⁴) >> 15` (the
/// older 14-bit 4899/9617/1868 differ on 43864 of the 2²⁴ colours).
#[inline]
pub fn rgb_to_gray(r: u8, g: u8, b: u8) -> u8 {
    ((r as u32 * 9798 + g as u32 * 19235 + b as u32 * 3735 + (1 << 14)) >> 15) as u8
}

/// `RGB2HSV_b`'s reciprocal tables (hsv_shift 12): `sdiv[v] = round(255·2¹²/v)`, `hdiv[d] = round(180·2¹²/(6d))`.
fn hsv_tables() -> &'static ([i32; 256], [i32; 256]) {
    static T: OnceLock<([i32; 256], [i32; 256])> = OnceLock::new();
    T.get_or_init(|| {
        let (mut sdiv, mut hdiv) = ([0i32; 256], [0i32; 256]);
        for i in 1..256 {
            sdiv[i] = ((255 << 12) as f64 / i as f64).round_ties_even() as i32;
            hdiv[i] = ((180 << 12) as f64 / (6.0 * i as f64)).round_ties_even() as i32;
        }
        (sdiv, hdiv)
    })
}

/// `COLOR_RGB2HSV` on uint8 (integer, identical in OpenCV's scalar and SIMD paths): H ∈ [0, 180), S, V ∈ [0, 255].
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> [u8; 3] {
    let (sdiv, hdiv) = hsv_tables();
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let v = r.max(g).max(b);
    let diff = v - r.min(g).min(b);
    let vr = if v == r { -1 } else { 0 };
    let vg = if v == g { -1 } else { 0 };
    let s = (diff * sdiv[v as usize] + (1 << 11)) >> 12;
    let mut h = (vr & (g - b)) + (!vr & ((vg & (b - r + 2 * diff)) + (!vg & (r - g + 4 * diff))));
    h = (h * hdiv[diff as usize] + (1 << 11)) >> 12;
    if h < 0 {
        h += 180;
    }
    [h.clamp(0, 255) as u8, s as u8, v as u8]
}

/// Pixels per SIMD block in `HSV2RGB_b` on an AVX2 build (4 vectors of 8 floats); the rest of a row takes
/// the scalar path.
pub const HSV2RGB_SIMD_BLOCK_PX: usize = 32;

/// `COLOR_HSV2RGB` on one uint8 row as OpenCV converts it: whole blocks of [`HSV2RGB_SIMD_BLOCK_PX`] pixels by the
/// vector formula, which truncates ×255, the tail by the scalar one, which rounds. `hsv` and `rgb` are
/// interleaved and of equal length.
pub fn hsv_to_rgb_row(hsv: &[u8], rgb: &mut [u8]) {
    assert_eq!(hsv.len(), rgb.len(), "HSV and RGB rows differ in length");
    let n = hsv.len() / 3;
    let simd_px = n / HSV2RGB_SIMD_BLOCK_PX * HSV2RGB_SIMD_BLOCK_PX;
    for i in 0..n {
        let px = [hsv[3 * i], hsv[3 * i + 1], hsv[3 * i + 2]];
        let out = if i < simd_px { hsv_to_rgb_simd(px) } else { hsv_to_rgb_native(px) };
        rgb[3 * i..3 * i + 3].copy_from_slice(&out);
    }
}

const HSV_HSCALE: f32 = 6.0 / 180.0;
const INV255: f32 = 1.0 / 255.0;

/// The four HSV sector values. GCC contracts `1 − s·h` into one fused multiply-add in the AVX2+FMA build, in
/// both the vector and the scalar code; without it 2992 of the 2²⁴ inputs differ from OpenCV by one level.
#[inline]
fn hsv_tab(s: f32, v: f32, hf: f32) -> [f32; 4] {
    [v, v * (1.0 - s), v * (-s).mul_add(hf, 1.0), v * (-s).mul_add(1.0 - hf, 1.0)]
}

/// `HSV2RGB_simd` (and ×255 with `v_trunc`) for one pixel.
pub fn hsv_to_rgb_simd(px: [u8; 3]) -> [u8; 3] {
    let h = px[0] as f32 * HSV_HSCALE;
    let s = px[1] as f32 * INV255;
    let v = px[2] as f32 * INV255;
    let pre = h.trunc();
    let hf = h - pre;
    let tab = hsv_tab(s, v, hf);
    let sector = pre - (pre * (1.0f32 / 6.0)).trunc() * 6.0;
    let b = if sector < 2.0 {
        tab[1]
    } else if sector == 2.0 {
        tab[3]
    } else if sector <= 4.0 {
        tab[0]
    } else {
        tab[2]
    };
    let g = if sector < 1.0 {
        tab[3]
    } else if sector <= 2.0 {
        tab[0]
    } else if sector == 3.0 {
        tab[2]
    } else {
        tab[1]
    };
    let r = if sector < 1.0 {
        tab[0]
    } else if sector == 1.0 {
        tab[2]
    } else if sector <= 3.0 {
        tab[1]
    } else if sector == 4.0 {
        tab[3]
    } else {
        tab[0]
    };
    let t = |x: f32| (x * 255.0).trunc().clamp(0.0, 255.0) as u8;
    [t(r), t(g), t(b)]
}

/// `HSV2RGB_native` (and `saturate_cast` of ×255, which rounds) for one pixel.
pub fn hsv_to_rgb_native(px: [u8; 3]) -> [u8; 3] {
    let s = px[1] as f32 * INV255;
    let v = px[2] as f32 * INV255;
    let (r, g, b) = if s == 0.0 {
        (v, v, v)
    } else {
        const SECTOR: [[usize; 3]; 6] = [[1, 3, 0], [1, 0, 2], [3, 0, 1], [0, 2, 1], [0, 1, 3], [2, 1, 0]];
        let mut h = (px[0] as f32 * HSV_HSCALE) % 6.0;
        let mut sector = h.floor() as i64;
        h -= sector as f32;
        if !(0..6).contains(&sector) {
            sector = 0;
            h = 0.0;
        }
        let tab = hsv_tab(s, v, h);
        let d = SECTOR[sector as usize];
        (tab[d[2]], tab[d[1]], tab[d[0]])
    };
    [sat_u8_f32(r * 255.0), sat_u8_f32(g * 255.0), sat_u8_f32(b * 255.0)]
}

/// Lanes of the float HLS conversions on an AVX2 build. A row of at least this many pixels goes through the
/// vector formula entirely (OpenCV re-runs the last full vector for the tail); a shorter row is scalar.
pub const HLS_SIMD_PX: usize = 8;

/// `COLOR_RGB2HLS` on one f32 row (values in [0, 1]) as OpenCV converts it, see [`HLS_SIMD_PX`]. H in degrees
/// [0, 360), L, S in [0, 1].
pub fn rgb_to_hls_row(rgb: &[[f32; 3]], hls: &mut [[f32; 3]]) {
    let simd = rgb.len() >= HLS_SIMD_PX;
    for (s, d) in rgb.iter().zip(hls.iter_mut()) {
        *d = if simd { rgb_to_hls_simd(*s) } else { rgb_to_hls(*s) };
    }
}

/// `COLOR_HLS2RGB` on one f32 row, split like [`rgb_to_hls_row`].
pub fn hls_to_rgb_row(hls: &[[f32; 3]], rgb: &mut [[f32; 3]]) {
    let simd = hls.len() >= HLS_SIMD_PX;
    for (s, d) in hls.iter().zip(rgb.iter_mut()) {
        *d = if simd { hls_to_rgb_simd(*s) } else { hls_to_rgb(*s) };
    }
}

/// `RGB2HLS_f::process` (the vector formula; `v_muladd` is a fused multiply-add) for one pixel.
pub fn rgb_to_hls_simd(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb;
    let vmax = r.max(g).max(b);
    let vmin = r.min(g).min(b);
    let diff = vmax - vmin;
    let msum = vmax + vmin;
    let l = msum * 0.5;
    if diff <= f32::EPSILON {
        return [0.0, l, 0.0];
    }
    let s = diff / if l < 0.5 { msum } else { 2.0 - msum };
    let (h, part) = if vmax == r {
        (g - b, if g < b { 360.0 } else { 0.0 })
    } else if vmax == g {
        (b - r, 120.0)
    } else {
        (r - g, 240.0)
    };
    [h.mul_add(60.0 / diff, part), l, s]
}

/// `HLS2RGB_f::process` (the vector formula, with the products GCC fuses into the sums) for one pixel.
pub fn hls_to_rgb_simd(hls: [f32; 3]) -> [f32; 3] {
    let [h, l, s] = hls;
    let ls = l * s;
    let e0 = if l <= 0.5 { ls } else { s - ls };
    let hs_raw = h * (6.0f32 / 360.0);
    let pre = hs_raw.trunc();
    let hs = hs_raw - pre;
    let sector = pre - 6.0 * (hs_raw * (1.0f32 / 6.0)).trunc();
    let e1 = hs + hs;
    let tab0 = l + e0;
    let tab1 = l - e0;
    let tab2 = (-e0).mul_add(e1, l + e0);
    let tab3 = e0.mul_add(e1, l - e0);
    let b = if sector < 2.0 {
        tab1
    } else if sector <= 2.0 {
        tab3
    } else if sector <= 4.0 {
        tab0
    } else {
        tab2
    };
    let g = if sector < 1.0 {
        tab3
    } else if sector <= 2.0 {
        tab0
    } else if sector < 4.0 {
        tab2
    } else {
        tab1
    };
    let r = if sector < 1.0 {
        tab0
    } else if sector < 2.0 {
        tab2
    } else if sector < 4.0 {
        tab1
    } else if sector <= 4.0 {
        tab3
    } else {
        tab0
    };
    [r, g, b]
}

/// `COLOR_RGB2HLS` on f32 in [0, 1], OpenCV's scalar formula (the `x·y + c` sums fused, as compiled):
/// H in degrees [0, 360), L, S in [0, 1].
pub fn rgb_to_hls(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb;
    let vmax = r.max(g).max(b);
    let vmin = r.min(g).min(b);
    let mut diff = vmax - vmin;
    let l = (vmax + vmin) * 0.5;
    let (mut h, mut s) = (0.0f32, 0.0f32);
    if diff > f32::EPSILON {
        s = if l < 0.5 { diff / (vmax + vmin) } else { diff / (2.0 - vmax - vmin) };
        diff = 60.0 / diff;
        h = if vmax == r {
            (g - b) * diff
        } else if vmax == g {
            (b - r).mul_add(diff, 120.0)
        } else {
            (r - g).mul_add(diff, 240.0)
        };
        if h < 0.0 {
            h += 360.0;
        }
    }
    [h, l, s]
}

/// `COLOR_HLS2RGB` on f32, OpenCV's scalar formula (sums of products fused, as compiled), H in degrees, any
/// value (wrapped into [0, 360)).
pub fn hls_to_rgb(hls: [f32; 3]) -> [f32; 3] {
    let [h, l, s] = hls;
    if s == 0.0 {
        return [l, l, l];
    }
    const SECTOR: [[usize; 3]; 6] = [[1, 3, 0], [1, 0, 2], [3, 0, 1], [0, 2, 1], [0, 1, 3], [2, 1, 0]];
    let p2 = if l <= 0.5 { l * (1.0 + s) } else { (-l).mul_add(s, l + s) };
    let p1 = 2.0 * l - p2;
    let mut h = h * (6.0f32 / 360.0);
    while h < 0.0 {
        h += 6.0;
    }
    while h >= 6.0 {
        h -= 6.0;
    }
    let sector = (h.floor() as usize).min(5);
    h -= sector as f32;
    let tab = [p2, p1, (p2 - p1).mul_add(1.0 - h, p1), (p2 - p1).mul_add(h, p1)];
    let d = SECTOR[sector];
    [tab[d[2]], tab[d[1]], tab[d[0]]]
}
