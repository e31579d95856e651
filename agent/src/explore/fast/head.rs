//! Ψ̄'s output head on plain slices, as [`crate::dynamics::Dynamics`] applies it: the MLP's
//! output `o`, plus the newest latent of the state when `residual` (`u = z^t + o`), then onto the
//! unit sphere when `sphere` (`y = u / √(‖u‖² + ε)`). Computed in f64: one latent per step.

use super::Real;
use crate::dynamics::DynamicsConfig;

/// The head's settings and, per unrolled step, its output and the norm it divided by.
#[derive(Debug, Default)]
pub(super) struct Head<T> {
    residual: bool,
    sphere: bool,
    eps: f64,
    latent: usize,
    out: Vec<T>,
    norms: Vec<f64>,
}

impl<T: Real> Head<T> {
    /// Takes Ψ's settings and room for `steps` unrolled steps.
    pub(super) fn load(&mut self, cfg: &DynamicsConfig, steps: usize) {
        (self.residual, self.sphere, self.eps, self.latent) = (cfg.residual, cfg.sphere, cfg.eps, cfg.latent);
        self.out.resize(steps * cfg.latent, T::ZERO);
        self.norms.resize(steps, 1.0);
    }

    /// Step `j`'s predicted latent from the MLP output `o` and the state `z` it read.
    pub(super) fn forward(&mut self, j: usize, z: &[T], o: &[T]) -> &[T] {
        let l = self.latent;
        let newest = &z[z.len() - l..];
        let out = &mut self.out[j * l..(j + 1) * l];
        let mut sq = 0.0;
        for ((y, &o), &n) in out.iter_mut().zip(o).zip(newest) {
            let u = o.to_f64() + if self.residual { n.to_f64() } else { 0.0 };
            sq += u * u;
            *y = T::from_f64(u);
        }
        if self.sphere {
            let norm = (sq + self.eps).sqrt();
            self.norms[j] = norm;
            out.iter_mut().for_each(|y| *y = T::from_f64(y.to_f64() / norm));
        }
        out
    }

    /// Back through step `j`: from `∂f/∂y` into `∂f/∂o`, and into `∂f/∂z^t` when `residual`
    /// (`g_newest` is the newest latent's slice of `∂f/∂z`, added to).
    pub(super) fn backward(&self, j: usize, g_y: &[T], g_o: &mut [T], g_newest: &mut [T]) {
        let l = self.latent;
        let y = &self.out[j * l..(j + 1) * l];
        // ∂(u/n)/∂u = (I − y yᵀ)/n with n = √(‖u‖² + ε) and y = u/n.
        let dot: f64 = if self.sphere { y.iter().zip(g_y).map(|(y, g)| y.to_f64() * g.to_f64()).sum() } else { 0.0 };
        for (i, (go, &g)) in g_o.iter_mut().zip(g_y).enumerate() {
            let gu = match self.sphere {
                true => (g.to_f64() - y[i].to_f64() * dot) / self.norms[j],
                false => g.to_f64(),
            };
            *go = T::from_f64(gu);
            if self.residual {
                g_newest[i] += T::from_f64(gu);
            }
        }
    }
}
