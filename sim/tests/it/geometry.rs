//! Geometry properties: the robot never ends a step overlapping an occupied cell, beams never
//! exceed max range nor pass through an occupied cell, indices stay in bounds, and the fast
//! column walk visits exactly what the cell-by-cell reference does.

use super::{brute_overlaps, builtin, proptest_config, small_room};
use nalgebra::Point2;
use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use sim::config::SimConfig;
use sim::env::{Env, Start};
use sim::grid::GroundTruth;
use sim::laser::{cast, traverse, traverse_cells, RayEnd};

fn map_for(choice: u8, seed: u64) -> GroundTruth {
    match choice % 3 {
        0 => builtin("obstacles"),
        1 => builtin("simple"),
        _ => small_room(seed),
    }
}

#[test]
fn robot_never_ends_a_step_overlapping_an_occupied_cell() {
    let actions = prop::collection::vec((-0.2f32..0.8, -1.0f32..1.0), 1..80);
    let mut runner = TestRunner::new(proptest_config(48, 11));
    runner
        .run(&(any::<u8>(), any::<u64>(), actions), |(map_choice, seed, actions)| {
            let config = SimConfig::default();
            let truth = map_for(map_choice, seed);
            let radius_m = config.robot.radius_m;
            let mut env = Env::with_map(&config, truth.clone());
            env.reset(seed, &Start::Random).unwrap();
            let p = env.pose().translation.vector;
            prop_assert!(!brute_overlaps(&truth, p.x, p.y, radius_m), "start overlaps at {p:?}");
            for (v, w) in actions {
                let outcome = env.step([v, w]).unwrap();
                let p = env.pose().translation.vector;
                prop_assert!(!brute_overlaps(&truth, p.x, p.y, radius_m), "overlap after a step at {p:?}");
                prop_assert!(outcome.info.distance_m <= config.robot.v_max_mps * config.robot.step_s + 1e-9);
                if outcome.terminal || outcome.truncated {
                    break;
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn a_beam_never_exceeds_max_range_nor_passes_through_an_occupied_cell() {
    let mut runner = TestRunner::new(proptest_config(256, 12));
    runner
        .run(&(any::<u8>(), any::<u64>(), -3.2f64..3.2, 0.5f64..9.0), |(map_choice, seed, angle, max_range_m)| {
            let config = SimConfig::default();
            let truth = map_for(map_choice, seed);
            let mut env = Env::with_map(&config, truth.clone());
            env.reset(seed, &Start::Random).unwrap();
            let origin = Point2::from(env.pose().translation.vector);
            let direction = [angle.cos(), angle.sin()];
            let mut passed = Vec::new();
            let reading = cast(&truth, &origin, direction, max_range_m, |cell| passed.push(cell));
            let range = reading.range_m.unwrap_or(max_range_m);
            prop_assert!(range <= max_range_m + 1e-12, "range {range} > max {max_range_m}");
            // Sample the beam finely up to (just short of) its range: never inside an occupied cell.
            let samples = (range / 0.004).ceil() as usize;
            for k in 0..samples {
                let t = range * k as f64 / samples as f64;
                let point = origin + nalgebra::Vector2::new(direction[0], direction[1]) * (t - 1e-9).max(0.0);
                let (ix, iy) = truth.cell_of(&point).expect("inside the grid");
                prop_assert!(
                    !truth.is_occupied(truth.index(ix, iy)),
                    "beam passes occupied cell ({ix}, {iy}) at t = {t}"
                );
            }
            // Every cell reported passed is free; the hit cell is occupied and holds the end point.
            prop_assert!(passed.iter().all(|&c| !truth.is_occupied(c)));
            if let Some(hit) = reading.hit_cell {
                prop_assert!(truth.is_occupied(hit));
                let end = origin + nalgebra::Vector2::new(direction[0], direction[1]) * (range + 1e-7);
                let (ix, iy) = truth.cell_of(&end).expect("inside");
                prop_assert_eq!(truth.index(ix, iy), hit);
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn the_column_walk_visits_what_the_cell_by_cell_traversal_visits() {
    let truth = builtin("simple");
    let (low, high) = truth.bounds_m();
    let mut runner = TestRunner::new(proptest_config(2000, 13));
    runner
        .run(
            &(low.x + 0.01..high.x - 0.01, low.y + 0.01..high.y - 0.01, -3.2f64..3.2, 0.0f64..30.0),
            |(x, y, angle, length)| {
                let origin = Point2::new(x, y);
                let direction = [angle.cos(), angle.sin()];
                let (mut fast, mut reference) = (Vec::new(), Vec::new());
                let fast_end = traverse(&truth, &origin, direction, length, |c| {
                    fast.push(c);
                    false
                });
                let reference_end = traverse_cells(&truth, &origin, direction, length, |c| {
                    reference.push(c);
                    false
                });
                prop_assert_eq!(&fast, &reference);
                let same_kind = matches!(
                    (fast_end, reference_end),
                    (RayEnd::Reached, RayEnd::Reached) | (RayEnd::LeftGrid(_), RayEnd::LeftGrid(_))
                );
                prop_assert!(same_kind, "{fast_end:?} vs {reference_end:?}");
                // Stopping at an occupied cell gives the same entry distance.
                let stop = |c: usize| truth.is_occupied(c);
                let a = traverse(&truth, &origin, direction, length, stop);
                let b = traverse_cells(&truth, &origin, direction, length, stop);
                match (a, b) {
                    (RayEnd::Stopped(ta), RayEnd::Stopped(tb)) => {
                        prop_assert!((ta - tb).abs() < 1e-9, "{ta} vs {tb}")
                    }
                    (a, b) => {
                        prop_assert_eq!(std::mem::discriminant(&a), std::mem::discriminant(&b))
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn map_indices_stay_in_bounds_even_for_rays_leaving_the_grid() {
    // An open grid without walls: long rays leave it.
    let truth = GroundTruth::new("open", 37, 23, 0.1, [-1.0, 2.0], vec![false; 37 * 23]).unwrap();
    let (low, high) = truth.bounds_m();
    let mut runner = TestRunner::new(proptest_config(1000, 14));
    runner
        .run(&(0.0f64..1.0, 0.0f64..1.0, -3.2f64..3.2, 0.0f64..20.0), |(fx, fy, angle, length)| {
            let origin = Point2::new(low.x + fx * (high.x - low.x) * 0.999, low.y + fy * (high.y - low.y) * 0.999);
            prop_assert!(truth.cell_of(&origin).is_some());
            let mut max_index = 0;
            let end = traverse(&truth, &origin, [angle.cos(), angle.sin()], length, |c| {
                max_index = max_index.max(c);
                false
            });
            prop_assert!(max_index < truth.cell_count());
            if let RayEnd::LeftGrid(t) = end {
                prop_assert!(t <= length + 1e-9);
            }
            Ok(())
        })
        .unwrap();
    // Points outside the grid have no cell.
    assert!(truth.cell_of(&Point2::new(low.x - 0.01, low.y + 0.5)).is_none());
    assert!(truth.cell_of(&Point2::new(high.x, low.y + 0.5)).is_none());
    assert!(truth.cell_of(&Point2::new(low.x + 0.5, high.y + 1e-9)).is_none());
}
