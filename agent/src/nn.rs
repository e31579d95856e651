//! Building blocks shared by every network: named parameters with seeded initialisation, MLPs,
//! soft target updates and safetensors files.
//!
//! candle cannot seed its CPU random generator, so parameters are drawn here from a seeded
//! ChaCha generator: the same seed gives the same networks on every machine.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Module, Result, Tensor, Var};
use candle_nn::Linear;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A network's parameters by name, in name order.
#[derive(Clone)]
pub struct Params {
    vars: BTreeMap<String, Var>,
    device: Device,
}

impl Params {
    /// No parameters yet.
    pub fn new(device: &Device) -> Self {
        Self { vars: BTreeMap::new(), device: device.clone() }
    }

    /// The device parameters live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// A new parameter drawn uniformly from `[-bound, bound]`; returns the tensor that reads it.
    pub fn uniform(&mut self, name: &str, shape: &[usize], bound: f64, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..=bound) as f32).collect();
        self.insert(name, Tensor::from_vec(values, shape, &self.device)?)
    }

    /// A new parameter with the given value.
    pub fn insert(&mut self, name: &str, value: Tensor) -> Result<Tensor> {
        assert!(!self.vars.contains_key(name), "parameter {name} declared twice");
        let var = Var::from_tensor(&value)?;
        let t = var.as_tensor().clone();
        self.vars.insert(name.to_owned(), var);
        Ok(t)
    }

    /// Every parameter, in name order (what an optimiser is given).
    pub fn vars(&self) -> Vec<Var> {
        self.vars.values().cloned().collect()
    }

    /// Parameter names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.vars.keys().map(String::as_str)
    }

    /// One parameter.
    pub fn get(&self, name: &str) -> Option<&Var> {
        self.vars.get(name)
    }

    /// Number of scalars.
    pub fn numel(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// `self ← τ·online + (1 − τ)·self`, the DDPG target update.
    pub fn soft_update(&self, online: &Params, tau: f64) -> Result<()> {
        let op = crate::optim::SoftUpdate { tau: tau as f32 };
        for (name, target) in &self.vars {
            let src = online.vars.get(name).unwrap_or_else(|| panic!("online network lacks {name}"));
            target.as_tensor().inplace_op2(src.as_tensor(), &op)?;
        }
        Ok(())
    }

    /// `self ← other` (same names and shapes).
    pub fn copy_from(&self, other: &Params) -> Result<()> {
        self.soft_update(other, 1.0)
    }

    /// The parameters as tensors by name, prefixed (for a checkpoint holding several networks).
    pub fn tensors(&self, prefix: &str) -> HashMap<String, Tensor> {
        self.vars.iter().map(|(k, v)| (format!("{prefix}{k}"), v.as_tensor().clone())).collect()
    }

    /// Loads values for every parameter from `tensors` (names prefixed), checking shapes.
    pub fn load_from(&self, tensors: &HashMap<String, Tensor>, prefix: &str) -> std::result::Result<(), String> {
        for (name, var) in &self.vars {
            let key = format!("{prefix}{name}");
            let t = tensors.get(&key).ok_or_else(|| format!("missing tensor {key}"))?;
            if t.dims() != var.dims() {
                return Err(format!("tensor {key} has shape {:?}, the network needs {:?}", t.dims(), var.dims()));
            }
            let t = t.to_dtype(DType::F32).and_then(|t| t.to_device(&self.device)).map_err(|e| e.to_string())?;
            var.set(&t).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// Saves to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        candle_core::safetensors::save(&self.tensors(""), path)
    }
}

/// A fully connected layer initialised as DDPG does: `U(−1/√fan_in, 1/√fan_in)`, or
/// `U(−final_bound, final_bound)` for an output layer (Lillicrap et al. use 3e-3).
pub fn linear(
    p: &mut Params,
    name: &str,
    fan_in: usize,
    fan_out: usize,
    bound: Option<f64>,
    rng: &mut ChaCha8Rng,
) -> Result<Linear> {
    let bound = bound.unwrap_or(1.0 / (fan_in as f64).sqrt());
    let w = p.uniform(&format!("{name}.weight"), &[fan_out, fan_in], bound, rng)?;
    let b = p.uniform(&format!("{name}.bias"), &[fan_out], bound, rng)?;
    Ok(Linear::new(w, Some(b)))
}

/// A ReLU MLP with a linear last layer, optionally with layer normalisation (Ba et al. 2016)
/// of every hidden pre-activation.
#[derive(Clone)]
pub struct Mlp {
    layers: Vec<Linear>,
    layer_norm: bool,
}

/// ε of [`layer_norm`] (PyTorch's and flax's default).
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// `(x − mean) / sqrt(var + ε)` along the last dimension, with the biased variance and no
/// learned scale or shift: a hidden layer's pre-activations kept at unit scale whatever the
/// weights do, which is what stops a critic's values from running away under many updates
/// (Ball et al. 2023, RLPD; Nauman et al. 2024).
pub fn layer_norm(x: &Tensor) -> Result<Tensor> {
    let d = x.rank() - 1;
    let centred = x.broadcast_sub(&x.mean_keepdim(d)?)?;
    let var = centred.sqr()?.mean_keepdim(d)?;
    centred.broadcast_div(&(var + LAYER_NORM_EPS)?.sqrt()?)
}

impl Mlp {
    /// Layers `sizes[0] → sizes[1] → … → sizes[n]`, named `<name>.<i>`; the last layer is drawn
    /// from `U(−final_bound, final_bound)` when given.
    pub fn new(
        p: &mut Params,
        name: &str,
        sizes: &[usize],
        final_bound: Option<f64>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let bound = if i + 1 == n { final_bound } else { None };
                linear(p, &format!("{name}.{i}"), sizes[i], sizes[i + 1], bound, rng)
            })
            .collect::<Result<_>>()?;
        Ok(Self { layers, layer_norm: false })
    }

    /// The same network with [`layer_norm`] before every hidden ReLU (or without it).
    pub fn with_layer_norm(self, on: bool) -> Self {
        Self { layer_norm: on, ..self }
    }

    /// Whether the hidden layers are normalised.
    pub fn layer_norm(&self) -> bool {
        self.layer_norm
    }

    fn hidden(&self, h: Tensor) -> Result<Tensor> {
        match self.layer_norm {
            true => layer_norm(&h)?.relu(),
            false => h.relu(),
        }
    }

    /// The layers, first to last.
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// The same function with the weights held constant: gradients reach the input only.
    /// Used wherever a network is evaluated for someone else's gradient (the critic and Ψ in the
    /// actor's loss, every network in the planner), so backward forms no weight gradients that
    /// nobody needs.
    pub fn forward_frozen(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let frozen = Linear::new(layer.weight().detach(), layer.bias().map(Tensor::detach));
            h = frozen.forward(&h)?;
            if i + 1 < self.layers.len() {
                h = self.hidden(h)?;
            }
        }
        Ok(h)
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if i + 1 < self.layers.len() {
                h = self.hidden(h)?;
            }
        }
        Ok(h)
    }
}

/// `sqrt(Σ x² + ε)` along the last dimension: a norm whose gradient at 0 is finite.
pub fn safe_norm(x: &Tensor, eps: f64) -> Result<Tensor> {
    (x.sqr()?.sum_keepdim(x.rank() - 1)? + eps)?.sqrt()
}

/// A seeded generator.
pub fn rng(seed: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    ChaCha8Rng::seed_from_u64(seed)
}
