//! `morph bench sim`: the simulator's speed and memory figures, measured in one run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde::Serialize;

use crate::config::{Config, MotionKind};
use crate::corpus::generate::{Recorder, SequenceSpec, sequence_seed};
use crate::corpus::{GenerateOptions, generate};
use crate::error::{Error, Result};
use crate::perception::Skeletoniser;
use crate::sensor::DepthCamera;
use crate::sim::{Renderer, SequenceSetup, SequenceSim};

/// Frames in the paper-scale corpus (10,049 sequences × 100 frames).
pub const PAPER_CORPUS_FRAMES: u64 = 10_049 * 100;

/// How much work each figure rests on.
#[derive(Debug, Clone)]
pub struct SimBenchOptions {
    /// Full-scene frames to time.
    pub full_frames: usize,
    /// Sequences (of 100 frames) for the single-core corpus figure.
    pub corpus_sequences: usize,
    /// Sequences for the all-core throughput run.
    pub parallel_sequences: u64,
    /// The `morph` executable, to measure generation's peak memory in child processes.
    pub exe: Option<PathBuf>,
    /// Sequences of the smaller memory run (the larger runs four times as many).
    pub memory_sequences: u64,
    /// The configuration file the child generations load, as this run's does.
    pub config_file: Option<PathBuf>,
}

impl SimBenchOptions {
    /// Defaults that finish in about a minute on two cores; `quick` in a few seconds.
    pub fn new(quick: bool, exe: Option<PathBuf>) -> Self {
        if quick {
            Self {
                full_frames: 40,
                corpus_sequences: 4,
                parallel_sequences: 16,
                exe,
                memory_sequences: 16,
                config_file: None,
            }
        } else {
            Self {
                full_frames: 400,
                corpus_sequences: 40,
                parallel_sequences: 400,
                exe,
                memory_sequences: 200,
                config_file: None,
            }
        }
    }
}

/// Peak memory of corpus generation at two corpus sizes.
#[derive(Debug, Clone, Serialize)]
pub struct MemoryFigures {
    /// Sequences in the small run.
    pub small_sequences: u64,
    /// Its peak resident memory, MiB.
    pub small_peak_mib: f64,
    /// Sequences in the large run.
    pub large_sequences: u64,
    /// Its peak resident memory, MiB.
    pub large_peak_mib: f64,
    /// large / small peak: about 1 when memory does not grow with the corpus.
    pub ratio: f64,
}

/// The figures `morph bench sim` prints.
#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    /// Median time of one full-scene frame (arm, table, wall, clutter) rendered, noised
    /// and back-projected, one core, ms.
    pub full_frame_ms_median: f64,
    /// 90th percentile of the same, ms.
    pub full_frame_ms_p90: f64,
    /// Median valid points of a full-scene frame.
    pub full_frame_points_median: f64,
    /// Median time to render one corpus frame (arm only), ms.
    pub arm_frame_ms_median: f64,
    /// Median time to skeletonise one corpus frame, ms.
    pub skeleton_ms_median: f64,
    /// Mean time of one recorded corpus frame (simulate, render, skeleton, record), one core, ms.
    pub corpus_frame_ms_per_core: f64,
    /// Frames per second of a real all-core generation run, shards written to disk.
    pub corpus_frames_per_s: f64,
    /// Worker threads of that run.
    pub jobs: usize,
    /// Paper-scale corpus time at that throughput, minutes.
    pub paper_corpus_minutes_projected: f64,
    /// Peak memory at two corpus sizes, when the executable was given.
    pub memory: Option<MemoryFigures>,
}

fn median(v: &mut [f64]) -> f64 {
    percentile(v, 0.5)
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The default configuration with table, wall and clutter switched on: perception's hard case.
pub fn full_scene_config() -> Config {
    full_scene(&Config::default())
}

/// `cfg` with table, wall and clutter switched on (six objects), the rest as it says.
pub fn full_scene(cfg: &Config) -> Config {
    let mut cfg = cfg.clone();
    cfg.scene.table = true;
    cfg.scene.wall = true;
    cfg.scene.clutter = 6;
    cfg
}

/// Times full scenes of `cfg` (`full_scene`); returns (per-frame ms, valid points per frame).
pub fn time_full_frames(cfg: &Config, frames: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let cfg = full_scene(cfg);
    let intr = DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics;
    let mut renderer = Renderer::new(intr);
    let mut times = Vec::with_capacity(frames);
    let mut points = Vec::with_capacity(frames);
    let per_setup = 10;
    for s in 0..frames.div_ceil(per_setup) {
        let setup = SequenceSetup::draw(&cfg, sequence_seed(99, s as u64), None, MotionKind::Paper)?;
        let mut sim = SequenceSim::new(&cfg, setup, s as u64);
        for _ in 0..per_setup.min(frames - times.len()) {
            let t = Instant::now();
            let f = sim.step(&mut renderer);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            points.push(f.frame.valid.len() as f64);
        }
    }
    Ok((times, points))
}

fn memory_run(exe: &Path, config_file: Option<&Path>, dir: &Path, sequences: u64) -> Result<f64> {
    let mut cmd = Command::new(exe);
    if let Some(file) = config_file {
        cmd.arg("--config").arg(file);
    }
    let out = cmd
        .args(["corpus", "generate", "--json", "--out"])
        .arg(dir)
        .args(["--sequences", &sequences.to_string(), "--seed", "5"])
        .output()
        .map_err(|e| Error::io(exe, e))?;
    let fail = |reason: String| Error::Corpus {
        path: dir.to_path_buf(),
        reason,
    };
    if !out.status.success() {
        return Err(fail(format!(
            "child generation failed: {}",
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| fail(format!("child printed no JSON report: {e}")))?;
    v["peak_rss_bytes"]
        .as_f64()
        .map(|b| b / (1024.0 * 1024.0))
        .ok_or_else(|| fail("child reported no peak_rss_bytes".into()))
}

/// Runs the simulator benchmark under `cfg` (full scenes: `full_scene` of it).
pub fn run_sim(cfg: &Config, opts: &SimBenchOptions, progress: &dyn Fn(&str)) -> Result<SimBench> {
    progress("full-scene frames");
    let (mut full, mut points) = time_full_frames(cfg, opts.full_frames)?;

    progress("corpus frames, one core");
    let intr = DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics;
    let mut renderer = Renderer::new(intr);
    let mut skeletoniser = Skeletoniser::new(cfg.skeleton.clone());
    let mut arm = Vec::new();
    let mut skel = Vec::new();
    for s in 0..opts.corpus_sequences {
        let setup = SequenceSetup::draw(cfg, sequence_seed(7, s as u64), None, MotionKind::Paper)?;
        let mut sim = SequenceSim::new(cfg, setup, s as u64);
        skeletoniser.reset();
        for _ in 0..100 {
            let t = Instant::now();
            let f = sim.step(&mut renderer);
            arm.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            let sk = skeletoniser.skeletonise(f.frame.arm_points(), None);
            skel.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(sk);
        }
    }
    let mut recorder = Recorder::new(cfg);
    let t = Instant::now();
    for s in 0..opts.corpus_sequences as u64 {
        let spec = SequenceSpec {
            id: s,
            seed: sequence_seed(7, s),
            template: None,
            motion: MotionKind::Paper,
            frames: 100,
            clouds: false,
        };
        std::hint::black_box(recorder.record(cfg, spec)?);
    }
    let corpus_frame_ms_per_core = t.elapsed().as_secs_f64() * 1e3 / (opts.corpus_sequences as f64 * 100.0);

    progress("corpus generation, all cores");
    let scratch = std::env::temp_dir().join(format!("morph-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    let gen_opts = GenerateOptions {
        out: scratch.join("parallel"),
        sequences: opts.parallel_sequences,
        frames: 100,
        seed: 11,
        motion: MotionKind::Paper,
        chains: None,
        clouds: false,
        // Small enough that every thread gets shards even in a quick run.
        shard_size: (opts.parallel_sequences / 16).clamp(1, cfg.corpus.shard_size as u64) as u32,
        jobs: None,
    };
    let report = generate(cfg, &gen_opts, &|_| {});
    let memory = match (&report, &opts.exe) {
        (Ok(_), Some(exe)) => {
            progress("peak memory at two corpus sizes");
            let config_file = opts.config_file.as_deref();
            let small = memory_run(exe, config_file, &scratch.join("mem-small"), opts.memory_sequences);
            let large = memory_run(exe, config_file, &scratch.join("mem-large"), opts.memory_sequences * 4);
            match (small, large) {
                (Ok(s), Ok(l)) => Some(Ok(MemoryFigures {
                    small_sequences: opts.memory_sequences,
                    small_peak_mib: s,
                    large_sequences: opts.memory_sequences * 4,
                    large_peak_mib: l,
                    ratio: l / s,
                })),
                (Err(e), _) | (_, Err(e)) => Some(Err(e)),
            }
        }
        _ => None,
    };
    let _ = std::fs::remove_dir_all(&scratch);
    let report = report?;
    let memory = memory.transpose()?;

    Ok(SimBench {
        full_frame_ms_median: median(&mut full),
        full_frame_ms_p90: percentile(&mut full, 0.9),
        full_frame_points_median: median(&mut points),
        arm_frame_ms_median: median(&mut arm),
        skeleton_ms_median: median(&mut skel),
        corpus_frame_ms_per_core,
        corpus_frames_per_s: report.frames_per_s,
        jobs: report.jobs,
        paper_corpus_minutes_projected: PAPER_CORPUS_FRAMES as f64 / report.frames_per_s / 60.0,
        memory,
    })
}

impl SimBench {
    /// Human-readable report with the targets beside the figures.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s += &format!(
            "full-scene frame (render+noise+back-projection, 1 core): median {:.3} ms, p90 {:.3} ms, {:.0} points  [target <= 2 ms]\n",
            self.full_frame_ms_median, self.full_frame_ms_p90, self.full_frame_points_median
        );
        s += &format!(
            "corpus frame, 1 core: {:.3} ms (render median {:.3} ms, skeleton median {:.3} ms)  [target ~0.6 ms]\n",
            self.corpus_frame_ms_per_core, self.arm_frame_ms_median, self.skeleton_ms_median
        );
        s += &format!(
            "corpus generation, {} threads: {:.0} frames/s -> paper-scale corpus (1,004,900 frames) in {:.1} min  [target <= 5 min]\n",
            self.jobs, self.corpus_frames_per_s, self.paper_corpus_minutes_projected
        );
        if let Some(m) = &self.memory {
            s += &format!(
                "peak memory: {:.1} MiB at {} sequences, {:.1} MiB at {} sequences (ratio {:.2})  [target: independent of size]\n",
                m.small_peak_mib, m.small_sequences, m.large_peak_mib, m.large_sequences, m.ratio
            );
        }
        s
    }
}

/// The figures `morph bench perception` prints.
#[derive(Debug, Clone, Serialize)]
pub struct PerceptionBench {
    /// Full-scene frames measured.
    pub frames: usize,
    /// Median valid points per frame.
    pub points_median: f64,
    /// Median time from a full frame to arm skeleton(s), one core, ms.
    pub frame_ms_median: f64,
    /// 90th percentile of the same, ms.
    pub frame_ms_p90: f64,
    /// Median time of plane removal and clustering alone, ms.
    pub segment_ms_median: f64,
    /// Fraction of arm points inside arm candidates.
    pub arm_recall: f64,
    /// Fraction of table, wall and clutter points outside arm candidates.
    pub clutter_rejection: f64,
    /// Fraction of frames with exactly one arm candidate (one arm is in view).
    pub single_candidate_fraction: f64,
    /// Open3D's figures on the same clouds, when asked for and installed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub open3d: Option<crate::baseline::Open3dFigures>,
}

/// Runs perception over simulated full scenes of `cfg` (`full_scene`) whose truth is known.
pub fn run_perception(cfg: &Config, frames: usize) -> Result<PerceptionBench> {
    let cfg = full_scene(cfg);
    let intr = DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics;
    let mut renderer = Renderer::new(intr);
    let mut skeletoniser = Skeletoniser::new(cfg.skeleton.clone());
    let (mut total, mut seg_t, mut points) = (Vec::new(), Vec::new(), Vec::new());
    let (mut arm_in, mut arm_all, mut other_out, mut other_all, mut single) = (0u64, 0u64, 0u64, 0u64, 0usize);
    let per_setup = 5;
    let mut s = 0u64;
    while total.len() < frames {
        let setup = SequenceSetup::draw(&cfg, sequence_seed(77, s), None, MotionKind::Paper)?;
        let mut segmenter = crate::perception::Segmenter::new(cfg.segmentation.clone(), &setup.camera);
        let mut sim = SequenceSim::new(&cfg, setup, s);
        s += 1;
        for _ in 0..per_setup.min(frames - total.len()) {
            let f = sim.step(&mut renderer);
            let cloud = f.frame.cloud;
            let t = Instant::now();
            let seg = segmenter.segment(cloud)?;
            let t_seg = t.elapsed();
            for arm in &seg.arms {
                let sk = skeletoniser.skeletonise(arm.indices.iter().map(|&i| cloud.points[i as usize]), None);
                std::hint::black_box(sk);
            }
            total.push(t.elapsed().as_secs_f64() * 1e3);
            seg_t.push(t_seg.as_secs_f64() * 1e3);
            points.push(f.frame.valid.len() as f64);
            single += usize::from(seg.arms.len() == 1);
            let mut in_arm = vec![false; cloud.points.len()];
            for arm in &seg.arms {
                for &i in &arm.indices {
                    in_arm[i as usize] = true;
                }
            }
            for &i in f.frame.valid {
                let i = i as usize;
                if cloud.sources[i].is_arm() {
                    arm_all += 1;
                    arm_in += u64::from(in_arm[i]);
                } else {
                    other_all += 1;
                    other_out += u64::from(!in_arm[i]);
                }
            }
        }
    }
    Ok(PerceptionBench {
        frames: total.len(),
        points_median: median(&mut points),
        frame_ms_median: median(&mut total.clone()),
        frame_ms_p90: percentile(&mut total, 0.9),
        segment_ms_median: median(&mut seg_t),
        arm_recall: arm_in as f64 / arm_all.max(1) as f64,
        clutter_rejection: other_out as f64 / other_all.max(1) as f64,
        single_candidate_fraction: single as f64 / frames.max(1) as f64,
        open3d: None,
    })
}

/// morph's perception figures and Open3D's on the same clouds, in one run
/// (`scripts/install-open3d.sh` installs Open3D).
pub fn run_perception_vs_open3d(cfg: &Config, frames: usize) -> Result<PerceptionBench> {
    let dir = std::env::temp_dir().join(format!("morph-open3d-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    crate::baseline::write_bench_clouds(cfg, &dir, frames)?;
    let mut bench = run_perception(cfg, frames);
    let open3d = crate::baseline::run_open3d(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    if let Ok(b) = &mut bench {
        b.open3d = Some(open3d?);
    }
    bench
}

impl PerceptionBench {
    /// Human-readable report with the targets beside the figures.
    pub fn table(&self) -> String {
        let open3d = self.open3d.as_ref().map_or(String::new(), |o| {
            format!(
                "open3d {} (segment_plane ×2, cluster_dbscan, k-means), same clouds: median {:.1} ms, p90 {:.1} ms; \
                 arm recall {:.4}, clutter rejection {:.4}\n",
                o.version,
                o.frame_ms_median,
                o.frame_ms_p90,
                o.arm_recall.unwrap_or(f64::NAN),
                o.clutter_rejection.unwrap_or(f64::NAN)
            )
        });
        open3d
            + &format!(
                "full frame ({:.0} points) to arm skeletons, 1 core: median {:.2} ms, p90 {:.2} ms (segmentation {:.2} ms)  [target <= 10 ms]\n\
             arm recall {:.4}  [>= 0.99]; clutter rejection {:.4}  [>= 0.99]; one candidate in {:.1}% of {} frames\n",
                self.points_median,
                self.frame_ms_median,
                self.frame_ms_p90,
                self.segment_ms_median,
                self.arm_recall,
                self.clutter_rejection,
                100.0 * self.single_candidate_fraction,
                self.frames
            )
    }
}

/// Per-frame cost of an estimator spec (its parts' `observe` and `estimate`) and the
/// belief update, one core.
#[derive(Debug, Clone, Serialize)]
pub struct EstimateBench {
    /// The spec timed (`morph eval --estimators` syntax).
    pub estimators: String,
    /// Frames timed.
    pub frames: usize,
    /// Frames per watched sequence.
    pub sequence_frames: usize,
    /// Frames at the start of each sequence watched but not timed.
    pub settle_frames: usize,
    /// Sequences watched (each a fresh estimator and belief).
    pub sequences: usize,
    /// Mean arm points per frame.
    pub points_mean: f64,
    /// Every part's `observe` + `estimate`, then `Belief::fuse`, median, ms.
    pub frame_ms_median: f64,
    /// Same, 90th percentile, ms.
    pub frame_ms_p90: f64,
    /// Same, mean, ms: what a stream of frames costs on average (the capsule fits a
    /// trailing count one frame in `capsule.lapse_every`, so frames differ in cost).
    pub frame_ms_mean: f64,
    /// Every part's `observe` alone (the per-frame fit), median, ms.
    pub observe_ms_median: f64,
    /// Every part's `estimate` alone, median, ms.
    pub estimate_ms_median: f64,
    /// `Belief::fuse` alone, median, µs.
    pub fuse_us_median: f64,
}

impl EstimateBench {
    /// Human-readable table.
    pub fn table(&self) -> String {
        format!(
            "{} + belief, {} frames of one arm in sequences of {} timed after the first {} ({:.0} points each on average), 1 core\n\
             frame (observe + estimate + fuse): median {:.3} ms, p90 {:.3} ms, mean {:.3} ms\n\
             observe alone: median {:.3} ms; estimate alone: median {:.3} ms; belief fuse alone: median {:.1} µs\n",
            self.estimators,
            self.frames,
            self.sequence_frames,
            self.settle_frames,
            self.points_mean,
            self.frame_ms_median,
            self.frame_ms_p90,
            self.frame_ms_mean,
            self.observe_ms_median,
            self.estimate_ms_median,
            self.fuse_us_median
        )
    }
}

/// Times the estimator spec `estimators` (as `morph eval --estimators` takes one; learned
/// parts load from `models`, else `models/`) and the belief over `frames` frames of seeded
/// sequences (`sequence_frames` frames each, paper motion, drawn and estimated under
/// `cfg`), the first `settle_frames` of each sequence watched but not timed: past
/// `geometric.history_frames` that times a long watch, whose kept fits no longer grow.
/// Rendering and the k-means skeleton the learned parts read (perception's work) are not
/// timed.
pub fn run_estimate(
    cfg: &Config,
    frames: usize,
    [sequence_frames, settle_frames]: [usize; 2],
    estimators: &str,
    models: Option<&Path>,
) -> Result<EstimateBench> {
    use crate::belief::Belief;
    use crate::estimation::ArmFrame;

    if settle_frames >= sequence_frames {
        return Err(Error::Config(format!(
            "bench estimate: {sequence_frames} frames a sequence leave none to time after {settle_frames} settling"
        )));
    }
    let [lo, hi] = cfg.chain.link_count;
    let spec = crate::eval::estimator_specs(&[estimators.to_string()], models, cfg)?
        .pop()
        .ok_or_else(|| Error::Config(format!("no estimator in {estimators:?}")))?;
    let (mut frame_ms, mut fuse_us) = (Vec::with_capacity(frames), Vec::with_capacity(frames));
    let (mut observe_ms, mut estimate_ms) = (Vec::with_capacity(frames), Vec::with_capacity(frames));
    let mut points = 0usize;
    let mut seed = 0u64;
    let mut skeletoniser = Skeletoniser::new(cfg.skeleton.clone());
    while frame_ms.len() < frames {
        let setup = SequenceSetup::draw(cfg, seed, None, MotionKind::Paper)?;
        let support = crate::eval::support_plane(&setup.camera);
        let base = crate::eval::base_in_camera(&setup);
        let mut renderer = Renderer::new(setup.camera.intrinsics);
        let mut sim = SequenceSim::new(cfg, setup, seed);
        let mut parts: Vec<_> = spec.parts.iter().map(|(w, f)| (*w, f())).collect();
        let mut belief = Belief::uniform(1, lo as u32, hi as u32);
        skeletoniser.reset();
        for f in 0..sequence_frames {
            if frame_ms.len() >= frames {
                break;
            }
            let sf = sim.step(&mut renderer);
            let pts: Vec<[f32; 3]> = sf.frame.arm_points().collect();
            let skeleton = skeletoniser.skeletonise(pts.iter().copied(), Some(base)).points;
            let frame = ArmFrame {
                index: f,
                time_s: f as f64 / cfg.camera.rate_hz,
                points: &pts,
                skeleton: &skeleton,
                support: Some(support),
            };
            let t0 = Instant::now();
            for (_, e) in parts.iter_mut() {
                e.observe(&frame);
            }
            let to = Instant::now();
            let estimates: Vec<_> = parts.iter().map(|(w, e)| (e.name(), *w, e.estimate())).collect();
            let t1 = Instant::now();
            let refs: Vec<_> = estimates.iter().map(|(n, w, e)| (*n, *w, e)).collect();
            belief.fuse(frame.time_s, &refs);
            let t2 = Instant::now();
            if f >= settle_frames {
                points += pts.len();
                observe_ms.push((to - t0).as_secs_f64() * 1e3);
                estimate_ms.push((t1 - to).as_secs_f64() * 1e3);
                frame_ms.push((t2 - t0).as_secs_f64() * 1e3);
                fuse_us.push((t2 - t1).as_secs_f64() * 1e6);
            }
        }
        seed += 1;
    }
    Ok(EstimateBench {
        estimators: spec.name,
        frames,
        sequence_frames,
        settle_frames,
        sequences: seed as usize,
        points_mean: points as f64 / frames.max(1) as f64,
        frame_ms_mean: frame_ms.iter().sum::<f64>() / frame_ms.len().max(1) as f64,
        frame_ms_median: median(&mut frame_ms),
        frame_ms_p90: percentile(&mut frame_ms, 0.9),
        observe_ms_median: median(&mut observe_ms),
        estimate_ms_median: median(&mut estimate_ms),
        fuse_us_median: median(&mut fuse_us),
    })
}
