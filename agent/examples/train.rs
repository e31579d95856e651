//! Train DDPG with trajectory-optimised exploration on a served env with a vector observation,
//! a few episodes, and print each episode's returns.
//!
//! ```sh
//! .venv/bin/python -m envserver serve Pendulum-v1 --key rlenv/pendulum &
//! cargo run --release --example train -- rlenv/pendulum
//! ```

use agent::ddpg::{CriticKind, DdpgConfig};
use agent::env::{ClientConfig, ZenohEnv};
use agent::explore::{build, ExploreConfig, ExploreKind, Objective};
use agent::train::{Encoder, TrainConfig, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let key = std::env::args().nth(1).unwrap_or_else(|| "rlenv/pendulum".into());
    let env = ZenohEnv::connect(&key, ClientConfig::default())?;
    // H = 3 (four planned actions), the paper's L-BFGS in the action box.
    let explorer = build(env.spec(), &ExploreConfig::paper(ExploreKind::Trajopt, 3, false), 0)?;
    let cfg = TrainConfig { iterations: 200, ..TrainConfig::default() };
    let nets = |state, action| DdpgConfig::paper(state, action, CriticKind::Q);
    let encoder = Encoder::Vector { key: None }; // the whole (box) observation is the state
    let mut trainer = Trainer::new(env, encoder, nets, explorer, None, Objective::Q, cfg)?;
    for _ in 0..5 {
        let m = trainer.episode()?;
        println!("episode {}: exploration {:.1}, policy {:.1}", m.episode, m.explore_return, m.eval_return);
    }
    Ok(())
}
