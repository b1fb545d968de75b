//! End-to-end: the real processes, started by `deploy/local.sh`, on a tiny config.
//!
//! Each test has its own run directory, its own loopback ports and (via local.sh) its own
//! iceoryx2 service prefix, so tests can run in parallel, except those that check the machine's
//! iceoryx2 state (shared memory left, dead-node cleanup), which run alone (`harness::exclusive`);
//! every process is stopped, also when a check fails (the `Run` guard kills what is left).

mod chaos;
mod divergence;
mod faults;
mod harness;
mod k8s;
mod keepalive;
mod local_sh;
mod metrics;
mod multihost;
mod system;
