//! The fused LSTM over a flat parameter vector, generic over burn backends.
//!
//! Layout of one network's parameters in the flat vector, layer by layer:
//! `w_ih [in × 4H]`, `w_hh [H × 4H]`, `b [4H]` (gates in the order i, f, g, o, as PyTorch),
//! then the head `w_out [H × O]`, `b_out [O]`; all row-major. The head reads ReLU(h) of the
//! top layer (the paper uses ReLU throughout).
//!
//! [`FusedLstm::forward`] projects the inputs of all time steps in one `[B·T, in] × [in, 4H]`
//! matmul and runs one `[B, H] × [H, 4H]` matmul per step with the four gates fused.

use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Tensor, TensorData};

use super::NetShape;
use crate::rng::Draw;

/// One fused LSTM layer's tensors.
#[derive(Debug, Clone)]
pub struct LayerTensors<B: Backend> {
    /// Input weights `[in, 4H]`.
    pub w_ih: Tensor<B, 2>,
    /// Recurrent weights `[H, 4H]`.
    pub w_hh: Tensor<B, 2>,
    /// Bias `[1, 4H]`.
    pub b: Tensor<B, 2>,
}

/// A stacked fused LSTM with its linear head, as burn tensors.
#[derive(Debug, Clone)]
pub struct FusedLstm<B: Backend> {
    /// The network's shape.
    pub shape: NetShape,
    /// LSTM layers, bottom first.
    pub layers: Vec<LayerTensors<B>>,
    /// Head weights `[H, O]`.
    pub w_out: Tensor<B, 2>,
    /// Head bias `[1, O]`.
    pub b_out: Tensor<B, 2>,
}

/// The `[rows, cols]` tensor in `flat[block]`.
fn tensor<B: Backend>(flat: &[f32], block: std::ops::Range<usize>, cols: usize, device: &B::Device) -> Tensor<B, 2> {
    let rows = block.len() / cols;
    Tensor::from_data(TensorData::new(flat[block].to_vec(), [rows, cols]), device)
}

/// One LSTM step from fused pre-activations `gates` = [i | f | g | o] (each `hd` wide)
/// and the cell state: the new hidden and cell states.
fn lstm_cell<B: Backend>(gates: Tensor<B, 2>, c: Tensor<B, 2>, hd: usize) -> (Tensor<B, 2>, Tensor<B, 2>) {
    let s = sigmoid(gates.clone());
    let i = s.clone().narrow(1, 0, hd);
    let f = s.clone().narrow(1, hd, hd);
    let o = s.narrow(1, 3 * hd, hd);
    let g = gates.narrow(1, 2 * hd, hd).tanh();
    let c = f * c + i * g;
    (o * c.clone().tanh(), c)
}

impl<B: Backend> FusedLstm<B> {
    /// Builds the tensors from `flat` (exactly `shape.param_count()` values).
    pub fn from_flat(shape: NetShape, flat: &[f32], device: &B::Device) -> Self {
        assert_eq!(flat.len(), shape.param_count(), "flat parameter length");
        let g = 4 * shape.hidden;
        // Blocks in flat order: w_ih, w_hh, b per layer, then w_out, b_out.
        let blocks = shape.blocks();
        let at = |i: usize, cols: usize| tensor(flat, blocks[i].clone(), cols, device);
        let layers = (0..shape.layers)
            .map(|l| LayerTensors {
                w_ih: at(3 * l, g),
                w_hh: at(3 * l + 1, g),
                b: at(3 * l + 2, g),
            })
            .collect();
        let head = 3 * shape.layers;
        let (w_out, b_out) = (at(head, shape.outputs), at(head + 1, shape.outputs));
        FusedLstm {
            shape,
            layers,
            w_out,
            b_out,
        }
    }

    /// Every parameter tensor in flat order.
    pub fn leaves(&self) -> Vec<&Tensor<B, 2>> {
        let mut v = Vec::with_capacity(3 * self.layers.len() + 2);
        for l in &self.layers {
            v.extend([&l.w_ih, &l.w_hh, &l.b]);
        }
        v.extend([&self.w_out, &self.b_out]);
        v
    }

    /// Applies `f` to every parameter tensor.
    pub fn map(self, f: impl Fn(Tensor<B, 2>) -> Tensor<B, 2>) -> Self {
        FusedLstm {
            shape: self.shape,
            layers: self
                .layers
                .into_iter()
                .map(|l| LayerTensors {
                    w_ih: f(l.w_ih),
                    w_hh: f(l.w_hh),
                    b: f(l.b),
                })
                .collect(),
            w_out: f(self.w_out),
            b_out: f(self.b_out),
        }
    }

    /// Head outputs at every step: input `[B, T, in]`, output `[B, T, O]`.
    pub fn forward(&self, x: Tensor<B, 3>) -> Tensor<B, 3> {
        let [batch, steps, _] = x.dims();
        let h_dim = self.shape.hidden;
        let device = x.device();
        let mut seq = x;
        for layer in &self.layers {
            let [_, _, d] = seq.dims();
            // All time steps' input projections in one matmul.
            let xp = (seq.reshape([batch * steps, d]).matmul(layer.w_ih.clone()) + layer.b.clone()).reshape([
                batch,
                steps,
                4 * h_dim,
            ]);
            let mut h = Tensor::<B, 2>::zeros([batch, h_dim], &device);
            let mut c = Tensor::<B, 2>::zeros([batch, h_dim], &device);
            let mut outs = Vec::with_capacity(steps);
            for t in 0..steps {
                let gates = xp.clone().narrow(1, t, 1).reshape([batch, 4 * h_dim]) + h.matmul(layer.w_hh.clone());
                (h, c) = lstm_cell(gates, c, h_dim);
                outs.push(h.clone());
            }
            seq = Tensor::stack(outs, 1);
        }
        let y = relu(seq).reshape([batch * steps, h_dim]).matmul(self.w_out.clone()) + self.b_out.clone();
        y.reshape([batch, steps, self.shape.outputs])
    }
}

/// One layer's part of the autodiff graph in [`fused_grads`].
struct LayerRun<B: AutodiffBackend> {
    /// The layer's input, time-major `[T·B, d]` (untracked).
    input: Tensor<B::InnerBackend, 2>,
    /// Its input weights `[d, 4H]` (untracked: their gradient is one matmul, below).
    w_ih: Tensor<B::InnerBackend, 2>,
    /// Tracked leaves: each step's input projection `[B, 4H]`.
    xp: Vec<Tensor<B, 2>>,
    /// Tracked leaf `[H, 4H]`.
    w_hh: Tensor<B, 2>,
    /// Tracked leaf `[1, 4H]`.
    b: Tensor<B, 2>,
    /// The layer's outputs, time-major `[T, B, H]` (tracked).
    out: Tensor<B, 3>,
}

fn grad_or_zeros<B: AutodiffBackend, const D: usize>(
    t: &Tensor<B, D>,
    grads: &B::Gradients,
) -> Tensor<B::InnerBackend, D> {
    t.grad(grads).unwrap_or_else(|| Tensor::zeros(t.shape(), &t.device()))
}

fn push_flat<B: Backend, const D: usize>(t: Tensor<B, D>, out: &mut Vec<f32>) {
    let n = t.shape().num_elements();
    match t.into_data().to_vec::<f32>() {
        Ok(v) if v.len() == n => out.extend_from_slice(&v),
        _ => out.extend(std::iter::repeat_n(0.0, n)),
    }
}

/// Loss and flat gradients of one network on one batch `x [B, T, in]`.
///
/// Each layer's input projection for all time steps is ONE `[T·B, in] × [in, 4H]` matmul on
/// the inner backend; each step's slice enters the graph as a leaf, so the recurrence
/// (one fused `[B, H] × [H, 4H]` matmul a step) is all autodiff sees. The leaves' gradients,
/// stacked, give `∂W_ih` and the gradient into the layer below in one matmul each; the layer
/// below is then differentiated with the surrogate `Σ h·∂h`. (Slicing a tracked `[B, T, 4H]`
/// tensor instead costs a full-size zero tensor per step in burn's backward.)
pub fn fused_grads<B: AutodiffBackend>(
    shape: NetShape,
    flat: &[f32],
    x: Tensor<B::InnerBackend, 3>,
    loss_fn: impl FnOnce(Tensor<B, 3>) -> Tensor<B, 1>,
) -> (Tensor<B, 1>, Vec<f32>) {
    let device = x.device();
    let net = FusedLstm::<B::InnerBackend>::from_flat(shape, flat, &device);
    let [batch, steps, d0] = x.dims();
    let hd = shape.hidden;
    let mut input = x.swap_dims(0, 1).reshape([steps * batch, d0]);
    let mut runs: Vec<LayerRun<B>> = Vec::with_capacity(shape.layers);
    for layer in &net.layers {
        let xp_all = input.clone().matmul(layer.w_ih.clone()).reshape([steps, batch, 4 * hd]);
        let w_hh = Tensor::<B, 2>::from_inner(layer.w_hh.clone()).require_grad();
        let b = Tensor::<B, 2>::from_inner(layer.b.clone()).require_grad();
        let mut h = Tensor::<B, 2>::zeros([batch, hd], &device);
        let mut c = Tensor::<B, 2>::zeros([batch, hd], &device);
        let mut xp = Vec::with_capacity(steps);
        let mut outs = Vec::with_capacity(steps);
        for t in 0..steps {
            let xp_t =
                Tensor::<B, 2>::from_inner(xp_all.clone().narrow(0, t, 1).reshape([batch, 4 * hd])).require_grad();
            let gates = xp_t.clone() + h.matmul(w_hh.clone()) + b.clone();
            (h, c) = lstm_cell(gates, c, hd);
            xp.push(xp_t);
            outs.push(h.clone());
        }
        let out: Tensor<B, 3> = Tensor::stack(outs, 0);
        let next = out.clone().inner().reshape([steps * batch, hd]);
        runs.push(LayerRun {
            input: std::mem::replace(&mut input, next),
            w_ih: layer.w_ih.clone(),
            xp,
            w_hh,
            b,
            out,
        });
    }
    let w_out = Tensor::<B, 2>::from_inner(net.w_out.clone()).require_grad();
    let b_out = Tensor::<B, 2>::from_inner(net.b_out.clone()).require_grad();
    let top = runs[runs.len() - 1].out.clone();
    let y = (relu(top).reshape([steps * batch, hd]).matmul(w_out.clone()) + b_out.clone())
        .reshape([steps, batch, shape.outputs])
        .swap_dims(0, 1);
    let loss = loss_fn(y);
    let mut grads = Some(loss.backward());
    let head = grads
        .as_ref()
        .map(|g| (grad_or_zeros(&w_out, g), grad_or_zeros(&b_out, g)));

    let mut per_layer: Vec<[Tensor<B::InnerBackend, 2>; 3]> = Vec::with_capacity(runs.len());
    let mut upstream: Option<Tensor<B::InnerBackend, 3>> = None;
    for run in runs.iter().rev() {
        let g = match (grads.take(), upstream.take()) {
            (Some(g), _) => g,
            (None, Some(dh)) => (run.out.clone() * Tensor::<B, 3>::from_inner(dh)).sum().backward(),
            (None, None) => unreachable!("every layer below the top gets an upstream gradient"),
        };
        let dg: Tensor<B::InnerBackend, 3> = Tensor::stack(run.xp.iter().map(|t| grad_or_zeros(t, &g)).collect(), 0);
        let dg = dg.reshape([steps * batch, 4 * hd]);
        let dw_ih = run.input.clone().transpose().matmul(dg.clone());
        let d_in = run.input.dims()[1];
        upstream = Some(dg.matmul(run.w_ih.clone().transpose()).reshape([steps, batch, d_in]));
        per_layer.push([dw_ih, grad_or_zeros(&run.w_hh, &g), grad_or_zeros(&run.b, &g)]);
    }
    let mut out = Vec::with_capacity(flat.len());
    for [a, b, c] in per_layer.into_iter().rev() {
        push_flat(a, &mut out);
        push_flat(b, &mut out);
        push_flat(c, &mut out);
    }
    if let Some((w, b)) = head {
        push_flat(w, &mut out);
        push_flat(b, &mut out);
    }
    (loss, out)
}

/// Seeded initial parameters of one network: uniform ±1/√H (PyTorch's rule), forget-gate
/// bias 1.
pub fn init_params(shape: &NetShape, rng: &mut impl rand_core::Rng) -> Vec<f32> {
    let k = 1.0 / (shape.hidden as f64).sqrt();
    let g = 4 * shape.hidden;
    let mut v = Vec::with_capacity(shape.param_count());
    let mut uniform = |n: usize, v: &mut Vec<f32>| {
        for _ in 0..n {
            v.push(rng.uniform(-k, k) as f32);
        }
    };
    for l in 0..shape.layers {
        let d = if l == 0 { shape.input } else { shape.hidden };
        uniform(d * g + shape.hidden * g, &mut v);
        let b0 = v.len();
        uniform(g, &mut v);
        for x in &mut v[b0 + shape.hidden..b0 + 2 * shape.hidden] {
            *x = 1.0;
        }
    }
    uniform(shape.hidden * shape.outputs + shape.outputs, &mut v);
    v
}
