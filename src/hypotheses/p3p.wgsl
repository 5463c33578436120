// requires: hypotheses/lambda_twist.wgsl
// Batch P3P: one invocation per problem; four solution slots (rows of [R | t]) plus a count per problem.
// Dispatched on a 2-D grid (src/gpu/split.rs): linear workgroup = wg.y * num_workgroups.x + wg.x.

struct Problem {
    bearings: array<vec4<f32>, 3>,
    points: array<vec4<f32>, 3>,
}

struct Solution {
    rt: array<vec4<f32>, 3>,
}

struct Params {
    n: u32,
    groups_x: u32,
    // 0, set by the host; read so the compiler cannot treat it as a constant (see p3p_opaque).
    opaque_zero: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> problems: array<Problem>;
@group(0) @binding(1) var<storage, read_write> solutions: array<Solution>;
@group(0) @binding(2) var<storage, read_write> counts: array<u32>;
@group(0) @binding(3) var<uniform> params: Params;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = (wg.y * params.groups_x + wg.x) * 64u + lid;
    if i >= params.n {
        return;
    }
    p3p_opaque_bits = params.opaque_zero;
    let p = problems[i];
    let res = p3p_solve(p.bearings[0].xyz, p.bearings[1].xyz, p.bearings[2].xyz, p.points[0].xyz, p.points[1].xyz, p.points[2].xyz);
    for (var k = 0u; k < res.count; k++) {
        let r = res.r[k];
        let t = res.t[k];
        // WGSL matrices are column-major: r[c][row].
        var s: Solution;
        s.rt[0] = vec4<f32>(r[0][0], r[1][0], r[2][0], t.x);
        s.rt[1] = vec4<f32>(r[0][1], r[1][1], r[2][1], t.y);
        s.rt[2] = vec4<f32>(r[0][2], r[1][2], r[2][2], t.z);
        solutions[i * 4u + k] = s;
    }
    counts[i] = res.count;
}
