// SurfEmb's 4-rotation test-time ensemble (`infer_cnn`) on the device, one output element per thread.
// `rotate_inputs`: crop b (CHW, `channels` × n × n) → crops 4b + k, k = 0..3, as `utils.rotate_batch` builds them:
// output pixel (i, j) of rotation k reads source pixel k=0 (i, j), k=1 (n−1−j, i) [flip(x, rows).T],
// k=2 (n−1−i, n−1−j) [flip both], k=3 (j, n−1−i) [flip(x, cols).T].
// `average`: head outputs of crops 4b + k (mask plane n², then n² × (channels − 1) queries pixel-major;
// channels·n² per crop, channels = 13 from the host),
// each rotated back as `rotate_batch_back` does (k=1 reads (j, n−1−i), k=2 (n−1−i, n−1−j), k=3 (n−1−j, i)) and
// averaged as ((o0 + o1) + o2 + o3) · ¼: mask logits and queries alike (SurfEmb averages logits, not
// probabilities). Grid: linear workgroup = wg.y · num_workgroups.x + wg.x (see src/gpu/split.rs).

struct Params {
    n: u32,
    n_crops: u32,
    channels: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;
@group(0) @binding(2) var<uniform> prm: Params;

fn linear(wg: vec3<u32>, nwg: vec3<u32>, tid: u32) -> u32 {
    return (wg.y * nwg.x + wg.x) * 64u + tid;
}

// Source pixel (row, col) of rotation k's pixel (i, j) (rotate_batch).
fn rot_src(i: u32, j: u32, k: u32) -> vec2<u32> {
    let m = prm.n - 1u;
    switch k {
        case 0u: { return vec2<u32>(i, j); }
        case 1u: { return vec2<u32>(m - j, i); }
        case 2u: { return vec2<u32>(m - i, m - j); }
        default: { return vec2<u32>(j, m - i); }
    }
}

// Source pixel of the back-rotation k (rotate_batch_back).
fn rot_back_src(i: u32, j: u32, k: u32) -> vec2<u32> {
    let m = prm.n - 1u;
    switch k {
        case 0u: { return vec2<u32>(i, j); }
        case 1u: { return vec2<u32>(j, m - i); }
        case 2u: { return vec2<u32>(m - i, m - j); }
        default: { return vec2<u32>(m - j, i); }
    }
}

@compute @workgroup_size(64)
fn rotate_inputs(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) tid: u32,
) {
    let idx = linear(wg, nwg, tid);
    let np = prm.n * prm.n;
    let per_crop = prm.channels * np;
    if idx >= 4u * prm.n_crops * per_crop {
        return;
    }
    let crop4 = idx / per_crop; // 4b + k
    let r = idx - crop4 * per_crop;
    let c = r / np;
    let p = r - c * np;
    let i = p / prm.n;
    let j = p - i * prm.n;
    let s = rot_src(i, j, crop4 % 4u);
    y[idx] = x[(crop4 / 4u) * per_crop + (c * prm.n + s.x) * prm.n + s.y];
}

@compute @workgroup_size(64)
fn average(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) tid: u32,
) {
    let idx = linear(wg, nwg, tid);
    let np = prm.n * prm.n;
    let per_crop = prm.channels * np;
    let emb = prm.channels - 1u;
    if idx >= prm.n_crops * per_crop {
        return;
    }
    let b = idx / per_crop;
    let e = idx - b * per_crop;
    // Pixel and channel offset of element e: the mask plane first, then `emb` queries per pixel.
    var p: u32;
    var base: u32;
    var stride: u32;
    var ch: u32;
    if e < np {
        p = e;
        base = 0u;
        stride = 1u;
        ch = 0u;
    } else {
        let q = e - np;
        p = q / emb;
        base = np;
        stride = emb;
        ch = q - p * emb;
    }
    let i = p / prm.n;
    let j = p - i * prm.n;
    var sum = 0.0;
    for (var k = 0u; k < 4u; k++) {
        let s = rot_back_src(i, j, k);
        sum += x[(4u * b + k) * per_crop + base + (s.x * prm.n + s.y) * stride + ch];
    }
    y[idx] = sum * 0.25;
}
