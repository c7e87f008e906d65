//! The baseline beside `morph bench perception`: the same full-scene clouds run through the
//! tools a user would otherwise pick (Open3D's `segment_plane` twice, `cluster_dbscan`, then
//! k-means on the arm cluster), by `scripts/open3d_baseline.py`.
//!
//! [`write_bench_clouds`] renders the frames [`crate::bench::run_perception`] measures and
//! writes them as binary PCD; [`run_open3d`] runs the script on such a directory and parses
//! the one JSON object it prints. Open3D is installed by `scripts/install-open3d.sh`.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use crate::bench::full_scene;
use crate::config::{Config, MotionKind};
use crate::corpus::generate::sequence_seed;
use crate::error::{Error, Result};
use crate::sensor::DepthCamera;
use crate::sensor::formats::{PcdEncoding, pcd};
use crate::sim::{Renderer, SequenceSetup, SequenceSim};

/// Median time of each stage of the Open3D pipeline, ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Open3dStages {
    /// Dropping the NaN pixels of the organized cloud and building the Open3D cloud.
    #[serde(default)]
    pub remove_nans: Option<f64>,
    /// First `segment_plane(0.01, 3, 1000)` and removal of its inliers.
    pub segment_plane_1: f64,
    /// Second `segment_plane` on the rest and removal of its inliers.
    pub segment_plane_2: f64,
    /// `cluster_dbscan(0.03, 10)` and the choice of the largest cluster as the arm.
    pub cluster_dbscan: f64,
    /// k-means, k = 12, on the arm cluster.
    pub kmeans: f64,
}

/// What `scripts/open3d_baseline.py` reports, field for field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Open3dFigures {
    /// Always "open3d".
    pub tool: String,
    /// Open3D's version string.
    pub version: String,
    /// Clouds measured.
    pub frames: usize,
    /// Median process CPU time of the pipeline on one cloud, ms: less exposed than
    /// `frame_ms_median` to other load on the machine.
    #[serde(default)]
    pub frame_cpu_ms_median: Option<f64>,
    /// Median valid points per cloud.
    #[serde(default)]
    pub points_median: Option<f64>,
    /// Median time of the whole pipeline on one cloud, one thread, ms.
    pub frame_ms_median: f64,
    /// 90th percentile of the same, ms.
    pub frame_ms_p90: f64,
    /// Median of each stage, ms.
    pub stages_ms_median: Open3dStages,
    /// Median points in the cluster taken as the arm.
    #[serde(default)]
    pub arm_cluster_points_median: Option<f64>,
    /// The k-means implementation and its settings.
    #[serde(default)]
    pub kmeans: Option<String>,
    /// Process CPU time over wall time during the pipeline: about 1 on one thread.
    #[serde(default)]
    pub cpu_over_wall: Option<f64>,
    /// Arm points inside the chosen cluster / all arm points (when the clouds carry labels).
    #[serde(default)]
    pub arm_recall: Option<f64>,
    /// Other points outside the chosen cluster / all other points (when labelled).
    #[serde(default)]
    pub clutter_rejection: Option<f64>,
    /// Fraction of clouds whose largest cluster is mostly arm points (when labelled).
    #[serde(default)]
    pub arm_cluster_mostly_arm_fraction: Option<f64>,
}

/// Frames per sequence setup, as [`crate::bench::run_perception`] steps them.
const FRAMES_PER_SETUP: usize = 5;

/// The baseline script, in the source tree.
pub fn open3d_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/open3d_baseline.py")
}

/// Runs `python3 scripts/open3d_baseline.py DIR` and parses the figures it prints.
pub fn run_open3d(pcd_dir: &Path) -> Result<Open3dFigures> {
    let script = open3d_script();
    if !script.is_file() {
        return Err(Error::Baseline(format!("script {} not found", script.display())));
    }
    let out = Command::new("python3")
        .arg(&script)
        .arg(pcd_dir)
        .output()
        .map_err(|e| Error::Baseline(format!("could not run python3 {}: {e}", script.display())))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        return Err(Error::Baseline(format!(
            "{} on {} failed ({}): {}",
            script.display(),
            pcd_dir.display(),
            out.status,
            stderr.trim()
        )));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.trim()).map_err(|e| {
        let head: String = stdout.chars().take(300).collect();
        Error::Baseline(format!("{} printed no valid figures ({e}): {head}", script.display()))
    })
}

/// The path of frame `i` in a directory written by [`write_bench_clouds`].
pub fn bench_cloud_path(dir: &Path, i: usize) -> PathBuf {
    dir.join(format!("frame-{i:05}.pcd"))
}

/// Renders the first `frames` full-scene frames that [`crate::bench::run_perception`]
/// measures (same configuration, seeds and stepping) and writes each organized cloud, with
/// its per-point sources as `label`, to `dir/frame-00000.pcd` and on, as binary PCD.
pub fn write_bench_clouds(cfg: &Config, dir: &Path, frames: usize) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let cfg = full_scene(cfg);
    let intr = DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics;
    let mut renderer = Renderer::new(intr);
    let mut written = 0usize;
    let mut s = 0u64;
    while written < frames {
        let setup = SequenceSetup::draw(&cfg, sequence_seed(77, s), None, MotionKind::Paper)?;
        let mut sim = SequenceSim::new(&cfg, setup, s);
        s += 1;
        for _ in 0..FRAMES_PER_SETUP.min(frames - written) {
            let f = sim.step(&mut renderer);
            let path = bench_cloud_path(dir, written);
            std::fs::write(&path, pcd::write(f.frame.cloud, PcdEncoding::Binary)).map_err(|e| Error::io(&path, e))?;
            written += 1;
        }
    }
    Ok(())
}
