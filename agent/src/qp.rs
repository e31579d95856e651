//! A Clarabel QP kept across solves of one sparsity pattern: `min ½ xᵀPx + qᵀx` subject to
//! `Ax + s = b, s ≥ 0`. The first solve builds the solver (and its symbolic factorisation); later
//! ones overwrite P's and A's values, q and b in place. The safety filter and the SCP planner
//! solve one such QP per action or per iteration.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};

/// A solver reused across QPs of one pattern.
pub(crate) struct Qp {
    solver: Option<DefaultSolver<f64>>,
    settings: DefaultSettings<f64>,
}

impl Qp {
    /// A QP solved to Clarabel's tolerances, or to `tolerance` (gap and feasibility) where a few
    /// digits are enough: fewer interior-point iterations per solve.
    pub(crate) fn new(tolerance: Option<f64>) -> Self {
        // Data updates need presolve off and structural zeros kept (Clarabel refuses them
        // otherwise); the equilibration of the first QP is reapplied to later data by Clarabel.
        let mut settings = DefaultSettings {
            verbose: false,
            presolve_enable: false,
            input_sparse_dropzeros: false,
            ..Default::default()
        };
        if let Some(tol) = tolerance {
            (settings.tol_gap_abs, settings.tol_gap_rel, settings.tol_feas) = (tol, tol, tol);
            settings.tol_ktratio = tol * 10.0;
        }
        Self { solver: None, settings }
    }

    /// Solves the QP whose P and A have the values `p_values` and `a_values` in the patterns
    /// that `patterns` gives (called on the first solve only; every later call must keep them).
    /// Returns x, or `None` when Clarabel finds no solution. (Vectors, not slices: Clarabel's
    /// data updates take sized types.)
    #[allow(clippy::ptr_arg)]
    pub(crate) fn solve(
        &mut self,
        p_values: &Vec<f64>,
        q: &Vec<f64>,
        a_values: &Vec<f64>,
        b: &Vec<f64>,
        patterns: impl FnOnce() -> (CscMatrix<f64>, CscMatrix<f64>),
    ) -> Option<&[f64]> {
        match self.solver.as_mut() {
            Some(solver) => {
                solver.update_P(p_values).ok()?;
                solver.update_q(q).ok()?;
                solver.update_A(a_values).ok()?;
                solver.update_b(b).ok()?;
            }
            None => {
                let (mut p, mut a) = patterns();
                (p.nzval, a.nzval) = (p_values.clone(), a_values.clone());
                let cones = [NonnegativeConeT(b.len())];
                self.solver = Some(DefaultSolver::new(&p, q, &a, b, &cones, self.settings.clone()).ok()?);
            }
        }
        let solver = self.solver.as_mut()?;
        solver.solve();
        let solution = &solver.solution;
        matches!(solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved).then_some(&solution.x[..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reused_solver_gives_each_qps_own_closed_form_optimum() {
        // min ½(x₀² + x₁²) − c·x s.t. x₀ + x₁ ≤ 1: the optimum is c when c₀ + c₁ ≤ 1, else c
        // projected onto the line, c − ((c₀ + c₁ − 1)/2)(1, 1). Worked by hand for each c.
        let patterns = || {
            let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![0.0; 2]);
            let a = CscMatrix::new(1, 2, vec![0, 1, 2], vec![0, 0], vec![0.0; 2]);
            (p, a)
        };
        let mut qp = Qp::new(None);
        for (c, want) in [([0.2, 0.3], [0.2, 0.3]), ([1.0, 2.0], [0.0, 1.0]), ([0.9, 0.5], [0.7, 0.3])] {
            let x = qp.solve(&vec![1.0; 2], &vec![-c[0], -c[1]], &vec![1.0; 2], &vec![1.0], patterns).unwrap().to_vec();
            assert!((x[0] - want[0]).abs() < 1e-6 && (x[1] - want[1]).abs() < 1e-6, "{c:?}: {x:?}");
        }
    }
}
