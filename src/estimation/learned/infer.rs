//! Streaming inference: the trained networks stepped one frame at a time in plain f32
//! arithmetic on the extracted weights (no burn, no autodiff), and the [`Estimator`] on top.

use std::path::Path;

use super::activation::{sigmoid, tanh};
use super::features::{INPUT_WIDTH, frame_features};
use super::format::ModelFile;
use super::{Arch, Calibration, ModelKind, NetShape};
use crate::error::Result;
use crate::estimation::{ArmFrame, Estimate, Estimator, Hypothesis, LinkEstimate};

/// One fused LSTM layer's weights, row-major as in [`super::net`].
#[derive(Debug, Clone)]
struct Layer {
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    b: Vec<f32>,
    input: usize,
}

/// One network ready to be stepped frame by frame.
#[derive(Debug, Clone)]
pub struct StreamNet {
    shape: NetShape,
    layers: Vec<Layer>,
    w_out: Vec<f32>,
    b_out: Vec<f32>,
}

/// The recurrent state of one [`StreamNet`].
#[derive(Debug, Clone)]
pub struct StreamState {
    h: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    gates: Vec<f32>,
}

/// `acc += x · w` for row-major `w [x.len() × acc.len()]`, skipping zero inputs (padding).
#[inline(always)]
fn axpy_rows(acc: &mut [f32], x: &[f32], w: &[f32]) {
    let n = acc.len();
    for (k, &xv) in x.iter().enumerate() {
        if xv != 0.0 {
            let row = &w[k * n..(k + 1) * n];
            for (a, r) in acc.iter_mut().zip(row) {
                *a += xv * r;
            }
        }
    }
}

impl StreamNet {
    /// Splits `flat` (exactly `shape.param_count()` values) into layers.
    pub fn from_flat(shape: NetShape, flat: &[f32]) -> Self {
        let g = 4 * shape.hidden;
        let mut at = 0;
        let mut take = |n: usize| {
            let v = flat[at..at + n].to_vec();
            at += n;
            v
        };
        let layers = (0..shape.layers)
            .map(|l| {
                let input = if l == 0 { shape.input } else { shape.hidden };
                Layer {
                    w_ih: take(input * g),
                    w_hh: take(shape.hidden * g),
                    b: take(g),
                    input,
                }
            })
            .collect();
        let w_out = take(shape.hidden * shape.outputs);
        let b_out = take(shape.outputs);
        StreamNet {
            shape,
            layers,
            w_out,
            b_out,
        }
    }

    /// A zero state.
    pub fn state(&self) -> StreamState {
        StreamState {
            h: vec![vec![0.0; self.shape.hidden]; self.shape.layers],
            c: vec![vec![0.0; self.shape.hidden]; self.shape.layers],
            gates: vec![0.0; 4 * self.shape.hidden],
        }
    }

    /// The head's output at a zero state.
    pub fn initial_output(&self) -> Vec<f32> {
        self.b_out.clone()
    }

    /// Folds one frame's features `x` into `state` and writes the head's output to `out`.
    pub fn step(&self, state: &mut StreamState, x: &[f32], out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU was just found to support AVX2, all that `step_avx2` enables.
            unsafe { self.step_avx2(state, x, out) };
            return;
        }
        self.step_portable(state, x, out);
    }

    /// [`Self::step`] compiled for AVX2: eight lanes where the portable build has four.
    /// Rust never fuses a multiply and an add, and every vector operation rounds as its
    /// scalar twin does, so both builds give the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2(&self, state: &mut StreamState, x: &[f32], out: &mut [f32]) {
        self.step_portable(state, x, out);
    }

    /// The step itself, inlined into each build of [`Self::step`].
    #[inline(always)]
    fn step_portable(&self, state: &mut StreamState, x: &[f32], out: &mut [f32]) {
        let hd = self.shape.hidden;
        for (l, layer) in self.layers.iter().enumerate() {
            let (below, rest) = state.h.split_at_mut(l);
            let input: &[f32] = if l == 0 { &x[..layer.input] } else { &below[l - 1] };
            let g = &mut state.gates;
            g.copy_from_slice(&layer.b);
            axpy_rows(g, input, &layer.w_ih);
            let h = &mut rest[0];
            axpy_rows(g, h, &layer.w_hh);
            // Gates i, f, g, o, each a contiguous run: one branch-free loop over the units.
            let (gi, gfo) = g.split_at(hd);
            let (gf, ggo) = gfo.split_at(hd);
            let (gg, go) = ggo.split_at(hd);
            let units = gi.iter().zip(gf).zip(gg).zip(go);
            for ((((&i, &f), &g), &o), (c, h)) in units.zip(state.c[l].iter_mut().zip(h.iter_mut())) {
                *c = sigmoid(f) * *c + sigmoid(i) * tanh(g);
                *h = sigmoid(o) * tanh(*c);
            }
        }
        out.copy_from_slice(&self.b_out);
        let top = &state.h[self.shape.layers - 1];
        let o = self.shape.outputs;
        for (k, &hv) in top.iter().enumerate() {
            let r = hv.max(0.0);
            if r != 0.0 {
                for (a, w) in out.iter_mut().zip(&self.w_out[k * o..(k + 1) * o]) {
                    *a += r * w;
                }
            }
        }
    }
}

/// A learned model as a streaming [`Estimator`] ("holistic" or "pipeline").
#[derive(Debug, Clone)]
pub struct LearnedEstimator {
    arch: Arch,
    calibration: Calibration,
    nets: Vec<StreamNet>,
    states: Vec<StreamState>,
    outputs: Vec<Vec<f32>>,
    features: Vec<f32>,
    frames: u32,
}

impl LearnedEstimator {
    /// Loads a `.morphnn` model file.
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self::from_file(&ModelFile::read(path)?))
    }

    /// An estimator over a decoded model file.
    pub fn from_file(file: &ModelFile) -> Self {
        Self::new(file.header.arch.clone(), file.header.calibration.clone(), &file.weights)
    }

    /// An estimator over flat weights of `arch`.
    ///
    /// # Panics
    /// If `weights` is shorter than `arch.param_count()` ([`ModelFile::read`] checks this for files).
    pub fn new(arch: Arch, calibration: Calibration, weights: &[f32]) -> Self {
        let mut at = 0;
        let nets: Vec<StreamNet> = arch
            .nets()
            .into_iter()
            .map(|s| {
                let n = s.param_count();
                let net = StreamNet::from_flat(s, &weights[at..at + n]);
                at += n;
                net
            })
            .collect();
        let states = nets.iter().map(StreamNet::state).collect();
        let outputs = nets.iter().map(StreamNet::initial_output).collect();
        LearnedEstimator {
            features: vec![0.0; arch.input.max(INPUT_WIDTH)],
            arch,
            calibration,
            nets,
            states,
            outputs,
            frames: 0,
        }
    }

    /// The architecture.
    pub fn arch(&self) -> &Arch {
        &self.arch
    }

    /// Every network's head output after the last frame (holistic `[n, l..]`; pipeline
    /// classifier logits, then each regressor's lengths).
    pub fn outputs(&self) -> &[Vec<f32>] {
        &self.outputs
    }

    /// Steps every network on a ready-made feature vector (`arch.input` values).
    pub fn observe_features(&mut self, x: &[f32]) {
        for ((net, state), out) in self.nets.iter().zip(&mut self.states).zip(&mut self.outputs) {
            net.step(state, x, out);
        }
        self.frames = self.frames.saturating_add(1);
    }

    fn sigma(&self, ci: usize, link: usize) -> f64 {
        self.calibration
            .link_sigma_m
            .get(ci)
            .and_then(|l| l.get(link))
            .copied()
            .unwrap_or(0.1)
    }

    fn hypothesis(&self, ci: usize, lengths: &[f32]) -> Hypothesis {
        let c = self.arch.min_links as usize + ci;
        Hypothesis {
            link_count: c as u32,
            links: (0..c)
                .map(|j| LinkEstimate {
                    length_m: f64::from(lengths.get(j).copied().unwrap_or(0.0).max(0.0)),
                    sigma_m: self.sigma(ci, j),
                })
                .collect(),
            joints: Vec::new(),
        }
    }
}

impl Estimator for LearnedEstimator {
    fn name(&self) -> &str {
        self.arch.kind.name()
    }

    fn observe(&mut self, frame: &ArmFrame<'_>) {
        let mut x = std::mem::take(&mut self.features);
        frame_features(frame.skeleton, self.arch.features, &mut x[..self.arch.input]);
        self.observe_features(&x[..self.arch.input]);
        self.features = x;
    }

    fn estimate(&self) -> Estimate {
        let counts = self.arch.counts();
        let (log_likelihood, hypotheses) = match self.arch.kind {
            ModelKind::Holistic => {
                let y = &self.outputs[0];
                let s = self.calibration.count_sigma.max(1e-3);
                let ll = (0..counts)
                    .map(|ci| {
                        let z = (f64::from(y[0]) - (self.arch.min_links as usize + ci) as f64) / s;
                        -0.5 * z * z
                    })
                    .collect();
                let hyps = (0..counts).map(|ci| self.hypothesis(ci, &y[1..])).collect();
                (ll, hyps)
            }
            ModelKind::Pipeline => {
                let y = &self.outputs[0];
                let mx = y.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let lse = f64::from(mx) + y.iter().map(|v| f64::from(v - mx).exp()).sum::<f64>().ln();
                let ll = y.iter().map(|v| f64::from(*v) - lse).collect();
                let hyps = (0..counts)
                    .map(|ci| self.hypothesis(ci, &self.outputs[1 + ci]))
                    .collect();
                (ll, hyps)
            }
        };
        Estimate {
            min_links: self.arch.min_links,
            log_likelihood: if self.frames == 0 {
                vec![0.0; counts]
            } else {
                log_likelihood
            },
            hypotheses,
            frames: self.frames,
        }
    }

    fn reset(&mut self) {
        for ((net, state), out) in self.nets.iter().zip(&mut self.states).zip(&mut self.outputs) {
            *state = net.state();
            *out = net.initial_output();
        }
        self.frames = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Draw;

    /// The AVX2 build of a step and the portable one give the same bits: the LSTMs'
    /// outputs do not depend on whether the CPU has AVX2. (Where it has not, both calls run
    /// the portable build, and the test says so.)
    #[test]
    fn the_avx2_step_and_the_portable_step_agree_bit_for_bit() {
        // A hidden width that is not a multiple of eight exercises the loops' tails.
        let shape = NetShape {
            input: 13,
            hidden: 21,
            layers: 3,
            outputs: 4,
        };
        let mut rng = crate::rng::stream(7, 0);
        let w: Vec<f32> = (0..shape.param_count())
            .map(|_| rng.uniform(-0.6, 0.6) as f32)
            .collect();
        #[cfg(target_arch = "x86_64")]
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: the portable step is compared with itself");
        }
        let net = StreamNet::from_flat(shape, &w);
        let (mut fast, mut plain) = (net.state(), net.state());
        let (mut out_fast, mut out_plain) = (vec![0.0; 4], vec![0.0; 4]);
        for f in 0..40 {
            // Some zero inputs, as padding gives, take the skip.
            let x: Vec<f32> = (0..13)
                .map(|i| {
                    if (i + f) % 5 == 0 {
                        0.0
                    } else {
                        rng.uniform(-2.0, 2.0) as f32
                    }
                })
                .collect();
            net.step(&mut fast, &x, &mut out_fast);
            net.step_portable(&mut plain, &x, &mut out_plain);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&out_fast), bits(&out_plain), "frame {f}");
            for l in 0..3 {
                assert_eq!(bits(&fast.h[l]), bits(&plain.h[l]), "frame {f} layer {l} h");
                assert_eq!(bits(&fast.c[l]), bits(&plain.c[l]), "frame {f} layer {l} c");
            }
        }
        // The outputs moved: the comparison was not of two idle states.
        assert!(out_plain.iter().zip(net.initial_output()).any(|(a, b)| a != &b));
    }
}
