//! Learned estimators: training beats chance, determinism, resume, the model file, streaming.
#![cfg(feature = "learned")]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use morph::config::{Config, MotionKind};
use morph::corpus::{self, GenerateOptions};
use morph::estimation::Estimator;
use morph::estimation::learned::features::{FeatureFrame, INPUT_WIDTH};
use morph::estimation::learned::format::ModelFile;
use morph::estimation::learned::train::{Sample, batched_outputs, checkpoint_path, init_weights};
use morph::estimation::learned::{Arch, Calibration, LearnedEstimator, ModelKind, TrainOptions, train};
use morph::rng::Draw;

/// A small seeded corpus shared by the tests (generated once, resumable).
fn corpus_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("learned-corpus-v1");
        let opts = GenerateOptions {
            out: dir.clone(),
            sequences: 300,
            frames: 24,
            seed: 5,
            motion: MotionKind::Paper,
            chains: None,
            clouds: false,
            shard_size: 50,
            jobs: None,
        };
        corpus::generate(&Config::default(), &opts, &|_| {}).unwrap();
        dir
    })
}

fn tiny(kind: ModelKind) -> Arch {
    Arch {
        kind,
        input: INPUT_WIDTH,
        layers: 1,
        hidden: 24,
        regressor_hidden: 8,
        min_links: 2,
        max_links: 6,
        features: FeatureFrame::Camera,
    }
}

fn opts(kind: ModelKind, out: &Path, steps: u64) -> TrainOptions {
    let mut o = TrainOptions::new(kind, corpus_dir().to_path_buf(), out.to_path_buf());
    o.arch = tiny(kind);
    o.steps = Some(steps);
    o.batch = 32;
    o.lr = 1e-2;
    o.seed = 3;
    o.val_percent = 25;
    o.checkpoint_every = 5;
    o.command = "test".into();
    o
}

#[test]
fn a_small_pipeline_beats_chance_by_a_wide_margin() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.morphnn");
    let mut o = opts(ModelKind::Pipeline, &out, 250);
    o.checkpoint_every = 1000;
    let r = train(&o, &|_| {}).unwrap();
    eprintln!("{}", serde_json::to_string(&r).unwrap());
    assert!(r.validation.sequences >= 50, "{}", r.validation.sequences);
    // Chance over 5 counts is 20%.
    assert!(
        r.validation.count_accuracy >= 0.4,
        "count accuracy {}",
        r.validation.count_accuracy
    );
    assert!(r.validation.link_mae_m.unwrap() < 0.2, "{:?}", r.validation.link_mae_m);
}

#[test]
fn same_seed_and_corpus_give_bitwise_identical_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.morphnn"), dir.path().join("b.morphnn"));
    train(&opts(ModelKind::Holistic, &a, 6), &|_| {}).unwrap();
    train(&opts(ModelKind::Holistic, &b, 6), &|_| {}).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let mut other = opts(ModelKind::Holistic, &b, 6);
    other.seed = 4;
    train(&other, &|_| {}).unwrap();
    assert_ne!(
        ModelFile::read(&a).unwrap().weights,
        ModelFile::read(&b).unwrap().weights
    );
}

#[test]
fn resume_continues_from_the_saved_step_bitwise() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.morphnn"), dir.path().join("b.morphnn"));
    train(&opts(ModelKind::Pipeline, &a, 10), &|_| {}).unwrap();
    // Interrupted after 5 steps (the checkpoint at step 5 is what a crash leaves).
    train(&opts(ModelKind::Pipeline, &b, 5), &|_| {}).unwrap();
    let ck = ModelFile::read(&checkpoint_path(&b)).unwrap();
    assert_eq!(ck.header.checkpoint.unwrap().step, 5);
    let mut resumed = opts(ModelKind::Pipeline, &b, 10);
    resumed.resume = true;
    let first = std::sync::Mutex::new(None);
    let r = train(&resumed, &|p| {
        first.lock().unwrap().get_or_insert(p.step);
    })
    .unwrap();
    assert_eq!(r.resumed_from, Some(5));
    assert_eq!(
        *first.lock().unwrap(),
        Some(6),
        "the first step run after resuming is step 6"
    );
    assert_eq!(
        ModelFile::read(&a).unwrap().weights,
        ModelFile::read(&b).unwrap().weights
    );
    // A checkpoint of another seed is refused, naming the field.
    let mut wrong = opts(ModelKind::Pipeline, &b, 12);
    wrong.resume = true;
    wrong.seed = 9;
    let e = train(&wrong, &|_| {}).unwrap_err().to_string();
    assert!(e.contains("seed"), "{e}");
}

#[test]
fn model_files_round_trip_and_bad_files_are_rejected_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("h.morphnn");
    train(&opts(ModelKind::Holistic, &out, 2), &|_| {}).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let file = ModelFile::decode(&bytes).unwrap();
    assert_eq!(file.encode(), bytes);
    assert_eq!(file.header.arch, tiny(ModelKind::Holistic));
    assert_eq!(file.header.training.command, "test");
    assert_eq!(file.header.training.seed, 3);
    assert!(file.header.validation.is_some());
    let est = LearnedEstimator::load(&out).unwrap();
    assert_eq!(est.name(), "holistic");

    let write = |name: &str, b: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, b).unwrap();
        p
    };
    let err = |p: &Path| ModelFile::read(p).unwrap_err().to_string();

    let e = err(&write("cut.morphnn", &bytes[..bytes.len() - 100]));
    assert!(e.contains("truncated") && e.contains("cut.morphnn"), "{e}");
    let e = err(&write("short.morphnn", &bytes[..10]));
    assert!(e.contains("truncated"), "{e}");
    let e = err(&write(
        "garbage.morphnn",
        b"this is not a model file at all, just words",
    ));
    assert!(e.contains("not a morph model file"), "{e}");
    let mut v2 = bytes.clone();
    v2[8] = 2;
    let e = err(&write("v2.morphnn", &v2));
    assert!(e.contains("format version 2"), "{e}");
    let mut flipped = bytes.clone();
    let last = flipped.len() - 20;
    flipped[last] ^= 0x40;
    let e = err(&write("flip.morphnn", &flipped));
    assert!(e.contains("checksum"), "{e}");

    // Another architecture: asked for a pipeline, or weights for other sizes.
    let e = ModelFile::read_expecting(&out, &tiny(ModelKind::Pipeline))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("architecture mismatch: model kind is holistic, expected pipeline"),
        "{e}"
    );
    let mut bigger = tiny(ModelKind::Holistic);
    bigger.hidden = 32;
    let e = ModelFile::read_expecting(&out, &bigger).unwrap_err().to_string();
    assert!(e.contains("hidden is 24, expected 32"), "{e}");
    let mut lying = file.clone();
    lying.header.arch.hidden = 32;
    let e = err(&write("lying.morphnn", &lying.encode()));
    assert!(e.contains("architecture mismatch") && e.contains("weights"), "{e}");
    // A calibration that would read as certainty, or not fit the counts, is refused.
    let mut certain = file.clone();
    certain.header.calibration.link_sigma_m[0][0] = 0.0;
    let e = err(&write("certain.morphnn", &certain.encode()));
    assert!(e.contains("calibration: link_sigma_m for 2 links holds 0"), "{e}");
    let mut ragged = file.clone();
    ragged.header.calibration.link_sigma_m.pop();
    let e = err(&write("ragged.morphnn", &ragged.encode()));
    assert!(e.contains("calibration: link_sigma_m has"), "{e}");
    // NaN inside, with a checksum that matches: refused by what it is.
    let mut nan = file.clone();
    nan.weights[3] = f32::NAN;
    let e = err(&write("nan.morphnn", &nan.encode()));
    assert!(e.contains("non-finite weights"), "{e}");
}

#[test]
fn a_checkpoint_with_bad_adam_moments_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.morphnn");
    train(&opts(ModelKind::Holistic, &out, 2), &|_| {}).unwrap();
    let ckpt = checkpoint_path(&out);
    let good = ModelFile::read(&ckpt).unwrap();
    assert!(good.adam.is_some(), "a checkpoint carries its moments");
    let write = |name: &str, f: &ModelFile| {
        let p = dir.path().join(name);
        std::fs::write(&p, f.encode()).unwrap();
        ModelFile::read(&p).unwrap_err().to_string()
    };
    let mut f = good.clone();
    if let Some((m, _)) = f.adam.as_mut() {
        m[0] = f32::INFINITY;
    }
    let e = write("m.ckpt", &f);
    assert!(
        e.contains("non-finite Adam first moments") && e.contains("m.ckpt"),
        "{e}"
    );
    let mut f = good.clone();
    if let Some((_, v)) = f.adam.as_mut() {
        v[1] = -1e-3;
    }
    let e = write("v.ckpt", &f);
    assert!(e.contains("Adam second moments negative or non-finite"), "{e}");
    let mut f = good;
    if let Some((_, v)) = f.adam.as_mut() {
        v[2] = f32::NAN;
    }
    let e = write("vnan.ckpt", &f);
    assert!(e.contains("Adam second moments negative or non-finite"), "{e}");
}

#[test]
fn streaming_step_equals_the_batched_training_forward() {
    for kind in [ModelKind::Holistic, ModelKind::Pipeline] {
        let mut arch = tiny(kind);
        arch.layers = 2;
        let w = init_weights(&arch, 11);
        let mut rng = morph::rng::stream(2, 0);
        let frames = 15;
        let x: Vec<f32> = (0..frames * INPUT_WIDTH)
            .map(|i| {
                if i % INPUT_WIDTH < 45 {
                    rng.uniform(-1.5, 1.5) as f32
                } else {
                    0.0
                }
            })
            .collect();
        let s = Sample {
            id: 0,
            count: 3,
            lengths: vec![0.3; 3],
            x,
        };
        let mut est = LearnedEstimator::new(arch.clone(), Calibration::neutral(&arch), &w);
        let mut at = 0;
        let batched: Vec<Vec<f32>> = arch
            .nets()
            .into_iter()
            .map(|shape| {
                let n = shape.param_count();
                let o = batched_outputs(shape, &w[at..at + n], &[&s], frames).remove(0);
                at += n;
                o
            })
            .collect();
        for f in 0..frames {
            est.observe_features(&s.x[f * INPUT_WIDTH..(f + 1) * INPUT_WIDTH]);
            for (k, out) in est.outputs().iter().enumerate() {
                let o = out.len();
                for (j, v) in out.iter().enumerate() {
                    let b = batched[k][f * o + j];
                    assert!(
                        (v - b).abs() < 1e-4,
                        "{kind:?} net {k} frame {f} output {j}: {v} vs {b}"
                    );
                }
            }
        }
        let e = est.estimate();
        assert_eq!(e.frames, frames as u32);
        assert_eq!(e.log_likelihood.len(), 5);
        assert!(e.log_likelihood.iter().all(|l| l.is_finite() && *l <= 1e-9));
        let counts: Vec<u32> = e.hypotheses.iter().map(|h| h.link_count).collect();
        assert_eq!(counts, vec![2, 3, 4, 5, 6]);
        assert!(e.hypotheses.iter().all(|h| h.links.len() == h.link_count as usize));
        est.reset();
        assert_eq!(est.estimate().log_likelihood, vec![0.0; 5]);
    }
}
