//! Perception on simulated scenes whose truth is known: segmentation, tracking, bases.

use std::collections::BTreeMap;

use morph::bench::full_scene_config;
use morph::config::Config;
use morph::perception::{Segmenter, Tracker};
use morph::sensor::DepthCamera;
use morph::sim::{ArmsSim, Renderer};

fn renderer(camera: &DepthCamera) -> Renderer {
    Renderer::new(camera.intrinsics)
}

/// Segmentation and a world-frame tracker for `camera`.
fn perception(cfg: &Config, camera: &DepthCamera) -> (Segmenter, Tracker) {
    let seg = Segmenter::new(cfg.segmentation.clone(), camera);
    let tracker = Tracker::new(
        cfg.tracking.clone(),
        cfg.skeleton.clone(),
        Some(camera.world_from_camera),
    );
    (seg, tracker)
}

#[test]
fn two_arms_in_one_view_keep_stable_ids_and_true_bases() {
    let mut cfg = full_scene_config();
    cfg.chain.link_count = [2, 4];
    cfg.chain.link_length_m = [0.15, 0.35];
    // Scenes where both arms are in full view; seeds 0, 3 and 4 of this draw hide most of
    // the far arm behind the near one (see the issue notes).
    for seed in [1u64, 2] {
        let mut sim = ArmsSim::new(&cfg, seed, 2, 1.2);
        let camera = sim.camera.clone();
        let bases: Vec<[f64; 3]> = sim.chains.iter().map(|c| c.base.translation.vector.into()).collect();
        let mut r = renderer(&camera);
        let (mut seg, mut tracker) = perception(&cfg, &camera);
        let mut arm_of_track: BTreeMap<u32, usize> = BTreeMap::new();
        let mut both_seen = 0;
        let frames = 40;
        for frame in 0..frames {
            let f = sim.step(&mut r);
            let out = seg.segment(f.cloud).unwrap();
            let arms = tracker.update(&out, f.cloud);
            if arms.len() == 2 {
                both_seen += 1;
            }
            for a in &arms {
                let w = a.base_world.expect("camera pose given");
                let (k, d) = bases
                    .iter()
                    .enumerate()
                    .map(|(k, b)| {
                        (
                            k,
                            ((w[0] - b[0]).powi(2) + (w[1] - b[1]).powi(2) + (w[2] - b[2]).powi(2)).sqrt(),
                        )
                    })
                    .min_by(|x, y| x.1.total_cmp(&y.1))
                    .unwrap();
                assert!(
                    d < 0.08,
                    "seed {seed} frame {frame}: track {} base {d:.3} m from the nearest true base",
                    a.track
                );
                assert!(a.on_support);
                assert!(a.skeleton.points.len() >= cfg.skeleton.k_min);
                let known = *arm_of_track.entry(a.track).or_insert(k);
                assert_eq!(known, k, "seed {seed}: track {} switched arms", a.track);
            }
        }
        assert_eq!(arm_of_track.len(), 2, "seed {seed}: tracks {arm_of_track:?}");
        assert!(
            both_seen >= frames * 9 / 10,
            "seed {seed}: both arms seen in {both_seen}/{frames} frames"
        );
    }
}

#[test]
fn a_lone_arm_gets_one_track_standing_on_the_table() {
    let cfg = full_scene_config();
    let mut sim = ArmsSim::new(&cfg, 11, 1, 0.0);
    let camera = sim.camera.clone();
    let mut r = renderer(&camera);
    let (mut seg, mut tracker) = perception(&cfg, &camera);
    let mut ids = std::collections::BTreeSet::new();
    for _ in 0..30 {
        let f = sim.step(&mut r);
        let out = seg.segment(f.cloud).unwrap();
        for a in tracker.update(&out, f.cloud) {
            ids.insert(a.track);
            let w = a.base_world.unwrap();
            assert!(w[0].hypot(w[1]) < 0.05 && w[2].abs() < 0.03, "base at {w:?}");
        }
    }
    assert_eq!(ids.len(), 1, "{ids:?}");
}

#[test]
fn every_export_format_observes_the_same_arms() {
    use morph::sim::export::{ExportFormat, export};
    let cfg = full_scene_config();
    let dir = tempfile::tempdir().unwrap();
    let mut reports = Vec::new();
    for (k, format) in [
        ExportFormat::Pcd,
        ExportFormat::PcdAscii,
        ExportFormat::Ply,
        ExportFormat::PlyBe,
        ExportFormat::PlyAscii,
        ExportFormat::Cdr,
        ExportFormat::Mcap,
    ]
    .into_iter()
    .enumerate()
    {
        let out = dir.path().join(format!("f{k}"));
        let truth = export(&cfg, &out, format, 4, 2, 2, "/camera/depth/points").unwrap();
        assert_eq!(truth.bases.len(), 2);
        let path = if format == ExportFormat::Mcap {
            out.join("frames.mcap")
        } else {
            out.clone()
        };
        let source = morph::observe::Source::open(&path, "/camera/depth/points").unwrap();
        let r = morph::observe::observe(&cfg, &source, None).unwrap();
        assert_eq!(r.frames, 4, "{format:?}");
        reports.push(
            r.tracks
                .iter()
                .map(|t| (t.id, t.frames, t.base_camera, t.skeleton.clone()))
                .collect::<Vec<_>>(),
        );
    }
    assert!(reports[0].len() >= 2, "both arms tracked: {:?}", reports[0]);
    for (k, r) in reports.iter().enumerate() {
        assert_eq!(r, &reports[0], "format {k} saw something else");
    }
    // A wrong topic names the topics the bag has.
    let e = morph::observe::Source::open(&dir.path().join("f6/frames.mcap"), "/nope")
        .unwrap()
        .frames()
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nope") && e.contains("/camera/depth/points"), "{e}");
}

#[test]
fn observe_names_bad_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let e = morph::observe::Source::open(dir.path(), "/t").unwrap_err().to_string();
    assert!(e.contains("no .pcd, .ply or .cdr files"), "{e}");
    let bad = dir.path().join("broken.pcd");
    std::fs::write(&bad, b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y\n").unwrap();
    let e = morph::observe::Source::open(dir.path(), "/t")
        .unwrap()
        .frames()
        .unwrap_err()
        .to_string();
    assert!(e.contains("broken.pcd"), "{e}");
    let cdr = dir.path().join("x.cdr");
    std::fs::write(&cdr, [0u8, 1, 0, 0, 9]).unwrap();
    let e = morph::observe::Source::open(&cdr, "/t")
        .unwrap()
        .frames()
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.cdr"), "{e}");
}

#[test]
fn segmentation_meets_its_figures_on_seeded_scenes() {
    // The same measurement as `morph bench perception`, on 30 frames of 6 scenes.
    let b = morph::bench::run_perception(&Config::default(), 30).unwrap();
    assert!(b.arm_recall >= 0.99, "arm recall {}", b.arm_recall);
    assert!(b.clutter_rejection >= 0.99, "clutter rejection {}", b.clutter_rejection);
}

#[test]
fn the_benchmarks_render_the_configuration_they_are_given() {
    // `morph --config F bench perception` (and `bench sim`) must measure F's camera, not the
    // default's: the same field of view at half the resolution has a quarter of the pixels.
    let mut half = Config::default();
    let c = &mut half.camera;
    (c.width, c.height) = (c.width / 2, c.height / 2);
    (c.fx, c.fy, c.cx, c.cy) = (c.fx / 2.0, c.fy / 2.0, c.cx / 2.0, c.cy / 2.0);
    let points = |cfg: &Config| {
        let b = morph::bench::run_perception(cfg, 5).unwrap();
        let (_, full) = morph::bench::time_full_frames(cfg, 5).unwrap();
        (b.points_median, full.iter().sum::<f64>() / full.len() as f64)
    };
    let (default_bench, default_full) = points(&Config::default());
    let (half_bench, half_full) = points(&half);
    for (what, d, h) in [
        ("perception", default_bench, half_bench),
        ("full frames", default_full, half_full),
    ] {
        assert!(d > 1000.0, "{what}: {d} points at the default resolution");
        assert!(
            h > 0.15 * d && h < 0.35 * d,
            "{what}: {h} points at half resolution against {d}"
        );
    }
}

#[test]
fn the_cli_exports_a_scene_and_observes_its_base_in_the_world() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    let morph = env!("CARGO_BIN_EXE_morph");
    let status = std::process::Command::new(morph)
        .args(["sim", "export", "--frames", "6", "--seed", "11", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let run = std::process::Command::new(morph)
        .arg("observe")
        .arg(&out)
        .arg("--camera-pose")
        .arg(out.join("truth.json"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let tracks = report["tracks"].as_array().unwrap();
    assert_eq!(tracks.len(), 1, "{report}");
    let w: Vec<f64> = tracks[0]["base_world"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        w[0].hypot(w[1]) < 0.03 && w[2].abs() < 0.01,
        "base at {w:?}, truth at the origin"
    );
    let bad = std::process::Command::new(morph)
        .arg("observe")
        .arg(&out)
        .args(["--camera-pose", "1,2,3"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected 7 numbers"));
}
