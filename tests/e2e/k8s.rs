//! deploy/k8s, checked offline (no cluster): `deploy/k8s/validate.sh` passes (every manifest
//! against the Kubernetes API schemas in strict mode, the kustomization's list); the run file in
//! the ConfigMap loads as a run config, equal to configs/default.toml but for its addresses and
//! `run.actors_max`; and the manifests agree with it and with each other: the containers' ports
//! with the run file's addresses, the Services with the pods they select, the token with the
//! Secret, and the actors' ids (the actors container's own script, run with a fake `actor`) are
//! unique, below `run.actors_max`, with their metrics on the ports the pod declares.
//!
//! validate.sh needs kubernetes-validate (`deploy/test.sh`, the test command, installs it and
//! sets `KUBERNETES_VALIDATE`): without it that test fails, unless
//! `EXPLORE_SKIP_KUBERNETES_VALIDATE=1` says to skip it.

use super::harness::{root, run_dir};
use serde_yaml::Value;
use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

fn k8s_dir() -> PathBuf {
    root().join("deploy/k8s")
}

/// The object in `deploy/k8s/<name>` (each manifest holds one).
fn manifest(name: &str) -> Value {
    let path = k8s_dir().join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_yaml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn text(value: &Value) -> &str {
    value.as_str().unwrap_or("")
}

fn items(value: &Value) -> &[Value] {
    value.as_sequence().map(Vec::as_slice).unwrap_or(&[])
}

/// The ConfigMap explore-run's `run.toml`, from whichever deploy/k8s/configmap*.yaml holds it.
fn run_toml() -> String {
    let mut names: Vec<String> = std::fs::read_dir(k8s_dir())
        .unwrap()
        .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with("configmap") && name.ends_with(".yaml"))
        .collect();
    names.sort();
    let found: Vec<Value> =
        names.iter().map(|name| manifest(name)).filter(|m| m["metadata"]["name"] == "explore-run").collect();
    assert_eq!(found.len(), 1, "one ConfigMap explore-run among deploy/k8s/{names:?}");
    text(&found[0]["data"]["run.toml"]).to_string()
}

/// The run file as the processes load it, with `overrides` (`section.field=value`).
fn run_config(overrides: &[String]) -> run::RunConfig {
    run::RunConfig::parse(&run_toml(), "deploy/k8s/configmap-run.yaml: run.toml", overrides)
        .unwrap_or_else(|e| panic!("the ConfigMap's run.toml does not load: {e}"))
}

/// The port of a `host:port` or `IP:port`.
fn port_of(address: &str) -> u16 {
    let (_, port) = address.rsplit_once(':').unwrap_or_else(|| panic!("no port in \"{address}\""));
    port.parse().unwrap_or_else(|e| panic!("\"{address}\": {e}"))
}

/// An IP:port the process binds, on every interface (a pod's address is not known in advance).
fn bind_port(field: &str, address: &str) -> u16 {
    let socket: SocketAddr = address.parse().unwrap_or_else(|e| panic!("{field} = \"{address}\": {e}"));
    assert!(socket.ip().is_unspecified(), "{field} = \"{address}\" must bind every interface (0.0.0.0) in a pod");
    socket.port()
}

/// The container named `name` of a StatefulSet's pod template.
fn container<'a>(set: &'a Value, name: &str) -> &'a Value {
    items(&set["spec"]["template"]["spec"]["containers"])
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no container {name} in {}", text(&set["metadata"]["name"])))
}

/// The containerPort named `name` of a container.
fn port(container: &Value, name: &str) -> u16 {
    let found = items(&container["ports"]).iter().find(|p| p["name"] == name);
    let found = found.unwrap_or_else(|| panic!("container {} has no port named {name}", text(&container["name"])));
    found["containerPort"].as_u64().expect("a numeric containerPort") as u16
}

/// A container's plain `value` env var.
fn env(container: &Value, name: &str) -> String {
    let found = items(&container["env"]).iter().find(|e| e["name"] == name);
    let found = found.unwrap_or_else(|| panic!("container {} has no env {name}", text(&container["name"])));
    text(&found["value"]).to_string()
}

/// Where a container mounts the volume `volume` (None: it does not).
fn mount_path(container: &Value, volume: &str) -> Option<String> {
    items(&container["volumeMounts"]).iter().find(|m| m["name"] == volume).map(|m| text(&m["mountPath"]).to_string())
}

/// The pod template's volume named `name`.
fn volume<'a>(set: &'a Value, name: &str) -> &'a Value {
    items(&set["spec"]["template"]["spec"]["volumes"])
        .iter()
        .find(|v| v["name"] == name)
        .unwrap_or_else(|| panic!("no volume {name} in {}", text(&set["metadata"]["name"])))
}

/// Whether every label of `selector` is on `labels` with the same value.
fn selects(selector: &Value, labels: &Value) -> bool {
    let selector = selector.as_mapping().expect("a selector map");
    !selector.is_empty() && selector.iter().all(|(key, value)| labels.get(key) == Some(value))
}

/// Kubernetes' IANA_SVC_NAME, the rule for a port's name.
fn valid_port_name(name: &str) -> bool {
    (1..=15).contains(&name.len())
        && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
        && name.chars().any(|c| c.is_ascii_lowercase())
        && !name.starts_with('-')
        && !name.ends_with('-')
        && !name.contains("--")
}

/// kubernetes-validate as validate.sh finds it: `$KUBERNETES_VALIDATE` (validate.sh reports a
/// bad one), PATH, target/test-venv.
fn validator_found() -> bool {
    if std::env::var_os("KUBERNETES_VALIDATE").is_some_and(|v| !v.is_empty()) {
        return true;
    }
    let on_path = std::env::var_os("PATH")
        .is_some_and(|path| std::env::split_paths(&path).any(|dir| dir.join("kubernetes-validate").is_file()));
    on_path || root().join("target/test-venv/bin/kubernetes-validate").is_file()
}

#[test]
fn validate_sh_passes() {
    if !validator_found() {
        if std::env::var("EXPLORE_SKIP_KUBERNETES_VALIDATE").as_deref() == Ok("1") {
            eprintln!("SKIPPED: kubernetes-validate is not installed and EXPLORE_SKIP_KUBERNETES_VALIDATE=1");
            return;
        }
        panic!(
            "this test needs kubernetes-validate (pip install kubernetes-validate; deploy/test.sh installs it into \
             target/test-venv): on PATH or at $KUBERNETES_VALIDATE; set EXPLORE_SKIP_KUBERNETES_VALIDATE=1 to skip it"
        );
    }
    let output = Command::new("bash").arg(k8s_dir().join("validate.sh")).output().expect("bash runs");
    let (stdout, stderr) = (String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    println!("{stdout}");
    eprintln!("{stderr}");
    assert!(output.status.success(), "deploy/k8s/validate.sh failed ({}):\n{stdout}\n{stderr}", output.status);
    assert!(stdout.contains("validate.sh: all checks passed"), "{stdout}");
}

#[test]
fn the_configmaps_run_file_loads() {
    let config = run_config(&[]);
    assert_eq!(config.run.replay_addresses.len(), 1, "one name for every shard: the headless Service");
    assert!(config.actor.metrics_address_for(config.run.actors_max - 1).is_ok(), "the last actor's metrics port");
}

/// Every field but the Kubernetes ones (addresses, actors_max) is configs/default.toml's.
#[test]
fn the_configmaps_run_file_is_the_default_with_its_addresses() {
    let k8s = run_config(&[]);
    let quoted = |s: &str| format!("\"{s}\"");
    let shards: Vec<String> = k8s.run.replay_addresses.iter().map(|a| quoted(a)).collect();
    let sets = [
        format!("run.actors_max={}", k8s.run.actors_max),
        format!("run.replay_addresses=[{}]", shards.join(", ")),
        format!("run.learner_address={}", quoted(&k8s.run.learner_address)),
        format!("actor.metrics_address={}", quoted(&k8s.actor.metrics_address)),
        format!("replay.listen_address={}", quoted(&k8s.replay.listen_address)),
        format!("replay.metrics_address={}", quoted(&k8s.replay.metrics_address)),
        format!("learner.listen_address={}", quoted(&k8s.learner.listen_address)),
        format!("learner.metrics_address={}", quoted(&k8s.learner.metrics_address)),
    ];
    let default = run::RunConfig::load(&root().join("configs/default.toml"), &sets)
        .unwrap_or_else(|e| panic!("configs/default.toml with {sets:?}: {e}"));
    assert_eq!(k8s.run, default.run, "[run]");
    assert_eq!(k8s.actor, default.actor, "[actor]");
    assert_eq!(k8s.replay, default.replay, "[replay]");
    assert_eq!(k8s.learner, default.learner, "[learner]");
    assert_eq!(k8s.agent, default.agent, "[agent]");
    assert_eq!(k8s.noise, default.noise, "[noise]");
    assert_eq!(k8s.sim, default.sim, "the simulator's sections");
}

#[test]
fn the_manifests_agree_with_the_run_file_and_each_other() {
    let config = run_config(&[]);
    let namespace = text(&manifest("kustomization.yaml")["namespace"]).to_string();
    assert_eq!(namespace, "explore");
    let (learner, host) = (manifest("learner.yaml"), manifest("host.yaml"));
    let (learner_service, replay_service) = (manifest("learner-service.yaml"), manifest("replay-service.yaml"));

    // Each headless Service selects its StatefulSet's pods (and not the other's), governs it,
    // and points at ports the pods declare, with the same numbers.
    for (service, set, other) in [(&learner_service, &learner, &host), (&replay_service, &host, &learner)] {
        let name = text(&service["metadata"]["name"]);
        let labels = &set["spec"]["template"]["metadata"]["labels"];
        assert_eq!(service["spec"]["clusterIP"], "None", "{name} is headless");
        assert_eq!(service["spec"]["publishNotReadyAddresses"], false, "{name} lists ready pods only");
        assert!(
            selects(&service["spec"]["selector"], labels),
            "{name} selects {}'s pods",
            text(&set["metadata"]["name"])
        );
        assert!(!selects(&service["spec"]["selector"], &other["spec"]["template"]["metadata"]["labels"]), "{name}");
        assert!(
            selects(&set["spec"]["selector"]["matchLabels"], labels),
            "{}'s selector",
            text(&set["metadata"]["name"])
        );
        assert_eq!(set["spec"]["serviceName"], name, "{name} governs {}", text(&set["metadata"]["name"]));
        for service_port in items(&service["spec"]["ports"]) {
            let target = text(&service_port["targetPort"]);
            let numbers: Vec<u64> = items(&set["spec"]["template"]["spec"]["containers"])
                .iter()
                .flat_map(|c| items(&c["ports"]))
                .filter(|p| p["name"] == target)
                .filter_map(|p| p["containerPort"].as_u64())
                .collect();
            assert_eq!(numbers, [service_port["port"].as_u64().unwrap()], "{name}'s port {target}");
        }
    }
    let grpc_port = |service: &Value| {
        let found = items(&service["spec"]["ports"]).iter().find(|p| p["name"] == "grpc").expect("a grpc port");
        found["port"].as_u64().unwrap() as u16
    };
    let dns = |service: &Value| {
        format!("{}.{namespace}.svc.cluster.local:{}", text(&service["metadata"]["name"]), grpc_port(service))
    };

    // The run file's addresses: the learner reaches every shard through the replay Service, the
    // actors the learner through its Service; the processes bind and serve metrics on the ports
    // their containers declare.
    assert_eq!(config.run.replay_addresses, [dns(&replay_service)]);
    assert_eq!(config.run.learner_address, dns(&learner_service));
    let (replay, actors, learner_c) =
        (container(&host, "replay"), container(&host, "actors"), container(&learner, "learner"));
    assert_eq!(bind_port("replay.listen_address", &config.replay.listen_address), port(replay, "grpc"));
    assert_eq!(bind_port("replay.metrics_address", &config.replay.metrics_address), port(replay, "metrics"));
    assert_eq!(bind_port("learner.listen_address", &config.learner.listen_address), port(learner_c, "grpc"));
    assert_eq!(bind_port("learner.metrics_address", &config.learner.metrics_address), port(learner_c, "metrics"));
    assert_eq!(port_of(&config.run.learner_address), port(learner_c, "grpc"));
    let first = port(actors, "metrics-0");
    assert_eq!(bind_port("actor.metrics_address", &config.actor.metrics_address), first);
    assert_eq!(env(actors, "ACTOR_METRICS_PORT"), first.to_string());

    // Probes: readiness on gRPC, liveness on /metrics, on the declared ports; Prometheus's
    // annotations name the metrics port.
    for (c, set) in [(replay, &host), (learner_c, &learner)] {
        let name = text(&c["name"]);
        assert_eq!(c["readinessProbe"]["tcpSocket"]["port"].as_u64(), Some(port(c, "grpc") as u64), "{name}");
        assert_eq!(c["livenessProbe"]["httpGet"]["port"].as_u64(), Some(port(c, "metrics") as u64), "{name}");
        let annotations = &set["spec"]["template"]["metadata"]["annotations"];
        assert_eq!(annotations["prometheus.io/scrape"], "true", "{name}");
        assert_eq!(annotations["prometheus.io/port"], port(c, "metrics").to_string().as_str(), "{name}");
    }
    assert_eq!(actors["livenessProbe"]["httpGet"]["port"].as_u64(), Some(first as u64));

    // One metrics port per actor, consecutive; every port name is a valid one and every metrics
    // port is one the Prometheus config keeps.
    let per_pod: u32 = env(actors, "ACTORS_PER_POD").parse().expect("ACTORS_PER_POD is a count");
    let actor_ports: Vec<(String, u64)> = items(&actors["ports"])
        .iter()
        .map(|p| (text(&p["name"]).to_string(), p["containerPort"].as_u64().unwrap()))
        .collect();
    let expected: Vec<(String, u64)> =
        (0..per_pod).map(|i| (format!("metrics-{i}"), first as u64 + i as u64)).collect();
    assert_eq!(actor_ports, expected, "the actors container's ports");
    let prometheus = text(&manifest("configmap-prometheus.yaml")["data"]["prometheus.yml"]).to_string();
    assert!(prometheus.contains("regex: metrics(-[0-9]+)?"), "the Prometheus config keeps the metrics* ports");
    for set in [&learner, &host] {
        let mut names = BTreeSet::new();
        for c in items(&set["spec"]["template"]["spec"]["containers"]) {
            for p in items(&c["ports"]) {
                let name = text(&p["name"]);
                assert!(valid_port_name(name), "port name \"{name}\"");
                assert!(names.insert(name.to_string()), "port name {name} twice in a pod");
            }
        }
    }

    // Actor ids: replicas x ACTORS_PER_POD of them fit below run.actors_max.
    let replicas = host["spec"]["replicas"].as_u64().expect("explore-host's replicas") as u32;
    assert!(
        config.run.actors_max >= replicas * per_pod,
        "run.actors_max {} < {replicas} host pods x {per_pod} actors",
        config.run.actors_max
    );

    // The token: every container gets the Secret's key as EXPLORE_AUTH_TOKEN, and the Secret's
    // placeholder is too short to be a token, so nothing runs on it by mistake.
    let secret = manifest("secret.yaml");
    let (secret_name, keys) = (text(&secret["metadata"]["name"]), &secret["stringData"]);
    for set in [&learner, &host] {
        for c in items(&set["spec"]["template"]["spec"]["containers"]) {
            let token = items(&c["env"]).iter().find(|e| e["name"] == "EXPLORE_AUTH_TOKEN");
            let token = token.unwrap_or_else(|| panic!("{} has no EXPLORE_AUTH_TOKEN", text(&c["name"])));
            let reference = &token["valueFrom"]["secretKeyRef"];
            assert_eq!(reference["name"], secret_name, "{}", text(&c["name"]));
            assert!(keys.get(text(&reference["key"])).is_some(), "the Secret has key {}", text(&reference["key"]));
        }
    }
    assert!(text(&keys["token"]).trim().len() < 16, "the Secret's placeholder must not be a usable token");

    // Every container reads the ConfigMap's run.toml and has its run directory on /data.
    let run_toml_path = |set: &Value, c: &Value| {
        assert_eq!(volume(set, "run-config")["configMap"]["name"], "explore-run");
        format!("{}/run.toml", mount_path(c, "run-config").expect("the run-config mount"))
    };
    let learner_args: Vec<&str> = items(&learner_c["command"]).iter().map(text).collect();
    let config_arg = |args: &[&str]| args.iter().position(|a| *a == "--config").map(|i| args[i + 1].to_string());
    assert_eq!(config_arg(learner_args.as_slice()), Some(run_toml_path(&learner, learner_c)));
    assert!(learner_args.contains(&"--resume-if-checkpoint"), "{learner_args:?}");
    let data = mount_path(learner_c, "data").expect("the learner's PVC mount");
    let learner_run_dir = learner_args.iter().position(|a| *a == "--run-dir").map(|i| learner_args[i + 1]);
    assert!(learner_run_dir.is_some_and(|dir| Path::new(dir).starts_with(&data)), "the learner's run dir on its PVC");
    assert_eq!(items(&learner["spec"]["volumeClaimTemplates"])[0]["metadata"]["name"], "data");
    let replay_args: Vec<&str> = items(&replay["command"]).iter().map(text).collect();
    assert_eq!(config_arg(replay_args.as_slice()), Some(run_toml_path(&host, replay)));

    // Host pods: one per node, one process namespace, replay and actors on the same shared memory.
    let pod = &host["spec"]["template"]["spec"];
    assert_eq!(pod["shareProcessNamespace"], true);
    let anti = &items(&pod["affinity"]["podAntiAffinity"]["requiredDuringSchedulingIgnoredDuringExecution"])[0];
    assert_eq!(anti["topologyKey"], "kubernetes.io/hostname");
    assert!(selects(&anti["labelSelector"]["matchLabels"], &host["spec"]["template"]["metadata"]["labels"]));
    for (name, path, memory) in
        [("shm", "/dev/shm", true), ("iceoryx2", "/tmp/iceoryx2", true), ("data", "/data", false)]
    {
        for c in [replay, actors] {
            assert_eq!(mount_path(c, name).as_deref(), Some(path), "{} mounts {name}", text(&c["name"]));
        }
        assert_eq!(volume(&host, name)["emptyDir"]["medium"] == "Memory", memory, "volume {name}");
    }

    // The actors container's own script, with a fake `actor` that writes its arguments: ids
    // unique across pods and below run.actors_max, each pod's metrics on its declared ports,
    // the run file the mounted one.
    let command: Vec<&str> = items(&actors["command"]).iter().map(text).collect();
    assert_eq!(command.len(), 3, "the actors container runs bash -c SCRIPT");
    assert_eq!(command[..2], ["bash", "-c"]);
    let script = command[2];
    let dir = run_dir("k8s-actors");
    let fake = dir.join("bin");
    std::fs::create_dir_all(&fake).unwrap();
    std::fs::write(fake.join("actor"), "#!/usr/bin/env bash\nprintf '%s\\n' \"$@\" > \"$FAKE_OUT/args-$$\"\nsleep 2\n")
        .unwrap();
    std::fs::set_permissions(fake.join("actor"), std::fs::Permissions::from_mode(0o755)).unwrap();
    let mut ids = BTreeSet::new();
    for ordinal in 0..replicas {
        let out = dir.join(format!("pod-{ordinal}"));
        std::fs::create_dir_all(&out).unwrap();
        let path = format!("{}:{}", fake.display(), std::env::var("PATH").unwrap_or_default());
        let output = Command::new("bash")
            .args(["-c", script, "actors"])
            .env("PATH", path)
            .env("FAKE_OUT", &out)
            .env("POD_NAME", format!("explore-host-{ordinal}"))
            .env("ACTORS_PER_POD", per_pod.to_string())
            .env("ACTOR_METRICS_PORT", first.to_string())
            .output()
            .expect("bash runs");
        let said = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
        assert!(output.status.success(), "the actors script of pod {ordinal}: {}:\n{said}", output.status);
        let mut ports = BTreeSet::new();
        for entry in std::fs::read_dir(&out).unwrap() {
            let args_text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
            let args: Vec<&str> = args_text.lines().collect();
            let after = |flag: &str| args.iter().position(|a| *a == flag).map(|i| args[i + 1]).expect(flag);
            assert_eq!(after("--config"), run_toml_path(&host, actors));
            let id: u32 = after("--actor-id").parse().unwrap();
            let sets: Vec<String> = args.windows(2).filter(|w| w[0] == "--set").map(|w| w[1].to_string()).collect();
            let pod_config = run_config(&sets);
            assert!(id < pod_config.run.actors_max, "actor id {id} of pod {ordinal} >= run.actors_max");
            assert!(ids.insert(id), "actor id {id} twice");
            let metrics = pod_config.actor.metrics_address_for(id).unwrap_or_else(|e| panic!("actor {id}: {e}"));
            ports.insert(metrics.expect("actor metrics on").port() as u64);
        }
        let declared: BTreeSet<u64> = actor_ports.iter().map(|(_, p)| *p).collect();
        assert_eq!(ports, declared, "pod {ordinal}'s actors serve metrics on its declared ports");
    }
    assert_eq!(ids.len() as u32, replicas * per_pod);
    std::fs::remove_dir_all(&dir).ok();
}
