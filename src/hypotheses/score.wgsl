// requires: correspondence/batch.wgsl
// Scores every kept hypothesis (SurfEmb §4.9), one workgroup of 256 per hypothesis (grid x = hypothesis, y = item):
// all m surface samples are projected with K_s and rounded half to even; a per-cell z-buffer in workgroup memory
// keeps the nearest sample (pass 1: atomicMin of an order-preserving depth key, 0 when z ≤ 0 so such cells are
// excluded; pass 2: a sample matching the minimum swaps in its index + 1, first swap wins on exact ties); pass 3
// sums L⁺ over rendered cells V and L⁻ elsewhere, and C(u, j(u)) = max over the 3×3 neighbourhood u' of
// q̄_u'·k_j − log Z_u' over V. score = mask/(n ln 2) + coord/(|V| ln m); −∞ when V is empty or the hypothesis was
// pruned. Out: (score, mask term, coord term, |V|).

// Largest grid the workgroup z-buffer holds: 74 × 74 cells (a 224 crop down-sampled by 3).
const MAX_CELLS: u32 = 5476u;
const WG: u32 = 256u;

@group(0) @binding(0) var<storage, read> items: array<Item>;
@group(0) @binding(1) var<storage, read> cells: array<Cell>;
@group(0) @binding(2) var<storage, read> keys: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> logz: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> hyps: array<Hyp>;
@group(0) @binding(6) var<storage, read_write> scores: array<vec4<f32>>;
@group(0) @binding(7) var<uniform> params: BatchParams;

var<workgroup> zb: array<atomic<u32>, MAX_CELLS>;
var<workgroup> red_mask: array<f32, WG>;
var<workgroup> red_coord: array<f32, WG>;
var<workgroup> red_n: array<u32, WG>;
var<workgroup> keep: u32;

// (cell index or 0xffffffff when outside the grid, depth key: 0 for z ≤ 0, else the z bits with the top bit set).
fn project(r: mat3x3<f32>, t: vec3<f32>, it: Item, j: u32) -> vec2<u32> {
    let p = r * points[it.point_off + j].xyz + t;
    if p.z == 0.0 {
        return vec2<u32>(0xffffffffu, 0u);
    }
    let u = round(it.k.x * p.x / p.z + it.k.z);
    let v = round(it.k.y * p.y / p.z + it.k.w);
    let side = f32(it.side);
    if !(u >= 0.0 && u < side && v >= 0.0 && v < side) {
        return vec2<u32>(0xffffffffu, 0u);
    }
    var key = 0u;
    if p.z > 0.0 {
        key = bitcast<u32>(p.z) | 0x80000000u;
    }
    return vec2<u32>(u32(v) * it.side + u32(u), key);
}

fn coord_term(it: Item, c: u32, j: u32) -> f32 {
    let k0 = keys[(it.key_off + j) * 3u];
    let k1 = keys[(it.key_off + j) * 3u + 1u];
    let k2 = keys[(it.key_off + j) * 3u + 2u];
    let x = i32(c % it.side);
    let y = i32(c / it.side);
    let side = i32(it.side);
    var best = -3.4e38;
    for (var dy = -1; dy <= 1; dy++) {
        for (var dx = -1; dx <= 1; dx++) {
            let xx = x + dx;
            let yy = y + dy;
            if xx >= 0 && xx < side && yy >= 0 && yy < side {
                let u = it.cell_off + u32(yy * side + xx);
                let q = cells[u].q;
                let s = dot(q[0], k0) + dot(q[1], k1) + dot(q[2], k2) - logz[u].x;
                best = max(best, s);
            }
        }
    }
    return best;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let it = items[wg.y];
    let h = wg.x;
    let n = it.side * it.side;
    if lid == 0u {
        keep = 0u;
        if h < it.n_hyp && hyps[it.hyp_off + h].status == 0u && n <= MAX_CELLS {
            keep = 1u;
        }
    }
    let kept = workgroupUniformLoad(&keep);
    if kept == 0u {
        if lid == 0u && h < it.n_hyp {
            scores[it.hyp_off + h] = vec4<f32>(bitcast<f32>(0xff800000u), 0.0, 0.0, 0.0);
        }
        return;
    }
    let hy = hyps[it.hyp_off + h];
    let r = transpose(mat3x3<f32>(hy.rt[0].xyz, hy.rt[1].xyz, hy.rt[2].xyz));
    let t = vec3<f32>(hy.rt[0].w, hy.rt[1].w, hy.rt[2].w);
    for (var c = lid; c < n; c += WG) {
        atomicStore(&zb[c], 0xffffffffu);
    }
    workgroupBarrier();
    for (var j = lid; j < it.m; j += WG) {
        let pr = project(r, t, it, j);
        let c = pr.x;
        if c != 0xffffffffu {
            atomicMin(&zb[c], pr.y);
        }
    }
    workgroupBarrier();
    for (var j = lid; j < it.m; j += WG) {
        let pr = project(r, t, it, j);
        let c = pr.x;
        let key = pr.y;
        if c != 0xffffffffu && key != 0u {
            loop {
                let res = atomicCompareExchangeWeak(&zb[c], key, j + 1u);
                if res.exchanged || res.old_value != key {
                    break;
                }
            }
        }
    }
    workgroupBarrier();
    var sm = 0.0;
    var sc = 0.0;
    var nv = 0u;
    for (var c = lid; c < n; c += WG) {
        let v = atomicLoad(&zb[c]);
        let cell = cells[it.cell_off + c];
        if v >= 1u && v <= it.m {
            sm += cell.l_plus;
            sc += coord_term(it, c, v - 1u);
            nv += 1u;
        } else {
            sm += cell.l_minus;
        }
    }
    red_mask[lid] = sm;
    red_coord[lid] = sc;
    red_n[lid] = nv;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s / 2u) {
        if lid < s {
            red_mask[lid] += red_mask[lid + s];
            red_coord[lid] += red_coord[lid + s];
            red_n[lid] += red_n[lid + s];
        }
        workgroupBarrier();
    }
    if lid == 0u {
        let mask = red_mask[0] / (f32(n) * 0.69314718);
        let nvis = red_n[0];
        var coord = bitcast<f32>(0xff800000u);
        if nvis > 0u {
            coord = red_coord[0] / (f32(nvis) * log(f32(it.m)));
        }
        scores[it.hyp_off + h] = vec4<f32>(mask + coord, mask, coord, f32(nvis));
    }
}
