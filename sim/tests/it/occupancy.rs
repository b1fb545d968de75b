//! The map update: insertRay semantics on hand-computed cases, E against the brute-force change
//! of total map mass, and coverage that never falls.

use super::{builtin, env_on, proptest_config, small_room};
use nalgebra::Point2;
use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use sim::config::{OccupancyConfig, SimConfig};
use sim::grid::GroundTruth;
use sim::occupancy::OccupancyMap;

/// A 10 x 3 grid of 1 m cells with one occupied cell at (6, 1).
fn corridor() -> GroundTruth {
    let mut occupied = vec![false; 30];
    occupied[10 + 6] = true;
    GroundTruth::new("corridor", 10, 3, 1.0, [0.0, 0.0], occupied).unwrap()
}

/// Probability after `n` updates of log-odds `l` from 0.5, clamped as configured.
fn expected(p: f64, n: i32, config: &OccupancyConfig) -> f64 {
    let l = n as f64 * (p / (1.0 - p)).ln();
    let lo = (config.p_min / (1.0 - config.p_min)).ln();
    let hi = (config.p_max / (1.0 - config.p_max)).ln();
    1.0 / (1.0 + (-l.clamp(lo, hi)).exp())
}

fn check(map: &OccupancyMap, truth: &GroundTruth, cell: (usize, usize), want: f64) {
    let got = map.probability(truth.index(cell.0, cell.1));
    assert!((got - want).abs() < 2e-3, "cell {cell:?}: probability {got}, expected {want}");
}

#[test]
fn a_hit_marks_the_end_cell_and_misses_the_cells_before_it() {
    let truth = corridor();
    let config = OccupancyConfig::default();
    let mut map = OccupancyMap::new(&truth, &config);
    let reading = map.insert_beam(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 8.0);
    assert_eq!(reading.range_m, Some(5.5), "enters cell x = 6 at x = 6.0");
    assert_eq!(reading.hit_cell, Some(truth.index(6, 1)));
    let update = map.apply_scan();
    for x in 0..6 {
        check(&map, &truth, (x, 1), 0.4);
    }
    check(&map, &truth, (6, 1), 0.7);
    for x in 7..10 {
        check(&map, &truth, (x, 1), 0.5);
    }
    check(&map, &truth, (3, 0), 0.5);
    assert_eq!(update.cells_updated, 7);
    assert_eq!(update.cells_first_seen, 7);
    // E = 6 x (0.5 - 0.4) + (0.5 - 0.7).
    assert!((update.explored - (6.0 * 0.1 - 0.2)).abs() < 6e-3, "E = {}", update.explored);
}

#[test]
fn a_no_return_beam_clears_cells_up_to_max_range_and_marks_no_hit() {
    let truth = corridor();
    let config = OccupancyConfig::default();
    let mut map = OccupancyMap::new(&truth, &config);
    // From x = 0.5 with max range 3: the end point x = 3.5 lies in cell 3.
    let reading = map.insert_beam(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 3.0);
    assert_eq!(reading.range_m, None);
    assert_eq!(reading.hit_cell, None);
    map.apply_scan();
    for x in 0..=3 {
        check(&map, &truth, (x, 1), 0.4);
    }
    for x in 4..10 {
        check(&map, &truth, (x, 1), 0.5);
    }
}

#[test]
fn repeated_scans_clamp_at_the_configured_bounds() {
    let truth = corridor();
    let config = OccupancyConfig::default();
    let mut map = OccupancyMap::new(&truth, &config);
    for n in 1..=40 {
        map.insert_beam(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 8.0);
        map.apply_scan();
        check(&map, &truth, (2, 1), expected(0.4, n, &config));
        check(&map, &truth, (6, 1), expected(0.7, n, &config));
    }
    check(&map, &truth, (2, 1), config.p_min);
    check(&map, &truth, (6, 1), config.p_max);
}

#[test]
fn two_identical_beams_update_each_cell_once() {
    let truth = corridor();
    let config = OccupancyConfig::default();
    let mut map = OccupancyMap::new(&truth, &config);
    map.insert_beam(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 8.0);
    map.insert_beam(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 8.0);
    let update = map.apply_scan();
    assert_eq!(update.cells_updated, 7);
    check(&map, &truth, (2, 1), 0.4);
    check(&map, &truth, (6, 1), 0.7);
}

#[test]
fn within_one_scan_a_cell_is_updated_once_and_a_hit_wins_over_a_miss() {
    let truth = corridor();
    let config = OccupancyConfig::default();
    let mut map = OccupancyMap::new(&truth, &config);
    // Two identical rays ending in cell (6, 1): each cell still gets one update.
    map.insert_ray(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 5.7, true);
    map.insert_ray(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 5.7, true);
    // A ray ending (hit) in cell (4, 1), which the rays above passed (miss) in the same scan.
    map.insert_ray(&truth, &Point2::new(0.5, 1.5), [1.0, 0.0], 4.2, true);
    let update = map.apply_scan();
    check(&map, &truth, (2, 1), 0.4);
    check(&map, &truth, (4, 1), 0.7);
    check(&map, &truth, (6, 1), 0.7);
    assert_eq!(update.cells_updated, 7);
}

#[test]
fn the_explored_segment_equals_the_brute_force_fall_of_map_mass() {
    let mut runner = TestRunner::new(proptest_config(12, 21));
    let actions = prop::collection::vec((0.0f32..0.4, -0.4f32..0.4), 40..120);
    runner
        .run(&(any::<u64>(), any::<bool>(), actions), |(seed, noisy, actions)| {
            let mut config = SimConfig::default();
            if noisy {
                config.laser.range_noise_std_m = 0.03;
            }
            let truth = if seed % 2 == 0 { builtin("obstacles") } else { small_room(seed) };
            let mut env = env_on(&config, truth, seed);
            let mut mass = env.occupancy().mass_brute_force();
            prop_assert!((env.occupancy().mass() - mass).abs() < 1e-6);
            for (v, w) in actions {
                let outcome = env.step([v, w]).unwrap();
                let after = env.occupancy().mass_brute_force();
                let e = outcome.info.explored;
                prop_assert!((e - (mass - after)).abs() < 1e-6, "E = {e}, brute force {}", mass - after);
                prop_assert!((env.occupancy().mass() - after).abs() < 1e-6);
                mass = after;
                if outcome.terminal || outcome.truncated {
                    break;
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn coverage_never_decreases_within_an_episode() {
    let mut runner = TestRunner::new(proptest_config(16, 22));
    let actions = prop::collection::vec((-0.1f32..0.5, -0.5f32..0.5), 50..200);
    runner
        .run(&(any::<u64>(), actions), |(seed, actions)| {
            let config = SimConfig::default();
            let mut env = env_on(&config, small_room(seed), seed);
            let mut coverage = env.coverage();
            prop_assert!(coverage > 0.0);
            for (v, w) in actions {
                let outcome = env.step([v, w]).unwrap();
                prop_assert!(outcome.info.coverage >= coverage, "{} < {coverage}", outcome.info.coverage);
                prop_assert!(outcome.info.coverage <= 1.0);
                coverage = outcome.info.coverage;
                if outcome.terminal || outcome.truncated {
                    break;
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn the_last_scans_changed_cells_are_those_whose_class_it_changed() {
    // By brute force over every cell: the cells whose class (unknown, free, occupied) differs
    // from the scan before are exactly the ones listed (scans applied by an env with the
    // frontier features, which track them), each once, all among the scan's cells.
    let mut runner = TestRunner::new(proptest_config(8, 23));
    let actions = prop::collection::vec((0.0f32..0.4, -0.4f32..0.4), 30..90);
    runner
        .run(&(any::<u64>(), any::<bool>(), actions), |(seed, noisy, actions)| {
            let mut config = SimConfig::default();
            if noisy {
                config.laser.range_noise_std_m = 0.05;
            }
            let truth = if seed % 2 == 0 { builtin("obstacles") } else { small_room(seed) };
            config.observation.frontier = true;
            let mut env = env_on(&config, truth, seed);
            let classes =
                |map: &OccupancyMap| (0..map.width() * map.height()).map(|i| map.class(i)).collect::<Vec<_>>();
            let mut before = classes(env.occupancy());
            for (v, w) in actions {
                let outcome = env.step([v, w]).unwrap();
                let map = env.occupancy();
                let after = classes(map);
                let mut changed: Vec<u32> =
                    (0..after.len()).filter(|&i| after[i] != before[i]).map(|i| i as u32).collect();
                let mut got = map.last_scan_changed().to_vec();
                got.sort_unstable();
                changed.sort_unstable();
                let mut all = map.last_scan_cells().to_vec();
                all.sort_unstable();
                all.dedup();
                prop_assert_eq!(all.len(), map.last_scan_cells().len());
                prop_assert!(got.iter().all(|c| all.binary_search(c).is_ok()));
                prop_assert_eq!(got, changed);
                before = after;
                if outcome.terminal || outcome.truncated {
                    break;
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn without_tracking_every_scanned_cell_counts_as_changed() {
    // An env without the frontier features does not sort the changed cells out: all the
    // scan's cells stand for them (a superset, still right for Planner::update_cells).
    let config = SimConfig::default();
    let mut env = env_on(&config, builtin("obstacles"), 4);
    for _ in 0..5 {
        env.step([0.3, 0.2]).unwrap();
        let map = env.occupancy();
        assert!(!map.last_scan_cells().is_empty());
        assert_eq!(map.last_scan_changed(), map.last_scan_cells());
    }
}
