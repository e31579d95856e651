//! The fast path's scalar kernels: the [`Real`] scalar with its explicit-SIMD dot products, and
//! the small slice loops the layers are built from.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Mul, Range, Sub};

mod sealed {
    use pulp::Simd;

    /// The explicit-SIMD kernels behind [`super::Real`] (not nameable outside this module).
    pub trait Kernels: Sized {
        /// `⟨a, b⟩` for slices of equal length.
        fn dot<S: Simd>(simd: S, a: &[Self], b: &[Self]) -> Self;
        /// `⟨w_k, x⟩` for four rows `w_k` as long as `x`, reading `x` once.
        fn dot4<S: Simd>(simd: S, w: [&[Self]; 4], x: &[Self]) -> [Self; 4];
    }

    /// The kernels for one scalar type, written once for f32 and f64.
    macro_rules! kernels {
        ($t:ty, $as_simd:ident, $splat:ident, $fma:ident, $add:ident, $reduce:ident) => {
            impl Kernels for $t {
                /// Four independent vector accumulators (to hide the FMA latency), then the
                /// vector remainder, a horizontal sum and the scalar tail.
                #[inline(always)]
                fn dot<S: Simd>(simd: S, a: &[$t], b: &[$t]) -> $t {
                    let ((a, a_tail), (b, b_tail)) = (S::$as_simd(a), S::$as_simd(b));
                    let ((a4, a_rest), (b4, b_rest)) = (pulp::as_arrays::<4, _>(a), pulp::as_arrays::<4, _>(b));
                    let mut acc = [simd.$splat(0.0); 4];
                    for (x, y) in a4.iter().zip(b4) {
                        for ((s, &x), &y) in acc.iter_mut().zip(x).zip(y) {
                            *s = simd.$fma(x, y, *s);
                        }
                    }
                    for (&x, &y) in a_rest.iter().zip(b_rest) {
                        acc[0] = simd.$fma(x, y, acc[0]);
                    }
                    let sum = simd.$add(simd.$add(acc[0], acc[1]), simd.$add(acc[2], acc[3]));
                    a_tail.iter().zip(b_tail).fold(simd.$reduce(sum), |s, (&x, &y)| s + x * y)
                }

                /// Two accumulators per row: eight independent FMA chains, and each vector of
                /// `x` loaded once for the four rows.
                #[inline(always)]
                fn dot4<S: Simd>(simd: S, w: [&[$t]; 4], x: &[$t]) -> [$t; 4] {
                    let (xv, x_tail) = S::$as_simd(x);
                    let (x2, x_rest) = pulp::as_arrays::<2, _>(xv);
                    let w2 = w.map(|w| pulp::as_arrays::<2, _>(S::$as_simd(w).0));
                    let mut acc = [[simd.$splat(0.0); 2]; 4];
                    let rows = w2[0].0.iter().zip(w2[1].0).zip(w2[2].0).zip(w2[3].0);
                    for (xs, (((w0, w1), w2), w3)) in x2.iter().zip(rows) {
                        for (acc, w) in acc.iter_mut().zip([w0, w1, w2, w3]) {
                            acc[0] = simd.$fma(w[0], xs[0], acc[0]);
                            acc[1] = simd.$fma(w[1], xs[1], acc[1]);
                        }
                    }
                    let mut out = [0.0; 4];
                    for (k, (out, acc)) in out.iter_mut().zip(&mut acc).enumerate() {
                        if let (Some(&x), Some(&w)) = (x_rest.first(), w2[k].1.first()) {
                            acc[0] = simd.$fma(w, x, acc[0]);
                        }
                        let w_tail = &w[k][w[k].len() - x_tail.len()..];
                        let sum = simd.$reduce(simd.$add(acc[0], acc[1]));
                        *out = x_tail.iter().zip(w_tail).fold(sum, |s, (&x, &w)| s + x * w);
                    }
                    out
                }
            }
        };
    }

    kernels!(f32, as_simd_f32s, splat_f32s, mul_add_e_f32s, add_f32s, reduce_sum_f32s);
    kernels!(f64, as_simd_f64s, splat_f64s, mul_add_e_f64s, add_f64s, reduce_sum_f64s);
}

/// The scalar the fast path computes in: `f32` (planning) or `f64` (finite-difference checks).
pub trait Real:
    sealed::Kernels
    + Copy
    + Default
    + Debug
    + PartialOrd
    + Add<Output = Self>
    + Mul<Output = Self>
    + Sub<Output = Self>
    + AddAssign
    + Send
    + Sync
    + 'static
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// Converts a weight.
    fn from_f32(v: f32) -> Self;
    /// Converts an objective weight `w_j`.
    fn from_f64(v: f64) -> Self;
    /// Widens for the objective's value.
    fn to_f64(self) -> f64;
    /// The hyperbolic tangent (the actor's squashing).
    fn tanh(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f32::tanh(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v as f64
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
}

// ---------------------------------------------------------------------------------------------
// Helpers. Everything a pass calls is `#[inline(always)]`: it is then compiled inside the
// pass's SIMD dispatch, with the CPU's vector instructions.

/// `y += a x`, elementwise (vectorised by the compiler).
#[inline(always)]
pub(super) fn axpy<T: Real>(y: &mut [T], a: T, x: &[T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// A layer's input as the layer sees it: after the previous layer's ReLU (`relu_in`) or raw.
#[inline(always)]
pub(super) fn activation<T: Real>(v: T, relu_in: bool) -> T {
    if relu_in && v <= T::ZERO {
        T::ZERO
    } else {
        v
    }
}

/// Whether gradient flows back into an input: always into a raw input; behind a ReLU where
/// `x ≥ 0` (candle's convention at 0).
#[inline(always)]
pub(super) fn passes<T: Real>(v: T, relu_in: bool) -> bool {
    !relu_in || v >= T::ZERO
}

/// Lists the indices `i` with `keep(x_i)` at the front of `active` (at least as long as `x`)
/// without a branch per element, which a ReLU pattern would mispredict; returns how many.
#[inline(always)]
pub(super) fn select<T: Copy>(x: &[T], keep: impl Fn(T) -> bool, active: &mut [usize]) -> usize {
    let mut n = 0;
    for (i, &v) in x.iter().enumerate() {
        active[n] = i;
        n += keep(v) as usize;
    }
    n
}

/// Rows `r` of a buffer holding `width` values per row.
#[inline(always)]
pub(super) fn rows<'a, T>(buf: &'a [T], width: usize, r: &Range<usize>) -> &'a [T] {
    &buf[r.start * width..r.end * width]
}

/// Rows `r` of a buffer holding `width` values per row, mutably.
#[inline(always)]
pub(super) fn rows_mut<'a, T>(buf: &'a mut [T], width: usize, r: &Range<usize>) -> &'a mut [T] {
    &mut buf[r.start * width..r.end * width]
}
