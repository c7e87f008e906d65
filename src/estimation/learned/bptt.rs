//! The fused LSTM's recurrence differentiated by hand (backpropagation through time) in
//! plain f32, as cuDNN does, instead of through burn's autodiff graph.
//!
//! burn records every per-step operation of the recurrence as a graph node (hundreds of
//! small tensors per layer, each hashed, allocated and zero-filled in the backward), which is
//! most of a step's time on the CPU. Here a layer's forward keeps its gate activations and
//! cell states, and its backward walks the steps in reverse with one `[B, 4H] × [4H, H]`
//! matmul a step; every weight gradient is then one large matmul over all steps. Only the
//! head and the loss go through autodiff, so any burn loss can be used unchanged.
//!
//! Layout and gate order are those of [`super::net`]: per layer `w_ih [in × 4H]`,
//! `w_hh [H × 4H]`, `b [4H]` (gates i, f, g, o), then `w_out [H × O]`, `b_out [O]`.

use burn::tensor::backend::AutodiffBackend;
use burn::tensor::{Tensor, TensorData};

use super::NetShape;
use super::activation::{sigmoid, tanh};

/// A row-major matrix operand: its values, rows and columns, and whether to use its transpose.
#[derive(Clone, Copy)]
struct Mat<'a> {
    v: &'a [f32],
    rows: usize,
    cols: usize,
    t: bool,
}

impl<'a> Mat<'a> {
    fn new(v: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat {
            v,
            rows,
            cols,
            t: false,
        }
    }
    fn t(self) -> Self {
        Mat { t: !self.t, ..self }
    }
    /// Rows and columns as used (after the transpose, if any).
    fn dims(&self) -> (usize, usize) {
        if self.t {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }
    /// Row and column strides as used.
    fn strides(&self) -> (isize, isize) {
        if self.t {
            (1, self.cols as isize)
        } else {
            (self.cols as isize, 1)
        }
    }
}

/// `c = a · b + beta · c`, `c` row-major `[m, n]`.
fn gemm(a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) {
    let (m, k) = a.dims();
    let (k2, n) = b.dims();
    // The bounds the unsafe call relies on.
    assert!(
        k == k2 && a.v.len() == a.rows * a.cols && b.v.len() == b.rows * b.cols && c.len() == m * n,
        "gemm operands: [{m}, {k}] x [{k2}, {n}] into {} values",
        c.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    let (rsa, csa) = a.strides();
    let (rsb, csb) = b.strides();
    // SAFETY: every index matrixmultiply touches, `i·rs + j·cs` for `i < rows` and `j < cols`
    // of each operand as used, lies within the slice lengths checked above.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.v.as_ptr(),
            rsa,
            csa,
            b.v.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// What one layer's forward keeps for its backward, all time-major (`row = t·B + b`).
struct LayerTape {
    /// The layer's input `[T·B, d]`.
    input: Vec<f32>,
    /// Gate activations `[T·B, 4H]`: σ(i), σ(f), tanh(g), σ(o).
    gates: Vec<f32>,
    /// Cell states `[T·B, H]`.
    cell: Vec<f32>,
    /// tanh of the cell states `[T·B, H]`.
    tanh_cell: Vec<f32>,
    /// Hidden states (the layer's output) `[T·B, H]`.
    hidden: Vec<f32>,
}

/// One layer's weights, borrowed from the flat vector.
#[derive(Clone, Copy)]
struct LayerWeights<'a> {
    /// Input width.
    d: usize,
    /// `[d, 4H]`.
    w_ih: &'a [f32],
    /// `[H, 4H]`.
    w_hh: &'a [f32],
    /// `[4H]`.
    b: &'a [f32],
}

/// One layer's forward over all steps from zero states.
fn layer_forward(input: Vec<f32>, w: &LayerWeights<'_>, steps: usize, batch: usize) -> LayerTape {
    let LayerWeights { d, w_ih, w_hh, b } = *w;
    let g4 = b.len();
    let hd = g4 / 4;
    let rows = steps * batch;
    let mut gates = vec![0.0f32; rows * g4];
    // All steps' input projections in one matmul, bias added after.
    gemm(Mat::new(&input, rows, d), Mat::new(w_ih, d, g4), 0.0, &mut gates);
    for row in gates.chunks_exact_mut(g4) {
        for (x, bb) in row.iter_mut().zip(b) {
            *x += bb;
        }
    }
    let mut cell = vec![0.0f32; rows * hd];
    let mut tanh_cell = vec![0.0f32; rows * hd];
    let mut hidden = vec![0.0f32; rows * hd];
    for t in 0..steps {
        let (r0, r1) = (t * batch, (t + 1) * batch);
        if t > 0 {
            let h_prev = &hidden[(t - 1) * batch * hd..r0 * hd];
            gemm(
                Mat::new(h_prev, batch, hd),
                Mat::new(w_hh, hd, g4),
                1.0,
                &mut gates[r0 * g4..r1 * g4],
            );
        }
        for r in r0..r1 {
            let g = &mut gates[r * g4..(r + 1) * g4];
            let (ifg, o) = g.split_at_mut(3 * hd);
            let (i_f, gg) = ifg.split_at_mut(2 * hd);
            i_f.iter_mut().chain(o.iter_mut()).for_each(|x| *x = sigmoid(*x));
            gg.iter_mut().for_each(|x| *x = tanh(*x));
            let (i, f) = i_f.split_at(hd);
            let (done, now) = cell.split_at_mut(r * hd);
            let c = &mut now[..hd];
            if t > 0 {
                let c_prev = &done[(r - batch) * hd..(r - batch + 1) * hd];
                for j in 0..hd {
                    c[j] = f[j] * c_prev[j] + i[j] * gg[j];
                }
            } else {
                for j in 0..hd {
                    c[j] = i[j] * gg[j];
                }
            }
            let tc = &mut tanh_cell[r * hd..(r + 1) * hd];
            let h = &mut hidden[r * hd..(r + 1) * hd];
            for j in 0..hd {
                tc[j] = tanh(c[j]);
                h[j] = o[j] * tc[j];
            }
        }
    }
    LayerTape {
        input,
        gates,
        cell,
        tanh_cell,
        hidden,
    }
}

/// One layer's backward: from `d_hidden [T·B, H]`, its gradients `[∂w_ih, ∂w_hh, ∂b]` and,
/// when `want_input`, the gradient into its input `[T·B, d]`.
fn layer_backward(
    tape: &LayerTape,
    d_hidden: &[f32],
    w: &LayerWeights<'_>,
    steps: usize,
    batch: usize,
    want_input: bool,
) -> ([Vec<f32>; 3], Option<Vec<f32>>) {
    let LayerWeights { d, w_ih, w_hh, .. } = *w;
    let g4 = w.b.len();
    let hd = g4 / 4;
    let rows = steps * batch;
    // Gradients of the gates' pre-activations.
    let mut d_pre = vec![0.0f32; rows * g4];
    let mut dh_next = vec![0.0f32; batch * hd];
    let mut dc_next = vec![0.0f32; batch * hd];
    for t in (0..steps).rev() {
        for bi in 0..batch {
            let r = t * batch + bi;
            let g = &tape.gates[r * g4..(r + 1) * g4];
            let dp = &mut d_pre[r * g4..(r + 1) * g4];
            for j in 0..hd {
                let (i, f, gg, o) = (g[j], g[hd + j], g[2 * hd + j], g[3 * hd + j]);
                let tc = tape.tanh_cell[r * hd + j];
                let dh = d_hidden[r * hd + j] + dh_next[bi * hd + j];
                let dc = dh * o * (1.0 - tc * tc) + dc_next[bi * hd + j];
                let c_prev = if t > 0 { tape.cell[(r - batch) * hd + j] } else { 0.0 };
                dp[j] = dc * gg * i * (1.0 - i);
                dp[hd + j] = dc * c_prev * f * (1.0 - f);
                dp[2 * hd + j] = dc * i * (1.0 - gg * gg);
                dp[3 * hd + j] = dh * tc * o * (1.0 - o);
                dc_next[bi * hd + j] = dc * f;
            }
        }
        if t > 0 {
            gemm(
                Mat::new(&d_pre[t * batch * g4..(t + 1) * batch * g4], batch, g4),
                Mat::new(w_hh, hd, g4).t(),
                0.0,
                &mut dh_next,
            );
        }
    }
    let mut dw_ih = vec![0.0f32; d * g4];
    gemm(
        Mat::new(&tape.input, rows, d).t(),
        Mat::new(&d_pre, rows, g4),
        0.0,
        &mut dw_ih,
    );
    // h_{t-1} pairs with the gates of step t; h_{-1} = 0 adds nothing.
    let mut dw_hh = vec![0.0f32; hd * g4];
    if steps > 1 {
        let n = (steps - 1) * batch;
        gemm(
            Mat::new(&tape.hidden[..n * hd], n, hd).t(),
            Mat::new(&d_pre[batch * g4..], n, g4),
            0.0,
            &mut dw_hh,
        );
    }
    let mut db = vec![0.0f32; g4];
    for row in d_pre.chunks_exact(g4) {
        for (a, x) in db.iter_mut().zip(row) {
            *a += x;
        }
    }
    let d_input = want_input.then(|| {
        let mut dx = vec![0.0f32; rows * d];
        gemm(Mat::new(&d_pre, rows, g4), Mat::new(w_ih, d, g4).t(), 0.0, &mut dx);
        dx
    });
    ([dw_ih, dw_hh, db], d_input)
}

/// Loss and flat gradients of one network on one batch `x [B, T, in]`, as
/// [`super::net::fused_grads`] computes them, with the recurrence differentiated by hand.
pub fn bptt_grads<B: AutodiffBackend>(
    shape: NetShape,
    flat: &[f32],
    x: Tensor<B::InnerBackend, 3>,
    loss_fn: impl FnOnce(Tensor<B, 3>) -> Tensor<B, 1>,
) -> (Tensor<B, 1>, Vec<f32>) {
    assert_eq!(flat.len(), shape.param_count(), "flat parameter length");
    let device = x.device();
    let [batch, steps, d0] = x.dims();
    assert_eq!(d0, shape.input, "input width");
    let (hd, g4) = (shape.hidden, 4 * shape.hidden);
    let input = x
        .swap_dims(0, 1)
        .reshape([steps * batch, d0])
        .into_data()
        .to_vec::<f32>()
        .expect("the inner backend holds f32");

    let blocks = shape.blocks();
    let layers: Vec<LayerWeights<'_>> = blocks
        .chunks_exact(3)
        .map(|r| LayerWeights {
            d: r[0].len() / g4,
            w_ih: &flat[r[0].clone()],
            w_hh: &flat[r[1].clone()],
            b: &flat[r[2].clone()],
        })
        .collect();
    let (w_out_at, b_out_at) = (blocks[3 * shape.layers].start, blocks[3 * shape.layers + 1].start);

    let mut tapes: Vec<LayerTape> = Vec::with_capacity(shape.layers);
    let mut next = input;
    for w in &layers {
        let tape = layer_forward(next, w, steps, batch);
        next = tape.hidden.clone();
        tapes.push(tape);
    }

    // The head and the loss through autodiff, from the top layer's outputs as a leaf.
    let top = Tensor::<B, 2>::from_data(TensorData::new(next, [steps * batch, hd]), &device).require_grad();
    let w_out = Tensor::<B, 2>::from_data(
        TensorData::new(flat[w_out_at..b_out_at].to_vec(), [hd, shape.outputs]),
        &device,
    )
    .require_grad();
    let b_out = Tensor::<B, 2>::from_data(
        TensorData::new(flat[b_out_at..b_out_at + shape.outputs].to_vec(), [1, shape.outputs]),
        &device,
    )
    .require_grad();
    let y = (burn::tensor::activation::relu(top.clone()).matmul(w_out.clone()) + b_out.clone())
        .reshape([steps, batch, shape.outputs])
        .swap_dims(0, 1);
    let loss = loss_fn(y);
    let grads = loss.backward();
    let values = |t: &Tensor<B, 2>, n: usize| -> Vec<f32> {
        t.grad(&grads)
            .and_then(|g| g.into_data().to_vec::<f32>().ok())
            .filter(|v| v.len() == n)
            .unwrap_or_else(|| vec![0.0; n])
    };
    let mut upstream = values(&top, steps * batch * hd);
    let head = [values(&w_out, hd * shape.outputs), values(&b_out, shape.outputs)];

    let mut per_layer: Vec<[Vec<f32>; 3]> = Vec::with_capacity(shape.layers);
    for (l, (tape, w)) in tapes.iter().zip(&layers).enumerate().rev() {
        let (g, dx) = layer_backward(tape, &upstream, w, steps, batch, l > 0);
        per_layer.push(g);
        if let Some(dx) = dx {
            upstream = dx;
        }
    }
    let mut out = Vec::with_capacity(flat.len());
    for g in per_layer.into_iter().rev() {
        for part in g {
            out.extend_from_slice(&part);
        }
    }
    for part in head {
        out.extend_from_slice(&part);
    }
    (loss, out)
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Tensor, TensorData};

    use super::*;
    use crate::estimation::learned::net::{fused_grads, init_params};
    use crate::estimation::learned::train::{Ad, Inner};
    use crate::rng::Draw;

    /// Seeded weights, inputs in [-1, 1] and targets in [0, 1].
    fn case(shape: NetShape, batch: usize, steps: usize) -> (Vec<f32>, Tensor<Inner, 3>, Tensor<Inner, 3>) {
        let device = Default::default();
        let w = init_params(&shape, &mut crate::rng::stream(7, 0));
        let mut rng = crate::rng::stream(7, 1);
        let mut draw =
            |n: usize, lo: f64, hi: f64| -> Vec<f32> { (0..n).map(|_| rng.uniform(lo, hi) as f32).collect() };
        let x = TensorData::new(
            draw(batch * steps * shape.input, -1.0, 1.0),
            [batch, steps, shape.input],
        );
        let y = TensorData::new(
            draw(batch * steps * shape.outputs, 0.0, 1.0),
            [batch, steps, shape.outputs],
        );
        (w, Tensor::from_data(x, &device), Tensor::from_data(y, &device))
    }

    #[test]
    fn hand_written_bptt_matches_autodiff() {
        let shape = NetShape {
            input: 5,
            hidden: 6,
            layers: 3,
            outputs: 4,
        };
        let (w, x, y) = case(shape, 3, 7);
        let loss = |y: Tensor<Inner, 3>| move |out: Tensor<Ad, 3>| (out - Tensor::from_inner(y)).powi_scalar(2).mean();
        let (la, ga) = fused_grads::<Ad>(shape, &w, x.clone(), loss(y.clone()));
        let (lb, gb) = bptt_grads::<Ad>(shape, &w, x, loss(y));
        let (la, lb) = (la.into_scalar(), lb.into_scalar());
        assert!((la - lb).abs() <= 1e-6 * la.abs().max(1.0), "loss {la} vs {lb}");
        assert_eq!(ga.len(), gb.len());
        // Block by block, so that a small block (the bottom layer's) cannot hide behind the
        // head's large gradients.
        for (n, block) in shape.blocks().into_iter().enumerate() {
            let scale = ga[block.clone()].iter().fold(0.0f32, |m, g| m.max(g.abs()));
            assert!(scale > 0.0, "block {n}: the reference gradient is all zero");
            for k in block {
                let (a, b) = (ga[k], gb[k]);
                assert!(
                    (a - b).abs() <= 1e-4 * scale,
                    "block {n}, gradient {k}: autodiff {a}, bptt {b}"
                );
            }
        }
    }

    #[test]
    fn hand_written_bptt_matches_a_finite_difference() {
        let shape = NetShape {
            input: 3,
            hidden: 4,
            layers: 2,
            outputs: 2,
        };
        let (w, x, y) = case(shape, 2, 5);
        let loss_at = |w: &[f32]| -> (f64, Vec<f32>) {
            let y = y.clone();
            let (l, g) = bptt_grads::<Ad>(shape, w, x.clone(), move |out: Tensor<Ad, 3>| {
                (out - Tensor::from_inner(y)).powi_scalar(2).mean()
            });
            (l.into_scalar() as f64, g)
        };
        let (_, g) = loss_at(&w);
        // The largest gradient of every block: each layer's w_ih, w_hh and b, and the head.
        for block in shape.blocks() {
            let k = block
                .clone()
                .max_by(|&a, &b| g[a].abs().total_cmp(&g[b].abs()))
                .unwrap_or(block.start);
            assert!(g[k].abs() > 1e-3, "weight {k}: gradient {} too small to test", g[k]);
            let h = 1e-2f32;
            let (mut up, mut down) = (w.clone(), w.clone());
            up[k] += h;
            down[k] -= h;
            let numeric = (loss_at(&up).0 - loss_at(&down).0) / (2.0 * h as f64);
            assert!(
                (numeric - g[k] as f64).abs() <= 2e-3 * numeric.abs() + 1e-5,
                "weight {k}: numeric {numeric}, bptt {}",
                g[k]
            );
        }
    }
}
