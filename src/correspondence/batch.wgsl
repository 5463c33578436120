// The batch layouts shared by the correspondence and hypothesis kernels; the Rust twins (same field order, std430)
// are in src/correspondence/batch.rs. Kernels pull this file in with `// requires: correspondence/batch.wgsl`.

struct Item {
    key_off: u32,
    m: u32,
    point_off: u32,
    cell_off: u32,
    side: u32,
    hyp_off: u32,
    n_hyp: u32,
    mode: u32,
    out_off: u32,
    res: u32,
    scale: u32,
    _pad0: u32,
    k: vec4<f32>,
    rng_key: vec4<u32>,
    diameter_alpha_spread: vec4<f32>,
}

struct Cell {
    q: array<vec4<f32>, 3>,
    l_plus: f32,
    l_minus: f32,
    p_mask: f32,
    _pad0: f32,
}

struct Hyp {
    rt: array<vec4<f32>, 3>,
    status: u32,
    n_solutions: u32,
    _pad0: u32,
    _pad1: u32,
}

// The uniform block of every batch kernel (`BatchParams` in src/correspondence/batch.rs).
struct BatchParams {
    n_items: u32,
    // Workgroups along x of a linearised grid (kernels that need it).
    groups_x: u32,
    // 0, set by the host; P3P's compensated arithmetic reads it (see p3p_opaque in p3p.wgsl).
    opaque_zero: u32,
    _pad0: u32,
}
