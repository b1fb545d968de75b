//! The Prometheus contract every process shares: the exporter install (an HTTP listener serving
//! the text format on any path, `/metrics` included), the global `role` label (`actor`, `replay`,
//! `learner`) and, on actors, the `actor` label (the actor id), explicit histogram buckets, and
//! `process_start_time_seconds` and `explore_process_restarts` (how often a supervisor restarted
//! this process: `EXPLORE_RESTARTS`, set by `deploy/local.sh`).
//!
//! Each process crate names and describes its own metrics (`actor::metrics`, `replay::metrics`,
//! `learner::metrics`); the names follow Prometheus practice: an `explore_<role>_` prefix, base
//! units (`_seconds`, `_ratio`), `_total` on counters.
//!
//! Metric handles are registered once, after [`install`]; without an installed exporter (metrics
//! off, or a library used in tests) every handle is a no-op.

use std::net::SocketAddr;
use std::time::{SystemTime, UNIX_EPOCH};

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder};

/// Wall-clock time the process started (when the exporter was installed), Unix seconds. A
/// process restart shows as a change: `changes(process_start_time_seconds[1h])`.
pub const PROCESS_START_TIME_SECONDS: &str = "process_start_time_seconds";

/// How many times a supervisor (`deploy/local.sh`) has restarted this process, from
/// [`RESTARTS_ENV`] at install time (0 when unset). One series per process, with its usual labels.
pub const PROCESS_RESTARTS: &str = "explore_process_restarts";

/// The environment variable a supervisor sets to the restart count of the process it starts.
pub const RESTARTS_ENV: &str = "EXPLORE_RESTARTS";

/// Buckets of latency-like durations, seconds (100 us to 10 s).
pub const DURATION_BUCKETS_S: &[f64] =
    &[0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

/// Buckets of a fraction in [0, 1] (coverage).
pub const RATIO_BUCKETS: &[f64] = &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.99, 1.0];

/// The process kind: the value of the global `role` label.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// An env-actor process.
    Actor,
    /// The replay server.
    Replay,
    /// The learner.
    Learner,
}

impl Role {
    /// The label value.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Actor => "actor",
            Role::Replay => "replay",
            Role::Learner => "learner",
        }
    }
}

/// Why the exporter could not be installed.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// The listener could not bind (port in use, address not local) or the recorder was
    /// already installed.
    #[error("metrics exporter on {field} = {address}: {message}")]
    Install {
        /// The config field the address came from.
        field: String,
        /// The address.
        address: SocketAddr,
        /// The exporter's reason.
        message: String,
    },
}

/// What to install: where to listen, the labels on every series, and the histogram buckets.
#[derive(Debug, Clone)]
pub struct ExporterSpec {
    /// Listen address of the HTTP endpoint.
    pub address: SocketAddr,
    /// The config field that named it (for errors).
    pub field: String,
    /// The `role` label.
    pub role: Role,
    /// More global labels (an actor's `actor` id).
    pub labels: Vec<(String, String)>,
    /// Histograms rendered as Prometheus histograms, with their upper bounds. A histogram not
    /// listed here would render as a summary, which Prometheus cannot aggregate across processes.
    pub buckets: Vec<(&'static str, &'static [f64])>,
}

/// The restart count in [`RESTARTS_ENV`]'s value: 0 when unset, else a non-negative integer.
pub fn restarts_from(value: Option<&str>) -> Result<u64, String> {
    match value {
        None => Ok(0),
        Some(text) => text
            .trim()
            .parse::<u64>()
            .map_err(|_| format!("{RESTARTS_ENV} must be a non-negative integer, got '{text}'")),
    }
}

/// Installs the process-wide recorder and its HTTP listener (on its own thread when no tokio
/// runtime is current, as in the actor), and sets `process_start_time_seconds` and
/// `explore_process_restarts` (from [`RESTARTS_ENV`]; a value that is not a count is reported on
/// stderr and read as 0, so a bad variable never stops a process). Fails if the address cannot
/// be bound or a recorder is already installed.
pub fn install(spec: &ExporterSpec) -> Result<(), MetricsError> {
    let error = |message: String| MetricsError::Install { field: spec.field.clone(), address: spec.address, message };
    let mut builder =
        PrometheusBuilder::new().with_http_listener(spec.address).add_global_label("role", spec.role.as_str());
    for (key, value) in &spec.labels {
        builder = builder.add_global_label(key, value);
    }
    for (name, buckets) in &spec.buckets {
        builder = builder
            .set_buckets_for_metric(Matcher::Full((*name).to_string()), buckets)
            .map_err(|e| error(e.to_string()))?;
    }
    builder.install().map_err(|e| error(e.to_string()))?;
    metrics::describe_gauge!(
        PROCESS_START_TIME_SECONDS,
        metrics::Unit::Seconds,
        "Start time of the process since the Unix epoch, seconds."
    );
    let now_s = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    metrics::gauge!(PROCESS_START_TIME_SECONDS).set(now_s);
    metrics::describe_gauge!(
        PROCESS_RESTARTS,
        metrics::Unit::Count,
        "Times the supervisor (deploy/local.sh) restarted this process; from EXPLORE_RESTARTS at start."
    );
    let value = std::env::var(RESTARTS_ENV).ok();
    let restarts = restarts_from(value.as_deref()).unwrap_or_else(|message| {
        eprintln!("warning: {message}; explore_process_restarts reads 0");
        0
    });
    metrics::gauge!(PROCESS_RESTARTS).set(restarts as f64);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sections::{ActorSection, LearnerSection, ReplaySection};

    #[test]
    fn metrics_addresses_are_off_by_default_and_checked_when_set() {
        assert_eq!(ActorSection::default().metrics_address_for(3), Ok(None));
        assert_eq!(ReplaySection::default().metrics_socket(), Ok(None));
        assert_eq!(LearnerSection::default().metrics_socket(), Ok(None));

        let actor = ActorSection { metrics_address: "127.0.0.1:9402".into(), ..Default::default() };
        assert!(actor.validate().is_ok());
        assert_eq!(actor.metrics_address_for(0), Ok(Some("127.0.0.1:9402".parse().unwrap())));
        assert_eq!(actor.metrics_address_for(3), Ok(Some("127.0.0.1:9405".parse().unwrap())));

        for bad in ["localhost:9400", "127.0.0.1", "127.0.0.1:0", "127.0.0.1:70000"] {
            let actor = ActorSection { metrics_address: bad.into(), ..Default::default() };
            let error = actor.validate().unwrap_err();
            assert_eq!(error.field, "actor.metrics_address", "{bad}");
            assert!(error.message.contains(bad) && error.message.contains("empty (metrics off)"), "{error}");
            let replay = ReplaySection { metrics_address: bad.into(), ..Default::default() };
            assert_eq!(replay.validate().unwrap_err().field, "replay.metrics_address");
            let learner = LearnerSection { metrics_address: bad.into(), ..Default::default() };
            assert_eq!(learner.validate().unwrap_err().field, "learner.metrics_address");
        }

        let top = ActorSection { metrics_address: "127.0.0.1:65534".into(), ..Default::default() };
        assert!(top.metrics_address_for(1).is_ok());
        let error = top.metrics_address_for(2).unwrap_err();
        assert!(error.message.contains("passes 65535"), "{error}");
    }

    #[test]
    fn the_restart_count_comes_from_the_variable_and_a_bad_one_is_named() {
        assert_eq!(restarts_from(None), Ok(0));
        assert_eq!(restarts_from(Some("0")), Ok(0));
        assert_eq!(restarts_from(Some("3")), Ok(3));
        assert_eq!(restarts_from(Some(" 7\n")), Ok(7));
        for bad in ["", "x", "-1", "1.5"] {
            let message = restarts_from(Some(bad)).unwrap_err();
            assert!(message.contains(RESTARTS_ENV) && message.contains(&format!("'{bad}'")), "{message}");
        }
    }

    #[test]
    fn a_port_in_use_fails_the_install_with_the_field_and_address() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let address = taken.local_addr().unwrap();
        let spec = ExporterSpec {
            address,
            field: "replay.metrics_address".into(),
            role: Role::Replay,
            labels: Vec::new(),
            buckets: vec![("explore_test_seconds", DURATION_BUCKETS_S)],
        };
        let error = install(&spec).unwrap_err().to_string();
        assert!(error.contains("replay.metrics_address") && error.contains(&address.to_string()), "{error}");
    }
}
