//! Tests of the constrained planner, against closed-form optima.

use super::*;

fn linear(g: Vec<f32>) -> impl FnMut(&[f32]) -> candle_core::Result<(f64, Vec<f32>)> {
    move |x: &[f32]| Ok((x.iter().zip(&g).map(|(x, g)| (x * g) as f64).sum(), g.clone()))
}

#[test]
fn a_linear_objective_goes_to_the_corner_of_the_action_box() {
    let g = vec![1.0, -2.0, 0.5, -0.1];
    let mut scp = Scp::new(2, 2, false, ScpConfig::default());
    let out = scp.maximise(&mut linear(g), &[0.0; 4], &Limits::actions_only(2)).unwrap();
    for (x, want) in out.plan.iter().zip([1.0, -1.0, 1.0, -1.0]) {
        assert!((x - want).abs() < 1e-5, "plan {:?}", out.plan);
    }
    assert!((out.value - 3.6).abs() < 1e-5);
}

#[test]
fn a_radius_keeps_the_plan_near_its_start_and_inside_the_box() {
    // The same linear objective from a start near the bounds: each action moves the radius
    // (0.25) in its gradient's direction, except where the action box comes first.
    let g = vec![1.0, -2.0, 0.5, -0.1];
    let cfg = ScpConfig { radius: Some(0.25), ..ScpConfig::default() };
    let start = [0.1, 0.3, 0.9, -0.9];
    let out = Scp::new(2, 2, false, cfg).maximise(&mut linear(g), &start, &Limits::actions_only(2)).unwrap();
    for (x, want) in out.plan.iter().zip([0.35, 0.05, 1.0, -1.0]) {
        assert!((x - want).abs() < 1e-5, "plan {:?}", out.plan);
    }
}

#[test]
fn the_first_step_goes_to_the_corner_of_the_first_trust_region() {
    // One iteration from 0 on a linear objective: each action moves Δ = 0.05 its gradient's way.
    let g = vec![1.0, -2.0, 0.5, -0.1];
    let cfg = ScpConfig { iterations: 1, trust: 0.05, ..ScpConfig::default() };
    let out = Scp::new(2, 2, false, cfg).maximise(&mut linear(g), &[0.0; 4], &Limits::actions_only(2)).unwrap();
    for (x, want) in out.plan.iter().zip([0.05, -0.05, 0.05, -0.05]) {
        assert!((x - want).abs() < 1e-5, "plan {:?}", out.plan);
    }
}

#[test]
fn a_concave_quadratic_reaches_its_box_constrained_optimum() {
    // max −½ Σ c_i (a_i − t_i)² over [−1, 1]^4; the optimum clips t to the box.
    let (t, c) = ([0.3f32, -0.6, 1.7, -2.0], [1.0f32, 3.0, 0.5, 2.0]);
    let mut f = move |x: &[f32]| {
        let v = -0.5 * (0..4).map(|i| (c[i] * (x[i] - t[i]).powi(2)) as f64).sum::<f64>();
        Ok((v, (0..4).map(|i| -c[i] * (x[i] - t[i])).collect()))
    };
    // Its value, −½ (0.5 · 0.7² + 2 · 1²) = −1.1225, is reached to the stopping rule's tolerance
    // (2e-3 of |f|) from a large first trust region and from a small one.
    for (trust, near) in [(0.5, 1e-2), (0.02, 2e-2)] {
        let cfg = ScpConfig { iterations: 60, trust, ..ScpConfig::default() };
        let out = Scp::new(2, 2, false, cfg).maximise(&mut f, &[0.0; 4], &Limits::actions_only(2)).unwrap();
        for (x, want) in out.plan.iter().zip([0.3, -0.6, 1.0, -1.0]) {
            assert!((x - want).abs() < near, "first Δ {trust}: plan {:?}", out.plan);
        }
        assert!(out.value > -1.1225 - 2.5e-3 && out.value <= -1.1225 + 1e-9, "first Δ {trust}: {}", out.value);
    }
}

/// One joint at 0.9 with limits ±1 and deltas of up to 0.1 per step.
fn one_joint_near_its_limit() -> Limits {
    Limits {
        q0: vec![0.9],
        scale: ActionScale { centre: vec![0.0], half: vec![0.1] },
        joint_lower: vec![-1.0],
        joint_upper: vec![1.0],
        ee: None,
    }
}

#[test]
fn a_radius_around_an_infeasible_start_is_centred_on_a_feasible_plan() {
    // The joint at 0.9 (limit 1.0, deltas up to 0.1 per step) and a start plan that would
    // take it to 1.2: the first feasible plan on its way to standing still is 0.25 per step
    // (joint at 0.975), so the radius 0.1 allows [0.15, 0.35] per step, and pushing up uses
    // the 0.1 of range left: the actions sum to 1.
    let limits = one_joint_near_its_limit();
    let cfg = ScpConfig { radius: Some(0.1), ..ScpConfig::default() };
    let out = Scp::new(1, 3, false, cfg).maximise(&mut linear(vec![1.0; 3]), &[1.0; 3], &limits).unwrap();
    assert!(out.plan.iter().all(|a| (0.15 - 1e-6..=0.35 + 1e-6).contains(a)), "plan {:?}", out.plan);
    assert!((out.plan.iter().sum::<f32>() - 1.0).abs() < 1e-4, "plan {:?}", out.plan);
    assert!(limits.violation(&out.plan) <= 1e-9);
}

#[test]
fn joint_limits_bind_through_the_integration() {
    // One joint at 0.9, limit 1.0, deltas of up to 0.1 per step: three steps pushing up can
    // only use 0.1 of joint range in total.
    let limits = one_joint_near_its_limit();
    let mut scp = Scp::new(1, 3, false, ScpConfig::default());
    let out = scp.maximise(&mut linear(vec![1.0, 1.0, 1.0]), &[0.0; 3], &limits).unwrap();
    let total: f32 = out.plan.iter().sum();
    assert!((total - 1.0).abs() < 1e-4, "plan {:?} uses {total} of the 1.0 of range left", out.plan);
    assert!(limits.violation(&out.plan) <= 1e-9);
}

#[test]
fn a_cartesian_box_on_a_linear_arm_is_respected_exactly() {
    // p = (q0 + q1, q1, 0): the box x ≤ 0.15 binds after one step.
    let ee = EeLimit {
        lower: [-1.0, -1.0, -1.0],
        upper: [0.15, 1.0, 1.0],
        fk: Box::new(|q: &[f64]| ([q[0] + q[1], q[1], 0.0], vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0])),
    };
    let limits = Limits {
        q0: vec![0.0, 0.0],
        scale: ActionScale { centre: vec![0.0, 0.0], half: vec![0.1, 0.1] },
        joint_lower: vec![-5.0; 2],
        joint_upper: vec![5.0; 2],
        ee: Some(ee),
    };
    let mut scp = Scp::new(2, 3, true, ScpConfig::default());
    // Maximise Σ a: x_3 = 0.1 Σ a ≤ 0.15 caps the objective at 1.5, reached with x_3 = 0.15.
    let out = scp.maximise(&mut linear(vec![1.0; 6]), &[0.0; 6], &limits).unwrap();
    assert!(limits.violation(&out.plan) <= 1e-9, "plan {:?}", out.plan);
    let x: f64 = limits.targets(&out.plan).chunks_exact(2).map(|q| q[0] + q[1]).fold(f64::MIN, f64::max);
    assert!(x <= 0.15 + 1e-9 && x > 0.149, "the box binds: max x {x}, plan {:?}", out.plan);
    assert!((out.value - 1.5).abs() < 1e-3, "value {}", out.value);
}

/// Two joints with deltas up to 0.1 per step, joint 0 at `q0`, and a hand at x = q1 + q2 whose
/// box ends at x = 0.15.
fn summing_arm(q0: f64) -> Limits {
    Limits {
        q0: vec![q0, 0.0],
        scale: ActionScale { centre: vec![0.0, 0.0], half: vec![0.1, 0.1] },
        joint_lower: vec![-5.0; 2],
        joint_upper: vec![5.0; 2],
        ee: Some(EeLimit {
            lower: [-1.0, -1.0, -1.0],
            upper: [0.15, 1.0, 1.0],
            fk: Box::new(|q: &[f64]| ([q[0] + q[1], q[1], 0.0], vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0])),
        }),
    }
}

#[test]
fn a_steep_objective_does_not_buy_its_way_out_of_the_box() {
    // A trained critic's gradients are large: 1e5 per normalised unit here, against the slack
    // cost of 1e3 per metre. The box must still hold, from a feasible start and from π's
    // infeasible plan alike (training found plans 2 cm below the twin's box before this test).
    // The twin lets the measured hand settle up to 1 cm outside the box without ending the
    // episode, so plans also start from outside (x = 0.16 > 0.15).
    for (q0, start) in [(0.0, [0.0f32; 6]), (0.0, [1.0; 6]), (0.16, [1.0; 6]), (0.16, [0.0; 6])] {
        let limits = summing_arm(q0);
        let mut scp = Scp::new(2, 3, true, ScpConfig::default());
        let out = scp.maximise(&mut linear(vec![1e5; 6]), &start, &limits).unwrap();
        assert!(limits.violation(&out.plan) <= 1e-9, "q0 {q0}, from {start:?}: plan {:?} leaves the box", out.plan);
        let best = (0.15 - q0) / 0.1 * 1e5; // Σa ≤ (0.15 − q0) / 0.1
        assert!((out.value - best).abs() < 1.5e3, "q0 {q0}, from {start:?}: value {} of {best}", out.value);
    }
}

#[test]
fn from_a_pose_outside_the_box_the_plan_heads_back_in_even_without_iterations() {
    // The twin lets the hand settle just outside after a target on the boundary; standing
    // still is then infeasible too, so backing off toward it cannot help.
    let limits = summing_arm(0.16);
    let cfg = ScpConfig { iterations: 0, ..ScpConfig::default() };
    let out = Scp::new(2, 3, true, cfg).maximise(&mut linear(vec![1e5; 6]), &[1.0; 6], &limits).unwrap();
    assert!(limits.violation(&out.plan) <= 1e-9, "plan {:?} stays outside", out.plan);
}

/// f(x) = −½ Σ c_j (x_j − t_j)²: concave, optimum t clipped to the box.
fn bowl(c: Vec<f32>, t: Vec<f32>) -> impl FnMut(&[f32]) -> candle_core::Result<(f64, Vec<f32>)> {
    move |x: &[f32]| {
        let v = x.iter().zip(&c).zip(&t).map(|((x, c), t)| -0.5 * (c * (x - t) * (x - t)) as f64).sum();
        Ok((v, x.iter().zip(&c).zip(&t).map(|((x, c), t)| -c * (x - t)).collect()))
    }
}

#[test]
fn with_curvature_a_concave_objective_reaches_its_optimum_and_stops_there() {
    // Optimum (0.3, −0.2, 0.5, 1.0 clipped from 1.4): f* = −½·2·0.4² = −0.16. Curvatures 1–2.
    let (c, t) = (vec![1.0, 1.5, 1.2, 2.0], vec![0.3, -0.2, 0.5, 1.4]);
    let best = -0.16;
    let mut curved = Scp::new(2, 2, false, ScpConfig::default());
    let out = curved.maximise(&mut bowl(c.clone(), t.clone()), &[0.0; 4], &Limits::actions_only(2)).unwrap();
    assert!((out.value - best).abs() < 2e-3, "value {} of {best}, plan {:?}", out.value, out.plan);
    assert!(curved.solves < 20, "it stops where the predicted gain vanishes: {} solves", curved.solves);
    // The linear model gets no nearer, with more solves.
    let mut linear_model = Scp::new(2, 2, false, ScpConfig { curvature: false, ..ScpConfig::default() });
    let lin = linear_model.maximise(&mut bowl(c, t), &[0.0; 4], &Limits::actions_only(2)).unwrap();
    eprintln!("curved: {} in {} solves; linear: {} in {}", out.value, curved.solves, lin.value, linear_model.solves);
    assert!(out.value >= lin.value - 1e-6, "curved {} vs linear {}", out.value, lin.value);
    assert!(curved.solves < linear_model.solves);
}

#[test]
fn holding_keeps_the_feasible_part_of_pis_plan_and_stands_still_after_it() {
    // Actions 0.4 move each joint 0.04, so x rises 0.08 a step.
    // From q = 0 the second point (0.16) is outside: π's first action is kept, then standing
    // still. From q1 = 0.12 the first point (0.20) is already outside: the first action is
    // halved until it lands inside (0.2 → 0.16, 0.1 → 0.14), then standing still.
    for (q0, first) in [(0.0, 0.4f32), (0.12, 0.1)] {
        let limits = summing_arm(q0);
        let mut want = vec![0.0f32; 8];
        want[..2].copy_from_slice(&[first, first]);
        let held = hold(&[0.4; 8], &limits).expect("standing still is feasible");
        for (x, w) in held.iter().zip(&want) {
            assert!((x - w).abs() < 1e-6, "q0 {q0}: plan {held:?}, want {want:?}");
        }
    }
    // Where standing still is outside too, there is nothing to hold.
    let mut limits = one_joint_near_its_limit();
    limits.q0 = vec![1.01];
    assert_eq!(hold(&[1.0; 3], &limits), None);
}
