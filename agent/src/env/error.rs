//! Typed errors: one variant per protocol error code, plus the client's own failures.

use serde::{Deserialize, Serialize};

/// The `{code, message}` payload of a Zenoh error reply (PROTOCOL.md §6).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// One of [`ErrorCode`]'s wire names.
    pub code: String,
    /// What went wrong and what to do, for people.
    pub message: String,
}

/// Every error code of protocol v1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// Undecodable payload, missing or mistyped field, oversized request.
    BadRequest,
    /// `v` is not a version the server speaks.
    UnsupportedVersion,
    /// Action shape or structure differs from the action space.
    ShapeMismatch,
    /// Action dtype differs from the action space's.
    DtypeMismatch,
    /// Action outside the space and the server does not clip.
    OutOfBounds,
    /// NaN or inf in a float action.
    NotFinite,
    /// The lease is not the current one.
    NoLease,
    /// Another client holds the env.
    LeaseHeld,
    /// No episode yet: reset first.
    NotReset,
    /// The episode has ended: reset.
    EpisodeOver,
    /// `(episode, t)` is neither the current step nor the cached last one.
    StaleStep,
    /// The env ran past the spec's timeout for this verb.
    Timeout,
    /// The env raised.
    Internal,
}

impl ErrorCode {
    /// All codes, in PROTOCOL.md's order.
    pub const ALL: [ErrorCode; 13] = [
        Self::BadRequest,
        Self::UnsupportedVersion,
        Self::ShapeMismatch,
        Self::DtypeMismatch,
        Self::OutOfBounds,
        Self::NotFinite,
        Self::NoLease,
        Self::LeaseHeld,
        Self::NotReset,
        Self::EpisodeOver,
        Self::StaleStep,
        Self::Timeout,
        Self::Internal,
    ];

    /// The wire name, e.g. `"stale_step"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::BadRequest => "bad_request",
            Self::UnsupportedVersion => "unsupported_version",
            Self::ShapeMismatch => "shape_mismatch",
            Self::DtypeMismatch => "dtype_mismatch",
            Self::OutOfBounds => "out_of_bounds",
            Self::NotFinite => "not_finite",
            Self::NoLease => "no_lease",
            Self::LeaseHeld => "lease_held",
            Self::NotReset => "not_reset",
            Self::EpisodeOver => "episode_over",
            Self::StaleStep => "stale_step",
            Self::Timeout => "timeout",
            Self::Internal => "internal",
        }
    }

    /// Parses a wire name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything that can go wrong talking to an env.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The server answered with a protocol error.
    #[error("env server refused the request ({code}): {message}")]
    Protocol {
        /// Which rule was broken.
        code: ErrorCode,
        /// The server's explanation.
        message: String,
    },
    /// The server answered with an error code this client does not know (a newer server).
    #[error("env server sent unknown error code {code:?}: {message}; upgrade the agent")]
    UnknownCode {
        /// The code as sent.
        code: String,
        /// The server's explanation.
        message: String,
    },
    /// The server's liveliness token vanished: it crashed or shut down.
    #[error(
        "env server {prefix} is gone (its liveliness token vanished); restart it, or wait for it with --reconnect"
    )]
    ServerGone {
        /// The env's key prefix.
        prefix: String,
    },
    /// No server answered at this prefix.
    #[error("no env server at {prefix} within {waited_s:.1} s; is `python -m envserver serve ... --key {prefix}` running and reachable through --connect {connect:?}?")]
    NotFound {
        /// The env's key prefix.
        prefix: String,
        /// How long the client waited.
        waited_s: f64,
        /// The endpoints the client tried.
        connect: Vec<String>,
    },
    /// No reply within the deadline, even after retries.
    #[error("no reply from {key} within {waited_s:.1} s after {attempts} attempt(s); the server may be overloaded or the network partitioned")]
    NoReply {
        /// The queried key.
        key: String,
        /// The per-attempt deadline.
        waited_s: f64,
        /// Attempts made.
        attempts: u32,
    },
    /// A payload could not be decoded or does not fit the spec.
    #[error("cannot decode the env's message: {0}")]
    Decode(String),
    /// The caller passed something the spec does not allow.
    #[error("invalid use of the env: {0}")]
    Usage(String),
    /// The client's own settings are wrong (an endpoint, the env key, the Zenoh config file):
    /// the message says which and what to write instead.
    #[error("{0}")]
    Config(String),
    /// The server speaks another protocol version.
    #[error("env server speaks protocol v{server}, this agent speaks v{client}; upgrade the older side")]
    Version {
        /// The server's version.
        server: u64,
        /// Ours.
        client: u64,
    },
    /// Zenoh itself failed (bad configuration, session closed).
    #[error("zenoh: {0}")]
    Zenoh(String),
}

impl EnvError {
    /// The protocol code, when the server sent one.
    pub fn code(&self) -> Option<ErrorCode> {
        match self {
            Self::Protocol { code, .. } => Some(*code),
            _ => None,
        }
    }

    pub(crate) fn from_reply(reply: ErrorReply) -> Self {
        match ErrorCode::from_name(&reply.code) {
            Some(code) => Self::Protocol { code, message: reply.message },
            None => Self::UnknownCode { code: reply.code, message: reply.message },
        }
    }
}

impl From<zenoh::Error> for EnvError {
    fn from(e: zenoh::Error) -> Self {
        Self::Zenoh(e.to_string())
    }
}
