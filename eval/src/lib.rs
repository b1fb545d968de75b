//! Evaluation: runs a controller (a learned policy without noise, or a classical explorer from
//! [`sim::explore`]) on a set of maps and start poses, and reports per episode and per map:
//! coverage (mean, worst), return G, steps, metres driven, collisions, and the steps to reach
//! 90 % and 99 % coverage. Episodes are independent and run in parallel (rayon); each is seeded,
//! so a rerun gives the same numbers.

pub mod figures;
pub mod policy;
pub mod report;

use serde::Serialize;
use sim::config::SimConfig;
use sim::env::{Env, MapSource, Start};
use sim::explore::Explorer;
use sim::robot::{pose, Pose};
use std::fmt::Write as _;

/// One evaluation episode to run.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    /// Map group label (`simple`, `obstacles`, `heldout`, or a file name).
    pub group: String,
    /// Map label within the group (`heldout-3`, ...).
    pub map: String,
    /// Where the map comes from.
    pub source: MapSource,
    /// Start pose label (`paper`, `random`).
    pub start_label: String,
    /// The start.
    pub start: Start,
    /// Episode seed (procedural map, random start, sensor noise).
    pub seed: u64,
    /// Whether to keep the path picture.
    pub figure: bool,
    /// Record the episode to this MCAP file.
    pub record: Option<std::path::PathBuf>,
    /// Keep one [`STEPS_CSV_HEADER`] row per step (`EpisodeResult::steps_csv`).
    pub trace: bool,
}

/// Columns of the per-step trace (`eval run --trace`): the episode, the step, the pose after
/// it, the commanded action, the reward, coverage, the metres driven and the shortest beam this
/// step, whether an obstacle stopped the motion, and the frontier features the policy saw after
/// the step (empty when `observation.frontier` is off).
pub const STEPS_CSV_HEADER: &str = "map,start,seed,step,x_m,y_m,theta_rad,v_mps,w_radps,reward,coverage,\
distance_m,shortest_range_m,blocked,frontier_sin,frontier_cos,frontier_distance\n";

/// What one episode did.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeResult {
    /// Map group.
    pub group: String,
    /// Map label.
    pub map: String,
    /// Start label.
    pub start: String,
    /// Seed.
    pub seed: u64,
    /// Start pose, metres and radians.
    pub start_x_m: f64,
    /// Start pose.
    pub start_y_m: f64,
    /// Start heading.
    pub start_theta_rad: f64,
    /// Final coverage, 0..1.
    pub coverage: f64,
    /// Return G (undiscounted sum of rewards).
    pub return_sum: f64,
    /// Steps taken.
    pub steps: u32,
    /// Metres driven.
    pub distance_m: f64,
    /// Steps whose motion an obstacle stopped.
    pub collisions: u32,
    /// Whether the robot touched an obstacle (a blocked step or a bump:
    /// `sim::env::EpisodeStats::collided`, the rule the learner's validation uses too).
    pub collided: bool,
    /// How the episode ended.
    pub end: String,
    /// First step at which coverage reached 90 % (None: never).
    pub steps_to_90: Option<u32>,
    /// First step at which coverage reached 99 % (None: never).
    pub steps_to_99: Option<u32>,
    /// Metres driven when coverage first reached 95 % (None: never): the obstacles room's target,
    /// and where the last few per cent's clean-up starts (`distance_m` minus this is its cost).
    pub metres_to_95: Option<f64>,
    /// The path picture (PNG), when asked for.
    #[serde(skip)]
    pub figure_png: Option<Vec<u8>>,
    /// One [`STEPS_CSV_HEADER`] row per step, when asked for (`EpisodeSpec::trace`).
    #[serde(skip)]
    pub steps_csv: Option<String>,
}

/// Runs one episode of `controller` to its end. Errors only when the spec is unusable (a start
/// in collision, say); the controller cannot make it fail (its actions are clamped).
pub fn run_episode(
    config: &SimConfig,
    spec: &EpisodeSpec,
    controller: &mut dyn Explorer,
) -> anyhow::Result<EpisodeResult> {
    let mut env = Env::new(config, spec.source.clone())?;
    let (mut to_90, mut to_99, mut metres_95) = (None, None, None);
    let mut recorder = None;
    let mut record_error = None;
    let mut steps_csv = spec.trace.then(String::new);
    let stats = sim::explore::run_episode_with(&mut env, spec.seed, &spec.start, controller, |env, step| match step {
        None => {
            if let Some(path) = &spec.record {
                let meta = recording::EpisodeMeta {
                    actor_id: 0,
                    env_id: 0,
                    episode_id: 0,
                    seed: spec.seed,
                    map_name: spec.map.clone(),
                    policy_version: 0,
                    start_time_ns: recording::unix_time_ns(),
                };
                match recording::EpisodeRecorder::create(path, env, &recording::RecorderConfig::default(), &meta) {
                    Ok(r) => recorder = Some(r),
                    Err(e) => record_error = Some(e),
                }
            }
        }
        Some((action, outcome)) => {
            if to_90.is_none() && outcome.info.coverage >= 0.9 {
                to_90 = Some(outcome.info.step_index);
            }
            if metres_95.is_none() && outcome.info.coverage >= 0.95 {
                metres_95 = Some(env.episode().distance_m);
            }
            if to_99.is_none() && outcome.info.coverage >= 0.99 {
                to_99 = Some(outcome.info.step_index);
            }
            if let Some(rows) = steps_csv.as_mut() {
                trace_row(rows, spec, env, action, outcome);
            }
            if let Some(r) = recorder.as_mut() {
                if let Err(e) = r.record_step(env, action, outcome) {
                    record_error = Some(e);
                    recorder = None;
                }
            }
        }
    })?;
    if let Some(e) = record_error {
        anyhow::bail!("recording {}: {e}", spec.map);
    }
    if let Some(r) = recorder {
        r.finish()?;
    }
    let start = env.path()[0];
    let figure_png =
        spec.figure.then(|| sim::render::render_png(&env.world().truth, Some(env.occupancy()), env.path(), 3));
    Ok(EpisodeResult {
        group: spec.group.clone(),
        map: spec.map.clone(),
        start: spec.start_label.clone(),
        seed: spec.seed,
        start_x_m: start.translation.x,
        start_y_m: start.translation.y,
        start_theta_rad: start.rotation.angle(),
        coverage: stats.coverage,
        return_sum: stats.return_sum,
        steps: stats.steps,
        distance_m: stats.distance_m,
        collisions: stats.blocked_steps,
        collided: stats.collided(),
        end: stats.end.map(|e| e.as_str()).unwrap_or("none").to_string(),
        steps_to_90: to_90,
        steps_to_99: to_99,
        metres_to_95: metres_95,
        figure_png,
        steps_csv,
    })
}

/// Appends one [`STEPS_CSV_HEADER`] row.
fn trace_row(rows: &mut String, spec: &EpisodeSpec, env: &Env, action: [f32; 2], outcome: &sim::env::StepOutcome) {
    let p = env.pose();
    let i = &outcome.info;
    let _ = write!(
        rows,
        "{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.6},{:.4},{:.4},{}",
        spec.map,
        spec.start_label,
        spec.seed,
        i.step_index,
        p.translation.x,
        p.translation.y,
        p.rotation.angle(),
        action[0],
        action[1],
        outcome.reward,
        i.coverage,
        i.distance_m,
        i.shortest_range_m,
        i.blocked as u8
    );
    if let Some(f) = env.frontier_observation() {
        let _ = writeln!(rows, ",{:.4},{:.4},{:.4}", f[0], f[1], f[2]);
    } else {
        rows.push_str(",,,\n");
    }
}

/// The paper's start pose on a built-in map: (6, 4) on `simple`, (13, 5) on `obstacles`,
/// heading 0.
pub fn paper_start(map: &str) -> Option<Pose> {
    match map {
        "simple" => Some(pose(6.0, 4.0, 0.0)),
        "obstacles" => Some(pose(13.0, 5.0, 0.0)),
        _ => None,
    }
}

/// Aggregates of one map group.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct GroupSummary {
    /// The group.
    pub group: String,
    /// Episodes.
    pub episodes: usize,
    /// Mean coverage, 0..1.
    pub coverage_mean: f64,
    /// Worst coverage, 0..1.
    pub coverage_worst: f64,
    /// Mean return.
    pub return_mean: f64,
    /// Mean steps.
    pub steps_mean: f64,
    /// Mean metres driven.
    pub distance_mean_m: f64,
    /// Share of episodes with a collision, 0..1.
    pub collision_rate: f64,
    /// Coverage points (percent) per metre driven: mean coverage over mean metres.
    pub coverage_pct_per_m: f64,
    /// Share of episodes that reached 99 %.
    pub reached_99: f64,
    /// Mean steps to 90 % over the episodes that reached it.
    pub steps_to_90_mean: Option<f64>,
    /// Mean steps to 99 % over the episodes that reached it.
    pub steps_to_99_mean: Option<f64>,
    /// Mean metres to 95 % over the episodes that reached it.
    pub metres_to_95_mean: Option<f64>,
    /// Mean metres driven after reaching 95 %, over the same episodes.
    pub metres_after_95_mean: Option<f64>,
}

/// Per-group aggregates, groups in first-seen order.
pub fn summarize(results: &[EpisodeResult]) -> Vec<GroupSummary> {
    let mut groups: Vec<String> = Vec::new();
    for r in results {
        if !groups.contains(&r.group) {
            groups.push(r.group.clone());
        }
    }
    groups
        .into_iter()
        .map(|group| {
            let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.group == group).collect();
            let n = rs.len() as f64;
            let mean = |f: &dyn Fn(&EpisodeResult) -> f64| rs.iter().map(|r| f(r)).sum::<f64>() / n;
            let mean_some = |f: &dyn Fn(&EpisodeResult) -> Option<f64>| {
                let v: Vec<f64> = rs.iter().filter_map(|r| f(r)).collect();
                (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
            };
            GroupSummary {
                group,
                episodes: rs.len(),
                coverage_mean: mean(&|r| r.coverage),
                coverage_worst: rs.iter().map(|r| r.coverage).fold(f64::INFINITY, f64::min),
                return_mean: mean(&|r| r.return_sum),
                steps_mean: mean(&|r| r.steps as f64),
                distance_mean_m: mean(&|r| r.distance_m),
                collision_rate: mean(&|r| r.collided as u8 as f64),
                coverage_pct_per_m: 100.0 * mean(&|r| r.coverage) / mean(&|r| r.distance_m).max(1e-9),
                reached_99: mean(&|r| (r.steps_to_99.is_some()) as u8 as f64),
                steps_to_90_mean: mean_some(&|r| r.steps_to_90.map(f64::from)),
                steps_to_99_mean: mean_some(&|r| r.steps_to_99.map(f64::from)),
                metres_to_95_mean: mean_some(&|r| r.metres_to_95),
                metres_after_95_mean: mean_some(&|r| r.metres_to_95.map(|m| r.distance_m - m)),
            }
        })
        .collect()
}

fn opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.0}")).unwrap_or_else(|| "-".into())
}

/// The per-group table for a terminal.
pub fn summary_table(controller: &str, summaries: &[GroupSummary]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<18} {:<12} {:>4} {:>8} {:>8} {:>8} {:>7} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7}",
        "controller",
        "maps",
        "eps",
        "cov_mean",
        "cov_min",
        "return",
        "steps",
        "metres",
        "m>95",
        "coll%",
        "t90",
        "t99",
        "%/m"
    );
    for g in summaries {
        let _ = writeln!(
            s,
            "{:<18} {:<12} {:>4} {:>7.2}% {:>7.2}% {:>8.1} {:>7.1} {:>7.1} {:>6} {:>5.1}% {:>6} {:>6} {:>7.3}",
            controller,
            g.group,
            g.episodes,
            100.0 * g.coverage_mean,
            100.0 * g.coverage_worst,
            g.return_mean,
            g.steps_mean,
            g.distance_mean_m,
            g.metres_after_95_mean.map(|m| format!("{m:.1}")).unwrap_or_else(|| "-".into()),
            100.0 * g.collision_rate,
            opt(g.steps_to_90_mean),
            opt(g.steps_to_99_mean),
            g.coverage_pct_per_m
        );
    }
    s
}

/// The per-episode table for a terminal.
pub fn episode_table(results: &[EpisodeResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<14} {:<7} {:>20} {:>7} {:>8} {:>5} {:>7} {:>5} {:>5} {:>5} {:<10}",
        "map", "start", "seed", "cov", "return", "steps", "metres", "coll", "t90", "t99", "end"
    );
    for r in results {
        let _ = writeln!(
            s,
            "{:<14} {:<7} {:>20} {:>6.2}% {:>8.1} {:>5} {:>7.1} {:>5} {:>5} {:>5} {:<10}",
            r.map,
            r.start,
            r.seed,
            100.0 * r.coverage,
            r.return_sum,
            r.steps,
            r.distance_m,
            r.collisions,
            r.steps_to_90.map(|v| v.to_string()).unwrap_or("-".into()),
            r.steps_to_99.map(|v| v.to_string()).unwrap_or("-".into()),
            r.end
        );
    }
    s
}

/// CSV of the episodes (header first).
pub fn episodes_csv(results: &[EpisodeResult]) -> String {
    let mut s = String::from(
        "group,map,start,seed,start_x_m,start_y_m,start_theta_rad,coverage,return,steps,distance_m,collisions,end,steps_to_90,steps_to_99,metres_to_95\n",
    );
    for r in results {
        let o = |v: Option<u32>| v.map(|v| v.to_string()).unwrap_or_default();
        let _ = writeln!(
            s,
            "{},{},{},{},{:.3},{:.3},{:.4},{:.6},{:.4},{},{:.3},{},{},{},{},{}",
            r.group,
            r.map,
            r.start,
            r.seed,
            r.start_x_m,
            r.start_y_m,
            r.start_theta_rad,
            r.coverage,
            r.return_sum,
            r.steps,
            r.distance_m,
            r.collisions,
            r.end,
            o(r.steps_to_90),
            o(r.steps_to_99),
            r.metres_to_95.map(|m| format!("{m:.3}")).unwrap_or_default()
        );
    }
    s
}

/// JSON lines of the episodes.
pub fn episodes_jsonl(results: &[EpisodeResult]) -> String {
    let mut s = String::new();
    for r in results {
        s.push_str(&serde_json::to_string(r).expect("plain data serializes"));
        s.push('\n');
    }
    s
}
