//! Train DDPG with trajectory-optimised exploration on a served env with a vector observation,
//! a few episodes, and print each episode's returns.
//!
//! ```sh
//! .venv/bin/python -m envserver serve Pendulum-v1 --key rlenv/pendulum &
//! cargo run --release --example train -- rlenv/pendulum
//! ```

use agent::env::{ClientConfig, ZenohEnv};
use agent::explore::ExploreKind;
use agent::train::{RunConfig, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let key = std::env::args().nth(1).unwrap_or_else(|| "rlenv/pendulum".into());
    let env = ZenohEnv::connect(&key, ClientConfig::default())?;
    // H = 3 (four planned actions), the paper's L-BFGS in the action box; the whole (box)
    // observation is the state.
    let cfg = RunConfig {
        explore: ExploreKind::Trajopt,
        horizon: 3,
        constrained: false,
        iterations: 200,
        ..RunConfig::default()
    };
    let mut trainer = Trainer::from_config(&cfg, env)?;
    for _ in 0..5 {
        let m = trainer.episode()?;
        println!("episode {}: exploration {:.1}, policy {:.1}", m.episode, m.explore_return, m.eval_return);
    }
    Ok(())
}
