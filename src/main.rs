//! The `morph` command line: a thin shell over the library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use morph::config::{Config, MotionKind};
use morph::corpus::{self, ChainsFile, GenerateOptions};

/// Robots learning each other's bodies by watching.
#[derive(Parser)]
#[command(name = "morph", version, about)]
struct Cli {
    /// Configuration file (TOML); the embedded default when omitted.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// More logging (-v info, -vv debug, -vvv trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate and check simulated corpora.
    #[command(subcommand)]
    Corpus(CorpusCommand),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Simulated scenes written in real sensor formats.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Score estimators on a held-out corpus (docs/eval.md defines every metric).
    Eval {
        /// Corpus directory (generated without --clouds; frames are re-rendered).
        #[arg(long)]
        corpus: PathBuf,
        /// Estimators to evaluate, comma-separated; `a+b` fuses several
        /// [default: morph::eval::DEFAULT_SPECS].
        #[arg(long, value_delimiter = ',')]
        estimators: Option<Vec<String>>,
        /// Directory of trained models for learned estimators.
        #[arg(long)]
        models: Option<PathBuf>,
        /// Evaluate only the first N sequences.
        #[arg(long)]
        limit: Option<usize>,
        /// Print one JSON object keyed by estimator.
        #[arg(long)]
        json: bool,
        /// Write the paper's figures (SVG) into this directory.
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Write every sequence's outcome under every spec to this JSON file
        /// (schema `morph.eval.outcomes`, docs/eval.md).
        #[arg(long)]
        outcomes: Option<PathBuf>,
    },
    /// Train a learned estimator (the paper's LSTM models) on a corpus directory.
    #[cfg(feature = "learned")]
    Train {
        /// Which model.
        #[arg(long, value_enum)]
        model: morph::estimation::learned::ModelKind,
        /// Corpus directory.
        #[arg(long)]
        corpus: PathBuf,
        /// Model file to write (.morphnn); the checkpoint is OUT.ckpt.
        #[arg(long)]
        out: PathBuf,
        /// Epochs over the training split.
        #[arg(long, default_value_t = 1)]
        epochs: u64,
        /// Steps (overrides --epochs).
        #[arg(long)]
        steps: Option<u64>,
        /// Sequences per batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Seed of the initial weights and batch order.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Adam learning rate.
        #[arg(long, default_value_t = 1e-3)]
        lr: f64,
        /// Steps between checkpoints.
        #[arg(long, default_value_t = 50)]
        checkpoint_every: u64,
        /// Continue from OUT.ckpt.
        #[arg(long)]
        resume: bool,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Run perception over a recording or a live Zenoh key and report each tracked arm.
    Observe {
        /// A .pcd, .ply, .cdr (PointCloud2) or .mcap (ROS 2 bag) file, a directory of clouds,
        /// or `zenoh:KEY` for live PointCloud2 messages.
        source: PathBuf,
        /// PointCloud2 topic inside an MCAP bag.
        #[arg(long, default_value = "/camera/depth/points")]
        topic: String,
        /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
        #[arg(long)]
        connect: Vec<String>,
        /// Zenoh endpoint to listen on (repeatable).
        #[arg(long)]
        listen: Vec<String>,
        /// Live frames to take.
        #[arg(long, default_value_t = 30)]
        frames: usize,
        /// Seconds to wait for the next live frame before stopping.
        #[arg(long, default_value_t = 10.0)]
        timeout: f64,
        /// The camera's pose in the world, to report bases there: a truth.json from
        /// `morph sim export`, or "x,y,z,qx,qy,qz,qw".
        #[arg(long)]
        camera_pose: Option<String>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum SimCommand {
    /// Write full-scene frames (arms, table, wall, clutter) and a truth.json.
    Export {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// File format.
        #[arg(long, value_enum, default_value = "pcd")]
        format: morph::sim::export::ExportFormat,
        /// Frames to write.
        #[arg(long, default_value_t = 30)]
        frames: usize,
        /// Scene seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Arms in the scene, 1.2 m apart.
        #[arg(long, default_value_t = 1)]
        arms: usize,
        /// Topic for MCAP output.
        #[arg(long, default_value = "/camera/depth/points")]
        topic: String,
    },
}

#[derive(Subcommand)]
enum CorpusCommand {
    /// Generate (or resume) a corpus of simulated sequences as CBOR shards.
    Generate {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Number of sequences [default: corpus.sequences from the configuration].
        #[arg(long)]
        sequences: Option<u64>,
        /// Frames per sequence [default: corpus.frames].
        #[arg(long)]
        frames: Option<u32>,
        /// Corpus seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Motion generator [default: motion.kind].
        #[arg(long, value_enum)]
        motion: Option<MotionKind>,
        /// Chains file (TOML) to simulate instead of random chains.
        #[arg(long)]
        chains: Option<PathBuf>,
        /// Store every frame's full point cloud.
        #[arg(long)]
        clouds: bool,
        /// Sequences per shard [default: corpus.shard_size].
        #[arg(long)]
        shard_size: Option<u32>,
        /// Worker threads [default: all cores].
        #[arg(long)]
        jobs: Option<usize>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Check every shard and print the Table I breakdown.
    Stats {
        /// Corpus directory.
        dir: PathBuf,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// One LSTM training step (3 × 140, batch 64 × 100 frames): burn's stock Lstm vs FusedLstm, through autodiff and with the hand-written backward.
    #[cfg(feature = "learned")]
    Train {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Steps timed per implementation.
        #[arg(long, default_value_t = 5)]
        steps: usize,
    },
    /// Simulator speed and memory figures.
    Sim {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Fewer samples (seconds instead of a minute).
        #[arg(long)]
        quick: bool,
    },
    /// Per-frame cost of an estimator (the service's default unless told) plus the belief update.
    Estimate {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Frames to measure.
        #[arg(long, default_value_t = 1000)]
        frames: usize,
        /// The estimator spec to time, as `morph eval --estimators` takes one
        /// [default: morph::eval::DEFAULT_ESTIMATOR].
        #[arg(long)]
        estimators: Option<String>,
        /// Directory of trained models for learned estimators.
        #[arg(long)]
        models: Option<PathBuf>,
        /// Frames per watched sequence (the corpus's 100 unless told).
        #[arg(long, default_value_t = 100)]
        sequence_frames: usize,
        /// Frames at the start of each sequence watched but not timed. Past
        /// `geometric.history_frames` (300) the rest time the steady state of a long watch,
        /// where the fits kept for the lengths no longer grow.
        #[arg(long, default_value_t = 0)]
        settle_frames: usize,
    },
    /// Perception speed and segmentation quality on simulated full scenes.
    Perception {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Frames to measure.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Also run Open3D on the same clouds (bash scripts/install-open3d.sh first).
        #[arg(long)]
        open3d: bool,
    },
}

fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({per_sec}, eta {eta})") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_string());
    bar
}

/// A camera pose from a truth.json (its `camera_pose`) or "x,y,z,qx,qy,qz,qw".
fn parse_pose(text: &str) -> Result<nalgebra::Isometry3<f64>> {
    let record: morph::corpus::schema::PoseRecord = if std::path::Path::new(text).is_file() {
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(text)?).with_context(|| format!("reading {text}"))?;
        serde_json::from_value(json["camera_pose"].clone()).with_context(|| format!("{text}: no camera_pose"))?
    } else {
        let v: Vec<f64> = text
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .with_context(|| format!("--camera-pose {text:?}: expected x,y,z,qx,qy,qz,qw"))?;
        let [x, y, z, qx, qy, qz, qw] = v[..] else {
            anyhow::bail!("--camera-pose {text:?}: expected 7 numbers, got {}", v.len());
        };
        morph::corpus::schema::PoseRecord {
            translation: [x, y, z],
            rotation_xyzw: [qx, qy, qz, qw],
        }
    };
    Ok(record.to_isometry()?)
}

/// Where `morph eval` sends its results besides the table.
struct EvalOutputs {
    json: bool,
    plots: Option<PathBuf>,
    outcomes: Option<PathBuf>,
}

/// `morph eval`: builds the specs, runs the evaluation, prints and plots it.
fn run_eval(
    cfg: &Config,
    corpus: PathBuf,
    names: &[String],
    models: Option<PathBuf>,
    limit: Option<usize>,
    out: EvalOutputs,
) -> Result<ExitCode> {
    let EvalOutputs { json, plots, outcomes } = out;
    // A file that cannot be written should say so before the evaluation, not after it.
    if let Some(path) = &outcomes {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        anyhow::ensure!(
            dir.is_dir() && !path.is_dir(),
            "--outcomes {}: {}",
            path.display(),
            if path.is_dir() {
                "is a directory"
            } else {
                "its directory does not exist"
            }
        );
    }
    let specs = morph::eval::estimator_specs(names, models.as_deref(), cfg)?;
    let opts = morph::eval::EvalOptions { corpus, limit };
    let promised = corpus::Manifest::read(&opts.corpus).map_or(0, |m| m.sequences);
    let total = limit.map_or(promised, |l| promised.min(l as u64));
    let bar = progress_bar(total, "sequences");
    let report = morph::eval::evaluate(cfg, &opts, &specs, &|n| bar.set_position(n))?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    if let Some(dir) = plots {
        let files = morph::eval::plots::write_plots(&report, &dir)?;
        eprintln!("{} plots written to {}", files.len(), dir.display());
    }
    if let Some(path) = outcomes {
        let doc = morph::eval::outcomes::OutcomesDocument::from_report(&report)?;
        morph::store::write_atomic(&path, doc.to_json()?.as_bytes())?;
        eprintln!(
            "{} sequence outcomes written to {}",
            doc.sequences.len(),
            path.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => tracing::Level::WARN,
        1 => tracing::Level::INFO,
        2 => tracing::Level::DEBUG,
        _ => tracing::Level::TRACE,
    };
    tracing_subscriber::fmt()
        .with_max_level(level)
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    let cfg = Config::load(cli.config.as_deref()).context("loading configuration")?;
    match cli.command {
        Command::Corpus(CorpusCommand::Generate {
            out,
            sequences,
            frames,
            seed,
            motion,
            chains,
            clouds,
            shard_size,
            jobs,
            json,
        }) => {
            let chains = chains.as_deref().map(ChainsFile::read).transpose()?;
            let opts = GenerateOptions {
                out,
                sequences: sequences.unwrap_or(cfg.corpus.sequences as u64),
                frames: frames.unwrap_or(cfg.corpus.frames as u32),
                seed,
                motion: motion.unwrap_or(cfg.motion.kind),
                chains,
                clouds,
                shard_size: shard_size.unwrap_or(cfg.corpus.shard_size as u32),
                jobs,
            };
            let bar = progress_bar(opts.sequences, "sequences");
            let report = corpus::generate(&cfg, &opts, &|n| bar.set_position(n))?;
            bar.finish_and_clear();
            tracing::info!(?report, "corpus generated");
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                println!(
                    "{}: {} sequences × {} frames in {} shards ({} written, {} kept) in {:.1} s, {:.0} frames/s on {} threads",
                    report.out.display(),
                    report.sequences,
                    opts.frames,
                    report.shards,
                    report.shards_written,
                    report.shards_kept,
                    report.elapsed_s,
                    report.frames_per_s,
                    report.jobs
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Corpus(CorpusCommand::Stats { dir, json }) => {
            let stats = corpus::stats(&dir)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
            } else {
                print!("{}", stats.table());
            }
            Ok(if stats.is_healthy() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Bench(BenchCommand::Sim { json, quick }) => {
            let exe = std::env::current_exe().ok();
            let mut opts = morph::bench::SimBenchOptions::new(quick, exe);
            opts.config_file = cli.config.clone();
            let bench = morph::bench::run_sim(&cfg, &opts, &|stage| {
                if !json {
                    eprintln!("measuring {stage}...");
                }
            })?;
            if json {
                println!("{}", serde_json::to_string_pretty(&bench)?);
            } else {
                print!("{}", bench.table());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Sim(SimCommand::Export {
            out,
            format,
            frames,
            seed,
            arms,
            topic,
        }) => {
            let scene = morph::bench::full_scene(&cfg);
            let truth = morph::sim::export::export(&scene, &out, format, frames, seed, arms, &topic)?;
            println!(
                "{}: {} frames, {} arm(s), truth in truth.json",
                out.display(),
                truth.frames,
                truth.bases.len()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Observe {
            source,
            topic,
            connect,
            listen,
            frames,
            timeout,
            camera_pose,
            json,
        } => {
            let pose = camera_pose.as_deref().map(parse_pose).transpose()?;
            let text = source.to_string_lossy();
            let source = match text.strip_prefix("zenoh:") {
                #[cfg(feature = "zenoh")]
                Some(key) => morph::observe::Source::Zenoh {
                    key: key.to_string(),
                    config: morph::sensor::live::LiveConfig { connect, listen },
                    frames,
                    timeout: std::time::Duration::from_secs_f64(timeout.max(0.0)),
                },
                #[cfg(not(feature = "zenoh"))]
                Some(_) => anyhow::bail!("this build has no zenoh support (cargo feature `zenoh`)"),
                None => {
                    let _ = (connect, listen, frames, timeout);
                    morph::observe::Source::open(&source, &topic)?
                }
            };
            let report = morph::observe::observe(&cfg, &source, pose)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                println!(
                    "{} frames, {:.2} arms a frame, {:.2} ms median a frame",
                    report.frames, report.arms_per_frame, report.frame_ms_median
                );
                for t in &report.tracks {
                    println!(
                        "track {}: {} frames, base ({:.3}, {:.3}, {:.3}) m camera frame{}, {:.0} points, {} skeleton points",
                        t.id,
                        t.frames,
                        t.base_camera[0],
                        t.base_camera[1],
                        t.base_camera[2],
                        match t.base_world {
                            Some(w) => format!(" = ({:.3}, {:.3}, {:.3}) m world", w[0], w[1], w[2]),
                            None => String::new(),
                        } + if t.on_support { " on its support" } else { "" },
                        t.points_mean,
                        t.skeleton.len()
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval {
            corpus,
            estimators,
            models,
            limit,
            json,
            plots,
            outcomes,
        } => {
            let estimators =
                estimators.unwrap_or_else(|| morph::eval::DEFAULT_SPECS.iter().map(|s| s.to_string()).collect());
            let out = EvalOutputs { json, plots, outcomes };
            run_eval(&cfg, corpus, &estimators, models, limit, out)
        }
        #[cfg(feature = "learned")]
        Command::Train {
            model,
            corpus,
            out,
            epochs,
            steps,
            batch,
            seed,
            lr,
            checkpoint_every,
            resume,
            json,
        } => {
            use morph::estimation::learned::TrainOptions;
            let mut opts = TrainOptions::new(model, corpus, out);
            opts.epochs = epochs;
            opts.steps = steps;
            opts.batch = batch;
            opts.seed = seed;
            opts.lr = lr;
            opts.checkpoint_every = checkpoint_every;
            opts.resume = resume;
            opts.command = std::env::args().collect::<Vec<_>>().join(" ");
            let bar = progress_bar(0, "training");
            if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} (eta {eta})") {
                bar.set_style(style.progress_chars("=> "));
            }
            let report = morph::estimation::learned::train(&opts, &|p| {
                bar.set_length(p.total);
                bar.set_position(p.step);
                bar.set_message(format!("loss {:.4}", p.loss));
            })?;
            bar.finish_and_clear();
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                let v = &report.validation;
                println!(
                    "{}: {} model, {} steps ({:.1} epochs) in {:.0} s; train loss {}, validation loss {:.4}, count accuracy {:.1}% (MAE {:.2} links), link length MAE {} , total length MAE {:.3} m over {} sequences",
                    report.out.display(),
                    report.model,
                    report.steps,
                    report.epochs,
                    report.wall_s,
                    report.train_loss.map_or("-".into(), |l| format!("{l:.4}")),
                    v.loss,
                    100.0 * v.count_accuracy,
                    v.count_mae,
                    v.link_mae_m.map_or("-".into(), |m| format!("{m:.3} m")),
                    v.total_length_mae_m,
                    v.sequences
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(feature = "learned")]
        Command::Bench(BenchCommand::Train { json, steps }) => {
            let bench = morph::estimation::learned::bench::run(Default::default(), steps.max(1), &|which, i| {
                if !json {
                    eprintln!("{which} step {i}");
                }
            });
            if json {
                println!("{}", serde_json::to_string_pretty(&bench)?);
            } else {
                println!(
                    "LSTM 3 × 140, batch 64 × 100 frames, input 96, one training step (median of {}): burn nn::Lstm {:.3} s, FusedLstm through autodiff {:.3} s, FusedLstm with the hand-written backward {:.3} s ({:.1}× faster than stock)",
                    bench.steps, bench.stock_s, bench.fused_autodiff_s, bench.fused_s, bench.speedup
                );
                println!(
                    "streaming inference + belief, one frame: holistic {:.0} µs, pipeline {:.0} µs",
                    bench.infer_holistic_us, bench.infer_pipeline_us
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(BenchCommand::Estimate {
            json,
            frames,
            estimators,
            models,
            sequence_frames,
            settle_frames,
        }) => {
            let spec = estimators.unwrap_or_else(|| morph::eval::DEFAULT_ESTIMATOR.to_string());
            let bench =
                morph::bench::run_estimate(&cfg, frames, [sequence_frames, settle_frames], &spec, models.as_deref())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&bench)?);
            } else {
                print!("{}", bench.table());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(BenchCommand::Perception { json, frames, open3d }) => {
            let bench = if open3d {
                morph::bench::run_perception_vs_open3d(&cfg, frames)?
            } else {
                morph::bench::run_perception(&cfg, frames)?
            };
            if json {
                println!("{}", serde_json::to_string_pretty(&bench)?);
            } else {
                print!("{}", bench.table());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
