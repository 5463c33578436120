//! SurfEmb's `DebayerArtefacts`: permute the channels, sample them on a Bayer mosaic, and demosaic with OpenCV's
//! `COLOR_BAYER_BG2BGR` (bilinear) or `COLOR_BAYER_BG2BGR_EA` (edge-aware) from demosaicing.cpp.
//!
//! Pattern "BG" (second row, second and third column): (odd row, odd col) is B, (even, even) is R, the mixed
//! sites are G. Demosaicing works on the interior; the first and last column copy their neighbour, then the
//! first and last row do. A mosaic of width or height ≤ 2 demosaics to black, as in OpenCV. A flat colour
//! survives both methods exactly.

use image::RgbImage;

/// Demosaic a `w × h` Bayer BG mosaic as OpenCV does; returns interleaved **BGR** (OpenCV's channel order).
pub fn demosaic_bg(bayer: &[u8], w: usize, h: usize, edge_aware: bool) -> Vec<u8> {
    assert_eq!(bayer.len(), w * h, "Bayer mosaic is not {w}×{h}");
    let mut out = vec![0u8; w * h * 3];
    if w <= 2 || h <= 2 {
        return out;
    }
    let s = |y: usize, x: usize| bayer[y * w + x] as i32;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let px = demosaic_pixel(&s, y, x, edge_aware);
            out[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&px);
        }
        let row = y * w * 3;
        out.copy_within(row + 3..row + 6, row);
        out.copy_within(row + (w - 2) * 3..row + (w - 1) * 3, row + (w - 1) * 3);
    }
    out.copy_within(w * 3..2 * w * 3, 0);
    out.copy_within((h - 2) * w * 3..(h - 1) * w * 3, (h - 1) * w * 3);
    out
}

/// One interior pixel (BGR). Every average rounds half up, as OpenCV's `(a + b + 1) >> 1`, `(Σ4 + 2) >> 2`.
fn demosaic_pixel(s: &impl Fn(usize, usize) -> i32, y: usize, x: usize, edge_aware: bool) -> [u8; 3] {
    let mut px = [0i32; 3];
    let horiz = (s(y, x - 1) + s(y, x + 1) + 1) >> 1;
    let vert = (s(y - 1, x) + s(y + 1, x) + 1) >> 1;
    if (y + x) % 2 == 1 {
        // green site: its row's other colour left and right, the other rows' above and below
        let row_colour = if y % 2 == 0 { 2 } else { 0 };
        px[1] = s(y, x);
        px[row_colour] = horiz;
        px[2 - row_colour] = vert;
    } else {
        let own = if y % 2 == 0 { 2 } else { 0 };
        px[own] = s(y, x);
        px[2 - own] = (s(y - 1, x - 1) + s(y - 1, x + 1) + s(y + 1, x - 1) + s(y + 1, x + 1) + 2) >> 2;
        px[1] = if !edge_aware {
            (s(y - 1, x) + s(y + 1, x) + s(y, x - 1) + s(y, x + 1) + 2) >> 2
        } else if (s(y, x - 1) - s(y, x + 1)).abs() > (s(y + 1, x) - s(y - 1, x)).abs() {
            vert
        } else {
            horiz
        };
    }
    px.map(|v| v as u8)
}

/// `DebayerArtefacts.apply` with its draws given: mosaic ← (even, even) ch π₂, mixed ch π₁, (odd, odd) ch π₀;
/// demosaic; output ch π_k ← demosaiced (B, G, R) entry k.
pub fn debayer_artefacts(img: &mut RgbImage, perm: [usize; 3], edge_aware: bool) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let src = img.as_raw();
    let mut bayer = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let ch = match (y % 2, x % 2) {
                (0, 0) => perm[2],
                (1, 1) => perm[0],
                _ => perm[1],
            };
            bayer[y * w + x] = src[(y * w + x) * 3 + ch];
        }
    }
    let bgr = demosaic_bg(&bayer, w, h, edge_aware);
    let dst: &mut [u8] = img;
    for (d, s) in dst.chunks_exact_mut(3).zip(bgr.chunks_exact(3)) {
        for k in 0..3 {
            d[perm[k]] = s[k];
        }
    }
}
