//! Maps: the shipped ROS files equal the built-ins, files round-trip, procedural rooms are seeded
//! and connected, and every kind of bad map file is rejected with its own message.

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
