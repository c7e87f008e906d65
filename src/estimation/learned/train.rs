//! Training: a seeded, resumable loop over a corpus directory, with its own Adam.
//!
//! - Data: every sequence's skeleton features (see [`super::features`]); a validation split
//!   held out by sequence id (a hash of the id, independent of the training seed).
//! - Supervision at every time step (the target is constant over the sequence), so the
//!   streaming estimator is trained for every frame, not only the last; the paper does not
//!   say which steps it supervised.
//! - Losses: holistic L2 on `[n, l_0..l_5]` (missing links are 0, as the paper); pipeline
//!   classifier softmax cross-entropy over counts (the paper used L2 on a one-hot vector);
//!   regressors L2 on their count's lengths. Lengths in metres.
//! - Adam (β = 0.9, 0.999, ε = 1e-8) over the flat parameter vector, gradient norm clipped
//!   at 5 per network. Its moments are saved in every checkpoint, and batch order is a pure
//!   function of (seed, step), so a resumed run is bitwise the run that was not interrupted.
//! - Checkpoints `OUT.ckpt` every `checkpoint_every` steps and at the end, written atomically.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::backend::{Autodiff, NdArray};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Tensor, TensorData};
use serde::Serialize;

use super::bptt::bptt_grads;
use super::features::{INPUT_WIDTH, frame_features};
use super::format::{CheckpointState, ModelFile, ModelHeader, TrainingInfo, ValidationFigures, model_error};
use super::net::{FusedLstm, fused_grads, init_params};
use super::{Arch, Calibration, ModelKind, NetShape};
use crate::corpus::{self, Manifest};
use crate::error::{Error, Result};
use crate::rng::{Draw, stream};

/// The CPU backend training runs on.
pub type Inner = NdArray<f32>;
/// The autodiff backend training runs on.
pub type Ad = Autodiff<Inner>;

/// One training sequence in memory.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Sequence id in the corpus.
    pub id: u64,
    /// True link count.
    pub count: u32,
    /// True link lengths, metres, base first.
    pub lengths: Vec<f32>,
    /// Features, `frames × INPUT_WIDTH`.
    pub x: Vec<f32>,
}

/// A corpus loaded for training.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Frames per sequence (the shortest sequence's).
    pub frames: usize,
    /// Training sequences.
    pub train: Vec<Sample>,
    /// Validation sequences.
    pub val: Vec<Sample>,
    /// The corpus manifest.
    pub manifest: Manifest,
}

/// Whether sequence `id` is held out for validation (`percent` of ids, by a hash of the id).
pub fn is_validation(id: u64, percent: u32) -> bool {
    rand_core::Rng::next_u64(&mut stream(0x5A11_D00D, id)) % 100 < u64::from(percent)
}

/// Loads a corpus directory: features in `arch.features`, sequences outside the count range
/// skipped, at most `max_frames` frames per sequence.
pub fn load_dataset(dir: &Path, arch: &Arch, val_percent: u32, max_frames: Option<usize>) -> Result<Dataset> {
    let manifest = Manifest::read(dir)?;
    let paths = corpus::shard_paths(dir)?;
    if paths.is_empty() {
        return Err(Error::Corpus {
            path: dir.to_path_buf(),
            reason: "no shards".into(),
        });
    }
    let mut samples = Vec::new();
    let mut frames = usize::MAX;
    let mut skipped = 0usize;
    for p in &paths {
        let shard = corpus::read_shard(p)?;
        for s in shard.sequences {
            let count = s.link_count() as u32;
            if count < arch.min_links || count > arch.max_links || s.frames.is_empty() {
                skipped += 1;
                continue;
            }
            frames = frames.min(s.frames.len());
            let mut x = vec![0.0; s.frames.len() * INPUT_WIDTH];
            for (f, out) in s.frames.iter().zip(x.chunks_exact_mut(INPUT_WIDTH)) {
                frame_features(&f.skeleton, arch.features, out);
            }
            samples.push(Sample {
                id: s.id,
                count,
                lengths: s.chain.links.iter().map(|l| l.length_m as f32).collect(),
                x,
            });
        }
    }
    if skipped > 0 {
        tracing::warn!(
            skipped,
            "sequences outside the link-count range or without frames skipped"
        );
    }
    if samples.is_empty() {
        return Err(Error::Corpus {
            path: dir.to_path_buf(),
            reason: "no usable sequences".into(),
        });
    }
    let frames = max_frames.map_or(frames, |m| m.clamp(1, frames));
    for s in &mut samples {
        s.x.truncate(frames * INPUT_WIDTH);
    }
    let (val, train): (Vec<_>, Vec<_>) = samples.into_iter().partition(|s| is_validation(s.id, val_percent));
    if train.is_empty() {
        return Err(Error::Training("every sequence fell into the validation split".into()));
    }
    Ok(Dataset {
        frames,
        train,
        val,
        manifest,
    })
}

/// What to train.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Architecture (kind, sizes, features).
    pub arch: Arch,
    /// Corpus directory.
    pub corpus: PathBuf,
    /// Model file to write; the checkpoint is `OUT.ckpt`.
    pub out: PathBuf,
    /// Epochs over the training split (of the first network); ignored when `steps` is set.
    pub epochs: u64,
    /// Steps (one batch per network each).
    pub steps: Option<u64>,
    /// Sequences per batch.
    pub batch: usize,
    /// Seed of the initial weights and the batch order.
    pub seed: u64,
    /// Adam learning rate.
    pub lr: f64,
    /// Continue from `OUT.ckpt`.
    pub resume: bool,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// Percent of sequence ids held out.
    pub val_percent: u32,
    /// Use at most this many frames per sequence.
    pub max_frames: Option<usize>,
    /// The command line, recorded in the file.
    pub command: String,
}

impl TrainOptions {
    /// The paper's architecture, batch 64, lr 1e-3, 10% validation, a checkpoint every 50 steps.
    pub fn new(kind: ModelKind, corpus: PathBuf, out: PathBuf) -> Self {
        TrainOptions {
            arch: Arch::paper(kind),
            corpus,
            out,
            epochs: 1,
            steps: None,
            batch: 64,
            seed: 1,
            lr: 1e-3,
            resume: false,
            checkpoint_every: 50,
            val_percent: 10,
            max_frames: None,
            command: String::new(),
        }
    }
}

/// Progress of a training run.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Steps done.
    pub step: u64,
    /// Steps planned.
    pub total: u64,
    /// Loss of the last step (sum over networks).
    pub loss: f64,
}

/// What a training run did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// Model file written.
    pub out: PathBuf,
    /// Checkpoint file.
    pub checkpoint: PathBuf,
    /// "holistic" or "pipeline".
    pub model: &'static str,
    /// Steps done in total.
    pub steps: u64,
    /// Step the run resumed from, if it did.
    pub resumed_from: Option<u64>,
    /// Epochs of the first network's training split covered.
    pub epochs: f64,
    /// Mean training loss over the last (up to) 50 steps of this run.
    pub train_loss: Option<f64>,
    /// Validation figures.
    pub validation: ValidationFigures,
    /// Training sequences.
    pub train_sequences: usize,
    /// Validation sequences.
    pub val_sequences: usize,
    /// Frames per sequence used.
    pub frames: usize,
    /// Parameters.
    pub params: usize,
    /// Model file size, bytes.
    pub file_bytes: u64,
    /// Median wall time of one step, s.
    pub step_s_median: Option<f64>,
    /// Wall time of this run, s.
    pub wall_s: f64,
}

/// Path of the checkpoint of model file `out`.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_os_string();
    s.push(".ckpt");
    PathBuf::from(s)
}

/// Training targets of one network, per sequence.
#[derive(Debug, Clone, Copy)]
enum Task {
    /// `[n, l_0..l_{max-1}]`, L2.
    Holistic,
    /// Count class, cross-entropy.
    Classifier,
    /// Lengths of count `c`, L2.
    Regressor(u32),
}

fn tasks(arch: &Arch) -> Vec<Task> {
    match arch.kind {
        ModelKind::Holistic => vec![Task::Holistic],
        ModelKind::Pipeline => std::iter::once(Task::Classifier)
            .chain((arch.min_links..=arch.max_links).map(Task::Regressor))
            .collect(),
    }
}

/// Target row (per sequence) of `task` for `s`.
fn target(task: Task, arch: &Arch, s: &Sample) -> Vec<f32> {
    match task {
        Task::Holistic => {
            let mut t = vec![0.0; 1 + arch.max_links as usize];
            t[0] = s.count as f32;
            for (i, l) in s.lengths.iter().enumerate().take(arch.max_links as usize) {
                t[1 + i] = *l;
            }
            t
        }
        Task::Classifier => {
            let mut t = vec![0.0; arch.counts()];
            t[(s.count - arch.min_links) as usize] = 1.0;
            t
        }
        Task::Regressor(c) => s.lengths.iter().copied().take(c as usize).collect(),
    }
}

/// Batch tensors: inputs `[B, T, W]` and targets repeated over time `[B, T, O]`.
fn batch_tensors<B: burn::tensor::backend::Backend>(
    task: Task,
    arch: &Arch,
    samples: &[&Sample],
    frames: usize,
    outputs: usize,
    device: &B::Device,
) -> (Tensor<B, 3>, Tensor<B, 3>) {
    let b = samples.len();
    let mut x = Vec::with_capacity(b * frames * INPUT_WIDTH);
    let mut y = Vec::with_capacity(b * frames * outputs);
    for s in samples {
        x.extend_from_slice(&s.x[..frames * INPUT_WIDTH]);
        let t = target(task, arch, s);
        for _ in 0..frames {
            y.extend_from_slice(&t);
        }
    }
    (
        Tensor::from_data(TensorData::new(x, [b, frames, INPUT_WIDTH]), device),
        Tensor::from_data(TensorData::new(y, [b, frames, outputs]), device),
    )
}

fn loss_of<B: burn::tensor::backend::Backend>(task: Task, out: Tensor<B, 3>, y: Tensor<B, 3>) -> Tensor<B, 1> {
    match task {
        Task::Classifier => {
            let [b, t, _] = out.dims();
            (log_softmax(out, 2) * y).sum().neg() / ((b * t) as f32)
        }
        Task::Holistic | Task::Regressor(_) => (out - y).powi_scalar(2).mean(),
    }
}

fn scalar<B: burn::tensor::backend::Backend>(t: Tensor<B, 1>) -> f64 {
    t.into_data()
        .to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .map_or(f64::NAN, f64::from)
}

/// One forward + backward of one network on one batch (`x [B, T, in]`, targets `y [B, T, O]`
/// repeated over time): loss and flat gradients. The recurrence is differentiated by hand
/// ([`bptt_grads`]), the head and loss by autodiff.
pub fn grad_step(
    shape: NetShape,
    params: &[f32],
    x: Tensor<Inner, 3>,
    y: Tensor<Inner, 3>,
    classify: bool,
) -> (f64, Vec<f32>) {
    let task = if classify { Task::Classifier } else { Task::Holistic };
    let (loss, g) = bptt_grads::<Ad>(shape, params, x, |out| loss_of(task, out, Tensor::from_inner(y)));
    (scalar(loss), g)
}

/// [`grad_step`] with the recurrence through burn's autodiff graph ([`fused_grads`]): the
/// reference the hand-written backward is tested and benchmarked against.
pub fn grad_step_autodiff(
    shape: NetShape,
    params: &[f32],
    x: Tensor<Inner, 3>,
    y: Tensor<Inner, 3>,
    classify: bool,
) -> (f64, Vec<f32>) {
    let task = if classify { Task::Classifier } else { Task::Holistic };
    let (loss, g) = fused_grads::<Ad>(shape, params, x, |out| loss_of(task, out, Tensor::from_inner(y)));
    (scalar(loss), g)
}

/// Adam over a flat vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// Zero moments for `n` parameters.
    pub fn new(lr: f64, n: usize) -> Self {
        Adam {
            lr,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }

    /// Update number `t` (from 1) of `w[range]` with gradient `g`.
    pub fn update(&mut self, t: u64, w: &mut [f32], g: &[f32], range: std::ops::Range<usize>) {
        let c1 = 1.0 - Self::B1.powf(t as f64);
        let c2 = 1.0 - Self::B2.powf(t as f64);
        let step = (self.lr / c1) as f32;
        let (b1, b2, eps) = (Self::B1 as f32, Self::B2 as f32, Self::EPS as f32);
        let inv_c2 = (1.0 / c2) as f32;
        let m = &mut self.m[range.clone()];
        let v = &mut self.v[range.clone()];
        let w = &mut w[range];
        for i in 0..g.len() {
            m[i] = b1 * m[i] + (1.0 - b1) * g[i];
            v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
            w[i] -= step * m[i] / ((v[i] * inv_c2).sqrt() + eps);
        }
    }
}

/// Clips `g` to global L2 norm `max`.
fn clip(g: &mut [f32], max: f64) {
    let norm = g.iter().map(|x| f64::from(*x) * f64::from(*x)).sum::<f64>().sqrt();
    if norm > max {
        let s = (max / norm) as f32;
        g.iter_mut().for_each(|x| *x *= s);
    }
}

/// The batch of network `k` at `step`: a seeded permutation of `pool` per epoch, sliced.
fn batch_indices(pool: &[usize], batch: usize, seed: u64, k: usize, step: u64) -> Vec<usize> {
    let b = batch.min(pool.len()).max(1);
    let per_epoch = pool.len().div_ceil(b) as u64;
    let epoch = step / per_epoch;
    let j = (step % per_epoch) as usize;
    let mut rng = stream(seed, (k as u64) << 40 | epoch);
    let mut perm = pool.to_vec();
    for i in (1..perm.len()).rev() {
        perm.swap(i, rng.int_in(0, i));
    }
    (0..b).map(|i| perm[(j * b + i) % perm.len()]).collect()
}

fn net_ranges(arch: &Arch) -> Vec<(NetShape, std::ops::Range<usize>)> {
    let mut at = 0;
    arch.nets()
        .into_iter()
        .map(|s| {
            let r = at..at + s.param_count();
            at = r.end;
            (s, r)
        })
        .collect()
}

/// Seeded initial weights of every network of `arch`.
pub fn init_weights(arch: &Arch, seed: u64) -> Vec<f32> {
    let mut w = Vec::with_capacity(arch.param_count());
    for (k, shape) in arch.nets().iter().enumerate() {
        let mut rng = stream(seed ^ 0x1417_0000, k as u64);
        w.extend(init_params(shape, &mut rng));
    }
    w
}

fn training_info(opts: &TrainOptions, data: &Dataset, steps: u64) -> TrainingInfo {
    TrainingInfo {
        command: opts.command.clone(),
        seed: opts.seed,
        corpus: opts.corpus.display().to_string(),
        corpus_seed: data.manifest.seed,
        corpus_sequences: data.manifest.sequences,
        train_sequences: data.train.len(),
        val_sequences: data.val.len(),
        steps,
        batch: opts.batch,
        lr: opts.lr,
    }
}

/// Checks a checkpoint belongs to this run; the message names the first difference.
fn check_resumable(ck: &ModelHeader, arch: &Arch, info: &TrainingInfo) -> std::result::Result<(), String> {
    let t = &ck.training;
    if ck.arch != *arch {
        return Err(format!("checkpoint architecture {:?} differs from {:?}", ck.arch, arch));
    }
    let fields: [(&str, String, String); 6] = [
        ("seed", t.seed.to_string(), info.seed.to_string()),
        ("batch", t.batch.to_string(), info.batch.to_string()),
        ("lr", t.lr.to_string(), info.lr.to_string()),
        ("corpus seed", t.corpus_seed.to_string(), info.corpus_seed.to_string()),
        (
            "corpus sequences",
            t.corpus_sequences.to_string(),
            info.corpus_sequences.to_string(),
        ),
        (
            "training sequences",
            t.train_sequences.to_string(),
            info.train_sequences.to_string(),
        ),
    ];
    for (what, have, want) in fields {
        if have != want {
            return Err(format!("checkpoint {what} is {have}, this run's is {want}"));
        }
    }
    Ok(())
}

/// Trains a model and writes it; `progress` is called after every step.
pub fn train(opts: &TrainOptions, progress: &dyn Fn(Progress)) -> Result<TrainReport> {
    let t0 = Instant::now();
    let arch = &opts.arch;
    arch.validate().map_err(Error::Training)?;
    if opts.batch == 0 || !(opts.lr.is_finite() && opts.lr > 0.0) || opts.checkpoint_every == 0 {
        return Err(Error::Training(format!(
            "batch {} / lr {} / checkpoint interval {} must be positive",
            opts.batch, opts.lr, opts.checkpoint_every
        )));
    }
    let data = load_dataset(&opts.corpus, arch, opts.val_percent, opts.max_frames)?;
    let tasks = tasks(arch);
    let ranges = net_ranges(arch);
    let pools: Vec<Vec<usize>> = tasks
        .iter()
        .map(|t| {
            (0..data.train.len())
                .filter(|&i| match t {
                    Task::Regressor(c) => data.train[i].count == *c,
                    _ => true,
                })
                .collect()
        })
        .collect();
    let per_epoch = data.train.len().div_ceil(opts.batch.min(data.train.len())) as u64;
    let total = opts.steps.unwrap_or(opts.epochs.max(1) * per_epoch);
    let info = training_info(opts, &data, total);
    let ckpt_path = checkpoint_path(&opts.out);

    let (mut weights, mut adam, start) = if opts.resume {
        let ck = ModelFile::read(&ckpt_path)?;
        check_resumable(&ck.header, arch, &info).map_err(|r| model_error(&ckpt_path, r))?;
        let (Some(state), Some((m, v))) = (ck.header.checkpoint, ck.adam) else {
            return Err(model_error(&ckpt_path, "not a checkpoint (no training state)".into()));
        };
        tracing::info!(step = state.step, "resuming");
        (ck.weights, Adam { lr: opts.lr, m, v }, state.step)
    } else {
        let w = init_weights(arch, opts.seed);
        let n = w.len();
        (w, Adam::new(opts.lr, n), 0)
    };

    let device = Default::default();
    let write_ckpt = |weights: &[f32], adam: &Adam, step: u64| -> Result<()> {
        ModelFile {
            header: ModelHeader {
                arch: arch.clone(),
                param_count: weights.len(),
                calibration: Calibration::neutral(arch),
                training: info.clone(),
                validation: None,
                checkpoint: Some(CheckpointState { step }),
            },
            weights: weights.to_vec(),
            adam: Some((adam.m.clone(), adam.v.clone())),
        }
        .write(&ckpt_path)
    };

    let mut losses = Vec::new();
    let mut step_times = Vec::new();
    for step in start..total {
        let ts = Instant::now();
        let mut loss_sum = 0.0;
        for (k, (task, (shape, range))) in tasks.iter().zip(&ranges).enumerate() {
            if pools[k].is_empty() {
                continue;
            }
            let idx = batch_indices(&pools[k], opts.batch, opts.seed, k, step);
            let samples: Vec<&Sample> = idx.iter().map(|&i| &data.train[i]).collect();
            let (x, y) = batch_tensors::<Inner>(*task, arch, &samples, data.frames, shape.outputs, &device);
            let (loss, mut g) = grad_step(*shape, &weights[range.clone()], x, y, matches!(task, Task::Classifier));
            if !loss.is_finite() {
                return Err(Error::Training(format!(
                    "loss became {loss} at step {step} (network {k})"
                )));
            }
            clip(&mut g, 5.0);
            adam.update(step + 1, &mut weights, &g, range.clone());
            loss_sum += loss;
        }
        step_times.push(ts.elapsed().as_secs_f64());
        losses.push(loss_sum);
        progress(Progress {
            step: step + 1,
            total,
            loss: loss_sum,
        });
        if (step + 1) % opts.checkpoint_every == 0 || step + 1 == total {
            write_ckpt(&weights, &adam, step + 1)?;
        }
    }
    if start >= total && !ckpt_path.exists() {
        write_ckpt(&weights, &adam, total)?;
    }

    let (validation, calibration) = validate(arch, &weights, &data)?;
    let header = ModelHeader {
        arch: arch.clone(),
        param_count: weights.len(),
        calibration,
        training: info,
        validation: Some(validation.clone()),
        checkpoint: None,
    };
    let file = ModelFile {
        header,
        weights,
        adam: None,
    };
    let bytes = file.encode();
    crate::store::write_atomic(&opts.out, &bytes)?;
    let tail = &losses[losses.len().saturating_sub(50)..];
    step_times.sort_by(f64::total_cmp);
    Ok(TrainReport {
        out: opts.out.clone(),
        checkpoint: ckpt_path,
        model: arch.kind.name(),
        steps: total.max(start),
        resumed_from: opts.resume.then_some(start),
        epochs: total.max(start) as f64 / per_epoch as f64,
        train_loss: (!tail.is_empty()).then(|| tail.iter().sum::<f64>() / tail.len() as f64),
        validation,
        train_sequences: data.train.len(),
        val_sequences: data.val.len(),
        frames: data.frames,
        params: file.weights.len(),
        file_bytes: bytes.len() as u64,
        step_s_median: step_times.get(step_times.len() / 2).copied(),
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// Outputs of network `shape` (weights `w`) for `samples`: `[sequence][frame][output]`, flat
/// per sequence, batched on the CPU backend without autodiff.
pub fn batched_outputs(shape: NetShape, w: &[f32], samples: &[&Sample], frames: usize) -> Vec<Vec<f32>> {
    let device = Default::default();
    let net = FusedLstm::<Inner>::from_flat(shape, w, &device);
    let mut out = Vec::with_capacity(samples.len());
    for chunk in samples.chunks(128) {
        let b = chunk.len();
        let mut x = Vec::with_capacity(b * frames * INPUT_WIDTH);
        for s in chunk {
            x.extend_from_slice(&s.x[..frames * INPUT_WIDTH]);
        }
        let x = Tensor::<Inner, 3>::from_data(TensorData::new(x, [b, frames, INPUT_WIDTH]), &device);
        let y = net.forward(x).into_data().to_vec::<f32>().unwrap_or_default();
        let per = frames * shape.outputs;
        for i in 0..b {
            out.push(
                y.get(i * per..(i + 1) * per)
                    .map(<[f32]>::to_vec)
                    .unwrap_or_else(|| vec![0.0; per]),
            );
        }
    }
    out
}

/// Validation figures and calibration of `weights` on the held-out split.
pub fn validate(arch: &Arch, weights: &[f32], data: &Dataset) -> Result<(ValidationFigures, Calibration)> {
    let val: Vec<&Sample> = data.val.iter().collect();
    let t = data.frames;
    let ranges = net_ranges(arch);
    let tasks = tasks(arch);
    let counts = arch.counts();
    let outs: Vec<Vec<Vec<f32>>> = ranges
        .iter()
        .map(|(shape, r)| batched_outputs(*shape, &weights[r.clone()], &val, t))
        .collect();
    // Loss over all steps, as trained (sum over networks, regressors on their own count).
    let mut loss = 0.0;
    for (k, task) in tasks.iter().enumerate() {
        let o = ranges[k].0.outputs;
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (i, s) in val.iter().enumerate() {
            if let Task::Regressor(c) = task
                && s.count != *c
            {
                continue;
            }
            let y = target(*task, arch, s);
            for f in 0..t {
                let row = &outs[k][i][f * o..(f + 1) * o];
                match task {
                    Task::Classifier => {
                        let mx = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        let lse = mx + row.iter().map(|v| (v - mx).exp()).sum::<f32>().ln();
                        sum += f64::from(lse - row[(s.count - arch.min_links) as usize]);
                        n += 1;
                    }
                    _ => {
                        sum += row
                            .iter()
                            .zip(&y)
                            .map(|(a, b)| f64::from((a - b) * (a - b)))
                            .sum::<f64>();
                        n += o;
                    }
                }
            }
        }
        if n > 0 {
            loss += sum / n as f64;
        }
    }
    // Last-frame figures.
    let last = |k: usize, i: usize| -> &[f32] {
        let o = ranges[k].0.outputs;
        &outs[k][i][(t - 1) * o..t * o]
    };
    let mut correct = 0usize;
    let mut count_abs = 0.0;
    let mut by_count = vec![(0usize, 0usize); counts];
    let mut link_abs = (0.0, 0usize);
    let mut total_abs = 0.0;
    let mut n_res = (0.0f64, 0usize);
    let mut link_sq: Vec<Vec<(f64, usize)>> = (arch.min_links..=arch.max_links)
        .map(|c| vec![(0.0, 0); c as usize])
        .collect();
    for (i, s) in val.iter().enumerate() {
        let ci = (s.count - arch.min_links) as usize;
        let (pred, lengths_true_count, lengths_pred): (u32, Vec<f32>, Vec<f32>) = match arch.kind {
            ModelKind::Holistic => {
                let y = last(0, i);
                let pred = (y[0].round().max(arch.min_links as f32) as u32).min(arch.max_links);
                n_res.0 += f64::from(y[0] - s.count as f32).powi(2);
                n_res.1 += 1;
                (
                    pred,
                    y[1..1 + s.count as usize].to_vec(),
                    y[1..1 + pred as usize].to_vec(),
                )
            }
            ModelKind::Pipeline => {
                let y = last(0, i);
                let best = (0..counts).max_by(|&a, &b| y[a].total_cmp(&y[b])).unwrap_or(0);
                let pred = arch.min_links + best as u32;
                (pred, last(1 + ci, i).to_vec(), last(1 + best, i).to_vec())
            }
        };
        by_count[ci].1 += 1;
        if pred == s.count {
            correct += 1;
            by_count[ci].0 += 1;
        }
        count_abs += f64::from(pred.abs_diff(s.count));
        for (j, (p, l)) in lengths_true_count.iter().zip(&s.lengths).enumerate() {
            let r = f64::from(p.max(0.0) - l);
            link_abs.0 += r.abs();
            link_abs.1 += 1;
            link_sq[ci][j].0 += r * r;
            link_sq[ci][j].1 += 1;
        }
        let total_pred: f32 = lengths_pred.iter().map(|l| l.max(0.0)).sum();
        let total_true: f32 = s.lengths.iter().sum();
        total_abs += f64::from(total_pred - total_true).abs();
    }
    let n = val.len().max(1) as f64;
    let pooled = {
        let (s, c) = link_sq.iter().flatten().fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        if c > 0 { (s / c as f64).sqrt() } else { 0.1 }
    };
    let calibration = Calibration {
        count_sigma: match arch.kind {
            ModelKind::Holistic if n_res.1 > 0 => (n_res.0 / n_res.1 as f64).sqrt().max(0.05),
            _ => 1.0,
        },
        link_sigma_m: link_sq
            .iter()
            .map(|links| {
                links
                    .iter()
                    .map(|&(s, c)| {
                        if c > 0 {
                            (s / c as f64).sqrt().max(1e-3)
                        } else {
                            pooled.max(1e-3)
                        }
                    })
                    .collect()
            })
            .collect(),
    };
    let figures = ValidationFigures {
        loss,
        count_accuracy: correct as f64 / n,
        count_mae: count_abs / n,
        count_accuracy_by_count: by_count
            .iter()
            .map(|&(c, t)| (t > 0).then(|| c as f64 / t as f64))
            .collect(),
        link_mae_m: (link_abs.1 > 0).then(|| link_abs.0 / link_abs.1 as f64),
        total_length_mae_m: total_abs / n,
        sequences: val.len(),
    };
    Ok((figures, calibration))
}
