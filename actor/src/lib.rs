//! The env-actor process: K simulated robots stepped together, one batched policy call per tick,
//! exploration noise, transitions published to replay over iceoryx2 (one slice per tick), episode
//! summaries at each episode end, and weights received over gRPC and swapped in between ticks.
//!
//! Threads: the stepping loop runs on the caller's thread; a small tokio runtime on a second
//! thread holds the weight subscription (reconnecting with bounded backoff) and the signal
//! handlers. The latest weights wait in a one-slot mailbox (latest wins) until the next tick.

pub mod config;
pub mod metrics;
pub mod recordings;
pub mod weights;

use anyhow::{bail, Context, Result};
use config::ActorConfig;
use ddpg::{ExplorationNoise, Policy};
use iceoryx2::prelude::*;
use proto::records::{self, EpisodeSummary, Transition};
use rand::{Rng, SeedableRng};
use sim::env::{BatchEnv, EndReason, Env, Start, StepOutcome};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// What an actor did, written to `<run-dir>/actor-<id>-summary.json` at exit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorSummary {
    /// Env steps taken (all K envs).
    pub env_steps: u64,
    /// Transitions published.
    pub transitions_published: u64,
    /// Transitions that failed their own check before publishing (never sent).
    pub transitions_invalid: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Weight messages received.
    pub weights_received: u64,
    /// Weight messages refused (wrong shape or hash, corrupt).
    pub weights_rejected: u64,
    /// Policy version acting at the end.
    pub policy_version: u64,
    /// Highest policy version stamped on a published transition.
    pub max_published_policy_version: u64,
    /// Why the loop ended.
    pub stop_reason: String,
    /// Weight broadcast latency, learner publication to receipt, (p50, p99) microseconds.
    pub broadcast_latency_us: Option<(u64, u64)>,
    /// Time the envs were held at the replay server's insert gate, seconds.
    pub gate_wait_s: f64,
}

impl ActorSummary {
    /// The summary as a small JSON object.
    pub fn to_json(&self, actor_id: u32) -> String {
        format!(
            "{{\"actor_id\":{actor_id},\"broadcast_latency_p50_us\":{},\"broadcast_latency_p99_us\":{},\"env_steps\":{},\"transitions_published\":{},\"transitions_invalid\":{},\"episodes\":{},\"weights_received\":{},\"weights_rejected\":{},\"policy_version\":{},\"max_published_policy_version\":{},\"gate_wait_s\":{:.3},\"stop_reason\":\"{}\"}}\n",
            self.broadcast_latency_us.map_or("null".into(), |l| l.0.to_string()),
            self.broadcast_latency_us.map_or("null".into(), |l| l.1.to_string()),
            self.env_steps,
            self.transitions_published,
            self.transitions_invalid,
            self.episodes,
            self.weights_received,
            self.weights_rejected,
            self.policy_version,
            self.max_published_policy_version,
            self.gate_wait_s,
            self.stop_reason
        )
    }
}

/// Who produced a transition.
#[derive(Debug, Clone, Copy)]
pub struct TransitionIds {
    /// The actor.
    pub actor_id: u32,
    /// The env within the actor.
    pub env_id: u32,
    /// The env's episode counter.
    pub episode_id: u64,
    /// The actor's running transition count.
    pub sequence: u64,
    /// The policy version that chose the action.
    pub policy_version: u64,
}

/// The record of one env step: `obs` before, `action`, the outcome, `next_obs` after.
pub fn transition(
    ids: TransitionIds,
    obs: &[f32],
    action: [f32; 2],
    outcome: &StepOutcome,
    next_obs: &[f32],
) -> Transition {
    let mut record = Transition::zeroed();
    record.actor_id = ids.actor_id;
    record.env_id = ids.env_id;
    record.step_index = outcome.info.step_index;
    record.episode_id = ids.episode_id;
    record.sequence = ids.sequence;
    record.policy_version = ids.policy_version;
    record.obs_dim = obs.len() as u32;
    record.flags = if outcome.terminal {
        records::FLAG_TERMINAL
    } else if outcome.truncated {
        records::FLAG_TRUNCATED
    } else {
        0
    };
    record.reward = outcome.reward as f32;
    record.action = action;
    record.obs[..obs.len()].copy_from_slice(obs);
    record.next_obs[..next_obs.len()].copy_from_slice(next_obs);
    record
}

/// Seconds without any replay server's gate before the actor says it is waiting for one.
const NO_GATE_LOG_AFTER_S: f64 = 5.0;
/// How long a held actor sleeps between looks at the gate.
const GATE_POLL: std::time::Duration = std::time::Duration::from_millis(1);

/// The actor's view of its replay server's insert gate ([`records::InsertGate`]).
#[derive(Debug, Default)]
struct Gate {
    /// The newest gate and when it came.
    newest: Option<(records::InsertGate, std::time::Instant)>,
    /// Seconds of the hold in progress (reported when it ends).
    held_s: f64,
}

impl Gate {
    /// Takes the newest gate off `subscriber`; whether it holds the envs now. Before the first
    /// gate the replay server is not up (it creates its transition subscriber with the gate), so
    /// rows published then would reach no one: that holds. A gate older than
    /// [`records::GATE_STALE`] (its server stopped since) never holds, so a replay server that
    /// dies mid-run does not stop the actors.
    fn holds(
        &mut self,
        subscriber: &iceoryx2::port::subscriber::Subscriber<ipc::Service, records::InsertGate, ()>,
    ) -> bool {
        // Bounded: the subscriber's buffer is 2 samples.
        for _ in 0..4 {
            match subscriber.receive() {
                Ok(Some(sample)) => self.newest = Some((*sample.payload(), std::time::Instant::now())),
                Ok(None) => break,
                Err(error) => {
                    tracing::debug!(?error, "gate receive");
                    break;
                }
            }
        }
        match self.newest {
            None => true,
            Some((gate, at)) => gate.holds() && at.elapsed() < records::GATE_STALE,
        }
    }

    /// Whether a replay server's gate has been heard (the actor's rows have a subscriber).
    fn heard(&self) -> bool {
        self.newest.is_some()
    }
}

/// N-step returns for one env (`agent.n_step`): holds the last 1-step records and emits
/// `(s_t, a_t, sum_{i<n} gamma^i r_{t+i}, s_{t+n})` once `n` steps followed `s_t`; the learner
/// bootstraps those with `gamma^n`. At a terminal step every held record is emitted with the
/// steps it has (no bootstrap, so no discount is wrong); at a truncation only a full one is, the
/// shorter ones are dropped (their bootstrap would need `gamma^m`, m < n). With n = 1 every
/// record passes through unchanged. Bounded: at most `n - 1` records wait between steps.
#[derive(Debug, Clone)]
pub struct NStep {
    n: usize,
    gamma: f32,
    held: std::collections::VecDeque<Transition>,
}

impl NStep {
    /// A buffer for `n` steps (at least 1, as `agent.n_step` is checked) with discount `gamma`.
    pub fn new(n: usize, gamma: f32) -> Self {
        assert!(n >= 1, "n-step returns need n >= 1");
        Self { n, gamma, held: std::collections::VecDeque::with_capacity(n - 1) }
    }

    /// Records held (for the next steps).
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// Takes the next 1-step record of the env and hands the records due to `emit`, oldest
    /// first.
    pub fn push(&mut self, record: Transition, mut emit: impl FnMut(Transition)) {
        if self.n == 1 {
            return emit(record); // the paper's 1-step target: no copy through the queue
        }
        let flags = record.flags;
        self.held.push_back(record);
        if flags & records::FLAG_TERMINAL != 0 {
            while !self.held.is_empty() {
                emit(self.combined());
                self.held.pop_front();
            }
            return;
        }
        if self.held.len() == self.n {
            emit(self.combined());
            self.held.pop_front();
        }
        if flags & records::FLAG_TRUNCATED != 0 {
            self.held.clear();
        }
    }

    /// The oldest held record with the rewards of all held ones and the newest's `next_obs` and
    /// end flags.
    fn combined(&self) -> Transition {
        let mut out = *self.held.front().expect("called with records held");
        let newest = self.held.back().expect("called with records held");
        let mut discount = 1.0f32;
        let mut reward = 0.0f32;
        for r in &self.held {
            reward += discount * r.reward;
            discount *= self.gamma;
        }
        out.reward = reward;
        out.flags = newest.flags;
        out.next_obs = newest.next_obs;
        out
    }
}

/// The seed of episode `episode` of env `env` of actor `actor` in a run seeded `run_seed`:
/// [`sim::seed::episode_seed`], never a held-out evaluation seed.
pub use sim::seed::episode_seed;

/// The `records::END_*` code of an episode end (`None`: still going, sent as the step limit).
pub fn end_code(end: Option<EndReason>) -> u32 {
    match end {
        Some(EndReason::Explored) => records::END_EXPLORED,
        Some(EndReason::Bumped) => records::END_BUMPED,
        Some(EndReason::StepLimit) | None => records::END_STEP_LIMIT,
    }
}

/// Runs one actor until `stop` is set, the learner-independent step bound is reached, or an
/// error. `run_dir` receives the summary file.
pub fn run(config: ActorConfig, run_dir: PathBuf, stop: Arc<AtomicBool>) -> Result<ActorSummary> {
    let actor_id = config.actor_id;
    let k = config.actor.envs as usize;
    let obs_dim = config.agent.obs_dim;
    if obs_dim > records::OBS_CAPACITY {
        bail!("agent.obs_dim {obs_dim} exceeds the record capacity {}", records::OBS_CAPACITY);
    }

    // The envs.
    let source = sim::load_map_source(&config.sim, &config.sim.world.map, &config.base_dir)
        .with_context(|| format!("loading map `{}`", config.sim.world.map))?;
    let start = Start::from(&config.sim.episode.start);
    let mut episode_counters = vec![0u64; k];
    let mut envs = Vec::with_capacity(k);
    for env_id in 0..k {
        let mut env = Env::new(&config.sim, source.clone())?;
        env.reset(episode_seed(config.run.seed, actor_id, env_id as u32, 0), &start)
            .with_context(|| format!("env {env_id}: first reset"))?;
        envs.push(env);
    }
    let mut batch = BatchEnv::new(envs, config.actor.step_threads as usize)?;
    // Episode recordings (None when off): env 0's episode 0 may be the first.
    let mut episode_recordings = recordings::Recordings::new(&config, &run_dir)?;
    if let Some(r) = episode_recordings.as_mut() {
        r.episode_started(0, &batch.envs()[0], 0, episode_seed(config.run.seed, actor_id, 0, 0), 0);
    }

    // The policy and the noise.
    let mut policy = config.initial_policy();
    let bounds = config.agent.action_bounds();
    let mut noises: Vec<ExplorationNoise> =
        (0..k).map(|env_id| ExplorationNoise::new(&config.noise, 2, (actor_id as u64) << 20 | env_id as u64)).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(episode_seed(config.run.seed, actor_id, u32::MAX, 0));
    let mut have_weights = false;
    let mut said_warmup_done = false;

    // Shared memory: one slice of K transitions per tick, a wake-up after each send.
    let node = NodeBuilder::new().create::<ipc::Service>().map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let limits = proto::services::Limits {
        actors_max: config.run.actors_max as usize,
        subscriber_buffer: config.replay.subscriber_buffer as usize,
    };
    let prefix = &config.run.service_prefix;
    let transitions_service = proto::services::transitions(&node, prefix, limits)?;
    let episodes_service = proto::services::episodes(&node, prefix, limits)?;
    let wake_service = proto::services::wake(&node, prefix, limits)?;
    let publisher = transitions_service
        .publisher_builder()
        .initial_max_slice_len(k * config.agent.n_step as usize)
        .create()
        .map_err(|e| anyhow::anyhow!("transition publisher: {e:?}"))?;
    let episode_publisher =
        episodes_service.publisher_builder().create().map_err(|e| anyhow::anyhow!("episode publisher: {e:?}"))?;
    let notifier = wake_service.notifier_builder().create().map_err(|e| anyhow::anyhow!("wake notifier: {e:?}"))?;
    let gate_service = proto::services::gate(&node, prefix, limits)?;
    let gate_subscriber =
        gate_service.subscriber_builder().create().map_err(|e| anyhow::anyhow!("gate subscriber: {e:?}"))?;
    let mut gate = Gate::default();
    let mut said_no_gate = false;

    // Weights arrive on another thread; the newest waits in the mailbox.
    let mailbox = weights::Mailbox::default();
    let subscription = weights::spawn_subscription(&config, mailbox.clone(), stop.clone())?;

    let mut summary = ActorSummary::default();
    let metrics = metrics::ActorMetrics::register();
    let mut observations = vec![0.0f32; k * obs_dim];
    let mut actions = vec![0.0f32; k * 2];
    let mut env_actions = vec![[0.0f32; 2]; k];
    let mut outcomes: Vec<Result<StepOutcome, sim::env::StepError>> = vec![Ok(StepOutcome::default()); k];
    // A terminal step emits up to n_step records of its env (see `NStep`).
    let n_step = config.agent.n_step as usize;
    let mut records_out = vec![Transition::zeroed(); k * n_step];
    let mut n_steps = vec![NStep::new(n_step, config.agent.gamma); k];
    let mut sequence = 0u64;
    let tick_sleep = Duration::from_millis(config.actor.tick_sleep_ms);
    tracing::info!(actor_id, envs = k, service_prefix = %prefix, learner = %config.run.learner_address, "actor started");

    summary.stop_reason = loop {
        if stop.load(Ordering::Relaxed) {
            break "signal".into();
        }
        if config.actor.env_steps_max > 0 && summary.env_steps >= config.actor.env_steps_max {
            break "env_steps_max".into();
        }
        // Swap in the newest weights between ticks, never mid-step.
        if let Some(frame) = mailbox.take() {
            summary.weights_received += 1;
            match policy.load_weights(&frame) {
                Ok(version) => {
                    have_weights = true;
                    // The noise's schedule is the run's, not this actor's (see ExplorationNoise).
                    let run_env_steps = mailbox.run_env_steps();
                    for noise in &mut noises {
                        noise.follow_run_steps(run_env_steps);
                    }
                    metrics.on_weights(Some(version));
                    tracing::debug!(actor_id, version, "weights swapped in");
                }
                Err(error) => {
                    summary.weights_rejected += 1;
                    metrics.on_weights(None);
                    tracing::warn!(actor_id, %error, "weights rejected; keeping policy v{}", policy.version());
                }
            }
        }
        let version = if have_weights { policy.version() } else { 0 };

        // The replay ratio: no step while the replay server's gate holds (checked again every
        // GATE_POLL, so a stop request or new weights are seen within that).
        if gate.holds(&gate_subscriber) {
            let held = std::time::Instant::now();
            std::thread::sleep(GATE_POLL);
            let held_s = held.elapsed().as_secs_f64();
            summary.gate_wait_s += held_s;
            gate.held_s += held_s;
            if !gate.heard() && !said_no_gate && gate.held_s > NO_GATE_LOG_AFTER_S {
                said_no_gate = true;
                tracing::info!(
                    actor_id,
                    "no insert gate from the replay server yet: waiting for it before the first step"
                );
            }
            continue;
        }
        if gate.held_s > 0.0 {
            metrics.on_gate_wait(std::mem::take(&mut gate.held_s));
        }

        // One batched policy call, noise per env.
        batch.observations(&mut observations);
        // A (re)started actor of a run past its warm-up acts with the policy at once.
        if !said_warmup_done && mailbox.warmup_done() && summary.env_steps < config.actor.random_steps {
            said_warmup_done = true;
            tracing::info!(actor_id, env_steps = summary.env_steps, "the run's warm-up is over: no random steps");
        }
        let random = (summary.env_steps < config.actor.random_steps && !mailbox.warmup_done())
            || (!have_weights && config.actor.initial_policy == "random");
        if random {
            for a in actions.chunks_exact_mut(2) {
                for (value, (low, high)) in a.iter_mut().zip(&bounds) {
                    *value = rng.random_range(*low..=*high);
                }
            }
        } else {
            policy.act(&observations, k, &mut actions);
            for (a, noise) in actions.chunks_exact_mut(2).zip(&mut noises) {
                noise.perturb(a, &bounds);
            }
        }
        for (slot, a) in env_actions.iter_mut().zip(actions.chunks_exact(2)) {
            *slot = [a[0], a[1]];
        }
        batch.step(&env_actions, &mut outcomes);
        if let (Some(r), Ok(outcome)) = (episode_recordings.as_mut(), &outcomes[recordings::RECORDED_ENV]) {
            let e = recordings::RECORDED_ENV;
            r.stepped(e, &batch.envs()[e], env_actions[e], outcome);
        }

        // Records, checked where written.
        let mut count = 0;
        let invalid_before = summary.transitions_invalid;
        for env_id in 0..k {
            let outcome = match &outcomes[env_id] {
                Ok(outcome) => *outcome,
                Err(error) => bail!("env {env_id}: {error}"),
            };
            summary.env_steps += 1;
            let env = &batch.envs()[env_id];
            let ids = TransitionIds {
                actor_id,
                env_id: env_id as u32,
                episode_id: episode_counters[env_id],
                sequence,
                policy_version: version,
            };
            let obs = &observations[env_id * obs_dim..(env_id + 1) * obs_dim];
            let record = transition(ids, obs, env_actions[env_id], &outcome, env.observation());
            if let Err(error) = record.validate() {
                summary.transitions_invalid += 1;
                tracing::warn!(actor_id, env_id, %error, "transition failed its check; not published");
            } else {
                n_steps[env_id].push(record, |mut record| {
                    record.sequence = sequence;
                    records_out[count] = record;
                    count += 1;
                    sequence += 1;
                });
            }
        }
        let mut dropped = 0;
        if count > 0 {
            let sample = publisher.loan_slice_uninit(count).map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
            let sample = sample.write_from_slice(&records_out[..count]);
            let receivers = sample.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
            dropped = if receivers == 0 { count as u64 } else { 0 };
            summary.transitions_published += count as u64;
            summary.max_published_policy_version = summary.max_published_policy_version.max(version);
        }

        metrics.on_tick(k as u64, count as u64, summary.transitions_invalid - invalid_before, dropped);

        // Episode ends: a summary each, then a new episode with a fresh seed.
        let episodes_before = summary.episodes;
        for env_id in 0..k {
            let Ok(outcome) = outcomes[env_id] else { continue };
            if !(outcome.terminal || outcome.truncated) {
                continue;
            }
            let stats = *batch.envs()[env_id].episode();
            let episode = EpisodeSummary {
                layout_version: records::LAYOUT_VERSION,
                actor_id,
                env_id: env_id as u32,
                end_reason: end_code(stats.end),
                episode_id: episode_counters[env_id],
                policy_version: version,
                episode_return: stats.return_sum,
                coverage: stats.coverage,
                distance_m: stats.distance_m,
                steps: stats.steps,
                reserved: 0,
            };
            let _ = episode_publisher.send_copy(episode);
            metrics.on_episode(episode.end_reason, episode.episode_return, episode.coverage);
            summary.episodes += 1;
            episode_counters[env_id] += 1;
            noises[env_id].reset();
            let seed = episode_seed(config.run.seed, actor_id, env_id as u32, episode_counters[env_id]);
            batch.envs_mut()[env_id].reset(seed, &start).with_context(|| format!("env {env_id}: reset"))?;
            if let Some(r) = episode_recordings.as_mut() {
                r.episode_started(env_id, &batch.envs()[env_id], episode_counters[env_id], seed, version);
            }
        }
        // One wake-up per tick, after both the transitions and the episode summaries are out.
        if count > 0 || summary.episodes > episodes_before {
            let _ = notifier.notify();
        }
        if !tick_sleep.is_zero() {
            std::thread::sleep(tick_sleep);
        }
    };
    if let Some(r) = episode_recordings.as_mut() {
        r.close(); // an episode cut by the stop: finished, its metadata says where it stopped
    }
    summary.policy_version = if have_weights { policy.version() } else { 0 };
    summary.broadcast_latency_us = mailbox.latency_percentiles_us();
    stop.store(true, Ordering::Relaxed);
    let _ = subscription.join();
    std::fs::create_dir_all(&run_dir).ok();
    let path = run_dir.join(format!("actor-{actor_id}-summary.json"));
    std::fs::write(&path, summary.to_json(actor_id)).with_context(|| format!("writing {}", path.display()))?;
    tracing::info!(
        actor_id,
        env_steps = summary.env_steps,
        transitions = summary.transitions_published,
        episodes = summary.episodes,
        policy_version = summary.policy_version,
        reason = %summary.stop_reason,
        "actor stopped"
    );
    Ok(summary)
}

impl ActorConfig {
    /// The policy before the first weights: the actor's own seeded network (`initial`) or, with
    /// `random`, a network that is never asked (uniform actions are used instead).
    fn initial_policy(&self) -> Policy {
        let mut agent = self.agent.clone();
        agent.seed = agent.seed.wrapping_add(self.actor_id as u64 + 1);
        let device = ddpg::burn::tensor::Device::flex();
        let network = ddpg::Actor::new(&agent, &device);
        Policy::from_actor(&self.agent, &network, 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(step: u32, reward: f32, flags: u32) -> Transition {
        let mut r = Transition::zeroed();
        r.step_index = step;
        r.reward = reward;
        r.flags = flags;
        r.obs[0] = step as f32;
        r.next_obs[0] = step as f32 + 1.0;
        r
    }

    /// The records emitted, and how many steps left none (a truncation's short ones).
    fn run(n: usize, steps: &[(f32, u32)]) -> (Vec<Transition>, usize) {
        let mut buffer = NStep::new(n, 0.5);
        let mut out = Vec::new();
        for (i, &(reward, flags)) in steps.iter().enumerate() {
            buffer.push(record(i as u32, reward, flags), |r| out.push(r));
            assert!(buffer.held() < n, "at most n - 1 records wait");
        }
        assert_eq!(buffer.held(), 0, "an episode's end leaves nothing held");
        let dropped = steps.len() - out.len();
        (out, dropped)
    }

    #[test]
    fn n_step_sums_discounted_rewards_and_takes_the_nth_next_observation() {
        // One step: every record unchanged.
        let (out, dropped) = run(1, &[(1.0, 0), (2.0, 0), (3.0, records::FLAG_TRUNCATED)]);
        assert_eq!((out.len(), dropped), (3, 0));
        assert_eq!(out[2], record(2, 3.0, records::FLAG_TRUNCATED));

        // Three steps, gamma 0.5, ending terminal: full records, then the tail with what it has.
        let steps = [(1.0, 0), (2.0, 0), (4.0, 0), (8.0, 0), (16.0, records::FLAG_TERMINAL)];
        let (out, dropped) = run(3, &steps);
        assert_eq!(dropped, 0);
        let summary: Vec<(u32, f32, f32, u32)> =
            out.iter().map(|r| (r.step_index, r.reward, r.next_obs[0], r.flags)).collect();
        assert_eq!(
            summary,
            [
                (0, 1.0 + 1.0 + 1.0, 3.0, 0),
                (1, 2.0 + 2.0 + 2.0, 4.0, 0),
                (2, 4.0 + 4.0 + 4.0, 5.0, records::FLAG_TERMINAL),
                (3, 8.0 + 8.0, 5.0, records::FLAG_TERMINAL),
                (4, 16.0, 5.0, records::FLAG_TERMINAL),
            ]
        );

        // Ending truncated: the full record is emitted, the shorter ones are dropped.
        let steps = [(1.0, 0), (2.0, 0), (4.0, 0), (8.0, records::FLAG_TRUNCATED)];
        let (out, dropped) = run(3, &steps);
        assert_eq!(dropped, 2);
        let summary: Vec<(u32, f32, u32)> = out.iter().map(|r| (r.step_index, r.reward, r.flags)).collect();
        assert_eq!(summary, [(0, 1.0 + 1.0 + 1.0, 0), (1, 2.0 + 2.0 + 2.0, records::FLAG_TRUNCATED)]);
    }
}
