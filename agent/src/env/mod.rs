//! Environments over Zenoh: spaces, protocol v1 messages and the client (`schemas/PROTOCOL.md`).
//!
//! ```no_run
//! use agent::env::{ClientConfig, ZenohEnv};
//! let mut env = ZenohEnv::connect("rlenv/pendulum", ClientConfig::default())?;
//! let first = env.reset(Some(0))?;
//! let action = env.spec().action_space.sample(&mut rand::rng());
//! let step = env.step(action)?;
//! println!("{:?} -> reward {}", first.obs, step.reward);
//! # Ok::<(), agent::env::EnvError>(())
//! ```

mod client;
mod config;
mod error;
mod fleet;
mod ndarray;
mod protocol;
pub mod record;
mod space;
mod value;
mod vector;

pub(crate) use client::client_runtime;
pub use client::{random_hex, valid_client_id, AsyncZenohEnv, Reset, ZenohEnv, MSGPACK};
pub use config::{ClientConfig, DEFAULT_ENDPOINT, DEFAULT_ZENOH_CONFIG};
pub use error::{EnvError, ErrorCode, ErrorReply};
pub use fleet::Fleet;
pub use ndarray::{DType, NdArray};
pub use protocol::*;
pub use space::{encode_f64, Space};
pub use value::{Map, Value};
pub use vector::VecEnv;
