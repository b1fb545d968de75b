//! Weight-broadcast latency and learner bytes, direct vs per-host relay, over network namespaces.
//!
//! Two simulated hosts, each in its own network namespace, reach the learner's namespace through
//! veth links on one bridge (a fourth namespace), on a private subnet 10.232.<x>.0/24. The
//! learner end is the real `learner::server::LearnerService` served as the learner serves it
//! (`proto::grpc::server()` over a `TcpIncoming` of a bound listener); it publishes weight frames
//! of the default config's actor network (`configs/default.toml`, `ddpg::weights::encode_actor`,
//! a fresh frame per version, as `Trainer::broadcast` does) every 50 ms for 5 s, then in bursts
//! (10 bursts 100 ms apart, each of 10 versions back to back). Subscribers are the generated
//! tonic client over `proto::grpc::endpoint`, one process and one connection each (as actors
//! are), half on each host. Two topologies:
//!
//! - `direct`: every subscriber streams `Learner.SubscribeWeights` from the learner over the link;
//! - `relay`: one relay process per host streams from the learner once and re-serves the same
//!   service (a `LearnerService` over its own watch) on the host's loopback to the host's actors.
//!
//! Latency is receive time minus the message's `published_unix_ns` (one machine, one clock;
//! through a relay the learner's stamp is passed on, so it is end to end). Printed lines
//! (`<t>` = `direct` or `relay`, `<n>` = 2 or 8 actors):
//!
//! - `broadcast_<t>_<n>_actors_p50_ms`, `_p99_ms`: every 50 ms (steady);
//! - `broadcast_<t>_<n>_actors_burst_p50_ms`, `_burst_p99_ms`, `_burst_delivered_ratio`: over the
//!   bursts' versions that arrived (latest wins: a reader skips versions; the ratio says how many
//!   of all came);
//! - `broadcast_bytes_per_version_<t>_<n>`: bytes the learner's link carried out of the learner
//!   per steady version (its veth's tx counter: gRPC, HTTP/2, TCP/IP framing and keepalives);
//! - `broadcast_payload_bytes_per_version_<t>_<n>`: the Weights message size x the learner's
//!   streams (n direct, 2 through relays);
//! - `broadcast_learner_cpu_ms_per_version_<t>_<n>`: the learner process's CPU time per steady
//!   version (encoding the frame included);
//! - `broadcast_message_bytes`: one encoded Weights message.
//!
//! Needs root (it creates namespaces; names `bcb<pid>...`). Everything it creates (processes,
//! namespaces, and with them the links) is removed on exit, on error and on panic; namespaces left
//! by a killed run (whose pid is gone) are removed at the next start. The processes are this
//! binary re-run inside a namespace (`ip netns exec NS <self> --role ...`), talking to the
//! parent in lines over stdin / stdout; each ends when its stdin closes. About 30 s.
//!
//! The served sockets are the learner's (`proto::grpc::incoming`: TCP_NODELAY, keepalive).
//! `-- --link-mbit N` shapes the
//! learner's uplink and each host's downlink to N Mbit/s (`tc` token bucket; the links are
//! otherwise veth, unlimited in practice) and inserts `_<N>mbit`.
//!
//! Run: `cargo bench -p learner --bench broadcast_bench [-- --link-mbit N]` (as root).

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, ExitCode, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, ensure, Context, Result};
use benchkit::{fixed, print};

const LEARNER_PORT: u16 = 50062;
const RELAY_PORT: u16 = 50063;
const HOSTS: usize = 2;
const ACTOR_COUNTS: [usize; 2] = [2, 8];
/// Steady publication: this many versions, one every this many milliseconds.
const STEADY_VERSIONS: u64 = 100;
const STEADY_INTERVAL_MS: u64 = 50;
/// Bursts: this many bursts, one every this many milliseconds, of this many versions published
/// back to back (each a fresh frame, as the trainer encodes it).
const BURSTS: u64 = 10;
const BURST_INTERVAL_MS: u64 = 100;
const BURST_LEN: u64 = 10;
/// After a phase, how long the subscribers get to take the last versions.
const DRAIN: Duration = Duration::from_millis(300);
const READY_TIMEOUT: Duration = Duration::from_secs(15);

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let result = match args.iter().position(|a| a == "--role") {
        Some(at) => roles::run(&args[at + 1..]),
        None => parent(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("broadcast_bench: error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

/// Nanoseconds since the Unix epoch (the clock of `published_unix_ns`).
fn unix_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

// ---------------------------------------------------------------------------------------------
// The parent: namespaces, processes, phases, results.

fn parent() -> Result<()> {
    if !is_root() {
        eprintln!(
            "broadcast_bench: needs root (it creates network namespaces and veth links); run it as root, \
             e.g. `sudo -E cargo bench -p learner --bench broadcast_bench`"
        );
        std::process::exit(2);
    }
    ensure!(Command::new("ip").arg("-V").output().is_ok(), "the `ip` command (iproute2) is not installed");
    let started = Instant::now();
    remove_stale_namespaces();
    let pid = std::process::id();
    let options = Options::parse()?;
    let lab = Lab::create(pid, options.link_mbit)?;
    install_signal_cleanup(pid);
    let result = run_phases(&lab, &options);
    drop(lab);
    result?;
    eprintln!("broadcast_bench: done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

fn is_root() -> bool {
    // The effective uid: the second field of /proc/self/status's Uid line.
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("Uid:")).map(|l| l.split_whitespace().nth(2) == Some("0")))
        .unwrap_or(false)
}

/// Runs `ip` with `args`; an error carries its stderr.
fn ip(args: &[&str]) -> Result<()> {
    let out = Command::new("ip").args(args).output().context("running ip")?;
    ensure!(out.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim());
    Ok(())
}

/// The namespace names that exist now.
fn namespaces() -> Vec<String> {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else { return Vec::new() };
    String::from_utf8_lossy(&out.stdout).lines().filter_map(|l| l.split_whitespace().next()).map(String::from).collect()
}

/// The pid of a namespace name of this bench (`bcb<pid><role>`), if it is one.
fn owner_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix("bcb")?;
    let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
    let role = &rest[digits.len()..];
    (matches!(role, "l" | "b") || role.strip_prefix('h').is_some_and(|h| h.parse::<u32>().is_ok()))
        .then(|| digits.parse().ok())
        .flatten()
}

/// Kills the processes inside `ns` (this bench's children, by pid) and deletes it (its veth
/// ends and bridge go with it).
fn remove_namespace(ns: &str) {
    if let Ok(out) = Command::new("ip").args(["netns", "pids", ns]).output() {
        for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
            let _ = Command::new("kill").args(["-9", pid]).status();
        }
    }
    let _ = Command::new("ip").args(["netns", "del", ns]).status();
}

/// Removes namespaces left by an earlier run of this bench whose process is gone.
fn remove_stale_namespaces() {
    for ns in namespaces() {
        if let Some(pid) = owner_pid(&ns) {
            if !std::path::Path::new(&format!("/proc/{pid}")).exists() {
                eprintln!("broadcast_bench: removing stale namespace {ns}");
                remove_namespace(&ns);
            }
        }
    }
}

/// Removes every namespace of run `pid` (and the processes in them).
fn remove_own_namespaces(pid: u32) {
    for ns in namespaces() {
        if owner_pid(&ns) == Some(pid) {
            remove_namespace(&ns);
        }
    }
}

/// SIGINT / SIGTERM: remove this run's namespaces and processes, then exit.
fn install_signal_cleanup(pid: u32) {
    let _ = std::thread::Builder::new().name("signals".into()).spawn(move || {
        let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        runtime.block_on(async {
            use tokio::signal::unix::{signal, SignalKind};
            let (Ok(mut term), Ok(mut int)) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) else {
                return;
            };
            tokio::select! { _ = term.recv() => {}, _ = int.recv() => {} }
        });
        eprintln!("broadcast_bench: interrupted; cleaning up");
        remove_own_namespaces(pid);
        std::process::exit(130);
    });
}

/// The parent's command line (cargo's own `--bench` is ignored).
struct Options {
    /// Shape the learner's uplink and the hosts' downlinks to this rate (token bucket).
    link_mbit: Option<u32>,
}

impl Options {
    fn parse() -> Result<Self> {
        let mut options = Options { link_mbit: None };
        let mut args = std::env::args().skip(1);
        while let Some(arg) = args.next() {
            match arg.as_str() {
                "--link-mbit" => {
                    let mbit: u32 = args.next().context("--link-mbit needs a rate")?.parse()?;
                    ensure!(mbit > 0, "--link-mbit must be above 0");
                    options.link_mbit = Some(mbit);
                }
                "--bench" => {}
                other => bail!("unknown argument {other} (known: --link-mbit N)"),
            }
        }
        Ok(options)
    }
}

/// The namespaces and links of one run: learner `<p>l`, bridge `<p>b`, hosts `<p>h0`, `<p>h1`.
/// Drop kills the child processes and deletes the namespaces.
struct Lab {
    learner_ns: String,
    host_ns: Vec<String>,
    learner_ip: String,
    created: Vec<String>,
}

impl Lab {
    fn create(pid: u32, link_mbit: Option<u32>) -> Result<Self> {
        let prefix = format!("bcb{pid}");
        let subnet = format!("10.232.{}", pid % 250 + 1);
        let mut lab = Lab {
            learner_ns: format!("{prefix}l"),
            host_ns: (0..HOSTS).map(|h| format!("{prefix}h{h}")).collect(),
            learner_ip: format!("{subnet}.1"),
            created: Vec::new(),
        };
        let bridge = format!("{prefix}b");
        let mut all = vec![bridge.clone(), lab.learner_ns.clone()];
        all.extend(lab.host_ns.iter().cloned());
        // Every namespace is recorded as soon as it exists, so Drop removes it whatever fails next.
        for ns in &all {
            ip(&["netns", "add", ns])?;
            lab.created.push(ns.clone());
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        ip(&["-n", &bridge, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &bridge, "link", "set", "br0", "up"])?;
        let mut ends = vec![("vl".to_string(), lab.learner_ns.clone(), lab.learner_ip.clone())];
        for (h, ns) in lab.host_ns.iter().enumerate() {
            ends.push((format!("vh{h}"), ns.clone(), format!("{subnet}.{}", 10 + h)));
        }
        // Each veth is made in the bridge namespace with its peer straight in the other one: no
        // link ever exists in the caller's namespace.
        for (bridge_end, ns, address) in &ends {
            ip(&["-n", &bridge, "link", "add", bridge_end, "type", "veth", "peer", "name", "eth0", "netns", ns])?;
            ip(&["-n", &bridge, "link", "set", bridge_end, "master", "br0"])?;
            ip(&["-n", &bridge, "link", "set", bridge_end, "up"])?;
            ip(&["-n", ns, "addr", "add", &format!("{address}/24"), "dev", "eth0"])?;
            ip(&["-n", ns, "link", "set", "eth0", "up"])?;
        }
        if let Some(mbit) = link_mbit {
            // A line of `mbit`: the learner's uplink and each host's downlink drain at that rate
            // with a bucket of 1 ms of it (at least 2 full frames), as a NIC would.
            let rate = format!("{mbit}mbit");
            let burst = (u64::from(mbit) * 125).max(3028).to_string();
            let shape = |ns: &str, dev: &str| -> Result<()> {
                let args = ["-n", ns, "qdisc", "add", "dev", dev, "root", "tbf", "rate", &rate, "burst", &burst];
                let out = Command::new("tc").args(args).args(["latency", "500ms"]).output().context("running tc")?;
                ensure!(out.status.success(), "tc {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim());
                Ok(())
            };
            shape(&lab.learner_ns, "eth0")?;
            for h in 0..HOSTS {
                shape(&bridge, &format!("vh{h}"))?;
            }
        }
        Ok(lab)
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        for ns in self.created.iter().rev() {
            remove_namespace(ns);
        }
    }
}

/// A child process (this binary in a namespace) and its stdout lines.
struct Proc {
    name: String,
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
}

impl Proc {
    fn spawn(name: &str, ns: &str, role_args: &[&str]) -> Result<Self> {
        let exe = std::env::current_exe().context("this binary's path")?;
        let mut child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(exe)
            .arg("--role")
            .args(role_args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Proc { name: name.into(), stdin: child.stdin.take(), child, lines })
    }

    fn send(&mut self, line: &str) -> Result<()> {
        let stdin = self.stdin.as_mut().context("stdin closed")?;
        writeln!(stdin, "{line}").and_then(|()| stdin.flush()).with_context(|| format!("writing to {}", self.name))
    }

    /// The next line starting with `prefix` (earlier lines are dropped), within `timeout`.
    fn expect(&self, prefix: &str, timeout: Duration) -> Result<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.starts_with(prefix) => return Ok(line),
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => bail!("{}: no '{prefix}' within {timeout:?}", self.name),
                Err(RecvTimeoutError::Disconnected) => bail!("{}: exited before '{prefix}'", self.name),
            }
        }
    }

    /// Every line until one equal to `end`.
    fn lines_until(&self, end: &str, timeout: Duration) -> Result<Vec<String>> {
        let deadline = Instant::now() + timeout;
        let mut lines = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line == end => return Ok(lines),
                Ok(line) => lines.push(line),
                Err(RecvTimeoutError::Timeout) => bail!("{}: no '{end}' within {timeout:?}", self.name),
                Err(RecvTimeoutError::Disconnected) => bail!("{}: exited before '{end}'", self.name),
            }
        }
    }

    /// Closes stdin (the child's signal to end) and waits a moment for it, then kills it.
    fn finish(mut self) {
        drop(self.stdin.take());
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The learner's report of one phase: `DONE first last tx_bytes cpu_ns message_bytes`.
struct PhaseReport {
    first: u64,
    last: u64,
    tx_bytes: u64,
    cpu_ns: u64,
    message_bytes: u64,
}

/// `groups` groups of `group_len` versions back to back, one group every `interval_ms`.
fn phase(learner: &mut Proc, interval_ms: u64, groups: u64, group_len: u64) -> Result<PhaseReport> {
    learner.send(&format!("PHASE {interval_ms} {groups} {group_len} {}", DRAIN.as_millis()))?;
    let line = learner.expect("DONE", Duration::from_secs(60))?;
    let f: Vec<u64> = line.split_whitespace().skip(1).map(str::parse).collect::<Result<_, _>>()?;
    ensure!(f.len() == 5, "learner: bad report '{line}'");
    Ok(PhaseReport { first: f[0], last: f[1], tx_bytes: f[2], cpu_ns: f[3], message_bytes: f[4] })
}

fn run_phases(lab: &Lab, options: &Options) -> Result<()> {
    let mut suffix = String::new();
    if let Some(mbit) = options.link_mbit {
        suffix += &format!("_{mbit}mbit");
    }
    let learner_listen = format!("{}:{LEARNER_PORT}", lab.learner_ip);
    let learner_url = format!("http://{learner_listen}");
    let relay_listen = format!("127.0.0.1:{RELAY_PORT}");
    let relay_url = format!("http://{relay_listen}");
    let mut learner = Proc::spawn("learner", &lab.learner_ns, &["learner", &learner_listen])?;
    learner.expect("LISTENING", Duration::from_secs(30))?;
    let mut message_bytes = 0;
    for &actors in &ACTOR_COUNTS {
        for topology in ["direct", "relay"] {
            let relays = if topology == "relay" {
                let relays: Vec<Proc> = (0..HOSTS)
                    .map(|h| {
                        Proc::spawn(&format!("relay{h}"), &lab.host_ns[h], &["relay", &learner_url, &relay_listen])
                    })
                    .collect::<Result<_>>()?;
                for relay in &relays {
                    relay.expect("READY", READY_TIMEOUT)?;
                }
                relays
            } else {
                Vec::new()
            };
            let url = if topology == "relay" { &relay_url } else { &learner_url };
            let mut subscribers: Vec<Proc> = (0..actors)
                .map(|i| {
                    let id = i.to_string();
                    Proc::spawn(&format!("actor{i}"), &lab.host_ns[i % HOSTS], &["subscriber", url, &id])
                })
                .collect::<Result<_>>()?;
            for subscriber in &subscribers {
                subscriber.expect("READY", READY_TIMEOUT)?;
            }
            let steady = phase(&mut learner, STEADY_INTERVAL_MS, STEADY_VERSIONS, 1)?;
            let burst = phase(&mut learner, BURST_INTERVAL_MS, BURSTS, BURST_LEN)?;
            message_bytes = steady.message_bytes;
            // version -> latencies (ms) of every subscriber
            let mut latencies: HashMap<u64, Vec<f64>> = HashMap::new();
            for subscriber in &mut subscribers {
                subscriber.send("STOP")?;
                for line in subscriber.lines_until("END", Duration::from_secs(10))? {
                    let mut f = line.split_whitespace();
                    if f.next() == Some("LAT") {
                        let version: u64 = f.next().context("LAT version")?.parse()?;
                        let ns: i64 = f.next().context("LAT ns")?.parse()?;
                        latencies.entry(version).or_default().push(ns as f64 * 1e-6);
                    }
                }
            }
            for subscriber in subscribers {
                subscriber.finish();
            }
            for relay in relays {
                relay.finish();
            }
            let of = |report: &PhaseReport| -> Vec<f64> {
                let mut all: Vec<f64> =
                    (report.first..=report.last).filter_map(|v| latencies.get(&v)).flatten().copied().collect();
                all.sort_by(f64::total_cmp);
                all
            };
            let steady_ms = of(&steady);
            let burst_ms = of(&burst);
            let streams = if topology == "relay" { HOSTS } else { actors } as u64;
            let versions = steady.last - steady.first + 1;
            ensure!(!steady_ms.is_empty() && !burst_ms.is_empty(), "{topology} {actors}: no weights arrived");
            let expected = (actors as u64 * versions) as usize;
            let label = format!("{topology}{suffix}");
            for (what, ms, expected) in [("steady", &steady_ms, expected), ("burst", &burst_ms, 0)] {
                eprintln!(
                    "broadcast_bench: {label} {actors} actors {what}: {} samples{}, p90 {:.3} ms, max {:.3} ms",
                    ms.len(),
                    if ms.len() < expected { format!(" of {expected}") } else { String::new() },
                    percentile(ms, 0.9),
                    ms[ms.len() - 1],
                );
            }
            let name = format!("broadcast_{label}_{actors}_actors");
            let put = |name: String, value: String| print(name, value);
            put(format!("{name}_p50_ms"), fixed(percentile(&steady_ms, 0.5), 3));
            put(format!("{name}_p99_ms"), fixed(percentile(&steady_ms, 0.99), 3));
            put(format!("{name}_burst_p50_ms"), fixed(percentile(&burst_ms, 0.5), 3));
            put(format!("{name}_burst_p99_ms"), fixed(percentile(&burst_ms, 0.99), 3));
            let burst_versions = burst.last - burst.first + 1;
            put(
                format!("{name}_burst_delivered_ratio"),
                fixed(burst_ms.len() as f64 / (actors as u64 * burst_versions) as f64, 3),
            );
            put(format!("broadcast_bytes_per_version_{label}_{actors}"), (steady.tx_bytes / versions).to_string());
            put(
                format!("broadcast_payload_bytes_per_version_{label}_{actors}"),
                (steady.message_bytes * streams).to_string(),
            );
            put(
                format!("broadcast_learner_cpu_ms_per_version_{label}_{actors}"),
                fixed(steady.cpu_ns as f64 * 1e-6 / versions as f64, 3),
            );
        }
    }
    print("broadcast_message_bytes", message_bytes);
    learner.finish();
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The processes inside the namespaces.

mod roles {
    use super::*;
    use learner::server::{LearnerService, SharedProgress};
    use proto::v1::learner_client::LearnerClient;
    use proto::v1::{Weights, WeightsRequest};
    use tokio::sync::watch;

    pub fn run(args: &[String]) -> Result<()> {
        let arg = |i: usize| args.get(i).map(String::as_str).context("missing role argument");
        match arg(0)? {
            "learner" => learner(arg(1)?),
            "relay" => relay(arg(1)?, arg(2)?),
            "subscriber" => subscriber(arg(1)?, arg(2)?.parse()?),
            other => bail!("unknown role {other}"),
        }
    }

    fn config() -> Result<run::RunConfig> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
        Ok(run::RunConfig::load(&path, &[])?)
    }

    /// The learner's runtime (`learner/src/main.rs`: two workers).
    fn runtime() -> Result<tokio::runtime::Runtime> {
        Ok(tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?)
    }

    /// Serves a `LearnerService` over `weights` on `listen`, as `learner::start` does: a
    /// bound listener's `proto::grpc::incoming` (TCP_NODELAY and keepalive on every socket).
    async fn serve(listen: &str, weights: watch::Receiver<Option<Weights>>, message_bytes_max: usize) -> Result<()> {
        let listener =
            tokio::net::TcpListener::bind(listen).await.with_context(|| format!("cannot listen on {listen}"))?;
        // The shutdown watch stays false: the process ends when its stdin closes.
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let progress = SharedProgress::default();
        let service = LearnerService::new(weights, shutdown_rx, progress);
        let incoming = proto::grpc::incoming(listener);
        tokio::spawn(async move {
            let _keep = shutdown_tx;
            let served = proto::grpc::server()
                .add_service(service.into_server(message_bytes_max))
                .serve_with_incoming(incoming)
                .await;
            if let Err(error) = served {
                eprintln!("broadcast_bench: server error: {error}");
            }
        });
        Ok(())
    }

    /// Sum of the CPU time of this process's threads, ns (`/proc/self/task/*/schedstat`).
    fn process_cpu_ns() -> u64 {
        let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return 0 };
        tasks
            .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
            .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
            .sum()
    }

    /// Bytes sent on this namespace's link.
    fn tx_bytes() -> u64 {
        std::fs::read_to_string("/sys/class/net/eth0/statistics/tx_bytes")
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(0)
    }

    /// The learner: publishes fresh frames of the default config's actor into the watch the
    /// service serves. Stdin: `PHASE <interval_ms> <groups> <group_len> <drain_ms>`
    /// (a group of versions back to back every interval, then a pause to drain) -> stdout
    /// `DONE <first> <last> <tx_bytes> <cpu_ns> <message_bytes>`.
    fn learner(listen: &str) -> Result<()> {
        let config = config()?;
        let agent = ddpg::Agent::new(&config.agent, &config.noise)?;
        let network_hash = config.agent.network_config_hash();
        let message_bytes_max = config.run.grpc_message_bytes_max as usize;
        let runtime = runtime()?;
        let (weights_tx, weights_rx) = watch::channel(None);
        runtime.block_on(serve(listen, weights_rx, message_bytes_max))?;
        let mut version = 0u64;
        // What `Trainer::broadcast` does: encode, stamp, replace the watch's value. Returns the
        // message's encoded size.
        let publish = |version: u64| -> Result<u64> {
            let frame = ddpg::weights::encode_actor(&config.agent, agent.actor(), version)?;
            let weights = Weights {
                version,
                network_hash,
                frame: frame.into(),
                published_unix_ns: unix_ns(),
                warmup_done: true,
                env_steps: 0,
            };
            let message_bytes = prost::Message::encoded_len(&weights) as u64;
            weights_tx.send_replace(Some(weights));
            Ok(message_bytes)
        };
        version += 1;
        let mut message_bytes = publish(version)?; // what a (re)connecting subscriber gets first
        println!("LISTENING");
        for line in std::io::stdin().lock().lines() {
            let line = line?;
            let f: Vec<u64> = line.split_whitespace().skip(1).map(str::parse).collect::<Result<_, _>>()?;
            ensure!(line.starts_with("PHASE") && f.len() == 4, "learner: bad command '{line}'");
            let (interval, groups, group_len) = (Duration::from_millis(f[0]), f[1], f[2]);
            let drain = Duration::from_millis(f[3]);
            let (tx0, cpu0) = (tx_bytes(), process_cpu_ns());
            let first = version + 1;
            let start = Instant::now();
            for group in 0..groups {
                if let Some(wait) = (start + interval * group as u32).checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                for _ in 0..group_len {
                    version += 1;
                    message_bytes = publish(version)?;
                }
            }
            std::thread::sleep(drain);
            let (tx1, cpu1) = (tx_bytes(), process_cpu_ns());
            println!("DONE {first} {version} {} {} {message_bytes}", tx1 - tx0, cpu1.saturating_sub(cpu0));
        }
        Ok(()) // stdin closed: the parent is done (or gone)
    }

    /// Ends the process when stdin closes (the parent finished or died).
    fn exit_on_stdin_eof() {
        std::thread::spawn(|| {
            let mut sink = String::new();
            while std::io::stdin().read_line(&mut sink).is_ok_and(|n| n > 0) {
                sink.clear();
            }
            std::process::exit(0);
        });
    }

    /// A per-host relay: one subscription to the learner, the newest weights re-served by a
    /// `LearnerService` on this host's loopback.
    fn relay(upstream: &str, listen: &str) -> Result<()> {
        let message_bytes_max = config()?.run.grpc_message_bytes_max as usize;
        exit_on_stdin_eof();
        let runtime = runtime()?;
        runtime.block_on(async {
            let (weights_tx, weights_rx) = watch::channel(None);
            serve(listen, weights_rx, message_bytes_max).await?;
            let channel = proto::grpc::endpoint(upstream, Duration::from_secs(2))?.connect().await?;
            let mut client = LearnerClient::new(channel).max_decoding_message_size(message_bytes_max);
            let mut stream =
                client.subscribe_weights(WeightsRequest { actor_id: 1000, have_version: 0 }).await?.into_inner();
            let mut ready = false;
            while let Some(weights) = stream.message().await? {
                weights_tx.send_replace(Some(weights));
                if !ready {
                    ready = true;
                    println!("READY");
                }
            }
            bail!("relay: the learner's stream ended")
        })
    }

    /// An actor's subscription (`actor/src/weights.rs`): one connection, the stream read on a
    /// current-thread runtime, each frame copied out as the mailbox does. The first message
    /// (the weights current at subscription) is not counted. Stdin `STOP` (or its end) ->
    /// stdout `LAT <version> <latency_ns>` per message, then `END`.
    fn subscriber(url: &str, actor_id: u32) -> Result<()> {
        let message_bytes_max = config()?.run.grpc_message_bytes_max as usize;
        let (stop_tx, mut stop_rx) = tokio::sync::oneshot::channel::<()>();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = std::io::stdin().read_line(&mut line);
            let _ = stop_tx.send(());
        });
        let received: Arc<Mutex<Vec<(u64, i64)>>> = Arc::default();
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        let log = received.clone();
        runtime.block_on(async move {
            let channel = proto::grpc::endpoint(url, Duration::from_secs(2))?.connect().await?;
            let mut client = LearnerClient::new(channel).max_decoding_message_size(message_bytes_max);
            let mut stream = client.subscribe_weights(WeightsRequest { actor_id, have_version: 0 }).await?.into_inner();
            let mut first = true;
            loop {
                tokio::select! {
                    next = stream.message() => {
                        let Some(weights) = next? else { bail!("subscriber: the stream ended") };
                        let latency_ns = unix_ns() - weights.published_unix_ns;
                        std::hint::black_box(weights.frame.to_vec());
                        if first {
                            first = false;
                            println!("READY");
                        } else {
                            log.lock().expect("log lock").push((weights.version, latency_ns));
                        }
                    }
                    _ = &mut stop_rx => return Ok(()),
                }
            }
        })?;
        let mut out = std::io::stdout().lock();
        for (version, latency_ns) in received.lock().expect("log lock").iter() {
            writeln!(out, "LAT {version} {latency_ns}")?;
        }
        writeln!(out, "END")?;
        out.flush()?;
        Ok(())
    }
}
