//! Weights and checkpoint bytes: round trips, and every corrupt or mismatched input rejected
//! with its own error, never a panic, leaving the old state.

use ddpg::checkpoint::{CheckpointError, CHECKPOINT_HEADER_LEN};
use ddpg::weights::{encode_actor, WeightsError, WEIGHTS_HEADER_LEN};
use ddpg::{Agent, AgentConfig, NoiseConfig, Policy};

use crate::common::{random_minibatch, small_config};

fn trained_agent(config: &AgentConfig) -> Agent {
    let mut agent = Agent::new(config, &NoiseConfig::default()).unwrap();
    for step in 0..3 {
        agent.update(&random_minibatch(config, 16, step));
    }
    agent
}

#[test]
fn weights_round_trip_to_another_policy() {
    let config = small_config(4);
    let agent = trained_agent(&config);
    let bytes = encode_actor(&config, agent.actor(), 42).unwrap();
    // Another process starts from other weights and loads the broadcast.
    let other_config = AgentConfig { seed: 99, ..config.clone() };
    let other = Agent::new(&other_config, &NoiseConfig::default()).unwrap();
    let mut policy = other.policy();
    assert_ne!(policy, Policy::from_actor(&other_config, agent.actor(), 0));
    assert_eq!(policy.load_weights(&bytes), Ok(42));
    assert_eq!(policy.version(), 42);
    assert_eq!(policy, Policy::from_actor(&other_config, agent.actor(), 42));
    let obs = random_minibatch(&config, 8, 9).obs;
    let mut from_weights = vec![0.0; 16];
    let mut from_agent = vec![0.0; 16];
    policy.act(&obs, 8, &mut from_weights);
    agent.act(&obs, 8, &mut from_agent);
    for (a, b) in from_weights.iter().zip(&from_agent) {
        assert!((a - b).abs() < 1e-5);
    }
}

#[test]
fn weights_of_a_diverged_actor_are_refused_and_the_policy_kept() {
    let config = small_config(4);
    let mut agent = trained_agent(&config);
    assert!(agent.is_finite());
    let mut policy = agent.policy();
    let before = policy.clone();
    agent.poison_actor();
    assert!(!agent.is_finite(), "a poisoned actor is not finite");
    // The frame itself is well formed (its checksum covers NaN bytes too): only the values are bad.
    let bytes = encode_actor(&config, agent.actor(), 99).unwrap();
    assert_eq!(policy.load_weights(&bytes), Err(WeightsError::NonFinite { tensor: "hidden_1.weight" }));
    assert_eq!(policy, before, "the old weights and version stay");
    assert!(Policy::from_weights(&config, &bytes).unwrap_err().to_string().contains("non-finite"));
}

/// Apply `corrupt` to a valid weights frame; the load must fail with `expected` (compared by
/// variant) and leave the policy as it was.
fn check_weights_rejected(name: &str, corrupt: impl FnOnce(&mut Vec<u8>), expected: fn(&WeightsError) -> bool) {
    let config = small_config(4);
    let agent = trained_agent(&config);
    let mut bytes = encode_actor(&config, agent.actor(), 7).unwrap();
    corrupt(&mut bytes);
    let mut policy = Agent::new(&config, &NoiseConfig::default()).unwrap().policy();
    let before = policy.clone();
    match policy.load_weights(&bytes) {
        Err(error) => {
            assert!(expected(&error), "{name}: unexpected error {error}");
            assert!(!error.to_string().is_empty());
        }
        Ok(version) => panic!("{name}: corrupt weights loaded as version {version}"),
    }
    assert_eq!(policy, before, "{name}: a failed load must leave the old policy");
}

#[test]
fn every_corrupt_weights_frame_is_rejected_with_its_own_error() {
    use WeightsError as E;
    check_weights_rejected("empty", |bytes| bytes.clear(), |e| matches!(e, E::Truncated { len: 0, .. }));
    check_weights_rejected(
        "header cut",
        |bytes| bytes.truncate(WEIGHTS_HEADER_LEN - 1),
        |e| matches!(e, E::Truncated { .. }),
    );
    check_weights_rejected(
        "payload cut",
        |bytes| {
            bytes.pop();
        },
        |e| matches!(e, E::Truncated { .. }),
    );
    check_weights_rejected("trailing", |bytes| bytes.push(0), |e| matches!(e, E::TrailingBytes { extra: 1 }));
    check_weights_rejected("magic", |bytes| bytes[0] ^= 0xff, |e| matches!(e, E::BadMagic { .. }));
    check_weights_rejected(
        "format version",
        |bytes| bytes[8] = 9,
        |e| matches!(e, E::UnsupportedFormatVersion { found: 9, supported: 1 }),
    );
    check_weights_rejected(
        "payload bit flip",
        |bytes| {
            let middle = WEIGHTS_HEADER_LEN + (bytes.len() - WEIGHTS_HEADER_LEN) / 2;
            bytes[middle] ^= 0x10;
        },
        |e| matches!(e, E::ChecksumMismatch { .. }),
    );
    check_weights_rejected("policy version flip", |bytes| bytes[12] ^= 1, |e| matches!(e, E::ChecksumMismatch { .. }));
    check_weights_rejected(
        "other network",
        |bytes| {
            let other = AgentConfig { actor_hidden_sizes: [8, 8], ..small_config(4) };
            *bytes = encode_actor(&other, Agent::new(&other, &NoiseConfig::default()).unwrap().actor(), 7).unwrap();
        },
        |e| matches!(e, E::NetworkConfigMismatch { .. }),
    );
    check_weights_rejected(
        "other action bounds",
        |bytes| {
            let other = AgentConfig { w_max_rad_per_s: 1.0, ..small_config(4) };
            *bytes = encode_actor(&other, Agent::new(&other, &NoiseConfig::default()).unwrap().actor(), 7).unwrap();
        },
        |e| matches!(e, E::NetworkConfigMismatch { .. }),
    );
    check_weights_rejected(
        "a checkpoint is not weights",
        |bytes| *bytes = trained_agent(&small_config(4)).checkpoint_bytes().unwrap(),
        |e| matches!(e, E::BadMagic { .. }),
    );
}

#[test]
fn checkpoint_round_trip_keeps_counters_and_policy() {
    let config = small_config(4);
    let agent = trained_agent(&config);
    let bytes = agent.checkpoint_bytes().unwrap();
    let restored = Agent::from_checkpoint_bytes(&config, &NoiseConfig::default(), &bytes).unwrap();
    assert_eq!(restored.update_count(), 3);
    assert_eq!(restored.policy(), agent.policy());
}

/// Apply `corrupt` to a valid checkpoint and resume with `configs`; it must fail as `expected`.
fn check_checkpoint_rejected(
    name: &str,
    corrupt: impl FnOnce(&mut Vec<u8>),
    configs: (AgentConfig, NoiseConfig),
    expected: fn(&CheckpointError) -> bool,
) {
    let config = small_config(4);
    let mut bytes = trained_agent(&config).checkpoint_bytes().unwrap();
    corrupt(&mut bytes);
    match Agent::from_checkpoint_bytes(&configs.0, &configs.1, &bytes) {
        Err(error) => assert!(expected(&error), "{name}: unexpected error {error}"),
        Ok(_) => panic!("{name}: corrupt checkpoint loaded"),
    }
}

#[test]
fn every_corrupt_or_mismatched_checkpoint_is_rejected_with_its_own_error() {
    use CheckpointError as E;
    let same = || (small_config(4), NoiseConfig::default());
    check_checkpoint_rejected("empty", |bytes| bytes.clear(), same(), |e| matches!(e, E::Truncated { len: 0, .. }));
    check_checkpoint_rejected(
        "header cut",
        |bytes| bytes.truncate(CHECKPOINT_HEADER_LEN - 1),
        same(),
        |e| matches!(e, E::Truncated { .. }),
    );
    for keep in [CHECKPOINT_HEADER_LEN, CHECKPOINT_HEADER_LEN + 100] {
        check_checkpoint_rejected(
            "body cut",
            |bytes| bytes.truncate(keep),
            same(),
            |e| matches!(e, E::Truncated { .. }),
        );
    }
    check_checkpoint_rejected(
        "last byte cut",
        |bytes| {
            bytes.pop();
        },
        same(),
        |e| matches!(e, E::Truncated { .. }),
    );
    check_checkpoint_rejected(
        "trailing",
        |bytes| bytes.extend_from_slice(&[0; 3]),
        same(),
        |e| matches!(e, E::TrailingBytes { extra: 3 }),
    );
    check_checkpoint_rejected("magic", |bytes| bytes[3] = b'x', same(), |e| matches!(e, E::BadMagic { .. }));
    check_checkpoint_rejected(
        "format version",
        |bytes| bytes[8] = 2,
        same(),
        |e| matches!(e, E::UnsupportedFormatVersion { found: 2, supported: 1 }),
    );
    for offset in [CHECKPOINT_HEADER_LEN + 20, 12, 40] {
        // A body byte, a hash byte in the header, a checksum-covered length byte... all caught
        // before decoding (the length flip is caught as a length error first).
        check_checkpoint_rejected(
            "bit flip",
            |bytes| bytes[offset] ^= 0x01,
            same(),
            |e| matches!(e, E::ChecksumMismatch { .. } | E::Truncated { .. } | E::TrailingBytes { .. }),
        );
    }
    check_checkpoint_rejected(
        "body bit flip",
        |bytes| {
            let last = bytes.len() - 1;
            bytes[last] ^= 0x80;
        },
        same(),
        |e| matches!(e, E::ChecksumMismatch { .. }),
    );
    check_checkpoint_rejected(
        "other network",
        |_| {},
        (small_config(4).with_hidden_400_300(), NoiseConfig::default()),
        |e| matches!(e, E::NetworkConfigMismatch { .. }),
    );
    check_checkpoint_rejected(
        "other training settings",
        |_| {},
        (AgentConfig { critic_learning_rate: 5e-4, ..small_config(4) }, NoiseConfig::default()),
        |e| matches!(e, E::TrainingConfigMismatch { .. }),
    );
    check_checkpoint_rejected(
        "other noise settings",
        |_| {},
        (small_config(4), NoiseConfig { sigma: 0.3, ..NoiseConfig::default() }),
        |e| matches!(e, E::NoiseConfigMismatch { .. }),
    );
    check_checkpoint_rejected(
        "invalid config",
        |_| {},
        (AgentConfig { tau: 0.0, ..small_config(4) }, NoiseConfig::default()),
        |e| matches!(e, E::Config(_)),
    );
    check_checkpoint_rejected(
        "weights are not a checkpoint",
        |bytes| {
            let config = small_config(4);
            *bytes = encode_actor(&config, trained_agent(&config).actor(), 1).unwrap();
        },
        same(),
        |e| matches!(e, E::BadMagic { .. }),
    );
}

#[test]
fn arbitrary_bytes_never_panic() {
    use rand::{Rng, SeedableRng};
    let config = small_config(4);
    let valid_weights = encode_actor(&config, trained_agent(&config).actor(), 1).unwrap();
    let valid_checkpoint = trained_agent(&config).checkpoint_bytes().unwrap();
    let mut policy = Agent::new(&config, &NoiseConfig::default()).unwrap().policy();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        let mut weights = valid_weights.clone();
        let mut checkpoint = valid_checkpoint.clone();
        for _ in 0..rng.random_range(1..4) {
            let index = rng.random_range(0..weights.len());
            weights[index] = rng.random();
            let index = rng.random_range(0..checkpoint.len());
            checkpoint[index] = rng.random();
        }
        weights.truncate(rng.random_range(0..=weights.len()));
        let _ = policy.load_weights(&weights);
        let _ = Agent::from_checkpoint_bytes(&config, &NoiseConfig::default(), &checkpoint);
    }
}
