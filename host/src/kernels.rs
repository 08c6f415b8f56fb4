//! Batched dense-layer kernels for the host: the same row-major weights as the core's layers
//! (`w[o][i]`, `OUT × IN`), many samples at once through `matrixmultiply`'s SGEMM
//! (vectorised, multi-threaded). The core's per-sample code stays the reference; tests check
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
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            rsc as isize,
            csc as isize,
        );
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
    for (g, v) in dy.iter_mut().zip(y) {
        if *v <= 0.0 {
            *g = 0.0;
        }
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
    fn relu_pair() {
        let mut y = vec![-1.0, 0.0, 2.0];
        relu(&mut y);
        assert_eq!(y, [0.0, 0.0, 2.0]);
        let mut dy = vec![1.0, 1.0, 1.0];
        relu_backward(&y, &mut dy);
        assert_eq!(dy, [0.0, 0.0, 1.0]);
    }
}
