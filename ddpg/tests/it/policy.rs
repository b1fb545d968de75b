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
