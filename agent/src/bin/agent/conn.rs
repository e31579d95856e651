//! How a subcommand reaches its env: the connection flags every env-facing command shares.

use std::path::PathBuf;
use std::time::Duration;

use agent::env::{ClientConfig, DEFAULT_ENDPOINT};
use clap::{Args, FromArgMatches};

/// How to reach an env.
#[derive(Args, Clone)]
pub struct Conn {
    /// The env's key prefix, as given to `envserver serve --key`.
    #[arg(long, default_value = "rlenv/mock")]
    pub env: String,
    /// Zenoh endpoint(s) to connect to (default tcp/127.0.0.1:7447 unless --zenoh-config is given).
    #[arg(long)]
    pub connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) replacing the default peer-on-loopback one.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Client id (liveliness key chunk); random when absent.
    #[arg(long)]
    pub client_id: Option<String>,
    /// Seconds to wait for the env server to appear.
    #[arg(long, default_value_t = 10.0)]
    pub connect_timeout: f64,
}

impl Default for Conn {
    /// The flags' own defaults, so they are written once, on the fields.
    fn default() -> Self {
        let cmd = Conn::augment_args(clap::Command::new("conn"));
        Conn::from_arg_matches(&cmd.get_matches_from(["conn"])).expect("the flags' defaults parse")
    }
}

impl Conn {
    /// The client settings these flags give.
    pub fn config(&self) -> ClientConfig {
        let connect = match (self.connect.is_empty(), &self.zenoh_config) {
            (true, None) => vec![DEFAULT_ENDPOINT.to_owned()],
            _ => self.connect.clone(),
        };
        ClientConfig {
            connect,
            zenoh_config: self.zenoh_config.clone(),
            client_id: self.client_id.clone(),
            connect_timeout: Duration::from_secs_f64(self.connect_timeout),
            ..ClientConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_the_flags_defaults() {
        let c = Conn::default();
        assert_eq!(c.env, "rlenv/mock");
        assert!(c.connect.is_empty() && c.zenoh_config.is_none() && c.client_id.is_none());
        assert_eq!(c.connect_timeout, 10.0);
        assert_eq!(c.config().connect, vec![DEFAULT_ENDPOINT.to_owned()]);
    }
}
