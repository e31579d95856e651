//! `agent diagnose`: Ψ, the critic and the actor of a trained run measured on its own replay
//! buffer, and deterministic episodes step by step (`agent::train::Diagnosis`).

use std::path::PathBuf;

use agent::env::ZenohEnv;
use clap::Args;

use agent::train::{RunDir, Trainer};

use crate::train_cmd::set_threads;
use crate::{CliError, Conn};

/// `agent diagnose`'s flags.
#[derive(Args)]
pub struct DiagnoseArgs {
    #[command(flatten)]
    pub conn: Conn,
    /// A run directory written by `agent train --out DIR` (its run.json and checkpoint/).
    #[arg(long)]
    pub run: PathBuf,
    /// The newest whole episodes of the replay buffer to measure on.
    #[arg(long, default_value_t = 50)]
    pub replay_episodes: usize,
    /// Ψ's longest unroll (k = 1..K).
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// Deterministic episodes to print step by step (0: none, no env steps are taken).
    #[arg(long, default_value_t = 3)]
    pub trace: u64,
    /// Seed of the first traced reset; episode k resets with seed + k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A TOML file of flags; flags on the command line win.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Prints the diagnosis and the traces.
pub fn diagnose(d: DiagnoseArgs) -> Result<(), CliError> {
    let run = RunDir::new(&d.run);
    let a = run.load_config()?;
    set_threads(1);
    let dir = run
        .checkpoint()
        .ok_or_else(|| CliError::Command(format!("{} has no checkpoint yet; nothing to diagnose", d.run.display())))?;
    let env = ZenohEnv::connect(&d.conn.env, d.conn.config())?;
    run.check_spec(&env.spec().hash())?;
    let mut trainer = Trainer::for_checkpoint(&a, env)?;
    trainer.load_checkpoint(&dir)?;
    let r = trainer.diagnose(d.replay_episodes, d.k)?;
    println!(
        "{} after {} episodes: {} episodes, {} transitions from the replay buffer",
        d.run.display(),
        trainer.episodes_done(),
        r.episodes,
        r.transitions
    );
    println!("{:>3}  {:>10}  {:>10}  {:>6}", "k", "Ψ error", "no change", "ratio");
    for (k, (p, s)) in r.psi_error.iter().zip(&r.still_error).enumerate() {
        println!("{:>3}  {p:>10.4}  {s:>10.4}  {:>6.2}", k + 1, p / s.max(1e-12));
    }
    println!("critic value by how the transition ended (V of the state reached, or Q(z, a)):");
    for (o, g) in &r.values {
        if g.n > 0 {
            println!("  {:<16} {:>9.4}  (n = {})", o.name(), g.mean, g.n);
        }
    }
    println!(
        "actor: claimed gain Q(z, π(z)) − Q(z, a) {:.4}; mean |π(z)| {:.3}; components within 0.05 of a bound {:.1} %",
        r.actor_gain,
        r.mean_abs_action,
        100.0 * r.saturation
    );
    if a.critic == agent::ddpg::CriticKind::V {
        println!(
            "critic: V(Ψ(z, a)) − V(z′) {:.4} (its value of Ψ's prediction against the state reached)",
            r.psi_value_gap
        );
    }
    for k in 0..d.trace {
        let steps = trainer.policy_trace(d.seed + k)?;
        println!("trace {k} (reset seed {}):", d.seed + k);
        for (t, s) in steps.iter().enumerate() {
            let a: Vec<String> = s.action.iter().map(|x| format!("{x:+.2}")).collect();
            let end = match (&s.termination, &s.violation) {
                (Some(t), Some(v)) if !v.is_empty() => format!("  end: {t} ({v})"),
                (Some(t), _) => format!("  end: {t}"),
                _ => String::new(),
            };
            println!("  {t:>3}  π [{}]  value {:+.3}  r {:+.3}{end}", a.join(" "), s.value, s.reward);
        }
    }
    Ok(())
}
