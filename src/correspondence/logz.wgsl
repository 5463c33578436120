// requires: correspondence/batch.wgsl
// Fused tiled online log-sum-exp: per cell u of every item, log Z_u = log Σ_j exp(q̄_u·k_j) and
// log A_u = log Σ_j exp(α·q̄_u·k_j) over all m keys of the item, without storing the n × m matrix. One workgroup
// of 64 invocations holds 512 cells of one item (grid x = cell tile, y = item), 8 per invocation in two vec4 lanes
// (register blocking: each key read from workgroup memory serves 8 cells; 7× the throughput of one cell per
// invocation on lavapipe). Keys stream through workgroup memory 64 at a time; each cell keeps a running max M
// and the sums Σ exp(s − M), Σ exp(α(s − M)), rescaled when M grows (branch-free selects, the same arithmetic per
// cell as the branching form).

const CELLS_PER_GROUP: u32 = 512u;

@group(0) @binding(0) var<storage, read> items: array<Item>;
@group(0) @binding(1) var<storage, read> cells: array<Cell>;
@group(0) @binding(2) var<storage, read> keys: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> logz: array<vec2<f32>>;
@group(0) @binding(4) var<uniform> params: BatchParams;

var<workgroup> tile: array<vec4<f32>, 192>;

fn query_part(it: Item, c: u32, n: u32, k: u32) -> vec4<f32> {
    if c < n {
        return cells[it.cell_off + c].q[k];
    }
    return vec4<f32>(0.0);
}

// Running sums of 4 cells: max m, Σ exp(s − m), Σ exp(α(s − m)).
struct Acc {
    mx: vec4<f32>,
    s1: vec4<f32>,
    sa: vec4<f32>,
}

fn acc_add(a: Acc, s: vec4<f32>, alpha: f32) -> Acc {
    let up = s > a.mx;
    let e = exp(-abs(s - a.mx));
    var o: Acc;
    o.s1 = select(a.s1 + e, a.s1 * e + 1.0, up);
    o.sa = select(a.sa + exp(alpha * (s - a.mx)), a.sa * pow(e, vec4<f32>(alpha)) + 1.0, up);
    o.mx = max(a.mx, s);
    return o;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let it = items[wg.y];
    let n = it.side * it.side;
    // Cell of lane r of block b: base + (4b + r)·64.
    let base = wg.x * CELLS_PER_GROUP + lid;
    var qa: array<vec4<f32>, 12>;
    var qb: array<vec4<f32>, 12>;
    for (var r = 0u; r < 4u; r++) {
        for (var k = 0u; k < 3u; k++) {
            qa[r * 3u + k] = query_part(it, base + r * 64u, n, k);
            qb[r * 3u + k] = query_part(it, base + (r + 4u) * 64u, n, k);
        }
    }
    let alpha = it.diameter_alpha_spread.y;
    var a = Acc(vec4<f32>(-3.4e38), vec4<f32>(0.0), vec4<f32>(0.0));
    var b = Acc(vec4<f32>(-3.4e38), vec4<f32>(0.0), vec4<f32>(0.0));
    let n_tiles = (it.m + 63u) / 64u;
    for (var t = 0u; t < n_tiles; t++) {
        let j_load = t * 64u + lid;
        if j_load < it.m {
            let kb = (it.key_off + j_load) * 3u;
            tile[lid * 3u] = keys[kb];
            tile[lid * 3u + 1u] = keys[kb + 1u];
            tile[lid * 3u + 2u] = keys[kb + 2u];
        }
        workgroupBarrier();
        let cnt = min(64u, it.m - t * 64u);
        for (var jj = 0u; jj < cnt; jj++) {
            let k0 = tile[jj * 3u];
            let k1 = tile[jj * 3u + 1u];
            let k2 = tile[jj * 3u + 2u];
            let sa = vec4<f32>(
                dot(qa[0], k0) + dot(qa[1], k1) + dot(qa[2], k2),
                dot(qa[3], k0) + dot(qa[4], k1) + dot(qa[5], k2),
                dot(qa[6], k0) + dot(qa[7], k1) + dot(qa[8], k2),
                dot(qa[9], k0) + dot(qa[10], k1) + dot(qa[11], k2),
            );
            let sb = vec4<f32>(
                dot(qb[0], k0) + dot(qb[1], k1) + dot(qb[2], k2),
                dot(qb[3], k0) + dot(qb[4], k1) + dot(qb[5], k2),
                dot(qb[6], k0) + dot(qb[7], k1) + dot(qb[8], k2),
                dot(qb[9], k0) + dot(qb[10], k1) + dot(qb[11], k2),
            );
            a = acc_add(a, sa, alpha);
            b = acc_add(b, sb, alpha);
        }
        workgroupBarrier();
    }
    for (var r = 0u; r < 4u; r++) {
        let ca = base + r * 64u;
        if ca < n {
            logz[it.cell_off + ca] = vec2<f32>(a.mx[r] + log(a.s1[r]), alpha * a.mx[r] + log(a.sa[r]));
        }
        let cb = base + (r + 4u) * 64u;
        if cb < n {
            logz[it.cell_off + cb] = vec2<f32>(b.mx[r] + log(b.s1[r]), alpha * b.mx[r] + log(b.sa[r]));
        }
    }
}
