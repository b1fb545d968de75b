//! Building the binaries, free ports, run directories, reading the run's files, and a guard
//! that leaves no process behind.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{OnceLock, PoisonError, RwLock, RwLockReadGuard, RwLockWriteGuard};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Builds replay, learner and actor once per test binary (the test profile's own target dir)
/// and returns the folder holding them.
pub fn binaries() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .current_dir(root())
            // The test profile: `cargo test` has built every dependency in it already.
            .args(["build", "--profile", "test", "-p", "replay", "-p", "learner", "-p", "actor"])
            .status()
            .expect("cargo runs");
        assert!(status.success(), "building the binaries failed");
        let target = std::env::var("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|_| root().join("target"));
        target.join("debug")
    })
    .clone()
}

/// The machine's iceoryx2 state (the files in /dev/shm, the node registry whose dead nodes any
/// new node cleans) is shared by every process: the tests that check it hold this exclusively,
/// the other tests that start processes hold it shared (they run together).
static MACHINE: RwLock<()> = RwLock::new(());

/// Runs the calling test alone among the process-starting tests (until the guard drops).
pub fn exclusive() -> RwLockWriteGuard<'static, ()> {
    MACHINE.write().unwrap_or_else(PoisonError::into_inner)
}

/// Runs the calling test beside the other `shared` tests, never beside an `exclusive` one.
pub fn shared() -> RwLockReadGuard<'static, ()> {
    MACHINE.read().unwrap_or_else(PoisonError::into_inner)
}

/// A loopback port nothing listens on now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The first of `n` consecutive loopback ports nothing listens on now.
pub fn free_port_range(n: u16) -> u16 {
    for _ in 0..200 {
        let base = free_port();
        if base.checked_add(n).is_some()
            && (1..n).all(|offset| std::net::TcpListener::bind(("127.0.0.1", base + offset)).is_ok())
        {
            return base;
        }
    }
    panic!("no {n} consecutive free loopback ports found");
}

/// A fresh run directory under the system temp dir.
pub fn run_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("explore-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Reads a JSON file of the run.
pub fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}: {text}", path.display()))
}

/// The iceoryx2 files in /dev/shm (the host-wide management segment aside).
pub fn shm_files() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    names.retain(|n| n.starts_with("iox2_") && !n.ends_with(".global_mgmt"));
    names.sort();
    names
}

/// A child process that is killed (with its process group) when dropped.
pub struct Guard {
    pub child: Child,
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // local.sh traps TERM and stops its children in order.
            let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
            for _ in 0..100 {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts `deploy/local.sh` with prebuilt binaries, the default config and `sets`; unless
/// `extra` says otherwise, the metrics ports are free ones.
pub fn local_sh(run_dir: &Path, actors: u32, sets: &[String], extra: &[&str]) -> Guard {
    let mut command = Command::new("bash");
    command
        .arg(root().join("deploy/local.sh"))
        .env("LOCAL_SH_BIN_DIR", binaries())
        .args(["--config", root().join("configs/default.toml").to_str().unwrap()])
        .args(["--run-dir", run_dir.to_str().unwrap(), "--actors", &actors.to_string()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for s in sets {
        command.args(["--set", s]);
    }
    if !extra.iter().any(|a| *a == "--metrics-port" || *a == "--no-metrics") {
        command.args(["--metrics-port", &free_port_range(actors as u16 + 2).to_string()]);
    }
    // A shell started with `nohup ... &` ignores SIGINT, and bash cannot trap a signal ignored on
    // entry: the tests' Ctrl-C would not reach local.sh's trap. Give the child the default.
    // SAFETY: between fork and exec, only the async-signal-safe signal(2).
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut command, || {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    Guard { child: command.spawn().expect("bash runs") }
}

/// Waits for a `local_sh` run to end and asserts it exited 0, showing its output and the
/// learner's and replay's logs if not; returns its stdout.
pub fn finished_ok(run: &mut Guard, run_dir: &Path) -> String {
    use std::io::Read;
    let status = run.child.wait().expect("local.sh ends");
    let (mut stdout, mut stderr) = (String::new(), String::new());
    run.child.stdout.take().expect("piped stdout").read_to_string(&mut stdout).unwrap();
    run.child.stderr.take().expect("piped stderr").read_to_string(&mut stderr).unwrap();
    let log = |name: &str| std::fs::read_to_string(run_dir.join("logs").join(name)).unwrap_or_default();
    assert!(
        status.success(),
        "local.sh failed: {status}\n{stdout}\n{stderr}\nlearner log:\n{}\nreplay log:\n{}",
        log("learner.log"),
        log("replay.log")
    );
    stdout
}

/// The pids local.sh printed (`pids replay=1 learner=2 ...`).
pub fn pids_from(output: &str) -> Vec<u32> {
    output
        .lines()
        .find(|l| l.trim_start().starts_with("pids"))
        .map(|l| l.split_whitespace().skip(1).filter_map(|p| p.split('=').nth(1)?.parse().ok()).collect())
        .unwrap_or_default()
}

/// Whether a process is alive.
pub fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
        && std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "))
}

/// One process of a run started directly (not through local.sh), killed on drop.
pub struct Process {
    pub child: Child,
}

impl Process {
    /// Starts `bin` with the default config, the run's service prefix, `sets` and `args`;
    /// output goes to `<run_dir>/logs/<name>.log`.
    pub fn start(name: &str, bin: &str, run_dir: &Path, prefix: &str, sets: &[String], args: &[&str]) -> Self {
        Self::start_with_env(name, bin, run_dir, prefix, sets, args, &[])
    }

    /// [`Process::start`] with environment variables set for the child.
    pub fn start_with_env(
        name: &str,
        bin: &str,
        run_dir: &Path,
        prefix: &str,
        sets: &[String],
        args: &[&str],
        env: &[(&str, &str)],
    ) -> Self {
        std::fs::create_dir_all(run_dir.join("logs")).unwrap();
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(run_dir.join("logs").join(format!("{name}.log")))
            .unwrap();
        let mut command = Command::new(binaries().join(bin));
        command
            .args(["--config", root().join("configs/default.toml").to_str().unwrap()])
            .args(["--run-dir", run_dir.to_str().unwrap()])
            .args(["--set", &format!("run.service_prefix=\"{prefix}\""), "--set", "run.actors_max=8"])
            .args(args)
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .envs(env.iter().copied());
        for s in sets {
            command.args(["--set", s]);
        }
        Self { child: command.spawn().expect("binary starts") }
    }

    /// SIGKILL, as a crash.
    pub fn kill_9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM and wait (bounded); returns whether it exited 0.
    pub fn terminate(&mut self) -> bool {
        let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
        for _ in 0..300 {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.success();
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        self.kill_9();
        false
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.kill_9();
        }
    }
}

/// Polls `probe` every 200 ms until it returns `Some`, at most `seconds`; panics with `what`.
pub fn wait_for<T>(seconds: u64, what: &str, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(seconds);
    loop {
        if let Some(value) = probe() {
            return value;
        }
        assert!(std::time::Instant::now() < deadline, "timed out after {seconds} s waiting for {what}");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

/// A plain HTTP/1.0 GET on loopback: (status, body), or None if nothing answers.
pub fn http_get(port: u16, path: &str) -> Option<(u16, String)> {
    use std::io::{Read, Write};
    let address = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let mut stream = std::net::TcpStream::connect_timeout(&address, std::time::Duration::from_secs(2)).ok()?;
    stream.set_read_timeout(Some(std::time::Duration::from_secs(10))).ok()?;
    write!(stream, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n").ok()?;
    let mut response = Vec::new();
    stream.read_to_end(&mut response).ok()?;
    let text = String::from_utf8_lossy(&response).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    let status = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, body.to_string()))
}

/// Replay's stats over gRPC, if it answers.
pub fn replay_stats(port: u16) -> Option<proto::v1::ReplayStats> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let mut client =
            proto::v1::replay_client::ReplayClient::connect(format!("http://127.0.0.1:{port}")).await.ok()?;
        Some(client.stats(proto::v1::StatsRequest {}).await.ok()?.into_inner())
    })
}

/// The learner's status over gRPC, if it answers.
pub fn learner_status(port: u16) -> Option<proto::v1::LearnerStatus> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let mut client =
            proto::v1::learner_client::LearnerClient::connect(format!("http://127.0.0.1:{port}")).await.ok()?;
        Some(client.status(proto::v1::StatusRequest {}).await.ok()?.into_inner())
    })
}

/// The tiny run every e2e test starts from: short episodes, a small budget, small replay,
/// frequent broadcasts. Later `--set`s override these (they apply in order).
pub fn tiny_sets(replay_port: u16, learner_port: u16) -> Vec<String> {
    [
        format!("run.replay_addresses=[\"127.0.0.1:{replay_port}\"]"),
        format!("run.learner_address=\"127.0.0.1:{learner_port}\""),
        "episode.max_steps=30".into(),
        "actor.envs=2".into(),
        "actor.random_steps=50".into(),
        // Slow actors down so that weights arrive well before the episode budget is spent.
        "actor.tick_sleep_ms=5".into(),
        "replay.capacity=20000".into(),
        "replay.sample_min_size=100".into(),
        "learner.episode_budget=200".into(),
        "learner.broadcast_every_updates=5".into(),
        "learner.checkpoint_every_updates=100".into(),
        "learner.progress_period_s=1.0".into(),
    ]
    .into_iter()
    .collect()
}
