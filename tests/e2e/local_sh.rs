//! local.sh as a supervisor: a SIGKILLed local.sh leaves no process and no shared memory (its
//! children run with a parent-death signal), and a killed actor, replay or learner is restarted
//! (a new pid, one restart line on stderr and in restarts.log, the `explore_process_restarts`
//! gauge, the learner with `--resume`), then SIGINT stops everything; past its restart bound
//! local.sh stops the run and exits 1.

use super::harness::*;
use std::io::{Read, Write};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// local.sh's stdout and stderr, read on their own threads while it runs.
struct Output {
    stdout: Arc<Mutex<String>>,
    stderr: Arc<Mutex<String>>,
}

impl Output {
    fn of(run: &mut Guard) -> Self {
        fn drain(mut from: impl Read + Send + 'static) -> Arc<Mutex<String>> {
            let text = Arc::new(Mutex::new(String::new()));
            let into = text.clone();
            std::thread::spawn(move || {
                let mut buffer = [0u8; 4096];
                while let Ok(n) = from.read(&mut buffer) {
                    if n == 0 {
                        break;
                    }
                    into.lock().unwrap().push_str(&String::from_utf8_lossy(&buffer[..n]));
                }
            });
            text
        }
        Self {
            stdout: drain(run.child.stdout.take().expect("piped stdout")),
            stderr: drain(run.child.stderr.take().expect("piped stderr")),
        }
    }
    fn stdout(&self) -> String {
        self.stdout.lock().unwrap().clone()
    }
    fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }
}

impl Drop for Output {
    /// A failed check shows what local.sh said (the test's output is printed on failure).
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("local.sh stdout:\n{}\nlocal.sh stderr:\n{}", self.stdout(), self.stderr());
        }
    }
}

/// Kills (TERM, then KILL) every pid it was given that is still alive when dropped: what a
/// failed check would otherwise leave running.
#[derive(Default)]
struct Pids(Vec<u32>);

impl Pids {
    fn add(&mut self, pid: u32) {
        if !self.0.contains(&pid) {
            self.0.push(pid);
        }
    }
    fn alive(&self) -> Vec<u32> {
        self.0.iter().copied().filter(|&p| alive(p)).collect()
    }
}

impl Drop for Pids {
    fn drop(&mut self) {
        let signal = |sig: &str, pid: u32| {
            let _ = std::process::Command::new("kill").args([sig, &pid.to_string()]).status();
        };
        for pid in self.alive() {
            signal("-TERM", pid);
        }
        for _ in 0..100 {
            if self.alive().is_empty() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        for pid in self.alive() {
            signal("-KILL", pid);
        }
    }
}

/// `<run-dir>/pids`: (name, pid) of each process local.sh runs now.
fn pids_file(dir: &Path) -> Vec<(String, u32)> {
    std::fs::read_to_string(dir.join("pids"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            let (name, pid) = l.split_once(' ')?;
            Some((name.to_string(), pid.trim().parse().ok()?))
        })
        .collect()
}

fn pid_of(dir: &Path, name: &str) -> Option<u32> {
    pids_file(dir).into_iter().find(|(n, _)| n == name).map(|(_, p)| p)
}

fn kill_9(pid: u32) {
    let status = std::process::Command::new("kill").args(["-KILL", &pid.to_string()]).status().unwrap();
    assert!(status.success(), "kill -9 {pid}");
}

/// The value of `explore_process_restarts` a process serves on `port`, if it answers.
fn restarts_gauge(port: u16) -> Option<f64> {
    let mut stream = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    stream.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(stream, "GET /metrics HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").ok()?;
    let mut text = String::new();
    stream.read_to_string(&mut text).ok()?;
    let line = text.lines().find(|l| l.starts_with("explore_process_restarts"))?;
    line.split_whitespace().last()?.parse().ok()
}

/// A run that goes on until stopped, with quick reconnects and frequent checkpoints.
fn endless_sets(replay_port: u16, learner_port: u16) -> Vec<String> {
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend(
        [
            "learner.episode_budget=100000000",
            "learner.wall_time_max_s=0",
            "learner.learning_rate_final_scale=1",
            "learner.checkpoint_every_updates=20",
            "actor.reconnect_backoff_max_ms=200",
        ]
        .map(String::from),
    );
    sets
}

/// Waits until every process of the run is up and actor 0's transitions reach replay.
fn wait_running(dir: &Path, out: &Output, replay_port: u16, names: &[&str], pids: &mut Pids) {
    wait_for(120, "local.sh to start every process", || {
        out.stdout().lines().any(|l| l.trim_start().starts_with("pids")).then_some(())
    });
    for (_, pid) in pids_file(dir) {
        pids.add(pid);
    }
    let running: Vec<String> = pids_file(dir).into_iter().map(|(n, _)| n).collect();
    assert_eq!(running, names, "{}", out.stdout());
    wait_for(120, "actor 0's transitions in replay", || {
        replay_stats(replay_port)?.actors.iter().any(|a| a.actor_id == 0 && a.transitions > 0).then_some(())
    });
}

/// Asserts (within 10 s) that no iceoryx2 file is in /dev/shm that was not there `before`.
fn assert_no_shm_left(before: &[String]) {
    let mut left = Vec::new();
    for _ in 0..50 {
        left = shm_files().into_iter().filter(|f| !before.contains(f)).collect();
        if left.is_empty() {
            return;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("shared memory left behind: {left:?}");
}

#[test]
fn local_sh_killed_with_sigkill_leaves_nothing() {
    let _machine = exclusive(); // checks /dev/shm
    let dir = run_dir("local-sh-kill-9");
    let shm_before = shm_files();
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut pids = Pids::default(); // dropped last: kills what local.sh's guard did not stop
    let mut run = local_sh(&dir, 2, &endless_sets(replay_port, learner_port), &["--no-metrics"]);
    let out = Output::of(&mut run);
    wait_running(&dir, &out, replay_port, &["replay", "learner", "actor-0", "actor-1"], &mut pids);
    let prefix =
        out.stdout().split("shared-memory prefix ").nth(1).and_then(|t| t.split_whitespace().next()).map(String::from);
    assert!(prefix.is_some_and(|p| p.starts_with("explore-")), "{}", out.stdout());

    // Every child's parent is local.sh itself (bash forks, setpriv sets the parent-death signal
    // and execs the binary).
    let local_pid = run.child.id();
    for &pid in &pids.0 {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
        let ppid: u32 = stat.rsplit(')').next().unwrap().split_whitespace().nth(1).unwrap().parse().unwrap();
        assert_eq!(ppid, local_pid, "process {pid}'s parent: {stat}");
    }

    run.child.kill().unwrap(); // SIGKILL: no trap runs
    run.child.wait().unwrap();
    wait_for(30, "every child of the killed local.sh to exit", || pids.alive().is_empty().then_some(()));
    // Each child shut down on its SIGTERM and removed its own shared memory.
    assert_no_shm_left(&shm_before);
    for name in ["replay", "learner", "actor-0"] {
        let log = std::fs::read_to_string(dir.join("logs").join(format!("{name}.log"))).unwrap_or_default();
        assert!(!log.contains("panicked"), "{name} panicked on its SIGTERM:\n{log}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn local_sh_restarts_a_killed_process() {
    let _machine = exclusive(); // checks /dev/shm, and kills processes that clean dead nodes
    let dir = run_dir("local-sh-restart");
    let shm_before = shm_files();
    let (replay_port, learner_port) = (free_port(), free_port());
    let metrics_port = free_port_range(3);
    let mut pids = Pids::default(); // dropped last: kills what local.sh's guard did not stop
    let mut run = local_sh(
        &dir,
        1,
        &endless_sets(replay_port, learner_port),
        &["--metrics-port", &metrics_port.to_string(), "--max-restarts", "3", "--restart-window", "600"],
    );
    let out = Output::of(&mut run);
    wait_running(&dir, &out, replay_port, &["replay", "learner", "actor-0"], &mut pids);
    let port_of = |name: &str| match name {
        "replay" => metrics_port,
        "learner" => metrics_port + 1,
        _ => metrics_port + 2,
    };
    for name in ["replay", "learner", "actor-0"] {
        let gauge = wait_for(30, "the restart gauge at the first start", || restarts_gauge(port_of(name)));
        assert_eq!(gauge, 0.0, "{name}");
    }

    // Each killed process comes back: a new pid, one restart line, one restarts.log line, its
    // gauge at 1. The learner waits for a checkpoint, so that it comes back with --resume.
    for (i, name) in ["actor-0", "replay", "learner"].into_iter().enumerate() {
        if name == "learner" {
            wait_for(120, "a checkpoint", || {
                std::fs::read_dir(dir.join("checkpoints"))
                    .ok()?
                    .filter_map(|e| e.ok())
                    .any(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
                    .then_some(())
            });
        }
        let old = pid_of(&dir, name).expect("a pid");
        kill_9(old);
        let new =
            wait_for(30, &format!("{name} to be restarted"), || pid_of(&dir, name).filter(|&p| p != old && alive(p)));
        pids.add(new);
        let line = format!("local.sh: restart: {name} exited (code 137, signal KILL) after ");
        let restart_line = wait_for(10, &format!("the restart line of {name}"), || {
            out.stderr().lines().find(|l| l.starts_with(&line)).map(String::from)
        });
        assert!(restart_line.ends_with("; restart 1/3 in 600 s window, in 1 s"), "{restart_line}");
        let log = std::fs::read_to_string(dir.join("restarts.log")).unwrap();
        assert_eq!(log.lines().count(), i + 1, "{log}");
        assert!(log.lines().last().unwrap().contains(&format!(" {name} exit=137 ")), "{log}");
        let gauge = wait_for(60, &format!("{name}'s restart gauge"), || restarts_gauge(port_of(name)));
        assert_eq!(gauge, 1.0, "{name}");
        let process_log = std::fs::read_to_string(dir.join("logs").join(format!("{name}.log"))).unwrap();
        assert!(
            process_log.contains(&format!("==== local.sh: restart 1 of {name} at ")),
            "{name}'s log is appended to"
        );
        if name == "learner" {
            let cmdline = std::fs::read_to_string(format!("/proc/{new}/cmdline")).unwrap();
            assert!(cmdline.split('\0').any(|a| a == "--resume"), "the learner resumes: {cmdline:?}");
            let status = wait_for(60, "the resumed learner", || learner_status(learner_port));
            assert!(status.updates >= 20, "resumed from a checkpoint: {status:?}");
        }
        if name == "replay" {
            wait_for(60, "the restarted replay to answer", || replay_stats(replay_port));
        }
    }
    assert_eq!(out.stderr().matches("local.sh: restart: ").count(), 3, "{}", out.stderr());

    // SIGINT: the ordered stop; nothing is left.
    let local_pid = run.child.id();
    assert!(std::process::Command::new("kill").args(["-INT", &local_pid.to_string()]).status().unwrap().success());
    let status = wait_for(90, "local.sh to stop on SIGINT", || run.child.try_wait().ok().flatten());
    assert_eq!(status.code(), Some(130), "{}\n{}", out.stdout(), out.stderr());
    assert!(pids.alive().is_empty(), "left running: {:?}", pids.alive());
    assert!(!dir.join("pids").exists(), "the pids file goes with the run");
    assert_no_shm_left(&shm_before);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn local_sh_stops_the_run_when_a_restart_bound_is_reached() {
    let _machine = exclusive(); // kills a process whose node the others clean
    let dir = run_dir("local-sh-bound");
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut pids = Pids::default(); // dropped last: kills what local.sh's guard did not stop
    let extra = ["--no-metrics", "--max-restarts", "1", "--restart-window", "600"];
    let mut run = local_sh(&dir, 1, &endless_sets(replay_port, learner_port), &extra);
    let out = Output::of(&mut run);
    wait_running(&dir, &out, replay_port, &["replay", "learner", "actor-0"], &mut pids);
    let first = pid_of(&dir, "actor-0").unwrap();
    kill_9(first);
    let second =
        wait_for(30, "actor-0 to be restarted", || pid_of(&dir, "actor-0").filter(|&p| p != first && alive(p)));
    pids.add(second);
    kill_9(second);
    let status = wait_for(90, "local.sh to stop the run", || run.child.try_wait().ok().flatten());
    assert_eq!(status.code(), Some(1), "{}\n{}", out.stdout(), out.stderr());
    assert!(
        out.stderr().contains("local.sh: actor-0 exited (code 137, signal KILL) after ")
            && out.stderr().contains("restart bound reached (1 in 600 s"),
        "{}",
        out.stderr()
    );
    assert_eq!(out.stderr().matches("local.sh: restart: ").count(), 1, "{}", out.stderr());
    assert!(pids.alive().is_empty(), "left running: {:?}", pids.alive());
    let log = std::fs::read_to_string(dir.join("restarts.log")).unwrap();
    assert!(log.lines().last().unwrap().contains(" actor-0 exit=137 ") && log.contains("bound_reached"), "{log}");

    // A bad bound is refused by name before anything starts.
    for (flag, value, message) in [
        ("--max-restarts", "many", "--max-restarts must be a non-negative integer, got 'many'"),
        ("--restart-window", "0", "--restart-window must be at least 1 s, got 0"),
    ] {
        let bad = run_dir("local-sh-bad-bound");
        let output = std::process::Command::new("bash")
            .arg(root().join("deploy/local.sh"))
            .env("LOCAL_SH_BIN_DIR", binaries())
            .args(["--run-dir", bad.to_str().unwrap(), "--no-metrics", flag, value])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains(message), "{stderr}");
        assert!(!bad.join("logs").exists(), "nothing started");
        std::fs::remove_dir_all(&bad).ok();
    }
    std::fs::remove_dir_all(&dir).ok();
}
