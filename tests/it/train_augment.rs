//! Photometric augmentation (src/train/augment/): each op against hand-computed values, against OpenCV outputs
//! (tests/data/augment/reference.json, made by make_reference.py with opencv-python-headless 5.1 on AVX2), the
//! effective probabilities, determinism and AABB confinement.

use crate::common::{data, seed};
use posemble::rng::CounterRng;
use posemble::train::augment::{self as aug, blur, clahe, color, convert, debayer, dropout, lab, noise, Applied};
use serde_json::Value;
use std::sync::OnceLock;

fn reference() -> &'static Value {
    static R: OnceLock<Value> = OnceLock::new();
    R.get_or_init(|| {
        let p = data("augment/reference.json");
        let s = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        serde_json::from_str(&s).expect("reference.json parses")
    })
}

fn bytes(v: &Value) -> Vec<u8> {
    v.as_array().expect("array").iter().map(|x| x.as_u64().expect("uint") as u8).collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn usize_of(v: &Value, k: &str) -> usize {
    v[k].as_u64().unwrap_or_else(|| panic!("field {k}")) as usize
}

fn rgb(w: usize, h: usize, px: Vec<u8>) -> image::RgbImage {
    image::RgbImage::from_raw(w as u32, h as u32, px).expect("buffer matches size")
}

fn random_image(rng: &mut CounterRng, w: u32, h: u32) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |_, _| {
        image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8])
    })
}

/// Count of positions where a and b differ, with the first mismatch for the message.
fn mismatches(a: &[u8], b: &[u8]) -> (usize, Option<usize>) {
    assert_eq!(a.len(), b.len());
    let bad: Vec<usize> = (0..a.len()).filter(|&i| a[i] != b[i]).collect();
    (bad.len(), bad.first().copied())
}

#[test]
fn blur3_delta_matches_hand_values_with_reflect101_borders() {
    // [1 2 1]/4 separable on a 160 impulse at (2, 2) of a 4×4: at x = 3 reflect-101 sees x = 2 twice, so the
    // border column repeats the centre weight (a clamped border would give 20, not 40).
    let mut img = image::RgbImage::new(4, 4);
    img.put_pixel(2, 2, image::Rgb([160, 160, 160]));
    let out = blur::gaussian_blur(&img, 3, 0.0);
    let want = [[0, 0, 0, 0], [0, 10, 20, 20], [0, 20, 40, 40], [0, 20, 40, 40]];
    for (y, row) in want.iter().enumerate() {
        for (x, &v) in row.iter().enumerate() {
            assert_eq!(out.get_pixel(x as u32, y as u32).0, [v; 3], "pixel ({x}, {y})");
        }
    }
    // rounding is half up: 100/4 · ½ = 12.5 → 13 beside a corner impulse
    let mut img = image::RgbImage::new(4, 4);
    img.put_pixel(0, 0, image::Rgb([100, 100, 100]));
    let out = blur::gaussian_blur(&img, 3, 0.0);
    assert_eq!([out[(0, 0)][0], out[(1, 0)][0], out[(0, 1)][0], out[(1, 1)][0]], [25, 13, 13, 6]);
    assert_eq!(blur::gaussian_blur(&img, 1, 0.0), img, "ksize 1 is the identity");
}

#[test]
fn blur_ksize_draw_is_one_third_identity() {
    let mut rng = CounterRng::new(seed("blur_ksize_draw"), [1, 0, 0]);
    let n = 6000;
    let ones = (0..n).filter(|_| blur::draw_blur_ksize(&mut rng) == 1).count();
    let p = ones as f64 / n as f64;
    assert!((p - 1.0 / 3.0).abs() < 4.0 * (2.0f64 / 9.0 / n as f64).sqrt(), "P(ksize 1) = {p}");
}

#[test]
fn gaussian_kernels_match_the_formula_and_opencv() {
    assert_eq!(blur::gaussian_kernel_q8(3, 0.0), vec![64, 128, 64]);
    for case in reference()["gaussian_kernel"].as_array().unwrap() {
        let (k, sigma) = (usize_of(case, "ksize"), case["sigma"].as_f64().unwrap());
        let ours = blur::gaussian_kernel_f64(k, sigma);
        // independent: exp(−x²/(2σ²)) normalised
        let raw: Vec<f64> =
            (0..k).map(|i| (-((i as f64 - (k / 2) as f64).powi(2)) / (2.0 * sigma * sigma)).exp()).collect();
        let sum: f64 = raw.iter().sum();
        for ((o, cv), r) in ours.iter().zip(floats(&case["kernel"])).zip(&raw) {
            assert!((o - cv).abs() < 1e-15, "k {k}: {o} vs OpenCV {cv}");
            assert!((o - r / sum).abs() < 1e-15, "k {k}: {o} vs formula {}", r / sum);
        }
        let q = blur::gaussian_kernel_q8(k, sigma);
        assert_eq!(q.iter().sum::<u32>(), 256, "k {k}: {q:?}");
        for (i, (&qi, oi)) in q.iter().zip(&ours).enumerate() {
            assert_eq!(qi, q[k - 1 - i], "symmetric");
            assert!((qi as f64 - 256.0 * oi).abs() <= 1.0, "k {k}: q {qi} vs {}", 256.0 * oi);
        }
    }
}

#[test]
fn gaussian_blur_matches_opencv() {
    for case in reference()["gaussian_blur"].as_array().unwrap() {
        let (w, h, k) = (usize_of(case, "w"), usize_of(case, "h"), usize_of(case, "ksize"));
        let out = blur::gaussian_blur(&rgb(w, h, bytes(&case["input"])), k, case["sigma"].as_f64().unwrap());
        assert_eq!(out.as_raw(), &bytes(&case["output"]), "{w}×{h} k {k}");
    }
}

#[test]
fn unsharpen_is_the_formula_and_matches_opencv() {
    let mut rng = CounterRng::new(seed("unsharpen_formula"), [2, 0, 0]);
    let img = random_image(&mut rng, 23, 17);
    for &(k, a) in &[(3, 0.0), (5, 0.8), (7, 1.7)] {
        let mut out = img.clone();
        blur::unsharpen(&mut out, k, a);
        let b = blur::gaussian_blur(&img, k, k as f64 / 3.0);
        for ((&o, &i), &bl) in out.as_raw().iter().zip(img.as_raw()).zip(b.as_raw()) {
            let exact = (1.0 + a) * i as f64 - a * bl as f64;
            let tie = (exact - exact.floor() - 0.5).abs() < 1e-4;
            assert!(tie || o == exact.round().clamp(0.0, 255.0) as u8, "k {k} a {a}: {o} vs {exact}");
        }
    }
    let flat = image::RgbImage::from_pixel(9, 9, image::Rgb([10, 130, 250]));
    let mut out = flat.clone();
    blur::unsharpen(&mut out, 7, 1.9);
    assert_eq!(out, flat, "a flat image has no edge to sharpen");
    for case in reference()["unsharpen"].as_array().unwrap() {
        let (w, h, k) = (usize_of(case, "w"), usize_of(case, "h"), usize_of(case, "ksize"));
        let mut out = rgb(w, h, bytes(&case["input"]));
        blur::unsharpen(&mut out, k, case["strength"].as_f64().unwrap());
        assert_eq!(mismatches(out.as_raw(), &bytes(&case["output"])), (0, None), "k {k}");
    }
}

#[test]
fn demosaic_matches_hand_values_and_opencv() {
    // 3×3 mosaic: the one interior pixel is a B site; everything else copies it
    let s = [0u8, 200, 0, 10, 100, 30, 0, 40, 255];
    let bil = debayer::demosaic_bg(&s, 3, 3, false);
    let ea = debayer::demosaic_bg(&s, 3, 3, true);
    // B = 100; R = (0+0+0+255+2)>>2 = 64; G = (200+40+10+30+2)>>2 = 70, or EA: |10−30| ≤ |40−200| → (10+30+1)>>1
    for p in 0..9 {
        assert_eq!(&bil[3 * p..3 * p + 3], &[100, 70, 64]);
        assert_eq!(&ea[3 * p..3 * p + 3], &[100, 20, 64]);
    }
    for case in reference()["demosaic"].as_array().unwrap() {
        let (w, h) = (usize_of(case, "w"), usize_of(case, "h"));
        let b = bytes(&case["input"]);
        assert_eq!(debayer::demosaic_bg(&b, w, h, false), bytes(&case["bilinear_bgr"]), "BG2BGR {w}×{h}");
        assert_eq!(debayer::demosaic_bg(&b, w, h, true), bytes(&case["edge_aware_bgr"]), "BG2BGR_EA {w}×{h}");
    }
}

#[test]
fn debayer_keeps_a_flat_colour_exactly() {
    let flat = image::RgbImage::from_pixel(7, 6, image::Rgb([200, 31, 97]));
    for perm in [[0, 1, 2], [2, 0, 1], [1, 2, 0], [0, 2, 1]] {
        for ea in [false, true] {
            let mut img = flat.clone();
            debayer::debayer_artefacts(&mut img, perm, ea);
            assert_eq!(img, flat, "perm {perm:?} ea {ea}");
        }
    }
}

#[test]
fn clahe_matches_hand_computed_luts() {
    // 16×16 → 2×2-px tiles (area 4), clip = max(1, ⌊2·4/256⌋) = 1. A flat 100 tile keeps 1 count at 100 and
    // spreads 3 to bins 0, 85, 170 (step ⌊256/3⌋): CDF(100) = 3 → round(3·255/4) = 191.
    let flat = vec![100u8; 256];
    assert!(clahe::clahe_gray(&flat, 16, 16, 2.0, (8, 8)).iter().all(|&v| v == 191));
    // top half 150, bottom 100. LUT₁₅₀[150] = LUT₁₀₀[100] = 191; LUT₁₅₀[100] = round(2·63.75) = 128. Row 8
    // (first 100 row) sits halfway between tile rows 3 and 4: (128 + 191)/2 = 159.5 → 160 (half to even).
    let mut two = vec![150u8; 256];
    two[128..].fill(100);
    let out = clahe::clahe_gray(&two, 16, 16, 2.0, (8, 8));
    for y in 0..16 {
        let want = if y == 8 { 160 } else { 191 };
        assert!(out[y * 16..(y + 1) * 16].iter().all(|&v| v == want), "row {y}: {:?}", &out[y * 16..y * 16 + 16]);
    }
}

#[test]
fn clahe_matches_opencv() {
    for case in reference()["clahe_gray"].as_array().unwrap() {
        let (w, h) = (usize_of(case, "w"), usize_of(case, "h"));
        let out = clahe::clahe_gray(&bytes(&case["input"]), w, h, case["clip"].as_f64().unwrap(), (8, 8));
        assert_eq!(mismatches(&out, &bytes(&case["output"])), (0, None), "{w}×{h} clip {}", case["clip"]);
    }
    for case in reference()["clahe_rgb"].as_array().unwrap() {
        let (w, h) = (usize_of(case, "w"), usize_of(case, "h"));
        let mut img = rgb(w, h, bytes(&case["input"]));
        clahe::clahe_rgb(&mut img, case["clip"].as_f64().unwrap());
        assert_eq!(mismatches(img.as_raw(), &bytes(&case["output"])), (0, None), "RGB {w}×{h}");
    }
}

#[test]
fn colour_conversions_match_opencv() {
    let r = reference();
    let (rgb_in, l) = (bytes(&r["lab"]["rgb"]), bytes(&r["lab"]["rgb_to_lab"]));
    for (p, want) in rgb_in.chunks(3).zip(l.chunks(3)) {
        assert_eq!(&lab::rgb_to_lab(p[0], p[1], p[2]), want, "RGB2LAB {p:?}");
    }
    for (p, want) in bytes(&r["lab"]["lab"]).chunks(3).zip(bytes(&r["lab"]["lab_to_rgb"]).chunks(3)) {
        assert_eq!(&lab::lab_to_rgb(p[0], p[1], p[2]), want, "LAB2RGB {p:?}");
    }
    let hsv = &r["hsv"];
    let rgb_in = bytes(&hsv["rgb"]);
    for ((p, want), g) in rgb_in.chunks(3).zip(bytes(&hsv["rgb_to_hsv"]).chunks(3)).zip(bytes(&hsv["gray"])) {
        assert_eq!(&convert::rgb_to_hsv(p[0], p[1], p[2]), want, "RGB2HSV {p:?}");
        assert_eq!(convert::rgb_to_gray(p[0], p[1], p[2]), g, "RGB2GRAY {p:?}");
    }
    let (w, src, want) = (usize_of(hsv, "hsv_w"), bytes(&hsv["hsv"]), bytes(&hsv["hsv_to_rgb"]));
    for (row, want_row) in src.chunks(w * 3).zip(want.chunks(w * 3)) {
        let mut out = vec![0u8; row.len()];
        convert::hsv_to_rgb_row(row, &mut out);
        assert_eq!(out, want_row, "HSV2RGB row of {w} (32 SIMD px + scalar tail)");
    }
    // HLS in f32, one row of 150 px: all through OpenCV's 8-lane vector formula (the tail re-runs a vector)
    let hls = &r["hls"];
    let inv255 = (1.0f64 / 255.0) as f32;
    let px = |v: &[f64]| -> Vec<[f32; 3]> { v.chunks(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect() };
    let src: Vec<[f32; 3]> = bytes(&hls["rgb"]).chunks(3).map(|c| [0, 1, 2].map(|k| c[k] as f32 * inv255)).collect();
    let mut got = vec![[0.0f32; 3]; src.len()];
    convert::rgb_to_hls_row(&src, &mut got);
    assert_eq!(got, px(&floats(&hls["rgb_to_hls"])), "RGB2HLS (f32, bit for bit)");
    let mut back = vec![[0.0f32; 3]; src.len()];
    convert::hls_to_rgb_row(&got, &mut back);
    let rt: Vec<u8> = back.iter().flat_map(|p| p.map(|v| (v * 255.0) as u8)).collect();
    assert_eq!(rt, bytes(&hls["round_trip_u8"]), "ISONoise's noiseless round trip");
    let h2 = px(&floats(&hls["hls"]));
    let mut out = vec![[0.0f32; 3]; h2.len()];
    convert::hls_to_rgb_row(&h2, &mut out);
    assert_eq!(out, px(&floats(&hls["hls_to_rgb"])), "HLS2RGB (f32, bit for bit)");
}

#[test]
fn color_jitter_ops_match_hand_formulas_and_opencv() {
    let mut rng = CounterRng::new(seed("color_jitter_identity"), [3, 0, 0]);
    let img = random_image(&mut rng, 19, 7);
    for op in [color::Jitter::Brightness(1.0), color::Jitter::Contrast(1.0), color::Jitter::Saturation(1.0)] {
        let mut out = img.clone();
        op.apply(&mut out);
        assert_eq!(out, img, "{op:?} is the identity");
    }
    let mut out = img.clone();
    color::Jitter::Hue(0.0).apply(&mut out);
    assert_eq!(out, img, "hue 0 is the identity");
    let mut out = img.clone();
    color::brightness(&mut out, 1.13);
    for (&o, &i) in out.as_raw().iter().zip(img.as_raw()) {
        assert_eq!(o, (i as f64 * 1.13).min(255.0) as u8, "brightness is clip(v·b), truncated");
    }
    let mut out = img.clone();
    let g = color::mean_gray(&img);
    color::contrast(&mut out, 0.9);
    for (&o, &i) in out.as_raw().iter().zip(img.as_raw()) {
        assert_eq!(o, (i as f64 * 0.9 + g * 0.1).clamp(0.0, 255.0) as u8, "contrast about the mean grey");
    }
    for case in reference()["color_jitter"].as_array().unwrap() {
        let (w, h, f) = (usize_of(case, "w"), usize_of(case, "h"), case["factor"].as_f64().unwrap());
        let mut out = rgb(w, h, bytes(&case["input"]));
        let op = case["op"].as_str().unwrap();
        match op {
            "brightness" => color::brightness(&mut out, f),
            "contrast" => color::contrast(&mut out, f),
            "saturation" => color::saturation(&mut out, f),
            "hue" => color::hue(&mut out, f),
            other => panic!("unknown op {other}"),
        }
        assert_eq!(mismatches(out.as_raw(), &bytes(&case["output"])), (0, None), "{op} {f}");
    }
}

#[test]
fn coarse_dropout_makes_eight_black_holes_inside() {
    let mut rng = CounterRng::new(seed("coarse_dropout"), [4, 0, 0]);
    for _ in 0..50 {
        let img = image::RgbImage::from_pixel(224, 224, image::Rgb([7, 8, 9]));
        let mut out = img.clone();
        let holes = dropout::coarse_dropout(&mut out, &mut rng);
        assert_eq!(holes.len(), 8);
        for &[x0, y0, x1, y1] in &holes {
            assert!((8..=16).contains(&(x1 - x0)) && (8..=16).contains(&(y1 - y0)), "{:?}", [x0, y0, x1, y1]);
            assert!(x1 <= 224 && y1 <= 224);
        }
        for (x, y, p) in out.enumerate_pixels() {
            let inside = holes.iter().any(|h| x >= h[0] && x < h[2] && y >= h[1] && y < h[3]);
            assert_eq!(p.0, if inside { [0, 0, 0] } else { [7, 8, 9] }, "({x}, {y})");
        }
    }
}

#[test]
fn poisson_sampler_has_the_poisson_moments_and_pmf() {
    use statrs::distribution::{Discrete, Poisson};
    let mut rng = CounterRng::new(seed("poisson_sampler"), [5, 0, 0]);
    let n = 40_000;
    for &lam in &[0.6, 4.0, 12.5, 47.0] {
        let xs: Vec<u64> = (0..n).map(|_| noise::poisson(&mut rng, lam)).collect();
        let mean = xs.iter().sum::<u64>() as f64 / n as f64;
        let var = xs.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        assert!((mean - lam).abs() < 4.0 * (lam / n as f64).sqrt(), "λ {lam}: mean {mean}");
        // sd(sample variance) ≈ sqrt((μ4 − σ⁴)/n) with μ4 = λ(1 + 3λ)
        let sd_var = ((lam * (1.0 + 3.0 * lam) - lam * lam) / n as f64).sqrt();
        assert!((var - lam).abs() < 4.0 * sd_var, "λ {lam}: var {var}");
        let pmf = Poisson::new(lam).unwrap();
        for k in [lam.floor() as u64, lam.floor() as u64 + 2, (lam * 0.6) as u64] {
            let p = pmf.pmf(k);
            let f = xs.iter().filter(|&&x| x == k).count() as f64 / n as f64;
            assert!((f - p).abs() < 4.0 * (p * (1.0 - p) / n as f64).sqrt() + 1e-4, "λ {lam} k {k}: {f} vs {p}");
        }
    }
    assert_eq!(noise::poisson(&mut rng, 0.0), 0);
}

#[test]
fn gauss_noise_adds_the_variance_and_truncates() {
    let mut rng = CounterRng::new(seed("gauss_noise"), [6, 0, 0]);
    let mut img = image::RgbImage::from_pixel(120, 100, image::Rgb([128, 128, 128]));
    noise::gauss_noise(&mut img, 30.0, &mut rng);
    let d: Vec<f64> = img.as_raw().iter().map(|&v| v as f64 - 128.0).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64;
    // truncation toward zero of 128 + z is ⌊128 + z⌋: mean −½, variance 30 + 1/12
    assert!((mean + 0.5).abs() < 4.0 * (30.0 / d.len() as f64).sqrt(), "mean {mean}");
    assert!((var - 30.083).abs() < 1.0, "var {var}");
}

#[test]
fn iso_noise_adds_poisson_luminance_scaled_by_the_region_std() {
    let mut rng = CounterRng::new(seed("iso_noise"), [7, 0, 0]);
    // half black, half white: std(L) = ½, λ = ½·0.2·255 = 25.5. White has 1 − L = 0 and S = 0, so it stays;
    // black becomes grey Poisson(λ) (k/255·255 truncated, so sometimes k − 1).
    let mut img =
        image::RgbImage::from_fn(100, 80, |x, _| if x < 50 { image::Rgb([0; 3]) } else { image::Rgb([255; 3]) });
    noise::iso_noise(&mut img, 0.03, 0.2, &mut rng);
    let black: Vec<f64> = img.enumerate_pixels().filter(|(x, _, _)| *x < 50).map(|(_, _, p)| p[0] as f64).collect();
    assert!(img.enumerate_pixels().all(|(x, _, p)| x < 50 || p.0 == [255; 3]), "white unchanged");
    assert!(img.enumerate_pixels().all(|(_, _, p)| p[0] == p[1] && p[1] == p[2]), "grey stays grey");
    let mean = black.iter().sum::<f64>() / black.len() as f64;
    let var = black.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / black.len() as f64;
    let sd_mean = (25.5 / black.len() as f64).sqrt();
    assert!(mean > 24.5 - 4.0 * sd_mean && mean < 25.5 + 4.0 * sd_mean, "mean {mean}");
    assert!((var - 25.5).abs() < 3.0, "var {var}");
    // a grey ramp: S = 0 makes the hue noise irrelevant, and the luminance noise only ever adds
    let ramp = image::RgbImage::from_fn(16, 16, |x, y| image::Rgb([(x * 16 + y) as u8; 3]));
    let mut out = ramp.clone();
    noise::iso_noise(&mut out, 0.05, 0.5, &mut rng);
    assert!(out.pixels().zip(ramp.pixels()).all(|(o, f)| o[0] >= f[0] && o[0] == o[1]), "L only grows");
    assert!(out != ramp, "λ = std(L)·0.5·255 > 0 changes something");
}

fn z(count: usize, n: usize, p: f64) -> f64 {
    (count as f64 / n as f64 - p) / (p * (1.0 - p) / n as f64).sqrt()
}

#[test]
fn each_op_fires_with_its_effective_probability() {
    let mut rng = CounterRng::new(seed("effective_probabilities"), [8, 0, 0]);
    let n = 4000;
    let base = random_image(&mut rng, 6, 5);
    let mut counts = std::collections::HashMap::<&str, usize>::new();
    let (mut ksize3, mut blurs, mut ea, mut unsharp_k) = (0, 0, 0, [0usize; 3]);
    for i in 0..n {
        let mut r = CounterRng::new(seed("effective_probabilities") ^ 1, [9, i, 0]);
        let mut img = base.clone();
        let mut applied = aug::pre_crop_traced(&mut img, [0, 0, 6, 5], &mut r);
        applied.extend(aug::post_crop_traced(&mut img, &mut r));
        for a in &applied {
            let name = match a {
                Applied::GaussianBlur { ksize, second } => {
                    blurs += 1;
                    ksize3 += (*ksize == 3) as usize;
                    if *second {
                        "blur2"
                    } else {
                        "blur1"
                    }
                }
                Applied::IsoNoise { .. } => "iso",
                Applied::GaussNoise { .. } => "gauss",
                Applied::Debayer { edge_aware, .. } => {
                    ea += *edge_aware as usize;
                    "debayer"
                }
                Applied::Unsharpen { ksize, .. } => {
                    unsharp_k[(ksize - 3) / 2] += 1;
                    "unsharpen"
                }
                Applied::Clahe { .. } => "clahe",
                Applied::CoarseDropout { .. } => "dropout",
                Applied::ColorJitter { .. } => "jitter",
            };
            *counts.entry(name).or_default() += 1;
        }
    }
    let want = [
        ("blur1", 0.5),
        ("iso", 0.5),
        ("gauss", 0.5),
        ("debayer", 0.25),
        ("unsharpen", 0.25),
        ("clahe", 0.5),
        ("blur2", 0.5),
        ("dropout", 0.5),
        ("jitter", 0.5),
    ];
    for (name, p) in want {
        let c = counts.get(name).copied().unwrap_or(0);
        let zz = z(c, n as usize, p);
        eprintln!("{name}: {c}/{n} (p {p}, z {zz:+.2})");
        assert!(zz.abs() < 4.0, "{name} fired {c}/{n}, want p = {p} (z = {zz:.2})");
    }
    assert!(z(ksize3, blurs, 2.0 / 3.0).abs() < 4.0, "ksize 3 in {ksize3}/{blurs} blurs");
    let deb = counts["debayer"];
    assert!(z(ea, deb, 0.5).abs() < 4.0, "edge-aware {ea}/{deb}");
    let uns = counts["unsharpen"];
    for c in unsharp_k {
        assert!(z(c, uns, 1.0 / 3.0).abs() < 4.0, "unsharpen k counts {unsharp_k:?}");
    }
}

#[test]
fn same_key_gives_the_same_bytes() {
    let s = seed("augment_determinism");
    let mut rng = CounterRng::new(s, [10, 0, 0]);
    let base = random_image(&mut rng, 40, 30);
    let run = |k: u32| {
        let mut img = base.clone();
        let mut r = CounterRng::new(s, [11, k, 0]);
        aug::pre_crop(&mut img, [3, 2, 37, 29], &mut r);
        aug::post_crop(&mut img, &mut r);
        img
    };
    let outs: Vec<_> = (0..12).map(run).collect();
    for (k, o) in outs.iter().enumerate() {
        assert_eq!(o, &run(k as u32), "key {k} replays");
    }
    assert!(outs.iter().any(|o| o != &base), "some key changes the image");
    let mut off = base.clone();
    aug::AugmentConfig { enabled: false }.pre_crop(&mut off, [0, 0, 40, 30], &mut CounterRng::new(s, [12, 0, 0]));
    aug::AugmentConfig { enabled: false }.post_crop(&mut off, &mut CounterRng::new(s, [12, 0, 0]));
    assert_eq!(off, base, "disabled augmentation is the identity");
}

#[test]
fn pre_crop_only_touches_the_aabb() {
    let s = seed("aabb_confinement");
    let mut rng = CounterRng::new(s, [13, 0, 0]);
    let base = random_image(&mut rng, 64, 48);
    let aabb = [10u32, 5, 41, 30];
    let mut changed = 0;
    for k in 0..40 {
        let mut img = base.clone();
        aug::pre_crop(&mut img, aabb, &mut CounterRng::new(s, [14, k, 0]));
        for (x, y, p) in img.enumerate_pixels() {
            let inside = x >= aabb[0] && x < aabb[2] && y >= aabb[1] && y < aabb[3];
            if !inside {
                assert_eq!(p, base.get_pixel(x, y), "key {k}: ({x}, {y}) outside the AABB changed");
            } else if p != base.get_pixel(x, y) {
                changed += 1;
            }
        }
    }
    assert!(changed > 0, "nothing inside the AABB changed in 40 draws");
    let mut img = base.clone();
    assert!(aug::pre_crop_traced(&mut img, [70, 0, 80, 10], &mut CounterRng::new(s, [15, 0, 0])).is_empty());
    assert_eq!(img, base, "a box outside the image changes nothing");
}

/// Every uint8 colour through our conversions against a dump made by
/// `make_reference.py --exhaustive DIR`; run with `POSEMBLE_CV2_DUMP=DIR cargo test --test it -- --ignored
/// exhaustive_colour`.
#[test]
#[ignore]
fn exhaustive_colour_conversions_match_opencv_dump() {
    let dir = std::path::PathBuf::from(std::env::var("POSEMBLE_CV2_DUMP").expect("POSEMBLE_CV2_DUMP=dir"));
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    let cube = |i: usize| [(i >> 16) as u8, (i >> 8) as u8, i as u8];
    let count = |name: &str, want: &[u8], f: &dyn Fn(usize) -> [u8; 3]| {
        let bad = (0..1 << 24).filter(|&i| f(i) != want[3 * i..3 * i + 3]).count();
        eprintln!("{name}: {bad} of 16777216 colours differ");
        bad
    };
    let lab_w = read("rgb_to_lab.u8");
    let lab_b = count("RGB2LAB", &lab_w, &|i| {
        let c = cube(i);
        lab::rgb_to_lab(c[0], c[1], c[2])
    });
    let rgb_w = read("lab_to_rgb.u8");
    let rgb_b = count("LAB2RGB", &rgb_w, &|i| {
        let c = cube(i);
        lab::lab_to_rgb(c[0], c[1], c[2])
    });
    let gray_w = read("rgb_to_gray.u8");
    let gray_b = (0..1 << 24).filter(|&i| {
        let c = cube(i);
        convert::rgb_to_gray(c[0], c[1], c[2]) != gray_w[i]
    });
    let gray_b = gray_b.count();
    eprintln!("RGB2GRAY: {gray_b} of 16777216 colours differ");
    let hsv_w = read("rgb_to_hsv.u8");
    let hsv_b = count("RGB2HSV", &hsv_w, &|i| {
        let c = cube(i);
        convert::rgb_to_hsv(c[0], c[1], c[2])
    });
    let hsv_px = |i: usize| {
        let c = cube(i);
        [c[0] % 180, c[1], c[2]]
    };
    let simd_w = read("hsv_to_rgb_simd.u8");
    let simd_b = count("HSV2RGB SIMD", &simd_w, &|i| convert::hsv_to_rgb_simd(hsv_px(i)));
    let tail_w = read("hsv_to_rgb_tail31.u8");
    let tail_b = (0..31 * 65536).filter(|&i| convert::hsv_to_rgb_native(hsv_px(i)) != tail_w[3 * i..3 * i + 3]).count();
    eprintln!("HSV2RGB scalar tail: {tail_b} of {} differ", 31 * 65536);
    let rt_w = read("hls_round_trip.u8");
    let inv255 = (1.0f64 / 255.0) as f32;
    let rt_b = count("HLS round trip SIMD", &rt_w, &|i| {
        let c = cube(i).map(|v| v as f32 * inv255);
        convert::hls_to_rgb_simd(convert::rgb_to_hls_simd(c)).map(|v| (v * 255.0) as u8)
    });
    let rt7_w = read("hls_round_trip_tail7.u8");
    let rt7_b = (0..7 << 21)
        .filter(|&i| {
            let c = cube(i).map(|v| v as f32 * inv255);
            convert::hls_to_rgb(convert::rgb_to_hls(c)).map(|v| (v * 255.0) as u8) != rt7_w[3 * i..3 * i + 3]
        })
        .count();
    eprintln!("HLS round trip scalar tail: {rt7_b} of {} differ", 7 << 21);
    let f32s =
        |f: &str| -> Vec<f32> { read(f).chunks(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect() };
    let hls_cmp = |want: &[f32], n: usize, simd: bool| {
        (0..n)
            .filter(|&i| {
                let c = cube(i).map(|v| v as f32 * inv255);
                let got = if simd { convert::rgb_to_hls_simd(c) } else { convert::rgb_to_hls(c) };
                got != want[3 * i..3 * i + 3]
            })
            .count()
    };
    let hls_s = hls_cmp(&f32s("rgb_to_hls_simd.f32"), 1 << 22, true);
    let hls_t = hls_cmp(&f32s("rgb_to_hls_tail7.f32"), 7 << 19, false);
    eprintln!("RGB2HLS f32: SIMD {hls_s} of {}, scalar {hls_t} of {} differ", 1 << 22, 7 << 19);
    assert_eq!([lab_b, rgb_b, gray_b, hsv_b, simd_b, tail_b, rt_b, rt7_b, hls_s, hls_t], [0; 10]);
}
