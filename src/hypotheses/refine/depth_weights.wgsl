// Depth refinement's pixel weights (SurfEmb §4.11): w = ‖q‖ · σ(mask logit) for every pixel of every item, read
// from the estimator's outputs buffer (mask plane res², then res² × 12 queries, at `out_off`) and written to
// `weights` from `w_off`. One invocation per pixel (grid x = pixel tile of 64, y = item). The reference is
// `depth_weights::depth_weights_cpu` (f64).

struct DepthItem {
    // First f32 of the item's output block.
    out_off: u32,
    // Pixels, res².
    n_px: u32,
    // First weight written.
    w_off: u32,
    _pad0: u32,
}

struct DepthParams {
    n_items: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> items: array<DepthItem>;
@group(0) @binding(1) var<storage, read> outputs: array<f32>;
@group(0) @binding(2) var<storage, read_write> weights: array<f32>;
@group(0) @binding(3) var<uniform> params: DepthParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    if wg.y >= params.n_items {
        return;
    }
    let it = items[wg.y];
    let p = wg.x * 64u + lid;
    if p >= it.n_px {
        return;
    }
    let q = it.out_off + it.n_px + p * 12u;
    var ss = 0.0;
    for (var j = 0u; j < 12u; j++) {
        let v = outputs[q + j];
        ss += v * v;
    }
    let logit = outputs[it.out_off + p];
    weights[it.w_off + p] = sqrt(ss) / (1.0 + exp(-logit));
}
