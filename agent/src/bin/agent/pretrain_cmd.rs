//! `agent pretrain`: the embedding and Ψ from recorded demonstrations, with progress bars.

use std::path::PathBuf;

use agent::pretrain::{PretrainConfig, Stage};
use agent::progress::Progress;
use clap::Args;

use crate::CliError;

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
    #[arg(long, default_value_t = paper().tcn_updates)]
    pub tcn_updates: usize,
    /// Triples per embedding step.
    #[arg(long, default_value_t = paper().tcn_batch)]
    pub tcn_batch: usize,
    /// Adam steps of Ψ (Eq. 5) on the frozen latents.
    #[arg(long, default_value_t = paper().psi_updates)]
    pub psi_updates: usize,
    /// Transitions per Ψ step.
    #[arg(long, default_value_t = paper().psi_batch)]
    pub psi_batch: usize,
    /// Ψ̄ predicts the change of the newest latent (z^t + mlp(z, a)), so an untrained Ψ predicts
    /// "no change"; `agent train` must then be given the same --psi-residual.
    #[arg(long, default_value_t = paper().psi_residual, action = clap::ArgAction::Set)]
    pub psi_residual: bool,
    /// Project Ψ̄'s prediction onto the unit sphere, where the latents live; `agent train` must
    /// then be given the same --psi-sphere.
    #[arg(long, default_value_t = paper().psi_sphere, action = clap::ArgAction::Set)]
    pub psi_sphere: bool,
    /// L2 weight decay of Ψ's Adam.
    #[arg(long, default_value_t = paper().psi_weight_decay)]
    pub psi_weight_decay: f64,
    /// Steps over which Ψ's loss is unrolled through its own predictions (not in the paper; 1:
    /// Eq. 5); `agent train --psi-unroll` does the same online.
    #[arg(long, default_value_t = paper().psi_unroll, value_name = "K", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub psi_unroll: usize,
    /// Reuse the frozen embedding of an earlier `agent pretrain --out DIR` and train only Ψ
    /// (its stack and image key come from there; the embedding flags are ignored).
    #[arg(long, value_name = "DIR")]
    pub tcn_from: Option<PathBuf>,
    /// Recordings of the same env Ψ does not train on: its multi-step error there, beside
    /// predicting "no change", is printed and saved (how well Ψ predicts new episodes).
    #[arg(long, value_name = "DIR")]
    pub holdout: Option<PathBuf>,
    /// Contrastive margin α of Eq. 2 (on the unit sphere).
    #[arg(long, default_value_t = paper().embedding.alpha)]
    pub alpha: f64,
    /// Weight λ of a latent-prediction term in the embedding's loss (not in the paper; 0: off):
    /// a small network predicts E(I_{t+1}) from E(I_t) and the action, and its error trains E
    /// too, so that latents move predictably with the action (docs/LEARNER.md).
    #[arg(long, default_value_t = paper().embedding.predict, value_name = "LAMBDA")]
    pub predict: f64,
    /// Seed of initialisation and sampling.
    #[arg(long, default_value_t = paper().seed)]
    pub seed: u64,
    /// Replace an existing --out.
    #[arg(long)]
    pub force: bool,
    /// A TOML file of flags; flags on the command line win.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// The library's defaults, which the flags' defaults are read from.
fn paper() -> PretrainConfig {
    PretrainConfig::paper(1)
}

/// `agent pretrain`.
pub fn pretrain(a: PretrainArgs) -> Result<(), CliError> {
    if agent::checkpoint::read_meta(&a.out).is_ok() && !a.force {
        return Err(CliError::Command(format!(
            "{} already holds pretrained networks; pass --force to replace them",
            a.out.display()
        )));
    }
    let recs = agent::demos::open_recordings(&a.demos)?;
    let (low, high) = agent::demos::action_bounds(&recs)?;
    let mut cfg = PretrainConfig::paper(a.stack);
    cfg.image_key = (a.image_key != "none").then(|| a.image_key.clone());
    (cfg.tcn_updates, cfg.tcn_batch, cfg.psi_updates, cfg.psi_batch) =
        (a.tcn_updates, a.tcn_batch, a.psi_updates, a.psi_batch);
    cfg.embedding.alpha = a.alpha;
    if !(a.predict >= 0.0 && a.predict.is_finite()) {
        return Err(CliError::Command(format!("--predict is a weight ≥ 0, not {}", a.predict)));
    }
    cfg.embedding.predict = a.predict;
    cfg.seed = a.seed;
    (cfg.psi_residual, cfg.psi_sphere, cfg.psi_weight_decay) = (a.psi_residual, a.psi_sphere, a.psi_weight_decay);
    cfg.psi_unroll = a.psi_unroll;
    let reused = match &a.tcn_from {
        Some(dir) => {
            let earlier = agent::pretrain::Pretrained::load(dir)?;
            (cfg.stack, cfg.image_key, cfg.tcn_updates) = (earlier.cfg.stack, earlier.cfg.image_key.clone(), 0);
            Some(earlier.tcn)
        }
        None => None,
    };
    let holdout = match &a.holdout {
        Some(dir) => agent::demos::open_recordings(dir)?,
        None => Vec::new(),
    };
    let steps: usize = recs.iter().map(|r| r.steps()).sum();
    println!("{} demonstrations, {steps} steps, from {}", recs.len(), a.demos.display());
    let bars = indicatif::MultiProgress::new();
    let style =
        indicatif::ProgressStyle::with_template("{prefix:10} {bar:30} {pos}/{len} {msg} [{elapsed_precise}<{eta}]")
            .expect("template");
    let tcn_bar = Progress::new(&bars, cfg.tcn_updates as u64, style.clone(), "embedding");
    let psi_bar = Progress::new(&bars, cfg.psi_updates as u64, style, "Ψ");
    let report = |stage, k: usize, loss: f32| {
        let bar = if stage == Stage::Tcn { &tcn_bar } else { &psi_bar };
        bar.update(k as u64 + 1, || format!("loss {loss:.4}"));
    };
    let mut p = match reused {
        Some(tcn) => agent::pretrain::pretrain_psi(tcn, &recs, &cfg, &low, &high, |k, l| report(Stage::Psi, k, l)),
        None => agent::pretrain::pretrain(&recs, &cfg, &low, &high, report),
    }?;
    if !holdout.is_empty() {
        p.score_holdout(&holdout)?;
    }
    tcn_bar.finish();
    psi_bar.finish();
    p.save(&a.out)?;
    let l = &p.losses;
    let fmt = |v: &[f64]| v.iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(" ");
    println!(
        "embedding loss: ae {:.4}, contrastive {:.4}; Ψ loss {:.4}",
        l.tcn_ae.unwrap_or(f32::NAN),
        l.tcn_contr.unwrap_or(f32::NAN),
        l.psi.unwrap_or(f32::NAN)
    );
    if let Some(pred) = l.tcn_pred {
        println!("embedding's latent prediction error {pred:.4} (weighted by --predict {})", a.predict);
    }
    // A contrastive term at its margin means random frames sit together: every latent is one point.
    if l.tcn_contr.is_some_and(|c| c as f64 > 0.95 * p.cfg.embedding.alpha) {
        eprintln!(
            "warning: the embedding collapsed (contrastive term {:.3} against its margin {}): frames \
             no longer differ in latent space; lower --predict or raise --alpha, and pretrain again",
            l.tcn_contr.unwrap_or(f32::NAN),
            p.cfg.embedding.alpha
        );
    }
    println!("Ψ k-step latent error, k = 1..{}: {}", l.psi_multistep.len(), fmt(&l.psi_multistep));
    println!("   predicting no change instead:   {}", fmt(&l.still_multistep));
    if let Some(dir) = &a.holdout {
        println!("on the held-out {}:", dir.display());
        println!("Ψ k-step latent error, k = 1..{}: {}", l.holdout_multistep.len(), fmt(&l.holdout_multistep));
        println!("   predicting no change instead:   {}", fmt(&l.holdout_still));
    }
    println!("saved: {}", a.out.display());
    Ok(())
}
