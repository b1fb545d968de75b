//! The process sections of the run's TOML file: `[run]` (shared by every process), `[actor]`,
//! `[replay]` and `[learner]`. Every bound is in the config and checked at start-up.

use serde::{Deserialize, Serialize};

/// Every top-level section a run file may hold, whichever crate owns it.
pub const ALL_SECTIONS: &[&str] = &[
    "run",
    "actor",
    "replay",
    "learner",
    "agent",
    "noise",
    "world",
    "robot",
    "laser",
    "occupancy",
    "reward",
    "episode",
    "observation",
];

/// A bound violated by a process section.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SectionError {
    /// Dotted field name.
    pub field: String,
    /// What is wrong, with the allowed range.
    pub message: String,
}

fn check(field: &str, ok: bool, message: impl FnOnce() -> String) -> Result<(), SectionError> {
    if ok {
        Ok(())
    } else {
        Err(SectionError { field: field.into(), message: message() })
    }
}

fn range_u64(field: &str, value: u64, lo: u64, hi: u64) -> Result<(), SectionError> {
    check(field, (lo..=hi).contains(&value), || format!("must be in [{lo}, {hi}], got {value}"))
}

fn range_f64(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), SectionError> {
    check(field, value.is_finite() && value >= lo && value <= hi, || format!("must be in [{lo}, {hi}], got {value}"))
}

/// A `host:port` others connect to: an `IP:port` (port 0 = a free one, where the same field is
/// also the listen address) or a DNS name and a port in [1, 65535].
fn host_port(field: &str, value: &str) -> Result<(), SectionError> {
    let ok = value.parse::<std::net::SocketAddr>().is_ok()
        || value.rsplit_once(':').is_some_and(|(host, port)| {
            let name_ok = !host.is_empty()
                && host.len() <= 253
                && host.split('.').all(|label| {
                    !label.is_empty()
                        && label.len() <= 63
                        && label.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
                        && !label.starts_with('-')
                        && !label.ends_with('-')
                });
            name_ok && port.parse::<u16>().is_ok_and(|p| p > 0)
        });
    check(field, ok, || {
        format!(
            "must be host:port, the host an IP or a DNS name (such as 127.0.0.1:50061 \
             or explore-replay.explore.svc:50061), got \"{value}\""
        )
    })
}

/// A listen address: `setting` when set, else `fallback` (the address others connect to); either
/// way an `IP:port`.
fn listen_address(
    field: &str,
    setting: &str,
    fallback_field: &str,
    fallback: Option<&str>,
) -> Result<std::net::SocketAddr, SectionError> {
    if !setting.is_empty() {
        return setting.parse().map_err(|_| SectionError {
            field: field.into(),
            message: format!("must be empty or an IP:port socket address such as 0.0.0.0:50061, got \"{setting}\""),
        });
    }
    match fallback.map(|f| f.parse::<std::net::SocketAddr>()) {
        Some(Ok(address)) => Ok(address),
        _ => Err(SectionError {
            field: field.into(),
            message: format!(
                "is empty, so the address to listen on is {fallback_field}, which must then be one IP:port, got {}: \
                 set {field} (such as 0.0.0.0:50061)",
                fallback.map_or_else(|| "several entries".to_string(), |f| format!("\"{f}\""))
            ),
        }),
    }
}

/// A metrics listen address: empty (metrics off) or `IP:port` with a port above 0.
fn metrics_address(field: &str, value: &str) -> Result<Option<std::net::SocketAddr>, SectionError> {
    if value.is_empty() {
        return Ok(None);
    }
    match value.parse::<std::net::SocketAddr>() {
        Ok(address) if address.port() > 0 => Ok(Some(address)),
        _ => Err(SectionError {
            field: field.into(),
            message: format!(
                "must be empty (metrics off) or an IP:port socket address with a port in [1, 65535] such as \
                 127.0.0.1:9400, got \"{value}\""
            ),
        }),
    }
}

/// Most replay shards (entries of `run.replay_addresses`, and addresses they resolve to).
pub const REPLAY_SHARDS_MAX: usize = 64;

/// `[run]`: what every process of one run shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Prefix of the run's iceoryx2 service names (unique per run on a host).
    pub service_prefix: String,
    /// Largest number of actor processes in the run: sizes the shared-memory services, count.
    pub actors_max: u32,
    /// Where the learner reaches the replay shards (one per host), `host:port` each: the host an
    /// IP or a DNS name, a name standing for every address it resolves to (a Kubernetes headless
    /// Service), re-resolved while the learner runs.
    pub replay_addresses: Vec<String>,
    /// Where the actors reach the learner, `host:port` (IP or DNS name).
    pub learner_address: String,
    /// File holding the run's shared gRPC token (or the environment's `EXPLORE_AUTH_TOKEN`; not
    /// both). Required by a server listening off loopback; empty = none.
    pub auth_token_file: String,
    /// The gRPC servers' TLS certificate chain, PEM (empty with `tls_key_file` = no TLS).
    pub tls_cert_file: String,
    /// The gRPC servers' TLS private key, PEM.
    pub tls_key_file: String,
    /// The clients' trusted CA certificate, PEM; set = every client connects over TLS.
    pub tls_ca_file: String,
    /// The name the clients check in the servers' certificate (empty = the address's host).
    pub tls_server_name: String,
    /// Largest gRPC message, bytes (both directions, server and client).
    pub grpc_message_bytes_max: u64,
    /// Base seed of the run; each process derives its own streams from it.
    pub seed: u64,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            service_prefix: "explore".into(),
            actors_max: 16,
            replay_addresses: vec!["127.0.0.1:50061".into()],
            learner_address: "127.0.0.1:50062".into(),
            auth_token_file: String::new(),
            tls_cert_file: String::new(),
            tls_key_file: String::new(),
            tls_ca_file: String::new(),
            tls_server_name: String::new(),
            grpc_message_bytes_max: 16 << 20,
            seed: 1,
        }
    }
}

impl RunSection {
    /// Checks every bound.
    pub fn validate(&self) -> Result<(), SectionError> {
        check(
            "run.service_prefix",
            !self.service_prefix.is_empty()
                && self.service_prefix.len() <= 64
                && self.service_prefix.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c)),
            || format!("must be 1 to 64 of [A-Za-z0-9_-], got \"{}\"", self.service_prefix),
        )?;
        range_u64("run.actors_max", self.actors_max as u64, 1, 256)?;
        check("run.replay_addresses", (1..=REPLAY_SHARDS_MAX).contains(&self.replay_addresses.len()), || {
            format!("must list 1 to {REPLAY_SHARDS_MAX} host:port entries, got {}", self.replay_addresses.len())
        })?;
        for (i, entry) in self.replay_addresses.iter().enumerate() {
            host_port("run.replay_addresses", entry)?;
            check("run.replay_addresses", !self.replay_addresses[..i].contains(entry), || {
                format!("lists \"{entry}\" twice")
            })?;
        }
        host_port("run.learner_address", &self.learner_address)?;
        check("run.tls_key_file", self.tls_cert_file.is_empty() == self.tls_key_file.is_empty(), || {
            "run.tls_cert_file and run.tls_key_file go together: set both (TLS) or neither".into()
        })?;
        check("run.tls_server_name", self.tls_server_name.is_empty() || !self.tls_ca_file.is_empty(), || {
            "is only used with run.tls_ca_file (the clients' TLS): set that too, or leave this empty".into()
        })?;
        range_u64("run.grpc_message_bytes_max", self.grpc_message_bytes_max, 1 << 16, 1 << 30)
    }
}

/// `[actor]`: one env-actor process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorSection {
    /// Envs stepped per actor process (K), count.
    pub envs: u32,
    /// Threads stepping the K envs (1 = the actor's own thread), count.
    pub step_threads: u32,
    /// Actor processes per core for `deploy/local.sh`, count.
    pub actors_per_core: f64,
    /// Before the first weights arrive: `"random"` (uniform actions) or `"initial"` (the
    /// actor's own seeded initial network).
    pub initial_policy: String,
    /// Uniformly random actions for this many env steps of the actor, before the policy acts.
    pub random_steps: u64,
    /// First reconnect delay after the learner's weight stream breaks, milliseconds.
    pub reconnect_backoff_initial_ms: u64,
    /// Largest reconnect delay, milliseconds.
    pub reconnect_backoff_max_ms: u64,
    /// Stop after this many env steps (0 = until told to stop), steps.
    pub env_steps_max: u64,
    /// Sleep between ticks, milliseconds (0 = as fast as possible): slows actors down to share
    /// a small machine with the learner.
    pub tick_sleep_ms: u64,
    /// Record every this many-th episode of env 0 as an MCAP file for Foxglove in
    /// `<run-dir>/recordings/` (0 = off, the default), episodes.
    pub record_every_episodes: u64,
    /// Largest recording file, bytes, in [262144, 1073741824]: later steps are left out and the
    /// file is marked truncated.
    pub record_max_bytes: u64,
    /// The occupancy grid and path of a recording every this many steps (0 = at the episode's
    /// start and end only), steps.
    pub record_grid_every_steps: u32,
    /// Most recordings one actor process writes; recording stops after that, files.
    pub record_max_files: u32,
    /// Where actor 0 serves Prometheus metrics, `IP:port`; actor N serves on port + N. Empty =
    /// off (the default; `deploy/local.sh` assigns ports).
    pub metrics_address: String,
}

impl Default for ActorSection {
    fn default() -> Self {
        Self {
            envs: 4,
            step_threads: 1,
            actors_per_core: 0.5,
            initial_policy: "random".into(),
            random_steps: 2_000,
            reconnect_backoff_initial_ms: 50,
            reconnect_backoff_max_ms: 2_000,
            env_steps_max: 0,
            tick_sleep_ms: 0,
            record_every_episodes: 0,
            record_max_bytes: 16 << 20,
            record_grid_every_steps: 10,
            record_max_files: 100,
            metrics_address: String::new(),
        }
    }
}

impl ActorSection {
    /// Checks every bound.
    pub fn validate(&self) -> Result<(), SectionError> {
        range_u64("actor.envs", self.envs as u64, 1, 1024)?;
        range_u64("actor.step_threads", self.step_threads as u64, 1, 64)?;
        range_f64("actor.actors_per_core", self.actors_per_core, 0.01, 16.0)?;
        check("actor.initial_policy", ["random", "initial"].contains(&self.initial_policy.as_str()), || {
            format!("must be \"random\" or \"initial\", got \"{}\"", self.initial_policy)
        })?;
        range_u64("actor.reconnect_backoff_initial_ms", self.reconnect_backoff_initial_ms, 1, 60_000)?;
        range_u64(
            "actor.reconnect_backoff_max_ms",
            self.reconnect_backoff_max_ms,
            self.reconnect_backoff_initial_ms,
            600_000,
        )?;
        range_u64("actor.tick_sleep_ms", self.tick_sleep_ms, 0, 10_000)?;
        // The bounds of the `recording` crate's RecorderConfig (checked again there).
        range_u64("actor.record_every_episodes", self.record_every_episodes, 0, 1_000_000_000)?;
        range_u64("actor.record_max_bytes", self.record_max_bytes, 256 << 10, 1 << 30)?;
        range_u64("actor.record_grid_every_steps", self.record_grid_every_steps as u64, 0, 1_000_000)?;
        range_u64("actor.record_max_files", self.record_max_files as u64, 1, 100_000)?;
        metrics_address("actor.metrics_address", &self.metrics_address).map(|_| ())
    }

    /// Where actor `actor_id` serves metrics: `actor.metrics_address` with the port moved up by
    /// the id (`None` when metrics are off). Fails when the port would pass 65535.
    pub fn metrics_address_for(&self, actor_id: u32) -> Result<Option<std::net::SocketAddr>, SectionError> {
        let Some(mut address) = metrics_address("actor.metrics_address", &self.metrics_address)? else {
            return Ok(None);
        };
        let port = address.port() as u64 + actor_id as u64;
        check("actor.metrics_address", port <= u16::MAX as u64, || {
            format!("port {} + actor id {actor_id} passes 65535: pick a lower port", address.port())
        })?;
        address.set_port(port as u16);
        Ok(Some(address))
    }
}

/// `[replay]`: the replay server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplaySection {
    /// Ring capacity, transitions (preallocated).
    pub capacity: u64,
    /// Sampling starts once replay holds this many transitions.
    pub sample_min_size: u64,
    /// Target samples per insert (Reverb's SampleToInsertRatio), transitions sampled per
    /// transition inserted.
    pub samples_per_insert: f64,
    /// Allowed lead of sampling over the target, transitions.
    pub samples_per_insert_tolerance: f64,
    /// Longest a sampler waits for the rate limiter before it re-checks for shutdown,
    /// milliseconds.
    pub rate_limit_timeout_ms: u64,
    /// Largest number of minibatches produced ahead of the learner, count.
    pub prefetch_max: u32,
    /// Records an actor may have in flight in shared memory per subscriber, samples (slices).
    pub subscriber_buffer: u32,
    /// Largest slice of transitions per shared-memory sample, records.
    pub slice_len_max: u32,
    /// Episode summaries kept for the learner until it collects them, count.
    pub episode_queue_max: u32,
    /// How long the receive loop sleeps in its WaitSet without a wake-up, milliseconds.
    pub wait_timeout_ms: u64,
    /// Where this replay shard listens for gRPC, `IP:port` (such as 0.0.0.0:50061 in a pod); empty
    /// = the one entry of `run.replay_addresses`.
    pub listen_address: String,
    /// Where replay serves Prometheus metrics, `IP:port`. Empty = off (the default;
    /// `deploy/local.sh` assigns a port).
    pub metrics_address: String,
    /// Prioritised replay's alpha, in [0, 1]: transitions are drawn in proportion to
    /// `(|td error| + priority_epsilon)^alpha`, the learner sending each sampled row's TD error
    /// back. 0 (the default) is uniform sampling with no priorities kept.
    pub priority_exponent: f64,
    /// Prioritised replay's beta, in [0, 1]: the critic loss weighs each row by
    /// `(N P(i))^-beta` over the batch's largest (0 = no correction). Unused when
    /// `priority_exponent` is 0.
    pub importance_exponent: f64,
    /// Added to |td error| so that no transition's probability is 0, in [1e-9, 1000].
    pub priority_epsilon: f64,
    /// Seconds between snapshots of the store to `<run-dir>/replay/` (one more is written at
    /// shutdown), in [0, 86400]; 0 = no snapshots written (an existing one is still restored).
    pub snapshot_every_s: u64,
    /// Snapshot files kept in `<run-dir>/replay/`, the newest first, count in [1, 100].
    pub snapshots_kept: u32,
}

impl Default for ReplaySection {
    fn default() -> Self {
        Self {
            capacity: 1_000_000,
            sample_min_size: 1_000,
            samples_per_insert: 16.0,
            samples_per_insert_tolerance: 20_000.0,
            rate_limit_timeout_ms: 200,
            prefetch_max: 4,
            subscriber_buffer: 64,
            slice_len_max: 1024,
            episode_queue_max: 10_000,
            wait_timeout_ms: 100,
            listen_address: String::new(),
            metrics_address: String::new(),
            priority_exponent: 0.0,
            importance_exponent: 0.4,
            priority_epsilon: 1e-3,
            snapshot_every_s: 60,
            snapshots_kept: 2,
        }
    }
}

impl ReplaySection {
    /// Checks every bound.
    pub fn validate(&self) -> Result<(), SectionError> {
        range_u64("replay.capacity", self.capacity, 1_000, 100_000_000)?;
        range_u64("replay.sample_min_size", self.sample_min_size, 1, self.capacity)?;
        range_f64("replay.samples_per_insert", self.samples_per_insert, 0.0, 10_000.0)?;
        range_f64("replay.samples_per_insert_tolerance", self.samples_per_insert_tolerance, 1.0, 1e12)?;
        range_u64("replay.rate_limit_timeout_ms", self.rate_limit_timeout_ms, 1, 60_000)?;
        range_u64("replay.prefetch_max", self.prefetch_max as u64, 1, 256)?;
        range_u64("replay.subscriber_buffer", self.subscriber_buffer as u64, 1, 4096)?;
        range_u64("replay.slice_len_max", self.slice_len_max as u64, 1, 1 << 16)?;
        range_u64("replay.episode_queue_max", self.episode_queue_max as u64, 1, 1_000_000)?;
        range_u64("replay.wait_timeout_ms", self.wait_timeout_ms, 1, 10_000)?;
        range_f64("replay.priority_exponent", self.priority_exponent, 0.0, 1.0)?;
        range_f64("replay.importance_exponent", self.importance_exponent, 0.0, 1.0)?;
        range_f64("replay.priority_epsilon", self.priority_epsilon, 1e-9, 1000.0)?;
        range_u64("replay.snapshot_every_s", self.snapshot_every_s, 0, 86_400)?;
        range_u64("replay.snapshots_kept", self.snapshots_kept as u64, 1, 100)?;
        if !self.listen_address.is_empty() {
            listen_address("replay.listen_address", &self.listen_address, "", None)?;
        }
        metrics_address("replay.metrics_address", &self.metrics_address).map(|_| ())
    }

    /// Where this shard listens: `replay.listen_address`, else the one entry of
    /// `run.replay_addresses` (then an `IP:port`).
    pub fn listen_socket(&self, run: &RunSection) -> Result<std::net::SocketAddr, SectionError> {
        let single = match run.replay_addresses.as_slice() {
            [one] => Some(one.as_str()),
            _ => None,
        };
        listen_address("replay.listen_address", &self.listen_address, "run.replay_addresses", single)
    }

    /// The metrics listen address (`None` when off); call after [`validate`](Self::validate).
    pub fn metrics_socket(&self) -> Result<Option<std::net::SocketAddr>, SectionError> {
        metrics_address("replay.metrics_address", &self.metrics_address)
    }
}

/// `[learner]`: the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerSection {
    /// Publish weights every this many updates, updates.
    pub broadcast_every_updates: u64,
    /// Write a checkpoint every this many updates (and at the end), updates.
    pub checkpoint_every_updates: u64,
    /// Checkpoints kept in the run directory, count.
    pub checkpoints_kept: u32,
    /// Divergence guard: rollbacks to the newest checkpoint in a row (no good checkpoint
    /// written between them) before the learner gives up with an error, count.
    pub rollbacks_max: u32,
    /// Stop after this many episodes from all actors together (paper: 500), episodes.
    pub episode_budget: u64,
    /// Stop when the mean return of the last `stop_window_episodes` reaches this (paper: 100).
    pub stop_mean_return: f64,
    /// Episodes in the stop rule's moving mean (paper: 50), episodes.
    pub stop_window_episodes: u32,
    /// Stop after this many updates: the run's training budget (with the replay ratio held,
    /// it is also a budget of env steps: `updates_max x minibatch / samples_per_insert`), updates.
    pub updates_max: u64,
    /// Stop after this long since the learner started whatever the updates (0 = no limit; a
    /// safety bound, not a schedule), seconds.
    pub wall_time_max_s: f64,
    /// Both learning rates fall linearly with the updates, from the agent's at the start to this
    /// fraction of them at `updates_max` (1 = constant), unitless.
    pub learning_rate_final_scale: f64,
    /// Validation episodes per round (0 = no validation; see learner/src/validate.rs), count.
    pub validate_episodes: u32,
    /// Updates between validation rounds (a round at every multiple), updates.
    pub validate_every_updates: u64,
    /// A round's score is coverage_mean - collision_rate - this x mean metres driven: with
    /// 0 coverage alone picks the best policy; a small cost prefers, among policies that see as
    /// much, the one that drives less, 1/m.
    pub validate_metre_cost: f64,
    /// With procedural rooms: this share of the validation rooms (rounds, target and final
    /// selection alike, every round the same ones) is drawn without boxes, so a policy that
    /// works only among obstacles is not picked; 0 = off, fraction.
    pub validate_empty_share: f64,
    /// Keep every validation round's checkpoint, the newest this many, in `<run-dir>/rounds/`
    /// (0 = off: only the best, in `best/`), so rounds can be compared offline with `eval`,
    /// count.
    pub validate_rounds_kept: u32,
    /// At the end of a run with validation: the mean of the actor's weights at the newest this
    /// many validation rounds (fewer if there were fewer) is scored once more and written to
    /// `<run-dir>/average/`, the policy `eval run --run` then evaluates. 1 = off (eval takes
    /// `best/`), count.
    pub final_average_rounds: u32,
    /// The end-of-run mean is the run's policy (in `average/`) only when its validation score is
    /// at least the best round's minus this; otherwise it goes to `average-rejected/` and
    /// `eval run --run` takes `best/`. Negative values ask the mean to beat the best round by
    /// that much, score units (coverage 0..1).
    pub final_average_margin: f64,
    /// At the end of a run with validation: the run's policy is picked from the end-of-run mean,
    /// the best round and the newest `final_average_rounds` round actors by this many episodes
    /// on validation rooms of their own (seeds no round, training or held-out evaluation uses),
    /// and written to `<run-dir>/final/`, which `eval run --run` then evaluates: the most
    /// coverage per metre among the candidates with the fewest collisions and a mean coverage
    /// within `final_select_coverage_slack` of the best candidate's. 0 = off, count.
    pub final_select_episodes: u32,
    /// How much mean coverage (0..1) a candidate of the final selection may give up against the
    /// best candidate's and still be picked for driving less.
    pub final_select_coverage_slack: f64,
    /// Time to target: a validation round meets the target with at least this mean coverage,
    /// fraction of the room (the README table's held-out rooms ask 0.90, its built-in ones more).
    pub target_coverage: f64,
    /// ... at most this share of episodes with a collision, fraction.
    pub target_collision_rate: f64,
    /// ... and at least this classical explorer's coverage per metre on the same validation rooms
    /// (run once at the learner's start); empty = no per-metre condition.
    pub target_per_metre_of: String,
    /// Stop training at the first validation round that meets the target (stop reason
    /// `target`); off: the time to target is only recorded.
    pub stop_at_target: bool,
    /// Period of the one-line progress log, seconds.
    pub progress_period_s: f64,
    /// Longest time without a minibatch from any replay shard (none reachable, or all silent)
    /// before the learner gives up, seconds.
    pub replay_timeout_s: f64,
    /// Where the learner listens for gRPC, `IP:port` (such as 0.0.0.0:50062 in a pod); empty =
    /// `run.learner_address` (then an `IP:port`).
    pub listen_address: String,
    /// Where the learner serves Prometheus metrics, `IP:port`. Empty = off (the default;
    /// `deploy/local.sh` assigns a port).
    pub metrics_address: String,
}

impl Default for LearnerSection {
    fn default() -> Self {
        Self {
            broadcast_every_updates: 50,
            checkpoint_every_updates: 5_000,
            checkpoints_kept: 3,
            rollbacks_max: 5,
            episode_budget: 500,
            stop_mean_return: 100.0,
            stop_window_episodes: 50,
            updates_max: 10_000_000,
            wall_time_max_s: 0.0,
            learning_rate_final_scale: 1.0,
            validate_episodes: 0,
            validate_every_updates: 10_000,
            validate_metre_cost: 0.0,
            validate_empty_share: 0.0,
            validate_rounds_kept: 0,
            final_average_rounds: 1,
            final_average_margin: 0.05,
            final_select_episodes: 0,
            final_select_coverage_slack: 0.015,
            target_coverage: 0.95,
            target_collision_rate: 0.0,
            target_per_metre_of: "frontier-nearest".into(),
            stop_at_target: false,
            progress_period_s: 5.0,
            replay_timeout_s: 120.0,
            listen_address: String::new(),
            metrics_address: String::new(),
        }
    }
}

impl LearnerSection {
    /// Checks every bound.
    pub fn validate(&self) -> Result<(), SectionError> {
        range_u64("learner.broadcast_every_updates", self.broadcast_every_updates, 1, 1_000_000)?;
        range_u64("learner.checkpoint_every_updates", self.checkpoint_every_updates, 1, 100_000_000)?;
        range_u64("learner.checkpoints_kept", self.checkpoints_kept as u64, 1, 1000)?;
        range_u64("learner.rollbacks_max", self.rollbacks_max as u64, 1, 1000)?;
        range_u64("learner.episode_budget", self.episode_budget, 1, 100_000_000)?;
        range_f64("learner.stop_mean_return", self.stop_mean_return, -1e12, 1e12)?;
        range_u64("learner.stop_window_episodes", self.stop_window_episodes as u64, 1, 100_000)?;
        range_u64("learner.updates_max", self.updates_max, 1, u64::MAX)?;
        if self.validate_episodes > 10_000 {
            return Err(SectionError {
                field: "learner.validate_episodes".into(),
                message: format!("must be in [0, 10000], got {}", self.validate_episodes),
            });
        }
        range_u64("learner.validate_every_updates", self.validate_every_updates, 1, 1_000_000_000)?;
        if !(self.validate_metre_cost.is_finite() && (0.0..=1.0).contains(&self.validate_metre_cost)) {
            return Err(SectionError {
                field: "learner.validate_metre_cost".into(),
                message: format!("must be in [0, 1], got {}", self.validate_metre_cost),
            });
        }
        range_u64("learner.validate_rounds_kept", self.validate_rounds_kept as u64, 0, 10_000)?;
        range_u64("learner.final_average_rounds", self.final_average_rounds as u64, 1, 100)?;
        range_f64("learner.final_average_margin", self.final_average_margin, -10.0, 10.0)?;
        range_u64("learner.final_select_episodes", self.final_select_episodes as u64, 0, 10_000)?;
        range_f64("learner.final_select_coverage_slack", self.final_select_coverage_slack, 0.0, 1.0)?;
        range_f64("learner.validate_empty_share", self.validate_empty_share, 0.0, 1.0)?;
        range_f64("learner.target_coverage", self.target_coverage, 0.0, 1.0)?;
        range_f64("learner.target_collision_rate", self.target_collision_rate, 0.0, 1.0)?;
        check("learner.stop_at_target", !self.stop_at_target || self.validate_episodes > 0, || {
            "needs learner.validate_episodes > 0 (the target is met by a validation round)".into()
        })?;
        if !(self.wall_time_max_s.is_finite() && (0.0..=1.0e7).contains(&self.wall_time_max_s)) {
            return Err(SectionError {
                field: "learner.wall_time_max_s".into(),
                message: format!("must be in [0, 1e7] (0 = no limit), got {}", self.wall_time_max_s),
            });
        }
        if !(self.learning_rate_final_scale > 0.0 && self.learning_rate_final_scale <= 1.0) {
            return Err(SectionError {
                field: "learner.learning_rate_final_scale".into(),
                message: format!("must be in (0, 1], got {}", self.learning_rate_final_scale),
            });
        }
        if self.final_average_rounds > 1 && self.validate_episodes == 0 {
            return Err(SectionError {
                field: "learner.final_average_rounds".into(),
                message: "above 1 needs learner.validate_episodes > 0 (it averages validation rounds)".into(),
            });
        }
        if self.final_select_episodes > 0 && self.validate_episodes == 0 {
            return Err(SectionError {
                field: "learner.final_select_episodes".into(),
                message: "above 0 needs learner.validate_episodes > 0 (it picks among validation rounds)".into(),
            });
        }
        range_f64("learner.progress_period_s", self.progress_period_s, 0.05, 3600.0)?;
        range_f64("learner.replay_timeout_s", self.replay_timeout_s, 0.1, 86_400.0)?;
        if !self.listen_address.is_empty() {
            listen_address("learner.listen_address", &self.listen_address, "", None)?;
        }
        metrics_address("learner.metrics_address", &self.metrics_address).map(|_| ())
    }

    /// Where the learner listens: `learner.listen_address`, else `run.learner_address` (then an
    /// `IP:port`).
    pub fn listen_socket(&self, run: &RunSection) -> Result<std::net::SocketAddr, SectionError> {
        listen_address(
            "learner.listen_address",
            &self.listen_address,
            "run.learner_address",
            Some(&run.learner_address),
        )
    }

    /// The metrics listen address (`None` when off); call after [`validate`](Self::validate).
    pub fn metrics_socket(&self) -> Result<Option<std::net::SocketAddr>, SectionError> {
        metrics_address("learner.metrics_address", &self.metrics_address)
    }
}
