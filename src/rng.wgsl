// Counter-based random numbers, bit for bit the twin of src/rng.rs: `rng_u32_at(key, i)` equals
// `CounterRng::u32_at(i)` for the stream whose `key()` is `key`, and `rng_f32_at` equals its `next_f32` for draw i.
// Functions only: kernels that draw name this file in their `// requires:` line.

fn rng_mix32(x_in: u32) -> u32 {
    var x = x_in;
    x = x ^ (x >> 16u);
    x = x * 0x7feb352du;
    x = x ^ (x >> 15u);
    x = x * 0x846ca68bu;
    x = x ^ (x >> 16u);
    return x;
}

fn rng_hash5(k0: u32, k1: u32, k2: u32, k3: u32, k4: u32) -> u32 {
    var h = rng_mix32(k0 ^ 0x9e3779b9u);
    h = rng_mix32(h ^ k1);
    h = rng_mix32(h ^ k2);
    h = rng_mix32(h ^ k3);
    h = rng_mix32(h ^ k4);
    return h;
}

fn rng_u32_at(key: vec4<u32>, i: u32) -> u32 {
    return rng_hash5(key.x, key.y, key.z, key.w, i);
}

// Uniform in [0, 1) with 24 bits.
fn rng_f32_at(key: vec4<u32>, i: u32) -> f32 {
    return f32(rng_u32_at(key, i) >> 8u) * (1.0 / 16777216.0);
}
