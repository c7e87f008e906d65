//! The corpus on disk: determinism, round trips, bad input, chains files, resuming.

use std::path::{Path, PathBuf};
use std::process::Command;

use morph::config::{Config, MotionKind};
use morph::corpus::schema::{BlobRecord, ObservabilityRecord, RectRecord, SceneRecord, SequenceRecord};
use morph::corpus::{self, ChainsFile, GenerateOptions, decode_shard, encode_shard, read_shard, shard_paths};

fn opts(out: &Path, sequences: u64) -> GenerateOptions {
    GenerateOptions {
        out: out.to_path_buf(),
        sequences,
        frames: 12,
        seed: 42,
        motion: MotionKind::Paper,
        chains: None,
        clouds: false,
        shard_size: 3,
        jobs: Some(2),
    }
}

/// Every file of a corpus directory, by name, with its bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

fn morph() -> Command {
    Command::new(env!("CARGO_BIN_EXE_morph"))
}

#[test]
fn same_seed_gives_byte_identical_shards_whatever_the_thread_count() {
    let cfg = Config::default();
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    corpus::generate(&cfg, &opts(a.path(), 10), &|_| {}).unwrap();
    corpus::generate(
        &cfg,
        &GenerateOptions {
            jobs: Some(1),
            ..opts(b.path(), 10)
        },
        &|_| {},
    )
    .unwrap();
    let fa = files(a.path());
    assert_eq!(fa.len(), 5, "manifest + 4 shards");
    assert_eq!(fa, files(b.path()));
    corpus::generate(
        &cfg,
        &GenerateOptions {
            seed: 43,
            ..opts(c.path(), 10)
        },
        &|_| {},
    )
    .unwrap();
    assert_ne!(fa[1], files(c.path())[1], "another seed, another corpus");
}

#[test]
fn shards_round_trip_through_cbor_with_clouds() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    let o = GenerateOptions {
        clouds: true,
        ..opts(dir.path(), 2)
    };
    corpus::generate(&cfg, &o, &|_| {}).unwrap();
    let path = &shard_paths(dir.path()).unwrap()[0];
    let shard = read_shard(path).unwrap();
    assert_eq!(shard.sequences.len(), 2);
    let f = &shard.sequences[0].frames[3];
    let cloud = f.cloud.as_ref().expect("clouds requested");
    assert!(cloud.points.len() > 12 * 100, "a frame's cloud has points");
    assert_eq!(cloud.points.len() / 12, cloud.sources.len() / 2);
    assert!(!f.skeleton.is_empty());
    let bytes = encode_shard(&shard);
    assert_eq!(bytes, std::fs::read(path).unwrap(), "re-encoding is byte-identical");
    assert_eq!(decode_shard(&bytes).unwrap(), shard);
    // The recorded chain re-renders: its setup is valid and its FK matches the vertices.
    let seq = &shard.sequences[1];
    let setup = seq.setup().unwrap();
    let pose = setup.chain.forward(&seq.frames[5].joint_positions);
    for (v, r) in pose.vertices.iter().zip(&seq.frames[5].vertices) {
        assert!((v.coords.cast::<f32>() - nalgebra::Vector3::from(*r)).norm() < 1e-5);
    }
}

#[test]
fn garbage_and_truncated_shards_are_reported_by_name() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    corpus::generate(&cfg, &opts(dir.path(), 9), &|_| {}).unwrap();
    let paths = shard_paths(dir.path()).unwrap();
    let bytes = std::fs::read(&paths[1]).unwrap();
    std::fs::write(&paths[1], &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(&paths[2], b"\xff\x00 this is not cbor").unwrap();

    for cut in [0, 1, 7, bytes.len() / 3, bytes.len() - 1] {
        let e = decode_shard(&bytes[..cut]).unwrap_err();
        assert!(e.contains("not a valid shard"), "{e}");
    }
    let mut trailing = bytes.clone();
    trailing.push(0);
    assert!(decode_shard(&trailing).unwrap_err().contains("trailing"));
    let e = read_shard(&paths[2]).unwrap_err().to_string();
    assert!(e.contains("shard-00002.cbor"), "{e}");

    let s = corpus::stats(dir.path()).unwrap();
    assert_eq!(s.corrupt.len(), 2);
    assert!(s.corrupt[0].ends_with("shard-00001.cbor") && s.corrupt[1].ends_with("shard-00002.cbor"));
    assert_eq!(s.sequences, 3, "the sound shard still counts");

    let out = morph()
        .args(["corpus", "stats", "--json"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "an unhealthy corpus exits 1");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["corrupt"].as_array().unwrap().len(), 2);
    assert_eq!(v["sequences"], 3);
}

#[test]
fn a_shard_with_inconsistent_contents_is_rejected() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    corpus::generate(&cfg, &opts(dir.path(), 3), &|_| {}).unwrap();
    let path = &shard_paths(dir.path()).unwrap()[0];
    let mut shard = read_shard(path).unwrap();
    shard.sequences[0].frames[2].joint_positions.push(0.0);
    let e = decode_shard(&encode_shard(&shard)).unwrap_err();
    assert!(e.contains("frame 2"), "{e}");
    let mut shard = read_shard(path).unwrap();
    shard.version = 99;
    assert!(decode_shard(&encode_shard(&shard)).unwrap_err().contains("version 99"));
    let mut shard = read_shard(path).unwrap();
    shard.sequences[1].chain.links[0].length_m = f64::NAN;
    assert!(decode_shard(&encode_shard(&shard)).unwrap_err().contains("link 0"));
    // A frame rate so low that replaying the motion would never finish a step.
    let mut shard = read_shard(path).unwrap();
    shard.sequences[0].camera.rate_hz = 0.001;
    let e = decode_shard(&encode_shard(&shard)).unwrap_err();
    assert!(e.contains("camera rate 0.001 Hz (must lie in [0.1, 10000])"), "{e}");
    let mut shard = read_shard(path).unwrap();
    shard.sequences[0].camera.range_m = [2.0, 1.0];
    assert!(
        decode_shard(&encode_shard(&shard))
            .unwrap_err()
            .contains("camera range")
    );
    // A scene the renderer could not draw: a table whose axes are not unit or not at
    // right angles, a wall of no extent, a blob of negative radius.
    let table = RectRecord {
        center: [0.0, 0.0, 0.0],
        e1: [1.0, 0.0, 0.0],
        e2: [0.0, 1.0, 0.0],
        half: [0.5, 0.4],
    };
    assert_eq!(table.check(), Ok(()));
    // Sequence `i` of the shard edited, and the error decoding it gives.
    let rejected = |i: usize, edit: &dyn Fn(&mut SequenceRecord)| {
        let mut shard = read_shard(path).unwrap();
        edit(&mut shard.sequences[i]);
        decode_shard(&encode_shard(&shard)).unwrap_err()
    };
    let bad_scene = |edit: &dyn Fn(&mut SceneRecord)| rejected(1, &|s| edit(&mut s.scene));
    let e = bad_scene(&|s| s.table = Some(RectRecord { e1: [0.0; 3], ..table }));
    assert!(
        e.contains("sequence 1: scene table: axis e1 [0.0, 0.0, 0.0] is not a unit vector"),
        "{e}"
    );
    let e = bad_scene(&|s| {
        s.table = Some(RectRecord {
            e2: [1.0, 0.0, 0.0],
            ..table
        })
    });
    assert!(
        e.contains("scene table: axes e1") && e.contains("not at right angles"),
        "{e}"
    );
    let e = bad_scene(&|s| {
        s.wall = Some(RectRecord {
            half: [0.5, 0.0],
            ..table
        })
    });
    assert!(
        e.contains("scene wall: half extents [0.5, 0.0] must be positive"),
        "{e}"
    );
    let e = bad_scene(&|s| {
        s.wall = Some(RectRecord {
            center: [f64::NAN, 0.0, 0.0],
            ..table
        })
    });
    assert!(
        e.contains("scene wall: a centre, axis or half extent is not finite"),
        "{e}"
    );
    let e = bad_scene(&|s| {
        s.clutter = vec![BlobRecord {
            center: [0.0, 0.0, 1.0],
            radius: -0.1,
        }]
    });
    assert!(e.contains("clutter blob 0") && e.contains("radius -0.1"), "{e}");
    let mut shard = read_shard(path).unwrap();
    shard.sequences[2].frames[4].vertices[1][2] = f32::NAN;
    let e = decode_shard(&encode_shard(&shard)).unwrap_err();
    assert!(e.contains("frame 4: a time, joint position, vertex"), "{e}");
    // Observability that the frames cannot back: seen in more frames than there are, or
    // observable though never seen, or a bend past a straight fold.
    let bad_flags = |edit: &dyn Fn(&mut ObservabilityRecord)| rejected(0, &|s| edit(&mut s.observability[0]));
    let frames = read_shard(path).unwrap().sequences[0].frames.len();
    let e = bad_flags(&|o| o.visible_frames = frames as u32 + 1);
    assert!(
        e.contains(&format!("joint 0 visible in {} of {frames} frames", frames + 1)),
        "{e}"
    );
    let e = bad_flags(&|o| (o.visible_frames, o.observable) = (0, true));
    assert!(
        e.contains("joint 0 visible in 0 of") && e.contains("observable: true"),
        "{e}"
    );
    let e = bad_flags(&|o| o.motion = f64::NAN);
    assert!(e.contains("motion NaN"), "{e}");
    let e = bad_flags(&|o| o.max_bend_rad = 4.0);
    assert!(e.contains("joint 0 largest bend 4 rad"), "{e}");
}

#[test]
fn stats_counts_table_one_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let status = morph()
        .args([
            "corpus",
            "generate",
            "--sequences",
            "20",
            "--frames",
            "10",
            "--shard-size",
            "6",
            "--json",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let report: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(report["shards"], 4);
    assert!(report["peak_rss_bytes"].as_u64().unwrap() > 0);
    let out = morph()
        .args(["corpus", "stats", "--json"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["sequences"], 20);
    assert_eq!(v["frames"], 200);
    assert_eq!(v["corrupt"].as_array().unwrap().len(), 0);
    let by: u64 = v["by_link_count"]
        .as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum();
    assert_eq!(by, 20);
    for k in v["by_link_count"].as_object().unwrap().keys() {
        assert!((2..=6).contains(&k.parse::<usize>().unwrap()), "key {k}");
    }
    let text = morph().args(["corpus", "stats"]).arg(dir.path()).output().unwrap();
    assert!(String::from_utf8_lossy(&text.stdout).contains("Number of video sequences"));
}

const CHAINS: &str = r#"
[[chain]]
name = "two-link"
links = [0.3, 0.45]
radius = 0.03

[[chain]]
name = "spatial"
links = [0.25, 0.5, 0.35, 0.12]
radius = [0.04, 0.035, 0.03, 0.02]

[[chain.joint]]
axis = [1.0, 0.0, 0.0]
limits = [-1.5, 1.5]

[[chain.joint]]
axis = [0.0, 1.0, 0.0]
limits = [-2.0, 2.0]

[[chain.joint]]
kind = "revolute"
axis = [0.0, 0.0, 1.0]
limits = [-3.0, 3.0]
"#;

#[test]
fn chains_file_reproduces_exactly_the_requested_chains() {
    let dir = tempfile::tempdir().unwrap();
    let chains_path = dir.path().join("chains.toml");
    std::fs::write(&chains_path, CHAINS).unwrap();
    let out = dir.path().join("corpus");
    let status = morph()
        .args(["corpus", "generate", "--sequences", "4", "--frames", "8", "--chains"])
        .arg(&chains_path)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let file = ChainsFile::read(&chains_path).unwrap();
    let mut seen = 0;
    for path in shard_paths(&out).unwrap() {
        for seq in read_shard(&path).unwrap().sequences {
            let spec = &file.chain[(seq.id % 2) as usize];
            let lengths: Vec<f64> = seq.chain.links.iter().map(|l| l.length_m).collect();
            assert_eq!(lengths, spec.links, "sequence {}", seq.id);
            let radii: Vec<f64> = seq.chain.links.iter().map(|l| l.radius_m).collect();
            match &spec.radius {
                corpus::chains_file::Radius::All(r) => assert!(radii.iter().all(|x| x == r)),
                corpus::chains_file::Radius::PerLink(r) => assert_eq!(&radii, r),
            }
            if !spec.joint.is_empty() {
                for (j, js) in seq.chain.joints.iter().zip(&spec.joint) {
                    assert_eq!(j.axis, js.axis);
                    assert_eq!(j.limits, js.limits);
                    assert_eq!(j.kind, js.kind);
                }
            } else {
                assert_eq!(seq.chain.joints.len(), 1);
            }
            seen += 1;
        }
    }
    assert_eq!(seen, 4);
}

#[test]
fn bad_chains_files_and_configs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[[chain]]\nlinks = [0.3, -0.2]\nradius = 0.03\n").unwrap();
    let e = ChainsFile::read(&bad).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("link 1"), "{e}");
    std::fs::write(&bad, "[[chain]]\nlinks = [0.3, 0.2]\nradius = [0.03]\n").unwrap();
    assert!(
        ChainsFile::read(&bad)
            .unwrap_err()
            .to_string()
            .contains("1 radii for 2 links")
    );
    std::fs::write(&bad, "[[chain]]\nlinks = [0.3, 0.2]\nradius = 0.03\nlinkz = 3\n").unwrap();
    assert!(ChainsFile::read(&bad).unwrap_err().to_string().contains("linkz"));

    let cfg = dir.path().join("cfg.toml");
    let text = morph::config::DEFAULT_TOML.replace("k_max = 20", "k_max = 2");
    std::fs::write(&cfg, text).unwrap();
    let out = morph()
        .arg("--config")
        .arg(&cfg)
        .args(["corpus", "generate", "--sequences", "1", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("skeleton.k_min") && err.contains("cfg.toml"), "{err}");
}

#[test]
fn resuming_after_lost_shards_and_stale_temps_gives_the_same_corpus() {
    let cfg = Config::default();
    let (full, part) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    corpus::generate(&cfg, &opts(full.path(), 14), &|_| {}).unwrap();
    corpus::generate(&cfg, &opts(part.path(), 14), &|_| {}).unwrap();
    // An interruption leaves some shards unwritten and a temporary file half-written, by
    // a writer that is gone (no process has the largest id).
    let paths = shard_paths(part.path()).unwrap();
    std::fs::remove_file(&paths[1]).unwrap();
    std::fs::remove_file(&paths[4]).unwrap();
    std::fs::write(part.path().join("shard-00004.cbor.4294967295.tmp"), b"half a shard").unwrap();
    let report = corpus::generate(&cfg, &opts(part.path(), 14), &|_| {}).unwrap();
    assert_eq!(
        (report.shards_written, report.shards_kept, report.temps_removed),
        (2, 3, 1)
    );
    assert_eq!(files(full.path()), files(part.path()));
    // Resuming with other parameters is refused, naming the difference.
    let e = corpus::generate(
        &cfg,
        &GenerateOptions {
            seed: 7,
            ..opts(part.path(), 14)
        },
        &|_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("seed 42 vs 7"), "{e}");
}

#[test]
fn resume_survives_full_precision_floats_and_bad_manifests_do_not_panic() {
    let mut cfg = Config::default();
    cfg.camera.fx = 385.668_291_941_494_43; // a value serde_json misreads without float_roundtrip
    let dir = tempfile::tempdir().unwrap();
    corpus::generate(&cfg, &opts(dir.path(), 4), &|_| {}).unwrap();
    let again = corpus::generate(&cfg, &opts(dir.path(), 4), &|_| {}).unwrap();
    assert_eq!(again.shards_written, 0);
    // A manifest promising shards of size 0 is rejected by name, not divided by.
    let path = dir.path().join(corpus::MANIFEST_FILE);
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("\"shard_size\": 3", "\"shard_size\": 0");
    std::fs::write(&path, text).unwrap();
    let e = corpus::Manifest::read(dir.path()).unwrap_err().to_string();
    assert!(e.contains("shards of 0"), "{e}");
    let s = corpus::stats(dir.path()).unwrap();
    assert!(!s.manifest && !s.is_healthy());
}

#[test]
fn killing_the_generator_and_rerunning_it_gives_the_same_corpus() {
    let full = tempfile::tempdir().unwrap();
    let part = tempfile::tempdir().unwrap();
    let args = |out: &PathBuf| {
        let mut c = morph();
        c.args([
            "corpus",
            "generate",
            "--sequences",
            "40",
            "--frames",
            "30",
            "--shard-size",
            "2",
            "--jobs",
            "1",
            "--out",
        ])
        .arg(out);
        c
    };
    let part_dir = part.path().join("c");
    let mut child = args(&part_dir).spawn().unwrap();
    // Kill it once some, but not all, shards are on disk.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let n = shard_paths(&part_dir).map(|p| p.len()).unwrap_or(0);
        if n >= 3 || std::time::Instant::now() > deadline {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = shard_paths(&part_dir).unwrap().len();
    assert!(before >= 3, "the generator never wrote a shard");
    let full_dir = full.path().join("c");
    assert!(args(&full_dir).status().unwrap().success());
    assert!(args(&part_dir).status().unwrap().success());
    assert_eq!(files(&full_dir), files(&part_dir));
    assert!(corpus::stats(&part_dir).unwrap().is_healthy());
}

#[test]
fn the_least_visible_share_is_the_least_seen_joints_frames_over_the_sequences() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    corpus::generate(&cfg, &opts(dir.path(), 1), &|_| {}).unwrap();
    let mut seq = read_shard(&shard_paths(dir.path()).unwrap()[0])
        .unwrap()
        .sequences
        .remove(0);
    let frames = seq.frames.len() as u32;
    assert_eq!(frames, 12);
    // The default draw has two links or more: at least one joint.
    let first = seq.observability[0];
    seq.observability = vec![first; 3];
    seq.observability[0].visible_frames = frames;
    seq.observability[1].visible_frames = 3;
    seq.observability[2].visible_frames = 6;
    assert_eq!(seq.least_visible_share(), Some(3.0 / 12.0));
    seq.observability[1].visible_frames = frames;
    assert_eq!(seq.least_visible_share(), Some(0.5));
    seq.observability.clear();
    assert_eq!(seq.least_visible_share(), None, "no joint");
    seq.observability = vec![first];
    seq.frames.clear();
    assert_eq!(seq.least_visible_share(), None, "no frame");
}
