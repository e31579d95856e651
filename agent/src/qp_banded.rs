//! A small interior-point QP solver for problems whose normal matrix is banded once the
//! variables are reordered: `min ½ xᵀPx + qᵀx` subject to `Ax ≤ b`, the same data as
//! [`crate::qp::Qp`] (Clarabel, its reference in the tests). The constrained planner's QPs are
//! such problems: each row couples the joints of one planned point, or of two neighbouring
//! points, so with the variables ordered point by point `P + AᵀWA` has a half-bandwidth of about
//! two points' variables, and one Newton step costs a banded Cholesky factorisation (O(n·w²))
//! instead of a general sparse one.
//!
//! Method: Mehrotra's predictor–corrector primal–dual interior point (Nocedal & Wright,
//! *Numerical Optimization*, 2nd ed., Alg. 16.4 for QPs with inequality constraints), with
//! slacks `s = b − Ax > 0` and multipliers `z > 0`; each step solves the reduced system
//! `(P + Aᵀ diag(z/s) A) Δx = r`. The ordering is reverse Cuthill–McKee on the pattern of
//! `P + AᵀA`, computed once per pattern.

use clarabel::algebra::CscMatrix;

/// Most interior-point iterations per solve.
const MAX_ITERS: usize = 60;
/// Added to the normal matrix's diagonal: keeps the factorisation defined where a variable is
/// bounded only through rows whose weight has collapsed.
const REGULARISATION: f64 = 1e-12;

/// The fixed structure of one pattern: A's rows, P's entries and the banded ordering.
struct Structure {
    n: usize,
    /// Row r of A: (column, index into A's values).
    rows: Vec<Vec<(usize, usize)>>,
    /// P's upper-triangle entries: (row, column, index into P's values).
    p_entries: Vec<(usize, usize, usize)>,
    /// Position of each variable in the banded order.
    position: Vec<usize>,
    /// Half-bandwidth in that order.
    band: usize,
}

/// An interior-point QP solver reused across QPs of one pattern.
pub(crate) struct BandedQp {
    tolerance: f64,
    structure: Option<Structure>,
    x: Vec<f64>,
    /// Newton iterations of the last solve.
    pub(crate) iterations: usize,
}

impl BandedQp {
    /// A solver that stops when the residuals and the gap are below `tolerance` (relative to
    /// the data's size).
    pub(crate) fn new(tolerance: f64) -> Self {
        Self { tolerance, structure: None, x: Vec::new(), iterations: 0 }
    }

    /// Solves the QP whose P (upper triangle) and A have the values `p_values` and `a_values`
    /// in the patterns that `patterns` gives (called on the first solve only; later calls must
    /// keep them). Returns x, or `None` when it does not converge (an infeasible QP).
    pub(crate) fn solve(
        &mut self,
        p_values: &[f64],
        q: &[f64],
        a_values: &[f64],
        b: &[f64],
        patterns: impl FnOnce() -> (CscMatrix<f64>, CscMatrix<f64>),
    ) -> Option<&[f64]> {
        if self.structure.is_none() {
            let (p, a) = patterns();
            self.structure = Some(Structure::new(&p, &a));
        }
        let st = self.structure.as_ref().expect("built above");
        // Mehrotra's start saves most iterations, but on a badly scaled QP its shifted point can
        // land where the iteration stalls: then the plain start, which always converges on a
        // feasible QP.
        let (x, iterations) = interior_point(st, p_values, q, a_values, b, self.tolerance, true)
            .or_else(|| interior_point(st, p_values, q, a_values, b, self.tolerance, false))?;
        (self.x, self.iterations) = (x, iterations);
        Some(&self.x)
    }
}

impl Structure {
    fn new(p: &CscMatrix<f64>, a: &CscMatrix<f64>) -> Self {
        let n = a.n;
        let mut rows = vec![Vec::new(); a.m];
        for col in 0..n {
            for idx in a.colptr[col]..a.colptr[col + 1] {
                rows[a.rowval[idx]].push((col, idx));
            }
        }
        let mut p_entries = Vec::new();
        for col in 0..p.n {
            for idx in p.colptr[col]..p.colptr[col + 1] {
                p_entries.push((p.rowval[idx], col, idx));
            }
        }
        // The pattern of P + AᵀA, for the ordering.
        let mut adjacent = vec![Vec::new(); n];
        let mut link = |i: usize, j: usize| {
            if i != j {
                adjacent[i].push(j);
                adjacent[j].push(i);
            }
        };
        p_entries.iter().for_each(|&(i, j, _)| link(i, j));
        for row in &rows {
            for (k, &(i, _)) in row.iter().enumerate() {
                row[k + 1..].iter().for_each(|&(j, _)| link(i, j));
            }
        }
        adjacent.iter_mut().for_each(|a| {
            a.sort_unstable();
            a.dedup();
        });
        let order = reverse_cuthill_mckee(&adjacent);
        let mut position = vec![0; n];
        order.iter().enumerate().for_each(|(pos, &var)| position[var] = pos);
        let band = (0..n)
            .flat_map(|i| adjacent[i].iter().map(move |&j| (i, j)))
            .fold(0, |w, (i, j)| w.max(position[i].abs_diff(position[j])));
        Self { n, rows, p_entries, position, band }
    }

    /// y = A x.
    fn a_times(&self, a: &[f64], x: &[f64], y: &mut [f64]) {
        for (r, row) in self.rows.iter().enumerate() {
            y[r] = row.iter().map(|&(c, idx)| a[idx] * x[c]).sum();
        }
    }

    /// y = Aᵀ v.
    fn at_times(&self, a: &[f64], v: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|y| *y = 0.0);
        for (r, row) in self.rows.iter().enumerate() {
            row.iter().for_each(|&(c, idx)| y[c] += a[idx] * v[r]);
        }
    }

    /// y = P x with P given by its upper triangle.
    fn p_times(&self, p: &[f64], x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|y| *y = 0.0);
        for &(i, j, idx) in &self.p_entries {
            y[i] += p[idx] * x[j];
            if i != j {
                y[j] += p[idx] * x[i];
            }
        }
    }

    /// The banded lower triangle of P + Aᵀ diag(w) A (+ regularisation), in the banded order.
    fn normal_matrix(&self, p: &[f64], a: &[f64], w: &[f64]) -> Band {
        let mut m = Band::zeros(self.n, self.band);
        for &(i, j, idx) in &self.p_entries {
            m.add(self.position[i], self.position[j], p[idx]);
        }
        for (r, row) in self.rows.iter().enumerate() {
            for (k, &(i, ii)) in row.iter().enumerate() {
                for &(j, jj) in &row[k..] {
                    m.add(self.position[i], self.position[j], w[r] * a[ii] * a[jj]);
                }
            }
        }
        (0..self.n).for_each(|i| m.add(i, i, REGULARISATION));
        m
    }
}

/// A symmetric banded matrix's lower triangle: `data[i * (band + 1) + (i − j)]` is entry (i, j)
/// for `i − band ≤ j ≤ i`.
struct Band {
    n: usize,
    band: usize,
    data: Vec<f64>,
}

impl Band {
    fn zeros(n: usize, band: usize) -> Self {
        Self { n, band, data: vec![0.0; n * (band + 1)] }
    }

    /// Adds `v` at (i, j) and, by symmetry, (j, i).
    fn add(&mut self, i: usize, j: usize, v: f64) {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        self.data[i * (self.band + 1) + (i - j)] += v;
    }

    fn at(&self, i: usize, j: usize) -> f64 {
        self.data[i * (self.band + 1) + (i - j)]
    }

    /// In-place Cholesky factor L (M = L Lᵀ) within the band; `None` if M is not positive definite.
    fn factor(&mut self) -> Option<()> {
        let w = self.band + 1;
        for i in 0..self.n {
            let lo = i.saturating_sub(self.band);
            for j in lo..=i {
                let mut sum = self.at(i, j);
                for k in lo.max(j.saturating_sub(self.band))..j {
                    sum -= self.at(i, k) * self.at(j, k);
                }
                if i == j {
                    if sum <= 0.0 || !sum.is_finite() {
                        return None;
                    }
                    self.data[i * w] = sum.sqrt();
                } else {
                    self.data[i * w + (i - j)] = sum / self.at(j, j);
                }
            }
        }
        Some(())
    }

    /// Solves L Lᵀ x = r in place.
    fn solve(&self, r: &mut [f64]) {
        for i in 0..self.n {
            let lo = i.saturating_sub(self.band);
            let s: f64 = (lo..i).map(|k| self.at(i, k) * r[k]).sum();
            r[i] = (r[i] - s) / self.at(i, i);
        }
        for i in (0..self.n).rev() {
            let hi = (i + self.band).min(self.n - 1);
            let s: f64 = (i + 1..=hi).map(|k| self.at(k, i) * r[k]).sum();
            r[i] = (r[i] - s) / self.at(i, i);
        }
    }
}

/// Reverse Cuthill–McKee: a breadth-first order from a least-connected variable, neighbours by
/// increasing degree, reversed; one component after another.
fn reverse_cuthill_mckee(adjacent: &[Vec<usize>]) -> Vec<usize> {
    let n = adjacent.len();
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let start = (0..n).filter(|&v| !seen[v]).min_by_key(|&v| adjacent[v].len()).expect("one left");
        seen[start] = true;
        let mut head = order.len();
        order.push(start);
        while head < order.len() {
            let v = order[head];
            head += 1;
            let mut next: Vec<usize> = adjacent[v].iter().copied().filter(|&u| !seen[u]).collect();
            next.sort_by_key(|&u| adjacent[u].len());
            for u in next {
                seen[u] = true;
                order.push(u);
            }
        }
    }
    order.reverse();
    order
}

/// Mehrotra's predictor–corrector on `min ½xᵀPx + qᵀx, Ax ≤ b`; x and the iterations taken.
fn interior_point(
    st: &Structure,
    p: &[f64],
    q: &[f64],
    a: &[f64],
    b: &[f64],
    tolerance: f64,
    mehrotra_start: bool,
) -> Option<(Vec<f64>, usize)> {
    let (n, m) = (st.n, b.len());
    let scale_d = 1.0 + q.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let mut x = vec![0.0; n];
    // The trivial point every slack at least 1 and every multiplier 1, from which the first
    // iteration computes the start (below).
    let mut s: Vec<f64> = b.iter().map(|&bi| bi.max(1.0)).collect();
    let mut z = vec![1.0; m];
    let (mut ax, mut px, mut atz) = (vec![0.0; m], vec![0.0; n], vec![0.0; n]);
    let (mut rd, mut rp) = (vec![0.0; n], vec![0.0; m]);
    let (mut dx, mut ds, mut dz) = (vec![0.0; n], vec![0.0; m], vec![0.0; m]);
    let mut tmp = vec![0.0; m];
    for iteration in 0..MAX_ITERS {
        st.a_times(a, &x, &mut ax);
        st.p_times(p, &x, &mut px);
        st.at_times(a, &z, &mut atz);
        (0..n).for_each(|i| rd[i] = px[i] + q[i] + atz[i]);
        (0..m).for_each(|r| rp[r] = ax[r] + s[r] - b[r]);
        let gap: f64 = s.iter().zip(&z).map(|(s, z)| s * z).sum();
        let objective: f64 = (0..n).map(|i| 0.5 * x[i] * px[i] + q[i] * x[i]).sum();
        // Each row's residual relative to its own bound: rows far from binding (b ~ 1e6) would
        // otherwise loosen the test for all.
        let primal = rp.iter().zip(b).fold(0.0f64, |m, (r, b)| m.max(r.abs() / (1.0 + b.abs())));
        let dual = rd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if primal <= tolerance && dual <= tolerance * scale_d && gap <= tolerance * (1.0 + objective.abs()) {
            return Some((x, iteration));
        }
        let mu = gap / m as f64;
        let w: Vec<f64> = s.iter().zip(&z).map(|(s, z)| z / s).collect();
        let mut normal = st.normal_matrix(p, a, &w);
        normal.factor()?;
        // Affine step (centring 0): complementarity residual −s∘z.
        let step = |rc: &[f64], dx: &mut [f64], ds: &mut [f64], dz: &mut [f64], tmp: &mut [f64]| {
            // Eliminating Δs = −r_p − AΔx and Δz = (rc − zΔs)/s from the Newton system leaves
            // (P + AᵀWA) Δx = −r_d − Aᵀ(W r_p + rc/s).
            (0..m).for_each(|r| tmp[r] = w[r] * rp[r] + rc[r] / s[r]);
            st.at_times(a, tmp, dx);
            let mut perm = vec![0.0; n];
            (0..n).for_each(|i| perm[st.position[i]] = -rd[i] - dx[i]);
            normal.solve(&mut perm);
            (0..n).for_each(|i| dx[i] = perm[st.position[i]]);
            st.a_times(a, dx, ds);
            (0..m).for_each(|r| {
                ds[r] = -rp[r] - ds[r];
                dz[r] = (rc[r] - z[r] * ds[r]) / s[r];
            });
        };
        let rc_aff: Vec<f64> = s.iter().zip(&z).map(|(s, z)| -s * z).collect();
        step(&rc_aff, &mut dx, &mut ds, &mut dz, &mut tmp);
        if iteration == 0 && mehrotra_start {
            // Mehrotra's starting point (Nocedal & Wright, Sec. 14.2, for LPs): the full affine
            // step from the trivial point, shifted back into the positive orthant and then
            // centred, so that multipliers start near the size the dual residual asks for (the
            // slack columns' cost is 1e3 where the rest is about 1).
            (0..n).for_each(|i| x[i] += dx[i]);
            (0..m).for_each(|r| {
                s[r] += ds[r];
                z[r] += dz[r];
            });
            let shift_s = (-1.5 * s.iter().copied().fold(f64::INFINITY, f64::min)).max(0.0);
            let shift_z = (-1.5 * z.iter().copied().fold(f64::INFINITY, f64::min)).max(0.0);
            s.iter_mut().for_each(|v| *v += shift_s);
            z.iter_mut().for_each(|v| *v += shift_z);
            let sz: f64 = s.iter().zip(&z).map(|(s, z)| s * z).sum();
            let (sum_s, sum_z) = (s.iter().sum::<f64>(), z.iter().sum::<f64>());
            let (cs, cz) = (0.5 * sz / sum_z.max(1e-300), 0.5 * sz / sum_s.max(1e-300));
            s.iter_mut().for_each(|v| *v = (*v + cs).max(1e-12));
            z.iter_mut().for_each(|v| *v = (*v + cz).max(1e-12));
            continue;
        }
        let alpha_aff = longest(&s, &ds).min(longest(&z, &dz));
        let mu_aff: f64 =
            (0..m).map(|r| (s[r] + alpha_aff * ds[r]) * (z[r] + alpha_aff * dz[r])).sum::<f64>() / m as f64;
        let sigma = (mu_aff / mu).powi(3);
        let rc: Vec<f64> = (0..m).map(|r| sigma * mu - s[r] * z[r] - ds[r] * dz[r]).collect();
        step(&rc, &mut dx, &mut ds, &mut dz, &mut tmp);
        let alpha = (0.99 * longest(&s, &ds).min(longest(&z, &dz))).min(1.0);
        (0..n).for_each(|i| x[i] += alpha * dx[i]);
        (0..m).for_each(|r| {
            s[r] += alpha * ds[r];
            z[r] += alpha * dz[r];
        });
    }
    None
}

/// The largest α ≤ 1 with v + α d ≥ 0.
fn longest(v: &[f64], d: &[f64]) -> f64 {
    v.iter().zip(d).filter(|(_, &d)| d < 0.0).map(|(&v, &d)| -v / d).fold(1.0, f64::min)
}

#[cfg(test)]
#[path = "qp_banded_tests.rs"]
mod tests;
