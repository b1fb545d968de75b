//! The plain policy equals the burn actor forward.

use ddpg::{Agent, AgentConfig, NoiseConfig};

use crate::common::random_minibatch;

fn check_policy_matches_burn(config: &AgentConfig, batch_size: usize) {
    let agent = Agent::new(config, &NoiseConfig::default()).unwrap();
    let mut policy = agent.policy();
    let obs = random_minibatch(config, batch_size, 21).obs;
    let mut plain = vec![0.0; batch_size * config.action_dim];
    let mut burn = vec![0.0; batch_size * config.action_dim];
    policy.act(&obs, batch_size, &mut plain);
    agent.act(&obs, batch_size, &mut burn);
    for (index, (a, b)) in plain.iter().zip(&burn).enumerate() {
        assert!((a - b).abs() <= 1e-5, "action value {index}: plain {a}, burn {b}");
    }
    for action in plain.chunks_exact(config.action_dim) {
        for (value, (low, high)) in action.iter().zip(config.action_bounds()) {
            assert!((low..=high).contains(value), "{value} outside [{low}, {high}]");
        }
    }
}

#[test]
fn the_plain_policy_equals_the_burn_forward() {
    check_policy_matches_burn(&AgentConfig::default(), 1);
    check_policy_matches_burn(&AgentConfig::default(), 16);
    check_policy_matches_burn(&AgentConfig::default().with_hidden_400_300(), 7);
    check_policy_matches_burn(&AgentConfig { obs_dim: 3, action_dim: 1, ..AgentConfig::default() }, 5);
}

#[test]
fn the_policy_also_matches_after_training() {
    let config = AgentConfig::default();
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    for step in 0..5 {
        agent.update(&random_minibatch(&config, 100, step));
    }
    let mut policy = agent.policy();
    assert_eq!(policy.version(), 5);
    let obs = random_minibatch(&config, 16, 8).obs;
    let mut plain = vec![0.0; 32];
    let mut burn = vec![0.0; 32];
    policy.act(&obs, 16, &mut plain);
    agent.act(&obs, 16, &mut burn);
    for (a, b) in plain.iter().zip(&burn) {
        assert!((a - b).abs() <= 1e-5);
    }
}

#[test]
fn averaged_actors_hold_the_mean_weights_and_checkpoint_as_the_actor() {
    use crate::common::{parameters, small_config};
    use ddpg::burn::module::Module;
    let config = small_config(5);
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let mut snapshots = Vec::new();
    for step in 0..3 {
        for k in 0..4 {
            agent.update(&random_minibatch(&config, 32, 10 * step + k));
        }
        snapshots.push(agent.actor().valid());
    }
    let mean = ddpg::average_modules(&snapshots).unwrap();
    let each: Vec<Vec<Vec<f32>>> = snapshots.iter().map(parameters).collect();
    let averaged = parameters(&mean);
    assert_eq!(averaged.len(), each[0].len());
    let mut differs = false;
    for (t, tensor) in averaged.iter().enumerate() {
        for (i, value) in tensor.iter().enumerate() {
            let expected = (each[0][t][i] + each[1][t][i] + each[2][t][i]) / 3.0;
            assert!((value - expected).abs() <= 1e-6, "tensor {t} value {i}: {value} vs mean {expected}");
            differs |= (each[0][t][i] - each[2][t][i]).abs() > 1e-6;
        }
    }
    assert!(differs, "training moved the weights, so the mean is not any one snapshot");
    assert!(ddpg::average_modules(std::iter::empty::<&ddpg::Actor>()).is_none());
    // A checkpoint with the mean actor loads back with it, and the rest of the agent's state.
    let bytes = agent.checkpoint_bytes_with_actor(&mean).unwrap();
    let loaded = Agent::from_checkpoint_bytes(&config, &NoiseConfig::default(), &bytes).unwrap();
    assert_eq!(parameters(loaded.actor()), averaged);
    assert_eq!(parameters(loaded.critic()), parameters(agent.critic()));
    assert_eq!(loaded.update_count(), agent.update_count());
    let obs = random_minibatch(&config, 4, 99).obs;
    let (mut a, mut b) = (vec![0.0; 8], vec![0.0; 8]);
    ddpg::Policy::from_actor(&config, &mean, 12).act(&obs, 4, &mut a);
    loaded.policy().act(&obs, 4, &mut b);
    assert_eq!(a, b);
}
