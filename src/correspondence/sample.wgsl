// requires: correspondence/batch.wgsl, rng.wgsl
// Sampling of 4-point correspondence sets, SurfEmb's joint draw over (cell, surface sample) with weights
// W(u, j)^α, done as a cell draw from Σ_j W(u, j)^α followed by a sample draw from W(u, ·)^α within the cell.
// `cell_cdf`: one workgroup per item writes the inclusive CDF over cells of w_u = P_mask(u)^α·exp(log A_u − α log Z_u)
// (log A, log Z from logz.wgsl). `draw`: four draws d = 4·h + k per invocation (one vec4 lane each); uniforms are draws
// 2d (cell) and 2d + 1 (sample) of the item's counter-based stream; the cell is the first with cdf > u·total, the
// sample the first j whose running Σ exp(α s_j − log A_u) exceeds u'. Keys stream through workgroup memory.
// An item whose cells all weigh 0 writes (0xffffffff, 0xffffffff) draws.

@group(0) @binding(0) var<storage, read> items: array<Item>;
@group(0) @binding(1) var<storage, read> cells: array<Cell>;
@group(0) @binding(2) var<storage, read> keys: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> logz: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read_write> cdf: array<f32>;
@group(0) @binding(5) var<storage, read_write> draws: array<vec2<u32>>;
@group(0) @binding(6) var<uniform> params: BatchParams;

var<workgroup> partial: array<f32, 64>;
var<workgroup> tile: array<vec4<f32>, 192>;
var<workgroup> n_done: atomic<u32>;
var<workgroup> all_done: u32;

fn cell_weight(it: Item, c: u32) -> f32 {
    let alpha = it.diameter_alpha_spread.y;
    let p = cells[it.cell_off + c].p_mask;
    if !(p > 0.0) {
        return 0.0;
    }
    let lz = logz[it.cell_off + c];
    return exp(alpha * log(p) + lz.y - alpha * lz.x);
}

@compute @workgroup_size(64)
fn cell_cdf(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let it = items[wg.x];
    let n = it.side * it.side;
    let chunk = (n + 63u) / 64u;
    let lo = min(lid * chunk, n);
    let hi = min(lo + chunk, n);
    var s = 0.0;
    for (var c = lo; c < hi; c++) {
        s += cell_weight(it, c);
    }
    partial[lid] = s;
    workgroupBarrier();
    if lid == 0u {
        var acc = 0.0;
        for (var i = 0u; i < 64u; i++) {
            let v = partial[i];
            partial[i] = acc;
            acc += v;
        }
    }
    workgroupBarrier();
    var acc = partial[lid];
    for (var c = lo; c < hi; c++) {
        acc += cell_weight(it, c);
        cdf[it.cell_off + c] = acc;
    }
}

// Draws one invocation handles (one vec4 lane each): each key read from workgroup memory serves 4 draws.
const DRAWS_PER_INVOCATION: u32 = 4u;

// The first cell of item `it` with cdf > goal (binary search over the inclusive CDF).
fn find_cell(it: Item, n: u32, goal: f32) -> u32 {
    var lo = 0u;
    var hi = n - 1u;
    while lo < hi {
        let mid = (lo + hi) / 2u;
        if cdf[it.cell_off + mid] > goal {
            hi = mid;
        } else {
            lo = mid + 1u;
        }
    }
    return lo;
}

@compute @workgroup_size(64)
fn draw(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let it = items[wg.y];
    let n = it.side * it.side;
    let alpha = it.diameter_alpha_spread.y;
    if lid == 0u {
        atomicStore(&n_done, 0u);
    }
    workgroupBarrier();
    let total = cdf[it.cell_off + n - 1u];
    // Lane r is draw d = wg.x·256 + r·64 + lid.
    var cell = vec4<u32>(0xffffffffu);
    var goal2 = vec4<f32>(0.0);
    var la = vec4<f32>(0.0);
    var done = vec4<bool>(true);
    var q: array<vec4<f32>, 12>;
    for (var r = 0u; r < 4u; r++) {
        let d = wg.x * 64u * DRAWS_PER_INVOCATION + r * 64u + lid;
        q[r * 3u] = vec4<f32>(0.0);
        q[r * 3u + 1u] = vec4<f32>(0.0);
        q[r * 3u + 2u] = vec4<f32>(0.0);
        if d < 4u * it.n_hyp && total > 0.0 {
            let c = find_cell(it, n, rng_f32_at(it.rng_key, 2u * d) * total);
            cell[r] = c;
            goal2[r] = rng_f32_at(it.rng_key, 2u * d + 1u);
            let cc = cells[it.cell_off + c];
            q[r * 3u] = cc.q[0];
            q[r * 3u + 1u] = cc.q[1];
            q[r * 3u + 2u] = cc.q[2];
            la[r] = logz[it.cell_off + c].y;
            done[r] = false;
        }
    }
    let q00 = q[0]; let q01 = q[1]; let q02 = q[2];
    let q10 = q[3]; let q11 = q[4]; let q12 = q[5];
    let q20 = q[6]; let q21 = q[7]; let q22 = q[8];
    let q30 = q[9]; let q31 = q[10]; let q32 = q[11];
    if all(done) {
        atomicAdd(&n_done, 1u);
    }
    var acc = vec4<f32>(0.0);
    var pick = vec4<u32>(0xffffffffu);
    var last_pos = vec4<u32>(0xffffffffu);
    let n_tiles = (it.m + 63u) / 64u;
    for (var t = 0u; t < n_tiles; t++) {
        let j_load = t * 64u + lid;
        if j_load < it.m {
            let b = (it.key_off + j_load) * 3u;
            tile[lid * 3u] = keys[b];
            tile[lid * 3u + 1u] = keys[b + 1u];
            tile[lid * 3u + 2u] = keys[b + 2u];
        }
        workgroupBarrier();
        if !all(done) {
            let cnt = min(64u, it.m - t * 64u);
            for (var jj = 0u; jj < cnt; jj++) {
                let k0 = tile[jj * 3u];
                let k1 = tile[jj * 3u + 1u];
                let k2 = tile[jj * 3u + 2u];
                let s = vec4<f32>(
                    dot(q00, k0) + dot(q01, k1) + dot(q02, k2),
                    dot(q10, k0) + dot(q11, k1) + dot(q12, k2),
                    dot(q20, k0) + dot(q21, k1) + dot(q22, k2),
                    dot(q30, k0) + dot(q31, k1) + dot(q32, k2),
                );
                let w = exp(alpha * s - la);
                let live = !done;
                let j = vec4<u32>(t * 64u + jj);
                last_pos = select(last_pos, j, live & (w > vec4<f32>(0.0)));
                acc = select(acc, acc + w, live);
                let hit = live & (acc > goal2);
                pick = select(pick, j, hit);
                done = done | hit;
                if all(done) {
                    break;
                }
            }
            if all(done) {
                atomicAdd(&n_done, 1u);
            }
        }
        workgroupBarrier();
        if lid == 0u {
            all_done = atomicLoad(&n_done);
        }
        if workgroupUniformLoad(&all_done) == 64u {
            break;
        }
    }
    for (var r = 0u; r < 4u; r++) {
        let d = wg.x * 64u * DRAWS_PER_INVOCATION + r * 64u + lid;
        if d < 4u * it.n_hyp {
            if cell[r] == 0xffffffffu {
                draws[it.hyp_off * 4u + d] = vec2<u32>(0xffffffffu, 0xffffffffu);
            } else {
                // Rounding left the running sum short of u': the last sample with positive weight.
                var p = pick[r];
                if p == 0xffffffffu {
                    p = last_pos[r];
                }
                draws[it.hyp_off * 4u + d] = vec2<u32>(cell[r], p);
            }
        }
    }
}
