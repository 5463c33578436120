//! OpenCV's bit-exact uint8 CIE L*a*b* conversions (`RGB2Lab_b`, `Lab2RGBinteger` in color_lab.cpp): sRGB
//! gamma and cube-root tables in fixed point, D65 white, L scaled to [0, 255] and a, b offset by 128.
//!
//! The tables are built once, the way OpenCV builds them with its softfloat types: f32 arithmetic where OpenCV
//! uses `softfloat`, f64 where it uses `softdouble`. The cube root is OpenCV's own (`f32_cbrt`, which truncates
//! and so differs from a correctly rounded one in table entry 324); pow comes from std, and OpenCV's softdouble
//! pow agrees with it after the rounding to f32 on every entry (checked over all 2²⁴ colours).

use std::sync::OnceLock;

/// sRGB → XYZ (D65), rows X, Y, Z, columns R, G, B: OpenCV's `sRGB2XYZ_D65` bit patterns.
const SRGB2XYZ: [u64; 9] = [
    0x3fda65a14488c60d,
    0x3fd6e297396d0918,
    0x3fc71819d2391d58,
    0x3fcb38cda6e75ff6,
    0x3fe6e297396d0918,
    0x3fb279aae6c8f755,
    0x3f93cc4ac6cdaf4b,
    0x3fbe836eb4e98138,
    0x3fee68427418d691,
];
/// XYZ → sRGB, rows R, G, B, columns X, Y, Z: OpenCV's `XYZ2sRGB_D65`.
const XYZ2SRGB: [u64; 9] = [
    0x4009ec804102ff8f,
    0xbff8982a9930be0e,
    0xbfdfe7ff583a53b9,
    0xbfef042528ae74f3,
    0x3ffe040f23897204,
    0x3fa546d3f9e7b80b,
    0x3fac7de5082cf52c,
    0xbfca1e14bdfd2631,
    0x3ff0eabef06b3786,
];
/// D65 white point (X, Y, Z).
const D65: [u64; 3] = [0x3fee6a22b3892ee8, 0x3ff0000000000000, 0x3ff16b8950763a19];

const LAB_SHIFT: i32 = 12;
const LAB_SHIFT2: i32 = 15;
const LUT_BASE: i32 = 1 << 14;
const MIN_AB: i32 = -8145;
const INV_GAMMA_TAB: usize = 1 << 12;
const CBRT_TAB: usize = 256 * 3 / 2 * 8;

struct Tables {
    gamma: [u16; 256],
    inv_gamma: Vec<u16>,
    cbrt: Vec<u16>,
    /// L → (y, f(y)) in LUT_BASE units.
    l_to_yf: [(i32, i32); 256],
    ab_to_xz: Vec<i32>,
    /// RGB → XYZ/white in 2¹² units, rows X, Y, Z.
    to_xyz: [[i32; 3]; 3],
    /// XYZ·white → RGB in 2¹² units, rows R, G, B.
    to_rgb: [[i32; 3]; 3],
}

fn f(bits: u64) -> f64 {
    f64::from_bits(bits)
}

/// OpenCV's `applyGamma` (sRGB decode) on a softfloat, evaluated in softdouble.
fn apply_gamma(x: f32) -> f32 {
    let xd = x as f64;
    let xs = 11.0 / 200.0;
    (if xd <= 809.0 / 20000.0 { xd / (323.0 / 25.0) } else { ((xd + xs) / (1.0 + xs)).powf(12.0 / 5.0) }) as f32
}

/// OpenCV's `applyInvGamma` (sRGB encode).
fn apply_inv_gamma(x: f32) -> f32 {
    let xd = x as f64;
    let xs = 11.0 / 200.0;
    (if xd <= 7827.0 / 2500000.0 { xd * (323.0 / 25.0) } else { xd.powf(1.0 / (12.0 / 5.0)) * (1.0 + xs) - xs }) as f32
}

/// OpenCV's softfloat `f32_cbrt` (Turkowski's quartic rational approximation in f64 on the mantissa scaled
/// to [⅛, 1), the result's mantissa truncated to 23 bits) for finite x.
pub fn opencv_cbrt(x: f32) -> f32 {
    let bits = x.to_bits();
    if bits & 0x7fff_ffff == 0 {
        return 0.0;
    }
    let sign = bits >> 31;
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut shx = e % 3;
    shx -= if shx >= 0 { 3 } else { 0 };
    let ex = (e - shx) / 3 - 1;
    let fr = f64::from_bits((((shx + 1023) as u64) << 52) | (((bits & 0x7f_ffff) as u64) << 29));
    let num = (((45.2548339756803 * fr + 192.2798368355061) * fr + 119.16548242855816) * fr + 13.432501390862399) * fr
        + 0.16361612265857542;
    let den = (((14.808840932191346 * fr + 151.97140510444356) * fr + 168.52544141015682) * fr + 33.99059413502156)
        * fr
        + 1.0;
    let frac = ((num / den).to_bits() & 0xf_ffff_ffff_ffff) >> 29;
    f32::from_bits((sign << 31) | (((ex + 127) as u32) << 23) | frac as u32)
}

fn round_i32(v: f32) -> i32 {
    v.round_ties_even() as i32
}

fn tables() -> &'static Tables {
    static T: OnceLock<Tables> = OnceLock::new();
    T.get_or_init(build_tables)
}

fn build_tables() -> Tables {
    let f255 = 255.0f32;
    let mut gamma = [0u16; 256];
    for (i, g) in gamma.iter_mut().enumerate() {
        *g = round_i32(2040.0f32 * apply_gamma(i as f32 / f255)) as u16;
    }
    let inv_scale = 1.0f32 / INV_GAMMA_TAB as f32;
    let inv_gamma =
        (0..INV_GAMMA_TAB).map(|i| round_i32(f255 * apply_inv_gamma(inv_scale * i as f32)) as u16).collect();
    let lthresh = 216.0f32 / 24389.0;
    let lscale = 841.0f32 / 108.0;
    let lbias = 16.0f32 / 116.0;
    let cb_scale = 1.0f32 / (f255 * 8.0);
    let cbrt = (0..CBRT_TAB)
        .map(|i| {
            let x = cb_scale * i as f32;
            let v = if x < lthresh { x.mul_add(lscale, lbias) } else { opencv_cbrt(x) };
            round_i32(32768.0f32 * v) as u16
        })
        .collect();
    let mut l_to_yf = [(0, 0); 256];
    for (i, e) in l_to_yf.iter_mut().enumerate() {
        let i32_ = i as i32;
        *e = if i <= 20 {
            let y = round_i32((i32_ * LUT_BASE * 20 * 9) as f32 / (17 * 29 * 29 * 29) as f32);
            let ify = round_i32(LUT_BASE as f32 * (16.0f32 / 116.0 + (i32_ * 5) as f32 / (3 * 17 * 29) as f32));
            (y, ify)
        } else {
            let fy = (i32_ * 100 * LUT_BASE) as f32 / (255 * 116) as f32 + (16 * LUT_BASE) as f32 / 116.0;
            (round_i32(fy * fy * fy / (LUT_BASE as f32 * LUT_BASE as f32)), round_i32(fy))
        };
    }
    let ab_to_xz = (MIN_AB..LUT_BASE * 9 / 4 + MIN_AB)
        .map(|i| {
            if i <= 3390 {
                i * 108 / 841 - LUT_BASE * 16 / 116 * 108 / 841
            } else {
                ((i as i64 * i as i64 / LUT_BASE as i64 * i as i64) / LUT_BASE as i64) as i32
            }
        })
        .collect();
    let lshift = (1 << LAB_SHIFT) as f64;
    let mut to_xyz = [[0i32; 3]; 3];
    let mut to_rgb = [[0i32; 3]; 3];
    for i in 0..3 {
        for k in 0..3 {
            to_xyz[i][k] = (lshift * f(SRGB2XYZ[i * 3 + k]) / f(D65[i])).round_ties_even() as i32;
            // row k (R, G, B), column i (X, Y, Z): cvRound(lshift·c·white[i])
            to_rgb[k][i] = (lshift * f(XYZ2SRGB[k * 3 + i]) * f(D65[i])).round_ties_even() as i32;
        }
    }
    Tables { gamma, inv_gamma, cbrt, l_to_yf, ab_to_xz, to_xyz, to_rgb }
}

/// `CV_DESCALE(x, n)`: add half, arithmetic shift.
#[inline]
fn descale(x: i32, n: i32) -> i32 {
    (x + (1 << (n - 1))) >> n
}

/// `COLOR_RGB2LAB` on uint8.
pub fn rgb_to_lab(r: u8, g: u8, b: u8) -> [u8; 3] {
    let t = tables();
    let rgb = [t.gamma[r as usize] as i32, t.gamma[g as usize] as i32, t.gamma[b as usize] as i32];
    let fxyz: [i32; 3] = std::array::from_fn(|i| {
        let c = &t.to_xyz[i];
        t.cbrt[descale(rgb[0] * c[0] + rgb[1] * c[1] + rgb[2] * c[2], LAB_SHIFT) as usize] as i32
    });
    let l_scale = (116 * 255 + 50) / 100;
    let l_shift = -((16 * 255 * (1 << LAB_SHIFT2) + 50) / 100);
    let l = descale(l_scale * fxyz[1] + l_shift, LAB_SHIFT2);
    let a = descale(500 * (fxyz[0] - fxyz[1]) + 128 * (1 << LAB_SHIFT2), LAB_SHIFT2);
    let bb = descale(200 * (fxyz[1] - fxyz[2]) + 128 * (1 << LAB_SHIFT2), LAB_SHIFT2);
    [l.clamp(0, 255) as u8, a.clamp(0, 255) as u8, bb.clamp(0, 255) as u8]
}

/// `COLOR_LAB2RGB` on uint8 (OpenCV's integer path).
pub fn lab_to_rgb(l: u8, a: u8, b: u8) -> [u8; 3] {
    let t = tables();
    let (y, ify) = t.l_to_yf[l as usize];
    let adiv = ((5 * a as i32 * 53687 + (1 << 7)) >> 13) - 128 * LUT_BASE / 500;
    let bdiv = ((b as i32 * 41943 + (1 << 4)) >> 9) - 128 * LUT_BASE / 200 + 1;
    let x = t.ab_to_xz[(ify + adiv - MIN_AB) as usize];
    let z = t.ab_to_xz[(ify - bdiv - MIN_AB) as usize];
    let shift = LAB_SHIFT + (14 - 12);
    std::array::from_fn(|k| {
        let c = &t.to_rgb[k];
        let v = descale(c[0] * x + c[1] * y + c[2] * z, shift).clamp(0, INV_GAMMA_TAB as i32 - 1);
        t.inv_gamma[v as usize].min(255) as u8
    })
}
