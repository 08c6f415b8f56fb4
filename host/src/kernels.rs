//! Batched dense-layer kernels for the host: the same row-major weights as the core's layers
//! (`w[o][i]`, `OUT × IN`), many samples at once through the `gemm` crate's SGEMM
//! (AVX-512 kernels where the CPU has them, multi-threaded). The core's per-sample code stays the reference; tests check
//! these against it.
//!
//! The only `unsafe` in the project is the SGEMM call below: raw pointers with strides, whose
//! extents are checked against the slice lengths first.

/// `C (m×n) = alpha · A (m×k) · B (k×n) + beta · C`, with explicit row/column strides.
/// Panics if a stride pattern would read or write outside a slice (a caller bug, not data).
#[allow(clippy::too_many_arguments)]
fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    beta: f32,
    c: &mut [f32],
    (rsc, csc): (usize, usize),
) {
    if m == 0 || n == 0 {
        return;
    }
    let extent = |rows: usize, cols: usize, rs: usize, cs: usize| {
        if rows == 0 || cols == 0 {
            0
        } else {
            (rows - 1) * rs + (cols - 1) * cs + 1
        }
    };
    assert!(extent(m, k, rsa, csa) <= a.len(), "sgemm: A too short");
    assert!(extent(k, n, rsb, csb) <= b.len(), "sgemm: B too short");
    assert!(extent(m, n, rsc, csc) <= c.len(), "sgemm: C too short");
    // Distinct rows/columns of C must not alias, or concurrent writes would race.
    assert!(
        m == 1 || n == 1 || (rsc >= n * csc) || (csc >= m * rsc),
        "sgemm: C strides alias"
    );
    // SAFETY: the extents above keep every access inside the slices; C is uniquely borrowed
    // and its strides do not alias.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            csc as isize,
            rsc as isize,
            beta != 0.0,
            a.as_ptr(),
            csa as isize,
            rsa as isize,
            b.as_ptr(),
            csb as isize,
            rsb as isize,
            beta,
            1.0,
            false,
            false,
            false,
            parallelism(m, k, n),
        );
    }
}

/// Threads per GEMM: `MATMUL_NUM_THREADS` (read once), else every core; one thread for
/// products with an inner or output width below [`PARALLEL_MIN_WIDTH`], whose thread
/// synchronisation costs more than it saves (the device preset's H 32 update: 5.8 ms on one
/// thread, 7.8 ms on two). The product is split over rows and columns of C, never over `k`,
/// so results do not depend on the thread count.
/// Narrowest `k`, `n` (and fewest rows `m`) a multi-threaded GEMM is used for.
const PARALLEL_MIN_WIDTH: usize = 64;

fn parallelism(m: usize, k: usize, n: usize) -> gemm::Parallelism {
    if k.min(n) < PARALLEL_MIN_WIDTH || m < PARALLEL_MIN_WIDTH {
        return gemm::Parallelism::None;
    }
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    let n = *THREADS.get_or_init(|| {
        std::env::var("MATMUL_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    });
    if n > 1 {
        gemm::Parallelism::Rayon(n)
    } else {
        gemm::Parallelism::None
    }
}

/// `y[b][o] = bias[o] + Σ_i x[b][i]·w[o][i]` for `batch = x.len() / inp` samples.
pub fn dense_forward(x: &[f32], w: &[f32], bias: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    let batch = x.len() / inp;
    assert_eq!(x.len(), batch * inp);
    assert_eq!(w.len(), out * inp);
    assert_eq!(bias.len(), out);
    assert_eq!(y.len(), batch * out);
    for row in y.chunks_exact_mut(out) {
        row.copy_from_slice(bias);
    }
    // Wᵀ as an IN×OUT view of the OUT×IN row-major weights.
    sgemm(batch, inp, out, x, (inp, 1), w, (1, inp), 1.0, y, (out, 1));
}

/// `y[b][o] += Σ_i x[b][i]·w[o][i]`: a product without bias, accumulated into `y` (the
/// second half of a split first layer).
pub fn dense_accumulate(x: &[f32], w: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    let batch = x.len() / inp;
    assert_eq!(x.len(), batch * inp);
    assert_eq!(w.len(), out * inp);
    assert_eq!(y.len(), batch * out);
    sgemm(batch, inp, out, x, (inp, 1), w, (1, inp), 1.0, y, (out, 1));
}

/// [`dense_accumulate`] for a narrow input (`inp` of a few columns, e.g. the action part of
/// a split first layer), where packing for a GEMM would cost more than the product: one axpy
/// over the output row per input column.
pub fn narrow_accumulate(x: &[f32], w: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    assert_eq!(w.len(), out * inp);
    assert_eq!(x.len() / inp.max(1), y.len() / out.max(1));
    // Wᵀ, so each input column's weights are contiguous over the outputs.
    let mut wt = vec![0.0f32; inp * out];
    for o in 0..out {
        for i in 0..inp {
            wt[i * out + o] = w[o * inp + i];
        }
    }
    for (xr, yr) in x.chunks_exact(inp).zip(y.chunks_exact_mut(out)) {
        for (xi, wrow) in xr.iter().zip(wt.chunks_exact(out)) {
            for (yo, wo) in yr.iter_mut().zip(wrow) {
                *yo += xi * wo;
            }
        }
    }
}

/// Weight gradient of [`narrow_accumulate`]: `dw[o][i] += Σ_b dy[b][o]·x[b][i]`.
pub fn narrow_backward(x: &[f32], dy: &[f32], inp: usize, out: usize, dw: &mut [f32]) {
    assert_eq!(dw.len(), out * inp);
    let mut acc = vec![0.0f32; inp * out];
    for (xr, dr) in x.chunks_exact(inp).zip(dy.chunks_exact(out)) {
        for (xi, arow) in xr.iter().zip(acc.chunks_exact_mut(out)) {
            for (a, d) in arow.iter_mut().zip(dr) {
                *a += xi * d;
            }
        }
    }
    for o in 0..out {
        for i in 0..inp {
            dw[o * inp + i] += acc[i * out + o];
        }
    }
}

/// A single-output layer: `y[b] = bias + x[b]·w` (a GEMM with one column is a poor fit).
pub fn dense_forward_1(x: &[f32], w: &[f32], bias: f32, y: &mut [f32]) {
    let inp = w.len();
    for (xr, yo) in x.chunks_exact(inp).zip(y.iter_mut()) {
        *yo = bias + xr.iter().zip(w).map(|(a, b)| a * b).sum::<f32>();
    }
}

/// Gradients of [`dense_forward_1`]: `dw += Σ_b dy[b]·x[b]`, `db += Σ dy`, `dx[b] = dy[b]·w`.
pub fn dense_backward_1(
    x: &[f32],
    dy: &[f32],
    w: &[f32],
    dx: &mut [f32],
    dw: &mut [f32],
    db: &mut f32,
) {
    let inp = w.len();
    for ((xr, d), dxr) in x.chunks_exact(inp).zip(dy).zip(dx.chunks_exact_mut(inp)) {
        *db += d;
        for ((g, xi), (dxi, wi)) in dw.iter_mut().zip(xr).zip(dxr.iter_mut().zip(w)) {
            *g += d * xi;
            *dxi = d * wi;
        }
    }
}

/// Gradients of [`dense_forward`]: accumulates `dw += dyᵀ·x`, `db += Σ_b dy`, and writes
/// `dx = dy·w` when asked (the first layer of a network needs no input gradient).
#[allow(clippy::too_many_arguments)]
pub fn dense_backward(
    x: &[f32],
    dy: &[f32],
    w: &[f32],
    inp: usize,
    out: usize,
    dx: Option<&mut [f32]>,
    dw: &mut [f32],
    db: &mut [f32],
) {
    let batch = x.len() / inp;
    assert_eq!(x.len(), batch * inp);
    assert_eq!(dy.len(), batch * out);
    assert_eq!(dw.len(), out * inp);
    assert_eq!(db.len(), out);
    sgemm(
        out,
        batch,
        inp,
        dy,
        (1, out),
        x,
        (inp, 1),
        1.0,
        dw,
        (inp, 1),
    );
    for row in dy.chunks_exact(out) {
        for (d, g) in db.iter_mut().zip(row) {
            *d += g;
        }
    }
    if let Some(dx) = dx {
        assert_eq!(dx.len(), batch * inp);
        sgemm(
            batch,
            out,
            inp,
            dy,
            (out, 1),
            w,
            (inp, 1),
            0.0,
            dx,
            (inp, 1),
        );
    }
}

/// `dx = dy·w` only (no parameter gradients): the input gradient through a layer whose
/// weights are held fixed (e.g. a critic when the actor is trained through it).
pub fn dense_backward_input(dy: &[f32], w: &[f32], inp: usize, out: usize, dx: &mut [f32]) {
    let batch = dy.len() / out;
    assert_eq!(dy.len(), batch * out);
    assert_eq!(w.len(), out * inp);
    assert_eq!(dx.len(), batch * inp);
    sgemm(
        batch,
        out,
        inp,
        dy,
        (out, 1),
        w,
        (inp, 1),
        0.0,
        dx,
        (inp, 1),
    );
}

/// ReLU in place.
pub fn relu(y: &mut [f32]) {
    for v in y {
        *v = v.max(0.0);
    }
}

/// Zeroes `dy` where the ReLU output `y` was not positive.
pub fn relu_backward(y: &[f32], dy: &mut [f32]) {
    // A select, not a branch, so it vectorises.
    for (g, v) in dy.iter_mut().zip(y) {
        *g = if *v > 0.0 { *g } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::SplitMix64;

    fn rand_vec(g: &mut SplitMix64, n: usize) -> Vec<f32> {
        (0..n).map(|_| g.uniform(-1.0, 1.0) as f32).collect()
    }

    #[test]
    fn forward_and_backward_match_naive_f64() {
        let mut g = SplitMix64::new(11);
        for &(batch, inp, out) in &[(1, 3, 2), (37, 12, 64), (130, 64, 64), (5, 64, 10)] {
            let x = rand_vec(&mut g, batch * inp);
            let w = rand_vec(&mut g, out * inp);
            let bias = rand_vec(&mut g, out);
            let dy = rand_vec(&mut g, batch * out);
            let mut y = vec![0.0; batch * out];
            dense_forward(&x, &w, &bias, inp, out, &mut y);
            let mut dx = vec![0.0; batch * inp];
            let mut dw = vec![0.5; out * inp];
            let mut db = vec![0.25; out];
            dense_backward(&x, &dy, &w, inp, out, Some(&mut dx), &mut dw, &mut db);
            let tol = |v: f64| 1e-5 * (1.0 + v.abs()) * (inp.max(batch) as f64).sqrt();
            for b in 0..batch {
                for o in 0..out {
                    let want: f64 = bias[o] as f64
                        + (0..inp)
                            .map(|i| x[b * inp + i] as f64 * w[o * inp + i] as f64)
                            .sum::<f64>();
                    assert!((y[b * out + o] as f64 - want).abs() < tol(want));
                }
                for i in 0..inp {
                    let want: f64 = (0..out)
                        .map(|o| dy[b * out + o] as f64 * w[o * inp + i] as f64)
                        .sum();
                    assert!((dx[b * inp + i] as f64 - want).abs() < tol(want));
                }
            }
            for o in 0..out {
                for i in 0..inp {
                    let want: f64 = 0.5
                        + (0..batch)
                            .map(|b| dy[b * out + o] as f64 * x[b * inp + i] as f64)
                            .sum::<f64>();
                    assert!((dw[o * inp + i] as f64 - want).abs() < tol(want));
                }
                let want: f64 = 0.25 + (0..batch).map(|b| dy[b * out + o] as f64).sum::<f64>();
                assert!((db[o] as f64 - want).abs() < tol(want));
            }
        }
    }

    #[test]
    fn narrow_and_single_output_match_gemm_path() {
        let mut g = SplitMix64::new(9);
        let (b, inp, out) = (37, 2, 24);
        let x = rand_vec(&mut g, b * inp);
        let w = rand_vec(&mut g, out * inp);
        let mut y1 = rand_vec(&mut g, b * out);
        let mut y2 = y1.clone();
        dense_accumulate(&x, &w, inp, out, &mut y1);
        narrow_accumulate(&x, &w, inp, out, &mut y2);
        assert!(y1.iter().zip(&y2).all(|(a, b)| (a - b).abs() < 1e-5));
        let dy = rand_vec(&mut g, b * out);
        let (mut dw1, mut dw2) = (vec![0.0; out * inp], vec![0.0; out * inp]);
        let mut db = vec![0.0; out];
        dense_backward(&x, &dy, &w, inp, out, None, &mut dw1, &mut db);
        narrow_backward(&x, &dy, inp, out, &mut dw2);
        assert!(dw1.iter().zip(&dw2).all(|(a, b)| (a - b).abs() < 1e-4));

        let (inp, out) = (24, 1);
        let x = rand_vec(&mut g, b * inp);
        let w = rand_vec(&mut g, inp);
        let (mut z1, mut z2) = (vec![0.0; b], vec![0.0; b]);
        dense_forward(&x, &w, &[0.3], inp, out, &mut z1);
        dense_forward_1(&x, &w, 0.3, &mut z2);
        assert!(z1.iter().zip(&z2).all(|(a, b)| (a - b).abs() < 1e-5));
        let dz = rand_vec(&mut g, b);
        let (mut dx1, mut dx2) = (vec![0.0; b * inp], vec![0.0; b * inp]);
        let (mut dw1, mut dw2) = (vec![0.0; inp], vec![0.0; inp]);
        let (mut db1, mut db2) = (vec![0.0; 1], 0.0f32);
        dense_backward(&x, &dz, &w, inp, out, Some(&mut dx1), &mut dw1, &mut db1);
        dense_backward_1(&x, &dz, &w, &mut dx2, &mut dw2, &mut db2);
        assert!(dx1.iter().zip(&dx2).all(|(a, b)| (a - b).abs() < 1e-5));
        assert!(dw1.iter().zip(&dw2).all(|(a, b)| (a - b).abs() < 1e-4));
        assert!((db1[0] - db2).abs() < 1e-4);
    }

    #[test]
    fn relu_pair() {
        let mut y = vec![-1.0, 0.0, 2.0];
        relu(&mut y);
        assert_eq!(y, [0.0, 0.0, 2.0]);
        let mut dy = vec![1.0, 1.0, 1.0];
        relu_backward(&y, &mut dy);
        assert_eq!(dy, [0.0, 0.0, 1.0]);
    }
}
