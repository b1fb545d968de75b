//! Exact resume: N steps, checkpoint, M steps equals N + M uninterrupted steps, bit for bit.

use ddpg::{Agent, AgentConfig, NoiseConfig, UpdateReport};

use crate::common::{parameters, random_minibatch, small_config};

/// One training step as a learner does it: act with noise (advances the noise state), update.
fn train_step(agent: &mut Agent, step: u64) -> (UpdateReport, Vec<f32>) {
    let config = agent.config().clone();
    let batch = random_minibatch(&config, config.minibatch_size, 1000 + step);
    let mut action = vec![0.0; config.action_dim];
    agent.act_with_noise(&batch.obs[..config.obs_dim], &mut action);
    (agent.update(&batch), action)
}

fn full_state(agent: &Agent) -> Vec<Vec<f32>> {
    let mut state = parameters(agent.actor());
    state.extend(parameters(agent.critic()));
    state.extend(parameters(agent.target_actor()));
    state.extend(parameters(agent.target_critic()));
    state
}

fn check_exact_resume(config: &AgentConfig, noise_config: &NoiseConfig, steps_before: u64, steps_after: u64) {
    let mut uninterrupted = Agent::new(config, noise_config).unwrap();
    let mut interrupted = Agent::new(config, noise_config).unwrap();
    for step in 0..steps_before {
        train_step(&mut uninterrupted, step);
        train_step(&mut interrupted, step);
    }
    let bytes = interrupted.checkpoint_bytes().unwrap();
    drop(interrupted);
    let mut resumed = Agent::from_checkpoint_bytes(config, noise_config, &bytes).unwrap();
    assert_eq!(resumed.update_count(), steps_before);
    assert_eq!(full_state(&resumed), full_state(&uninterrupted));
    assert_eq!(resumed.noise(), uninterrupted.noise());
    for step in steps_before..steps_before + steps_after {
        assert_eq!(train_step(&mut resumed, step), train_step(&mut uninterrupted, step), "step {step}");
    }
    assert_eq!(full_state(&resumed), full_state(&uninterrupted));
    assert_eq!(resumed.noise(), uninterrupted.noise());
    assert_eq!(resumed.update_count(), steps_before + steps_after);
    // A checkpoint of the resumed agent resumes too.
    let again = Agent::from_checkpoint_bytes(config, noise_config, &resumed.checkpoint_bytes().unwrap()).unwrap();
    assert_eq!(full_state(&again), full_state(&uninterrupted));
}

#[test]
fn training_n_steps_checkpoint_and_m_more_equals_n_plus_m_uninterrupted() {
    check_exact_resume(&small_config(5), &NoiseConfig::default(), 25, 15);
}

#[test]
fn exact_resume_holds_with_gaussian_noise_and_before_any_update() {
    let noise = NoiseConfig { kind: ddpg::NoiseKind::Gaussian, seed: 77, ..NoiseConfig::default() };
    check_exact_resume(&small_config(3), &noise, 0, 5);
    check_exact_resume(&small_config(3), &noise, 1, 3);
}

#[test]
fn exact_resume_holds_for_the_paper_networks() {
    check_exact_resume(&AgentConfig::default(), &NoiseConfig::default(), 5, 5);
}

#[test]
fn exact_resume_holds_with_twin_critics_and_target_noise() {
    let config = AgentConfig { twin_critics: true, target_noise: 0.2, ..small_config(4) };
    check_exact_resume(&config, &NoiseConfig::default(), 7, 6);
    // A single-critic checkpoint is not a twin one: the network hash tells them apart.
    let single = Agent::new(&small_config(4), &NoiseConfig::default()).unwrap();
    let error = Agent::from_checkpoint_bytes(&config, &NoiseConfig::default(), &single.checkpoint_bytes().unwrap());
    assert!(matches!(error, Err(ddpg::CheckpointError::NetworkConfigMismatch { .. })), "{error:?}");
}
