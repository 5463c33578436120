// Resampling layers of the query net, one output element per thread over images × channels × pixels:
// `maxpool`: 3×3, stride 2, padding 1 with −∞ padding (ResNet's stem); `upsample`: bilinear ×2 with
// align_corners = false (PyTorch: src = (dst + ½)/2 − ½ clamped at 0, i1 = min(i0 + 1, n − 1)), written into a
// channel slice of a wider buffer so that the decoder's concatenation costs no copy.
// Images img_base..img_base + n_img. Grid: linear workgroup = wg.y · num_workgroups.x + wg.x (see src/gpu/split.rs).

struct Params {
    c: u32,
    h_in: u32,
    w_in: u32,
    h_out: u32,
    w_out: u32,
    n_img: u32,
    in_img_stride: u32,
    out_img_stride: u32,
    out_c_offset: u32,
    img_base: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;
@group(0) @binding(2) var<uniform> prm: Params;

struct Site {
    ok: bool,
    img: u32,
    c: u32,
    oy: u32,
    ox: u32,
}

fn site(wg: vec3<u32>, nwg: vec3<u32>, tid: u32) -> Site {
    let i = (wg.y * nwg.x + wg.x) * 64u + tid;
    let np = prm.h_out * prm.w_out;
    let per_img = prm.c * np;
    var s: Site;
    s.ok = i < per_img * prm.n_img;
    let rel = i / per_img;
    let r = i - rel * per_img;
    s.img = rel + prm.img_base;
    s.c = r / np;
    let p = r - s.c * np;
    s.oy = p / prm.w_out;
    s.ox = p - s.oy * prm.w_out;
    return s;
}

fn out_index(s: Site) -> u32 {
    return s.img * prm.out_img_stride + ((prm.out_c_offset + s.c) * prm.h_out + s.oy) * prm.w_out + s.ox;
}

@compute @workgroup_size(64)
fn maxpool(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) tid: u32,
) {
    let s = site(wg, nwg, tid);
    if !s.ok {
        return;
    }
    let base = s.img * prm.in_img_stride + s.c * prm.h_in * prm.w_in;
    var m = -3.4028235e38;
    var any = false;
    for (var dy = 0u; dy < 3u; dy++) {
        let iy = i32(s.oy * 2u + dy) - 1;
        if iy < 0 || iy >= i32(prm.h_in) {
            continue;
        }
        for (var dx = 0u; dx < 3u; dx++) {
            let ix = i32(s.ox * 2u + dx) - 1;
            if ix < 0 || ix >= i32(prm.w_in) {
                continue;
            }
            let v = x[base + u32(iy) * prm.w_in + u32(ix)];
            if !any || v > m {
                m = v;
            }
            any = true;
        }
    }
    y[out_index(s)] = m;
}

fn coord(dst: u32, n_in: u32) -> vec3<f32> {
    let src = max((f32(dst) + 0.5) * 0.5 - 0.5, 0.0);
    let i0 = min(u32(floor(src)), n_in - 1u);
    let i1 = min(i0 + 1u, n_in - 1u);
    return vec3<f32>(f32(i0), f32(i1), src - f32(i0));
}

@compute @workgroup_size(64)
fn upsample(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) tid: u32,
) {
    let s = site(wg, nwg, tid);
    if !s.ok {
        return;
    }
    let base = s.img * prm.in_img_stride + s.c * prm.h_in * prm.w_in;
    let cy = coord(s.oy, prm.h_in);
    let cx = coord(s.ox, prm.w_in);
    let y0 = u32(cy.x);
    let y1 = u32(cy.y);
    let x0 = u32(cx.x);
    let x1 = u32(cx.y);
    let top = x[base + y0 * prm.w_in + x0] * (1.0 - cx.z) + x[base + y0 * prm.w_in + x1] * cx.z;
    let bot = x[base + y1 * prm.w_in + x0] * (1.0 - cx.z) + x[base + y1 * prm.w_in + x1] * cx.z;
    y[out_index(s)] = top * (1.0 - cy.z) + bot * cy.z;
}
