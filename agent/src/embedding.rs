//! The image embedding E and its decoder D: a time-contrastive autoencoder (paper Sec. III-A,
//! after Sermanet et al.'s time-contrastive networks).
//!
//! E: three 3×3 stride-2 convolutions with ReLU, a linear layer to the latent size (20), and an
//! L2 normalisation onto the unit sphere. D mirrors it: linear to 8×8×C, ReLU, then three 3×3
//! stride-2 transposed convolutions (ReLU between, sigmoid out) back to the image. Trained once
//! from demonstrations, then frozen: the actor, critic and Ψ all see the same latents.
//!
//! Every norm carries an ε inside the square root (`‖x‖ = sqrt(Σx² + ε)`): the gradient of a
//! plain norm at 0 is NaN, and identical frames give exactly 0.

mod conv;
mod im2col;

use candle_core::{Device, Module, Result, Tensor};
use candle_nn::Linear;
use rand_chacha::ChaCha8Rng;

pub use conv::{conv2d, conv_transpose2d, Act, Geometry};

use crate::nn::{linear, rng, safe_norm, Params};
use crate::optim::{Adam, AdamConfig};

/// Sizes and loss weights of the embedding.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EmbeddingConfig {
    /// Image height and width (both divisible by 8).
    pub image: [usize; 2],
    /// Channels of every convolution (default 32; docs/DESIGN.md §8).
    pub channels: usize,
    /// Latent size (paper: 20).
    pub latent: usize,
    /// Contrastive margin α: random frames should be at least this far apart (on the unit sphere).
    pub alpha: f64,
    /// ε inside every norm.
    pub eps: f64,
    /// Adam learning rate (1e-3; docs/DESIGN.md §8).
    pub lr: f64,
    /// Weight λ of the latent-prediction term (not in the paper; 0, the default, leaves it out):
    /// a small network P predicts E(I_{t+1}) from E(I_t) and a_t, and its error
    /// ‖P(E(I_t), a_t) − E(I_{t+1})‖ trains E as well, so that latents move with the action in a
    /// way a dynamics model can follow (the idea of E2C, Watter et al. 2015, and DeepMDP, Gelada
    /// et al. 2019). The contrastive margin keeps E from collapsing to a constant.
    #[serde(default)]
    pub predict: f64,
    /// Size of the normalised action P reads (the env's; 0 without the prediction term).
    #[serde(default)]
    pub actions: usize,
}

impl Default for EmbeddingConfig {
    fn default() -> Self {
        Self { image: [64, 64], channels: 32, latent: 20, alpha: 0.5, eps: 1e-8, lr: 1e-3, predict: 0.0, actions: 0 }
    }
}

/// Turns `uint8` HWC RGB frames into the `[B, 3, H, W]` float tensor in `[0, 1]` that E reads.
/// The one place images are preprocessed, for training and acting alike.
pub fn preprocess(frames: &[&[u8]], h: usize, w: usize, device: &Device) -> Result<Tensor> {
    let mut data = Vec::with_capacity(frames.len() * h * w * 3);
    for f in frames {
        assert_eq!(f.len(), h * w * 3, "a frame must be {h}×{w}×3 bytes");
        data.extend(f.iter().map(|&b| b as f32 / 255.0));
    }
    Tensor::from_vec(data, (frames.len(), h, w, 3), device)?.permute((0, 3, 1, 2))?.contiguous()
}

/// The two terms of the loss (Eqs. 1–2), batch means.
#[derive(Debug, Clone)]
pub struct TcnLoss {
    /// L_ae + L_contr, what is minimised.
    pub total: Tensor,
    /// ‖I_t − D(E(I_t))‖.
    pub ae: f32,
    /// ‖E(I_t) − E(I_{t+1})‖ + max(α − ‖E(I_t) − E(I_r)‖, 0).
    pub contr: f32,
    /// ‖P(E(I_t), a_t) − E(I_{t+1})‖ (unweighted; 0 without the prediction term).
    pub pred: f32,
}

/// Hidden width of the prediction network P.
const PREDICT_HIDDEN: usize = 64;

/// The time-contrastive autoencoder.
pub struct Tcn {
    params: Params,
    cfg: EmbeddingConfig,
    /// Each convolution's weight `[Co, Ci, 3, 3]` and bias.
    enc: Vec<(Tensor, Tensor)>,
    enc_fc: Linear,
    dec_fc: Linear,
    /// Each transposed convolution's weight `[Ci, Co, 3, 3]` and bias.
    dec: Vec<(Tensor, Tensor)>,
    /// P's two layers, with `cfg.predict > 0`.
    pred: Option<(Linear, Linear)>,
    opt: Adam,
}

impl Tcn {
    /// A freshly initialised embedding (seeded).
    pub fn new(cfg: EmbeddingConfig, seed: u64, device: &Device) -> Result<Self> {
        let [h, w] = cfg.image;
        assert!(h % 8 == 0 && w % 8 == 0, "image sides must be divisible by 8, got {h}×{w}");
        let mut p = Params::new(device);
        let mut r = rng(seed);
        let c = cfg.channels;
        let mut enc = Vec::new();
        for (i, cin) in [3, c, c].into_iter().enumerate() {
            enc.push(conv_params(&mut p, &format!("enc.conv{i}"), [c, cin, 3, 3], cin * 9, &mut r)?);
        }
        let flat = c * (h / 8) * (w / 8);
        let enc_fc = linear(&mut p, "enc.fc", flat, cfg.latent, None, &mut r)?;
        let dec_fc = linear(&mut p, "dec.fc", cfg.latent, flat, None, &mut r)?;
        let mut dec = Vec::new();
        for (i, cout) in [c, c, 3].into_iter().enumerate() {
            dec.push(conv_params(&mut p, &format!("dec.deconv{i}"), [c, cout, 3, 3], c * 9, &mut r)?);
        }
        let pred = match (cfg.predict > 0.0, cfg.actions) {
            (false, _) => None,
            (true, 0) => {
                let why = "the prediction term needs the action size: set EmbeddingConfig::actions";
                return Err(candle_core::Error::Msg(why.into()));
            }
            (true, m) => Some((
                linear(&mut p, "pred.fc0", cfg.latent + m, PREDICT_HIDDEN, None, &mut r)?,
                linear(&mut p, "pred.fc1", PREDICT_HIDDEN, cfg.latent, None, &mut r)?,
            )),
        };
        let opt = Adam::new(p.vars(), AdamConfig::lr(cfg.lr));
        Ok(Self { params: p, cfg, enc, enc_fc, dec_fc, dec, pred, opt })
    }

    /// The configuration.
    pub fn config(&self) -> &EmbeddingConfig {
        &self.cfg
    }

    /// Every parameter (E and D).
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// E: `[B, 3, H, W]` → `[B, latent]` on the unit sphere.
    pub fn encode(&self, x: &Tensor) -> Result<Tensor> {
        // The convolutions run batch-second ([C, B, H, W]): one matrix product per layer.
        let mut h = x.permute((1, 0, 2, 3))?;
        for (w, b) in &self.enc {
            h = conv2d(&h, w, b, GEOMETRY, Act::Relu)?;
        }
        let h = self.enc_fc.forward(&h.permute((1, 0, 2, 3))?.flatten_from(1)?)?;
        h.broadcast_div(&safe_norm(&h, self.cfg.eps)?)
    }

    /// D: `[B, latent]` → `[B, 3, H, W]` in `(0, 1)`.
    pub fn decode(&self, z: &Tensor) -> Result<Tensor> {
        let [h, w] = self.cfg.image;
        let x = self.dec_fc.forward(z)?.relu()?.reshape((z.dim(0)?, self.cfg.channels, h / 8, w / 8))?;
        let mut x = x.permute((1, 0, 2, 3))?.contiguous()?;
        for (i, (wt, b)) in self.dec.iter().enumerate() {
            let (_, _, xh, xw) = x.dims4()?;
            let act = if i + 1 < self.dec.len() { Act::Relu } else { Act::Sigmoid };
            x = conv_transpose2d(&x, wt, b, GEOMETRY, act, [2 * xh, 2 * xw])?;
        }
        x.permute((1, 0, 2, 3))
    }

    /// Encodes `uint8` HWC frames (see [`preprocess`]) into latents, one `Vec` per frame.
    pub fn embed(&self, frames: &[&[u8]]) -> Result<Vec<Vec<f32>>> {
        let [h, w] = self.cfg.image;
        let x = preprocess(frames, h, w, self.params.device())?;
        self.encode(&x)?.to_vec2()
    }

    /// The loss of Eqs. 1–2 over a batch of triples (I_t, I_{t+1}, I_r), each `[B, 3, H, W]`.
    pub fn loss(&self, it: &Tensor, it1: &Tensor, ir: &Tensor) -> Result<TcnLoss> {
        self.loss_with(it, it1, ir, None)
    }

    /// [`Tcn::loss`] plus, with the prediction term and the actions `a_t` `[B, m]` given,
    /// λ ‖P(E(I_t), a_t) − E(I_{t+1})‖, P's output a residual step put back on the sphere.
    pub fn loss_with(&self, it: &Tensor, it1: &Tensor, ir: &Tensor, a: Option<&Tensor>) -> Result<TcnLoss> {
        let b = it.dim(0)?;
        let eps = self.cfg.eps;
        let zs = self.encode(&Tensor::cat(&[it, it1, ir], 0)?)?;
        let (zt, zt1, zr) = (zs.narrow(0, 0, b)?, zs.narrow(0, b, b)?, zs.narrow(0, 2 * b, b)?);
        let recon = self.decode(&zt)?;
        let ae = safe_norm(&(it - recon)?.flatten_from(1)?, eps)?.mean_all()?;
        let near = safe_norm(&(&zt - &zt1)?, eps)?;
        let far = (self.cfg.alpha - safe_norm(&(&zt - &zr)?, eps)?)?.relu()?;
        let contr = (near + far)?.mean_all()?;
        let mut total = (&ae + &contr)?;
        let mut pred = 0.0;
        if let (Some((fc0, fc1)), Some(a)) = (&self.pred, a) {
            let step = fc1.forward(&fc0.forward(&Tensor::cat(&[&zt, a], 1)?)?.relu()?)?;
            let guess = (&zt + step)?;
            let guess = guess.broadcast_div(&safe_norm(&guess, eps)?)?;
            let err = safe_norm(&(guess - &zt1)?, eps)?.mean_all()?;
            pred = err.to_scalar()?;
            total = (total + err.affine(self.cfg.predict, 0.0)?)?;
        }
        Ok(TcnLoss { total, ae: ae.to_scalar()?, contr: contr.to_scalar()?, pred })
    }

    /// One Adam step on Eqs. 1–2; returns the loss terms.
    pub fn update(&mut self, it: &Tensor, it1: &Tensor, ir: &Tensor) -> Result<TcnLoss> {
        self.update_with(it, it1, ir, None)
    }

    /// One Adam step on [`Tcn::loss_with`].
    pub fn update_with(&mut self, it: &Tensor, it1: &Tensor, ir: &Tensor, a: Option<&Tensor>) -> Result<TcnLoss> {
        let loss = self.loss_with(it, it1, ir, a)?;
        self.opt.backward_step(&loss.total)?;
        Ok(loss)
    }
}

/// Every convolution of E and D: 3×3, stride 2, padding 1 (D's output padding 1 doubles the side).
const GEOMETRY: Geometry = Geometry { k: 3, stride: 2, pad: 1 };

/// A convolution's weight (Kaiming-uniform bound `1/√fan_in`, as PyTorch's default) and bias.
fn conv_params(
    p: &mut Params,
    name: &str,
    shape: [usize; 4],
    fan_in: usize,
    r: &mut ChaCha8Rng,
) -> Result<(Tensor, Tensor)> {
    let bound = 1.0 / (fan_in as f64).sqrt();
    let bias_len = if name.contains("deconv") { shape[1] } else { shape[0] };
    let w = p.uniform(&format!("{name}.weight"), &shape, bound, r)?;
    let b = p.uniform(&format!("{name}.bias"), &[bias_len], bound, r)?;
    Ok((w, b))
}

/// Why demonstrations could not be used.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A recording could not be read.
    #[error(transparent)]
    Record(#[from] crate::env::record::RecordError),
    /// The recordings do not hold what the embedding needs.
    #[error("demonstrations: {0}")]
    Content(String),
}

/// Image sequences to train E and D on: each episode's frames in time order, `uint8` HWC.
pub struct Demonstrations {
    episodes: Vec<Vec<Vec<u8>>>,
    /// Per episode, the normalised action between each frame and the next (empty when loaded
    /// without actions).
    actions: Vec<Vec<Vec<f32>>>,
    h: usize,
    w: usize,
}

impl Demonstrations {
    /// The image observations under `key` (`obs.<key>` in each `.npz`; `None` for a plain image
    /// observation) of recorded episodes (`envserver serve --record`).
    pub fn from_recordings(
        recs: &[crate::env::record::Recording],
        key: Option<&str>,
    ) -> std::result::Result<Self, DemoError> {
        Self::load(recs, key, None)
    }

    /// [`Demonstrations::from_recordings`] with each step's action as well, normalised to
    /// `[−1, 1]` with the env's action bounds `low`, `high` (for the prediction term).
    pub fn from_recordings_with_actions(
        recs: &[crate::env::record::Recording],
        key: Option<&str>,
        low: &[f64],
        high: &[f64],
    ) -> std::result::Result<Self, DemoError> {
        Self::load(recs, key, Some(crate::action::ActionScale::new(low, high)))
    }

    fn load(
        recs: &[crate::env::record::Recording],
        key: Option<&str>,
        scale: Option<crate::action::ActionScale>,
    ) -> std::result::Result<Self, DemoError> {
        let mut episodes = Vec::new();
        let mut actions = Vec::new();
        let mut size = None;
        for rec in recs {
            let a = rec.obs(key)?;
            let dims: Vec<usize> = a.shape.iter().map(|&d| d as usize).collect();
            let (&[t, h, w, 3], crate::env::DType::U8) = (dims.as_slice(), a.dtype) else {
                return Err(DemoError::Content(format!(
                    "{}: images must be uint8 [T, H, W, 3], found {} {:?}",
                    rec.path.display(),
                    a.dtype,
                    a.shape
                )));
            };
            if *size.get_or_insert((h, w)) != (h, w) {
                return Err(DemoError::Content(format!("{}: frames of {h}×{w} among others", rec.path.display())));
            }
            if t < 2 {
                continue;
            }
            episodes.push(a.data.chunks_exact(h * w * 3).map(<[u8]>::to_vec).collect());
            if let Some(scale) = &scale {
                let raw = rec.array("action")?.to_f64_vec();
                let m = scale.len();
                if raw.len() < (t - 1) * m {
                    return Err(DemoError::Content(format!(
                        "{}: {} action values for {t} frames of a {m}-dimensional action",
                        rec.path.display(),
                        raw.len()
                    )));
                }
                actions.push(raw.chunks_exact(m).take(t - 1).map(|x| scale.normalise(x)).collect());
            }
        }
        let (h, w) = size.ok_or_else(|| DemoError::Content("no recordings given".into()))?;
        if episodes.is_empty() {
            return Err(DemoError::Content("no episode has two frames or more".into()));
        }
        Ok(Self { episodes, actions, h, w })
    }

    /// Frame height and width.
    pub fn size(&self) -> [usize; 2] {
        [self.h, self.w]
    }

    /// Number of frames over all episodes.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(Vec::len).sum()
    }

    /// `n` triples (I_t, I_{t+1}, I_r): a random episode and step, its successor, and a frame of
    /// any episode drawn uniformly.
    pub fn triples(&self, n: usize, r: &mut impl rand::Rng) -> [Vec<&[u8]>; 3] {
        self.triples_with_actions(n, r).0
    }

    /// [`Demonstrations::triples`] (the same draws) and the action a_t of each, flattened
    /// `n × m` (empty when loaded without actions).
    pub fn triples_with_actions(&self, n: usize, r: &mut impl rand::Rng) -> ([Vec<&[u8]>; 3], Vec<f32>) {
        let mut out: [Vec<&[u8]>; 3] = Default::default();
        let mut actions = Vec::new();
        for _ in 0..n {
            let i = r.random_range(0..self.episodes.len());
            let e = &self.episodes[i];
            let t = r.random_range(0..e.len() - 1);
            let other = &self.episodes[r.random_range(0..self.episodes.len())];
            out[0].push(&e[t]);
            out[1].push(&e[t + 1]);
            out[2].push(&other[r.random_range(0..other.len())]);
            if let Some(a) = self.actions.get(i) {
                actions.extend_from_slice(&a[t]);
            }
        }
        (out, actions)
    }
}

/// Trains `tcn` for `updates` Adam steps of `batch` triples; `progress` sees every step's loss.
pub fn train(
    tcn: &mut Tcn,
    demos: &Demonstrations,
    updates: usize,
    batch: usize,
    seed: u64,
    mut progress: impl FnMut(usize, &TcnLoss),
) -> Result<Option<TcnLoss>> {
    let [h, w] = tcn.config().image;
    assert_eq!(demos.size(), [h, w], "the embedding's image size must match the demonstrations'");
    let mut r = rng(seed);
    let mut last = None;
    for k in 0..updates {
        let ([it, it1, ir], a) = demos.triples_with_actions(batch, &mut r);
        let dev = tcn.params().device().clone();
        let a = match a.is_empty() {
            true => None,
            false => Some(Tensor::from_vec(a, (batch, tcn.config().actions), &dev)?),
        };
        let (it, it1, ir) = (preprocess(&it, h, w, &dev)?, preprocess(&it1, h, w, &dev)?, preprocess(&ir, h, w, &dev)?);
        let loss = tcn.update_with(&it, &it1, &ir, a.as_ref())?;
        progress(k, &loss);
        last = Some(loss);
    }
    Ok(last)
}
