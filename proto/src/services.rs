//! The run's iceoryx2 services: names and builders, with limits sized from the actor count.

use crate::records::{EpisodeSummary, InsertGate, Transition};
use iceoryx2::prelude::*;

/// Name of the transition pub-sub service of a run.
pub fn transitions_name(prefix: &str) -> String {
    format!("{prefix}/transitions")
}
/// Name of the episode-summary pub-sub service of a run.
pub fn episodes_name(prefix: &str) -> String {
    format!("{prefix}/episodes")
}
/// Name of the event service that wakes the replay server.
pub fn wake_name(prefix: &str) -> String {
    format!("{prefix}/wake")
}

/// Name of the insert-gate pub-sub service (replay to its actors) of a run.
pub fn gate_name(prefix: &str) -> String {
    format!("{prefix}/gate")
}

/// The service limits, derived from the largest actor count.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Largest number of actor processes.
    pub actors_max: usize,
    /// Samples buffered per subscriber.
    pub subscriber_buffer: usize,
}

impl Limits {
    fn publishers(&self) -> usize {
        self.actors_max + 1
    }
    fn nodes(&self) -> usize {
        self.actors_max + 4
    }
}

/// Errors opening a service, with its name.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 service `{service}`: {message}")]
pub struct ServiceError {
    /// The service name.
    pub service: String,
    /// What failed.
    pub message: String,
}

fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    name.try_into().map_err(|e| ServiceError { service: name.into(), message: format!("bad name: {e:?}") })
}

/// Opens (or creates) the transition service: slices of [`Transition`].
pub fn transitions(
    node: &Node<ipc::Service>,
    prefix: &str,
    limits: Limits,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [Transition], ()>, ServiceError>
{
    let name = transitions_name(prefix);
    node.service_builder(&service_name(&name)?)
        .publish_subscribe::<[Transition]>()
        .max_publishers(limits.publishers())
        .max_subscribers(2)
        .max_nodes(limits.nodes())
        .subscriber_max_buffer_size(limits.subscriber_buffer)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ServiceError { service: name, message: format!("{e:?}") })
}

/// Opens (or creates) the episode-summary service.
pub fn episodes(
    node: &Node<ipc::Service>,
    prefix: &str,
    limits: Limits,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, EpisodeSummary, ()>,
    ServiceError,
> {
    let name = episodes_name(prefix);
    node.service_builder(&service_name(&name)?)
        .publish_subscribe::<EpisodeSummary>()
        .max_publishers(limits.publishers())
        .max_subscribers(2)
        .max_nodes(limits.nodes())
        .subscriber_max_buffer_size(limits.subscriber_buffer.max(64))
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ServiceError { service: name, message: format!("{e:?}") })
}

/// Opens (or creates) the wake-up event service.
pub fn wake(
    node: &Node<ipc::Service>,
    prefix: &str,
    limits: Limits,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, ServiceError> {
    let name = wake_name(prefix);
    node.service_builder(&service_name(&name)?)
        .event()
        .max_notifiers(limits.publishers())
        .max_listeners(2)
        .max_nodes(limits.nodes())
        .open_or_create()
        .map_err(|e| ServiceError { service: name, message: format!("{e:?}") })
}

/// Opens (or creates) the insert-gate service: the replay server publishes its
/// [`InsertGate`] (on every change and at least every 50 ms), each actor subscribes and reads the
/// newest. No history: a new actor steps until the next gate comes (at most 50 ms), and a
/// SIGKILLed replay server leaves no sample its dead-node cleanup would have to wait for.
pub fn gate(
    node: &Node<ipc::Service>,
    prefix: &str,
    limits: Limits,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, InsertGate, ()>, ServiceError>
{
    let name = gate_name(prefix);
    node.service_builder(&service_name(&name)?)
        .publish_subscribe::<InsertGate>()
        // A restarted replay server may open its port before the old one's is cleaned.
        .max_publishers(2)
        .max_subscribers(limits.publishers())
        .max_nodes(limits.nodes())
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ServiceError { service: name, message: format!("{e:?}") })
}
