//! Maps: the shipped ROS files equal the built-ins, files round-trip, procedural rooms are seeded
//! and connected, every kind of bad map file is rejected with its own message, and a map file of
//! another cell size is resampled onto the sim's grid (walls kept closed, free area kept).

use super::{builtin, temp_dir};
use sim::config::SimConfig;
use sim::grid::GroundTruth;
use sim::robot::CollisionGrid;
use sim::ros_map::{load_ros_map, parse_ros_map, save_ros_map, MapFileError};
use std::path::{Path, PathBuf};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn same_cells(a: &GroundTruth, b: &GroundTruth) -> bool {
    a.width() == b.width()
        && a.height() == b.height()
        && a.occupied_cells() == b.occupied_cells()
        && (a.resolution_m() - b.resolution_m()).abs() < 1e-12
        && (a.origin_m() - b.origin_m()).norm() < 1e-9
}

#[test]
fn the_shipped_map_files_are_the_built_in_maps() {
    for name in sim::maps::BUILTIN_MAPS {
        let file = repo_root().join("configs/maps").join(format!("{name}.yaml"));
        let loaded = load_ros_map(&file).unwrap_or_else(|e| panic!("{e}"));
        assert!(same_cells(&loaded, &builtin(name)), "{} differs from built-in `{name}`", file.display());
    }
    let simple = builtin("simple");
    // The room's interior is 20 x 15 m: 200 x 150 free cells inside 0.2 m walls.
    assert_eq!(simple.free_cell_count(), 200 * 150);
    assert!(builtin("obstacles").free_cell_count() < 200 * 150);
}

#[test]
fn a_saved_map_loads_back_identical() {
    let dir = temp_dir("roundtrip");
    let truth = sim::maps::procedural(&SimConfig::default().world.procedural, 0.1, 9).unwrap();
    let yaml = save_ros_map(&truth, &dir, "room").unwrap();
    assert!(same_cells(&load_ros_map(&yaml).unwrap(), &truth));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn an_ascii_pgm_with_comments_loads() {
    let yaml = "image: m.pgm\nresolution: 0.5\norigin: [1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";
    let pgm = b"P2\n# a comment\n3 2\n255\n0 254 254\n254 254 0\n";
    let truth = parse_ros_map(Path::new("m.yaml"), yaml, Path::new("m.pgm"), pgm).unwrap();
    assert_eq!((truth.width(), truth.height()), (3, 2));
    // Image row 0 is the top: pixel (0, 0) is cell (0, 1).
    assert!(truth.is_occupied(truth.index(0, 1)));
    assert!(truth.is_occupied(truth.index(2, 0)));
    assert!(!truth.is_occupied(truth.index(1, 0)));
    assert_eq!(truth.origin_m(), nalgebra::Vector2::new(1.0, 2.0));
}

/// Writes a map pair into its own folder and loads it.
fn load_pair(name: &str, yaml: &str, pgm: Option<&[u8]>) -> MapFileError {
    let dir = temp_dir(name);
    let yaml_file = dir.join("map.yaml");
    std::fs::write(&yaml_file, yaml).unwrap();
    if let Some(pgm) = pgm {
        std::fs::write(dir.join("map.pgm"), pgm).unwrap();
    }
    let error = load_ros_map(&yaml_file).expect_err("must be rejected");
    std::fs::remove_dir_all(dir).unwrap();
    error
}

const GOOD_YAML: &str =
    "image: map.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

fn pgm(width: usize, height: usize, pixel: u8, extra: isize) -> Vec<u8> {
    let mut bytes = format!("P5\n{width} {height}\n255\n").into_bytes();
    let n = (width * height) as isize + extra;
    bytes.extend(std::iter::repeat_n(pixel, n.max(0) as usize));
    bytes
}

#[test]
fn each_bad_map_file_is_rejected_with_its_own_message() {
    let free = pgm(4, 3, 254, 0);
    let cases: Vec<(&str, MapFileError, &str)> = vec![
        ("bad-yaml", load_pair("bad-yaml", "image: [unclosed\n", Some(&free)), "bad map YAML"),
        (
            "missing-field",
            load_pair(
                "missing-field",
                "resolution: 0.1\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
                Some(&free),
            ),
            "missing field `image`",
        ),
        (
            "bad-resolution",
            load_pair("bad-resolution", &GOOD_YAML.replace("resolution: 0.1", "resolution: -1"), Some(&free)),
            "field `resolution`",
        ),
        (
            "bad-thresholds",
            load_pair("bad-thresholds", &GOOD_YAML.replace("free_thresh: 0.196", "free_thresh: 0.9"), Some(&free)),
            "field `free_thresh`",
        ),
        ("missing-image", load_pair("missing-image", GOOD_YAML, None), "image `"),
        ("bad-magic", load_pair("bad-magic", GOOD_YAML, Some(b"P6\n4 3\n255\n............")), "bad PGM header: magic"),
        ("bad-size-token", load_pair("bad-size-token", GOOD_YAML, Some(b"P5\nfour 3\n255\n")), "bad PGM header: width"),
        ("short-data", load_pair("short-data", GOOD_YAML, Some(&pgm(4, 3, 254, -5))), "wrong size"),
        ("long-data", load_pair("long-data", GOOD_YAML, Some(&pgm(4, 3, 254, 7))), "wrong size"),
        ("no-free-cell", load_pair("no-free-cell", GOOD_YAML, Some(&pgm(4, 3, 0, 0))), "has no free cell"),
        ("raw-mode", load_pair("raw-mode", &format!("{GOOD_YAML}mode: raw\n"), Some(&free)), "field `mode`"),
    ];
    let mut kinds = std::collections::HashSet::new();
    for (name, error, needle) in &cases {
        let message = error.to_string();
        assert!(message.contains(needle), "{name}: `{message}` lacks `{needle}`");
        assert!(message.contains("map.yaml") || message.contains("map.pgm"), "{name}: `{message}` names no file");
        kinds.insert(message.split(": ").nth(1).unwrap_or_default().to_string());
    }
    // Distinct faults give distinct messages.
    let messages: std::collections::HashSet<String> = cases.iter().map(|c| c.1.to_string()).collect();
    assert_eq!(messages.len(), cases.len());
    // A file that does not exist at all.
    let error = load_ros_map(Path::new("/nonexistent/map.yaml")).unwrap_err();
    assert!(error.to_string().contains("cannot read map file"), "{error}");
}

#[test]
fn a_procedural_room_without_boxes_keeps_the_walls_and_drops_only_the_boxes() {
    // What validation's empty rooms are (`learner.validate_empty_share`): the same seed's room.
    let config = SimConfig::default().world.procedural;
    let empty = sim::config::ProceduralConfig { obstacle_density: 0.0, ..config.clone() };
    for seed in 0..8 {
        let boxed = sim::maps::procedural(&config, 0.1, seed).unwrap();
        let bare = sim::maps::procedural(&empty, 0.1, seed).unwrap();
        assert_eq!((bare.width(), bare.height()), (boxed.width(), boxed.height()), "seed {seed}: same floor");
        assert!(bare.free_cell_count() > boxed.free_cell_count(), "seed {seed}: the boxes are gone");
        let bare_occupied = (0..bare.cell_count()).filter(|&i| bare.is_occupied(i)).count();
        let kept = (0..bare.cell_count()).filter(|&i| bare.is_occupied(i) && boxed.is_occupied(i)).count();
        assert_eq!(kept, bare_occupied, "seed {seed}: every wall cell of the bare room is one of the boxed room's");
    }
}

#[test]
fn procedural_rooms_are_seeded_and_every_free_region_is_one() {
    let config = SimConfig::default();
    let p = &config.world.procedural;
    assert!(same_cells(&sim::maps::procedural(p, 0.1, 5).unwrap(), &sim::maps::procedural(p, 0.1, 5).unwrap()));
    let mut distinct = std::collections::HashSet::new();
    for seed in 0..24 {
        let truth = sim::maps::procedural(p, 0.1, seed).unwrap();
        distinct.insert(truth.occupied_cells().to_vec());
        // The robot's configuration space (cells whose centre admits the disk) is connected.
        let collision = CollisionGrid::new(&truth, config.robot.radius_m);
        let admits: Vec<bool> = (0..truth.cell_count())
            .map(|i| !collision.overlaps(&truth, &truth.cell_center(i % truth.width(), i / truth.width())))
            .collect();
        let total = admits.iter().filter(|&&a| a).count();
        let start = admits.iter().position(|&a| a).unwrap();
        let mut seen = vec![false; admits.len()];
        let mut stack = vec![start];
        seen[start] = true;
        let mut reached = 0;
        while let Some(i) = stack.pop() {
            reached += 1;
            let (x, y) = (i % truth.width(), i / truth.width());
            let mut push = |j: usize| {
                if admits[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                push(i - 1);
            }
            if x + 1 < truth.width() {
                push(i + 1);
            }
            if y > 0 {
                push(i - truth.width());
            }
            if y + 1 < truth.height() {
                push(i + truth.width());
            }
        }
        assert_eq!(reached, total, "seed {seed}: robot space split ({reached} of {total} cells reachable)");
        // Obstacles are there: more occupied cells than the walls alone.
        let walls_only = 2 * (truth.width() + truth.height()) * 2;
        assert!(truth.cell_count() - truth.free_cell_count() > walls_only, "seed {seed}: no obstacle");
    }
    assert_eq!(distinct.len(), 24, "every seed draws another room");
}

#[test]
fn an_unknown_map_name_is_rejected() {
    let error = sim::load_map_source(&SimConfig::default(), "nowhere", Path::new(".")).unwrap_err();
    assert!(error.to_string().contains("expected simple, obstacles, procedural"), "{error}");
}

/// A walled `width` x `height` room of `resolution_m` cells with a one-cell wall along column
/// `wall_column`, from bottom to top: two free halves nothing joins.
fn split_room(width: usize, height: usize, resolution_m: f64, wall_column: usize) -> GroundTruth {
    let occupied = (0..width * height)
        .map(|i| {
            let (x, y) = (i % width, i / width);
            x == 0 || y == 0 || x + 1 == width || y + 1 == height || x == wall_column
        })
        .collect();
    GroundTruth::new("split", width, height, resolution_m, [-0.3, 0.7], occupied).unwrap()
}

/// Whether the free cell nearest each of two world points lies in one free component.
fn joined(truth: &GroundTruth, a: [f64; 2], b: [f64; 2]) -> bool {
    let label = |p: [f64; 2]| {
        let (ix, iy) = truth.cell_of(&nalgebra::Point2::new(p[0], p[1])).expect("inside");
        assert!(!truth.is_occupied(truth.index(ix, iy)), "({}, {}) must be free", p[0], p[1]);
        truth.component(truth.index(ix, iy))
    };
    label(a) == label(b)
}

#[test]
fn a_one_cell_wall_stays_closed_when_a_finer_map_is_coarsened() {
    // 0.05 m and 0.03 m maps (as robot maps come) onto the sim's 0.1 m, with the thin wall at
    // every offset against the coarse cells.
    for (fine_m, width) in [(0.05, 120usize), (0.03, 200)] {
        for wall_column in 50..62 {
            let fine = split_room(width, 60, fine_m, wall_column);
            let wall_x = -0.3 + (wall_column as f64 + 0.5) * fine_m;
            let (left, right) = ([wall_x - 0.5, 1.5], [wall_x + 0.5, 1.5]);
            assert!(!joined(&fine, left, right));
            let coarse = fine.resampled(0.1).unwrap();
            assert_eq!(coarse.resolution_m(), 0.1);
            assert_eq!(coarse.origin_m(), fine.origin_m(), "the origin is kept");
            assert!(!joined(&coarse, left, right), "{fine_m} m, wall at column {wall_column}: the wall opened");
        }
    }
}

/// Free area (m^2) and the length (m) of the border between free and occupied cells.
fn free_area_and_border(truth: &GroundTruth) -> (f64, f64) {
    let r = truth.resolution_m();
    let mut edges = 0usize;
    for iy in 0..truth.height() as i64 {
        for ix in 0..truth.width() as i64 {
            if !truth.is_occupied_at(ix, iy) {
                edges += [(1, 0), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .filter(|(dx, dy)| truth.is_occupied_at(ix + dx, iy + dy))
                    .count();
            }
        }
    }
    (truth.free_cell_count() as f64 * r * r, edges as f64 * r)
}

#[test]
fn coarsening_keeps_the_free_area_within_a_cell_of_its_border() {
    let procedural = SimConfig::default().world.procedural;
    for (fine_m, seed) in [(0.05, 3u64), (0.05, 11), (0.03, 3), (0.03, 12)] {
        let fine = sim::maps::procedural(&procedural, fine_m, seed).unwrap();
        let coarse = fine.resampled(0.1).unwrap();
        let (fine_area, border_m) = free_area_and_border(&fine);
        let (coarse_area, _) = free_area_and_border(&coarse);
        // A coarse cell is free only over free fine cells: never more free area. It loses at most
        // the fine cells of the coarse cells that touch the border: a coarse cell's width along it.
        assert!(coarse_area <= fine_area + 1e-9, "{fine_m} m seed {seed}: {coarse_area} > {fine_area} m^2");
        let margin = border_m * 0.1;
        assert!(
            coarse_area >= fine_area - margin,
            "{fine_m} m seed {seed}: {coarse_area} m^2 left of {fine_area} (border {border_m} m)"
        );
        // And the room stays one room: its largest free region keeps nearly all its area.
        let region_m2 = |t: &GroundTruth| t.component_cells(t.largest_component()) as f64 * t.resolution_m().powi(2);
        assert!(region_m2(&coarse) >= 0.9 * region_m2(&fine), "{fine_m} m seed {seed}: the room split");
    }
}

#[test]
fn refining_copies_each_cell_onto_its_sub_cells() {
    let coarse = sim::maps::procedural(&SimConfig::default().world.procedural, 0.1, 5).unwrap();
    let fine = coarse.resampled(0.05).unwrap();
    assert_eq!((fine.width(), fine.height()), (2 * coarse.width(), 2 * coarse.height()));
    for iy in 0..fine.height() {
        for ix in 0..fine.width() {
            assert_eq!(fine.is_occupied(fine.index(ix, iy)), coarse.is_occupied(coarse.index(ix / 2, iy / 2)));
        }
    }
    // And back: the same map.
    assert!(same_cells(&fine.resampled(0.1).unwrap(), &coarse));
}

#[test]
fn a_map_file_of_another_cell_size_loads_onto_the_sims_grid() {
    let dir = temp_dir("resample");
    let procedural = SimConfig::default().world.procedural;
    let fine = sim::maps::procedural(&procedural, 0.05, 7).unwrap();
    let yaml = save_ros_map(&fine, &dir, "fine").unwrap();
    let config = SimConfig::default();
    let sim::env::MapSource::Fixed(world) = sim::load_map_source(&config, yaml.to_str().unwrap(), &dir).unwrap() else {
        panic!("a file is a fixed map")
    };
    assert_eq!(world.truth.resolution_m(), config.world.resolution_m);
    assert!(same_cells(&world.truth, &fine.resampled(0.1).unwrap()));
    // At the file's own cell size the file loads as it is.
    let mut at_file = SimConfig::default();
    at_file.world.resolution_m = 0.05;
    let sim::env::MapSource::Fixed(world) = sim::load_map_source(&at_file, "fine.yaml", &dir).unwrap() else {
        panic!("a file is a fixed map")
    };
    assert!(same_cells(&world.truth, &fine));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_map_file_at_the_sims_cell_size_loads_unchanged_bit_for_bit() {
    let dir = temp_dir("no-resample");
    let truth = sim::maps::procedural(&SimConfig::default().world.procedural, 0.1, 8).unwrap();
    let yaml = save_ros_map(&truth, &dir, "room").unwrap();
    let sim::env::MapSource::Fixed(world) = sim::load_map_source(&SimConfig::default(), "room.yaml", &dir).unwrap()
    else {
        panic!("a file is a fixed map")
    };
    let loaded = load_ros_map(&yaml).unwrap();
    assert_eq!(*world.truth, loaded, "the loader's grid, untouched");
    assert_eq!(world.truth.resolution_m().to_bits(), loaded.resolution_m().to_bits());
    // The shipped maps too.
    for name in sim::maps::BUILTIN_MAPS {
        let file = repo_root().join("configs/maps").join(format!("{name}.yaml"));
        let sim::env::MapSource::Fixed(world) =
            sim::load_map_source(&SimConfig::default(), file.to_str().unwrap(), Path::new(".")).unwrap()
        else {
            panic!("a file is a fixed map")
        };
        assert_eq!(*world.truth, load_ros_map(&file).unwrap());
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn resampling_into_nothing_is_refused_with_the_file_and_the_sizes() {
    let dir = temp_dir("resample-bad");
    let tiny =
        GroundTruth::new("tiny", 6, 6, 0.05, [0.0, 0.0], (0..36).map(|i| i % 6 == 0 || i < 6).collect()).unwrap();
    save_ros_map(&tiny, &dir, "tiny").unwrap();
    let mut config = SimConfig::default();
    config.world.resolution_m = 1.0;
    let error = sim::load_map_source(&config, "tiny.yaml", &dir).unwrap_err().to_string();
    assert!(error.contains("tiny.yaml"), "{error}");
    assert!(error.contains("resampling from 0.05 m to 1 m cells leaves no free cell"), "{error}");
    let error = tiny.resampled(1e9).unwrap_err().to_string();
    assert!(error.contains("gives an empty grid"), "{error}");
    let error = tiny.resampled(1e-6).unwrap_err().to_string();
    assert!(error.contains("more than 8192 per side"), "{error}");
    assert!(matches!(tiny.resampled(f64::NAN), Err(sim::grid::GridError::Resolution { .. })));
    std::fs::remove_dir_all(dir).unwrap();
}
