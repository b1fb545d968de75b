//! Config: defaults are the paper's, shipped files parse, and bad fields are rejected with the
//! file, the field and the allowed range.

use sim::config::SimConfig;
use std::path::Path;

const OTHERS: &[&str] = &["agent", "noise", "run", "actor", "replay", "learner"];

#[test]
fn the_defaults_are_the_papers_values() {
    let c = SimConfig::default();
    assert_eq!((c.robot.v_min_mps, c.robot.v_max_mps, c.robot.w_max_radps, c.robot.radius_m), (0.0, 0.4, 0.4, 0.18));
    assert_eq!(c.robot.substep_s, 0.05);
    assert_eq!((c.laser.beams, c.laser.max_range_m, c.laser.fov_deg), (50, 4.095, 240.0));
    assert_eq!((c.occupancy.p_miss, c.occupancy.p_hit, c.occupancy.p_min, c.occupancy.p_max), (0.4, 0.7, 0.001, 0.999));
    let r = &c.reward;
    assert_eq!((r.k_linear, r.q_angular, r.d_range, r.f_explored), (0.75, -1.25, 0.07, 0.0013));
    assert_eq!(c.episode.explored_coverage, 0.99);
    assert_eq!(c.episode.bump_identical_poses, 3);
    let paper = SimConfig::paper();
    assert_eq!((paper.robot.step_s, paper.episode.max_steps), (0.1, 150));
    c.validate("defaults").unwrap();
}

#[test]
fn the_shipped_configs_parse() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let default = shipped(&root.join("configs/default.toml"));
    // The default run departs from the paper only where its comments say "beyond the paper".
    let mut expected = SimConfig::default();
    expected.world.map = "procedural".into();
    expected.robot.safety_margin_m = 0.04;
    expected.robot.recovery_after_held_steps = 4;
    expected.reward = sim::config::RewardConfig {
        k_linear: -0.8,
        q_angular: -0.2,
        d_range: 0.0,
        f_explored: 0.005,
        step_cost: 0.08,
        explored_bonus: 20.0,
        clearance_m: 0.35,
        clearance_penalty: 0.3,
        frontier_progress: 0.5,
        arc_penalty: 0.2,
        ..expected.reward
    };
    expected.observation.frontier = true;
    expected.observation.frontier_stall_steps = 8;
    expected.observation.previous_action = true;
    expected.observation.frontier_goal = sim::config::FrontierGoal::Gain;
    expected.observation.frontier_gain_every_steps = 4;
    expected.observation.frontier_close_still_steps = 8;
    assert_eq!(default, expected);
    let paper = shipped(&root.join("configs/paper.toml"));
    assert_eq!(paper, SimConfig::paper());
}

/// A shipped config, parsed strictly.
fn shipped(path: &Path) -> SimConfig {
    SimConfig::from_file(path, OTHERS).unwrap()
}

#[test]
fn a_removed_option_is_named_as_removed() {
    for field in sim::config::REMOVED_FIELDS {
        let (section, key) = field.split_once('.').unwrap();
        let got = error_of(&format!("[{section}]\n{key} = 0\n"));
        let want = format!("run.toml: {field}: this option was removed; delete it from the config");
        assert_eq!(got, want);
    }
    // Among fields that are still options too.
    let got = error_of("[robot]\nradius_m = 0.2\nturn_slows = 0.5\n");
    assert_eq!(got, "run.toml: robot.turn_slows: this option was removed; delete it from the config");
    // A kept field of the same name in another section is not caught.
    SimConfig::from_toml_str("[agent]\nturn_slows = 1\n", "run.toml", OTHERS).unwrap();
}

fn error_of(text: &str) -> String {
    SimConfig::from_toml_str(text, "run.toml", OTHERS).unwrap_err().to_string()
}

#[test]
fn bad_configs_name_the_file_the_field_and_the_range() {
    let cases = [
        ("[robot]\nradius_mm = 0.2\n", "run.toml: robot: unknown field `radius_mm`"),
        ("[robots]\nradius_m = 0.2\n", "run.toml: robots: unknown section"),
        ("[robot]\nradius_m = 5.0\n", "run.toml: robot.radius_m: must be in (0, 2], got 5"),
        ("[laser]\nbeams = 0\n", "run.toml: laser.beams: must be in [1, 1024], got 0"),
        ("[occupancy]\np_hit = 0.3\n", "run.toml: occupancy.p_hit: must be in [0.5, 1], got 0.3"),
        ("[episode]\nexplored_coverage = 1.5\n", "run.toml: episode.explored_coverage: must be in (0, 1], got 1.5"),
        ("[episode]\nstart = \"corner\"\n", "run.toml: episode.start: must be \"random\" or [x_m, y_m, theta_rad]"),
        ("[robot]\nv_min_mps = 0.5\n", "run.toml: robot.v_min_mps: must be at most robot.v_max_mps"),
        ("[robot]\nsubstep_s = 0.5\n", "run.toml: robot.substep_s: must keep one sub-step's move below a cell"),
        ("[robot]\nradius_m = \"big\"\n", "run.toml: robot: invalid type"),
        ("[robot\n", "run.toml: (syntax)"),
    ];
    for (text, want) in cases {
        let got = error_of(text);
        assert!(got.starts_with(want), "for {text:?}: got `{got}`, want `{want}`");
    }
}

#[test]
fn other_processes_sections_are_skipped_and_a_fixed_start_parses() {
    let c = SimConfig::from_toml_str("[agent]\nanything = 1\n[episode]\nstart = [6.0, 4.0, 0.0]\n", "x.toml", OTHERS)
        .unwrap();
    assert_eq!(c.episode.start, sim::config::StartConfig::Pose([6.0, 4.0, 0.0]));
}
