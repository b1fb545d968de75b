//! Who may talk to the run's gRPC servers: a shared token (`authorization: Bearer <token>` on
//! every call) and, optionally, TLS (rustls). [`Transport`] is built once per process from
//! `[run]` and the environment, and makes every server ([`Transport::server`],
//! [`Transport::server_auth`]) and every client channel ([`Transport::channel`]).
//!
//! The rules: a server that listens anywhere but loopback refuses to start without a token
//! ([`Transport::check_listen`]); with a token, a call without it or with another one gets
//! `Unauthenticated` and counts in [`UNAUTHENTICATED_TOTAL`]. Loopback without a token is the
//! one-host default.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use tonic::service::interceptor::InterceptedService;
use tonic::service::Interceptor;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity, Server, ServerTlsConfig};
use tonic::{Request, Status};

use crate::sections::RunSection;

/// The environment variable that may hold the token (a Kubernetes Secret as an env var).
pub const TOKEN_ENV: &str = "EXPLORE_AUTH_TOKEN";
/// Shortest token accepted, characters.
pub const TOKEN_LEN_MIN: usize = 16;
/// Longest token accepted, characters.
pub const TOKEN_LEN_MAX: usize = 4096;
/// Calls refused for a missing or wrong token (counter; the exporter adds the `role` label).
pub const UNAUTHENTICATED_TOTAL: &str = "explore_grpc_unauthenticated_total";

/// A client channel that adds the token to every call.
pub type AuthChannel = InterceptedService<Channel, ClientAuth>;

/// What is wrong with the transport settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct TransportError {
    /// The setting at fault (dotted field or environment variable).
    pub field: String,
    /// What is wrong and what to do.
    pub message: String,
}

fn error(field: &str, message: impl Into<String>) -> TransportError {
    TransportError { field: field.into(), message: message.into() }
}

/// The shared secret. Its `Debug` does not show it.
#[derive(Clone, PartialEq, Eq)]
pub struct Token(Arc<str>);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Token(<{} characters>)", self.0.len())
    }
}

impl Token {
    /// Checks a token's text (surrounding whitespace already trimmed); `source` names where it
    /// came from.
    pub fn new(text: &str, source: &str) -> Result<Self, TransportError> {
        let len = text.chars().count();
        if !(TOKEN_LEN_MIN..=TOKEN_LEN_MAX).contains(&len) {
            return Err(error(
                source,
                format!(
                    "the token must be {TOKEN_LEN_MIN} to {TOKEN_LEN_MAX} characters, got {len} (make one with \
                     `openssl rand -hex 32`)"
                ),
            ));
        }
        if !text.chars().all(|c| c.is_ascii_graphic()) {
            return Err(error(source, "the token must be printable ASCII without spaces"));
        }
        Ok(Self(text.into()))
    }

    fn bearer(&self) -> String {
        format!("Bearer {}", self.0)
    }
}

/// Equal in time independent of where the bytes differ.
fn same_bytes(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The server side's check of every call.
#[derive(Clone)]
pub struct ServerAuth {
    expected: Option<Arc<str>>,
    refused: metrics::Counter,
    refusals: Arc<std::sync::atomic::AtomicU64>,
}

impl Interceptor for ServerAuth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else { return Ok(request) };
        let why = match request.metadata().get("authorization") {
            None => "no token sent",
            Some(value) if same_bytes(value.as_bytes(), expected.as_bytes()) => return Ok(request),
            Some(_) => "wrong token",
        };
        self.refused.increment(1);
        let n = self.refusals.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        // Bounded logging: the first ten, then at powers of two.
        if n <= 10 || n.is_power_of_two() {
            let peer = request.remote_addr().map_or_else(|| "unknown".to_string(), |a| a.to_string());
            tracing::warn!(%peer, why, refusals = n, "refused a gRPC call: unauthenticated");
        }
        Err(Status::unauthenticated(format!(
            "{why}: this server requires the run's shared token (set {TOKEN_ENV} or run.auth_token_file to it)"
        )))
    }
}

/// The client side: adds the token (when there is one) to every call.
#[derive(Clone, Debug)]
pub struct ClientAuth {
    header: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
}

impl Interceptor for ClientAuth {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(header) = &self.header {
            request.metadata_mut().insert("authorization", header.clone());
        }
        Ok(request)
    }
}

/// One process's gRPC transport: token, server TLS, client TLS.
#[derive(Clone, Debug, Default)]
pub struct Transport {
    token: Option<Token>,
    server_tls: Option<ServerTlsConfig>,
    client_tls: Option<ClientTlsConfig>,
    tls_server_name_set: bool,
}

fn read_file(field: &str, path: &str) -> Result<Vec<u8>, TransportError> {
    std::fs::read(Path::new(path)).map_err(|e| error(field, format!("cannot read {path}: {e}")))
}

impl Transport {
    /// From `[run]` and the process's environment ([`TOKEN_ENV`]).
    pub fn from_run(run: &RunSection) -> Result<Self, TransportError> {
        Self::from_parts(run, std::env::var(TOKEN_ENV).ok())
    }

    /// From `[run]` and the value of [`TOKEN_ENV`] (None or empty = unset).
    pub fn from_parts(run: &RunSection, env_token: Option<String>) -> Result<Self, TransportError> {
        let env_token = env_token.filter(|t| !t.trim().is_empty());
        let token = match (env_token, run.auth_token_file.is_empty()) {
            (Some(_), false) => {
                return Err(error(
                    "run.auth_token_file",
                    format!("the token is given twice: by {TOKEN_ENV} and by this file; keep one"),
                ))
            }
            (Some(text), true) => Some(Token::new(text.trim(), TOKEN_ENV)?),
            (None, false) => {
                let bytes = read_file("run.auth_token_file", &run.auth_token_file)?;
                let text = String::from_utf8(bytes)
                    .map_err(|_| error("run.auth_token_file", format!("{} is not UTF-8 text", run.auth_token_file)))?;
                Some(Token::new(text.trim(), "run.auth_token_file")?)
            }
            (None, true) => None,
        };
        let server_tls = if run.tls_cert_file.is_empty() {
            None
        } else {
            let cert = read_file("run.tls_cert_file", &run.tls_cert_file)?;
            let key = read_file("run.tls_key_file", &run.tls_key_file)?;
            Some(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))
        };
        let client_tls = if run.tls_ca_file.is_empty() {
            None
        } else {
            let ca = read_file("run.tls_ca_file", &run.tls_ca_file)?;
            let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
            if !run.tls_server_name.is_empty() {
                config = config.domain_name(run.tls_server_name.clone());
            }
            Some(config)
        };
        Ok(Self { token, server_tls, client_tls, tls_server_name_set: !run.tls_server_name.is_empty() })
    }

    /// Whether a token is set.
    pub fn has_token(&self) -> bool {
        self.token.is_some()
    }

    /// Whether clients connect over TLS.
    pub fn client_tls(&self) -> bool {
        self.client_tls.is_some()
    }

    /// Refuses to listen on `address` (the setting `field`) off loopback without a token.
    pub fn check_listen(&self, field: &str, address: SocketAddr) -> Result<(), TransportError> {
        if address.ip().is_loopback() || self.token.is_some() {
            return Ok(());
        }
        Err(error(
            field,
            format!(
                "{address} is not a loopback address, and off loopback every gRPC server needs the run's shared token \
                 (anyone who can reach it could otherwise insert transitions, read the samples or serve weights): \
                 set {TOKEN_ENV} or run.auth_token_file (make a token with `openssl rand -hex 32`), or listen on \
                 127.0.0.1"
            ),
        ))
    }

    /// A server builder with the keepalives of [`crate::grpc::server`] and, when configured,
    /// TLS.
    pub fn server(&self) -> Result<Server, TransportError> {
        let server = crate::grpc::server();
        match &self.server_tls {
            None => Ok(server),
            Some(tls) => server
                .tls_config(tls.clone())
                .map_err(|e| error("run.tls_cert_file", format!("the TLS certificate or key is not usable: {e}"))),
        }
    }

    /// The check each server wraps its services in.
    pub fn server_auth(&self) -> ServerAuth {
        ServerAuth {
            expected: self.token.as_ref().map(|t| Arc::from(t.bearer())),
            refused: metrics::counter!(UNAUTHENTICATED_TOTAL),
            refusals: Arc::default(),
        }
    }

    /// The token's side of every client call.
    pub fn client_auth(&self) -> ClientAuth {
        ClientAuth {
            header: self.token.as_ref().map(|t| t.bearer().parse().expect("a checked token is a valid header value")),
        }
    }

    /// A client endpoint for `host_port` (http, or https with the client TLS settings) with the
    /// keepalives and a bounded connect time. With TLS, the certificate must name
    /// `run.tls_server_name`, else `server_name` (the DNS name `host_port`'s IP was resolved
    /// from), else `host_port`'s host.
    pub fn endpoint(
        &self,
        host_port: &str,
        server_name: Option<&str>,
        connect_timeout: Duration,
    ) -> Result<Endpoint, TransportError> {
        let scheme = if self.client_tls.is_some() { "https" } else { "http" };
        let url = format!("{scheme}://{host_port}");
        let endpoint = crate::grpc::endpoint(&url, connect_timeout)
            .map_err(|e| error("address", format!("bad address {url}: {e}")))?;
        match &self.client_tls {
            None => Ok(endpoint),
            Some(tls) => endpoint
                .tls_config(match (server_name, self.tls_server_name_set) {
                    (Some(name), false) => tls.clone().domain_name(name),
                    _ => tls.clone(),
                })
                .map_err(|e| error("run.tls_ca_file", format!("the TLS settings are not usable: {e}"))),
        }
    }

    /// A channel to `host_port` that connects on first use, bounds every call by `call_timeout`
    /// and adds the token.
    pub fn lazy_channel(
        &self,
        host_port: &str,
        server_name: Option<&str>,
        call_timeout: Duration,
    ) -> Result<AuthChannel, TransportError> {
        let channel = self.endpoint(host_port, server_name, call_timeout)?.timeout(call_timeout).connect_lazy();
        Ok(InterceptedService::new(channel, self.client_auth()))
    }

    /// Connects to `host_port` within `connect_timeout`; the channel adds the token.
    pub async fn connect(
        &self,
        host_port: &str,
        server_name: Option<&str>,
        connect_timeout: Duration,
    ) -> Result<AuthChannel, String> {
        let endpoint = self.endpoint(host_port, server_name, connect_timeout).map_err(|e| e.to_string())?;
        let channel = tokio::time::timeout(connect_timeout, endpoint.connect())
            .await
            .map_err(|_| format!("connect timed out after {:.1} s", connect_timeout.as_secs_f64()))?
            .map_err(|e| format!("cannot connect: {e}"))?;
        Ok(InterceptedService::new(channel, self.client_auth()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run() -> RunSection {
        RunSection::default()
    }

    #[test]
    fn off_loopback_without_a_token_is_refused_and_loopback_is_not() {
        let none = Transport::from_parts(&run(), None).unwrap();
        assert!(none.check_listen("replay.listen_address", "127.0.0.1:1".parse().unwrap()).is_ok());
        assert!(none.check_listen("replay.listen_address", "[::1]:1".parse().unwrap()).is_ok());
        for off in ["0.0.0.0:50061", "10.1.2.3:50061", "[::]:50061"] {
            let e = none.check_listen("replay.listen_address", off.parse().unwrap()).unwrap_err();
            assert_eq!(e.field, "replay.listen_address");
            assert!(e.message.contains("not a loopback address") && e.message.contains(TOKEN_ENV), "{e}");
        }
        let with = Transport::from_parts(&run(), Some("0123456789abcdef".into())).unwrap();
        assert!(with.check_listen("replay.listen_address", "0.0.0.0:50061".parse().unwrap()).is_ok());
    }

    #[test]
    fn tokens_are_checked_where_they_come_from() {
        let e = Transport::from_parts(&run(), Some("short".into())).unwrap_err();
        assert_eq!(e.field, TOKEN_ENV);
        let e = Transport::from_parts(&run(), Some("0123456789 abcdef".into())).unwrap_err();
        assert!(e.message.contains("printable"), "{e}");
        let dir = std::env::temp_dir().join(format!("explore-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("token");
        std::fs::write(&file, "  0123456789abcdef0123\n").unwrap();
        let from_file = RunSection { auth_token_file: file.display().to_string(), ..run() };
        let t = Transport::from_parts(&from_file, None).unwrap();
        assert_eq!(t.token, Some(Token::new("0123456789abcdef0123", "x").unwrap()));
        let e = Transport::from_parts(&from_file, Some("0123456789abcdef".into())).unwrap_err();
        assert!(e.message.contains("given twice"), "{e}");
        let missing = RunSection { auth_token_file: dir.join("nope").display().to_string(), ..run() };
        let e = Transport::from_parts(&missing, None).unwrap_err();
        assert_eq!(e.field, "run.auth_token_file");
        assert!(e.message.contains("cannot read"), "{e}");
        assert!(!format!("{t:?}").contains("0123456789abcdef"), "Debug shows no token");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_server_check_takes_only_the_same_token() {
        let t = Transport::from_parts(&run(), Some("0123456789abcdef".into())).unwrap();
        let mut server = t.server_auth();
        let mut client = t.client_auth();
        assert!(server.call(client.call(Request::new(())).unwrap()).is_ok());
        let status = server.call(Request::new(())).unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        assert!(status.message().starts_with("no token sent"), "{}", status.message());
        let other = Transport::from_parts(&run(), Some("fedcba9876543210".into())).unwrap();
        let status = server.call(other.client_auth().call(Request::new(())).unwrap()).unwrap_err();
        assert!(status.message().starts_with("wrong token"), "{}", status.message());
        // Without a token configured, the server takes anything.
        let open = Transport::from_parts(&run(), None).unwrap();
        assert!(open.server_auth().call(Request::new(())).is_ok());
    }
}
