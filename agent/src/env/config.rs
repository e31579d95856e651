//! How a client reaches its env: Zenoh endpoints, configuration, retries.

use std::path::PathBuf;
use std::time::Duration;

use super::error::EnvError;

/// The project's default Zenoh configuration (peer mode on loopback, short transport lease);
/// `schemas/zenoh/peer-loopback.json5` is its one normative copy.
pub const DEFAULT_ZENOH_CONFIG: &str = include_str!("../../../schemas/zenoh/peer-loopback.json5");

/// The endpoint an env server listens on unless told otherwise.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Options of a [`super::ZenohEnv`].
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Endpoints to connect to (env servers in peer mode, or a Zenoh router).
    pub connect: Vec<String>,
    /// Endpoints to listen on (rarely needed by a client).
    pub listen: Vec<String>,
    /// A Zenoh configuration file replacing the default (TLS, access control, router mode).
    pub zenoh_config: Option<PathBuf>,
    /// The client id (liveliness key chunk); a random `agent-<hex>` when `None`.
    pub client_id: Option<String>,
    /// Retries of a request that got no reply (same `rid` / `(episode, t)`, so safe).
    pub retries: u32,
    /// How long to wait for the server's liveliness token when connecting.
    pub connect_timeout: Duration,
    /// Deadline of requests that do not move the env (spec, status, acquire, render, release).
    pub control_timeout: Duration,
    /// Added to the spec's reset/step timeouts before the client gives up on a reply.
    pub grace: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            connect: vec![DEFAULT_ENDPOINT.to_owned()],
            listen: Vec::new(),
            zenoh_config: None,
            client_id: None,
            retries: 2,
            connect_timeout: Duration::from_secs(10),
            control_timeout: Duration::from_secs(5),
            grace: Duration::from_secs(2),
        }
    }
}

impl ClientConfig {
    /// The Zenoh configuration: the file if given, else the default, with endpoints inserted.
    pub fn zenoh(&self) -> Result<zenoh::Config, EnvError> {
        let text = match &self.zenoh_config {
            Some(path) => std::fs::read_to_string(path)
                .map_err(|e| EnvError::Config(format!("cannot read Zenoh config {}: {e}", path.display())))?,
            None => DEFAULT_ZENOH_CONFIG.to_owned(),
        };
        let mut config =
            zenoh::Config::from_json5(&text).map_err(|e| EnvError::Config(format!("bad Zenoh config: {e}")))?;
        let custom = self.zenoh_config.is_some();
        for (key, endpoints) in [("connect/endpoints", &self.connect), ("listen/endpoints", &self.listen)] {
            endpoints.iter().try_for_each(|e| check_endpoint(e).map_err(EnvError::Config))?;
            if !custom || !endpoints.is_empty() {
                let json = serde_json::to_string(endpoints).expect("strings serialise");
                config
                    .insert_json5(key, &json)
                    .map_err(|e| EnvError::Config(format!("bad endpoint in {endpoints:?}: {e}")))?;
            }
        }
        Ok(config)
    }
}

/// Protocols of Zenoh endpoints whose address is `HOST:PORT`.
const HOST_PORT: [&str; 5] = ["tcp", "tls", "udp", "quic", "ws"];
/// Every protocol name Zenoh knows (its link crates), whether or not this build includes it.
const PROTOCOLS: [&str; 10] =
    ["tcp", "tls", "udp", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock", "unixsock-seqpacket"];

/// Checks one endpoint's form, so that a typo is one line instead of Zenoh's parser message.
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let example = "like tcp/127.0.0.1:7447";
    let bare = endpoint.split(['?', '#']).next().unwrap_or_default();
    let Some((protocol, address)) = bare.split_once('/') else {
        return Err(format!("endpoint {endpoint:?} is not PROTOCOL/ADDRESS: write one {example}"));
    };
    if !PROTOCOLS.contains(&protocol) {
        return Err(format!(
            "endpoint {endpoint:?}: Zenoh has no protocol {protocol:?}; use one of {}",
            PROTOCOLS.join(", ")
        ));
    }
    if HOST_PORT.contains(&protocol) {
        let Some((host, port)) = address.rsplit_once(':') else {
            return Err(format!("endpoint {endpoint:?} has no port: write {protocol}/HOST:PORT, {example}"));
        };
        if host.is_empty() || port.parse::<u16>().is_err() {
            return Err(format!("endpoint {endpoint:?}: {port:?} is not a port from 0 to 65535 after a host: write {protocol}/HOST:PORT, {example}"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::check_endpoint;

    #[test]
    fn endpoints_are_checked_for_their_form() {
        for ok in
            ["tcp/127.0.0.1:7447", "tls/host.example:7447", "tcp/[::1]:0", "unixsock-stream//tmp/s", "tcp/a:1?x=y"]
        {
            assert_eq!(check_endpoint(ok), Ok(()), "{ok}");
        }
        let err = |e: &str| check_endpoint(e).unwrap_err();
        assert!(err("foo").contains("is not PROTOCOL/ADDRESS"));
        assert!(err("bogus/1.2.3.4:5").contains("no protocol \"bogus\""));
        assert!(err("tcp/127.0.0.1").contains("has no port"));
        assert!(err("tcp/127.0.0.1:notaport").contains("\"notaport\" is not a port"));
        assert!(err("tcp/127.0.0.1:70000").contains("is not a port"));
    }
}
