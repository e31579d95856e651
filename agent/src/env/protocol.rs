//! Protocol v1 messages (PROTOCOL.md §4–§9). Fields are declared in the order the schema lists
//! them, so `rmp_serde::to_vec_named` writes canonical bytes.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};

use super::error::{EnvError, ErrorReply};
use super::ndarray::NdArray;
use super::space::Space;
use super::value::{Map, Value};

/// The protocol version this crate speaks.
pub const PROTOCOL_VERSION: u64 = 1;

/// `{v}`: the request of `spec`, `status` and `render`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VersionOnly {
    /// Protocol version.
    pub v: u64,
}

/// Request of `<prefix>/spec`.
pub type SpecRequest = VersionOnly;
/// Request of `<prefix>/status`.
pub type StatusRequest = VersionOnly;
/// Request of `<prefix>/render`.
pub type RenderRequest = VersionOnly;

/// How long the server may take for each verb that moves the env.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timeouts {
    /// Seconds a reset may take (a real robot's can take 15 s); finite and >= 0.
    #[serde(deserialize_with = "reset_s")]
    pub reset_s: f64,
    /// Seconds a step may take; finite and >= 0.
    #[serde(deserialize_with = "step_s")]
    pub step_s: f64,
}

/// A duration in seconds, refused unless finite and >= 0 (§4, §7): the client waits that long,
/// and a negative, NaN or infinite one has no meaning as a wait (nor a `Duration`).
fn seconds<'de, D: Deserializer<'de>>(d: D, field: &str) -> Result<f64, D::Error> {
    let s = f64::deserialize(d)?;
    match s.is_finite() && s >= 0.0 {
        true => Ok(s),
        false => Err(serde::de::Error::custom(format!("{field} = {s}: must be a finite number of seconds >= 0"))),
    }
}

fn reset_s<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    seconds(d, "timeouts.reset_s")
}

fn step_s<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    seconds(d, "timeouts.step_s")
}

fn ttl_s<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    seconds(d, "ttl_s")
}

/// Everything a client needs to know about an env.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Protocol version the server speaks.
    pub v: u64,
    /// Random id drawn at server start.
    pub boot: String,
    /// The env's id on the server's command line.
    pub name: String,
    /// Observation space.
    pub observation_space: Space,
    /// Action space.
    pub action_space: Space,
    /// `[min, max]` reward.
    pub reward_range: [f64; 2],
    /// Steps until a time-limit truncation.
    pub max_episode_steps: Option<u64>,
    /// Frames per second of `render`.
    pub render_fps: Option<f64>,
    /// Whether the server clips out-of-box actions (else it refuses them).
    pub clip_actions: bool,
    /// Per-verb deadlines.
    pub timeouts: Timeouts,
    /// The env's metadata.
    pub metadata: Map,
    /// What a planner must never do beyond the action box.
    pub constraints: Vec<Constraint>,
}

impl EnvSpec {
    /// Canonical bytes of this spec with `boot` blanked: what the spec hash covers (§4).
    pub fn hash_input(&self) -> Vec<u8> {
        let mut s = self.clone();
        s.boot = String::new();
        encode(&s)
    }

    /// The spec hash (§4): hex SHA-256 of [`EnvSpec::hash_input`]. Checkpoints and recordings
    /// name their env by it, so a restart keeps it and any change a policy depends on breaks it.
    pub fn hash(&self) -> String {
        use sha2::Digest;
        sha2::Sha256::digest(self.hash_input()).iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// A limit on where the env may go (PROTOCOL.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Constraint {
    /// Joint position limits.
    JointBox {
        /// Observation entry holding the joints.
        obs_key: String,
        /// Lower limit per joint.
        lower: Vec<f64>,
        /// Upper limit per joint.
        upper: Vec<f64>,
        /// `joints_{t+1} = joints_t + a_t` (position-delta control).
        action_integrates: bool,
    },
    /// A Cartesian box for a point on a kinematic chain: `lower`..`upper` is the workspace box a
    /// planner keeps the point in; the hard envelope is where the env still executes a target.
    EeBox {
        /// Observation entry holding the joints.
        obs_key: String,
        /// Links from the base, fixed and revolute.
        chain: Vec<Link>,
        /// Fixed transform after the last link; its origin is the constrained point.
        tool: Tool,
        /// Lower corner (m, base frame).
        lower: [f64; 3],
        /// Upper corner (m, base frame).
        upper: [f64; 3],
        /// Lower corner of the hard envelope (m, base frame), given with `hard_upper`; nil or
        /// absent: no envelope beyond the workspace box `lower`..`upper` (§5).
        #[serde(default)]
        hard_lower: Option<[f64; 3]>,
        /// Upper corner of the hard envelope (m, base frame), given with `hard_lower`.
        #[serde(default)]
        hard_upper: Option<[f64; 3]>,
    },
}

/// Whether a chain link moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkKind {
    /// A fixed transform.
    Fixed,
    /// A revolute joint about `axis`.
    Revolute,
}

impl Serialize for LinkKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(match self {
            Self::Fixed => "fixed",
            Self::Revolute => "revolute",
        })
    }
}

impl<'de> Deserialize<'de> for LinkKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match String::deserialize(d)?.as_str() {
            "fixed" => Ok(Self::Fixed),
            "revolute" => Ok(Self::Revolute),
            other => Err(serde::de::Error::custom(format!("unknown link type {other:?}"))),
        }
    }
}

/// One link of a kinematic chain: `Trans(xyz) · Rot(rpy) · Rot(axis, q)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Link {
    /// Fixed or revolute.
    #[serde(rename = "type")]
    pub kind: LinkKind,
    /// Origin in the parent frame (m).
    pub origin_xyz: [f64; 3],
    /// Orientation in the parent frame (URDF roll, pitch, yaw).
    pub origin_rpy: [f64; 3],
    /// Rotation axis of a revolute link; nil for a fixed one.
    pub axis: Option<[f64; 3]>,
}

/// The fixed tool transform at the end of a chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tool {
    /// Origin in the last link's frame (m).
    pub origin_xyz: [f64; 3],
    /// Orientation (URDF roll, pitch, yaw).
    pub origin_rpy: [f64; 3],
}

/// Reply of `<prefix>/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// The server's boot id.
    pub boot: String,
    /// The holding client's id.
    pub holder: Option<String>,
    /// The current episode.
    pub episode: Option<u64>,
    /// The current observation index.
    pub t: Option<u64>,
    /// Whether a reset or step is running.
    pub busy: bool,
}

/// Request of `<prefix>/acquire`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AcquireRequest {
    /// Protocol version.
    pub v: u64,
    /// The client's id (also its liveliness key chunk).
    pub client: String,
}

/// Reply of `<prefix>/acquire`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AcquireReply {
    /// The lease to put in every controlling request.
    pub lease: String,
    /// Seconds the lease lives without a valid request; finite and >= 0.
    #[serde(deserialize_with = "ttl_s")]
    pub ttl_s: f64,
}

/// Request of `<prefix>/reset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResetRequest {
    /// Protocol version.
    pub v: u64,
    /// The held lease.
    pub lease: String,
    /// Request id; a retry reuses it.
    pub rid: String,
    /// Seed, or nil for "do not reseed".
    pub seed: Option<u64>,
    /// Passed to the env's reset.
    pub options: Option<Map>,
}

/// Reply of `<prefix>/reset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResetReply {
    /// The new episode's id.
    pub episode: u64,
    /// Always 0.
    pub t: u64,
    /// First observation.
    pub obs: Value,
    /// The env's info.
    pub info: Map,
}

/// Request of `<prefix>/step`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRequest {
    /// Protocol version.
    pub v: u64,
    /// The held lease.
    pub lease: String,
    /// The current episode.
    pub episode: u64,
    /// Index of the observation this action answers.
    pub t: u64,
    /// The action.
    pub action: Value,
}

/// Reply of `<prefix>/step`: one Gymnasium step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReply {
    /// The episode.
    pub episode: u64,
    /// Index of the new observation (`t + 1`).
    pub t: u64,
    /// The new observation.
    pub obs: Value,
    /// Reward for the step.
    pub reward: f64,
    /// The episode ended in a terminal state (no bootstrapping past it).
    pub terminated: bool,
    /// The episode was cut short (time limit: bootstrap past it).
    pub truncated: bool,
    /// The env's info; `is_success` always, `termination` when the episode ends.
    pub info: Map,
}

impl StepReply {
    /// `info.is_success`.
    pub fn is_success(&self) -> bool {
        self.info.get("is_success").and_then(Value::as_bool).unwrap_or(false)
    }

    /// `info.termination`, when the episode ended.
    pub fn termination(&self) -> Option<&str> {
        self.info.get("termination").and_then(Value::as_str)
    }
}

/// Reply of `<prefix>/render`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderReply {
    /// An rgb `uint8` frame `[H, W, 3]`.
    pub frame: NdArray,
}

/// Request of `<prefix>/release`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReleaseRequest {
    /// Protocol version.
    pub v: u64,
    /// The held lease.
    pub lease: String,
}

/// Reply of `<prefix>/release`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReleaseReply {}

/// One item of a batched step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchStep {
    /// Instance index.
    pub i: u64,
    /// That instance's episode.
    pub episode: u64,
    /// That instance's observation index.
    pub t: u64,
    /// The action.
    pub action: Value,
}

/// Request of `<prefix>/step_batch` (§9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepBatchRequest {
    /// Protocol version.
    pub v: u64,
    /// A lease valid for every instance named.
    pub lease: String,
    /// The steps, one per instance.
    pub steps: Vec<BatchStep>,
}

/// The outcome of one item of a batched step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchResult {
    /// Instance index.
    pub i: u64,
    /// The step's reply, or nil.
    pub reply: Option<StepReply>,
    /// The step's error, or nil.
    pub error: Option<ErrorReply>,
}

/// Reply of `<prefix>/step_batch`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepBatchReply {
    /// One result per requested step, in order.
    pub results: Vec<BatchResult>,
}

/// Canonical msgpack bytes of a message.
pub fn encode<T: Serialize>(msg: &T) -> Vec<u8> {
    rmp_serde::to_vec_named(msg).expect("protocol messages always encode")
}

/// Decodes a message, naming the type on failure.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, EnvError> {
    rmp_serde::from_slice(bytes)
        .map_err(|e| EnvError::Decode(format!("{} ({} bytes): {e}", std::any::type_name::<T>(), bytes.len())))
}
