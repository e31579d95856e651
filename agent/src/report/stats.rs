//! Statistics over seeds and the Savitzky–Golay smoother of the paper's figures.

use super::ReportError;

/// Two-sided 95 % quantiles (the 0.975 quantile) of Student's t for 1..=30 degrees of freedom,
/// from the standard t table (three decimals, as printed in statistics textbooks).
const T_975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131, 2.120,
    2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
];

/// The 0.975 quantile of Student's t with `dof` degrees of freedom: the standard table for
/// 1..=30, the normal 1.96 beyond, NaN for 0 (no spread can be estimated from one value).
pub fn t_975(dof: usize) -> f64 {
    match dof {
        0 => f64::NAN,
        1..=30 => T_975[dof - 1],
        _ => 1.96,
    }
}

/// Mean, spread and confidence of one set of values (one episode across runs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// How many values.
    pub n: usize,
    /// Their mean (NaN for none).
    pub mean: f64,
    /// Their sample standard deviation, ddof = 1 (NaN for fewer than two).
    pub std: f64,
    /// Half-width of the 95 % confidence interval of the mean, `t_975(n − 1) · std / √n`
    /// (NaN for fewer than two).
    pub ci95: f64,
}

impl Summary {
    /// Lower end of the 95 % confidence interval.
    pub fn ci_low(&self) -> f64 {
        self.mean - self.ci95
    }

    /// Upper end of the 95 % confidence interval.
    pub fn ci_high(&self) -> f64 {
        self.mean + self.ci95
    }
}

/// Summarises `values`, leaving out NaNs (a run that logged no value there).
pub fn summarize(values: &[f64]) -> Summary {
    let v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    let n = v.len();
    let mean = if n == 0 { f64::NAN } else { v.iter().sum::<f64>() / n as f64 };
    let std =
        if n < 2 { f64::NAN } else { (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() };
    let ci95 = t_975(n.saturating_sub(1)) * std / (n as f64).sqrt();
    Summary { n, mean, std, ci95 }
}

/// Per-episode summaries across runs: element k summarises episode k of every run that has one,
/// so runs of unequal length shrink `n` towards the end instead of being cut.
pub fn aggregate(runs: &[Vec<f64>]) -> Vec<Summary> {
    let len = runs.iter().map(Vec::len).max().unwrap_or(0);
    (0..len).map(|k| summarize(&runs.iter().filter_map(|r| r.get(k).copied()).collect::<Vec<_>>())).collect()
}

/// A Savitzky–Golay smoother: a least-squares polynomial over a centred window.
///
/// Interior points take the window's fit at its centre (for order 1 the moving average); the
/// first and last half-windows take the fit of the first and last full window at their own
/// positions, as scipy's `savgol_filter(mode="interp")` does. A series shorter than the window is
/// smoothed with the largest odd window that fits it (one polynomial over the whole series when
/// its length is odd); a series that leaves no more points than the order is returned as is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SavGol {
    window: usize,
    order: usize,
}

impl SavGol {
    /// The paper's filter: window 21, first-order polynomials.
    pub const PAPER: SavGol = SavGol { window: 21, order: 1 };

    /// A filter with an odd `window` longer than `order`.
    pub fn new(window: usize, order: usize) -> Result<SavGol, ReportError> {
        if window % 2 == 0 || window <= order {
            return Err(ReportError::InvalidSmoothing { window, order });
        }
        Ok(SavGol { window, order })
    }

    /// The window length.
    pub fn window(&self) -> usize {
        self.window
    }

    /// The polynomial order.
    pub fn order(&self) -> usize {
        self.order
    }

    /// The smoothed series, as long as `y`.
    pub fn apply(&self, y: &[f64]) -> Vec<f64> {
        let n = y.len();
        let largest_odd = if n % 2 == 1 { n } else { n.saturating_sub(1) };
        let w = self.window.min(largest_odd);
        if w <= self.order {
            return y.to_vec();
        }
        let h = projection(w, self.order);
        let half = w / 2;
        let dot = |row: &[f64], start: usize| row.iter().zip(&y[start..start + w]).map(|(a, b)| a * b).sum::<f64>();
        (0..n)
            .map(|i| match i {
                _ if i < half => dot(&h[i], 0),
                _ if i >= n - half => dot(&h[i - (n - w)], n - w),
                _ => dot(&h[half], i - half),
            })
            .collect()
    }
}

/// The hat matrix of a degree-`order` least-squares fit over `w` equally spaced points:
/// row p holds the weights that give the fit's value at point p from the window's values.
fn projection(w: usize, order: usize) -> Vec<Vec<f64>> {
    // Centred, unit-scaled abscissae keep the Gram matrix well conditioned for long windows.
    let scale = ((w - 1) as f64 / 2.0).max(1.0);
    let x: Vec<f64> = (0..w).map(|j| (j as f64 - (w - 1) as f64 / 2.0) / scale).collect();
    let powers = |t: f64| (0..=order).map(|a| t.powi(a as i32)).collect::<Vec<f64>>();
    let vander: Vec<Vec<f64>> = x.iter().map(|&t| powers(t)).collect();
    let gram: Vec<Vec<f64>> =
        (0..=order).map(|a| (0..=order).map(|b| vander.iter().map(|v| v[a] * v[b]).sum()).collect()).collect();
    vander
        .iter()
        .map(|vp| {
            let c = solve(gram.clone(), vp.clone());
            vander.iter().map(|vj| vj.iter().zip(&c).map(|(a, b)| a * b).sum()).collect()
        })
        .collect()
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting (`a` is small and positive
/// definite here).
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).expect("non-empty");
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (done, rest) = a.split_at_mut(col + 1);
        let pivot_row = &done[col];
        for (i, row) in rest.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            row[col..].iter_mut().zip(&pivot_row[col..]).for_each(|(x, p)| *x -= f * p);
            b[col + 1 + i] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x
}

/// Welch's two-sample t-test of one set of runs against a baseline's (unequal variances).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Welch {
    /// `(mean − baseline mean) / √(s²/n + s_b²/n_b)`, sample variances (ddof = 1).
    pub t: f64,
    /// The Welch–Satterthwaite degrees of freedom.
    pub dof: f64,
    /// The two-sided p-value, `2 · P(T_dof > |t|)`.
    pub p: f64,
}

/// Welch's t-test of `values` against `baseline` (scipy's `ttest_ind(values, baseline,
/// equal_var=False)`). `None` with fewer than two values on either side, or when both sides have
/// no spread (t is then undefined).
pub fn welch(values: &[f64], baseline: &[f64]) -> Option<Welch> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let (a, b) = (summarize(values), summarize(baseline));
    if a.n < 2 || b.n < 2 {
        return None;
    }
    let (va, vb) = (a.std.powi(2) / a.n as f64, b.std.powi(2) / b.n as f64);
    if va + vb == 0.0 {
        return None;
    }
    let t = (a.mean - b.mean) / (va + vb).sqrt();
    let dof = (va + vb).powi(2) / (va.powi(2) / (a.n - 1) as f64 + vb.powi(2) / (b.n - 1) as f64);
    let p = 2.0 * StudentsT::new(0.0, 1.0, dof).ok()?.sf(t.abs());
    Some(Welch { t, dof, p })
}
