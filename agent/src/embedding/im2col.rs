//! The arithmetic under the embedding's layers: im2col and its adjoint col2im, a single-thread
//! GEMM, and a per-thread pool of scratch buffers.
//!
//! im2col goes through the image split into padded phase planes (below), so that every tap of a
//! strided kernel reads one contiguous run and never tests a border. The pool exists because
//! these buffers are megabytes each, allocated several times per update: fresh ones cost a page
//! fault and a zeroing per 4 KB, which was a sixth of the update.

use std::cell::RefCell;
use std::ops::{Deref, DerefMut};

/// A square kernel's geometry: size, stride, padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geometry {
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

impl Geometry {
    /// Output side of a convolution over `side` input pixels.
    pub fn out(&self, side: usize) -> usize {
        (side + 2 * self.pad - self.k) / self.stride + 1
    }
}

thread_local! {
    static POOL: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// A buffer of `len` floats from this thread's pool, of arbitrary content; back to the pool on drop.
pub struct Scratch {
    buf: Vec<f32>,
    len: usize,
}

impl Scratch {
    /// `len` floats; the caller writes each before reading it.
    pub fn new(len: usize) -> Self {
        let mut buf = POOL.with(|p| {
            let mut p = p.borrow_mut();
            let best = (0..p.len()).filter(|&i| p[i].len() >= len).min_by_key(|&i| p[i].len());
            best.map(|i| p.swap_remove(i)).unwrap_or_default()
        });
        if buf.len() < len {
            buf.resize(len, 0.0);
        }
        Self { buf, len }
    }

    /// `len` zeros.
    pub fn zeros(len: usize) -> Self {
        let mut s = Self::new(len);
        s.fill(0.0);
        s
    }
}

impl Deref for Scratch {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.buf[..self.len]
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.buf[..self.len]
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let buf = std::mem::take(&mut self.buf);
        // Bounded: more buffers than one update holds at once would only be memory.
        let _ = POOL.try_with(|p| {
            let mut p = p.borrow_mut();
            if p.len() < 32 {
                p.push(buf);
            }
        });
    }
}

/// Where an image `[C·N, H, W]` goes in `stride` phase planes: plane `φ` holds columns `φ, φ + s,
/// …` of every row, with zero rows and columns around the image wide enough for every tap of
/// the kernel. Pixel `(r, y, x)` sits at row `y + p`, column `x / s + left` of plane `x mod s`.
#[derive(Clone, Copy)]
struct Planes {
    g: Geometry,
    /// Images (C·N), and the image's rows and columns.
    images: usize,
    h: usize,
    w: usize,
    /// Rows and columns of each plane.
    rows: usize,
    width: usize,
    /// Zero columns left of column 0.
    left: usize,
}

impl Planes {
    fn new(g: Geometry, [images, h, w]: [usize; 3]) -> Self {
        let (ho, wo) = (g.out(h), g.out(w));
        let left = g.pad.div_ceil(g.stride);
        let rows = ((ho - 1) * g.stride + g.k).max(g.pad + h);
        let right = (g.k - 1).saturating_sub(g.pad) / g.stride;
        let width = (left + wo + right).max(left + w.div_ceil(g.stride));
        Self { g, images, h, w, rows, width, left }
    }

    fn len(&self) -> usize {
        self.g.stride * self.images * self.rows * self.width
    }

    fn at(&self, phase: usize, image: usize, row: usize) -> usize {
        ((phase * self.images + image) * self.rows + row) * self.width
    }

    /// Where tap `(i, j)` of output row `y` of `image` starts: `wo` contiguous entries.
    fn tap(&self, image: usize, y: usize, i: usize, j: usize) -> usize {
        // Input column x·s + j − p = (x + shift)·s + phase.
        let d = j as isize - self.g.pad as isize;
        let s = self.g.stride as isize;
        let (phase, shift) = (d.rem_euclid(s) as usize, d.div_euclid(s));
        self.at(phase, image, y * self.g.stride + i) + (self.left as isize + shift) as usize
    }

    /// Calls `f(plane offset, image row, phase)` for every image row and phase, with the row's
    /// pixels `phase, phase + s, …` at `plane offset, plane offset + 1, …`.
    fn pixels(&self, mut f: impl FnMut(usize, usize, usize)) {
        for r in 0..self.images * self.h {
            for phase in 0..self.g.stride.min(self.w) {
                f(self.at(phase, r / self.h, r % self.h + self.g.pad) + self.left, r, phase);
            }
        }
    }

    /// The planes of `x`, zeros around it.
    fn split(&self, x: &[f32]) -> Scratch {
        let mut data = Scratch::zeros(self.len());
        let (s, w) = (self.g.stride, self.w);
        self.pixels(|at, r, phase| {
            for (v, px) in data[at..].iter_mut().zip(x[r * w + phase..(r + 1) * w].iter().step_by(s)) {
                *v = *px;
            }
        });
        data
    }

    /// The image back out of `data`.
    fn merge(&self, data: &[f32]) -> Vec<f32> {
        let mut out = vec![0f32; self.images * self.h * self.w];
        let (s, w) = (self.g.stride, self.w);
        self.pixels(|at, r, phase| {
            for (px, v) in out[r * w + phase..(r + 1) * w].iter_mut().step_by(s).zip(&data[at..]) {
                *px = *v;
            }
        });
        out
    }
}

/// Calls `f(dst, src)` for every run of `wo` entries: row `c·k² + i·k + j`, columns `(n·Ho +
/// y)·Wo ..` of the `[C·k², N·Ho·Wo]` matrix against their entries in the planes. Fixed order.
fn runs(planes: &Planes, [c, n, h, w]: [usize; 4], mut f: impl FnMut(usize, usize)) {
    let g = planes.g;
    let (ho, wo) = (g.out(h), g.out(w));
    let cols = n * ho * wo;
    for ci in 0..c {
        for i in 0..g.k {
            for j in 0..g.k {
                let row = (ci * g.k + i) * g.k + j;
                for ni in 0..n {
                    for y in 0..ho {
                        f(row * cols + (ni * ho + y) * wo, planes.tap(ci * n + ni, y, i, j));
                    }
                }
            }
        }
    }
}

/// `x: [C, N, H, W]` → `[C·k², N·Ho·Wo]`, row `c·k² + i·k + j`, column `(n·Ho + y)·Wo + x`
/// holding `x[c, n, y·s − p + i, x·s − p + j]` (0 outside the image).
pub fn im2col(g: Geometry, x: &[f32], dims: [usize; 4]) -> Scratch {
    let [c, n, h, w] = dims;
    let (ho, wo) = (g.out(h), g.out(w));
    let planes = Planes::new(g, [c * n, h, w]);
    let data = planes.split(x);
    let mut out = Scratch::new(c * g.k * g.k * n * ho * wo);
    runs(&planes, dims, |d, s| out[d..d + wo].copy_from_slice(&data[s..s + wo]));
    out
}

/// The adjoint of [`im2col`]: sums every entry of `m: [C·k², N·Ho·Wo]` into its pixel of
/// `[C, N, H, W]`.
pub fn col2im(g: Geometry, m: &[f32], dims: [usize; 4]) -> Vec<f32> {
    let [c, n, h, w] = dims;
    let wo = g.out(w);
    let planes = Planes::new(g, [c * n, h, w]);
    let mut acc = Scratch::zeros(planes.len());
    runs(&planes, dims, |d, s| {
        for (p, v) in acc[s..s + wo].iter_mut().zip(&m[d..d + wo]) {
            *p += *v;
        }
    });
    planes.merge(&acc)
}

/// A matrix in a slice, with strides (so a transpose is free).
#[derive(Clone, Copy)]
pub struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// A row-major `rows × cols` matrix.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "a {rows}×{cols} matrix");
        Self { data, rows, cols, rs: cols, cs: 1 }
    }

    /// The transpose.
    pub fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }
}

/// `dst = a · b` for a row-major `dst` with room for `m × n`.
///
/// # Safety
/// `dst` must be valid for `a.rows × b.cols` writes and not alias `a` or `b`.
unsafe fn gemm_raw(dst: *mut f32, a: Mat, b: Mat, column_major: bool) {
    assert_eq!(a.cols, b.rows, "inner sizes");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    if k == 0 {
        std::ptr::write_bytes(dst, 0, m * n);
    }
    if m * n * k == 0 {
        return;
    }
    // SAFETY: `Mat::new` checked that each slice holds rows × cols elements and the strides are
    // that block's or its transpose's, so every index gemm forms stays inside; the caller vouches
    // for dst. With `read_dst` false gemm only writes dst.
    gemm::gemm(
        m,
        n,
        k,
        dst,
        if column_major { m as isize } else { 1 },
        if column_major { 1 } else { n as isize },
        false,
        a.data.as_ptr(),
        a.cs as isize,
        a.rs as isize,
        b.data.as_ptr(),
        b.cs as isize,
        b.rs as isize,
        0.0,
        1.0,
        false,
        false,
        false,
        parallelism(m, n, k),
    );
}

/// candle's thread count (RAYON_NUM_THREADS) for products worth splitting. gemm splits the
/// output into blocks and sums each element over k in the same order on any thread, so the
/// result does not depend on the split (`tests/rust/determinism.rs` compares the bytes).
fn parallelism(m: usize, n: usize, k: usize) -> gemm::Parallelism {
    let threads = candle_core::utils::get_num_threads();
    if threads > 1 && m * n * k >= 1 << 20 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    }
}

/// `dst = a · b`, `dst` row-major.
pub fn matmul_into(dst: &mut [f32], a: Mat, b: Mat) {
    assert_eq!(dst.len(), a.rows * b.cols, "the product is {}×{}", a.rows, b.cols);
    // SAFETY: dst is an exclusive borrow of exactly m × n elements.
    unsafe { gemm_raw(dst.as_mut_ptr(), a, b, false) }
}

/// `a · b` into a new row-major matrix (not zeroed first: gemm writes every element).
pub fn matmul(a: Mat, b: Mat) -> Vec<f32> {
    let len = a.rows * b.cols;
    let mut dst = Vec::<f32>::with_capacity(len);
    // SAFETY: the spare capacity holds `len` elements, is not aliased, and is fully written
    // (by gemm, or zeroed when k = 0) before the length is set.
    unsafe {
        gemm_raw(dst.spare_capacity_mut().as_mut_ptr().cast::<f32>(), a, b, false);
        dst.set_len(len);
    }
    dst
}

/// `a · b` for a small product of two long matrices (a weight's gradient, summed over every
/// pixel): gemm fills a column-major result without packing the long operand, then it is
/// transposed into a new row-major matrix.
pub fn matmul_long(a: Mat, b: Mat) -> Vec<f32> {
    let (m, n) = (a.rows, b.cols);
    let mut t = Scratch::new(m * n);
    // SAFETY: t holds m × n elements and is exclusively ours.
    unsafe { gemm_raw(t.as_mut_ptr(), a, b, true) };
    let mut out = vec![0f32; m * n];
    for (j, col) in t.chunks_exact(m).enumerate() {
        for (i, v) in col.iter().enumerate() {
            out[i * n + j] = *v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn im2col_and_col2im_are_adjoint() {
        // ⟨im2col(x), m⟩ = ⟨x, col2im(m)⟩ for all x, m: what makes each the other's backward.
        for (dims, g) in [
            ([2, 3, 7, 6], Geometry { k: 3, stride: 2, pad: 1 }),
            ([1, 2, 8, 5], Geometry { k: 3, stride: 1, pad: 1 }),
            ([2, 1, 9, 9], Geometry { k: 4, stride: 3, pad: 2 }),
        ] {
            let x: Vec<f32> = (0..dims.iter().product()).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
            let rows = dims[0] * g.k * g.k;
            let cols = dims[1] * g.out(dims[2]) * g.out(dims[3]);
            let m: Vec<f32> = (0..rows * cols).map(|i| ((i * 13) % 7) as f32 - 3.0).collect();
            let lhs: f32 = im2col(g, &x, dims).iter().zip(&m).map(|(a, b)| a * b).sum();
            let rhs: f32 = x.iter().zip(col2im(g, &m, dims)).map(|(a, b)| a * b).sum();
            assert_eq!(lhs, rhs, "{dims:?} {g:?}");
            assert_ne!(lhs, 0.0);
        }
    }

    #[test]
    fn both_products_give_the_same_matrix() {
        let a: Vec<f32> = (0..3 * 50).map(|i| ((i * 7) % 5) as f32 - 2.0).collect();
        let b: Vec<f32> = (0..4 * 50).map(|i| ((i * 3) % 7) as f32 - 3.0).collect();
        let (a, b) = (Mat::new(&a, 3, 50), Mat::new(&b, 4, 50).t());
        let want: Vec<f32> =
            (0..12).map(|e| (0..50).map(|k| a.data[(e / 4) * 50 + k] * b.data[(e % 4) * 50 + k]).sum()).collect();
        assert_eq!(matmul(a, b), want);
        assert_eq!(matmul_long(a, b), want);
    }

    #[test]
    fn im2col_reads_each_tap_and_zeros_outside() {
        // 1 channel, 1 image, 4×4 with x[y, x] = 10y + x + 1; 3×3, stride 2, pad 1 → 2×2 outputs.
        let x: Vec<f32> = (0..16).map(|i| (10 * (i / 4) + i % 4 + 1) as f32).collect();
        let g = Geometry { k: 3, stride: 2, pad: 1 };
        let cols = im2col(g, &x, [1, 1, 4, 4]);
        // Tap (0, 0) reads (2y − 1, 2x − 1): only output (1, 1) is inside, at pixel (1, 1) = 12.
        assert_eq!(&cols[0..4], &[0.0, 0.0, 0.0, 12.0]);
        // Tap (1, 1) reads (2y, 2x): pixels (0,0) (0,2) (2,0) (2,2).
        assert_eq!(&cols[16..20], &[1.0, 3.0, 21.0, 23.0]);
        // Tap (2, 2) reads (2y + 1, 2x + 1).
        assert_eq!(&cols[32..36], &[12.0, 14.0, 32.0, 34.0]);
    }
}
