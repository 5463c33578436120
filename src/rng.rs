//! Counter-based random numbers: every draw is a pure function of (seed, stream, counter), so a kernel and its CPU
//! reference draw the same numbers in any order. The WGSL twin lives in `src/rng.wgsl`.

/// Chris Wellons' `lowbias32` integer hash (bias ≈ 0.17): one round of mixing.
#[inline]
pub fn mix32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Hash of a key of five words; the order matters.
#[inline]
pub fn hash5(k: [u32; 5]) -> u32 {
    let mut h = mix32(k[0] ^ 0x9e37_79b9);
    for &w in &k[1..] {
        h = mix32(h ^ w);
    }
    h
}

/// A stream of random numbers keyed by a 64-bit seed and three stream words (e.g. member, detection, purpose).
#[derive(Clone, Debug)]
pub struct CounterRng {
    key: [u32; 4],
    counter: u32,
}

impl CounterRng {
    /// Stream `(seed, stream)` starting at draw 0.
    pub fn new(seed: u64, stream: [u32; 3]) -> Self {
        let key = [seed as u32 ^ stream[0].rotate_left(7), (seed >> 32) as u32, stream[1], stream[2]];
        CounterRng { key, counter: 0 }
    }

    /// The stream whose `key()` is `key`, at draw 0 (kernels receive keys; CPU replays rebuild the stream).
    pub fn from_key(key: [u32; 4]) -> Self {
        CounterRng { key, counter: 0 }
    }

    /// The four key words as the GPU receives them.
    pub fn key(&self) -> [u32; 4] {
        self.key
    }

    /// Draw number `i` of this stream, independent of the state.
    #[inline]
    pub fn u32_at(&self, i: u32) -> u32 {
        hash5([self.key[0], self.key[1], self.key[2], self.key[3], i])
    }

    /// The next 32 random bits.
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        let x = self.u32_at(self.counter);
        self.counter = self.counter.wrapping_add(1);
        x
    }

    /// Uniform in [0, 1) with 24 bits, exactly as the WGSL twin computes it.
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform in [0, 1) with 53 bits (two draws), for CPU-only work.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        let hi = (self.next_u32() >> 5) as u64; // 27 bits
        let lo = (self.next_u32() >> 6) as u64; // 26 bits
        ((hi << 26) | lo) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// Uniform integer in 0..n (n > 0), by Lemire's multiply-shift (bias below 2^-32·n).
    #[inline]
    pub fn below(&mut self, n: u32) -> u32 {
        ((self.next_u32() as u64 * n as u64) >> 32) as u32
    }

    /// Standard normal (Box–Muller, two draws).
    pub fn next_normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A seed derived from a name (FNV-1a 64), for tests and for per-object streams.
pub fn seed_from_name(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
