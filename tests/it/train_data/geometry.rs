//! The crop M, K_crop and AABB against hand values; warpAffine against OpenCV 4.5.5 and an f64 bilinear.

use super::{assert_rows_close, bar_mask, close};
use posemble::io::bop::Mask;
use posemble::train::crop::{define_crop, invert_affine, warp_affine, CropDraw, Interpolation, TrainCropConfig};
use posemble::train::targets::ItemKey;
use posemble::Intrinsics;

#[test]
fn crop_m_and_k_crop_match_hand_values_for_rotation_scale_and_jitter() {
    // Pixels x 10..=50, y 20..=30: centres span 40 × 10 px around (30, 25).
    let mask = bar_mask(100, 80, 10, 50, 20, 30);
    let k = Intrinsics::new(500.0, 600.0, 320.0, 240.0).expect("K");
    let cfg = TrainCropConfig::default();
    let s = 224.0 / 40.0 / 1.2;

    // θ = 0, no jitter.
    let d = define_crop(&mask, &k, &cfg, &CropDraw::rotation_only(0.0)).expect("crop");
    assert_eq!((d.center_px, d.extent_px), ([30.0, 25.0], 40.0));
    let want_m = [[s, 0.0, -30.0 * s + 112.0], [0.0, s, -25.0 * s + 112.0]];
    assert_rows_close(&d.m, &want_m, 1e-14, "M");
    let want_k = [[s * 500.0, 0.0, s * 320.0 - 30.0 * s + 112.0], [0.0, s * 600.0, s * 240.0 - 25.0 * s + 112.0]];
    assert_rows_close(&d.k_crop[..2], &want_k, 1e-14, "K_crop");
    assert_eq!(d.k_crop[2], [0.0, 0.0, 1.0]);
    // The centre lands on (112, 112), not 111.5.
    let at =
        |m: &[[f64; 3]; 2], x: f64, y: f64| [m[0][0] * x + m[0][1] * y + m[0][2], m[1][0] * x + m[1][1] * y + m[1][2]];
    let c = at(&d.m, 30.0, 25.0);
    assert!((c[0] - 112.0).abs() < 1e-12 && (c[1] - 112.0).abs() < 1e-12, "{c:?}");

    // θ = π/2: rotated pixels (−y, x) span x' ∈ [−30, −20], y' ∈ [10, 50]; the 40 px now lie along y'.
    let h = std::f64::consts::FRAC_PI_2;
    let d = define_crop(&mask, &k, &cfg, &CropDraw::rotation_only(h)).expect("crop");
    assert!(close(d.center_px[0], -25.0, 1e-12) && close(d.center_px[1], 30.0, 1e-12), "{:?}", d.center_px);
    assert!(close(d.extent_px, 40.0, 1e-12));
    let (sn, cs) = h.sin_cos();
    let want_m = [[cs * s, -sn * s, 25.0 * s + 112.0], [sn * s, cs * s, -30.0 * s + 112.0]];
    assert_rows_close(&d.m, &want_m, 1e-13, "M");
    // K_crop's 2×2 is s·R·diag(fx, fy) = s·[[0, −600], [500, 0]].
    let k2 = [[d.k_crop[0][0], d.k_crop[0][1]], [d.k_crop[1][0], d.k_crop[1][1]]];
    let want = [[0.0, -600.0 * s], [500.0 * s, 0.0]];
    for i in 0..2 {
        for j in 0..2 {
            assert!((k2[i][j] - want[i][j]).abs() < 1e-9, "K_crop 2×2 {k2:?}");
        }
    }
    let c = at(&d.m, 30.0, 25.0);
    assert!((c[0] - 112.0).abs() < 1e-12 && (c[1] - 112.0).abs() < 1e-12, "{c:?}");

    // Jitter: the scale factor multiplies s, δ adds to the translation.
    let draw = CropDraw { theta_rad: 0.0, scale_factor: 1.03, shift_px: [5.5, -7.25] };
    let d = define_crop(&mask, &k, &cfg, &draw).expect("crop");
    let sj = 224.0 / 40.0 / 1.2 * 1.03;
    assert!(close(d.scale, sj, 1e-14));
    assert!(close(d.m[0][2], -30.0 * sj + 112.0 + 5.5, 1e-14) && close(d.m[1][2], -25.0 * sj + 112.0 - 7.25, 1e-14));
    let c = at(&d.m, 30.0, 25.0);
    assert!((c[0] - 117.5).abs() < 1e-12 && (c[1] - 104.75).abs() < 1e-12, "{c:?}");
    // K_crop = [M; 0 0 1]·K for this M too.
    assert!(close(d.k_crop[0][2], sj * 320.0 + d.m[0][2], 1e-14) && close(d.k_crop[1][1], sj * 600.0, 1e-14));
}

#[test]
fn crop_draws_are_in_range_deterministic_and_spread() {
    let cfg = TrainCropConfig::default();
    assert!((cfg.max_shift_px() - (224.0 - 224.0 / 1.2) / 2.0).abs() < 1e-12);
    let key = |i: u32| ItemKey { seed: 7, step: 3, item: i }.rng(posemble::train::targets::stream::CROP);
    let draws: Vec<CropDraw> = (0..4000).map(|i| CropDraw::draw(&cfg, &mut key(i))).collect();
    assert_eq!(CropDraw::draw(&cfg, &mut key(5)), draws[5]);
    let pi = std::f64::consts::PI;
    for d in &draws {
        assert!(d.theta_rad.abs() <= pi && (0.95..=1.05).contains(&d.scale_factor));
        assert!(d.shift_px.iter().all(|s| s.abs() <= 18.667));
    }
    let mean = |f: &dyn Fn(&CropDraw) -> f64| draws.iter().map(f).sum::<f64>() / draws.len() as f64;
    // Uniform: |θ| has mean π/2, the factor mean 1, |δ| mean 9.33 (sd of a mean of 4000: < 1 %).
    assert!((mean(&|d| d.theta_rad.abs()) - pi / 2.0).abs() < 0.05);
    assert!((mean(&|d| d.scale_factor) - 1.0).abs() < 0.002);
    assert!((mean(&|d| d.shift_px[1].abs()) - 9.333).abs() < 0.3);
    // Interpolation: nearest ¼, linear ½ (AREA → LINEAR), cubic ¼.
    let mut n = [0usize; 3];
    for i in 0..4000 {
        let k = ItemKey { seed: 7, step: 3, item: i }.rng(posemble::train::targets::stream::INTERP);
        n[match Interpolation::draw(&mut k.clone()) {
            Interpolation::Nearest => 0,
            Interpolation::Linear => 1,
            Interpolation::Cubic => 2,
        }] += 1;
    }
    assert!((n[0] as f64 - 1000.0).abs() < 120.0 && (n[1] as f64 - 2000.0).abs() < 140.0, "{n:?}");
}

#[test]
fn crop_aabb_matches_hand_values() {
    let mask = bar_mask(100, 80, 10, 50, 20, 30);
    let k = Intrinsics::new(500.0, 600.0, 320.0, 240.0).expect("K");
    let cfg = TrainCropConfig::default();
    // s = 4.6667: crop corners (−½, −½), (223.5, 223.5) map to (30 − 24.107, 25 − 24.107) and
    // (30 + 23.893, 25 + 23.893): floor → (5, 0), ceil + 1 → (55, 50).
    // θ = π/2: x = 30 + (v − 112)/s, y = 25 − (u − 112)/s; θ = π: x = 30 − (u − 112)/s, y = 25 − (v − 112)/s.
    let cases =
        [(0.0, [5, 0, 55, 50]), (std::f64::consts::FRAC_PI_2, [5, 1, 55, 51]), (std::f64::consts::PI, [6, 1, 56, 51])];
    for (theta, want) in cases {
        let d = define_crop(&mask, &k, &cfg, &CropDraw::rotation_only(theta)).expect("crop");
        assert_eq!(d.aabb, want, "θ = {theta}");
    }
    // Near the image corner: the low ends clamp at 0, the high ends are clipped only by aabb_clipped.
    let mask = bar_mask(40, 30, 0, 40 - 1, 0, 10);
    let d = define_crop(&mask, &k, &cfg, &CropDraw::rotation_only(0.0)).expect("crop");
    let s: f64 = 224.0 / 39.0 / 1.2;
    let (x_lo, x_hi) = (19.5 - 112.5 / s, 19.5 + 111.5 / s);
    let (y_lo, y_hi) = (5.0 - 112.5 / s, 5.0 + 111.5 / s);
    let want = [0, 0, x_hi.ceil() as i64 + 1, y_hi.ceil() as i64 + 1];
    assert!(x_lo < 0.0 && y_lo < 0.0);
    assert_eq!(d.aabb, want);
    assert_eq!(d.aabb_clipped(40, 30), [0, 0, 40, 30]);
    // A single pixel and an empty mask have no crop.
    assert!(define_crop(&bar_mask(10, 10, 3, 3, 4, 4), &k, &cfg, &CropDraw::rotation_only(0.0)).is_err());
    assert!(define_crop(&Mask::empty(10, 10), &k, &cfg, &CropDraw::rotation_only(0.0)).is_err());
}

// ------------------------------------------------------------------------------------------------------------
// warpAffine

// Output of OpenCV 4.5.5 (opencv-python-headless 4.5.5.64, numpy 1.x), 10×10 RGB, row-major hex, from:
//
//   H, W = 12, 16
//   y, x, c = np.meshgrid(np.arange(H), np.arange(W), np.arange(3), indexing='ij')
//   src = ((x * 37 + y * 91 + c * 53 + (x * y) % 7 * 29) % 256).astype(np.uint8)
//   th, s = 0.7, 1.3
//   M = np.array([[s*np.cos(th), -s*np.sin(th), 5.25], [s*np.sin(th), s*np.cos(th), -3.5]])
//   cv2.warpAffine(src, M, (10, 10), flags=f).tobytes().hex()   # f = INTER_NEAREST, _LINEAR, _CUBIC
//
// (INTER_AREA gave exactly the INTER_LINEAR bytes.)
const CV_NEAREST_HEX: &str = "\
    0000000000006ca1d611467b8dc2f774a9de74a9de21568b21568b94c9fe000000c7fc316ca1d6053a6f8dc2f7093e73d308\
    3dd3083d6398cd6398cd22578cc7fc317db2e7053a6fd3083dbaef24baef24679cd1679cd1a5da0f22578cf52a5f7db2e768\
    9dd2d3083d6ca1d6366ba0366ba0c6fb30c6fb30a2d70ca2d70cfd3267fd32675388bd093e733a6fa4d3083de71c516398cd\
    1a4f84c7fc31c7fc31053a6f053a6f093e73f4295ed3083da1d60b6398cd5c91c65c91c6ec2156ec21560d4277154a7ff429\
    5edf1449a1d60b6fa4d9f1265b9ed3089ed30811467b11467b154a7f1d5287df1449caff346fa4d95085ba5085bae0154ae0\
    154a366ba05b90c51d5287255a8fcaff3480b5ea376ca1e4194ee4194e22578c22578c5b90c580b5ea255a8ff82d6280b5ea";
const CV_LINEAR_HEX: &str = "\
    0000001b26293e69944378ad689dd24b80b5976a9f6542774d82b788bdf219210b7fa541659aa32b609554659a2f5f81a75e\
    619b3a6f618bc088bd8225464f94b56779aeba625388b31045808e64a9c33b727f9c86bb98ade2275b7ea5b74070af74a96f\
    96cb8370a56da2c8598e91635a8dc1905382b35894c95ece8b38fa37647e62975186bb3b70a5515e93b3285dba4777517dab\
    588d5ab2e734c5864d3c396a184d82163d72a12e63cc393696a3514e83a15d74a98aad7dd467497133680f4277344176c12e\
    63d5403fa1af495b90b4c2487687a65cb0852a5d3c681f548920558a40457aa04b5abecc4f659aa07770a5747994cc394b8a\
    3368306297457aaf396ea333618594a9757cb1d0437895a27a5cb63368485d924176ab6491c670a5da6e87a0d0356a856ea3";
const CV_CUBIC_HEX: &str = "\
    0000001d2729325fb34482d172a7e9268ae1b16eb05c296b2f94dc95d0ff161f04a0c52d70b9bd17599153579d106081c555\
    4aa00f645581ce8bd6860b484bacd35a75c1ca513977bf0136879d49bfda246e79a384dda7a9f61d4782c7bf3a75c86dcd69\
    9cd29972b76aabd347ad9d564a98d4994c7fb54e99d166f9900bff3260715fa45388bd207bbc4a5992bd0059d73b723a7bca\
    379247aaff24e3873e323065004c7e0e386db41f5fe12b209cc340358aae4563ce82cc8cfd6540690f71094379313f73da29\
    65f9242cafd2364d86cfd42c6177c953cb8d045b3765005b8d085a8f3a3a79a63252dbe73755a9b66769bd67829ff7253d8d\
    1968306398457aae2173ae166183a3c16475bcdc397394a37854c71d623e4e912387bf6795e06ca6f86188b5ed34699063c4";

fn hex_bytes(h: &str) -> Vec<u8> {
    (0..h.len() / 2).map(|i| u8::from_str_radix(&h[2 * i..2 * i + 2], 16).expect("hex")).collect()
}

fn pattern_image() -> image::RgbImage {
    image::RgbImage::from_fn(16, 12, |x, y| {
        image::Rgb(std::array::from_fn(|c| ((x * 37 + y * 91 + c as u32 * 53 + (x * y) % 7 * 29) % 256) as u8))
    })
}

#[test]
fn warp_affine_equals_opencv_for_nearest_linear_and_cubic() {
    let src = pattern_image();
    let (th, s) = (0.7f64, 1.3f64);
    let m = [[s * th.cos(), -s * th.sin(), 5.25], [s * th.sin(), s * th.cos(), -3.5]];
    for (interp, hex) in [
        (Interpolation::Nearest, CV_NEAREST_HEX),
        (Interpolation::Linear, CV_LINEAR_HEX),
        (Interpolation::Cubic, CV_CUBIC_HEX),
    ] {
        let want = hex_bytes(hex);
        let got = warp_affine(&src, &m, 10, 10, interp).into_raw();
        let diff: Vec<usize> = (0..want.len()).filter(|&i| want[i] != got[i]).collect();
        let worst = diff.iter().map(|&i| (want[i] as i32 - got[i] as i32).abs()).max().unwrap_or(0);
        assert!(diff.is_empty(), "{interp:?}: {} of {} bytes differ (worst by {worst})", diff.len(), want.len());
    }
}

#[test]
fn warp_affine_identity_returns_the_image_and_bilinear_matches_f64_reference() {
    let src = pattern_image();
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    for interp in [Interpolation::Nearest, Interpolation::Linear, Interpolation::Cubic] {
        assert_eq!(warp_affine(&src, &id, 16, 12, interp), src, "{interp:?}");
    }
    // A smooth image (so the 1/32-px positions cost < ½ grey level) and a rotated, scaled M.
    let smooth = image::RgbImage::from_fn(40, 30, |x, y| {
        let (xf, yf) = (x as f64, y as f64);
        image::Rgb(std::array::from_fn(|c| {
            (128.0 + 90.0 * (xf / 6.0 + c as f64).sin() * (yf / 8.0).cos() + 20.0 * (c as f64 - 1.0)).round() as u8
        }))
    });
    let (th, s) = (0.3f64, 0.8f64);
    let m = [[s * th.cos(), -s * th.sin(), 2.0], [s * th.sin(), s * th.cos(), -4.0]];
    let inv = invert_affine(&m);
    let got = warp_affine(&smooth, &m, 32, 32, Interpolation::Linear);
    let (mut inside, mut exact) = (0, 0);
    for y in 0..32u32 {
        for x in 0..32u32 {
            let (sx, sy) =
                (inv[0] * x as f64 + inv[1] * y as f64 + inv[2], inv[3] * x as f64 + inv[4] * y as f64 + inv[5]);
            let (x0, y0) = (sx.floor(), sy.floor());
            let (fx, fy) = (sx - x0, sy - y0);
            let px = |xi: f64, yi: f64, c: usize| -> f64 {
                if xi < 0.0 || yi < 0.0 || xi >= 40.0 || yi >= 30.0 {
                    0.0
                } else {
                    smooth.get_pixel(xi as u32, yi as u32)[c] as f64
                }
            };
            let all_in = x0 >= 0.0 && y0 >= 0.0 && x0 + 1.0 < 40.0 && y0 + 1.0 < 30.0;
            let all_out = x0 + 1.0 < 0.0 || y0 + 1.0 < 0.0 || x0 >= 40.0 || y0 >= 30.0;
            for c in 0..3 {
                let want = px(x0, y0, c) * (1.0 - fx) * (1.0 - fy)
                    + px(x0 + 1.0, y0, c) * fx * (1.0 - fy)
                    + px(x0, y0 + 1.0, c) * (1.0 - fx) * fy
                    + px(x0 + 1.0, y0 + 1.0, c) * fx * fy;
                let g = got.get_pixel(x, y)[c] as f64;
                if all_in {
                    inside += 1;
                    assert!((g - want).abs() <= 1.0, "({x}, {y}) c{c}: {g} vs f64 {want:.3}");
                    exact += (g == want.round()) as usize;
                } else if all_out {
                    assert_eq!(g, 0.0, "({x}, {y}) maps outside the image: border 0");
                }
            }
        }
    }
    assert!(inside > 1500, "{inside} samples with all taps inside");
    assert!(exact as f64 > 0.8 * inside as f64, "{exact} of {inside} equal to the rounded f64 value");
}
