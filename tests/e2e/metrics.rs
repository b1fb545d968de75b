//! Metrics end to end: `deploy/local.sh --prometheus` runs a short training (replay, learner, 2
//! actors) with a real Prometheus on its own port and data dir, scraping every second from the
//! run's own targets file; the test asks Prometheus's HTTP API that every target is up with its
//! role and actor labels, that env steps and learner updates rose, that the policy-lag histogram
//! has samples, and that every query of `deploy/grafana-dashboard.json` is valid and has data.
//!
//! Prometheus must be installed (`deploy/test.sh`, the test command, installs Debian's package):
//! without it this test fails, unless `EXPLORE_SKIP_PROMETHEUS=1` says to skip it.

use super::harness::*;
use std::io::Read;
use std::path::PathBuf;

/// The `prometheus` binary: on PATH or at /usr/bin/prometheus.
fn prometheus_binary() -> Option<PathBuf> {
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|paths| std::env::split_paths(&paths).collect::<Vec<_>>())
        .map(|dir| dir.join("prometheus"))
        .find(|p| p.is_file());
    on_path.or_else(|| Some(PathBuf::from("/usr/bin/prometheus")).filter(|p| p.is_file()))
}

/// Percent-encodes a query-string value.
fn encode(value: &str) -> String {
    value
        .bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// Prometheus's API answer `data`, if it answered with status success.
fn api(port: u16, path: &str) -> Option<serde_json::Value> {
    let (_, body) = http_get(port, path)?;
    let value: serde_json::Value = serde_json::from_str(&body).ok()?;
    (value["status"] == "success").then(|| value["data"].clone())
}

/// An instant query's result vector (an error answer panics: the expression is wrong).
fn query(port: u16, expr: &str) -> Option<Vec<serde_json::Value>> {
    let (_, body) = http_get(port, &format!("/api/v1/query?query={}", encode(expr)))?;
    let value: serde_json::Value = serde_json::from_str(&body).ok()?;
    assert_eq!(value["status"], "success", "Prometheus refused `{expr}`: {body}");
    value["data"]["result"].as_array().cloned()
}

/// The value of the first series of an instant query.
fn scalar(port: u16, expr: &str) -> Option<f64> {
    query(port, expr)?.first()?["value"][1].as_str()?.parse().ok()
}

#[test]
fn prometheus_scrapes_every_process_of_a_run() {
    if prometheus_binary().is_none() {
        if std::env::var("EXPLORE_SKIP_PROMETHEUS").as_deref() == Ok("1") {
            eprintln!("SKIPPED: prometheus is not installed and EXPLORE_SKIP_PROMETHEUS=1");
            return;
        }
        panic!(
            "this test needs the `prometheus` binary on PATH or at /usr/bin/prometheus \
             (apt-get install prometheus; deploy/test.sh installs it); set EXPLORE_SKIP_PROMETHEUS=1 to skip it"
        );
    }
    let _machine = shared();
    let dir = run_dir("metrics");
    // Seven ports, all distinct: gRPC of replay and learner, Prometheus, 4 metrics endpoints.
    let (replay_port, learner_port, prometheus_port, metrics_port) = (0..100)
        .map(|_| (free_port(), free_port(), free_port(), free_port_range(4)))
        .find(|&(a, b, c, m)| {
            let metrics = m..m + 4;
            a != b && b != c && a != c && ![a, b, c].iter().any(|p| metrics.contains(p))
        })
        .expect("distinct free ports");
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend(["learner.episode_budget=100000000".into(), "learner.checkpoint_every_updates=100000".into()]);
    let (prometheus_arg, metrics_arg) = (prometheus_port.to_string(), metrics_port.to_string());
    let extra = ["--prometheus", "--prometheus-port", &prometheus_arg, "--metrics-port", &metrics_arg];
    let mut run = local_sh(&dir, 2, &sets, &[&extra[..], &["--scrape-interval", "1s"]].concat());
    let logs = |name: &str| std::fs::read_to_string(dir.join("logs").join(name)).unwrap_or_default();
    // A probe that fails the test at once if local.sh gave up.
    let mut running = |what: &str| {
        if let Ok(Some(status)) = run.child.try_wait() {
            let mut stderr = String::new();
            run.child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
            panic!(
                "local.sh exited ({status}) while waiting for {what}:\n{stderr}\nprometheus log:\n{}",
                logs("prometheus.log")
            );
        }
    };

    wait_for(60, "Prometheus to be ready", || {
        running("Prometheus");
        (http_get(prometheus_port, "/-/ready")?.0 == 200).then_some(())
    });

    // The run's targets file (written before Prometheus started): replay, learner and 2 actors,
    // with their role and actor labels.
    let targets = json(&dir.join("prometheus-targets.json"));
    let groups = targets.as_array().expect("a file_sd list");
    assert_eq!(groups.len(), 4, "{targets}");
    assert!(std::fs::read_to_string(dir.join("prometheus.yml"))
        .unwrap()
        .contains(&format!("- {}", dir.join("prometheus-targets.json").display())));

    // Every target up, each with its role (and actor id).
    let active = wait_for(120, "4 targets, all up", || {
        running("the targets");
        let data = api(prometheus_port, "/api/v1/targets?state=active")?;
        let active = data["activeTargets"].as_array()?.clone();
        (active.len() == 4 && active.iter().all(|t| t["health"] == "up")).then_some(active)
    });
    let mut roles: Vec<String> = active
        .iter()
        .map(|t| {
            let labels = &t["labels"];
            format!("{}{}", labels["role"].as_str().unwrap(), labels["actor"].as_str().unwrap_or(""))
        })
        .collect();
    roles.sort();
    assert_eq!(roles, ["actor0", "actor1", "learner", "replay"], "{active:?}");

    // The series carry the processes' own labels: role on every process, actor on the actors.
    let started = wait_for(60, "process_start_time_seconds of every process", || {
        let series = query(prometheus_port, "process_start_time_seconds")?;
        (series.len() == 4).then_some(series)
    });
    let mut started_roles: Vec<&str> = started.iter().map(|s| s["metric"]["role"].as_str().unwrap()).collect();
    started_roles.sort();
    assert_eq!(started_roles, ["actor", "actor", "learner", "replay"], "{started:?}");
    let per_actor = query(prometheus_port, "explore_actor_env_steps_total").unwrap();
    let mut actor_ids: Vec<&str> = per_actor.iter().map(|s| s["metric"]["actor"].as_str().unwrap()).collect();
    actor_ids.sort();
    assert_eq!(actor_ids, ["0", "1"], "{per_actor:?}");

    // Env steps and learner updates rose between scrapes.
    for (expr, what) in
        [("sum(explore_actor_env_steps_total)", "env steps"), ("sum(explore_learner_updates_total)", "learner updates")]
    {
        let first = wait_for(120, &format!("{what} above 0"), || {
            running(what);
            scalar(prometheus_port, expr).filter(|v| *v > 0.0)
        });
        wait_for(120, &format!("{what} to rise above {first}"), || {
            running(what);
            scalar(prometheus_port, expr).filter(|v| *v > first)
        });
    }

    // The policy-lag histogram has samples, in buckets.
    wait_for(120, "policy-lag samples", || {
        running("policy lag");
        scalar(prometheus_port, "sum(explore_learner_policy_lag_updates_count)").filter(|v| *v > 0.0)
    });
    let buckets = query(prometheus_port, "explore_learner_policy_lag_updates_bucket").unwrap();
    assert!(buckets.len() > 5, "the policy lag renders as a histogram with buckets: {buckets:?}");
    // Actors acted with learner weights: their weight version and the broadcast latency show it.
    wait_for(120, "actors acting with learner weights", || {
        running("weights");
        scalar(prometheus_port, "min(explore_actor_weight_version)").filter(|v| *v > 0.0)
    });

    // Every dashboard query is valid PromQL with data in this run.
    let dashboard = json(&root().join("deploy/grafana-dashboard.json"));
    assert_eq!(dashboard["templating"]["list"][0]["type"], "datasource", "a Prometheus datasource variable");
    for panel in dashboard["panels"].as_array().unwrap() {
        assert_eq!(panel["datasource"]["uid"], "${datasource}", "{}", panel["title"]);
        for target in panel["targets"].as_array().unwrap() {
            let expr = target["expr"].as_str().unwrap().replace("$__rate_interval", "15s");
            wait_for(60, &format!("data for `{expr}` ({})", panel["title"]), || {
                running("dashboard queries");
                query(prometheus_port, &expr).filter(|result| !result.is_empty())
            });
        }
    }

    // Ctrl-C: local.sh stops every process, Prometheus included.
    let _ = std::process::Command::new("kill").args(["-INT", &run.child.id().to_string()]).status();
    let status = run.child.wait().unwrap();
    let mut stdout = String::new();
    run.child.stdout.take().unwrap().read_to_string(&mut stdout).unwrap();
    assert_eq!(status.code(), Some(130), "local.sh exits 130 after a signal:\n{stdout}");
    assert!(stdout.contains(&format!("http://127.0.0.1:{prometheus_port}")), "local.sh prints Prometheus:\n{stdout}");
    assert!(stdout.contains(&format!("http://127.0.0.1:{metrics_port}/metrics")), "and the ports:\n{stdout}");
    let pids = pids_from(&stdout);
    assert_eq!(pids.len(), 5, "prometheus, replay, learner, 2 actors: {stdout}");
    for pid in pids {
        assert!(!alive(pid), "process {pid} outlived local.sh:\n{stdout}");
    }
    assert!(dir.join("prometheus").is_dir(), "Prometheus's data dir is in the run dir");
    std::fs::remove_dir_all(&dir).ok();
}
