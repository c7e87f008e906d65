//! The Open3D baseline: the benchmark's clouds are written as PCD and read back intact, and,
//! where Open3D is installed, the baseline script runs on them and reports sane figures.

use std::process::Command;

use morph::baseline::{bench_cloud_path, run_open3d, write_bench_clouds};
use morph::sensor::formats;

fn open3d_available() -> Result<(), String> {
    match Command::new("python3").args(["-c", "import open3d, sklearn"]).output() {
        Ok(out) if out.status.success() => Ok(()),
        Ok(out) => Err(String::from_utf8_lossy(&out.stderr)
            .trim()
            .lines()
            .last()
            .unwrap_or("")
            .to_string()),
        Err(e) => Err(format!("python3 could not be run: {e}")),
    }
}

#[test]
fn bench_clouds_round_trip_and_open3d_reports_sane_figures() {
    let dir = tempfile::tempdir().unwrap();
    write_bench_clouds(&morph::config::Config::default(), dir.path(), 3).unwrap();

    let mut names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["frame-00000.pcd", "frame-00001.pcd", "frame-00002.pcd"]);

    for i in 0..3 {
        let cloud = formats::read_file(&bench_cloud_path(dir.path(), i)).unwrap();
        // Organized Kinect v2 frames with NaN holes and a source per point.
        assert!(cloud.height > 1, "frame {i} is not organized");
        assert_eq!(cloud.points.len(), cloud.width * cloud.height);
        assert_eq!(cloud.sources.len(), cloud.points.len());
        let valid = cloud.valid_count();
        assert!(
            valid > 50_000 && valid < cloud.points.len(),
            "frame {i}: {valid} valid points"
        );
        assert!(cloud.sources.iter().any(|s| s.is_arm()), "frame {i} has no arm points");
        assert!(
            cloud.sources.iter().any(|s| !s.is_arm() && s.0 != 0),
            "frame {i} has no scene points"
        );
    }

    if let Err(why) = open3d_available() {
        eprintln!(
            "skipping the Open3D part: `python3 -c \"import open3d, sklearn\"` failed ({why}); run scripts/install-open3d.sh"
        );
        return;
    }
    let fig = run_open3d(dir.path()).unwrap();
    assert_eq!(fig.tool, "open3d");
    assert!(!fig.version.is_empty());
    assert_eq!(fig.frames, 3);
    assert!(
        fig.frame_ms_median > 0.0 && fig.frame_ms_p90 >= fig.frame_ms_median,
        "{fig:?}"
    );
    let st = &fig.stages_ms_median;
    for (name, ms) in [
        ("segment_plane_1", st.segment_plane_1),
        ("segment_plane_2", st.segment_plane_2),
        ("cluster_dbscan", st.cluster_dbscan),
        ("kmeans", st.kmeans),
    ] {
        assert!(ms > 0.0 && ms < fig.frame_ms_p90, "stage {name}: {ms} ms; {fig:?}");
    }
    for (name, v) in [
        ("arm_recall", fig.arm_recall),
        ("clutter_rejection", fig.clutter_rejection),
    ] {
        let v = v.unwrap_or_else(|| panic!("{name} missing though the clouds carry labels: {fig:?}"));
        assert!((0.0..=1.0).contains(&v), "{name} = {v}");
    }
}

#[test]
fn run_open3d_names_the_problem_when_there_are_no_clouds() {
    if open3d_available().is_err() {
        eprintln!("skipping: Open3D is not installed");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let err = run_open3d(dir.path()).unwrap_err().to_string();
    assert!(err.contains("no .pcd files"), "{err}");
}
