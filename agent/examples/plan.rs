//! Plan one action by latent trajectory optimisation under the served Baxter twin's joint and
//! Cartesian boxes, with freshly initialised networks, and compare it with the policy's action.
//!
//! ```sh
//! .venv/bin/python -m envserver serve py_envs/BaxterInsertionTwin-v0 --key rlenv/twin &
//! cargo run --release --example plan -- rlenv/twin tcp/127.0.0.1:7447
//! ```

use agent::ddpg::{CriticKind, Ddpg, DdpgConfig};
use agent::dynamics::{Dynamics, DynamicsConfig};
use agent::env::{ClientConfig, ZenohEnv};
use agent::explore::{Explorer, Nets, StepContext, TrajOpt, TrajOptConfig};
use agent::kinematics::JointBox;
use candle_core::Device;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let key = std::env::args().nth(1).unwrap_or_else(|| "rlenv/twin".into());
    let connect = std::env::args().nth(2).unwrap_or_else(|| agent::env::DEFAULT_ENDPOINT.into());
    let mut env = ZenohEnv::connect(&key, ClientConfig { connect: vec![connect], ..ClientConfig::default() })?;
    let first = env.reset(Some(0))?;
    let joints = JointBox::from_spec(env.spec())?.ok_or("this example needs an env with a joint box")?;
    let q = joints.read(&first.obs).ok_or("the observation holds no joints")?;
    let (latent, actions) = (20, q.len());
    let ddpg = Ddpg::new(DdpgConfig::paper(latent, actions, CriticKind::Q), 0, &Device::Cpu)?;
    let psi = Dynamics::new(DynamicsConfig::paper(latent, 1, actions), 1, &Device::Cpu)?;
    // H = 3, constrained (SCP): every planned joint target and hand position stays in its box.
    let mut planner = TrajOpt::new(env.spec(), TrajOptConfig::paper(3, true))?;
    let z = vec![0.1f32; latent]; // in training, the embedding of the camera image
    let plan = planner.propose(Nets { ddpg: &ddpg, psi: &psi }, &StepContext { z: &z, joints: Some(&q) })?;
    println!("π(z)   = {:?}", plan.policy);
    println!("a_plan = {:?} (normalised units)", plan.action);
    env.release()?;
    Ok(())
}
