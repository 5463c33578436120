// 2-D convolution as an implicit GEMM: out[m, p] = Σ_k W[m, k] · X[k, p] per image, with M = cout,
// P = h_out·w_out, K = cin·k·k (X is the never-materialised im2col of the input). Fused epilogue: bias, optional
// residual add, activation (none / ReLU / sin(ω·)). Output layouts: 0 CHW into a channel slice of a wider
// buffer (concatenation without a copy), 1 pixel-major (p·cout + m; SIREN keys), 2 "head" (channel 0 as an
// H×W plane, channels 1.. as H×W×(cout−1) pixel-major: mask logits then queries).
//
// `tiled`: the images of a call are folded into the GEMM's N dimension (column n = image·P + pixel), so deep
// layers with few pixels still fill tiles; a 64×64 output tile per workgroup of 16×16 threads, each thread 4×4 outputs in registers; K is walked
// in steps of 16 through workgroup memory (As: 16 × 64 weights, Bs: 16 × 64 gathered inputs, both as vec4 so
// the inner product reads 4+4 values per 16 FMAs). `naive`: one output per thread, for comparison and as a
// second implementation in tests (images: workgroup z + img_base).

struct Params {
    cin: u32,
    h_in: u32,
    w_in: u32,
    cout: u32,
    h_out: u32,
    w_out: u32,
    ksize: u32,
    stride: u32,
    pad: u32,
    act: u32,
    omega: f32,
    out_layout: u32,
    in_img_stride: u32,
    out_img_stride: u32,
    out_c_offset: u32,
    has_res: u32,
    res_img_stride: u32,
    img_base: u32,
    n_img: u32,
    grid_x: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> wt: array<f32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read> res: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(5) var<uniform> prm: Params;

// Tile sizes (src/nets/conv.rs TILE_M, TILE_N), not channel counts: every channel count, pixel count and K comes
// from `prm`, and tiles past cout, the columns or K are masked, so any width (64·w channels, SIREN hidden h) runs.
const TM: u32 = 64u;
const TN: u32 = 64u;
const TK: u32 = 16u;

var<workgroup> As: array<vec4<f32>, 256>; // [kk][m/4]: 16 × 16 vec4
var<workgroup> Bs: array<vec4<f32>, 256>; // [kk][p/4]

// The im2col element (k, p) of image `img`: 0 outside the padded input.
fn gather(img: u32, k: u32, p: u32) -> f32 {
    let kk2 = prm.ksize * prm.ksize;
    let ci = k / kk2;
    let r = k - ci * kk2;
    let ky = r / prm.ksize;
    let kx = r - ky * prm.ksize;
    let oy = p / prm.w_out;
    let ox = p - oy * prm.w_out;
    let iy = i32(oy * prm.stride + ky) - i32(prm.pad);
    let ix = i32(ox * prm.stride + kx) - i32(prm.pad);
    if iy < 0 || ix < 0 || iy >= i32(prm.h_in) || ix >= i32(prm.w_in) {
        return 0.0;
    }
    return x[img * prm.in_img_stride + (ci * prm.h_in + u32(iy)) * prm.w_in + u32(ix)];
}

fn epilogue(img: u32, m: u32, p: u32, acc: f32) {
    let np = prm.h_out * prm.w_out;
    var v = acc + bias[m];
    if prm.has_res != 0u {
        v += res[img * prm.res_img_stride + m * np + p];
    }
    if prm.act == 1u {
        v = max(v, 0.0);
    } else if prm.act == 2u {
        v = sin(prm.omega * v);
    }
    var idx: u32;
    if prm.out_layout == 0u {
        idx = img * prm.out_img_stride + (prm.out_c_offset + m) * np + p;
    } else if prm.out_layout == 1u {
        idx = img * prm.out_img_stride + p * prm.cout + m;
    } else {
        if m == 0u {
            idx = img * prm.out_img_stride + p;
        } else {
            idx = img * prm.out_img_stride + np + p * (prm.cout - 1u) + (m - 1u);
        }
    }
    y[idx] = v;
}

@compute @workgroup_size(16, 16, 1)
fn tiled(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) tid: u32,
) {
    let m0 = wg.y * TM;
    let n0 = (wg.z * prm.grid_x + wg.x) * TN;
    let kdim = prm.cin * prm.ksize * prm.ksize;
    let np = prm.h_out * prm.w_out;
    let ncols = np * prm.n_img;
    var acc: array<vec4<f32>, 4>; // acc[i][j]: row m0 + 4·ly + i, column p0 + 4·lx + j
    for (var i = 0u; i < 4u; i++) {
        acc[i] = vec4<f32>(0.0);
    }
    for (var k0 = 0u; k0 < kdim; k0 += TK) {
        // 1024 weights and 1024 gathered inputs per stage, 4 each per thread.
        for (var r = 0u; r < 4u; r++) {
            let e = tid + r * 256u;
            // Weights: consecutive threads read consecutive k of one row (W is [cout, K] row-major).
            let mm = e / TK;
            let kk = e - mm * TK;
            var wv = 0.0;
            if m0 + mm < prm.cout && k0 + kk < kdim {
                wv = wt[(m0 + mm) * kdim + k0 + kk];
            }
            As[kk * 16u + mm / 4u][mm % 4u] = wv;
            // Inputs: consecutive threads read consecutive pixels.
            let kb = e / TN;
            let pb = e - kb * TN;
            var xv = 0.0;
            let n = n0 + pb;
            if n < ncols && k0 + kb < kdim {
                let im = n / np;
                xv = gather(prm.img_base + im, k0 + kb, n - im * np);
            }
            Bs[kb * 16u + pb / 4u][pb % 4u] = xv;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TK; kk++) {
            let a = As[kk * 16u + lid.y];
            let b = Bs[kk * 16u + lid.x];
            acc[0] += a.x * b;
            acc[1] += a.y * b;
            acc[2] += a.z * b;
            acc[3] += a.w * b;
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < 4u; i++) {
        let m = m0 + lid.y * 4u + i;
        if m >= prm.cout {
            continue;
        }
        for (var j = 0u; j < 4u; j++) {
            let n = n0 + lid.x * 4u + j;
            if n < ncols {
                let im = n / np;
                epilogue(prm.img_base + im, m, n - im * np, acc[i][j]);
            }
        }
    }
}

@compute @workgroup_size(64, 1, 1)
fn naive(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) tid: u32,
) {
    let img = wg.z + prm.img_base;
    let np = prm.h_out * prm.w_out;
    let p = wg.x * 64u + tid;
    let m = wg.y;
    if p >= np || m >= prm.cout {
        return;
    }
    let kdim = prm.cin * prm.ksize * prm.ksize;
    var acc = 0.0;
    for (var k = 0u; k < kdim; k++) {
        acc += wt[m * kdim + k] * gather(img, k, p);
    }
    epilogue(img, m, p, acc);
}
