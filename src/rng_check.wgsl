// requires: rng.wgsl
// Writes draws first..first+n of one stream (u32 and f32) so tests can hold the WGSL RNG against src/rng.rs.

struct Params {
    key: vec4<u32>,
    first: u32,
    n: u32,
    groups_x: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read_write> out_u32: array<u32>;
@group(0) @binding(1) var<storage, read_write> out_f32: array<f32>;
@group(0) @binding(2) var<uniform> params: Params;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = (wg.y * params.groups_x + wg.x) * 64u + lid;
    if i >= params.n {
        return;
    }
    out_u32[i] = rng_u32_at(params.key, params.first + i);
    out_f32[i] = rng_f32_at(params.key, params.first + i);
}
