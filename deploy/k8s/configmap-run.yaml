# The run file every process of deploy/k8s reads, mounted at /etc/explore/run.toml.
# configs/default.toml with the Kubernetes addresses: the [run] addresses, replay's and the
# learner's listen_address and every metrics_address (ports 9400 replay, 9401 learner, 9402.. actors;
# the containers' ports in host.yaml and learner.yaml must match them). Every other field is the
# default's. A change takes effect when the pods restart:
#   kubectl -n explore rollout restart statefulset explore-learner explore-host
apiVersion: v1
kind: ConfigMap
metadata:
  name: explore-run
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: config
data:
  run.toml: |
    # The default run: the paper's robot, laser and map update (docs/paper.md) trained on procedural
    # rooms, with frontier features and an exploration-first reward. "Beyond the paper" marks each
    # departure; configs/paper.toml keeps the paper's settings. Fields and units: README.md,
    # "Configuration"; what was measured for each value: docs/experiments.md.

    [world]
    # simple | obstacles | procedural | path/to/map.yaml (ROS map_server), cell size (m). Beyond the
    # paper: a new seeded room every training episode, so the policy generalises to unseen rooms.
    map = "procedural"
    resolution_m = 0.1

    [world.procedural]
    # Room width and height ranges (m), share of the floor under boxes, box sides (m), most interior
    # walls (each with a door), door width (m), gap kept between obstacles and walls (m).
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
    # Radius (m), v range (m/s), |w| limit (rad/s), as the paper (TurtleBot2).
    radius_m = 0.18
    v_min_mps = 0.0
    v_max_mps = 0.4
    w_max_radps = 0.4
    # Control period and physics sub-step (s). Beyond the paper (0.1 s): 0.1 s x 150 steps drive 6 m
    # at most, far too little to see a room; 300 periods of 1.0 s are enough (docs/paper.md).
    step_s = 1.0
    substep_s = 0.05
    # Beyond the paper: a collision monitor slows v before the arc comes within this many metres of
    # a laser return, as a mobile base's does (0 = off, as in configs/paper.toml).
    safety_margin_m = 0.04
    # Beyond the paper: after 4 periods held back by that monitor (under 1 cm moved), the base turns
    # away from the nearest return and drives on, as a base's recovery does (0 = off).
    recovery_after_held_steps = 4

    [laser]
    # Hokuyo URG-04LX: 50 beams, range (m), field of view (degrees), Gaussian range noise (m, off).
    beams = 50
    max_range_m = 4.095
    fov_deg = 240.0
    range_noise_std_m = 0.0

    [occupancy]
    # Log-odds map update: probability of a passed cell (miss) and of a beam's end cell (hit), clamp.
    p_miss = 0.4
    p_hit = 0.7
    p_min = 0.001
    p_max = 0.999

    [reward]
    # Paper Eq. 9 (k v + q w^2 + d s + f E) plus the terms below. Beyond the paper: with its weights
    # (0.75, -1.25, 0.07, 0.0013) speed earns ten times what new cells do; here seeing cells
    # dominates, and metres and time cost. Weights per m/s of v, per (rad/s)^2 of w, per metre of the
    # shortest beam (off), per unit of probability mass the step removed from the map; bump penalty.
    k_linear = -0.8
    q_angular = -0.2
    d_range = 0.0
    f_explored = 0.005
    collision_penalty = -10.0
    # Per step (worth 0.1 m of driving: the policy spends steps to save metres), and the bonus on the
    # step that reaches episode.explored_coverage.
    step_cost = 0.08
    explored_bonus = 20.0
    # Beyond the paper: a penalty rising to clearance_penalty as the shortest beam falls from
    # clearance_m (m) to 0, a warning before the bump (which alone comes too late to learn from).
    clearance_m = 0.35
    clearance_penalty = 0.3
    # Beyond the paper: per full-speed period of progress along the path to the features' frontier.
    frontier_progress = 0.5
    # Beyond the paper: per period at full v and full |w|, in proportion to (v / v_max) (|w| / w_max):
    # a turn takes as long on the spot as on an arc, but the arc costs metres.
    arc_penalty = 0.2

    [episode]
    # Steps (150 in the paper; see robot.step_s), the coverage that ends an episode as explored,
    # identical poses in a row that are a bump, the start pose ("random" or [x_m, y_m, theta_rad]).
    max_steps = 300
    explored_coverage = 0.99
    bump_identical_poses = 3
    start = "random"

    [observation]
    # Beyond the paper: after the 50 ranges, the bearing (sin, cos) and path length to a frontier on
    # the robot's own map (the planner in sim): the laser alone cannot say where the unseen part is.
    frontier = true
    # The planner's cell (m), how far along the path the bearing looks (m), the path length that
    # maps to feature value 1 (m).
    planning_cell_m = 0.2
    lookahead_m = 1.0
    distance_scale_m = 10.0
    # A frontier is dropped after this many steps beside it without clearing it, or this many without
    # getting 5 cm closer (as the frontier explorer does), with the planning cells within N of it.
    frontier_patience_steps = 3
    frontier_stall_steps = 8
    frontier_drop_radius_cells = 1
    # The previous step's command (v / v_max, w / w_max) after the features, so a turn can be carried
    # on instead of reversed (obs_dim 55 = 50 + 3 + 2).
    previous_action = true
    # "gain": the frontier whose goal sees the most unobserved cells per metre of path plus the offset
    # (m), chosen every frontier_gain_every_steps steps; "nearest": the nearest-frontier explorer's.
    frontier_goal = "gain"
    frontier_gain_offset_m = 1.0
    frontier_gain_every_steps = 4
    # After more than this many steps within 0.15 m of one place the features' path ahead is closed
    # and the frontier chosen again, the frontier explorer's rule for a passage the robot cannot pass.
    frontier_close_still_steps = 8

    [agent]
    # DDPG as the paper (networks, critic rate, L2, gradient threshold, gamma, tau, minibatch:
    # ddpg/src/config.rs). obs_dim must match [laser] + [observation]; checked at start-up.
    obs_dim = 55
    # Beyond the paper (1e-3): 10x slower than the critic, so the policy swings less between rounds.
    actor_learning_rate = 1.0e-4
    seed = 1
    # Beyond the paper: a behaviour-cloning term (TD3+BC's form, this weight) pulling the actor to the
    # path follower's command on the features, only where the critic rates it higher (Q-filter).
    guide_weight = 0.5
    guide_q_filter = true
    # N-step returns (1 = the paper's); TD3's clipped double Q and target policy smoothing (off).
    n_step = 1
    twin_critics = false
    target_noise = 0.0
    target_noise_clip = 0.5

    [noise]
    # Ornstein-Uhlenbeck exploration noise with the paper's parameters (ddpg/src/config.rs), but sigma
    # decays per env step of the whole run (all actors' envs): the paper's 1e-5 per step of its one
    # robot, spread over this file's 4 envs, so the noise at a point of the run holds for any actors.
    kind = "ou"
    sigma_decay_rate = 2.5e-6

    [run]
    # iceoryx2 service prefix (unique per run on a host), most actors, seed; where the learner
    # reaches the replay shards (host:port list; a DNS name stands for all its addresses) and where
    # the actors reach the learner. Off loopback the gRPC servers need a token (auth_token_file or
    # $EXPLORE_AUTH_TOKEN); TLS: tls_cert_file/tls_key_file (servers), tls_ca_file (clients).
    # In Kubernetes: replay_addresses is the headless Service explore-replay, whose name resolves to
    # every ready host pod (one replay shard each; the learner re-resolves it every 5 s), and
    # learner_address the headless Service explore-learner. actors_max: at least host pods x
    # ACTORS_PER_POD (explore-host's 2 x 4); actor ids are pod ordinal x ACTORS_PER_POD + i. The
    # token comes from the Secret explore-auth as EXPLORE_AUTH_TOKEN (so auth_token_file stays unset).
    service_prefix = "explore"
    actors_max = 8
    replay_addresses = ["explore-replay.explore.svc.cluster.local:50061"]
    learner_address = "explore-learner.explore.svc.cluster.local:50062"
    seed = 1

    [actor]
    # Envs per actor process; actors per CPU core (0.5: one actor on 2 cores). The replay server's
    # insert gate holds the actors at replay.samples_per_insert, so more actors never thin the data.
    envs = 4
    actors_per_core = 0.5
    # Milliseconds between ticks of the envs (0 = unthrottled): a test knob, off here.
    tick_sleep_ms = 0
    # Before the first weights: "random" (uniform) or "initial" (the seeded network). Beyond the
    # paper preset's 2,000: 20,000 random steps, so a run does not settle on turning in place.
    initial_policy = "random"
    random_steps = 20000
    # MCAP recordings: env 0's episodes 0, N, 2N, ... into <run-dir>/recordings/ (0 = off); largest
    # file (bytes), occupancy grid every this many steps, most files per actor.
    record_every_episodes = 20
    record_max_bytes = 16777216
    record_grid_every_steps = 10
    record_max_files = 50
    # Kubernetes: where each actor serves /metrics (actor N on this port + N); the actors container
    # moves the base per pod so that a pod's actors serve on 9402, 9403, ... whatever their ids.
    metrics_address = "0.0.0.0:9402"

    [replay]
    # Transitions held (all of a run's; 1 M in the paper), the least before sampling, and rows
    # sampled per row inserted: the ratio both sides hold (the learner waits for rows, the actors for
    # the learner at the insert gate).
    capacity = 2000000
    sample_min_size = 1000
    samples_per_insert = 16.0
    # Prioritised replay (Ape-X style; exponent 0 = uniform, off), importance exponent, epsilon.
    priority_exponent = 0.0
    importance_exponent = 0.4
    priority_epsilon = 0.001
    # Seconds between snapshots of the store to <run-dir>/replay/ (plus one at shutdown; 0 = none
    # written), and the newest snapshot files kept (at least 1). Restored at start; --fresh = empty.
    snapshot_every_s = 60
    snapshots_kept = 2
    # Kubernetes: the address this shard binds (gRPC) and its /metrics.
    listen_address = "0.0.0.0:50061"
    metrics_address = "0.0.0.0:9400"

    [learner]
    # Weights broadcast and checkpoint every this many updates.
    broadcast_every_updates = 50
    checkpoint_every_updates = 20000
    # Beyond the paper: a budget of updates (300,000 = 1.88 M env steps at the ratio above), the
    # episode rules out of reach (returns here are not the paper's), no wall-time limit (0); both
    # learning rates fall linearly with the updates to learning_rate_final_scale at updates_max.
    episode_budget = 1000000
    stop_mean_return = 1.0e9
    stop_window_episodes = 50
    updates_max = 300000
    wall_time_max_s = 0.0
    learning_rate_final_scale = 0.1
    # Beyond the paper: validation rounds keep policies: episodes per round (unseen rooms), updates
    # between rounds, cost per metre (10 m = 1 % of coverage), rounds kept in <run-dir>/rounds/.
    validate_episodes = 48
    validate_every_updates = 8000
    validate_metre_cost = 0.001
    # Beyond the paper: a quarter of the validation rooms drawn without boxes (training's always
    # have some), so a policy that works only among obstacles is never picked.
    validate_empty_share = 0.25
    validate_rounds_kept = 30
    # The mean of the actor over the last this many rounds goes to <run-dir>/average/ if it validates
    # within final_average_margin of the best round's score (else average-rejected/).
    final_average_rounds = 12
    final_average_margin = 0.05
    # Beyond the paper: <run-dir>/final/ is picked from that mean, the best round and the last rounds'
    # actors on this many validation episodes, for coverage per metre within this coverage slack.
    final_select_episodes = 200
    final_select_coverage_slack = 0.015
    # Beyond the paper: time to target (learner-summary.json, the progress line) is the first round
    # with this mean coverage, no collision and the frontier-gain explorer's coverage per metre on
    # the same rooms (the strongest classical one); stop_at_target would end training there.
    target_coverage = 0.95
    target_collision_rate = 0.0
    target_per_metre_of = "frontier-gain"
    stop_at_target = false
    # Kubernetes: the address the learner binds (gRPC) and its /metrics.
    listen_address = "0.0.0.0:50062"
    metrics_address = "0.0.0.0:9401"
