//! The simulator's integration tests: one binary (see matklad, "Delete Cargo Integration Tests").

mod alloc_count;
mod config;
mod episode;
mod explore;
mod geometry;
mod golden;
mod maps;
mod modules;
mod occupancy;
mod render;

use proptest::test_runner::{Config, RngSeed};
use sim::config::SimConfig;
use sim::env::{Env, Start};
use sim::grid::GroundTruth;

/// Seeded, non-persisting proptest settings: the same cases on every run.
pub fn proptest_config(cases: u32, seed: u64) -> Config {
    Config { cases, rng_seed: RngSeed::Fixed(seed), failure_persistence: None, ..Config::default() }
}

/// A built-in map at the default resolution.
pub fn builtin(name: &str) -> GroundTruth {
    sim::maps::builtin(name, 0.1).expect("known name").expect("builds")
}

/// A small procedural room (fast to build), drawn from `seed`.
pub fn small_room(seed: u64) -> GroundTruth {
    let mut p = SimConfig::default().world.procedural;
    p.width_min_m = 6.0;
    p.width_max_m = 9.0;
    p.height_min_m = 5.0;
    p.height_max_m = 8.0;
    p.obstacle_density = 0.12;
    sim::maps::procedural(&p, 0.1, seed).expect("builds")
}

/// The exact overlap test, by brute force over every cell (independent of `CollisionGrid`).
pub fn brute_overlaps(truth: &GroundTruth, x: f64, y: f64, radius_m: f64) -> bool {
    let (low, high) = truth.bounds_m();
    if x - radius_m < low.x || y - radius_m < low.y || x + radius_m > high.x || y + radius_m > high.y {
        return true;
    }
    let res = truth.resolution_m();
    for iy in 0..truth.height() {
        for ix in 0..truth.width() {
            if !truth.is_occupied(truth.index(ix, iy)) {
                continue;
            }
            let x0 = low.x + ix as f64 * res;
            let y0 = low.y + iy as f64 * res;
            let nx = x.clamp(x0, x0 + res);
            let ny = y.clamp(y0, y0 + res);
            if (x - nx).powi(2) + (y - ny).powi(2) < radius_m * radius_m - 1e-12 {
                return true;
            }
        }
    }
    false
}

/// An env on `truth`, reset with `seed` at a random pose.
pub fn env_on(config: &SimConfig, truth: GroundTruth, seed: u64) -> Env {
    let mut env = Env::with_map(config, truth);
    env.reset(seed, &Start::Random).expect("free pose");
    env
}

/// A fresh, empty temporary folder for one test.
pub fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("sim-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}
