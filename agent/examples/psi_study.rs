//! RESULTS.md's Ψ study: Ψ variants trained on one set of recordings and scored on others, on
//! the latents of a frozen embedding or (STATE=1) on the env's true `state` entry (the twin's 18
//! floats, cheetah's 17), each beside predicting "no change". The first directory trains; every
//! directory is scored.
//!
//! ```sh
//! VARIANTS=base,res,res-sphere UPDATES=5000 \
//!   target/release/examples/psi_study PRETRAINED TRAIN_DIR HELDOUT_DIR...
//! ```
//! A variant's name switches on what it contains: `res` (residual head), `sphere` (unit-sphere
//! projection), `wd` (weight decay 1e-3), `small` (hidden 128-128); a part `uK` (as in `res-u5`)
//! trains on the loss unrolled over K steps (`--psi-unroll K`).
use std::path::PathBuf;

use agent::demos::{demo_episodes, open_recordings};
use agent::dynamics::{multistep_error, still_error};
use agent::dynamics::{Dynamics, DynamicsConfig};
use agent::pretrain::{train_dynamics, Pretrained, PsiFit};
use candle_core::Device;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let args: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if args.len() < 2 {
        return Err("usage: psi_study PRETRAINED TRAIN_DIR [HELDOUT_DIR...] (see the file's header)".into());
    }
    let pre = Pretrained::load(&args[0])?;
    let key = pre.cfg.image_key.clone();
    let load = |dir: &PathBuf| -> Result<_, Box<dyn std::error::Error>> {
        let recs = open_recordings(dir)?;
        Ok(demo_episodes(&pre.tcn, &recs, key.as_deref(), pre.cfg.stack, &pre.action_low, &pre.action_high)?)
    };
    let mut sets: Vec<_> = args[1..].iter().map(|d| load(d).map(|e| (d.clone(), e))).collect::<Result<_, _>>()?;
    // STATE=1: the recordings' `state` entry (standardised by the training set) replaces the latents.
    let state_mode = std::env::var("STATE").is_ok();
    let mut state_dim = 0;
    if state_mode {
        let mut raw: Vec<Vec<Vec<Vec<f32>>>> = Vec::new();
        for d in &args[1..] {
            let recs = open_recordings(d)?;
            raw.push(
                recs.iter()
                    .map(|r| {
                        let a = r.obs(Some("state")).unwrap();
                        state_dim = *a.shape.last().unwrap() as usize;
                        let v: Vec<f32> = a.to_f64_vec().into_iter().map(|x| x as f32).collect();
                        v.chunks(state_dim).map(<[f32]>::to_vec).collect()
                    })
                    .collect(),
            );
        }
        let all: Vec<&Vec<f32>> = raw[0].iter().flatten().collect();
        let n = all.len() as f32;
        let mean: Vec<f32> = (0..state_dim).map(|i| all.iter().map(|v| v[i]).sum::<f32>() / n).collect();
        let std: Vec<f32> = (0..state_dim)
            .map(|i| (all.iter().map(|v| (v[i] - mean[i]).powi(2)).sum::<f32>() / n).sqrt().max(1e-6))
            .collect();
        for ((_, eps), raw) in sets.iter_mut().zip(&raw) {
            for (e, r) in eps.iter_mut().zip(raw) {
                e.states =
                    r.iter().map(|v| v.iter().zip(&mean).zip(&std).map(|((x, m), s)| (x - m) / s).collect()).collect();
            }
        }
    }
    let train = sets[0].1.clone();
    let k = 5;
    for (dir, eps) in &sets {
        let tr: Vec<_> = eps.iter().map(|e| e.trajectory()).collect();
        let still = still_error(&tr, if state_mode { state_dim } else { pre.psi.config().latent }, k);
        let pre_err = if state_mode { vec![] } else { multistep_error(&pre.psi, &tr, k)? };
        println!("{}: still {:.3?} | committed Ψ {:.3?}", dir.display(), still, pre_err);
    }
    let variants = std::env::var("VARIANTS").unwrap_or("base,res,res-sphere,res-sphere-wd".into());
    let updates: usize = std::env::var("UPDATES").ok().and_then(|s| s.parse().ok()).unwrap_or(5000);
    for name in variants.split(',') {
        let mut cfg = pre.psi.config().clone();
        if state_mode {
            (cfg.latent, cfg.stack) = (state_dim, 1);
        }
        cfg.residual = name.contains("res");
        cfg.sphere = name.contains("sphere");
        cfg.weight_decay = if name.contains("wd") { 1e-3 } else { 0.0 };
        if name.contains("small") {
            cfg.hidden = vec![128, 128];
        }
        let unroll = name.split('-').find_map(|p| p.strip_prefix('u')?.parse().ok()).unwrap_or(1);
        let mut psi = Dynamics::new(DynamicsConfig { ..cfg }, 2, &Device::Cpu)?;
        let chunk = updates / 5;
        for round in 0..5 {
            let fit = PsiFit { updates: chunk, batch: 64, unroll, seed: 3 + round };
            train_dynamics(&mut psi, &train, &fit, |_, _| {})?;
            let mut line = format!("{name:>16} {:>5}:", chunk * (round as usize + 1));
            for (_, eps) in &sets {
                let tr: Vec<_> = eps.iter().map(|e| e.trajectory()).collect();
                let err = multistep_error(&psi, &tr, k)?;
                let still = still_error(&tr, cfg.latent, k);
                line += &format!("  k1 {:.3} k5 {:.3} (x{:.2})", err[0], err[k - 1], err[k - 1] / still[k - 1]);
            }
            println!("{line}");
        }
    }
    Ok(())
}
