//! The `[agent]` and `[noise]` TOML sections.

use ddpg::{AgentConfig, NoiseConfig, NoiseKind};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
struct File {
    agent: AgentConfig,
    noise: NoiseConfig,
}

#[test]
fn sections_parse_with_defaults_for_missing_fields() {
    let file: File = toml::from_str(
        r#"
        [agent]
        actor_hidden_sizes = [400, 300]
        critic_hidden_sizes = [400, 300]
        tau = 0.005

        [noise]
        kind = "gaussian"
        sigma = 0.2
        "#,
    )
    .unwrap();
    assert_eq!(file.agent.actor_hidden_sizes, [400, 300]);
    assert_eq!(file.agent.tau, 0.005);
    assert_eq!(file.agent.gamma, 0.995);
    assert_eq!(file.noise.kind, NoiseKind::Gaussian);
    assert_eq!(file.noise.mean_attraction, 0.15);
    file.agent.validate().unwrap();
    file.noise.validate().unwrap();
}

#[test]
fn unknown_fields_and_kinds_are_refused() {
    let unknown = toml::from_str::<File>("[agent]\ntaw = 0.1\n[noise]\n");
    assert!(unknown.unwrap_err().to_string().contains("taw"));
    let kind = toml::from_str::<File>("[agent]\n[noise]\nkind = \"pink\"\n");
    assert!(kind.is_err());
}

#[test]
fn out_of_range_values_name_field_and_range() {
    let check = |config: AgentConfig, message: &str| {
        assert_eq!(config.validate().unwrap_err().to_string(), message);
    };
    let base = AgentConfig::default;
    check(AgentConfig { tau: 2.0, ..base() }, "agent.tau must be in (0, 1], got 2");
    check(AgentConfig { gamma: 1.5, ..base() }, "agent.gamma must be in [0, 1], got 1.5");
    check(AgentConfig { action_dim: 3, ..base() }, "agent.action_dim must be 1 (v) or 2 (v, w), got 3");
    check(AgentConfig { minibatch_size: 0, ..base() }, "agent.minibatch_size must be in [1, 1000000], got 0");
    check(
        AgentConfig { critic_hidden_sizes: [0, 25], ..base() },
        "agent.critic_hidden_sizes must be two widths each in [1, 4096], got [0, 25]",
    );
    check(
        AgentConfig { v_max_m_per_s: -1.0, ..base() },
        "agent.v_max_m_per_s must be finite and greater than agent.v_min_m_per_s, got -1",
    );
}

/// The config hashes that checkpoints and weights frames carry, pinned: a change to what they
/// feed (a field removed, say) would make every earlier checkpoint refuse to load.
#[test]
fn config_hashes_are_pinned() {
    let paper = AgentConfig::default();
    assert_eq!(paper.network_config_hash(), 0x675431d79b15283e);
    assert_eq!(paper.training_config_hash(), 0x18770ea290beb5a3);
    // configs/default.toml's agent: 55 features, the Q-filtered guide.
    let guided = AgentConfig {
        obs_dim: 55,
        actor_learning_rate: 1e-4,
        seed: 1,
        guide_weight: 0.5,
        guide_q_filter: true,
        ..AgentConfig::default()
    };
    assert_eq!(guided.network_config_hash(), 0x6e665b3fc169a747);
    assert_eq!(guided.training_config_hash(), 0x4979ee6141b83d2a);
    assert_eq!(NoiseConfig::default().config_hash(), 0x05de28664ff15d70);
    assert_eq!(NoiseConfig { seed: 1, ..NoiseConfig::default() }.config_hash(), 0x24d8ef6f5ae0a791);
}
