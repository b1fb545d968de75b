//! Two simulated hosts and the learner through `deploy/multihost.sh` (network and mount
//! namespaces, veth pairs on a private test subnet, token and TLS): training samples both
//! shards; host 1's replay SIGKILLed, training goes on from host 2's within 10 s while it is
//! down, and the shard rejoins when its local.sh restarts it; a client with a wrong or no token is
//! refused (and counted); SIGTERM leaves no namespace, link or process behind. Needs root.

use super::harness::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `<run-dir>/multihost.env` as a map.
fn read_env(path: &Path) -> Option<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).ok()?;
    Some(
        text.lines()
            .filter_map(|line| line.split_once('='))
            .map(|(k, v)| (k.to_string(), v.trim_matches('\'').to_string()))
            .collect(),
    )
}

/// A plain HTTP/1.0 GET to `address` (inside the test's own namespaces): the body.
fn get(address: &str, path: &str) -> Option<String> {
    use std::io::{Read, Write};
    let socket: std::net::SocketAddr = address.parse().ok()?;
    let mut stream = std::net::TcpStream::connect_timeout(&socket, Duration::from_secs(2)).ok()?;
    stream.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(stream, "GET {path} HTTP/1.0\r\nHost: {address}\r\nConnection: close\r\n\r\n").ok()?;
    let mut response = Vec::new();
    stream.read_to_end(&mut response).ok()?;
    let text = String::from_utf8_lossy(&response).into_owned();
    Some(text.split_once("\r\n\r\n")?.1.to_string())
}

/// The value of the series `name` whose labels contain `label` (or any, for ""), summed.
fn metric(body: &str, name: &str, label: &str) -> Option<f64> {
    let mut found = None;
    for line in body.lines().filter(|l| !l.starts_with('#')) {
        let Some((series, value)) = line.rsplit_once(' ') else { continue };
        let series_name = series.split('{').next().unwrap_or("");
        if series_name == name && series.contains(label) {
            *found.get_or_insert(0.0) += value.parse::<f64>().ok()?;
        }
    }
    found
}

/// The learner's per-shard figures and its update count.
#[derive(Debug, Clone, Copy, Default)]
struct Reading {
    rows: [f64; 2],
    up: [f64; 2],
    episodes: [f64; 2],
    updates: f64,
    refused: f64,
}

fn read(learner_metrics: &str, shards: &[String; 2]) -> Option<Reading> {
    let body = get(learner_metrics, "/metrics")?;
    let mut r = Reading::default();
    for (i, shard) in shards.iter().enumerate() {
        let label = format!("shard=\"{shard}\"");
        r.rows[i] = metric(&body, "explore_learner_shard_rows_sampled_total", &label).unwrap_or(0.0);
        r.up[i] = metric(&body, "explore_learner_shard_up", &label).unwrap_or(0.0);
        r.episodes[i] = metric(&body, "explore_learner_shard_episodes_total", &label).unwrap_or(0.0);
    }
    r.updates = metric(&body, "explore_learner_updates_total", "").unwrap_or(0.0);
    r.refused = metric(&body, "explore_grpc_unauthenticated_total", "").unwrap_or(0.0);
    Some(r)
}

/// The learner's Status over gRPC with `token` (None: no token), through TLS with the run's CA.
fn status_with(learner: &str, ca: &str, token: Option<&str>) -> Result<proto::v1::LearnerStatus, tonic::Status> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let run = proto::sections::RunSection { tls_ca_file: ca.into(), ..proto::sections::RunSection::default() };
        let transport = proto::auth::Transport::from_parts(&run, token.map(String::from)).unwrap();
        let channel =
            transport.connect(learner, None, Duration::from_secs(5)).await.map_err(tonic::Status::unavailable)?;
        let mut client = proto::v1::learner_client::LearnerClient::new(channel);
        client.status(proto::v1::StatusRequest {}).await.map(|r| r.into_inner())
    })
}

/// What the test's names are: netns and links start with the prefix.
fn leftovers(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    let netns = Command::new("ip").args(["netns", "list"]).output().unwrap();
    found.extend(
        String::from_utf8_lossy(&netns.stdout).lines().filter(|l| l.starts_with(prefix)).map(|l| format!("netns {l}")),
    );
    let links = Command::new("ip").args(["-o", "link", "show"]).output().unwrap();
    found.extend(
        String::from_utf8_lossy(&links.stdout)
            .lines()
            .filter_map(|l| l.split(": ").nth(1))
            .filter(|name| name.starts_with(prefix))
            .map(|name| format!("link {name}")),
    );
    found
}

/// Processes whose command line names `needle` (the run directory).
fn processes_naming(needle: &str) -> Vec<String> {
    let out = Command::new("pgrep").args(["-af", needle]).output().unwrap();
    String::from_utf8_lossy(&out.stdout).lines().filter(|l| !l.contains("pgrep")).map(String::from).collect()
}

/// Removes the prefix's namespaces and links if the test fails half-way.
struct Cleanup {
    prefix: String,
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = Command::new("bash")
            .arg(root().join("deploy/multihost.sh"))
            .args(["--cleanup", "--prefix", &self.prefix])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
}

#[test]
fn two_hosts_train_lose_a_shard_get_it_back_and_refuse_a_wrong_token() {
    assert!(
        unsafe { libc::geteuid() } == 0,
        "this test needs root: it makes network and mount namespaces (deploy/multihost.sh)"
    );
    let _machine = exclusive();
    let bin = binaries();
    let pid = std::process::id();
    let prefix = format!("e2m{}", pid % 10_000);
    let subnet = format!("10.233.{}", 10 + pid % 200);
    let dir: PathBuf = run_dir("multihost");
    let _cleanup = Cleanup { prefix: prefix.clone() };
    assert!(leftovers(&prefix).is_empty(), "stale names of prefix {prefix}: {:?}", leftovers(&prefix));

    let mut command = Command::new("bash");
    command
        .arg(root().join("deploy/multihost.sh"))
        .env("LOCAL_SH_BIN_DIR", &bin)
        .args(["--hosts", "2", "--actors-per-host", "1", "--no-build"])
        .args(["--config", root().join("configs/default.toml").to_str().unwrap()])
        .args(["--run-dir", dir.to_str().unwrap(), "--prefix", &prefix, "--subnet", &subnet])
        // Host 1's replay stays down 4 s after its kill: long enough to see training go on
        // without it.
        .args(["--restart-backoff", "4"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut sets = tiny_sets(1, 2);
    sets.retain(|s| !s.starts_with("run.replay_addresses") && !s.starts_with("run.learner_address"));
    sets.extend([
        "learner.episode_budget=1000000".to_string(),
        "learner.validate_episodes=0".into(),
        "learner.final_select_episodes=0".into(),
        "learner.final_average_rounds=1".into(),
        "learner.wall_time_max_s=0".into(),
        "learner.learning_rate_final_scale=1.0".into(),
        "learner.replay_timeout_s=60".into(),
        "actor.reconnect_backoff_max_ms=500".into(),
        "replay.snapshot_every_s=2".into(),
    ]);
    for s in &sets {
        command.args(["--set", s]);
    }
    let mut run = Guard { child: command.spawn().expect("bash runs") };

    let env_path = dir.join("multihost.env");
    let env = wait_for(120, "multihost.env", || read_env(&env_path).filter(|e| e.contains_key("LEARNER_PID")));
    let learner_metrics = env["LEARNER_METRICS"].clone();
    let host_ips: Vec<&str> = env["HOST_IPS"].split_whitespace().collect();
    assert_eq!(host_ips.len(), 2, "{env:?}");
    let shards = [format!("{}:{}", host_ips[0], env["REPLAY_PORT"]), format!("{}:{}", host_ips[1], env["REPLAY_PORT"])];
    let learner_grpc = format!("{}:{}", env["LEARNER_IP"], env["LEARNER_PORT"]);
    let ca = env.get("TLS_CA_FILE").cloned().unwrap_or_default();
    println!("hosts {host_ips:?}, learner {learner_grpc}, metrics {learner_metrics}, TLS CA {ca:?}");

    // Both shards sampled, episodes from both.
    let started = Instant::now();
    let both = wait_for(240, "rows sampled from both shards", || {
        read(&learner_metrics, &shards).filter(|r| r.rows.iter().all(|&x| x > 0.0) && r.updates > 50.0)
    });
    println!("both shards sampled after {:.1} s: {both:?}", started.elapsed().as_secs_f64());
    let with_episodes = wait_for(120, "episodes from both shards", || {
        read(&learner_metrics, &shards).filter(|r| r.episodes.iter().all(|&x| x > 0.0))
    });
    println!("episodes by shard: {:?}", with_episodes.episodes);

    // SIGKILL host 1's replay.
    let pids = std::fs::read_to_string(Path::new(&env["HOST1_RUN_DIR"]).join("pids")).unwrap();
    let replay_pid: u32 = pids
        .lines()
        .find_map(|l| l.strip_prefix("replay ").and_then(|p| p.trim().parse().ok()))
        .expect("host 1's replay pid");
    let before = read(&learner_metrics, &shards).unwrap();
    let killed_at = Instant::now();
    assert!(Command::new("kill").args(["-KILL", &replay_pid.to_string()]).status().unwrap().success());
    // Training goes on from shard 2 while shard 1 is down.
    let during = wait_for(10, "training from shard 2 while shard 1 is down", || {
        read(&learner_metrics, &shards)
            .filter(|r| r.up[0] == 0.0 && r.rows[1] > before.rows[1] && r.updates > before.updates + 5.0)
    });
    let went_on_after = killed_at.elapsed().as_secs_f64();
    println!("shard 1 killed: training went on from shard 2 within {went_on_after:.2} s ({during:?})");
    // Its local.sh restarts it (after the 4 s backoff); it restores its snapshot and rejoins.
    let down = read(&learner_metrics, &shards).unwrap();
    let back = wait_for(60, "shard 1 sampled again", || {
        read(&learner_metrics, &shards).filter(|r| r.up[0] == 1.0 && r.rows[0] > down.rows[0])
    });
    let rejoined_after = killed_at.elapsed().as_secs_f64();
    println!("shard 1 rejoined {rejoined_after:.2} s after its kill: {back:?}");
    let restarts = std::fs::read_to_string(Path::new(&env["HOST1_RUN_DIR"]).join("restarts.log")).unwrap_or_default();
    assert!(restarts.contains("replay"), "host 1's local.sh restarted its replay: {restarts}");

    // A wrong token and no token are refused, and counted; the run's token is taken.
    let token = std::fs::read_to_string(&env["TOKEN_FILE"]).unwrap();
    let wrong = status_with(&learner_grpc, &ca, Some("0000000000000000-not-the-token")).unwrap_err();
    assert_eq!(wrong.code(), tonic::Code::Unauthenticated, "{wrong}");
    println!("wrong token: {} {}", wrong.code(), wrong.message());
    let none = status_with(&learner_grpc, &ca, None).unwrap_err();
    assert_eq!(none.code(), tonic::Code::Unauthenticated, "{none}");
    let ok = status_with(&learner_grpc, &ca, Some(token.trim())).expect("the run's token is taken");
    assert!(ok.updates > 0);
    let refused = wait_for(10, "the refusals counted", || read(&learner_metrics, &shards).filter(|r| r.refused >= 2.0));
    println!("explore_grpc_unauthenticated_total at the learner: {}", refused.refused);

    // SIGTERM: everything stops and nothing is left.
    let multihost_pid = run.child.id();
    assert!(Command::new("kill").args(["-TERM", &multihost_pid.to_string()]).status().unwrap().success());
    let stop_started = Instant::now();
    let status = wait_for(120, "multihost.sh to stop", || run.child.try_wait().unwrap());
    println!("multihost.sh stopped in {:.1} s with {status}", stop_started.elapsed().as_secs_f64());
    assert!(leftovers(&prefix).is_empty(), "left behind: {:?}", leftovers(&prefix));
    let left = processes_naming(dir.to_str().unwrap());
    assert!(left.is_empty(), "processes left: {left:?}");
    for pid in env["HOST_PIDS"].split_whitespace().chain([env["LEARNER_PID"].as_str()]) {
        assert!(!alive(pid.parse().unwrap()), "local.sh {pid} still runs");
    }
    assert!(!alive(replay_pid));
}
