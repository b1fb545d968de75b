//! The planner's test oracle: its update and search as first written, which the optimised
//! ones (full and incremental update, full and early-stopping search, the cluster walk) must
//! equal on partly seen rooms.

use super::*;
use crate::config::SimConfig;
use crate::env::{Env, MapSource, Start};
use crate::occupancy::{CellClass, OccupancyMap};
use nalgebra::{Point2, Vector2};

/// The planner's update and search as first written (a bounds check and a `passable` test
/// per neighbour, a 3 x 3 scan per cell): the optimised ones must give the same grid,
/// distances, parents and frontier, so the features (and trained policies) do not change.
impl Planner {
    fn update_reference(&mut self, map: &OccupancyMap) {
        self.occupied.fill(false);
        self.unknown.fill(0);
        let f = self.factor;
        for fy in 0..self.fine_height {
            for fx in 0..self.fine_width {
                let c = (fy / f) * self.width + fx / f;
                match map.class(fy * self.fine_width + fx) {
                    CellClass::Unknown => self.unknown[c] += 1,
                    CellClass::Occupied => self.occupied[c] = true,
                    CellClass::Free => {}
                }
            }
        }
        let (w, h) = (self.width as i64, self.height as i64);
        for y in 0..h {
            for x in 0..w {
                let mut blocked = false;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        blocked |= nx < 0 || ny < 0 || nx >= w || ny >= h || self.occupied[(ny * w + nx) as usize];
                    }
                }
                let c = (y * w + x) as usize;
                self.traversable[c] = !blocked && !self.closed[c];
            }
        }
    }

    fn nearest_frontier_sticky_reference(&self, current: Option<usize>, margin_m: f64) -> Option<usize> {
        let mut nearest: Option<usize> = None;
        for c in 0..self.len() {
            if self.dist[c] != UNREACHED && nearest.is_none_or(|n| self.dist[c] < self.dist[n]) && self.is_frontier(c) {
                nearest = Some(c);
            }
        }
        self.keep_or_nearest(current, nearest?, margin_m)
    }

    fn passable_reference(&self, cell: usize) -> bool {
        if self.traversable[cell] {
            return true;
        }
        if self.occupied[cell] || self.closed[cell] {
            return false;
        }
        let (x, y) = ((cell % self.width) as i64, (cell / self.width) as i64);
        let (sx, sy) = ((self.start % self.width) as i64, (self.start / self.width) as i64);
        (x - sx).abs() <= ESCAPE_RADIUS && (y - sy).abs() <= ESCAPE_RADIUS
    }

    fn search_reference(&mut self, from: &Point2<f64>, nearest_frontier: bool) -> Option<usize> {
        self.dist.fill(UNREACHED);
        for b in &mut self.buckets {
            b.clear();
        }
        let start = self.cell_of(from)?;
        self.start = start;
        self.dist[start] = 0;
        self.parent[start] = start as u32;
        self.buckets[0].push(start as u32);
        let (w, h) = (self.width as i64, self.height as i64);
        let mut pending = 1usize;
        let mut d = 0u32;
        while pending > 0 {
            let slot = d as usize % BUCKETS;
            while let Some(c) = self.buckets[slot].pop() {
                pending -= 1;
                let c = c as usize;
                if self.dist[c] != d {
                    continue;
                }
                if nearest_frontier && self.is_frontier(c) {
                    return Some(c);
                }
                let (x, y) = ((c % self.width) as i64, (c / self.width) as i64);
                for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w || ny >= h {
                        continue;
                    }
                    let n = (ny * w + nx) as usize;
                    let diagonal = dx != 0 && dy != 0;
                    if !self.passable_reference(n)
                        || (diagonal
                            && !(self.passable_reference((y * w + nx) as usize)
                                && self.passable_reference((ny * w + x) as usize)))
                    {
                        continue;
                    }
                    let nd = d + if diagonal { DIAGONAL } else { ORTHOGONAL };
                    if nd < self.dist[n] {
                        self.dist[n] = nd;
                        self.parent[n] = c as u32;
                        self.buckets[nd as usize % BUCKETS].push(n as u32);
                        pending += 1;
                    }
                }
            }
            d += 1;
        }
        None
    }
}

#[test]
fn the_gain_choice_is_the_best_cluster_by_the_straightforward_scan() {
    // On partly seen rooms: the choice's value by the float scan from its goal's centre
    // (`visible_unknown`) is within 5 % of the best cluster's by that scan (the offset rays
    // can differ where a ray runs along a cell edge), and the two scans agree closely.
    let config = SimConfig::default();
    let source =
        MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
    let mut chosen = 0;
    for seed in 1..=12u64 {
        let mut env = Env::new(&config, source.clone()).unwrap();
        env.reset(seed, &Start::Random).unwrap();
        let mut planner = Planner::new(&env.world().truth, 0.2);
        for step in 0..100u64 {
            env.step([0.3, if (step / 12) % 2 == 0 { 0.3 } else { -0.25 }]).unwrap();
            if env.episode().end.is_some() {
                break;
            }
            if step % 3 != 0 {
                continue;
            }
            planner.update(env.occupancy());
            let at = Point2::from(env.pose().translation.vector);
            planner.search(&at, false);
            let value = |p: &Planner, goal: usize| {
                (p.visible_unknown(&p.center(goal), 4.0, 32) as f64 + 1.0) / (p.distance_m(goal).unwrap() + 1.0)
            };
            // The clusters' goals, straightforwardly: flood each cluster from its lowest
            // cell, keep its least (distance, index) cell.
            let mut label = vec![false; planner.len()];
            let mut goals = Vec::new();
            for seed in 0..planner.len() {
                if label[seed] || planner.dist[seed] == UNREACHED || !planner.is_frontier(seed) {
                    continue;
                }
                let (mut stack, mut goal) = (vec![seed], seed);
                label[seed] = true;
                while let Some(c) = stack.pop() {
                    if (planner.dist[c], c) < (planner.dist[goal], goal) {
                        goal = c;
                    }
                    let (x, y) = ((c % planner.width) as i64, (c / planner.width) as i64);
                    for (dx, dy) in (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy))) {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= planner.width as i64 || ny >= planner.height as i64 {
                            continue;
                        }
                        let m = (ny * planner.width as i64 + nx) as usize;
                        if !label[m] && planner.dist[m] != UNREACHED && planner.is_frontier(m) {
                            label[m] = true;
                            stack.push(m);
                        }
                    }
                }
                goals.push(goal);
            }
            // The walk that frontiers() and the gain choice share finds the same clusters.
            let mut walked: Vec<usize> = planner.frontiers().iter().map(|f| f.goal).collect();
            walked.sort_unstable();
            let mut sorted = goals.clone();
            sorted.sort_unstable();
            assert_eq!(walked, sorted, "seed {seed} step {step}");
            let best = goals.iter().map(|&g| value(&planner, g)).fold(f64::MIN, f64::max);
            let Some(goal) = planner.gain_frontier(4.0, 32, 1.0) else {
                assert!(goals.is_empty(), "seed {seed} step {step}");
                continue;
            };
            assert!(goals.contains(&goal), "seed {seed} step {step}: {goal} is no cluster's goal");
            assert!(
                value(&planner, goal) >= 0.95 * best,
                "seed {seed} step {step}: {} vs {best}",
                value(&planner, goal)
            );
            for &g in &goals {
                let (a, b) =
                    (planner.scan_unknown(g, &planner.scratch), planner.visible_unknown(&planner.center(g), 4.0, 32));
                assert!(a.abs_diff(b) as f64 <= 0.05 * b as f64 + 8.0, "seed {seed} step {step}: {a} vs {b}");
            }
            chosen += 1;
        }
    }
    assert!(chosen >= 30, "too few choices compared: {chosen}");
}

#[test]
fn update_and_search_equal_the_reference_on_partly_seen_rooms() {
    let config = SimConfig::default();
    let source =
        MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
    let (mut compared, mut sticky_checked) = (0, 0);
    for seed in 1..=6u64 {
        let mut env = Env::new(&config, source.clone()).unwrap();
        env.reset(seed, &Start::Random).unwrap();
        let truth = env.world().truth.clone();
        let (mut fast, mut reference) = (Planner::new(&truth, 0.2), Planner::new(&truth, 0.2));
        // Updated from each scan's cells only, from the first scan's full update on.
        let mut incremental = Planner::new(&truth, 0.2);
        incremental.update(env.occupancy());
        // The same from the cells whose class changed only (the features' update).
        let mut changed = incremental.clone();
        for step in 0..120u64 {
            // A wandering robot: the map fills in from one side.
            let w = if (step / 15) % 2 == 0 { 0.3 } else { -0.2 };
            env.step([0.3, w]).unwrap();
            if env.episode().end.is_some() {
                break;
            }
            incremental.update_cells(env.occupancy(), env.occupancy().last_scan_cells());
            changed.update_cells(env.occupancy(), env.occupancy().last_scan_changed());
            if step % 10 != 0 {
                continue;
            }
            if step == 60 {
                // Closed cells and a blacklist count in both.
                let at = Point2::from(env.pose().translation.vector);
                fast.search(&at, false);
                let mut path = Vec::new();
                if let Some(goal) = fast.nearest_frontier_sticky_reference(None, 0.0) {
                    fast.path_to(goal, &mut path);
                    fast.close_path_ahead(&path, 0.6);
                    reference.closed.copy_from_slice(&fast.closed);
                    // As close_path_ahead does: closed, and not traversable from now on.
                    for c in (0..fast.len()).filter(|&c| fast.closed[c]) {
                        for p in [&mut incremental, &mut changed] {
                            p.closed[c] = true;
                            p.traversable[c] = false;
                        }
                    }
                    fast.blacklist(goal, 1);
                    reference.blacklist(goal, 1);
                }
            }
            fast.update(env.occupancy());
            reference.update_reference(env.occupancy());
            assert_eq!(fast.occupied, reference.occupied, "seed {seed} step {step}");
            assert_eq!(fast.unknown, reference.unknown, "seed {seed} step {step}");
            assert_eq!(fast.traversable, reference.traversable, "seed {seed} step {step}");
            assert_eq!(incremental.occupied, reference.occupied, "seed {seed} step {step}");
            assert_eq!(incremental.unknown, reference.unknown, "seed {seed} step {step}");
            assert_eq!(incremental.traversable, reference.traversable, "seed {seed} step {step}");
            assert_eq!(changed.occupied, reference.occupied, "seed {seed} step {step}");
            assert_eq!(changed.unknown, reference.unknown, "seed {seed} step {step}");
            assert_eq!(changed.traversable, reference.traversable, "seed {seed} step {step}");
            // From the robot, from a cell beside a wall (the escape area), from the corner.
            let at = Point2::from(env.pose().translation.vector);
            for from in [at, at + Vector2::new(0.45, -0.3), Point2::new(0.05, 0.05)] {
                for nearest in [false, true] {
                    let a = fast.search(&from, nearest);
                    let b = reference.search_reference(&from, nearest);
                    assert_eq!(a, b, "seed {seed} step {step} from {from}");
                    assert_eq!(fast.dist, reference.dist, "seed {seed} step {step} from {from}");
                    let reached: Vec<usize> = (0..fast.len()).filter(|&c| fast.dist[c] != UNREACHED).collect();
                    for &c in &reached {
                        assert_eq!(fast.parent[c], reference.parent[c], "seed {seed} step {step} cell {c}");
                    }
                    compared += reached.len();
                    if !nearest {
                        let (a, b) = (
                            fast.nearest_frontier_sticky(None, 1.0),
                            reference.nearest_frontier_sticky_reference(None, 1.0),
                        );
                        assert_eq!(a, b, "seed {seed} step {step} from {from}");
                    }
                }
                // The features' search stops early: the same sticky choice, the same
                // distance to the kept goal and the same path, whichever goal is kept.
                reference.search_reference(&from, false);
                let frontiers = reference.frontiers();
                let mut keeps = vec![None, Some(reference.start)];
                keeps.extend(frontiers.iter().map(|f| Some(f.goal)));
                for keep in keeps {
                    for margin_m in [0.0, 1.0] {
                        fast.search_near(&from, keep, margin_m);
                        let a = fast.nearest_frontier_sticky(keep, margin_m);
                        let b = reference.nearest_frontier_sticky_reference(keep, margin_m);
                        assert_eq!(a, b, "seed {seed} step {step} keep {keep:?}");
                        if let Some(k) = keep {
                            assert_eq!(fast.distance_m(k), reference.distance_m(k), "seed {seed} step {step}");
                        }
                        if let Some(goal) = a {
                            let (mut pa, mut pb) = (Vec::new(), Vec::new());
                            fast.path_to(goal, &mut pa);
                            reference.path_to(goal, &mut pb);
                            assert_eq!(pa, pb, "seed {seed} step {step} goal {goal}");
                            assert_eq!(fast.distance_m(goal), reference.distance_m(goal));
                            sticky_checked += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(compared > 100_000, "too few reached cells compared: {compared}");
    assert!(sticky_checked > 200, "too few sticky choices compared: {sticky_checked}");
}

#[test]
fn the_bounded_gain_choice_equals_the_full_search_and_walk() {
    // On partly seen rooms, with closed cells, a blacklist and starts beside walls (the escape
    // area) or off the grid: the same choice and the same goal distance as a full search and
    // the cluster walk (also where clusters too far to win were left unreached); settled on
    // demand and finished, the same distances and parents as the full search.
    let config = SimConfig::default();
    let source =
        MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
    let (mut compared, mut early, mut left_out) = (0, 0, 0);
    for seed in 1..=8u64 {
        let mut env = Env::new(&config, source.clone()).unwrap();
        env.reset(seed, &Start::Random).unwrap();
        let truth = env.world().truth.clone();
        let (mut fast, mut full) = (Planner::new(&truth, 0.2), Planner::new(&truth, 0.2));
        for step in 0..150u64 {
            let w = if (step / 15) % 2 == 0 { 0.3 } else { -0.2 };
            env.step([0.3, w]).unwrap();
            if env.episode().end.is_some() {
                break;
            }
            if step % 5 != 0 {
                continue;
            }
            let at = Point2::from(env.pose().translation.vector);
            if step == 40 || step == 90 {
                full.update(env.occupancy());
                full.search(&at, false);
                if let Some(goal) = full.nearest_frontier_sticky(None, 0.0) {
                    let mut path = Vec::new();
                    full.path_to(goal, &mut path);
                    full.close_path_ahead(&path, 0.6);
                    fast.closed.copy_from_slice(&full.closed);
                    full.blacklist(goal, 1);
                    fast.blacklist(goal, 1);
                }
            }
            fast.update(env.occupancy());
            full.update(env.occupancy());
            for from in [at, at + Vector2::new(0.45, -0.3), Point2::new(0.05, 0.05), Point2::new(-1.0, 0.0)] {
                full.search(&from, false);
                let expected = full.gain_frontier(4.0, 32, 1.0);
                let reached: Vec<usize> = (0..full.len()).filter(|&c| full.dist[c] != UNREACHED).collect();
                // Also out of reach (the search need not wait for it), in the middle of the
                // unreached cells (an obstacle's inside, say).
                let unreached: Vec<usize> = (0..full.len()).filter(|&c| full.dist[c] == UNREACHED).collect();
                let alsos = [
                    None,
                    Some(full.start),
                    reached.last().copied(),
                    reached.get(reached.len() / 2).copied(),
                    unreached.get(unreached.len() / 2).copied(),
                ];
                for also in alsos {
                    let got = fast.gain_choice(&from, also, 4.0, 32, 1.0);
                    assert_eq!(got, expected, "seed {seed} step {step} from {from}");
                    // The first of each start's calls searches afresh (the others go on).
                    early += (also.is_none() && fast.open) as usize;
                    // Clusters left unreached: they could not have beaten the choice.
                    left_out += fast.gain.goals.iter().any(|g| g.0 == UNREACHED) as usize;
                    for c in got.into_iter().chain(also) {
                        assert!(fast.is_settled(c));
                        assert_eq!(fast.distance_m(c), full.distance_m(c), "seed {seed} step {step}");
                        let (mut a, mut b) = (Vec::new(), Vec::new());
                        fast.path_to(c, &mut a);
                        full.path_to(c, &mut b);
                        assert_eq!(a, b, "seed {seed} step {step} cell {c}");
                    }
                    // Settled one cell at a time, then finished: the full search's state.
                    for &c in reached.iter().step_by(97) {
                        fast.settle(c);
                        assert_eq!(fast.dist[c], full.dist[c]);
                        assert_eq!(fast.parent[c], full.parent[c]);
                    }
                    fast.finish_search();
                    assert_eq!(fast.dist, full.dist, "seed {seed} step {step} from {from}");
                    for &c in &reached {
                        assert_eq!(fast.parent[c], full.parent[c], "seed {seed} step {step} cell {c}");
                    }
                    compared += 1;
                }
                // search_to: the kept cell's distance and path, then the rest on demand.
                for &k in reached.iter().step_by(211) {
                    fast.search_to(&from, k);
                    assert_eq!(fast.distance_m(k), full.distance_m(k));
                    let (mut a, mut b) = (Vec::new(), Vec::new());
                    fast.path_to(k, &mut a);
                    full.path_to(k, &mut b);
                    assert_eq!(a, b);
                    fast.finish_search();
                    assert_eq!(fast.dist, full.dist);
                }
            }
        }
    }
    assert!(compared > 300, "too few choices compared: {compared}");
    eprintln!("{early} of {compared} stopped early");
    assert!(early > compared / 20, "the search rarely stopped early: {early} of {compared}");
    assert!(left_out > 10, "the bound rarely left a cluster out: {left_out} of {compared}");
    eprintln!("left out {left_out} of {compared}");
}

#[test]
fn going_on_from_the_last_search_equals_searching_afresh() {
    // The features' use: the grid updated from each scan's changed cells, a gain choice or a
    // kept goal's search every step, now and then a goal dropped. Where the robot stays in its
    // cell over an unchanged grid the search goes on from the last one: the same choice,
    // distances, paths and (finished) distances and parents as a planner that searches afresh.
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    let source =
        MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
    let (mut steps, mut resumed) = (0, 0);
    for seed in 1..=10u64 {
        let mut env = Env::new(&config, source.clone()).unwrap();
        env.reset(seed, &Start::Random).unwrap();
        let mut planner = Planner::new(&env.world().truth, 0.2);
        planner.update(env.occupancy());
        let mut goal = None;
        for step in 0..150u64 {
            // Runs of turns on the spot (the same cell, step after step) between drives.
            let action = if (step / 6) % 2 == 0 { [0.0, 0.4] } else { [0.3, -0.2] };
            env.step(action).unwrap();
            if env.episode().end.is_some() {
                break;
            }
            planner.update_cells(env.occupancy(), env.occupancy().last_scan_changed());
            let at = Point2::from(env.pose().translation.vector);
            if step % 25 == 24 {
                // A closed path (a changed grid: searched afresh) and a blacklisted goal (not a
                // grid change), as the features drop goals.
                if let Some(g) = goal {
                    let mut path = Vec::new();
                    planner.path_to(g, &mut path);
                    planner.close_path_ahead(&path, 0.6);
                    planner.blacklist(g, 1);
                    goal = None;
                }
            }
            resumed +=
                (planner.prefix && !planner.grid_changed && planner.cell_of(&at) == Some(planner.start)) as usize;
            let mut fresh = planner.clone();
            fresh.prefix = false;
            let keep = goal.filter(|&g| step % 3 != 0 && planner.is_frontier(g));
            let (a, b) = match keep {
                Some(k) => {
                    planner.search_to(&at, k);
                    fresh.search_to(&at, k);
                    (Some(k), Some(k))
                }
                None => (planner.gain_choice(&at, goal, 4.0, 32, 1.0), fresh.gain_choice(&at, goal, 4.0, 32, 1.0)),
            };
            assert_eq!(a, b, "seed {seed} step {step}");
            for c in a.into_iter().chain(goal) {
                assert_eq!(planner.distance_m(c), fresh.distance_m(c), "seed {seed} step {step}");
                let (mut pa, mut pb) = (Vec::new(), Vec::new());
                planner.path_to(c, &mut pa);
                fresh.path_to(c, &mut pb);
                assert_eq!(pa, pb, "seed {seed} step {step}");
            }
            if step % 10 == 0 {
                let mut finished = planner.clone();
                finished.finish_search();
                fresh.finish_search();
                assert_eq!(finished.dist, fresh.dist, "seed {seed} step {step}");
                let reached = (0..fresh.len()).filter(|&c| fresh.dist[c] != UNREACHED);
                assert!(reached.into_iter().all(|c| finished.parent[c] == fresh.parent[c]), "seed {seed} step {step}");
            }
            goal = a;
            steps += 1;
        }
    }
    assert!(steps > 300 && resumed > steps / 5, "{resumed} of {steps} steps went on from the last search");
}

#[test]
fn frontiers_dropped_this_episode_are_given_back_once_none_is_left() {
    let config = SimConfig::default();
    let source =
        MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
    let mut env = Env::new(&config, source).unwrap();
    env.reset(3, &Start::Random).unwrap();
    let at = Point2::from(env.pose().translation.vector);
    let mut planner = Planner::new(&env.world().truth, 0.2);
    planner.update(env.occupancy());
    assert!(!planner.give_back_dropped(env.occupancy()), "nothing dropped: nothing to give back");
    // Drop the nearest frontier until none is left (each drop blacklists at least its cell).
    let mut dropped = 0;
    while let Some(goal) = {
        planner.search(&at, false);
        planner.nearest_frontier_sticky(None, 0.0)
    } {
        planner.blacklist(goal, 1);
        dropped += 1;
        assert!(dropped <= planner.len(), "a drop per cell at most");
    }
    assert!(dropped > 1, "the first scan leaves several frontiers: {dropped}");
    assert!(planner.give_back_dropped(env.occupancy()), "dropped cells are given back");
    planner.search(&at, false);
    assert!(planner.nearest_frontier_sticky(None, 0.0).is_some(), "a frontier to choose again");
    assert!(!planner.give_back_dropped(env.occupancy()), "given back once, until the next drop");
}
