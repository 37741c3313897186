//! Episode seeds: one hash of (run seed, slot, episode) that every batch of
//! games and every trainer draw derives its seed from.

/// The seed of episode `episode` of game `index` in a
/// [`VecGame`](crate::VecGame) made with `base`: a SplitMix64 hash of the
/// three, so every episode of every slot gets its own seed and the sequence
/// does not depend on thread timing.
pub fn episode_seed(base: u64, index: usize, episode: u64) -> u64 {
    let mut z = base
        ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ episode.wrapping_mul(0xD1B5_4A32_D192_ED03);
    for _ in 0..2 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}
