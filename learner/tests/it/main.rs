//! The learner's integration tests: config checks, checkpoint files, batch decoding, stop
//! rules, and whole runs against a fake replay server written here. Hermetic: each test has its
//! own temporary run directory and ports picked by the OS (127.0.0.1:0).

mod batches;
mod checkpoints;
mod configs;
mod fake_replay;
mod runs;
mod shards;

/// A tiny run file: 4 laser beams, small networks, small batches. `replay_address` is filled in
/// by the caller.
pub fn tiny_config_text(replay_address: &str) -> String {
    format!(
        r#"
[laser]
beams = 4

[agent]
obs_dim = 4
actor_hidden_sizes = [8, 8]
critic_hidden_sizes = [8, 4]
minibatch_size = 8
seed = 3

[noise]
seed = 5

[run]
replay_addresses = ["{replay_address}"]
learner_address = "127.0.0.1:0"
grpc_message_bytes_max = 1048576

[replay]
prefetch_max = 2

[learner]
broadcast_every_updates = 3
checkpoint_every_updates = 5
checkpoints_kept = 2
episode_budget = 6
stop_window_episodes = 3
stop_mean_return = 1e9
updates_max = 1000000
progress_period_s = 0.05
replay_timeout_s = 30.0
"#
    )
}
