//! Deriving independent RNG seeds from tuples like (job seed, branch, step).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64's finaliser: a bijective mix of 64 bits.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A seed that depends on every part and on their order.
pub fn derive_seed(parts: &[u64]) -> u64 {
    let mut h = 0x6a09_e667_f3bc_c908u64;
    for &p in parts {
        h = mix64(h ^ mix64(p.wrapping_add(0x9e37_79b9_7f4a_7c15)));
    }
    h
}

/// A ChaCha8 generator seeded from `parts` (see [`derive_seed`]).
pub fn rng_for(parts: &[u64]) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(derive_seed(parts))
}

/// Domain tags, so that different uses of the same (seed, step) draw unrelated streams.
pub mod tags {
    pub const SAMPLER: u64 = 0x5341_4d50; // "SAMP"
    pub const AUGMENT: u64 = 0x4155_474d; // "AUGM"
    pub const SCENE: u64 = 0x5343_454e; // "SCEN"
    pub const LIDAR: u64 = 0x4c49_4441; // "LIDA"
    pub const SPLIT: u64 = 0x5350_4c54; // "SPLT"
    pub const SENSOR: u64 = 0x5345_4e53; // "SENS"
}
