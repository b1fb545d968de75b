//! Config loading: the agent must match the simulator; unknown fields and bad bounds are named.

use run::RunConfig;

/// Parses `tiny config + extra` with `overrides`; `expected` are substrings of the error (or
/// empty for success).
fn check(extra: &str, overrides: &[&str], expected: &[&str]) {
    let text = format!("{}\n{extra}", crate::tiny_config_text("127.0.0.1:1"));
    // `extra` may repeat a section of the tiny config: apply it as overrides instead.
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let result = RunConfig::parse(&text, "run.toml", &overrides);
    if expected.is_empty() {
        result.unwrap_or_else(|e| panic!("expected a valid config, got: {e}"));
        return;
    }
    let message = match result {
        Ok(_) => panic!("expected an error naming {expected:?}"),
        Err(e) => e.to_string(),
    };
    assert!(message.starts_with("run.toml: "), "the error names the file: {message}");
    for needle in expected {
        assert!(message.contains(needle), "`{needle}` missing in: {message}");
    }
}

#[test]
fn the_tiny_config_is_valid() {
    check("", &[], &[]);
}

#[test]
fn obs_dim_must_equal_the_observation_size() {
    check("", &["laser.beams=5"], &["agent.obs_dim", "laser.beams 5", "got 4"]);
    check("", &["agent.obs_dim=7"], &["agent.obs_dim", "laser.beams 4", "got 7"]);
    check("", &["observation.frontier=true"], &["agent.obs_dim", "observation size 7", "got 4"]);
    check("", &["observation.previous_action=true"], &["agent.obs_dim", "observation size 6", "got 4"]);
}

#[test]
fn a_guide_weight_needs_the_frontier_features() {
    check("", &["agent.guide_weight=0.1"], &["agent.guide_weight", "observation.frontier = true"]);
    check("", &["agent.guide_weight=-1"], &["agent.guide_weight", "in [0, 100]"]);
    let with_features = ["observation.frontier=true", "agent.obs_dim=7", "agent.guide_weight=0.1"];
    check("", &with_features, &[]);
    check("", &[&with_features[..], &["agent.guide_q_filter=true"]].concat(), &[]);
    check("", &["agent.guide_q_filter=true"], &["agent.guide_q_filter", "unless agent.guide_weight is above 0"]);
    let text = crate::tiny_config_text("127.0.0.1:1");
    let overrides: Vec<String> = with_features.iter().map(|s| s.to_string()).collect();
    assert!(RunConfig::parse(&text, "run.toml", &overrides).unwrap().guide.is_some());
    assert!(RunConfig::parse(&text, "run.toml", &[]).unwrap().guide.is_none());
}

#[test]
fn action_bounds_must_equal_the_robot_bounds() {
    check("", &["robot.v_max_mps=0.5"], &["agent.v_max_m_per_s", "robot.v_max_mps (0.5)", "got 0.4"]);
    check("", &["agent.v_min_m_per_s=0.1"], &["agent.v_min_m_per_s", "robot.v_min_mps (0)"]);
    check("", &["robot.w_max_radps=0.3"], &["agent.w_max_rad_per_s", "robot.w_max_radps (0.3)"]);
    // With one action dimension there is no angular velocity to compare.
    check("", &["robot.w_max_radps=0.3", "agent.action_dim=1"], &[]);
}

#[test]
fn unknown_fields_and_sections_are_named() {
    check("", &["learner.bogus_field=1"], &["learner", "bogus_field"]);
    check("", &["agent.bogus_field=1"], &["agent", "bogus_field"]);
    check("", &["robot.bogus_field=1"], &["robot", "bogus_field"]);
    check("[bogus_section]\nx = 1\n", &[], &["bogus_section", "unknown section"]);
}

#[test]
fn bounds_are_checked_with_the_field_and_range() {
    check("", &["learner.episode_budget=0"], &["learner.episode_budget", "[1, "]);
    check("", &["agent.tau=2.0"], &["agent.tau", "(0, 1]", "got 2"]);
    check("", &["run.learner_address=nowhere"], &["run.learner_address"]);
    check("", &["noise.sigma=-1.0"], &["noise.sigma"]);
    check("", &["learner.validate_rounds_kept=20000"], &["learner.validate_rounds_kept", "[0, 10000]"]);
    let removed = ["learner.validate_average_rounds", "this option was removed; delete it from the config"];
    check("", &["learner.validate_average_rounds=1"], &removed);
    check("", &["noise.sigma_min=0"], &["noise.sigma_min", "this option was removed"]);
    check("", &["agent.guide_decay_updates=0"], &["agent.guide_decay_updates", "this option was removed"]);
    check("", &["learner.learning_rate_final_scale=0"], &["learner.learning_rate_final_scale", "(0, 1]"]);
    check("", &["learner.learning_rate_final_scale=0.1", "learner.wall_time_max_s=0"], &[]);
    let renamed = ["learner.validate_every_s", "replaced: use learner.validate_every_updates"];
    check("", &["learner.validate_every_s=30.0"], &renamed);
    check("", &["run.replay_address=\"127.0.0.1:1\""], &["run.replay_address", "use run.replay_addresses"]);
    check("", &["learner.validate_every_updates=0"], &["learner.validate_every_updates", "[1, 1000000000]"]);
    check("", &["learner.final_average_rounds=101"], &["learner.final_average_rounds", "[1, 100]"]);
    check("", &["learner.final_average_margin=11"], &["learner.final_average_margin", "[-10, 10]", "got 11"]);
    check("", &["learner.final_average_margin=nan"], &["learner.final_average_margin"]);
    check("", &["learner.final_select_episodes=10001"], &["learner.final_select_episodes", "[0, 10000]"]);
    check("", &["learner.final_select_coverage_slack=-0.1"], &["learner.final_select_coverage_slack", "[0, 1]"]);
    check("", &["learner.validate_empty_share=1.5"], &["learner.validate_empty_share", "[0, 1]", "got 1.5"]);
    let select = ["learner.final_select_episodes=10", "learner.validate_episodes=0"];
    check("", &select, &["learner.final_select_episodes", "needs learner.validate_episodes"]);
    let average = ["learner.final_average_rounds=2", "learner.validate_episodes=0"];
    check("", &average, &["learner.final_average_rounds", "needs learner.validate_episodes"]);
    check("", &["learner.final_average_rounds=2", "learner.validate_episodes=4"], &[]);
}

#[test]
fn the_repository_configs_load() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let config = RunConfig::load(&dir.join("default.toml"), &[]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(config.agent.obs_dim, 55, "50 ranges + 3 frontier features + the previous command");
    assert!(config.learner.validate_episodes > 0 && config.learner.updates_max < 10_000_000);
    let paper = RunConfig::load(&dir.join("paper.toml"), &[]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(paper.agent.obs_dim, 50);
    assert_eq!((paper.learner.episode_budget, paper.learner.stop_mean_return), (500, 100.0));
}

#[test]
fn a_missing_file_is_named() {
    let error = RunConfig::load(std::path::Path::new("/nonexistent/run.toml"), &[]).unwrap_err();
    assert!(error.to_string().contains("/nonexistent/run.toml"), "{error}");
}
