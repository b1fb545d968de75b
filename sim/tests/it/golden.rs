//! Golden episodes: a hash of every observation, action and step outcome of fixed seeded
//! episodes, hard-coded from the code before the planner was made faster (issue 31, item 6), so
//! any change of the frontier features, of an explorer's choices or of an episode fails here.
//! The env runs configs/default.toml's sim sections as of that change (copied below, so a
//! retuned default.toml does not move the hashes); on a mismatch the message holds the whole
//! computed table, to paste here only where a change of behaviour is meant. Changed since: three
//! episodes that end at the step limit (procedural/9, obstacles/1, nearest/procedural/4), by
//! the rule that gives back an episode's dropped frontiers once only those are left.

use benchkit::wander;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::config::{FrontierGoal, SimConfig};
use sim::env::{Env, MapSource, Start, StepOutcome};
use sim::explore::{self, FeatureGuide};

/// configs/default.toml's sim sections (frontier features with the gain choice every 4 steps).
const DEFAULT_SIM: &str = r#"
[world]
map = "procedural"
resolution_m = 0.1
[world.procedural]
width_min_m = 12.0
width_max_m = 22.0
height_min_m = 10.0
height_max_m = 16.0
obstacle_density = 0.06
obstacle_side_min_m = 0.6
obstacle_side_max_m = 2.2
interior_walls_max = 1
door_width_m = 1.5
clearance_m = 0.8
[robot]
radius_m = 0.18
v_min_mps = 0.0
v_max_mps = 0.4
w_max_radps = 0.4
step_s = 1.0
substep_s = 0.05
safety_margin_m = 0.04
[laser]
beams = 50
max_range_m = 4.095
fov_deg = 240.0
range_noise_std_m = 0.0
[occupancy]
p_miss = 0.4
p_hit = 0.7
p_min = 0.001
p_max = 0.999
[reward]
k_linear = -0.8
q_angular = -0.2
d_range = 0.0
f_explored = 0.005
collision_penalty = -10.0
step_cost = 0.08
explored_bonus = 20.0
clearance_m = 0.35
clearance_penalty = 0.3
frontier_progress = 0.5
arc_penalty = 0.2
[episode]
max_steps = 300
explored_coverage = 0.99
bump_identical_poses = 3
start = "random"
[observation]
frontier = true
planning_cell_m = 0.2
lookahead_m = 1.0
distance_scale_m = 10.0
frontier_patience_steps = 3
frontier_stall_steps = 8
frontier_drop_radius_cells = 1
previous_action = true
frontier_goal = "gain"
frontier_gain_offset_m = 1.0
frontier_gain_every_steps = 4
frontier_close_still_steps = 8
"#;

fn default_sim() -> SimConfig {
    SimConfig::from_toml_str(DEFAULT_SIM, "golden", &[]).expect("the default's sim sections")
}

/// FNV-1a, 64 bits: stable across Rust releases (unlike `DefaultHasher`).
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn f32s(&mut self, v: &[f32]) {
        for x in v {
            self.bytes(&x.to_bits().to_le_bytes());
        }
    }
}

/// Everything an episode's step shows: the observation (ranges, frontier features, previous
/// command), the pose, the follower's command, the action and the outcome.
fn absorb(h: &mut Fnv, env: &Env, step: Option<([f32; 2], &StepOutcome)>) {
    h.f32s(env.observation());
    let p = env.pose();
    h.f64(p.translation.vector.x);
    h.f64(p.translation.vector.y);
    h.f64(p.rotation.angle());
    match env.follower_command() {
        Some([v, w]) => {
            h.f64(v);
            h.f64(w);
        }
        None => h.u64(u64::MAX),
    }
    if let Some((action, o)) = step {
        h.f32s(&action);
        h.f64(o.reward);
        h.u64(o.terminal as u64 | (o.truncated as u64) << 1 | (o.info.blocked as u64) << 2);
        h.f64(o.info.coverage);
        h.f64(o.info.explored);
        h.f64(o.info.shortest_range_m);
        h.f64(o.info.distance_m);
        h.u64(o.info.step_index as u64);
        h.u64(o.info.end.map_or(9, |e| e as u64));
    }
}

fn procedural(config: &SimConfig) -> Env {
    let source =
        MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
    Env::new(config, source).expect("builds")
}

/// One episode driven as the behaviour-cloning guide would where it is clear, else the bench's
/// wander, with seeded jitter on both: the features steer it, so a feature that moves changes
/// the whole rest of the episode. Returns the hash and the steps.
fn guided_episode(env: &mut Env, seed: u64) -> (u64, u32) {
    let guide = FeatureGuide::new(env.config()).expect("frontier features on");
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x676f_6c64);
    let mut h = Fnv::new();
    env.reset(seed, &Start::Random).expect("free pose");
    absorb(&mut h, env, None);
    let mut tick = 0u64;
    while env.episode().end.is_none() {
        let obs = env.observation();
        let base = match guide.action(obs) {
            Some(a) if guide.is_clear(obs) => a,
            _ => wander(obs, tick),
        };
        let action = [base[0] + rng.random_range(-0.05..0.05f32), base[1] + rng.random_range(-0.1..0.1f32)];
        let outcome = env.step(action).expect("valid action");
        absorb(&mut h, env, Some((action, &outcome)));
        tick += 1;
    }
    (h.0, env.episode().steps)
}

/// One classical explorer's episode.
fn explorer_episode(env: &mut Env, name: &str, seed: u64) -> (u64, u32) {
    let mut explorer = explore::by_name(name, env).expect("known explorer");
    let mut h = Fnv::new();
    let stats =
        explore::run_episode_with(env, seed, &Start::Random, explorer.as_mut(), |env, step| absorb(&mut h, env, step))
            .expect("runs");
    (h.0, stats.steps)
}

/// Compares `got` with `expected` row by row; on any difference, fails with the whole table.
fn check(table: &str, got: &[(String, u64, u32)], expected: &[(&str, u64, u32)]) {
    let same =
        got.len() == expected.len() && got.iter().zip(expected).all(|(g, e)| g.0 == e.0 && g.1 == e.1 && g.2 == e.2);
    if !same {
        let rows: String = got.iter().map(|(n, h, s)| format!("    (\"{n}\", 0x{h:016x}, {s}),\n")).collect();
        let differing: Vec<&str> = got
            .iter()
            .filter(|g| !expected.iter().any(|e| e.0 == g.0 && e.1 == g.1 && e.2 == g.2))
            .map(|g| g.0.as_str())
            .collect();
        panic!("{table}: episodes differ from the golden ones: {differing:?}\ncomputed:\n{rows}");
    }
}

#[test]
fn the_default_configs_episodes_are_the_golden_ones() {
    let config = default_sim();
    let mut got = Vec::new();
    let mut env = procedural(&config);
    for seed in 1..=32u64 {
        let (h, steps) = guided_episode(&mut env, seed);
        got.push((format!("procedural/{seed}"), h, steps));
    }
    // The bench's room, and the features' other settings: the gain choice every step, the
    // nearest frontier.
    let obstacles = sim::maps::builtin("obstacles", 0.1).unwrap().unwrap();
    let mut env = Env::with_map(&config, obstacles.clone());
    for seed in 1..=4u64 {
        let (h, steps) = guided_episode(&mut env, seed);
        got.push((format!("obstacles/{seed}"), h, steps));
    }
    let mut every = config.clone();
    every.observation.frontier_gain_every_steps = 1;
    let mut nearest = config.clone();
    nearest.observation.frontier_goal = FrontierGoal::Nearest;
    for (name, c) in [("gain-every-1", &every), ("nearest", &nearest)] {
        let mut env = procedural(c);
        for seed in 1..=4u64 {
            let (h, steps) = guided_episode(&mut env, seed);
            got.push((format!("{name}/procedural/{seed}"), h, steps));
        }
        let mut env = Env::with_map(c, obstacles.clone());
        let (h, steps) = guided_episode(&mut env, 5);
        got.push((format!("{name}/obstacles/5"), h, steps));
    }
    check("default config", &got, DEFAULT_EPISODES);
}

#[test]
fn the_explorers_episodes_are_the_golden_ones() {
    let config = default_sim();
    let mut got = Vec::new();
    for room in ["simple", "obstacles", "procedural"] {
        let mut env = match room {
            "procedural" => procedural(&config),
            _ => Env::with_map(&config, sim::maps::builtin(room, 0.1).unwrap().unwrap()),
        };
        for &name in explore::EXPLORERS {
            for seed in 1..=2u64 {
                let (h, steps) = explorer_episode(&mut env, name, seed);
                got.push((format!("{name}/{room}/{seed}"), h, steps));
            }
        }
    }
    check("explorers", &got, EXPLORER_EPISODES);
}

/// (episode, hash, steps) of [`the_default_configs_episodes_are_the_golden_ones`].
const DEFAULT_EPISODES: &[(&str, u64, u32)] = &[
    ("procedural/1", 0xb1a60ca22eda6061, 122),
    ("procedural/2", 0x6cfa23bcdeb6b48d, 168),
    ("procedural/3", 0x49e71859dcea01e7, 141),
    ("procedural/4", 0x2f9106afe2d9e9e4, 300),
    ("procedural/5", 0x824aa1a0874ac680, 136),
    ("procedural/6", 0x09a742f21e1a84cf, 183),
    ("procedural/7", 0x8a1c59e874bafafe, 203),
    ("procedural/8", 0x5e3cb580233801c6, 154),
    ("procedural/9", 0x8ee6c566747e7a34, 300),
    ("procedural/10", 0xe04244455aaa7159, 273),
    ("procedural/11", 0x4d3d18996950a57c, 247),
    ("procedural/12", 0xca82f06c753dbb30, 266),
    ("procedural/13", 0xd825009ab4b0236d, 160),
    ("procedural/14", 0xa77d05961abe7eb3, 158),
    ("procedural/15", 0xffc77c6fb6c684b6, 295),
    ("procedural/16", 0xea82e9ecc5481b36, 224),
    ("procedural/17", 0x1c111d69f5cda8f6, 161),
    ("procedural/18", 0xa99930bd8879dacd, 210),
    ("procedural/19", 0x9f19b5616cc8449f, 251),
    ("procedural/20", 0x9c99fba7c14ddc5a, 284),
    ("procedural/21", 0xf781790d4230f44d, 227),
    ("procedural/22", 0x06b6e7dbd5ab01a9, 127),
    ("procedural/23", 0x97eff361e0b5a162, 126),
    ("procedural/24", 0x2b016776399f5501, 252),
    ("procedural/25", 0xa2754b5089387307, 177),
    ("procedural/26", 0xf7119d078a56f7a0, 162),
    ("procedural/27", 0x5216de152d6fdf4a, 204),
    ("procedural/28", 0x141c37133730a168, 213),
    ("procedural/29", 0x03cff4e295ee8ca2, 195),
    ("procedural/30", 0xe9bb3cdf6ff477ed, 147),
    ("procedural/31", 0xe11be19891876af4, 163),
    ("procedural/32", 0xf8b059c3477657cb, 218),
    ("obstacles/1", 0x430a2f685a5cc6fc, 300),
    ("obstacles/2", 0xf3adc960adeaed19, 198),
    ("obstacles/3", 0xf689e1ecb5dcb3c7, 244),
    ("obstacles/4", 0xb34022a92dd12366, 300),
    ("gain-every-1/procedural/1", 0xb3591db423d2cfd3, 168),
    ("gain-every-1/procedural/2", 0xb5d3e7c4d3ddbc70, 178),
    ("gain-every-1/procedural/3", 0x0489e54d35b3af7a, 150),
    ("gain-every-1/procedural/4", 0x54854f08c3aaae3e, 300),
    ("gain-every-1/obstacles/5", 0x23b79e0624930929, 162),
    ("nearest/procedural/1", 0xa35c9866a020feb2, 147),
    ("nearest/procedural/2", 0xe2f107539c6a6e52, 300),
    ("nearest/procedural/3", 0x7f6bbe1b37855459, 169),
    ("nearest/procedural/4", 0xa8eaeaa4c1b0b8df, 300),
    ("nearest/obstacles/5", 0x4d713df5e8632e1b, 258),
];

/// (explorer/room/seed, hash, steps) of [`the_explorers_episodes_are_the_golden_ones`].
const EXPLORER_EPISODES: &[(&str, u64, u32)] = &[
    ("frontier-nearest/simple/1", 0x4bce1d7abc458b74, 181),
    ("frontier-nearest/simple/2", 0xeda112717ad8665a, 175),
    ("frontier-largest/simple/1", 0x1558b8289251df7f, 217),
    ("frontier-largest/simple/2", 0x1241170d047715a4, 183),
    ("frontier-gain/simple/1", 0x92a92bc557ee0b26, 153),
    ("frontier-gain/simple/2", 0xeaf2dcc66324c96a, 189),
    ("gwo/simple/1", 0x8da48f2c9ba18f19, 199),
    ("gwo/simple/2", 0x64550979e7bc1b9e, 283),
    ("random/simple/1", 0x4dcb48f320c378ec, 300),
    ("random/simple/2", 0x0ba3a72917f92216, 300),
    ("follower/simple/1", 0x0e75877b030e104d, 168),
    ("follower/simple/2", 0xd2c6a8f55368352d, 143),
    ("frontier-nearest/obstacles/1", 0xd8535a013603a4ef, 222),
    ("frontier-nearest/obstacles/2", 0x4e5e7bbf57f21b07, 226),
    ("frontier-largest/obstacles/1", 0xefad985762136beb, 300),
    ("frontier-largest/obstacles/2", 0xcf2f0322562651dd, 300),
    ("frontier-gain/obstacles/1", 0x6a1a7ef37a37c6c4, 229),
    ("frontier-gain/obstacles/2", 0x34845121386be585, 202),
    ("gwo/obstacles/1", 0x894c1f0366d52575, 186),
    ("gwo/obstacles/2", 0x3d7524abdd4946d2, 300),
    ("random/obstacles/1", 0x8c24ededa1ce790f, 300),
    ("random/obstacles/2", 0xb7ef65ad041dfef7, 300),
    ("follower/obstacles/1", 0x98f64cccd35d9505, 216),
    ("follower/obstacles/2", 0xd4085d029aacebb6, 160),
    ("frontier-nearest/procedural/1", 0xc940aac94a884a5b, 164),
    ("frontier-nearest/procedural/2", 0x17da5a2011ee099b, 214),
    ("frontier-largest/procedural/1", 0x5b8bc7f5dc4af711, 173),
    ("frontier-largest/procedural/2", 0x6ca417d05e896205, 300),
    ("frontier-gain/procedural/1", 0xbb6b99acf9f6f710, 179),
    ("frontier-gain/procedural/2", 0x8a8586766a50c274, 217),
    ("gwo/procedural/1", 0xf4ee69c3f315c227, 212),
    ("gwo/procedural/2", 0x911268cc7600a33d, 290),
    ("random/procedural/1", 0xb8f5df3a431cf4f9, 300),
    ("random/procedural/2", 0x301aff60825ff190, 300),
    ("follower/procedural/1", 0x5570ecda3b0c15d0, 137),
    ("follower/procedural/2", 0x5f04afd723be20bf, 228),
];
