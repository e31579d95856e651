//! Pretraining from recorded demonstrations (paper Sec. IV, Baxter: "the autoencoder network as
//! well as the dynamics network were trained with a demonstration dataset"): the embedding E, D
//! (Eqs. 1–2) first, then, with E frozen, the dynamics Ψ (Eq. 5) on the demonstrations' latents.
//! The result is saved to and loaded from a checkpoint directory ([`crate::checkpoint`] layout).
//! Reading the demonstrations is [`crate::demos`]'s; Ψ's multi-step error, which the report
//! gives, is [`crate::dynamics::multistep_error`]. Everything runs on the CPU, as the trainer does.

use std::path::{Path, PathBuf};

use candle_core::Device;

use crate::checkpoint::{self, CheckpointError, Meta};
use crate::demos::{demo_episodes, spec_of, DemoEpisode, DemosError};
use crate::dynamics::{multistep_error, still_error, Dynamics, DynamicsConfig};
use crate::embedding::{self, DemoError, Demonstrations, EmbeddingConfig, Tcn};
use crate::env::record::{RecordError, Recording};

mod fit;
pub use fit::{train_dynamics, PsiFit};

/// Format version of a pretraining checkpoint's `meta.json` `config`.
pub const FORMAT: u32 = 1;

/// Updates the reported final losses average over: one step's loss is a noisy minibatch value.
const LOSS_WINDOW: usize = 100;

/// Why pretraining, saving or loading failed.
#[derive(Debug, thiserror::Error)]
pub enum PretrainError {
    /// The demonstrations cannot be used.
    #[error(transparent)]
    Demos(#[from] DemosError),
    /// A recording could not be read.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The recordings cannot train the embedding.
    #[error(transparent)]
    Demo(#[from] DemoError),
    /// The configuration cannot be used.
    #[error("pretraining configuration: {0}")]
    Config(String),
    /// The checkpoint files could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// `meta.json` does not describe a pretraining checkpoint.
    #[error("{path} is not a pretraining checkpoint ({message}); point to a directory written by `Pretrained::save`")]
    NotPretrained {
        /// The `meta.json`.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// A network failed.
    #[error("networks: {0}")]
    Nets(#[from] candle_core::Error),
}

/// What to train and how long.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PretrainConfig {
    /// The image observation (`obs.<key>` in the recordings; `None` for a plain image
    /// observation), e.g. `Some("image")`.
    pub image_key: Option<String>,
    /// Latents per state (Baxter 1, cheetah 3).
    pub stack: usize,
    /// The embedding; its `image` size is replaced by the demonstrations' frame size.
    pub embedding: EmbeddingConfig,
    /// Adam steps on Eqs. 1–2.
    pub tcn_updates: usize,
    /// Triples per embedding step.
    pub tcn_batch: usize,
    /// Adam steps on Eq. 5.
    pub psi_updates: usize,
    /// Transitions per Ψ step.
    pub psi_batch: usize,
    /// Steps K of the multi-step latent error reported after training.
    pub horizon: usize,
    /// Ψ̄ predicts the change of the newest latent ([`DynamicsConfig::residual`]).
    #[serde(default)]
    pub psi_residual: bool,
    /// Ψ̄'s prediction is projected onto the unit sphere ([`DynamicsConfig::sphere`]).
    #[serde(default)]
    pub psi_sphere: bool,
    /// L2 weight decay of Ψ's Adam.
    #[serde(default)]
    pub psi_weight_decay: f64,
    /// Steps of Ψ's unrolled loss ([`Dynamics::unrolled_loss`]; 1: Eq. 5).
    #[serde(default = "one_step")]
    pub psi_unroll: usize,
    /// Seeds every initialisation and every sampler.
    pub seed: u64,
}

impl PretrainConfig {
    /// Defaults where the paper is silent (docs/DESIGN.md §8): TCN batch 32, Ψ batch 64, 5000 steps of
    /// each, multi-step error up to K = 5, image key `image`.
    pub fn paper(stack: usize) -> Self {
        Self {
            image_key: Some("image".into()),
            stack,
            embedding: EmbeddingConfig::default(),
            tcn_updates: 5000,
            tcn_batch: 32,
            psi_updates: 5000,
            psi_batch: 64,
            horizon: 5,
            psi_residual: false,
            psi_sphere: false,
            psi_weight_decay: 0.0,
            psi_unroll: 1,
            seed: 0,
        }
    }
}

/// Settings saved before Ψ's loss could be unrolled trained it on Eq. 5.
fn one_step() -> usize {
    1
}

/// Which network a progress report is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The embedding (loss: L_ae + L_contr, Eqs. 1–2).
    Tcn,
    /// The dynamics (loss: Eq. 5).
    Psi,
}

/// Final training losses and Ψ's fit, for reports. Losses are means over the last 100 updates
/// (`None` where no update ran).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Losses {
    /// ‖I_t − D(E(I_t))‖ (Eq. 2).
    pub tcn_ae: Option<f32>,
    /// The contrastive term of Eq. 2.
    pub tcn_contr: Option<f32>,
    /// The embedding's latent-prediction term, unweighted (`None` without it).
    #[serde(default)]
    pub tcn_pred: Option<f32>,
    /// Eq. 5.
    pub psi: Option<f32>,
    /// [`multistep_error`] of Ψ on the demonstrations, k = 1..K.
    pub psi_multistep: Vec<f64>,
    /// [`still_error`] on the demonstrations: what predicting "no change" would score.
    pub still_multistep: Vec<f64>,
    /// [`multistep_error`] on held-out recordings Ψ was not trained on (empty without them).
    #[serde(default)]
    pub holdout_multistep: Vec<f64>,
    /// [`still_error`] on the same held-out recordings.
    #[serde(default)]
    pub holdout_still: Vec<f64>,
}

/// The pretrained embedding and dynamics, with what they were trained for.
pub struct Pretrained {
    /// E and D, frozen from here on.
    pub tcn: Tcn,
    /// Ψ, trained on the frozen latents.
    pub psi: Dynamics,
    /// The configuration, with the embedding's image size as trained.
    pub cfg: PretrainConfig,
    /// The env spec hash the recordings name.
    pub spec_sha256: String,
    /// Action box, lower bounds (env units).
    pub action_low: Vec<f64>,
    /// Action box, upper bounds (env units).
    pub action_high: Vec<f64>,
    /// Final losses and Ψ's multi-step error.
    pub losses: Losses,
}

/// What `meta.json`'s `config` holds for a pretraining checkpoint.
#[derive(serde::Serialize, serde::Deserialize)]
struct Saved {
    kind: String,
    pretrain: PretrainConfig,
    embedding: EmbeddingConfig,
    dynamics: DynamicsConfig,
    action_low: Vec<f64>,
    action_high: Vec<f64>,
    losses: Losses,
}

/// The `kind` a pretraining checkpoint's config names, so a trainer checkpoint is not mistaken
/// for one.
const KIND: &str = "pretrain";

impl Pretrained {
    /// Ψ's multi-step error on recordings it was not trained on (the same env's), and predicting
    /// "no change" there, into [`Losses::holdout_multistep`] and [`Losses::holdout_still`].
    pub fn score_holdout(&mut self, recs: &[Recording]) -> Result<(), PretrainError> {
        let key = self.cfg.image_key.as_deref();
        let eps = demo_episodes(&self.tcn, recs, key, self.cfg.stack, &self.action_low, &self.action_high)?;
        let held: Vec<_> = eps.iter().map(DemoEpisode::trajectory).collect();
        self.losses.holdout_multistep = multistep_error(&self.psi, &held, self.cfg.horizon)?;
        self.losses.holdout_still = still_error(&held, self.psi.config().latent, self.cfg.horizon);
        Ok(())
    }

    /// Writes E, D and Ψ (tensor prefixes `tcn.` and `psi.`) and every configuration into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), PretrainError> {
        let saved = Saved {
            kind: KIND.into(),
            pretrain: self.cfg.clone(),
            embedding: self.tcn.config().clone(),
            dynamics: self.psi.config().clone(),
            action_low: self.action_low.clone(),
            action_high: self.action_high.clone(),
            losses: self.losses.clone(),
        };
        let config = serde_json::to_value(&saved)
            .map_err(|e| PretrainError::Config(format!("cannot serialise the configuration: {e}")))?;
        let meta = Meta { format: FORMAT, spec_sha256: self.spec_sha256.clone(), config };
        checkpoint::save(dir, &[("tcn.", self.tcn.params()), ("psi.", self.psi.params())], &meta)?;
        Ok(())
    }

    /// Rebuilds E, D and Ψ from the stored configurations and loads their weights.
    pub fn load(dir: &Path) -> Result<Self, PretrainError> {
        let meta = checkpoint::read_meta(dir)?;
        let not = |message: String| PretrainError::NotPretrained { path: dir.join(checkpoint::META), message };
        if meta.format != FORMAT {
            return Err(not(format!("format {} where {FORMAT} is expected", meta.format)));
        }
        let saved: Saved = serde_json::from_value(meta.config).map_err(|e| not(e.to_string()))?;
        if saved.kind != KIND {
            return Err(not(format!("it holds {:?} networks", saved.kind)));
        }
        // The seeds only fill the networks until the stored weights replace every parameter.
        let tcn = Tcn::new(saved.embedding, 0, &Device::Cpu)?;
        let psi = Dynamics::new(saved.dynamics, 0, &Device::Cpu)?;
        checkpoint::load(dir, &[("tcn.", tcn.params()), ("psi.", psi.params())], &meta.spec_sha256)?;
        Ok(Self {
            tcn,
            psi,
            cfg: saved.pretrain,
            spec_sha256: meta.spec_sha256,
            action_low: saved.action_low,
            action_high: saved.action_high,
            losses: saved.losses,
        })
    }

    /// Refuses networks pretrained for another env (`spec_sha256` is the env's `EnvSpec::hash`;
    /// `dir` names the checkpoint in the error).
    pub fn check_spec(&self, spec_sha256: &str, dir: &Path) -> Result<(), PretrainError> {
        if self.spec_sha256 != spec_sha256 {
            return Err(CheckpointError::SpecMismatch {
                path: dir.into(),
                found: self.spec_sha256.clone(),
                want: spec_sha256.into(),
            }
            .into());
        }
        Ok(())
    }
}

/// Mean of the last [`LOSS_WINDOW`] values.
fn tail_mean(values: &[f32]) -> Option<f32> {
    let tail = &values[values.len().saturating_sub(LOSS_WINDOW)..];
    (!tail.is_empty()).then(|| tail.iter().sum::<f32>() / tail.len() as f32)
}

/// Pretrains from demonstrations: E, D for `tcn_updates` steps on Eqs. 1–2, then, E frozen,
/// every frame embedded and Ψ trained for `psi_updates` steps on Eq. 5; reports Ψ's multi-step
/// error on the demonstrations. `action_low`, `action_high` are the env's action bounds.
/// `progress` sees every update's loss.
pub fn pretrain(
    recs: &[Recording],
    cfg: &PretrainConfig,
    action_low: &[f64],
    action_high: &[f64],
    mut progress: impl FnMut(Stage, usize, f32),
) -> Result<Pretrained, PretrainError> {
    if cfg.stack == 0 {
        return Err(PretrainError::Config("a state stacks at least one latent".into()));
    }
    spec_of(recs)?; // before the long part: one env's recordings only
    let mut cfg = cfg.clone();
    let demos = match cfg.embedding.predict > 0.0 {
        false => Demonstrations::from_recordings(recs, cfg.image_key.as_deref())?,
        true => {
            cfg.embedding.actions = action_low.len();
            Demonstrations::from_recordings_with_actions(recs, cfg.image_key.as_deref(), action_low, action_high)?
        }
    };
    cfg.embedding.image = demos.size();
    let mut tcn = Tcn::new(cfg.embedding.clone(), cfg.seed, &Device::Cpu)?;
    let (mut ae, mut contr, mut pred) = (Vec::new(), Vec::new(), Vec::new());
    let lambda = cfg.embedding.predict as f32;
    embedding::train(&mut tcn, &demos, cfg.tcn_updates, cfg.tcn_batch, cfg.seed + 1, |k, l| {
        ae.push(l.ae);
        contr.push(l.contr);
        pred.push(l.pred);
        progress(Stage::Tcn, k, l.ae + l.contr + lambda * l.pred);
    })?;
    drop(demos);

    let (ae, contr) = (tail_mean(&ae), tail_mean(&contr));
    let pred = tail_mean(&pred).filter(|_| lambda > 0.0);
    pretrain_psi(tcn, recs, &cfg, action_low, action_high, |k, l| progress(Stage::Psi, k, l)).map(|mut p| {
        (p.losses.tcn_ae, p.losses.tcn_contr, p.losses.tcn_pred) = (ae, contr, pred);
        p
    })
}

/// Ψ alone on the frozen embedding `tcn` (from [`pretrain`], or reused from an earlier one):
/// `cfg.psi_updates` steps on Eq. 5 over the latents of `recs`, then Ψ's multi-step error on
/// them. The embedding's losses are left `None`.
pub fn pretrain_psi(
    tcn: Tcn,
    recs: &[Recording],
    cfg: &PretrainConfig,
    action_low: &[f64],
    action_high: &[f64],
    mut progress: impl FnMut(usize, f32),
) -> Result<Pretrained, PretrainError> {
    let spec_sha256 = spec_of(recs)?;
    let key = cfg.image_key.as_deref();
    let mut cfg = cfg.clone();
    cfg.embedding = tcn.config().clone();
    let episodes = demo_episodes(&tcn, recs, key, cfg.stack, action_low, action_high)?;
    let m = action_low.len();
    let latent = tcn.config().latent;
    let psi_cfg = DynamicsConfig {
        residual: cfg.psi_residual,
        sphere: cfg.psi_sphere,
        weight_decay: cfg.psi_weight_decay,
        ..DynamicsConfig::paper(latent, cfg.stack, m)
    };
    let mut psi = Dynamics::new(psi_cfg, cfg.seed + 2, &Device::Cpu)?;
    let fit = PsiFit { updates: cfg.psi_updates, batch: cfg.psi_batch, unroll: cfg.psi_unroll, seed: cfg.seed + 3 };
    let psi_loss = train_dynamics(&mut psi, &episodes, &fit, &mut progress)?;
    let trajectories: Vec<_> = episodes.iter().map(DemoEpisode::trajectory).collect();
    let losses = Losses {
        tcn_ae: None,
        tcn_contr: None,
        tcn_pred: None,
        psi: psi_loss,
        psi_multistep: multistep_error(&psi, &trajectories, cfg.horizon)?,
        still_multistep: still_error(&trajectories, latent, cfg.horizon),
        holdout_multistep: Vec::new(),
        holdout_still: Vec::new(),
    };
    Ok(Pretrained {
        tcn,
        psi,
        cfg,
        spec_sha256,
        action_low: action_low.to_vec(),
        action_high: action_high.to_vec(),
        losses,
    })
}
