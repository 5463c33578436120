// Fills `len` u32 words of `data` with `value`: clears z-buffers, poisons outputs before a kernel under test.
// Dispatched on a 2-D grid (see src/gpu/split.rs): linear workgroup = wg.y * num_workgroups.x + wg.x.

struct Params {
    len: u32,
    value: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read_write> data: array<u32>;
@group(0) @binding(1) var<uniform> params: Params;

@compute @workgroup_size(64)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = (wg.y * nwg.x + wg.x) * 64u + lid;
    if i < params.len {
        data[i] = params.value;
    }
}
