//! albumentations' `CoarseDropout(max_holes=8, max_height=16, max_width=16, min_height=8, min_width=8)`:
//! exactly 8 black rectangles, each h, w ~ U_int[8, 16] and wholly inside the image. The targets are not
//! touched (§7.1).

use super::randint;
use crate::rng::CounterRng;
use image::RgbImage;

/// Holes per crop (`min_holes` defaults to `max_holes`).
pub const HOLES: usize = 8;
/// Hole side range in px, both ends included.
pub const HOLE_PX: (u32, u32) = (8, 16);

/// Black out [`HOLES`] rectangles; returns them as `[x0, y0, x1, y1]` (exclusive). Draw order per hole as
/// albumentations: height, width, top, left. An image smaller than a drawn side gets that side clipped to it
/// (albumentations would raise; SurfEmb's crops are 224 px).
pub fn coarse_dropout(img: &mut RgbImage, rng: &mut CounterRng) -> Vec<[u32; 4]> {
    let (w, h) = img.dimensions();
    let mut holes = Vec::with_capacity(HOLES);
    for _ in 0..HOLES {
        let hh = randint(rng, HOLE_PX.0, HOLE_PX.1).min(h);
        let hw = randint(rng, HOLE_PX.0, HOLE_PX.1).min(w);
        let y0 = randint(rng, 0, h - hh);
        let x0 = randint(rng, 0, w - hw);
        holes.push([x0, y0, x0 + hw, y0 + hh]);
    }
    for &[x0, y0, x1, y1] in &holes {
        for y in y0..y1 {
            for x in x0..x1 {
                img.put_pixel(x, y, image::Rgb([0, 0, 0]));
            }
        }
    }
    holes
}
