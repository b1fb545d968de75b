//! Periodic validation while training: the current policy, without noise, on a fixed set of
//! validation episodes of the run's own world (for procedural rooms: [`sim::seed::validation_seed`]s,
//! which the evaluation's held-out seeds never are, and training's only by chance; see
//! [`sim::seed`]). The best-scoring policy so far is kept as `<run-dir>/best/ckpt-<updates>.bin`, so a
//! policy that gets worse late in training does not cost the run its result. With
//! `learner.validate_rounds_kept` > 0 every round's policy is also kept, the newest N, in
//! `<run-dir>/rounds/` (to compare rounds, or another selection rule, offline with `eval`).
//!
//! With `learner.validate_empty_share` > 0 and procedural rooms, that share of the rooms (spread
//! evenly over the indices) is drawn with no boxes: the rooms of training always have some, and
//! a policy that turned lazy in open space would otherwise pass.
//!
//! Score = mean coverage - share of episodes with a collision - `learner.validate_metre_cost` x
//! mean metres driven (0 by default: coverage alone).
//!
//! Time to target: a round meets the target when its mean coverage reaches
//! `learner.target_coverage`, its collision share is at most `learner.target_collision_rate`
//! and its coverage per metre is at least that of the explorer `learner.target_per_metre_of`
//! on the same rooms (run once at start). The first round that meets it is recorded (training
//! seconds, updates, env steps), kept across resumes through `validation.csv`.
//!
//! At the end of a run the final selection (`learner.final_select_episodes`) scores its
//! candidates on rooms of its own ([`Validator::evaluate_final`]) and picks by [`pick_final`].

use anyhow::{Context, Result};
use ddpg::Policy;
use proto::sections::LearnerSection;
use rayon::prelude::*;
use run::checkpoint::{write_checkpoint, LearnerCheckpoint};
use run::PolicyController;
use sim::config::SimConfig;
use sim::env::{Env, MapSource, Start};
use sim::seed;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The columns of `<run-dir>/validation.csv`.
pub const HEADER: &str =
    "updates,elapsed_s,coverage_mean,coverage_worst,collision_rate,metres_mean,score,best,env_steps";

/// 100 x coverage / metres, percent of the room per metre (0 when nothing was driven).
fn per_metre(coverage: f64, metres: f64) -> f64 {
    if metres > 0.0 {
        100.0 * coverage / metres
    } else {
        0.0
    }
}

/// What a validation round must reach for the time to target.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Target {
    /// Least mean coverage, fraction of the room.
    pub coverage: f64,
    /// Largest share of episodes with a collision.
    pub collision_rate: f64,
    /// Least coverage per metre, percent of the room per metre (the explorer's on the same
    /// rooms; `None`: no such condition).
    pub per_metre: Option<f64>,
}

impl Target {
    /// Whether a round with these numbers meets the target.
    pub fn met(&self, coverage_mean: f64, collision_rate: f64, metres_mean: f64) -> bool {
        let per_metre = per_metre(coverage_mean, metres_mean);
        coverage_mean >= self.coverage
            && collision_rate <= self.collision_rate
            && self.per_metre.is_none_or(|least| per_metre >= least)
    }
}

/// The first validation round that met the target.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TargetReached {
    /// The round's policy version (updates).
    pub updates: u64,
    /// Training seconds of the run at the round, resumes included.
    pub train_seconds: f64,
    /// Env steps of all actors at the round (replay's inserts; 0 in a log of before this column).
    pub env_steps: u64,
    /// The round's mean coverage.
    pub coverage_mean: f64,
    /// The round's collision share.
    pub collision_rate: f64,
    /// The round's coverage per metre, percent per metre.
    pub per_metre: f64,
}

/// The first row of an earlier log that meets `target` (columns by name; rows that do not parse
/// are skipped).
fn first_reached(header: &str, rows: &[&str], target: &Target) -> Option<TargetReached> {
    let columns: Vec<&str> = header.split(',').collect();
    let at = |name: &str| columns.iter().position(|c| *c == name);
    let (u, e, c, k, m) =
        (at("updates")?, at("elapsed_s")?, at("coverage_mean")?, at("collision_rate")?, at("metres_mean")?);
    let steps = at("env_steps");
    rows.iter().find_map(|row| {
        let cells: Vec<&str> = row.split(',').collect();
        let f = |i: usize| cells.get(i)?.parse::<f64>().ok().filter(|x| x.is_finite());
        let (coverage_mean, collision_rate, metres_mean) = (f(c)?, f(k)?, f(m)?);
        target.met(coverage_mean, collision_rate, metres_mean).then(|| TargetReached {
            updates: cells.get(u).and_then(|x| x.parse().ok()).unwrap_or(0),
            train_seconds: f(e).unwrap_or(0.0),
            env_steps: steps.and_then(|i| cells.get(i)?.parse().ok()).unwrap_or(0),
            coverage_mean,
            collision_rate,
            per_metre: per_metre(coverage_mean, metres_mean),
        })
    })
}

/// Reads what an earlier run of the same run directory logged: the best score so far (so a
/// resumed run replaces `best/` only with a better policy) and the first round that met
/// `target`. A log with other columns (an older version's) is renamed to `validation-<n>.csv`,
/// kept, and its columns still read by name; a row that does not parse (the last one, cut by a
/// crash) is skipped.
fn resume_log(path: &Path, target: &Target) -> Result<(Option<f64>, Option<TargetReached>)> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((None, None)),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("");
    let rows: Vec<&str> = lines.collect();
    let score_column = header.split(',').position(|c| c == "score");
    let best = score_column.and_then(|k| {
        rows.iter()
            .filter_map(|line| line.split(',').nth(k)?.parse::<f64>().ok())
            .filter(|s| s.is_finite())
            .reduce(f64::max)
    });
    let reached = first_reached(header, &rows, target);
    if header != HEADER {
        // Bounded: at most 1,000 names tried.
        let dir = path.parent().unwrap_or(Path::new("."));
        let keep = (1..=1000)
            .map(|n| dir.join(format!("validation-{n}.csv")))
            .find(|p| !p.exists())
            .with_context(|| format!("{}: no free validation-<n>.csv name to keep it under", path.display()))?;
        std::fs::rename(path, &keep)
            .with_context(|| format!("{} has other columns; renaming it to {}", path.display(), keep.display()))?;
        tracing::warn!(old = %keep.display(), "validation.csv had other columns: kept under a new name, a new log started");
    }
    Ok((best, reached))
}

/// One validation round's numbers.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Validation {
    /// Mean final coverage, 0..1.
    pub coverage_mean: f64,
    /// Worst final coverage, 0..1.
    pub coverage_worst: f64,
    /// Share of episodes with a blocked step or a bump.
    pub collision_rate: f64,
    /// Mean metres driven per episode.
    pub metres_mean: f64,
    /// coverage_mean - collision_rate - `learner.validate_metre_cost` x metres_mean.
    pub score: f64,
}

impl Validation {
    /// Coverage per metre driven as `eval` reports it: 100 x mean coverage / mean metres, % of
    /// the room per metre (0 when nothing was driven).
    pub fn per_metre(&self) -> f64 {
        per_metre(self.coverage_mean, self.metres_mean)
    }
}

/// The final selection's rule (`learner.final_select_episodes`): which candidates may be picked
/// (the fewest collisions among all, and a mean coverage at least the best of those less
/// `coverage_slack`) and the one picked, the most coverage per metre of them (the first of
/// equals); `None` for no candidates.
pub fn pick_final(candidates: &[Validation], coverage_slack: f64) -> Option<(Vec<bool>, usize)> {
    let fewest = candidates.iter().map(|v| v.collision_rate).reduce(f64::min)?;
    let safest = |v: &Validation| v.collision_rate <= fewest;
    let coverage = candidates.iter().filter(|v| safest(v)).map(|v| v.coverage_mean).fold(f64::MIN, f64::max);
    let eligible: Vec<bool> =
        candidates.iter().map(|v| safest(v) && v.coverage_mean >= coverage - coverage_slack).collect();
    let mut chosen = None::<usize>;
    for (i, v) in candidates.iter().enumerate() {
        if eligible[i] && chosen.is_none_or(|c| v.per_metre() > candidates[c].per_metre()) {
            chosen = Some(i);
        }
    }
    Some((eligible, chosen.expect("the safest candidate with the most coverage is eligible")))
}

/// The coverage per metre (percent per metre) of explorer `name` on the validation rooms.
fn explorer_per_metre(sim: &SimConfig, rooms: &[Room], name: &str) -> Result<f64> {
    let results: Vec<Result<(f64, f64)>> = rooms
        .par_iter()
        .map(|&Room { seed, ref source }| {
            let mut env = Env::new(sim, source.clone())?;
            let mut explorer = sim::explore::by_name(name, &env).with_context(|| {
                format!("learner.target_per_metre_of: no explorer \"{name}\" (one of {:?})", sim::explore::EXPLORERS)
            })?;
            let stats = sim::explore::run_episode(&mut env, seed, &Start::Random, explorer.as_mut())?;
            Ok((stats.coverage, stats.distance_m))
        })
        .collect();
    let results: Vec<(f64, f64)> = results.into_iter().collect::<Result<_>>()?;
    let n = results.len() as f64;
    let coverage = results.iter().map(|r| r.0).sum::<f64>() / n;
    let metres = results.iter().map(|r| r.1).sum::<f64>() / n;
    let per_metre = per_metre(coverage, metres);
    tracing::info!(
        explorer = name,
        coverage = format!("{:.1} %", 100.0 * coverage),
        metres = format!("{metres:.0}"),
        per_metre = format!("{per_metre:.2} %/m"),
        "the target's coverage per metre, on the validation rooms"
    );
    Ok(per_metre)
}

/// One validation episode: its seed and the world it is drawn from.
#[derive(Debug, Clone)]
struct Room {
    seed: u64,
    source: MapSource,
}

/// The validation episodes of `indices`: `empty_share` of them (spread evenly; with procedural
/// rooms only) in rooms drawn without boxes (`learner.validate_empty_share`).
fn validation_rooms(source: &MapSource, indices: std::ops::Range<u64>, empty_share: f64) -> Vec<Room> {
    let empty = match source {
        MapSource::Procedural { config, resolution_m } if empty_share > 0.0 => Some(MapSource::Procedural {
            config: sim::config::ProceduralConfig { obstacle_density: 0.0, ..config.clone() },
            resolution_m: *resolution_m,
        }),
        _ => None,
    };
    let start = indices.start;
    indices
        .map(|i| {
            let k = (i - start) as f64;
            let is_empty = ((k + 1.0) * empty_share).floor() > (k * empty_share).floor();
            let source = match &empty {
                Some(empty) if is_empty => empty.clone(),
                _ => source.clone(),
            };
            Room { seed: seed::validation_seed(i), source }
        })
        .collect()
}

/// Runs validation rounds on schedule and keeps the best policy.
pub struct Validator {
    sim: SimConfig,
    rooms: Vec<Room>,
    final_rooms: Vec<Room>,
    /// Updates between rounds.
    every: u64,
    metre_cost: f64,
    rounds_kept: usize,
    /// The update count of the next round.
    next_at: u64,
    best: Option<f64>,
    dir: PathBuf,
    rounds_dir: PathBuf,
    log: std::fs::File,
    target: Target,
    reached: Option<TargetReached>,
}

impl Validator {
    /// `None` when `learner.validate_episodes` is 0.
    pub fn new(sim: SimConfig, base_dir: &Path, learner: &LearnerSection, run_dir: &Path) -> Result<Option<Self>> {
        let episodes = learner.validate_episodes;
        if episodes == 0 {
            return Ok(None);
        }
        let source = sim::load_map_source(&sim, &sim.world.map, base_dir).context("validation map")?;
        let share = learner.validate_empty_share;
        let rooms = validation_rooms(&source, 0..episodes as u64, share);
        // The final selection's rooms: indices far above any round's (at most 10,000).
        let first = seed::FINAL_SELECTION_SEED_INDEX;
        let final_rooms = validation_rooms(&source, first..first + learner.final_select_episodes as u64, share);
        let per_metre = if learner.target_per_metre_of.is_empty() {
            None
        } else {
            Some(explorer_per_metre(&sim, &rooms, &learner.target_per_metre_of)?)
        };
        let target =
            Target { coverage: learner.target_coverage, collision_rate: learner.target_collision_rate, per_metre };
        let path = run_dir.join("validation.csv");
        let (best, reached) = resume_log(&path, &target)?;
        let new = !path.exists();
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        if new {
            writeln!(log, "{HEADER}")?;
        }
        Ok(Some(Self {
            sim,
            rooms,
            final_rooms,
            every: learner.validate_every_updates,
            metre_cost: learner.validate_metre_cost,
            rounds_kept: learner.validate_rounds_kept as usize,
            next_at: learner.validate_every_updates,
            best,
            dir: run_dir.join("best"),
            rounds_dir: run_dir.join("rounds"),
            log,
            target,
            reached,
        }))
    }

    /// The target a round must meet.
    pub fn target(&self) -> Target {
        self.target
    }

    /// The first round that met the target (this run's or, resumed, an earlier one's).
    pub fn reached(&self) -> Option<TargetReached> {
        self.reached
    }

    /// The best round's score so far (this run's and, resumed, the earlier ones' in the log).
    pub fn best_score(&self) -> Option<f64> {
        self.best
    }

    /// The first round after `updates` (a resumed run's count) is at the next multiple of
    /// `learner.validate_every_updates`.
    pub fn start_at(&mut self, updates: u64) {
        self.next_at = self.next_round_after(updates);
    }

    fn next_round_after(&self, updates: u64) -> u64 {
        (updates / self.every).saturating_add(1).saturating_mul(self.every)
    }

    /// Whether a round is due at `updates`.
    pub fn due(&self, updates: u64) -> bool {
        updates >= self.next_at
    }

    /// Runs the round's episodes (in parallel) for `policy`.
    pub fn evaluate(&self, policy: &Policy) -> Result<Validation> {
        self.evaluate_on(&self.rooms, policy, &|| {})
    }

    /// Runs the final selection's episodes (`learner.final_select_episodes`, in parallel) for
    /// `policy`, calling `episode_done` after each.
    pub fn evaluate_final(&self, policy: &Policy, episode_done: &(dyn Fn() + Sync)) -> Result<Validation> {
        self.evaluate_on(&self.final_rooms, policy, episode_done)
    }

    fn evaluate_on(&self, rooms: &[Room], policy: &Policy, episode_done: &(dyn Fn() + Sync)) -> Result<Validation> {
        let results: Vec<Result<(f64, bool, f64)>> = rooms
            .par_iter()
            .map(|&Room { seed, ref source }| {
                let mut env = Env::new(&self.sim, source.clone())?;
                let mut controller = PolicyController::new(policy.clone());
                let stats = sim::explore::run_episode(&mut env, seed, &Start::Random, &mut controller)?;
                episode_done();
                Ok((stats.coverage, stats.collided(), stats.distance_m))
            })
            .collect();
        let results: Vec<(f64, bool, f64)> = results.into_iter().collect::<Result<_>>()?;
        let n = results.len() as f64;
        let coverage_mean = results.iter().map(|r| r.0).sum::<f64>() / n;
        let collision_rate = results.iter().filter(|r| r.1).count() as f64 / n;
        let metres_mean = results.iter().map(|r| r.2).sum::<f64>() / n;
        Ok(Validation {
            coverage_mean,
            coverage_worst: results.iter().map(|r| r.0).fold(f64::INFINITY, f64::min),
            collision_rate,
            metres_mean,
            score: coverage_mean - collision_rate - self.metre_cost * metres_mean,
        })
    }

    /// A round at `elapsed_s` training seconds and `env_steps`: evaluates `policy`, logs it, and
    /// writes `checkpoint()` to `best/` when it is the best so far. Returns the numbers, whether
    /// it was the best, and whether it is the first to meet the target.
    pub fn round(
        &mut self,
        policy: &Policy,
        elapsed_s: f64,
        env_steps: u64,
        checkpoint: impl FnOnce() -> Result<LearnerCheckpoint>,
    ) -> Result<(Validation, bool, bool)> {
        self.next_at = self.next_round_after(policy.version());
        let v = self.evaluate(policy)?;
        let first_at_target =
            self.reached.is_none() && self.target.met(v.coverage_mean, v.collision_rate, v.metres_mean);
        if first_at_target {
            self.reached = Some(TargetReached {
                updates: policy.version(),
                train_seconds: elapsed_s,
                env_steps,
                coverage_mean: v.coverage_mean,
                collision_rate: v.collision_rate,
                per_metre: v.per_metre(),
            });
        }
        let best = self.best.is_none_or(|b| v.score > b);
        if best || self.rounds_kept > 0 {
            let checkpoint = checkpoint()?;
            if best {
                self.best = Some(v.score);
                write_checkpoint(&self.dir, &checkpoint, 1)?;
            }
            if self.rounds_kept > 0 {
                write_checkpoint(&self.rounds_dir, &checkpoint, self.rounds_kept)?;
            }
        }
        writeln!(
            self.log,
            "{},{:.1},{:.5},{:.5},{:.4},{:.2},{:.5},{},{}", // HEADER's columns
            policy.version(),
            elapsed_s,
            v.coverage_mean,
            v.coverage_worst,
            v.collision_rate,
            v.metres_mean,
            v.score,
            best as u8,
            env_steps
        )?;
        self.log.flush()?;
        Ok((v, best, first_at_target))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(coverage_mean: f64, collision_rate: f64, metres_mean: f64) -> Validation {
        Validation { coverage_mean, coverage_worst: coverage_mean, collision_rate, metres_mean, score: 0.0 }
    }

    #[test]
    fn an_empty_share_of_the_procedural_validation_rooms_has_no_boxes_spread_evenly() {
        let config = sim::config::ProceduralConfig::default();
        let procedural = MapSource::Procedural { config: config.clone(), resolution_m: 0.1 };
        let empty = |rooms: &[Room]| -> Vec<bool> {
            rooms
                .iter()
                .map(|r| match &r.source {
                    MapSource::Procedural { config, .. } => config.obstacle_density == 0.0,
                    MapSource::Fixed(_) => false,
                })
                .collect()
        };
        let rooms = validation_rooms(&procedural, 0..48, 0.25);
        let flags = empty(&rooms);
        assert_eq!(flags.iter().filter(|&&e| e).count(), 12);
        assert!(flags.chunks(4).all(|c| c == [false, false, false, true]), "{flags:?}");
        // The same seeds as without the share, and the rest of the room rules as configured.
        let plain = validation_rooms(&procedural, 0..48, 0.0);
        assert!(empty(&plain).iter().all(|&e| !e) && config.obstacle_density > 0.0);
        assert!(rooms.iter().zip(&plain).all(|(a, b)| a.seed == b.seed));
        match &rooms[3].source {
            MapSource::Procedural { config: c, .. } => {
                assert_eq!(*c, sim::config::ProceduralConfig { obstacle_density: 0.0, ..config.clone() })
            }
            MapSource::Fixed(_) => panic!("a procedural room"),
        }
        // The final selection's rooms start far above the rounds' and follow the same rule.
        let first = seed::FINAL_SELECTION_SEED_INDEX;
        assert_eq!(empty(&validation_rooms(&procedural, first..first + 8, 0.5)), [false, true].repeat(4));
        // Every room empty at 1; a fixed map has no boxes to take away.
        assert!(empty(&validation_rooms(&procedural, 0..5, 1.0)).iter().all(|&e| e));
        let world = sim::env::World::new(sim::maps::builtin("obstacles", 0.1).unwrap().unwrap(), 0.18);
        assert!(empty(&validation_rooms(&MapSource::Fixed(world), 0..8, 0.5)).iter().all(|&e| !e));
    }

    #[test]
    fn the_final_pick_drives_least_per_coverage_among_the_safest_that_see_nearly_the_most() {
        assert_eq!(pick_final(&[], 0.015), None);
        // 1.60 %/m at 0.98; 1.70 at 0.97 (within 0.015 of 0.98): picked; 1.90 at 0.95 sees too
        // little; 2.0 at 0.99 with a collision is not among the safest (and does not set the
        // coverage bar).
        let candidates = [v(0.98, 0.0, 61.25), v(0.97, 0.0, 57.06), v(0.95, 0.0, 50.0), v(0.99, 0.01, 49.5)];
        let (eligible, chosen) = pick_final(&candidates, 0.015).unwrap();
        assert_eq!(eligible, [true, true, false, false]);
        assert_eq!(chosen, 1);
        // With no slack only the most coverage qualifies; with a slack of 1 all the safest do.
        assert_eq!(pick_final(&candidates, 0.0).unwrap(), (vec![true, false, false, false], 0));
        assert_eq!(pick_final(&candidates, 1.0).unwrap().1, 2);
        // Equals: the first. Nothing driven: 0 %/m, never above one that drove.
        assert_eq!(pick_final(&[v(0.9, 0.0, 60.0), v(0.9, 0.0, 60.0)], 0.0).unwrap().1, 0);
        assert_eq!(pick_final(&[v(0.1, 0.0, 0.0), v(0.1, 0.0, 1.0)], 0.5).unwrap().1, 1);
        assert_eq!(v(0.5, 0.0, 0.0).per_metre(), 0.0);
    }

    #[test]
    fn a_resumed_log_keeps_the_best_score_and_an_old_format_is_kept_aside() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("validation.csv");
        let target = Target { coverage: 0.93, collision_rate: 0.0, per_metre: Some(1.5) };
        assert_eq!(resume_log(&path, &target).unwrap(), (None, None), "no earlier log");

        // The current format, its last row cut by a crash: the best score, the first row at the
        // target (0.95 / 61 m = 1.56 %/m), the file untouched.
        let text = format!(
            "{HEADER}\n10,30.0,0.9,0.8,0.0,60.0,0.88,1,500\n20,60.0,0.95,0.9,0.0,61.0,0.94,1,900\n30,90.0,0.7,0."
        );
        std::fs::write(&path, &text).unwrap();
        let (best, reached) = resume_log(&path, &target).unwrap();
        assert_eq!(best, Some(0.94));
        let reached = reached.expect("row 2 meets the target");
        assert_eq!((reached.updates, reached.train_seconds, reached.env_steps), (20, 60.0, 900));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        // Driving more than the explorer's per-metre allows: not at the target.
        let stricter = Target { per_metre: Some(1.6), ..target };
        assert_eq!(resume_log(&path, &stricter).unwrap().1, None);

        // An older 7-column log: kept as validation-1.csv (then -2), its score column still read.
        let old =
            "updates,elapsed_s,coverage_mean,coverage_worst,collision_rate,score,best\n10,30.0,0.9,0.8,0.0,0.9,1\n";
        for n in 1..=2 {
            std::fs::write(&path, old).unwrap();
            assert_eq!(resume_log(&path, &target).unwrap(), (Some(0.9), None));
            assert!(!path.exists());
            assert_eq!(std::fs::read_to_string(dir.path().join(format!("validation-{n}.csv"))).unwrap(), old);
        }
    }

    #[test]
    fn the_target_needs_coverage_no_collision_and_the_explorers_per_metre() {
        let target = Target { coverage: 0.95, collision_rate: 0.0, per_metre: Some(1.6) };
        assert!(target.met(0.96, 0.0, 59.0)); // 1.63 %/m
        assert!(!target.met(0.94, 0.0, 50.0), "coverage");
        assert!(!target.met(0.96, 0.02, 59.0), "a collision");
        assert!(!target.met(0.96, 0.0, 61.0), "1.57 %/m is below the explorer's");
        assert!(!target.met(0.96, 0.0, 0.0), "nothing driven is 0 %/m");
        assert!(Target { per_metre: None, ..target }.met(0.96, 0.0, 100.0));
    }
}
