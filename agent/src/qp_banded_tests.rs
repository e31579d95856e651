//! The banded interior-point solver against closed-form optima and against Clarabel
//! ([`crate::qp::Qp`]) on random QPs of the planner's shape.

use super::*;
use crate::qp::Qp;
use rand::{Rng, SeedableRng};

fn csc(m: usize, n: usize, triplets: &[(usize, usize, f64)]) -> CscMatrix<f64> {
    let (r, c, v): (Vec<_>, Vec<_>, Vec<_>) = triplets.iter().map(|&(r, c, v)| (r, c, v)).fold(
        (Vec::new(), Vec::new(), Vec::new()),
        |(mut r, mut c, mut v), (a, b, x)| {
            r.push(a);
            c.push(b);
            v.push(x);
            (r, c, v)
        },
    );
    CscMatrix::new_from_triplets(m, n, r, c, v)
}

#[test]
fn each_qp_gets_its_closed_form_optimum() {
    // min ½(x₀² + x₁²) − c·x s.t. x₀ + x₁ ≤ 1 (the Clarabel wrapper's test, worked by hand).
    let patterns = || (csc(2, 2, &[(0, 0, 0.0), (1, 1, 0.0)]), csc(1, 2, &[(0, 0, 0.0), (0, 1, 0.0)]));
    let mut qp = BandedQp::new(1e-9);
    for (c, want) in [([0.2, 0.3], [0.2, 0.3]), ([1.0, 2.0], [0.0, 1.0]), ([0.9, 0.5], [0.7, 0.3])] {
        let x = qp.solve(&[1.0; 2], &[-c[0], -c[1]], &[1.0; 2], &[1.0], patterns).unwrap().to_vec();
        assert!((x[0] - want[0]).abs() < 1e-7 && (x[1] - want[1]).abs() < 1e-7, "{c:?}: {x:?}");
    }
}

#[test]
fn a_linear_program_goes_to_its_vertex() {
    // max x₀ + 2x₁ s.t. 0 ≤ x ≤ 1, x₀ + x₁ ≤ 1.5: the vertex (0.5, 1), by hand.
    let a = csc(5, 2, &[(0, 0, 1.0), (1, 0, -1.0), (2, 1, 1.0), (3, 1, -1.0), (4, 0, 1.0), (4, 1, 1.0)]);
    let p = csc(2, 2, &[]);
    let mut qp = BandedQp::new(1e-9);
    let x = qp.solve(&[], &[-1.0, -2.0], &a.nzval.clone(), &[1.0, 0.0, 1.0, 0.0, 1.5], || (p, a)).unwrap().to_vec();
    assert!((x[0] - 0.5).abs() < 1e-7 && (x[1] - 1.0).abs() < 1e-7, "{x:?}");
}

#[test]
fn an_infeasible_qp_has_no_solution() {
    // x ≤ −1 and −x ≤ −1 (x ≥ 1).
    let a = csc(2, 1, &[(0, 0, 1.0), (1, 0, -1.0)]);
    let p = csc(1, 1, &[(0, 0, 1.0)]);
    let mut qp = BandedQp::new(1e-9);
    assert!(qp.solve(&[1.0], &[0.0], &[1.0, -1.0], &[-1.0, -1.0], || (p, a)).is_none());
}

/// A random QP shaped like the planner's: `s` points of `n` variables, box rows on each variable,
/// difference rows between neighbouring points, a few dense rows within each point, and a
/// path-Laplacian curvature (scaled by `sigma`, 0 for an LP).
fn planner_like(
    rng: &mut impl Rng,
    n: usize,
    s: usize,
    sigma: f64,
) -> (CscMatrix<f64>, CscMatrix<f64>, Vec<f64>, Vec<f64>) {
    let v = |k: usize, i: usize| k * n + i;
    let (mut a, mut b, mut row) = (Vec::new(), Vec::new(), 0);
    let mut push_row = |entries: Vec<(usize, f64)>, bound: f64, a: &mut Vec<(usize, usize, f64)>| {
        entries.into_iter().for_each(|(c, x)| a.push((row, c, x)));
        b.push(bound);
        row += 1;
    };
    for k in 0..s {
        for i in 0..n {
            for sign in [1.0, -1.0] {
                push_row(vec![(v(k, i), sign)], rng.random_range(0.05..1.0), &mut a);
                let mut d = vec![(v(k, i), sign)];
                if k > 0 {
                    d.push((v(k - 1, i), -sign));
                }
                push_row(d, rng.random_range(0.0..0.5), &mut a);
            }
        }
        for _ in 0..3 {
            let entries: Vec<(usize, f64)> = (0..n).map(|i| (v(k, i), rng.random_range(-1.0..1.0))).collect();
            push_row(entries, rng.random_range(0.0..0.3), &mut a);
        }
    }
    let mut p = Vec::new();
    for k in 0..s {
        for i in 0..n {
            p.push((v(k, i), v(k, i), sigma * if k + 1 < s { 2.0 } else { 1.0 }));
            if k > 0 {
                p.push((v(k - 1, i), v(k, i), -sigma));
            }
        }
    }
    let vars = n * s;
    let q: Vec<f64> = (0..vars).map(|_| rng.random_range(-1.0..1.0)).collect();
    (csc(vars, vars, &p), csc(b.len(), vars, &a), q, b)
}

#[test]
fn it_finds_clarabels_optimum_on_random_planner_shaped_qps() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    for case in 0..40 {
        let sigma = if case % 4 == 0 { 0.0 } else { rng.random_range(0.1..5.0) };
        let (p, a, q, b) = planner_like(&mut rng, 6, 11, sigma);
        let objective = |x: &[f64]| {
            let mut px = vec![0.0; x.len()];
            for col in 0..p.n {
                for idx in p.colptr[col]..p.colptr[col + 1] {
                    let (r, v) = (p.rowval[idx], p.nzval[idx]);
                    px[r] += v * x[col];
                    if r != col {
                        px[col] += v * x[r];
                    }
                }
            }
            (0..x.len()).map(|i| 0.5 * x[i] * px[i] + q[i] * x[i]).sum::<f64>()
        };
        let mut reference = Qp::new(None);
        let want = reference.solve(&p.nzval, &q, &a.nzval, &b, || (p.clone(), a.clone())).unwrap().to_vec();
        let mut banded = BandedQp::new(1e-9);
        let got = banded.solve(&p.nzval, &q, &a.nzval, &b, || (p.clone(), a.clone())).unwrap().to_vec();
        let (fw, fg) = (objective(&want), objective(&got));
        assert!((fw - fg).abs() <= 1e-6 * (1.0 + fw.abs()), "case {case}: objective {fg} against Clarabel's {fw}");
        let mut ax = vec![0.0; b.len()];
        for (col, &x) in got.iter().enumerate() {
            for idx in a.colptr[col]..a.colptr[col + 1] {
                ax[a.rowval[idx]] += a.nzval[idx] * x;
            }
        }
        let worst = ax.iter().zip(&b).fold(0.0f64, |m, (ax, b)| m.max(ax - b));
        assert!(worst <= 1e-7, "case {case}: a row exceeds its bound by {worst}");
        assert!(banded.iterations < MAX_ITERS, "case {case}");
    }
}

#[test]
fn the_ordering_makes_a_chain_banded() {
    // A path's pattern in a scrambled order: reverse Cuthill–McKee recovers half-bandwidth 1.
    let n = 9;
    let scramble = [4, 7, 0, 2, 8, 5, 1, 6, 3];
    let triplets: Vec<(usize, usize, f64)> = (0..n - 1).map(|k| (scramble[k], scramble[k + 1], 1.0)).collect();
    let upper: Vec<(usize, usize, f64)> = triplets.iter().map(|&(i, j, v)| (i.min(j), i.max(j), v)).collect();
    let st = Structure::new(&csc(n, n, &upper), &csc(0, n, &[]));
    assert_eq!(st.band, 1);
}

#[test]
fn it_is_more_accurate_than_the_clarabel_setting_the_planner_used() {
    // The planner's QPs went to Clarabel at gap and feasibility 1e-6 (`Qp::new(Some(1e-6))`) and
    // go to this solver at 1e-8. Against Clarabel at 1e-10 as the reference optimum, this
    // solver's objective is within 1e-7 (relative) on every QP, and over all of them at least ten
    // times closer than the 1e-6 setting's (measured: 6e-10 against 6e-8 on average). So the
    // planner's lower value at H = 10 was not a less accurate solve (BENCHMARKS.md, 2026-12-24).
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let (mut banded_total, mut loose_total) = (0.0, 0.0);
    for case in 0..40 {
        let sigma = if case % 4 == 0 { 0.0 } else { rng.random_range(0.1..5.0) };
        let (p, a, q, b) = planner_like(&mut rng, 6, 11, sigma);
        let objective = |x: &[f64]| {
            let mut px = vec![0.0; x.len()];
            Structure::new(&p, &a).p_times(&p.nzval, x, &mut px);
            (0..x.len()).map(|i| 0.5 * x[i] * px[i] + q[i] * x[i]).sum::<f64>()
        };
        let solve_with =
            |qp: &mut Qp| qp.solve(&p.nzval, &q, &a.nzval, &b, || (p.clone(), a.clone())).map(|x| x.to_vec());
        let reference = objective(&solve_with(&mut Qp::new(Some(1e-10))).unwrap());
        let loose = objective(&solve_with(&mut Qp::new(Some(1e-6))).unwrap());
        let got = BandedQp::new(1e-8).solve(&p.nzval, &q, &a.nzval, &b, || (p.clone(), a.clone())).unwrap().to_vec();
        let error = (objective(&got) - reference).abs() / (1e-3 + reference.abs());
        assert!(error <= 1e-7, "case {case}: objective {} against {reference}", objective(&got));
        banded_total += error;
        loose_total += (loose - reference).abs() / (1e-3 + reference.abs());
    }
    eprintln!(
        "mean relative objective error: banded {:.1e}, Clarabel at 1e-6 {:.1e}",
        banded_total / 40.0,
        loose_total / 40.0
    );
    assert!(10.0 * banded_total <= loose_total, "banded {banded_total:.2e} against Clarabel at 1e-6 {loose_total:.2e}");
}
