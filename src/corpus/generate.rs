//! Corpus generation: parallel over shards, each written atomically, resumable.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand_core::Rng;
use rayon::prelude::*;
use serde::Serialize;

use super::schema::{
    CameraRecord, ChainRecord, CloudRecord, FrameRecord, ObservabilityRecord, PoseRecord, SHARD_SCHEMA, SceneRecord,
    SequenceRecord, Shard,
};
use super::{ChainsFile, MANIFEST_FILE, Manifest, SCHEMA_VERSION, encode_shard, shard_file_name};
use crate::chain::ChainTemplate;
use crate::config::{Config, MotionKind};
use crate::error::{Error, Result};
use crate::perception::Skeletoniser;
use crate::sim::{Renderer, SequenceSetup, SequenceSim};
use crate::store::{peak_rss_bytes, remove_stale_temps, write_atomic};

/// What to generate.
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    /// Output directory (created if missing).
    pub out: PathBuf,
    /// Number of sequences.
    pub sequences: u64,
    /// Frames per sequence.
    pub frames: u32,
    /// Corpus seed.
    pub seed: u64,
    /// Motion generator.
    pub motion: MotionKind,
    /// Chains to cycle through instead of random draws.
    pub chains: Option<ChainsFile>,
    /// Store the full cloud of every frame.
    pub clouds: bool,
    /// Sequences per shard.
    pub shard_size: u32,
    /// Worker threads (`None`: all cores).
    pub jobs: Option<usize>,
}

/// What a generation run did.
#[derive(Debug, Clone, Serialize)]
pub struct GenerateReport {
    /// Output directory.
    pub out: PathBuf,
    /// Sequences in the corpus.
    pub sequences: u64,
    /// Frames in the corpus.
    pub frames: u64,
    /// Shard files in the corpus.
    pub shards: u32,
    /// Shards written by this run.
    pub shards_written: u32,
    /// Shards found finished and kept.
    pub shards_kept: u32,
    /// Stale temporary files removed.
    pub temps_removed: usize,
    /// Wall-clock time, seconds.
    pub elapsed_s: f64,
    /// Frames generated per second by this run.
    pub frames_per_s: f64,
    /// Worker threads.
    pub jobs: usize,
    /// Peak resident memory of the process, bytes.
    pub peak_rss_bytes: Option<u64>,
}

/// Seed of sequence `id` in a corpus seeded with `seed`.
pub fn sequence_seed(seed: u64, id: u64) -> u64 {
    crate::rng::stream(seed, id).next_u64()
}

/// One sequence to record.
#[derive(Debug, Clone, Copy)]
pub struct SequenceSpec<'a> {
    /// Sequence id within the corpus.
    pub id: u64,
    /// Seed of the sequence's random streams.
    pub seed: u64,
    /// Chain to simulate; `None` draws a random one.
    pub template: Option<&'a ChainTemplate>,
    /// Motion generator.
    pub motion: MotionKind,
    /// Frames to record.
    pub frames: u32,
    /// Store each frame's full cloud.
    pub clouds: bool,
}

/// Simulates and records sequences, reusing its renderer and skeletoniser.
pub struct Recorder {
    renderer: Renderer,
    skeletoniser: Skeletoniser,
}

impl Recorder {
    /// A recorder for `cfg`'s camera and skeleton settings.
    pub fn new(cfg: &Config) -> Self {
        let intr = crate::sensor::DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics;
        Self {
            renderer: Renderer::new(intr),
            skeletoniser: Skeletoniser::new(cfg.skeleton.clone()),
        }
    }

    /// Simulates one sequence and records it.
    pub fn record(&mut self, cfg: &Config, spec: SequenceSpec<'_>) -> Result<SequenceRecord> {
        let setup = SequenceSetup::draw(cfg, spec.seed, spec.template, spec.motion)?;
        let chain_record = ChainRecord::from_chain(&setup.chain);
        let camera = CameraRecord::from_camera(&setup.camera);
        let scene = SceneRecord::from_scene(&setup.scene);
        let camera_pose = PoseRecord::from_isometry(&setup.camera.world_from_camera);
        let cam_from_world = setup.camera.world_from_camera.inverse();
        let base = (cam_from_world * nalgebra::Point3::from(setup.chain.base.translation.vector))
            .coords
            .cast::<f32>();
        let rate = setup.camera.rate_hz;
        let mut sim = SequenceSim::new(cfg, setup, spec.seed);
        self.skeletoniser.reset();
        let mut records = Vec::with_capacity(spec.frames as usize);
        for _ in 0..spec.frames {
            let f = sim.step(&mut self.renderer);
            let skeleton = self.skeletoniser.skeletonise(f.frame.arm_points(), Some(base.into()));
            let cloud = spec.clouds.then(|| cloud_record(&f.frame));
            records.push(FrameRecord {
                frame: f.index as u32,
                time_s: f.index as f64 / rate,
                joint_positions: f.q.to_vec(),
                vertices: f.pose.vertices.iter().map(|v| v.coords.cast::<f32>().into()).collect(),
                joint_axes: f.pose.joint_axes.iter().map(|a| a.cast::<f32>().into()).collect(),
                camera_pose,
                link_points: f.frame.link_points.to_vec(),
                skeleton: skeleton.points,
                cloud,
            });
        }
        Ok(SequenceRecord {
            id: spec.id,
            seed: spec.seed,
            motion: spec.motion,
            chain: chain_record,
            camera,
            scene,
            observability: sim.observability().iter().map(ObservabilityRecord::from).collect(),
            frames: records,
        })
    }
}

/// Packs a frame's valid returns.
fn cloud_record(frame: &crate::sim::Frame<'_>) -> CloudRecord {
    let n = frame.valid.len();
    let mut c = CloudRecord {
        pixels: Vec::with_capacity(n * 4),
        points: Vec::with_capacity(n * 12),
        sources: Vec::with_capacity(n * 2),
    };
    for &i in frame.valid {
        c.pixels.extend_from_slice(&i.to_le_bytes());
        for v in frame.cloud.points[i as usize] {
            c.points.extend_from_slice(&v.to_le_bytes());
        }
        c.sources
            .extend_from_slice(&frame.cloud.sources[i as usize].0.to_le_bytes());
    }
    c
}

fn check_options(opts: &GenerateOptions) -> Result<()> {
    let bad = |reason: String| {
        Err(Error::Corpus {
            path: opts.out.clone(),
            reason,
        })
    };
    if opts.sequences == 0 {
        return bad("--sequences must be at least 1".into());
    }
    if opts.frames == 0 {
        return bad("--frames must be at least 1".into());
    }
    if opts.shard_size == 0 {
        return bad("--shard-size must be at least 1".into());
    }
    // As `Manifest::read` requires: shards are numbered in a u32.
    if opts.sequences.div_ceil(u64::from(opts.shard_size)) > u64::from(u32::MAX) {
        return bad(format!(
            "--sequences {} in shards of {} makes more than 2^32 - 1 shards",
            opts.sequences, opts.shard_size
        ));
    }
    if opts.jobs == Some(0) {
        return bad("--jobs must be at least 1".into());
    }
    Ok(())
}

/// Creates the directory and its manifest, or checks that an existing one matches.
fn prepare(dir: &Path, manifest: &Manifest) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(MANIFEST_FILE);
    if path.exists() {
        let mut existing = Manifest::read(dir)?;
        // Estimation settings are not recorded; they cannot make a corpus differ.
        existing.config.adopt_estimation(&manifest.config);
        if &existing != manifest {
            let mut diffs = Vec::new();
            if existing.seed != manifest.seed {
                diffs.push(format!("seed {} vs {}", existing.seed, manifest.seed));
            }
            if existing.sequences != manifest.sequences {
                diffs.push(format!("sequences {} vs {}", existing.sequences, manifest.sequences));
            }
            if existing.frames != manifest.frames {
                diffs.push(format!("frames {} vs {}", existing.frames, manifest.frames));
            }
            if existing.motion != manifest.motion {
                diffs.push(format!("motion {} vs {}", existing.motion, manifest.motion));
            }
            if diffs.is_empty() {
                diffs.push("configuration, chains, clouds or shard size differ".into());
            }
            return Err(Error::Corpus {
                path: dir.to_path_buf(),
                reason: format!(
                    "holds a corpus generated with other parameters ({}); resume with the same ones, or use another --out",
                    diffs.join(", ")
                ),
            });
        }
        return Ok(());
    }
    let json = serde_json::to_vec_pretty(manifest).map_err(|e| Error::Corpus {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    write_atomic(&path, &json)
}

/// Generates (or resumes) a corpus. `progress` is called with the number of sequences
/// finished after each sequence, including those of kept shards at the start.
pub fn generate(cfg: &Config, opts: &GenerateOptions, progress: &(dyn Fn(u64) + Sync)) -> Result<GenerateReport> {
    check_options(opts)?;
    cfg.validate()?;
    let start = Instant::now();
    let manifest = Manifest {
        schema: super::schema::MANIFEST_SCHEMA.into(),
        version: SCHEMA_VERSION,
        seed: opts.seed,
        sequences: opts.sequences,
        frames: opts.frames,
        shard_size: opts.shard_size,
        motion: opts.motion,
        clouds: opts.clouds,
        chains: opts.chains.clone(),
        config: cfg.clone(),
    };
    prepare(&opts.out, &manifest)?;
    let temps_removed = remove_stale_temps(&opts.out)?;
    let templates = match &opts.chains {
        Some(f) => Some(f.templates()?),
        None => None,
    };
    let shards = manifest.shard_count();
    let shard_range = |s: u32| {
        let first = u64::from(s) * u64::from(opts.shard_size);
        first..(first + u64::from(opts.shard_size)).min(opts.sequences)
    };
    // Shards are only ever renamed into place whole, so one that exists is finished.
    let todo: Vec<u32> = (0..shards)
        .filter(|&s| !opts.out.join(shard_file_name(s)).exists())
        .collect();
    let kept = shards - todo.len() as u32;
    let done = std::sync::atomic::AtomicU64::new(
        (0..shards)
            .filter(|s| !todo.contains(s))
            .map(|s| shard_range(s).count() as u64)
            .sum(),
    );
    progress(done.load(std::sync::atomic::Ordering::Relaxed));

    let jobs = opts
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| Error::Config(format!("thread pool: {e}")))?;
    let written_frames = std::sync::atomic::AtomicU64::new(0);
    pool.install(|| {
        todo.par_iter().try_for_each_init(
            || Recorder::new(cfg),
            |w, &s| -> Result<()> {
                let range = shard_range(s);
                let mut sequences = Vec::with_capacity(range.clone().count());
                for id in range.clone() {
                    let template = templates.as_ref().map(|t| &t[(id % t.len() as u64) as usize]);
                    let seq = w.record(
                        cfg,
                        SequenceSpec {
                            id,
                            seed: sequence_seed(opts.seed, id),
                            template,
                            motion: opts.motion,
                            frames: opts.frames,
                            clouds: opts.clouds,
                        },
                    )?;
                    sequences.push(seq);
                    let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                    progress(n);
                }
                let shard = Shard {
                    schema: SHARD_SCHEMA.into(),
                    version: SCHEMA_VERSION,
                    index: s,
                    first_sequence: range.start,
                    sequences,
                };
                write_atomic(&opts.out.join(shard_file_name(s)), &encode_shard(&shard))?;
                written_frames.fetch_add(
                    range.count() as u64 * u64::from(opts.frames),
                    std::sync::atomic::Ordering::Relaxed,
                );
                Ok(())
            },
        )
    })?;
    let elapsed_s = start.elapsed().as_secs_f64();
    let frames_written = written_frames.into_inner();
    Ok(GenerateReport {
        out: opts.out.clone(),
        sequences: opts.sequences,
        frames: opts.sequences * u64::from(opts.frames),
        shards,
        shards_written: todo.len() as u32,
        shards_kept: kept,
        temps_removed,
        elapsed_s,
        frames_per_s: frames_written as f64 / elapsed_s.max(1e-9),
        jobs,
        peak_rss_bytes: peak_rss_bytes(),
    })
}
