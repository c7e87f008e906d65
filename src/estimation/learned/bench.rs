//! One training step (forward + backward + optimizer) of a 3 × 140 LSTM, batch 64 × 100
//! frames, input 96: burn's stock `nn::Lstm` against [`super::net::FusedLstm`], its
//! recurrence through burn's autodiff and differentiated by hand ([`super::bptt`]).

use std::time::Instant;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig, Lstm, LstmConfig};
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::tensor::backend::Backend;
use burn::tensor::{Distribution, Tensor};
use serde::Serialize;

use super::NetShape;
use super::net::init_params;
use super::train::{Ad, Adam, grad_step, grad_step_autodiff};

/// A training step's loss and gradients (`grad_step` or its autodiff reference).
type GradStep =
    fn(NetShape, &[f32], Tensor<super::train::Inner, 3>, Tensor<super::train::Inner, 3>, bool) -> (f64, Vec<f32>);

/// Shapes of the benchmark.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BenchShape {
    /// Sequences per batch.
    pub batch: usize,
    /// Frames per sequence.
    pub frames: usize,
    /// Input width.
    pub input: usize,
    /// Hidden width.
    pub hidden: usize,
    /// Layers.
    pub layers: usize,
}

impl Default for BenchShape {
    fn default() -> Self {
        BenchShape {
            batch: 64,
            frames: 100,
            input: 96,
            hidden: 140,
            layers: 3,
        }
    }
}

/// Median step times.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    /// The shapes.
    pub shape: BenchShape,
    /// Steps timed per implementation (after one warm-up step).
    pub steps: usize,
    /// burn `nn::Lstm` stacked, burn Adam: median seconds a step.
    pub stock_s: f64,
    /// Fused LSTM with the recurrence through burn's autodiff, own Adam: median seconds a step.
    pub fused_autodiff_s: f64,
    /// Fused LSTM with the hand-written backward (what `morph train` runs), own Adam:
    /// median seconds a step.
    pub fused_s: f64,
    /// `stock_s / fused_s`.
    pub speedup: f64,
    /// Every stock step, s.
    pub stock_samples_s: Vec<f64>,
    /// Every fused-autodiff step, s.
    pub fused_autodiff_samples_s: Vec<f64>,
    /// Every fused step, s.
    pub fused_samples_s: Vec<f64>,
    /// Streaming inference, paper-sized holistic model: one frame (observe + estimate +
    /// belief fuse), median µs.
    pub infer_holistic_us: f64,
    /// The same for the pipeline (classifier 3 × 140 and five 3 × 64 regressors), µs.
    pub infer_pipeline_us: f64,
}

/// Median µs of one frame through a paper-sized `kind` estimator plus a belief update.
pub fn infer_frame_us(kind: super::ModelKind, frames: usize) -> f64 {
    use crate::estimation::{ArmFrame, Estimator};
    let arch = super::Arch::paper(kind);
    let w = super::train::init_weights(&arch, 1);
    let mut est = super::LearnedEstimator::new(arch.clone(), super::Calibration::neutral(&arch), &w);
    let mut belief = crate::belief::Belief::uniform(0, arch.min_links, arch.max_links);
    let mut rng = crate::rng::stream(3, 0);
    let skeleton: Vec<crate::estimation::P> = (0..14)
        .map(|_| {
            use crate::rng::Draw;
            [
                rng.uniform(-0.5, 0.5) as f32,
                rng.uniform(-0.5, 0.5) as f32,
                rng.uniform(1.0, 2.0) as f32,
            ]
        })
        .collect();
    let mut times = Vec::with_capacity(frames);
    for i in 0..frames {
        let t = Instant::now();
        est.observe(&ArmFrame {
            index: i,
            time_s: i as f64 / 30.0,
            points: &[],
            skeleton: &skeleton,
            support: None,
        });
        let e = est.estimate();
        belief.fuse(i as f64 / 30.0, &[(est.name(), 1.0, &e)]);
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    median(&mut times)
}

/// burn's stock LSTM stacked, with a linear head (for the comparison only).
#[derive(Module, Debug)]
pub struct StockNet<B: Backend> {
    /// LSTM layers.
    pub layers: Vec<Lstm<B>>,
    /// Head.
    pub head: Linear<B>,
}

impl<B: Backend> StockNet<B> {
    /// A `layers × hidden` stack over `input`, head of `outputs`.
    pub fn new(input: usize, hidden: usize, layers: usize, outputs: usize, device: &B::Device) -> Self {
        StockNet {
            layers: (0..layers)
                .map(|l| LstmConfig::new(if l == 0 { input } else { hidden }, hidden, true).init(device))
                .collect(),
            head: LinearConfig::new(hidden, outputs).init(device),
        }
    }

    /// Outputs at every step.
    pub fn forward(&self, x: Tensor<B, 3>) -> Tensor<B, 3> {
        let mut seq = x;
        for l in &self.layers {
            seq = l.forward(seq, None).0;
        }
        self.head.forward(burn::tensor::activation::relu(seq))
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Times `steps` training steps of each implementation (after a warm-up step each).
pub fn run(shape: BenchShape, steps: usize, progress: &dyn Fn(&str, usize)) -> TrainBench {
    let device = Default::default();
    let outputs = 7;
    let x = Tensor::<Ad, 3>::random(
        [shape.batch, shape.frames, shape.input],
        Distribution::Uniform(-1.0, 1.0),
        &device,
    );
    let y = Tensor::<Ad, 3>::random(
        [shape.batch, shape.frames, outputs],
        Distribution::Uniform(0.0, 1.0),
        &device,
    );

    let mut model = StockNet::<Ad>::new(shape.input, shape.hidden, shape.layers, outputs, &device);
    let mut optim = AdamConfig::new().init();
    let mut stock = Vec::new();
    for i in 0..=steps {
        progress("stock", i);
        let t = Instant::now();
        let out = model.forward(x.clone());
        let loss = (out - y.clone()).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-3, model, grads);
        if i > 0 {
            stock.push(t.elapsed().as_secs_f64());
        }
    }

    let net = NetShape {
        input: shape.input,
        hidden: shape.hidden,
        layers: shape.layers,
        outputs,
    };
    let time = |name: &str, step: GradStep| -> Vec<f64> {
        let mut w = init_params(&net, &mut crate::rng::stream(1, 0));
        let mut adam = Adam::new(1e-3, w.len());
        let mut times = Vec::new();
        for i in 0..=steps {
            progress(name, i);
            let t = Instant::now();
            let (_, g) = step(net, &w, x.clone().inner(), y.clone().inner(), false);
            let n = w.len();
            adam.update(i as u64 + 1, &mut w, &g, 0..n);
            if i > 0 {
                times.push(t.elapsed().as_secs_f64());
            }
        }
        times
    };
    let fused_autodiff = time("fused-autodiff", grad_step_autodiff);
    let fused = time("fused", grad_step);
    let stock_s = median(&mut stock.clone());
    let fused_s = median(&mut fused.clone());
    TrainBench {
        shape,
        steps,
        stock_s,
        fused_autodiff_s: median(&mut fused_autodiff.clone()),
        fused_s,
        speedup: stock_s / fused_s,
        stock_samples_s: stock,
        fused_autodiff_samples_s: fused_autodiff,
        fused_samples_s: fused,
        infer_holistic_us: infer_frame_us(super::ModelKind::Holistic, 300),
        infer_pipeline_us: infer_frame_us(super::ModelKind::Pipeline, 300),
    }
}
