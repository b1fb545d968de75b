//! The shared-memory receive side: one dedicated std thread owning the iceoryx2 node, a
//! subscriber on the transition and episode services and a listener on the wake event in a
//! WaitSet, so the loop sleeps until an actor notifies (or the wait times out).

use crate::error::ReplayError;
use crate::store::ReplayStore;
use iceoryx2::prelude::*;
use proto::sections::{ReplaySection, RunSection};
use proto::services::{self, Limits};
use std::sync::mpsc::SyncSender;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The receive loop's longest wait while the gate holds the actors.
const GATE_HOLD_WAIT: Duration = Duration::from_millis(2);

/// The gate is published at least this often (the actors' staleness check,
/// `proto::records::GATE_STALE`, is far longer).
const GATE_HEARTBEAT: Duration = Duration::from_millis(50);

/// How often dead nodes' ports (a SIGKILLed actor's) are cleaned, seconds.
const CLEANUP_PERIOD: Duration = Duration::from_secs(1);

fn ice(what: &str, e: impl std::fmt::Debug) -> ReplayError {
    ReplayError::Iceoryx(format!("{what}: {e:?}"))
}

/// Starts the receive thread on `run.service_prefix`, inserting into `store` until
/// `store.shutdown()`; returns once its ports exist (or with the error that stopped it).
pub fn spawn(store: Arc<ReplayStore>, run: &RunSection, replay: &ReplaySection) -> Result<JoinHandle<()>, ReplayError> {
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
    let run = run.clone();
    let replay = replay.clone();
    let handle = std::thread::Builder::new()
        .name("replay-receive".into())
        .spawn(move || {
            if let Err(e) = receive_loop(&store, &run, &replay, &ready_tx) {
                // Either the set-up failed (reported through `ready`) or the loop broke.
                let _ = ready_tx.try_send(Err(e.clone()));
                tracing::error!(error = %e, "receive thread stopped");
            }
        })
        .map_err(|e| ReplayError::Io(format!("spawn receive thread: {e}")))?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e)
        }
        Err(_) => {
            let _ = handle.join();
            Err(ReplayError::Iceoryx("receive thread ended before its ports were ready".into()))
        }
    }
}

fn receive_loop(
    store: &ReplayStore,
    run: &RunSection,
    replay: &ReplaySection,
    ready: &SyncSender<Result<(), ReplayError>>,
) -> Result<(), ReplayError> {
    // Signals are the tokio side's: iceoryx2 installs no handler of its own.
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ice("create node", e))?;
    let limits = Limits { actors_max: run.actors_max as usize, subscriber_buffer: replay.subscriber_buffer as usize };
    let prefix = run.service_prefix.as_str();
    let transitions = services::transitions(&node, prefix, limits).map_err(|e| ReplayError::Iceoryx(e.to_string()))?;
    let episodes = services::episodes(&node, prefix, limits).map_err(|e| ReplayError::Iceoryx(e.to_string()))?;
    let wake = services::wake(&node, prefix, limits).map_err(|e| ReplayError::Iceoryx(e.to_string()))?;
    let transition_subscriber =
        transitions.subscriber_builder().create().map_err(|e| ice("transition subscriber", e))?;
    let episode_subscriber = episodes.subscriber_builder().create().map_err(|e| ice("episode subscriber", e))?;
    let listener = wake.listener_builder().create().map_err(|e| ice("wake listener", e))?;
    let gate = services::gate(&node, prefix, limits).map_err(|e| ReplayError::Iceoryx(e.to_string()))?;
    let gate_publisher = gate.publisher_builder().create().map_err(|e| ice("gate publisher", e))?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ice("create waitset", e))?;
    let guard = waitset.attach_notification(&listener).map_err(|e| ice("attach wake listener", e))?;
    let _ = ready.try_send(Ok(()));

    // Bound of one drain pass: every publisher's full buffer (publishers = actors + 1).
    let drain_max = replay.subscriber_buffer as usize * (run.actors_max as usize + 1);
    // Bound of one wait: `replay.wait_timeout_ms`.
    let wait_timeout = Duration::from_millis(replay.wait_timeout_ms);
    // While the gate holds the actors nothing wakes this loop but the timeout, and the gate must
    // open soon after the learner samples: a short wait then.
    let gate_wait = wait_timeout.min(GATE_HOLD_WAIT);
    let mut last_gate: Option<proto::records::InsertGate> = None;
    let mut last_gate_sent = Instant::now();
    let mut last_cleanup = Instant::now();
    let mut busy = false;
    while !store.is_shutdown() {
        let holding = last_gate.is_some_and(|g| g.holds());
        if !busy {
            let result = waitset.wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&guard) {
                        // Consume the pending wake-ups; the data comes from the subscribers.
                        if let Err(e) = listener.try_wait(|_| {}) {
                            tracing::warn!(error = ?e, "wake listener");
                        }
                    }
                    CallbackProgression::Continue
                },
                if holding { gate_wait } else { wait_timeout },
            );
            if let Err(e) = result {
                tracing::warn!(error = ?e, "waitset wait failed");
                std::thread::sleep(wait_timeout);
            }
        }
        // Drain both subscribers on every wake-up and on every timeout (a missed notification
        // costs at most one wait).
        let mut drained = 0;
        while drained < drain_max {
            match transition_subscriber.receive() {
                Ok(Some(sample)) => {
                    store.insert(sample.payload());
                    drained += 1;
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "transition receive");
                    break;
                }
            }
        }
        let mut drained_episodes = 0;
        while drained_episodes < drain_max {
            match episode_subscriber.receive() {
                Ok(Some(sample)) => {
                    if !store.insert_episode(sample.payload()) {
                        tracing::debug!("episode summary rejected");
                    }
                    drained_episodes += 1;
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "episode receive");
                    break;
                }
            }
        }
        busy = drained >= drain_max || drained_episodes >= drain_max;
        // The gate when it opens or closes, and every GATE_HEARTBEAT (an actor takes a gate it
        // has not heard for a while as a replay server gone, and goes on).
        let now = store.gate();
        let changed = last_gate.is_none_or(|g| g.holds() != now.holds());
        if changed || last_gate_sent.elapsed() >= GATE_HEARTBEAT {
            if let Err(e) = gate_publisher.send_copy(now) {
                tracing::warn!(error = ?e, "gate publish");
            }
            last_gate_sent = Instant::now();
            if changed {
                tracing::debug!(
                    holds = now.holds(),
                    inserts = now.inserts_total,
                    allowed = now.inserts_allowed,
                    "insert gate"
                );
            }
        }
        last_gate = Some(now);
        if last_cleanup.elapsed() >= CLEANUP_PERIOD {
            let cleanup = node.try_cleanup_dead_nodes();
            if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
                tracing::info!(
                    cleaned = cleanup.cleanups,
                    failed = cleanup.failed_cleanups,
                    "cleaned dead iceoryx2 nodes"
                );
            }
            last_cleanup = Instant::now();
        }
    }
    // Ports, services and the node drop here (in reverse order), removing this process's
    // shared memory.
    drop(guard);
    Ok(())
}
