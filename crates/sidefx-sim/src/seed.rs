//! Seeds derived from a run's seed, so what they drive is independent of
//! everything else and of the order it runs in.

/// A seed for episode `index` of a run seeded with `seed` (SplitMix64), so
/// episodes are independent of each other and of the order they run in.
pub fn episode_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        ^ index
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
