// requires: correspondence/batch.wgsl, rng.wgsl, hypotheses/lambda_twist.wgsl
// One invocation per hypothesis h of an item (grid x = hypothesis tile, y = item): its four draws (cell, sample)
// → bearings K_s⁻¹(x, y, 1) of the cell centres and the samples' model points; P3P on the first three; the
// solution chosen by the 4th correspondence's reprojection error (mode 0) or at random as SurfEmb does (mode 1,
// uniform draw 0x80000000 + h of the item's stream); then SurfEmb's pruning: 2D spread of the first three cells ≥
// dist_2d_min·side, z_min < t_z < z_max with z = fx_s·d/(side·{20, 0.5}), and every first-three sample facing the
// camera, (R n)·(R X + t) < 0. Status: 0 kept, 1 invalid draw, 2 no P3P solution, 3 spread, 4 depth, 5 facing.

@group(0) @binding(0) var<storage, read> items: array<Item>;
@group(0) @binding(1) var<storage, read> draws: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> normals: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> hyps: array<Hyp>;
@group(0) @binding(5) var<uniform> params: BatchParams;

fn cell_xy(c: u32, side: u32) -> vec2<f32> {
    return vec2<f32>(f32(c % side), f32(c / side));
}

fn write(g: u32, r: mat3x3<f32>, t: vec3<f32>, status: u32, n_sol: u32) {
    var h: Hyp;
    h.rt[0] = vec4<f32>(r[0][0], r[1][0], r[2][0], t.x);
    h.rt[1] = vec4<f32>(r[0][1], r[1][1], r[2][1], t.y);
    h.rt[2] = vec4<f32>(r[0][2], r[1][2], r[2][2], t.z);
    h.status = status;
    h.n_solutions = n_sol;
    hyps[g] = h;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    p3p_opaque_bits = params.opaque_zero;
    let it = items[wg.y];
    let h = wg.x * 64u + lid;
    if h >= it.n_hyp {
        return;
    }
    let g = it.hyp_off + h;
    let eye = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    var px: array<vec2<f32>, 4>;
    var xs: array<vec3<f32>, 4>;
    var ys: array<vec3<f32>, 4>;
    for (var k = 0u; k < 4u; k++) {
        let dr = draws[g * 4u + k];
        if dr.x == 0xffffffffu || dr.y >= it.m {
            write(g, eye, vec3<f32>(0.0), 1u, 0u);
            return;
        }
        px[k] = cell_xy(dr.x, it.side);
        xs[k] = points[it.point_off + dr.y].xyz;
        ys[k] = normalize(vec3<f32>((px[k].x - it.k.z) / it.k.x, (px[k].y - it.k.w) / it.k.y, 1.0));
    }
    let res = p3p_solve(ys[0], ys[1], ys[2], xs[0], xs[1], xs[2]);
    if res.count == 0u {
        write(g, eye, vec3<f32>(0.0), 2u, 0u);
        return;
    }
    var best = 0u;
    if it.mode == 1u {
        best = min(u32(rng_f32_at(it.rng_key, 0x80000000u + h) * f32(res.count)), res.count - 1u);
    } else {
        var best_err = 3.4e38;
        for (var s = 0u; s < res.count; s++) {
            let p = res.r[s] * xs[3] + res.t[s];
            var err = 3.0e38;
            if p.z > 0.0 {
                let e = vec2<f32>(it.k.x * p.x / p.z + it.k.z, it.k.y * p.y / p.z + it.k.w) - px[3];
                err = dot(e, e);
            }
            if err < best_err {
                best_err = err;
                best = s;
            }
        }
    }
    let r = res.r[best];
    let t = res.t[best];
    let spread = max(distance(px[0], px[1]), max(distance(px[0], px[2]), distance(px[1], px[2])));
    var status = 0u;
    let side = f32(it.side);
    let d = it.diameter_alpha_spread.x;
    let z_min = it.k.x * d / (side * 20.0);
    let z_max = it.k.x * d / (side * 0.5);
    if spread < it.diameter_alpha_spread.z * side {
        status = 3u;
    } else if !(t.z > z_min && t.z < z_max) {
        status = 4u;
    } else {
        for (var k = 0u; k < 3u; k++) {
            let dr = draws[g * 4u + k];
            let nrm = r * normals[it.point_off + dr.y].xyz;
            if !(dot(nrm, r * xs[k] + t) < 0.0) {
                status = 5u;
            }
        }
    }
    write(g, r, t, status, res.count);
}
