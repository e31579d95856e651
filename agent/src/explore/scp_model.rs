//! The data of the constrained planner's convex subproblem (explore/scp.rs): the constraint
//! matrix's fixed pattern and its Jacobian entries, the curvature term's pattern and values, and
//! the curvature estimate itself. The pattern never changes within a problem size, which is what
//! lets one Clarabel solver be reused with new data each iteration.

use clarabel::algebra::CscMatrix;

/// The model's gain `g·(t d) − σ/2 ‖t d‖²` for a fraction `t` of the step `d`.
pub(super) fn model_gain(grad: &[f32], step: &[f64], sigma: f64, t: f64) -> f64 {
    step.iter().zip(grad).map(|(&d, &g)| g as f64 * t * d - 0.5 * sigma * (t * d) * (t * d)).sum()
}

/// The curvature of −f along the step from `plan` to `next` (Barzilai–Borwein: −Δg·Δa / ‖Δa‖²),
/// kept within a factor of the last estimate's reach; where f curves upward along the step (or
/// the step is empty), the last estimate is halved, so the trust region alone bounds the step.
pub(super) fn curvature(plan: &[f32], next: &[f32], grad: &[f32], next_grad: &[f32], last: f64) -> f64 {
    let (mut sy, mut ss) = (0.0f64, 0.0f64);
    for j in 0..plan.len() {
        let d = (next[j] - plan[j]) as f64;
        sy -= d * (next_grad[j] - grad[j]) as f64;
        ss += d * d;
    }
    if ss > 0.0 && sy > 0.0 {
        sy / ss
    } else {
        last * 0.5
    }
}

/// The pattern of ½‖Δa‖² in the variables (upper triangle): with Δa_k = (δq_k − δq_{k−1}) / half
/// per joint, a path Laplacian per joint: 2 on the diagonal (1 for the last point), −1 between
/// neighbours. Slack columns are empty.
pub(super) fn curvature_pattern(n: usize, s: usize, has_ee: bool) -> CscMatrix<f64> {
    let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..s {
        for i in 0..n {
            if k > 0 {
                rows.push((k - 1) * n + i);
                cols.push(k * n + i);
                vals.push(-1.0);
            }
            rows.push(k * n + i);
            cols.push(k * n + i);
            vals.push(if k + 1 < s { 2.0 } else { 1.0 });
        }
    }
    let vars = n * s + if has_ee { 3 * s } else { 0 };
    CscMatrix::new_from_triplets(vars, vars, rows, cols, vals)
}

/// The pattern's values for curvature `sigma` (per normalised action): entry × σ / half².
pub(super) fn curvature_values(p: &CscMatrix<f64>, sigma: f64, half: &[f64], n: usize) -> Vec<f64> {
    let mut values = p.nzval.clone();
    // Slack columns are empty: only joint columns are scaled.
    for col in 0..p.n {
        let h = half[col % n];
        for v in &mut values[p.colptr[col]..p.colptr[col + 1]] {
            *v *= sigma / (h * h);
        }
    }
    values
}

/// The constraint matrix's fixed pattern (values are placeholders for the Jacobian blocks).
/// Rows: action/trust pairs, joint-box pairs, Cartesian pairs, slack signs. Columns: δq_1 …
/// δq_{H+1} (n each), then ξ_1 … ξ_{H+1} (3 each).
pub(super) fn pattern(n: usize, s: usize, has_ee: bool) -> CscMatrix<f64> {
    let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    let mut row = 0;
    let var = |k: usize, i: usize| k * n + i;
    for k in 0..s {
        for i in 0..n {
            // δq_k − δq_{k−1} ≤ …, and −(δq_k − δq_{k−1}) ≤ …
            for sign in [1.0, -1.0] {
                rows.push(row);
                cols.push(var(k, i));
                vals.push(sign);
                if k > 0 {
                    rows.push(row);
                    cols.push(var(k - 1, i));
                    vals.push(-sign);
                }
                row += 1;
            }
        }
    }
    for k in 0..s {
        for i in 0..n {
            for sign in [1.0, -1.0] {
                rows.push(row);
                cols.push(var(k, i));
                vals.push(sign);
                row += 1;
            }
        }
    }
    if has_ee {
        let xi = |k: usize, c: usize| n * s + 3 * k + c;
        for k in 0..s {
            for c in 0..3 {
                for sign in [1.0, -1.0] {
                    for i in 0..n {
                        rows.push(row);
                        cols.push(var(k, i));
                        vals.push(sign); // replaced by ±J[c][i] each iteration
                    }
                    rows.push(row);
                    cols.push(xi(k, c));
                    vals.push(-1.0);
                    row += 1;
                }
            }
        }
        for k in 0..s {
            for c in 0..3 {
                rows.push(row);
                cols.push(xi(k, c));
                vals.push(-1.0);
                row += 1;
            }
        }
    }
    CscMatrix::new_from_triplets(row, n * s + if has_ee { 3 * s } else { 0 }, rows, cols, vals)
}

/// Writes ±J into the Cartesian rows' entries of `values` (CSC order of `pattern`).
#[allow(clippy::needless_range_loop)] // a CSC column is a range of indices into two arrays
pub(super) fn fill_jacobians(a: &CscMatrix<f64>, values: &mut [f64], jac: &[Vec<f64>], n: usize, s: usize) {
    let first_cart_row = 4 * n * s;
    for col in 0..n * s {
        let (k, i) = (col / n, col % n);
        for idx in a.colptr[col]..a.colptr[col + 1] {
            let r = a.rowval[idx];
            if r >= first_cart_row && r < first_cart_row + 6 * s {
                let local = r - first_cart_row;
                let (point, c, sign) = (local / 6, (local % 6) / 2, if local % 2 == 0 { 1.0 } else { -1.0 });
                debug_assert_eq!(point, k, "a Cartesian row touches its own point's joints only");
                values[idx] = sign * jac[k][c * n + i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curvature_term_is_sigma_half_the_squared_action_steps() {
        // ½ xᵀPx (P from its upper triangle) against σ/2 Σ_k ‖(x_k − x_{k−1}) / half‖², x_{−1} = 0.
        let (n, s, sigma, half) = (2, 3, 0.7, [0.5, 2.0]);
        let p = curvature_pattern(n, s, true);
        let values = curvature_values(&p, sigma, &half, n);
        let x: Vec<f64> = (0..p.n).map(|j| ((j * 7) % 5) as f64 - 2.0).collect();
        let mut quad = 0.0;
        for col in 0..p.n {
            let range = p.colptr[col]..p.colptr[col + 1];
            for (&row, &v) in p.rowval[range.clone()].iter().zip(&values[range]) {
                let both = if row == col { 1.0 } else { 2.0 };
                quad += 0.5 * both * v * x[row] * x[col];
            }
        }
        let mut want = 0.0;
        for k in 0..s {
            for i in 0..n {
                let prev = if k > 0 { x[(k - 1) * n + i] } else { 0.0 };
                let d = (x[k * n + i] - prev) / half[i];
                want += 0.5 * sigma * d * d;
            }
        }
        assert!((quad - want).abs() < 1e-12, "{quad} vs {want}");
    }

    #[test]
    fn the_curvature_estimate_is_barzilai_borweins() {
        // f = −½·3‖x‖²: Δg = −3Δx, so −Δg·Δx / ‖Δx‖² = 3. Upward curvature halves the last one.
        let (a, b) = ([0.0f32, 1.0], [0.5f32, 0.0]);
        let g = |x: &[f32; 2]| [-3.0 * x[0], -3.0 * x[1]];
        assert!((curvature(&a, &b, &g(&a), &g(&b), 9.0) - 3.0).abs() < 1e-6);
        let up = |x: &[f32; 2]| [3.0 * x[0], 3.0 * x[1]];
        assert_eq!(curvature(&a, &b, &up(&a), &up(&b), 8.0), 4.0);
    }
}
