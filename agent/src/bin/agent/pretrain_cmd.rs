//! `agent pretrain`: the embedding and Ψ from recorded demonstrations, with progress bars.

use std::path::PathBuf;

use agent::pretrain::{PretrainConfig, Stage};
use clap::Args;

/// `agent pretrain`'s flags.
#[derive(Args)]
pub struct PretrainArgs {
    /// Recorded demonstrations (`envserver serve --record DIR`, or `python -m py_envs.baxter.collect`).
    #[arg(long)]
    pub demos: PathBuf,
    /// Where the embedding and Ψ go (give it to `agent train --embedding`).
    #[arg(long)]
    pub out: PathBuf,
    /// The image entry of the observation; `none` for a plain image observation.
    #[arg(long, default_value = "image")]
    pub image_key: String,
    /// Latents per state (Baxter 1, cheetah 3).
    #[arg(long, default_value_t = 1)]
    pub stack: usize,
    /// Adam steps of the embedding (Eqs. 1–2).
    #[arg(long, default_value_t = 5000)]
    pub tcn_updates: usize,
    /// Triples per embedding step.
    #[arg(long, default_value_t = 32)]
    pub tcn_batch: usize,
    /// Adam steps of Ψ (Eq. 5) on the frozen latents.
    #[arg(long, default_value_t = 5000)]
    pub psi_updates: usize,
    /// Transitions per Ψ step.
    #[arg(long, default_value_t = 64)]
    pub psi_batch: usize,
    /// Contrastive margin α of Eq. 2 (on the unit sphere).
    #[arg(long, default_value_t = 0.5)]
    pub alpha: f64,
    /// Seed of initialisation and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Replace an existing --out.
    #[arg(long)]
    pub force: bool,
    /// A TOML file of flags; flags on the command line win.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// `agent pretrain`.
pub fn pretrain(a: PretrainArgs) -> Result<(), String> {
    if agent::checkpoint::read_meta(&a.out).is_ok() && !a.force {
        return Err(format!("{} already holds pretrained networks; pass --force to replace them", a.out.display()));
    }
    let recs = agent::pretrain::open_recordings(&a.demos).map_err(|e| e.to_string())?;
    let (low, high) = agent::pretrain::action_bounds(&recs).map_err(|e| e.to_string())?;
    let mut cfg = PretrainConfig::paper(a.stack);
    cfg.image_key = (a.image_key != "none").then(|| a.image_key.clone());
    (cfg.tcn_updates, cfg.tcn_batch, cfg.psi_updates, cfg.psi_batch) =
        (a.tcn_updates, a.tcn_batch, a.psi_updates, a.psi_batch);
    cfg.embedding.alpha = a.alpha;
    cfg.seed = a.seed;
    let steps: usize = recs.iter().map(|r| r.steps()).sum();
    println!("{} demonstrations, {steps} steps, from {}", recs.len(), a.demos.display());
    let bars = indicatif::MultiProgress::new();
    let style = indicatif::ProgressStyle::with_template(
        "{prefix:10} {bar:30} {pos}/{len} loss {msg} [{elapsed_precise}<{eta}]",
    )
    .expect("template");
    let tcn_bar = bars.add(indicatif::ProgressBar::new(cfg.tcn_updates as u64).with_style(style.clone()));
    tcn_bar.set_prefix("embedding");
    let psi_bar = bars.add(indicatif::ProgressBar::new(cfg.psi_updates as u64).with_style(style));
    psi_bar.set_prefix("Ψ");
    let p = agent::pretrain::pretrain(&recs, &cfg, &low, &high, |stage, k, loss| {
        let bar = if stage == Stage::Tcn { &tcn_bar } else { &psi_bar };
        bar.set_position(k as u64 + 1);
        if k % 10 == 0 {
            bar.set_message(format!("{loss:.4}"));
        }
    })
    .map_err(|e| e.to_string())?;
    tcn_bar.finish();
    psi_bar.finish();
    p.save(&a.out).map_err(|e| e.to_string())?;
    let l = &p.losses;
    let fmt = |v: &[f64]| v.iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(" ");
    println!(
        "embedding loss: ae {:.4}, contrastive {:.4}; Ψ loss {:.4}",
        l.tcn_ae.unwrap_or(f32::NAN),
        l.tcn_contr.unwrap_or(f32::NAN),
        l.psi.unwrap_or(f32::NAN)
    );
    println!("Ψ k-step latent error, k = 1..{}: {}", l.psi_multistep.len(), fmt(&l.psi_multistep));
    println!("   predicting no change instead:   {}", fmt(&l.still_multistep));
    println!("saved: {}", a.out.display());
    Ok(())
}
