// Refinement objective and gradient (SurfEmb §4.10) for a batch of evaluations, each an (item, R = exp([ω]×)·R0,
// t) pair, the images read where the estimator left them. Entry `partial`: a 256-wide workgroup per (chunk of
// PTS_PER_GROUP surface points, evaluation) projects each point p = R·X + t with K_crop, samples f = q·k − logZ bilinearly with border clamping (grid_sample with
// align_corners=False, padding 'border': pixel centres at integer coordinates) and sums the value, Σ (R X) × ∂f/∂p
// and Σ ∂f/∂p in workgroup memory; points with p_z ≤ 1e-9 add nothing. Entry `finish`: one workgroup per
// evaluation sums its chunks and writes E = −½·Σf/N and ∇E = −½/N·(J_lᵀ Σ (R X) × ∂f/∂p, Σ ∂f/∂p) (the ω part
// is the chain rule through ∂(R y)/∂ω = −[R y]× J_l(ω)). The f64 twin is `refine::Objective::eval`.

struct Problem {
    // First f32 of the item's res²×12 queries (pixel-major) in `queries`.
    q_off: u32,
    // First pixel of the item's log Z in `logz` (x of each cell).
    logz_off: u32,
    res: u32,
    // First surface point (points: one vec4 each; keys: 3 vec4 each).
    pt_off: u32,
    n_pts: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    // fx, fy, cx, cy.
    k: vec4<f32>,
}

struct Eval {
    // Rows of R in xyz, t in w.
    rt: array<vec4<f32>, 3>,
    // Rows of J_l(ω) in xyz.
    jl: array<vec4<f32>, 3>,
    // The problem (item) evaluated.
    problem: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct Params {
    n_evals: u32,
    // Chunks per evaluation (grid x of `partial`).
    n_chunks: u32,
    _pad0: u32,
    _pad1: u32,
}

const WG: u32 = 256u;
const PTS_PER_GROUP: u32 = 2048u;
const FIN_WG: u32 = 64u;

@group(0) @binding(0) var<storage, read> problems: array<Problem>;
// The estimator's outputs buffer (or an upload): each item's queries from q_off on.
@group(0) @binding(1) var<storage, read> queries: array<f32>;
// The log-partition batch's cells (logZ, ·) (or an upload).
@group(0) @binding(2) var<storage, read> logz: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> keys: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> evals: array<Eval>;
// Per (evaluation, chunk): (Σ f, Σ (R X) × ∂f/∂p), (Σ ∂f/∂p, 0).
@group(0) @binding(6) var<storage, read_write> partials: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> result: array<vec4<f32>>;
@group(0) @binding(8) var<uniform> params: Params;

var<workgroup> red_a: array<vec4<f32>, WG>;
var<workgroup> red_b: array<vec4<f32>, WG>;

fn pixel_f(pb: Problem, pix: u32, k0: vec4<f32>, k1: vec4<f32>, k2: vec4<f32>) -> f32 {
    let o = pb.q_off + pix * 12u;
    let q0 = vec4<f32>(queries[o], queries[o + 1u], queries[o + 2u], queries[o + 3u]);
    let q1 = vec4<f32>(queries[o + 4u], queries[o + 5u], queries[o + 6u], queries[o + 7u]);
    let q2 = vec4<f32>(queries[o + 8u], queries[o + 9u], queries[o + 10u], queries[o + 11u]);
    return dot(q0, k0) + dot(q1, k1) + dot(q2, k2) - logz[pb.logz_off + pix].x;
}

// (Σ f, Σ (R X) × ∂f/∂p) and (∂f/∂p, 0) of point i.
fn point_terms(pb: Problem, ev: Eval, i: u32) -> array<vec4<f32>, 2> {
    var out: array<vec4<f32>, 2>;
    out[0] = vec4<f32>(0.0);
    out[1] = vec4<f32>(0.0);
    let x = points[pb.pt_off + i].xyz;
    let ry = vec3<f32>(dot(ev.rt[0].xyz, x), dot(ev.rt[1].xyz, x), dot(ev.rt[2].xyz, x));
    let p = ry + vec3<f32>(ev.rt[0].w, ev.rt[1].w, ev.rt[2].w);
    if !(p.z > 1e-9) {
        return out;
    }
    let u = pb.k.x * p.x / p.z + pb.k.z;
    let v = pb.k.y * p.y / p.z + pb.k.w;
    let maxf = f32(pb.res - 1u);
    let uc = clamp(u, 0.0, maxf);
    let vc = clamp(v, 0.0, maxf);
    let x0 = min(u32(floor(uc)), pb.res - 2u);
    let y0 = min(u32(floor(vc)), pb.res - 2u);
    let fx = uc - f32(x0);
    let fy = vc - f32(y0);
    let ko = (pb.pt_off + i) * 3u;
    let k0 = keys[ko];
    let k1 = keys[ko + 1u];
    let k2 = keys[ko + 2u];
    let a = pixel_f(pb, y0 * pb.res + x0, k0, k1, k2);
    let b = pixel_f(pb, y0 * pb.res + x0 + 1u, k0, k1, k2);
    let c = pixel_f(pb, (y0 + 1u) * pb.res + x0, k0, k1, k2);
    let d = pixel_f(pb, (y0 + 1u) * pb.res + x0 + 1u, k0, k1, k2);
    let val = (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy;
    var du = 0.0;
    if u > 0.0 && u < maxf {
        du = (b - a) * (1.0 - fy) + (d - c) * fy;
    }
    var dv = 0.0;
    if v > 0.0 && v < maxf {
        dv = (c - a) * (1.0 - fx) + (d - b) * fx;
    }
    let dp = vec3<f32>(
        du * pb.k.x / p.z,
        dv * pb.k.y / p.z,
        -(du * pb.k.x * p.x + dv * pb.k.y * p.y) / (p.z * p.z),
    );
    out[0] = vec4<f32>(val, cross(ry, dp));
    out[1] = vec4<f32>(dp, 0.0);
    return out;
}

@compute @workgroup_size(256)
fn partial(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let chunk = wg.x;
    let e = wg.y;
    var acc_a = vec4<f32>(0.0);
    var acc_b = vec4<f32>(0.0);
    if e < params.n_evals {
        let ev = evals[e];
        let pb = problems[ev.problem];
        let end = min((chunk + 1u) * PTS_PER_GROUP, pb.n_pts);
        for (var i = chunk * PTS_PER_GROUP + lid; i < end; i += WG) {
            let t = point_terms(pb, ev, i);
            acc_a += t[0];
            acc_b += t[1];
        }
    }
    red_a[lid] = acc_a;
    red_b[lid] = acc_b;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if lid < s {
            red_a[lid] += red_a[lid + s];
            red_b[lid] += red_b[lid + s];
        }
        workgroupBarrier();
    }
    if lid == 0u && e < params.n_evals {
        let o = (e * params.n_chunks + chunk) * 2u;
        partials[o] = red_a[0];
        partials[o + 1u] = red_b[0];
    }
}

var<workgroup> fin_a: array<vec4<f32>, FIN_WG>;
var<workgroup> fin_b: array<vec4<f32>, FIN_WG>;

@compute @workgroup_size(64)
fn finish(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let e = wg.x;
    var acc_a = vec4<f32>(0.0);
    var acc_b = vec4<f32>(0.0);
    if e < params.n_evals {
        for (var c = lid; c < params.n_chunks; c += FIN_WG) {
            let o = (e * params.n_chunks + c) * 2u;
            acc_a += partials[o];
            acc_b += partials[o + 1u];
        }
    }
    fin_a[lid] = acc_a;
    fin_b[lid] = acc_b;
    workgroupBarrier();
    for (var s = FIN_WG / 2u; s > 0u; s >>= 1u) {
        if lid < s {
            fin_a[lid] += fin_a[lid + s];
            fin_b[lid] += fin_b[lid + s];
        }
        workgroupBarrier();
    }
    if lid == 0u && e < params.n_evals {
        let ev = evals[e];
        let n = f32(problems[ev.problem].n_pts);
        let sc = -0.5 / n;
        let m = fin_a[0].yzw;
        // J_lᵀ m: column j of J_l dotted with m.
        let gw = vec3<f32>(
            ev.jl[0].x * m.x + ev.jl[1].x * m.y + ev.jl[2].x * m.z,
            ev.jl[0].y * m.x + ev.jl[1].y * m.y + ev.jl[2].y * m.z,
            ev.jl[0].z * m.x + ev.jl[1].z * m.y + ev.jl[2].z * m.z,
        );
        result[e * 2u] = vec4<f32>(fin_a[0].x * sc, gw * sc);
        result[e * 2u + 1u] = vec4<f32>(fin_b[0].xyz * sc, n);
    }
}
