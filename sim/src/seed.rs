//! Episode seeds: which rooms training, the learner's validation and `eval` run on.
//!
//! An episode's seed picks its procedural room, its random start and its sensor noise. Every
//! process derives its seeds here, with SplitMix64 ([`splitmix64`]), and the two top bits keep the
//! sets apart:
//!
//! | set | who | bit 63 ([`HELD_OUT_SEED_BIT`]) | bit 62 ([`VALIDATION_SEED_BIT`]) |
//! | --- | --- | --- | --- |
//! | training | the actors, [`episode_seed`] | 0 | either |
//! | validation | the learner's rounds and final selection, [`validation_seed`] | 0 | 1 |
//! | held-out | `eval --maps heldout`, [`held_out_seed`] | 1 | either |
//! | fixed maps | `eval`'s starts on `simple`, `obstacles` and map files, [`fixed_map_seed`] | 0 | either |
//!
//! Held-out seeds differ from every training and validation seed in bit 63. Validation seeds
//! differ from training seeds only by chance: training seeds may have bit 62 set (63 random
//! bits), so a training episode repeats a validation room only if its seed equals one of the
//! validation seeds exactly (odds about 2^-29 for a million training episodes against 20,000
//! validation seeds). Fixed-map seeds choose start poses and noise only: the map is fixed.

/// Episode seeds with this bit set are reserved for evaluation on held-out procedural maps:
/// training seeds (and validation seeds) always have it clear.
pub const HELD_OUT_SEED_BIT: u64 = 1 << 63;

/// Validation episode seeds have this bit set (and [`HELD_OUT_SEED_BIT`] clear).
pub const VALIDATION_SEED_BIT: u64 = 1 << 62;

/// The learner's final selection scores its candidates on the validation seeds from this index
/// on; a validation round's are 0..N (`learner.validate_episodes`, at most 10,000).
pub const FINAL_SELECTION_SEED_INDEX: u64 = 1 << 32;

/// The golden-ratio increment of SplitMix64.
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijective mix of the 64 bits.
fn finalize(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 of `seed` and a stream index `k`: distinct seeds from one.
pub fn splitmix64(seed: u64, k: u64) -> u64 {
    finalize(seed ^ k.wrapping_mul(GOLDEN))
}

/// The training seed of episode `episode` of env `env` of actor `actor` in a run seeded
/// `run_seed` (SplitMix64 of the parts: distinct streams, the same seeds on a rerun), with
/// [`HELD_OUT_SEED_BIT`] clear.
pub fn episode_seed(run_seed: u64, actor: u32, env: u32, episode: u64) -> u64 {
    let z = run_seed
        ^ (actor as u64).wrapping_mul(GOLDEN)
        ^ (env as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ episode.wrapping_mul(0x1656_67B1_9E37_79F9);
    finalize(z) & !HELD_OUT_SEED_BIT
}

/// The seed of validation episode `index` (the same rooms in every run): [`VALIDATION_SEED_BIT`]
/// set, [`HELD_OUT_SEED_BIT`] clear. A round uses indices 0..N, the final selection
/// [`FINAL_SELECTION_SEED_INDEX`] on.
pub fn validation_seed(index: u64) -> u64 {
    VALIDATION_SEED_BIT | (index.wrapping_mul(GOLDEN) >> 2)
}

/// The seed of `eval`'s held-out procedural room `index` for `eval --seed eval_seed`:
/// [`HELD_OUT_SEED_BIT`] set, which no training or validation seed has.
pub fn held_out_seed(eval_seed: u64, index: u64) -> u64 {
    HELD_OUT_SEED_BIT | (splitmix64(eval_seed, 1_000 + index) >> 1)
}

/// The seed of `eval`'s episode `k` on a fixed map (start pose and noise) for
/// `eval --seed eval_seed`: [`HELD_OUT_SEED_BIT`] clear.
pub fn fixed_map_seed(eval_seed: u64, k: u64) -> u64 {
    splitmix64(eval_seed, k) >> 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn training_validation_and_held_out_seeds_are_disjoint() {
        let mut training = HashSet::new();
        for run_seed in [0, 1, 7, u64::MAX] {
            for actor in 0..4 {
                for env in [0, 1, 3, u32::MAX] {
                    for episode in 0..500 {
                        training.insert(episode_seed(run_seed, actor, env, episode));
                    }
                }
            }
        }
        let validation: HashSet<u64> = (0..10_000)
            .chain(FINAL_SELECTION_SEED_INDEX..FINAL_SELECTION_SEED_INDEX + 10_000)
            .map(validation_seed)
            .collect();
        let held_out: HashSet<u64> =
            [1, 2, 42].iter().flat_map(|&s| (0..1_000).map(move |i| held_out_seed(s, i))).collect();
        assert_eq!(validation.len(), 20_000, "distinct validation seeds");
        assert_eq!(training.len(), 4 * 4 * 4 * 500, "distinct training seeds");
        assert!(training.iter().all(|s| s & HELD_OUT_SEED_BIT == 0));
        assert!(validation.iter().all(|s| s & HELD_OUT_SEED_BIT == 0 && s & VALIDATION_SEED_BIT != 0));
        assert!(held_out.iter().all(|s| s & HELD_OUT_SEED_BIT != 0));
        assert!(training.is_disjoint(&validation));
        assert!(training.is_disjoint(&held_out));
        assert!(validation.is_disjoint(&held_out));
    }

    #[test]
    fn the_seeds_are_the_numbers_runs_were_made_with() {
        // Fixed: a change here changes every run's rooms.
        assert_eq!(splitmix64(0, 1), 0xe220_a839_7b1d_cdaf);
        assert_eq!(validation_seed(0), VALIDATION_SEED_BIT);
        assert_eq!(validation_seed(1), VALIDATION_SEED_BIT | (GOLDEN >> 2));
        assert_eq!(held_out_seed(1, 0), HELD_OUT_SEED_BIT | (splitmix64(1, 1_000) >> 1));
        assert_eq!(fixed_map_seed(1, 0), splitmix64(1, 0) >> 1);
    }
}
