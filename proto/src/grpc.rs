//! The gRPC transport settings every process shares: HTTP/2 keepalive pings on every client
//! channel and server, so that a half-open peer (killed without a FIN, a cut link) is noticed
//! within [`KEEPALIVE_INTERVAL`] + [`KEEPALIVE_TIMEOUT`] (4 s) and the stream reconnects, instead
//! of waiting on silence.

use std::time::Duration;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Endpoint, Server};

/// Period of the HTTP/2 PING frames, also while no stream is open.
pub const KEEPALIVE_INTERVAL: Duration = Duration::from_secs(1);
/// How long a PING may go unanswered before the connection is closed.
pub const KEEPALIVE_TIMEOUT: Duration = Duration::from_secs(3);
/// TCP keepalive of the sockets (the kernel's probes, below HTTP/2).
pub const TCP_KEEPALIVE: Duration = Duration::from_secs(5);

/// A client endpoint for `url` with the keepalives and a bounded connect time.
pub fn endpoint(url: &str, connect_timeout: Duration) -> Result<Endpoint, tonic::transport::Error> {
    Ok(Endpoint::from_shared(url.to_string())?
        .connect_timeout(connect_timeout)
        .http2_keep_alive_interval(KEEPALIVE_INTERVAL)
        .keep_alive_timeout(KEEPALIVE_TIMEOUT)
        .keep_alive_while_idle(true)
        .tcp_keepalive(Some(TCP_KEEPALIVE)))
}

/// The accepted sockets of a server on `listener`: TCP_NODELAY (no Nagle: a small frame after a
/// large one is not held for the peer's delayed ACK, measured as 43-165 ms stalls in the weight
/// broadcast) and the TCP keepalive. The server builder's own `tcp_nodelay` / `tcp_keepalive` do
/// not reach a listener passed in.
pub fn incoming(listener: tokio::net::TcpListener) -> TcpIncoming {
    TcpIncoming::from(listener).with_nodelay(Some(true)).with_keepalive(Some(TCP_KEEPALIVE))
}

/// A server builder with the keepalives (serve it on [`incoming`]).
pub fn server() -> Server {
    Server::builder()
        .http2_keepalive_interval(Some(KEEPALIVE_INTERVAL))
        .http2_keepalive_timeout(Some(KEEPALIVE_TIMEOUT))
        .tcp_keepalive(Some(TCP_KEEPALIVE))
        .tcp_nodelay(true)
}
