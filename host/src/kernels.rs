//! Batched dense-layer kernels for the host: the same row-major weights as the core's layers
//! (`w[o][i]`, `OUT × IN`), many samples at once through the `gemm` crate's SGEMM
//! (AVX-512 kernels where the CPU has them, multi-threaded), except the narrow products of
//! the small presets, which a register-blocked loop computes to the SGEMM's bits. The core's
//! per-sample code stays the reference; tests check these against it.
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

/// Threads per GEMM: [`threads`], or one inside [`serial`] and for products with an inner
/// or output width below [`PARALLEL_MIN_WIDTH`], whose thread synchronisation costs more than
/// it saves (the device preset's H 32 update: 5.8 ms on one thread, 7.8 ms on two). The
/// product is split over rows and columns of C, never over `k`, so results do not depend on
/// the thread count.
/// Narrowest `k`, `n` (and fewest rows `m`) a multi-threaded GEMM is used for.
const PARALLEL_MIN_WIDTH: usize = 64;

fn parallelism(m: usize, k: usize, n: usize) -> gemm::Parallelism {
    if k.min(n) < PARALLEL_MIN_WIDTH || m < PARALLEL_MIN_WIDTH || SERIAL.with(|s| s.get()) {
        return gemm::Parallelism::None;
    }
    match threads() {
        n if n > 1 => gemm::Parallelism::Rayon(n),
        _ => gemm::Parallelism::None,
    }
}

/// Calls `f::<W>(…)` with `W` the row width `$w` when it is one the presets use (H 32, 56,
/// 64, 256) and `W = 0` (the width read at run time, [`width`]) otherwise: with the width a
/// constant the per-row loops of the narrow kernels unroll into registers instead of
/// paying a loop and a remainder per row. Same operations in the same order either way.
macro_rules! at_width {
    ($w:expr, $f:ident($($a:expr),* $(,)?)) => {
        match $w {
            32 => $f::<32>($($a),*),
            56 => $f::<56>($($a),*),
            64 => $f::<64>($($a),*),
            256 => $f::<256>($($a),*),
            _ => $f::<0>($($a),*),
        }
    };
}

/// The row width inside an [`at_width`] kernel: `W`, or `n` when `W` is 0.
#[inline(always)]
fn width<const W: usize>(n: usize) -> usize {
    if W == 0 { n } else { W }
}

/// Threads the host's batched kernels may use: `MATMUL_NUM_THREADS` (read once), else every
/// core.
pub fn threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(|| {
        std::env::var("MATMUL_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    })
}

/// Whether a row-independent chain of layers over `rows` rows of width `width` (forward
/// passes, input gradients) should be split into two row halves run side by side, each with
/// single-threaded GEMMs: one fork per chain instead of one per product. Every row's
/// arithmetic is the same either way: no product here reduces over rows, and the GEMM's
/// blocking of the inner dimension depends on its length alone (tested below).
pub fn split_rows(rows: usize, width: usize) -> bool {
    rows >= 2 * PARALLEL_MIN_WIDTH
        && width >= PARALLEL_MIN_WIDTH
        && threads() > 1
        && !SERIAL.with(|s| s.get())
}

std::thread_local! {
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with every GEMM on this thread single-threaded: for work that is already split
/// over threads at a coarser grain (tiles of a step), where a second level of threads would
/// only add hand-offs.
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    let was = SERIAL.with(|s| s.replace(true));
    let r = f();
    SERIAL.with(|s| s.set(was));
    r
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

/// [`dense_forward`] with the bias added after the product, in the pass that reads the
/// product back anyway: `y = Σ x·w` is written, not accumulated into a copy of the bias
/// (a per-row copy is a `memcpy` call per row).
pub fn dense_forward_bias(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    inp: usize,
    out: usize,
    y: &mut [f32],
) {
    product(x, w, bias, inp, out, y);
    for row in y.chunks_exact_mut(out) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// [`dense_forward_bias`] followed by [`relu`], the bias and the ReLU in one pass.
pub fn dense_forward_relu(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    inp: usize,
    out: usize,
    y: &mut [f32],
) {
    product(x, w, bias, inp, out, y);
    for row in y.chunks_exact_mut(out) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v = (*v + b).max(0.0);
        }
    }
}

/// [`dense_forward_relu`] followed by a single-output layer on its result
/// ([`dense_forward_1`] with `w1`, `b1` into `z`), row by row while the row is in cache.
#[allow(clippy::too_many_arguments)]
pub fn dense_forward_relu_1(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    inp: usize,
    out: usize,
    y: &mut [f32],
    w1: &[f32],
    b1: f32,
    z: &mut [f32],
) {
    product(x, w, bias, inp, out, y);
    assert_eq!(w1.len(), out);
    at_width!(out, bias_relu_1(out, y, bias, w1, b1, z));
}

/// The per-row part of [`dense_forward_relu_1`] at width `W` ([`at_width`]).
#[inline(always)]
fn bias_relu_1<const W: usize>(
    out: usize,
    y: &mut [f32],
    bias: &[f32],
    w1: &[f32],
    b1: f32,
    z: &mut [f32],
) {
    let out = width::<W>(out);
    for (row, zo) in y.chunks_exact_mut(out).zip(z.iter_mut()) {
        for (v, b) in row.iter_mut().zip(&bias[..out]) {
            *v = (*v + b).max(0.0);
        }
        *zo = b1 + dot_lanes(row, &w1[..out]);
    }
}

/// `y = x·wᵀ` (no bias) for the `dense_forward_*` variants, with their shape checks.
fn product(x: &[f32], w: &[f32], bias: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    let batch = x.len() / inp;
    assert_eq!(x.len(), batch * inp);
    assert_eq!(w.len(), out * inp);
    assert_eq!(bias.len(), out);
    assert_eq!(y.len(), batch * out);
    if narrow(inp, out) {
        rows_product(x, inp, &transposed(w, out, inp), out, y);
    } else {
        sgemm(batch, inp, out, x, (inp, 1), w, (1, inp), 0.0, y, (out, 1));
    }
}

/// Whether a product of depth `k` and width `n` goes to [`rows_product`]: width 32 (the
/// small presets' hidden layers), on a CPU built for with FMA (elsewhere `mul_add` is a libm
/// call), at every depth but 2, where the SGEMM rounds its two products its own way (the
/// tests find every other depth up to 70 the same bits). At width 64 two rows are 16
/// accumulators, every AVX2 register, and the loop spilled: `bench cfn`'s H 64 update ran
/// 1.15–2.2× slower than with the SGEMM (two paired runs), so wider products stay with it.
fn narrow(k: usize, n: usize) -> bool {
    cfg!(target_feature = "fma") && k != 0 && k != 2 && n == NARROW
}

/// The one width [`rows_product`] is compiled for.
const NARROW: usize = 32;

/// Rows of `c` (`m × n`) computed together by [`rows_product`]: two rows of a 32-wide
/// product are 8 AVX2 accumulators, which leaves registers for the broadcasts.
const PRODUCT_ROWS: usize = 2;

/// `c = a·b` (`a` `m × k`, `b` `k × n`, row-major) for a product [`narrow`] allows, where
/// the SGEMM's packing and edge kernels cost more than the product (the ttq preset's H 32
/// update: 18 % less time with this). Each value is the SGEMM's own sum, a fused
/// multiply-add chain over `k` in order from zero, so the results are the same bits
/// (tested).
fn rows_product(a: &[f32], k: usize, b: &[f32], n: usize, c: &mut [f32]) {
    assert!(narrow(k, n), "rows_product: {k}×{n} is not narrow");
    assert_eq!(b.len(), k * n);
    assert_eq!(a.len() / k, c.len() / n);
    const W: usize = NARROW;
    let (b_rows, _) = b.as_chunks::<W>();
    let mut a_blocks = a.chunks_exact(k * PRODUCT_ROWS);
    let mut c_blocks = c.chunks_exact_mut(W * PRODUCT_ROWS);
    for (ab, cb) in (&mut a_blocks).zip(&mut c_blocks) {
        let mut acc = [[0.0f32; W]; PRODUCT_ROWS];
        for (i, br) in b_rows.iter().enumerate() {
            for (r, accr) in acc.iter_mut().enumerate() {
                let x = ab[r * k + i];
                for (s, bo) in accr.iter_mut().zip(br) {
                    *s = x.mul_add(*bo, *s);
                }
            }
        }
        for (cr, accr) in cb.chunks_exact_mut(W).zip(&acc) {
            cr.copy_from_slice(accr);
        }
    }
    for (ar, cr) in a_blocks
        .remainder()
        .chunks_exact(k)
        .zip(c_blocks.into_remainder().chunks_exact_mut(W))
    {
        let mut acc = [0.0f32; W];
        for (x, br) in ar.iter().zip(b_rows) {
            for (s, bo) in acc.iter_mut().zip(br) {
                *s = x.mul_add(*bo, *s);
            }
        }
        cr.copy_from_slice(&acc);
    }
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
    narrow_accumulate_t(x, &transposed(w, out, inp), inp, out, y);
}

/// `w` (`rows × cols`, row-major) transposed.
pub fn transposed(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

/// [`narrow_accumulate`] with the weights given transposed (`wt[i][o]`, `inp × out`), for
/// callers that apply the same layer to many tiles.
pub fn narrow_accumulate_t(x: &[f32], wt: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    assert_eq!(wt.len(), out * inp);
    assert_eq!(x.len() / inp.max(1), y.len() / out.max(1));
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
    narrow_backward_t(x, dy, inp, out, &mut acc);
    for o in 0..out {
        for i in 0..inp {
            dw[o * inp + i] += acc[i * out + o];
        }
    }
}

/// [`narrow_backward`] into a transposed accumulator: `dwt[i][o] += Σ_b x[b][i]·dy[b][o]`.
pub fn narrow_backward_t(x: &[f32], dy: &[f32], inp: usize, out: usize, dwt: &mut [f32]) {
    assert_eq!(dwt.len(), out * inp);
    at_width!(out, narrow_backward_t_at(x, dy, inp, out, dwt));
}

#[inline(always)]
fn narrow_backward_t_at<const W: usize>(
    x: &[f32],
    dy: &[f32],
    inp: usize,
    out: usize,
    dwt: &mut [f32],
) {
    let out = width::<W>(out);
    for (xr, dr) in x.chunks_exact(inp).zip(dy.chunks_exact(out)) {
        for (xi, arow) in xr.iter().zip(dwt.chunks_exact_mut(out)) {
            for (a, d) in arow.iter_mut().zip(dr) {
                *a += xi * d;
            }
        }
    }
}

/// A single-output layer: `y[b] = bias + x[b]·w` (a GEMM with one column is a poor fit).
pub fn dense_forward_1(x: &[f32], w: &[f32], bias: f32, y: &mut [f32]) {
    at_width!(w.len(), dense_forward_1_at(x, w, bias, y));
}

#[inline(always)]
fn dense_forward_1_at<const W: usize>(x: &[f32], w: &[f32], bias: f32, y: &mut [f32]) {
    let inp = width::<W>(w.len());
    let w = &w[..inp];
    for (xr, yo) in x.chunks_exact(inp).zip(y.iter_mut()) {
        *yo = bias + dot_lanes(xr, w);
    }
}

/// `Σ a·b` in [`LANES`] interleaved partial sums (summed pairwise at the end), so the
/// compiler can keep them in one vector register: a single running sum is a chain of
/// dependent adds that no compiler may reorder.
#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let (ac, ar) = a.as_chunks::<LANES>();
    let (bc, br) = b.as_chunks::<LANES>();
    for (x, y) in ac.iter().zip(bc) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    for (l, (x, y)) in ar.iter().zip(br).enumerate() {
        acc[l] += x * y;
    }
    let mut w = LANES;
    while w > 1 {
        w /= 2;
        for l in 0..w {
            acc[l] += acc[l + w];
        }
    }
    acc[0]
}

/// Partial sums of [`dot_lanes`]: one AVX-512 register of f32.
const LANES: usize = 16;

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

/// `y[r] = relu(base[r / group] + x[r]·wt)`: a split first layer whose state part `base`
/// (bias included) is shared by `group` consecutive rows, the narrow action part added and
/// the ReLU applied in one pass (`wt` transposed, `inp × out`).
pub fn spread_narrow_relu(
    base: &[f32],
    group: usize,
    x: &[f32],
    wt: &[f32],
    inp: usize,
    out: usize,
    y: &mut [f32],
) {
    assert_eq!(wt.len(), out * inp);
    assert!(group > 0 && y.len() <= base.len() / out * group * out);
    at_width!(out, spread_narrow_relu_at(base, group, x, wt, inp, out, y));
}

#[inline(always)]
fn spread_narrow_relu_at<const W: usize>(
    base: &[f32],
    group: usize,
    x: &[f32],
    wt: &[f32],
    inp: usize,
    out: usize,
    y: &mut [f32],
) {
    let out = width::<W>(out);
    for (r, (xr, yr)) in x.chunks_exact(inp).zip(y.chunks_exact_mut(out)).enumerate() {
        let b = &base[(r / group) * out..(r / group + 1) * out];
        yr.copy_from_slice(b);
        add_row_relu(xr, wt, yr);
    }
}

/// `y[r] = relu(y[r] + x[r]·wt)`: [`narrow_accumulate_t`] and [`relu`] in one pass.
pub fn narrow_relu(x: &[f32], wt: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    assert_eq!(wt.len(), out * inp);
    at_width!(out, narrow_relu_at(x, wt, inp, out, y));
}

#[inline(always)]
fn narrow_relu_at<const W: usize>(x: &[f32], wt: &[f32], inp: usize, out: usize, y: &mut [f32]) {
    let out = width::<W>(out);
    for (xr, yr) in x.chunks_exact(inp).zip(y.chunks_exact_mut(out)) {
        add_row_relu(xr, wt, yr);
    }
}

/// One row of [`narrow_relu`], in the order of [`narrow_accumulate_t`] then [`relu`].
#[inline(always)]
fn add_row_relu(xr: &[f32], wt: &[f32], yr: &mut [f32]) {
    let out = yr.len();
    for (xi, wrow) in xr.iter().zip(wt.chunks_exact(out)) {
        for (yo, wo) in yr.iter_mut().zip(wrow) {
            *yo += xi * wo;
        }
    }
    for v in yr {
        *v = v.max(0.0);
    }
}

/// [`dense_backward_1`] followed by [`relu_backward`] on its input gradient (`x` being the
/// ReLU output), in one pass.
pub fn dense_backward_1_relu(
    x: &[f32],
    dy: &[f32],
    w: &[f32],
    dx: &mut [f32],
    dw: &mut [f32],
    db: &mut f32,
) {
    at_width!(w.len(), dense_backward_1_relu_at(x, dy, w, dx, dw, db));
}

#[inline(always)]
fn dense_backward_1_relu_at<const W: usize>(
    x: &[f32],
    dy: &[f32],
    w: &[f32],
    dx: &mut [f32],
    dw: &mut [f32],
    db: &mut f32,
) {
    let inp = width::<W>(w.len());
    let (w, dw) = (&w[..inp], &mut dw[..inp]);
    for ((xr, d), dxr) in x.chunks_exact(inp).zip(dy).zip(dx.chunks_exact_mut(inp)) {
        *db += d;
        for ((g, xi), (dxi, wi)) in dw.iter_mut().zip(xr).zip(dxr.iter_mut().zip(w)) {
            *g += d * xi;
            *dxi = if *xi > 0.0 { d * wi } else { 0.0 };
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
        dense_backward_input(dy, w, inp, out, dx);
    }
}

/// `dx = dy·w` only (no parameter gradients): the input gradient through a layer whose
/// weights are held fixed (e.g. a critic when the actor is trained through it).
pub fn dense_backward_input(dy: &[f32], w: &[f32], inp: usize, out: usize, dx: &mut [f32]) {
    let batch = dy.len() / out;
    assert_eq!(dy.len(), batch * out);
    assert_eq!(w.len(), out * inp);
    assert_eq!(dx.len(), batch * inp);
    if narrow(out, inp) {
        rows_product(dy, out, w, inp, dx);
    } else {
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

/// ReLU in place.
pub fn relu(y: &mut [f32]) {
    for v in y {
        *v = v.max(0.0);
    }
}

/// Zeroes `dy` where the ReLU output `y` was not positive (and makes a kept −0.0 +0.0, which
/// no sum, product or Adam step downstream can tell apart).
pub fn relu_backward(y: &[f32], dy: &mut [f32]) {
    // A select, not a branch, so it vectorises. Kept as `*g`, the select stores back what it
    // loaded, and LLVM turns that into a masked store of the zeros (`vmaskmovps`), which
    // AMD's Zen cores run microcoded: 3.3× slower than `+ 0.0` and a full store here (213k
    // values, 210 against 64 µs), 5 % of a CFlowNet update's time (docs/speed.md, fifth round).
    for (g, v) in dy.iter_mut().zip(y) {
        *g = if *v > 0.0 { *g + 0.0 } else { 0.0 };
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

    /// `dot_lanes` sums its 16 interleaved partial sums as a pairwise tree, for lengths
    /// with and without a tail.
    #[test]
    fn dot_lanes_sums_in_the_tree_order() {
        let mut g = SplitMix64::new(14);
        for n in [1, 15, 16, 32, 37, 56, 64, 256] {
            let (a, b) = (rand_vec(&mut g, n), rand_vec(&mut g, n));
            let mut acc = [0.0f32; LANES];
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                acc[i % LANES] += x * y;
            }
            let mut w = LANES;
            while w > 1 {
                w /= 2;
                for l in 0..w {
                    acc[l] += acc[l + w];
                }
            }
            assert_eq!(dot_lanes(&a, &b).to_bits(), acc[0].to_bits(), "length {n}");
        }
    }

    /// `dense_forward_relu_1` against the unfused kernels, bit for bit, at the built-in
    /// widths and others.
    #[test]
    fn relu_1_rows_match_at_every_width() {
        let mut g = SplitMix64::new(13);
        for out in [16, 32, 56, 64, 24, 40] {
            let (b, inp) = (9, 20);
            let x = rand_vec(&mut g, b * inp);
            let w = rand_vec(&mut g, out * inp);
            let bias = rand_vec(&mut g, out);
            let w1 = rand_vec(&mut g, out);
            let mut want = vec![0.0; b * out];
            dense_forward_relu(&x, &w, &bias, inp, out, &mut want);
            let mut z_want = vec![0.0; b];
            dense_forward_1(&want, &w1, -0.3, &mut z_want);
            let (mut y, mut z) = (vec![0.0; b * out], vec![0.0; b]);
            dense_forward_relu_1(&x, &w, &bias, inp, out, &mut y, &w1, -0.3, &mut z);
            assert_eq!(y, want, "width {out}");
            assert_eq!(z, z_want, "width {out}");
            assert!(z.iter().any(|v| *v != z[0]));
        }
    }

    /// The fused kernels against the unfused ones they replace: bit for bit where only the
    /// passes are merged, within f32 rounding for the lane-split dot product.
    #[test]
    fn fused_kernels_match_their_parts() {
        let mut g = SplitMix64::new(12);
        let (b, inp, out, a) = (37, 20, 24, 2);
        let x = rand_vec(&mut g, b * inp);
        let w = rand_vec(&mut g, out * inp);
        let bias = rand_vec(&mut g, out);
        let mut want = vec![0.0; b * out];
        dense_forward(&x, &w, &bias, inp, out, &mut want);
        let mut y = vec![0.0; b * out];
        dense_forward_bias(&x, &w, &bias, inp, out, &mut y);
        assert_eq!(y, want);
        relu(&mut want);
        dense_forward_relu(&x, &w, &bias, inp, out, &mut y);
        assert_eq!(y, want);
        let w1 = rand_vec(&mut g, out);
        let mut z_want = vec![0.0; b];
        dense_forward_1(&want, &w1, 0.7, &mut z_want);
        let mut z = vec![0.0; b];
        dense_forward_relu_1(&x, &w, &bias, inp, out, &mut y, &w1, 0.7, &mut z);
        assert_eq!(y, want);
        assert_eq!(z, z_want);
        // dense_forward_1 against a plain f64 dot product.
        for (r, zr) in z_want.iter().enumerate() {
            let row = &want[r * out..(r + 1) * out];
            let d: f64 = 0.7
                + row
                    .iter()
                    .zip(&w1)
                    .map(|(p, q)| (p * q) as f64)
                    .sum::<f64>();
            assert!((*zr as f64 - d).abs() < 1e-5 * (1.0 + d.abs()));
        }

        // Narrow parts: spread and in place, against copy + narrow_accumulate + relu.
        let group = 5;
        let base = rand_vec(&mut g, b.div_ceil(group) * out);
        let xa = rand_vec(&mut g, b * a);
        let wa = rand_vec(&mut g, out * a);
        let wt = transposed(&wa, out, a);
        let mut want = vec![0.0; b * out];
        for (r, row) in want.chunks_exact_mut(out).enumerate() {
            row.copy_from_slice(&base[(r / group) * out..(r / group + 1) * out]);
        }
        let mut y = want.clone();
        narrow_accumulate(&xa, &wa, a, out, &mut want);
        relu(&mut want);
        narrow_relu(&xa, &wt, a, out, &mut y);
        assert_eq!(y, want);
        let mut y = vec![0.0; b * out];
        spread_narrow_relu(&base, group, &xa, &wt, a, out, &mut y);
        assert_eq!(y, want);

        // Backward: the single-output layer with its ReLU, the transposed narrow gradient.
        let dz = rand_vec(&mut g, b);
        let (mut dx1, mut dx2) = (vec![0.0; b * out], vec![0.0; b * out]);
        let (mut dw1, mut dw2) = (vec![0.1; out], vec![0.1; out]);
        let (mut db1, mut db2) = (0.2f32, 0.2f32);
        dense_backward_1(&want, &dz, &w1, &mut dx1, &mut dw1, &mut db1);
        relu_backward(&want, &mut dx1);
        dense_backward_1_relu(&want, &dz, &w1, &mut dx2, &mut dw2, &mut db2);
        assert_eq!((dx1, dw1, db1), (dx2, dw2, db2));
        let dy = rand_vec(&mut g, b * out);
        let mut dwa = vec![0.0; out * a];
        narrow_backward(&xa, &dy, a, out, &mut dwa);
        let mut dwt = vec![0.0; out * a];
        narrow_backward_t(&xa, &dy, a, out, &mut dwt);
        assert_eq!(transposed(&dwt, a, out), dwa);
    }

    /// The narrow kernels at a constant width ([`at_width`]) give the bits of the same loop
    /// with the width read at run time, at every width the dispatch names.
    #[test]
    fn constant_widths_match_the_run_time_width() {
        let mut g = SplitMix64::new(15);
        let (b, a, group): (usize, usize, usize) = (23, 2, 4);
        for out in [32, 56, 64, 256] {
            let base = rand_vec(&mut g, b.div_ceil(group) * out);
            let xa = rand_vec(&mut g, b * a);
            let wt = rand_vec(&mut g, a * out);
            let (mut y1, mut y2) = (vec![0.0; b * out], vec![0.0; b * out]);
            spread_narrow_relu(&base, group, &xa, &wt, a, out, &mut y1);
            spread_narrow_relu_at::<0>(&base, group, &xa, &wt, a, out, &mut y2);
            assert_eq!(y1, y2, "spread, width {out}");
            let mut y3 = rand_vec(&mut g, b * out);
            let mut y4 = y3.clone();
            narrow_relu(&xa, &wt, a, out, &mut y3);
            narrow_relu_at::<0>(&xa, &wt, a, out, &mut y4);
            assert_eq!(y3, y4, "narrow, width {out}");
            let dy = rand_vec(&mut g, b * out);
            let mut d1 = rand_vec(&mut g, a * out);
            let mut d2 = d1.clone();
            narrow_backward_t(&xa, &dy, a, out, &mut d1);
            narrow_backward_t_at::<0>(&xa, &dy, a, out, &mut d2);
            assert_eq!(d1, d2, "narrow backward, width {out}");

            let (bias, w1) = (rand_vec(&mut g, out), rand_vec(&mut g, out));
            let pre = rand_vec(&mut g, b * out);
            let (mut h1, mut h2) = (pre.clone(), pre.clone());
            let (mut z1, mut z2) = (vec![0.0; b], vec![0.0; b]);
            at_width!(out, bias_relu_1(out, &mut h1, &bias, &w1, 0.4, &mut z1));
            bias_relu_1::<0>(out, &mut h2, &bias, &w1, 0.4, &mut z2);
            assert_eq!((&h1, &z1), (&h2, &z2), "bias, relu, output, width {out}");
            dense_forward_1(&h1, &w1, 0.4, &mut z1);
            dense_forward_1_at::<0>(&h1, &w1, 0.4, &mut z2);
            assert_eq!(z1, z2, "single output, width {out}");
            let dz = rand_vec(&mut g, b);
            let (mut dx1, mut dx2) = (vec![0.0; b * out], vec![0.0; b * out]);
            let (mut dw1, mut dw2) = (vec![0.1; out], vec![0.1; out]);
            let (mut db1, mut db2) = (0.2f32, 0.2f32);
            dense_backward_1_relu(&h1, &dz, &w1, &mut dx1, &mut dw1, &mut db1);
            dense_backward_1_relu_at::<0>(&h1, &dz, &w1, &mut dx2, &mut dw2, &mut db2);
            assert_eq!((dx1, dw1, db1), (dx2, dw2, db2), "backward, width {out}");
        }
    }

    /// The property [`split_rows`] and the per-critic [`serial`] GEMMs rest on: a product
    /// gives the same bits on one thread or two, for row halves or the whole, at the
    /// baselines' shapes (inner widths up to 400); and the fused bias + ReLU equals the
    /// bias-first product followed by [`relu`].
    #[test]
    fn gemm_bits_do_not_depend_on_threads_or_row_split() {
        let mut g = SplitMix64::new(21);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for &(batch, inp, out) in &[
            (256, 12, 400),
            (256, 400, 300),
            (256, 300, 1),
            (256, 256, 256),
        ] {
            let x = rand_vec(&mut g, batch * inp);
            let w = rand_vec(&mut g, out * inp);
            let bias = rand_vec(&mut g, out);
            let mut one = vec![0.0; batch * out];
            serial(|| dense_forward(&x, &w, &bias, inp, out, &mut one));
            let mut two = vec![0.0; batch * out];
            pool.install(|| dense_forward(&x, &w, &bias, inp, out, &mut two));
            assert_eq!(one, two, "{batch}x{inp}x{out} threads");
            let mut halves = vec![0.0; batch * out];
            let (h0, h1) = halves.split_at_mut(batch / 2 * out);
            let (x0, x1) = x.split_at(batch / 2 * inp);
            dense_forward(x0, &w, &bias, inp, out, h0);
            dense_forward(x1, &w, &bias, inp, out, h1);
            assert_eq!(one, halves, "{batch}x{inp}x{out} halves");
            relu(&mut one);
            pool.install(|| dense_forward_relu(&x, &w, &bias, inp, out, &mut two));
            assert_eq!(one, two, "{batch}x{inp}x{out} fused relu");
            let dy = rand_vec(&mut g, batch * out);
            let mut dx1 = vec![0.0; batch * inp];
            serial(|| dense_backward_input(&dy, &w, inp, out, &mut dx1));
            let mut dx2 = vec![0.0; batch * inp];
            pool.install(|| dense_backward_input(&dy, &w, inp, out, &mut dx2));
            assert_eq!(dx1, dx2, "{batch}x{inp}x{out} input gradient");
        }
    }

    #[test]
    fn serial_is_scoped() {
        assert!(!SERIAL.with(|s| s.get()));
        serial(|| {
            assert!(SERIAL.with(|s| s.get()));
            assert!(matches!(
                parallelism(4096, 256, 256),
                gemm::Parallelism::None
            ));
        });
        assert!(!SERIAL.with(|s| s.get()));
    }

    /// The narrow product is the SGEMM's sum bit for bit, at every depth up to 70 and at odd
    /// row counts (the one-row remainder), on the CPU the tests run on; wider products are
    /// not narrow.
    #[test]
    fn rows_product_is_the_sgemm_bit_for_bit() {
        let mut g = SplitMix64::new(21);
        let mut shapes = vec![(834, 32, 32), (835, 12, 32), (1, 3, 32)];
        for m in [1, 2, 3, 5, 8, 16, 17, 100, 256] {
            for k in 1..=70 {
                shapes.push((m, k, 32));
            }
        }
        for (m, k, n) in shapes {
            let a = rand_vec(&mut g, m * k);
            let b = rand_vec(&mut g, k * n);
            let mut want = vec![0.0; m * n];
            sgemm(m, k, n, &a, (k, 1), &b, (n, 1), 0.0, &mut want, (n, 1));
            let mut got = vec![f32::NAN; m * n];
            if !narrow(k, n) {
                assert!(k == 2 || !cfg!(target_feature = "fma"));
                continue;
            }
            rows_product(&a, k, &b, n, &mut got);
            let same = got
                .iter()
                .zip(&want)
                .all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "{m}×{k}·{k}×{n}");
        }
        assert!(!narrow(3, 16) && !narrow(32, 64) && !narrow(2, 32));
    }

    #[test]
    fn relu_pair() {
        let mut y = vec![-1.0, 0.0, 2.0];
        relu(&mut y);
        assert_eq!(y, [0.0, 0.0, 2.0]);
        let mut dy = vec![1.0, 1.0, 1.0];
        relu_backward(&y, &mut dy);
        assert_eq!(dy, [0.0, 0.0, 1.0]);
        // Zeros are +0.0 whichever sign came in; every other value passes bit for bit.
        let y = vec![1.0, -1.0, 3.0, 1.0, 0.5];
        let mut dy = vec![-0.0, -0.0, -2.5e-39, f32::MIN_POSITIVE, -7.25];
        relu_backward(&y, &mut dy);
        let bits: Vec<u32> = dy.iter().map(|x| x.to_bits()).collect();
        let want = [0.0f32, 0.0, -2.5e-39, f32::MIN_POSITIVE, -7.25].map(f32::to_bits);
        assert_eq!(bits, want);
    }
}
