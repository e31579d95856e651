//! The critic's target when an episode ends in an absorbing state: `success_absorbing` and
//! `exit_absorbing` (docs/LEARNER.md), worked out by hand on the small networks of
//! `agent/tests/library/numerics.rs`.

use crate::common::*;
use agent::ddpg::{Batch, CriticKind, Ddpg, DdpgConfig};

/// With `success_absorbing` a terminal success (r > 0) is worth r / (1 − γ), by hand 0.8 / 0.1
/// = 8 at γ 0.9; an exit (r < 0) and a non-terminal transition keep the plain target; n-step
/// adds γ^m r_last / (1 − γ) to the return. For Q and V.
#[test]
fn an_absorbing_success_is_worth_its_reward_for_ever_and_an_exit_is_not() {
    for critic in [CriticKind::Q, CriticKind::V] {
        let (plain, psi) = small(critic);
        let psi = (critic == CriticKind::V).then_some(&psi);
        let absorbing = small_of(DdpgConfig { success_absorbing: true, ..DdpgConfig::paper(2, 1, critic) }).0;
        let vec =
            |d: &Ddpg, b: &Batch| d.bellman_target(b, psi).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Rows: a success, an exit, a success that did not end the episode.
        let b = Batch {
            z: t2(&[[0.3, -0.2], [0.1, 0.4], [0.0, 0.2]]),
            a: t1(&[0.5, -0.7, 0.1]),
            r: t1(&[0.8, -1.0, 0.6]),
            z_next: t2(&[[0.2, 0.1], [-0.3, 0.6], [0.5, -0.1]]),
            terminated: t1(&[1.0, 1.0, 0.0]),
            n_step: None,
        };
        let (y0, y1) = (vec(&plain, &b), vec(&absorbing, &b));
        close(y0[0] as f64, 0.8, 1e-7);
        close(y1[0] as f64, 8.0, 1e-5);
        close(y1[1] as f64, -1.0, 1e-7);
        close(y1[2] as f64, y0[2] as f64, 1e-7);
        assert!((y0[2] - 0.6).abs() > 1e-4, "{critic:?}: the bootstrap of the open row matters");
        let n_step = agent::ddpg::NStep {
            ret: t1(&[0.7, -0.2, 0.5]),
            z_boot: b.z_next.clone(),
            discount: t1(&[0.81, 0.729, 0.9]),
            terminated: t1(&[1.0, 1.0, 0.0]),
            r_last: t1(&[0.5, -1.0, 0.6]),
        };
        let b = Batch { n_step: Some(n_step), ..b };
        let (y0, y1) = (vec(&plain, &b), vec(&absorbing, &b));
        close(y1[0] as f64, 0.7 + 0.81 * 0.5 / 0.1, 1e-5);
        close(y1[1] as f64, -0.2, 1e-7);
        close(y1[2] as f64, y0[2] as f64, 1e-7);
        // The clip still bounds it.
        let cfg = DdpgConfig { target_clip: Some((-1.0, 3.0)), ..absorbing.config().clone() };
        let clipped = small_of(cfg).0;
        close(vec(&clipped, &b)[0] as f64, 3.0, 1e-7);
    }
}

/// With `exit_absorbing` a terminal exit (r < 0) is worth r / (1 − γ), by hand −1 / 0.1 = −10 at
/// γ 0.9, and with n-step returns −0.2 + 0.729 · (−1) / 0.1 = −7.49; a terminal success keeps
/// its plain target unless `success_absorbing` is on as well. For Q and V.
#[test]
fn an_absorbing_exit_is_worth_its_penalty_for_ever() {
    for critic in [CriticKind::Q, CriticKind::V] {
        let psi = small(critic).1;
        let psi = (critic == CriticKind::V).then_some(&psi);
        let exit = small_of(DdpgConfig { exit_absorbing: true, ..DdpgConfig::paper(2, 1, critic) }).0;
        let both = small_of(DdpgConfig { success_absorbing: true, ..exit.config().clone() }).0;
        let vec =
            |d: &Ddpg, b: &Batch| d.bellman_target(b, psi).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Rows: a success, an exit, an open transition with a negative reward.
        let b = Batch {
            z: t2(&[[0.3, -0.2], [0.1, 0.4], [0.0, 0.2]]),
            a: t1(&[0.5, -0.7, 0.1]),
            r: t1(&[0.8, -1.0, -0.5]),
            z_next: t2(&[[0.2, 0.1], [-0.3, 0.6], [0.5, -0.1]]),
            terminated: t1(&[1.0, 1.0, 0.0]),
            n_step: None,
        };
        let (plain, y) = (vec(&small(critic).0, &b), vec(&exit, &b));
        close(y[0] as f64, 0.8, 1e-7);
        close(y[1] as f64, -10.0, 1e-5);
        close(y[2] as f64, plain[2] as f64, 1e-7);
        let y = vec(&both, &b);
        close(y[0] as f64, 8.0, 1e-5);
        close(y[1] as f64, -10.0, 1e-5);
        let n_step = agent::ddpg::NStep {
            ret: t1(&[0.7, -0.2, 0.5]),
            z_boot: b.z_next.clone(),
            discount: t1(&[0.81, 0.729, 0.9]),
            terminated: t1(&[1.0, 1.0, 0.0]),
            r_last: t1(&[0.5, -1.0, -0.5]),
        };
        let b = Batch { n_step: Some(n_step), ..b };
        let y = vec(&exit, &b);
        close(y[0] as f64, 0.7, 1e-7);
        close(y[1] as f64, -0.2 - 7.29, 1e-5);
    }
}
