// Device peaks for the benchmark's floors. `fma_chain`: each thread runs `iters` rounds of two independent
// vec4 fma chains (8 fma = 16 FLOP per round) and writes their sum so the compiler keeps the work. `copy`:
// dst[i] = src[i] (vec4), the bandwidth floor (bytes read + written).
// Dispatched on a 2-D grid (src/gpu/split.rs): linear workgroup = wg.y * num_workgroups.x + wg.x.

struct Params {
    len: u32,
    iters: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> dst: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> params: Params;

@compute @workgroup_size(64)
fn fma_chain(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = (wg.y * nwg.x + wg.x) * 64u + lid;
    if i >= params.len {
        return;
    }
    let s = src[i];
    var a = s;
    var b = s.wzyx;
    let m = vec4<f32>(0.999, 0.998, 0.997, 0.996);
    let c = vec4<f32>(0.001, 0.002, 0.003, 0.004);
    for (var k = 0u; k < params.iters; k++) {
        a = fma(a, m, c);
        b = fma(b, m, c);
    }
    dst[i] = a + b;
}

@compute @workgroup_size(64)
fn copy(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = (wg.y * nwg.x + wg.x) * 64u + lid;
    if i < params.len {
        dst[i] = src[i];
    }
}
