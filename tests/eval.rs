//! `morph eval`: replay fidelity, refusal of foreign corpora, the JSON report, plots, determinism.

use std::path::Path;
use std::process::Command;

use morph::config::{Config, MotionKind};
use morph::corpus::{self, GenerateOptions};
use morph::eval::{self, EvalOptions, Replayer};

fn make_corpus(cfg: &Config, out: &Path, sequences: u64, frames: u32, seed: u64) {
    let opts = GenerateOptions {
        out: out.to_path_buf(),
        sequences,
        frames,
        seed,
        motion: MotionKind::Paper,
        chains: None,
        clouds: false,
        shard_size: 4,
        jobs: Some(2),
    };
    corpus::generate(cfg, &opts, &|_| {}).unwrap();
}

fn specs(cfg: &Config) -> Vec<eval::EstimatorSpec> {
    let names = vec![
        eval::SKELETON_SPAN.to_string(),
        format!("{}+{}", eval::SKELETON_SPAN, eval::SKELETON_SPAN),
    ];
    eval::estimator_specs(&names, None, cfg).unwrap()
}

#[test]
fn replay_reproduces_recorded_joints_and_skeletons() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    make_corpus(&cfg, dir.path(), 4, 20, 7);
    let records = eval::read_sequences(dir.path(), None).unwrap();
    assert_eq!(records.len(), 4);
    let mut rp = Replayer::new(&cfg);
    for r in &records {
        let frames = rp.replay_all(&cfg, r).unwrap();
        assert_eq!(frames.len(), r.frames.len());
        for (f, rec) in frames.iter().zip(&r.frames) {
            assert_eq!(f.skeleton, rec.skeleton, "sequence {} frame {}", r.id, rec.frame);
            assert_eq!(f.truth.vertices.len(), r.link_count() + 1);
            // The support normal is a unit vector; the base stands on the plane.
            let n = f.support.normal;
            assert!(((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-9);
            let b = f.truth.vertices[0];
            let h = n[0] * b[0] + n[1] * b[1] + n[2] * b[2] + f.support.offset;
            assert!(h.abs() < 1e-6, "base is {h} m off the support plane");
            assert_eq!(f.points.len() as u32, rec.link_points.iter().sum::<u32>());
        }
    }
}

#[test]
fn corpus_from_another_configuration_is_refused_naming_the_sequence() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    make_corpus(&cfg, dir.path(), 2, 15, 3);
    let mut other = cfg.clone();
    other.motion.speed_deg_s = [cfg.motion.speed_deg_s[0] * 2.0, cfg.motion.speed_deg_s[1] * 2.0];
    let e = eval::evaluate(
        &other,
        &EvalOptions {
            corpus: dir.path().to_path_buf(),
            limit: None,
        },
        &specs(&other),
        &|_| {},
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("sequence 0 frame"), "{msg}");
}

const REQUIRED: &[&str] = &[
    "link_count_accuracy",
    "per_count_accuracy",
    "mean_link_count_error",
    "total_length_error_median_m",
    "link_length_error_median_m",
    "frames_to_confident_median",
    "ece",
    "observable_accuracy",
];

#[test]
fn json_report_has_every_key_plots_are_svg_and_runs_are_deterministic() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    make_corpus(&cfg, dir.path(), 12, 30, 11);
    let plots = tempfile::tempdir().unwrap();
    let run = |limit: Option<usize>, plots: Option<&Path>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_morph"));
        c.arg("eval")
            .arg("--corpus")
            .arg(dir.path())
            .arg("--estimators")
            .arg("skeleton-span,skeleton-span+skeleton-span")
            .arg("--json");
        if let Some(l) = limit {
            c.arg("--limit").arg(l.to_string());
        }
        if let Some(p) = plots {
            c.arg("--plots").arg(p);
        }
        let out = c.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    };
    let a = run(None, Some(plots.path()));
    let v: serde_json::Value = serde_json::from_str(&a).unwrap();
    assert_eq!(v["corpus"]["sequences"], 12);
    assert_eq!(v["corpus"]["seed"], 11);
    for name in ["skeleton-span", "skeleton-span+skeleton-span"] {
        let m = &v[name];
        for k in REQUIRED {
            assert!(m.get(k).is_some(), "{name} lacks {k}");
        }
        let acc = m["link_count_accuracy"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&acc));
        assert_eq!(m["sequences"], 12);
        // The least-motion and the least-visible bins each partition the observable
        // sequences (every joint of the default draw is revolute) and their right answers
        // add up to observable_accuracy.
        let observable = m["observable_fraction"].as_f64().unwrap() * 12.0;
        assert!(observable > 0.0, "no observable sequence to bin");
        for key in [
            "observable_accuracy_by_least_motion",
            "observable_accuracy_by_least_visible",
        ] {
            let bins = m[key].as_array().unwrap();
            let (mut n, mut right) = (0.0, 0.0);
            for b in bins {
                let k = b["sequences"].as_f64().unwrap();
                n += k;
                right += k * b["accuracy"].as_f64().unwrap_or(0.0);
                assert_eq!(b["accuracy"].is_null(), k == 0.0, "{key}: {b}");
            }
            assert!(
                (n - observable).abs() < 1e-9,
                "{key}: {n} binned of {observable} observable"
            );
            assert!((right - observable * m["observable_accuracy"].as_f64().unwrap()).abs() < 1e-9);
        }
        let bins = m["observable_accuracy_by_least_motion"].as_array().unwrap();
        assert!(
            bins.iter().filter(|b| b["sequences"].as_f64() > Some(0.0)).count() > 1,
            "{bins:?}"
        );
        // In view throughout and turning: within the last least-visible bin (visible in
        // every frame) and within the least-motion bins from 5° up.
        let moving = m["observable_accuracy_in_view_and_moving"]["sequences"]
            .as_f64()
            .unwrap();
        let view = m["observable_accuracy_by_least_visible"].as_array().unwrap();
        let throughout = view.last().unwrap()["sequences"].as_f64().unwrap();
        assert!(view.last().unwrap()["to_share"].is_null() && view[0]["from_share"] == 0.0);
        let turning: f64 = bins[1..].iter().map(|b| b["sequences"].as_f64().unwrap()).sum();
        assert!(
            moving <= throughout.min(turning),
            "{moving} of {throughout} and {turning}"
        );
    }
    assert!(!a.contains("NaN"));
    assert_eq!(a, run(None, None), "two runs, two reports");
    let limited: serde_json::Value = serde_json::from_str(&run(Some(5), None)).unwrap();
    assert_eq!(limited["corpus"]["sequences"], 5);

    let files: Vec<_> = std::fs::read_dir(plots.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 6, "three plots per spec: {files:?}");
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        assert!(
            text.starts_with("<svg") && text.trim_end().ends_with("</svg>"),
            "{}",
            f.display()
        );
    }
}

#[test]
fn library_report_matches_sequence_order_and_table_names_each_spec() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    make_corpus(&cfg, dir.path(), 6, 12, 5);
    let opts = EvalOptions {
        corpus: dir.path().to_path_buf(),
        limit: None,
    };
    let r = eval::evaluate(&cfg, &opts, &specs(&cfg), &|_| {}).unwrap();
    let ids: Vec<u64> = r.outcomes["skeleton-span"].iter().map(|o| o.id).collect();
    assert_eq!(ids, (0..6).collect::<Vec<_>>());
    for o in &r.outcomes["skeleton-span"] {
        assert_eq!(o.p_true.len(), 12);
        assert!(o.p_true.iter().all(|p| (0.0..=1.0).contains(p)));
    }
    let t = r.table();
    assert!(t.contains("skeleton-span+skeleton-span"), "{t}");
    assert!(eval::estimator_specs(&["nonesuch".into()], None, &cfg).is_err());
}

#[test]
fn outcomes_file_lists_every_sequence_beside_its_truth_and_agrees_with_the_report() {
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    make_corpus(&cfg, dir.path(), 8, 20, 23);
    let out = tempfile::tempdir().unwrap();
    let run = |file: &Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_morph"))
            .arg("eval")
            .arg("--corpus")
            .arg(dir.path())
            .arg("--estimators")
            .arg("skeleton-span,skeleton-span+skeleton-span")
            .arg("--json")
            .arg("--outcomes")
            .arg(file)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let text = std::fs::read_to_string(file).unwrap();
        (report, text)
    };
    let (a, b) = (out.path().join("a.json"), out.path().join("b.json"));
    let (report, text) = run(&a);
    let doc = eval::outcomes::OutcomesDocument::from_json(&text).unwrap();
    assert_eq!(doc.corpus_seed, 23);
    assert_eq!(doc.specs, ["skeleton-span", "skeleton-span+skeleton-span"]);
    let records = eval::read_sequences(dir.path(), None).unwrap();
    assert_eq!(doc.sequences.len(), records.len());
    for (row, rec) in doc.sequences.iter().zip(&records) {
        assert_eq!(row.id, rec.id);
        assert_eq!(row.true_count as usize, rec.link_count());
        assert_eq!(row.true_lengths_m.len(), rec.link_count());
        for e in &row.estimates {
            assert!((2..=6).contains(&e.map_count), "{e:?}");
            assert!(
                (0.0..=1.0).contains(&e.p_true) && e.p_true <= e.map_probability + 1e-12,
                "{e:?}"
            );
        }
    }
    // Each column is its own spec's: the library's outcomes, run in-process, agree row by
    // row, and the two specs (one estimator fused once or twice) differ somewhere.
    let opts = EvalOptions {
        corpus: dir.path().to_path_buf(),
        limit: None,
    };
    let lib = eval::evaluate(&cfg, &opts, &specs(&cfg), &|_| {}).unwrap();
    for (k, name) in doc.specs.iter().enumerate() {
        for (row, o) in doc.sequences.iter().zip(&lib.outcomes[name.as_str()]) {
            assert_eq!(row.estimates[k].map_probability, o.belief.map_count().1, "{name}");
            assert_eq!(Some(row.estimates[k].p_true), o.p_true.last().copied(), "{name}");
            assert_eq!(row.estimates[k].posterior, o.belief.posterior, "{name}");
            assert_eq!(row.estimates[k].min_links, 2, "{name}");
        }
    }
    // A weight is a tempering exponent: one estimator at weight 2 believes what it believes
    // fused with itself.
    let doubled = eval::estimator_specs(&["skeleton-span^2".into()], None, &cfg).unwrap();
    let lib2 = eval::evaluate(&cfg, &opts, &doubled, &|_| {}).unwrap();
    for (row, o) in doc.sequences.iter().zip(&lib2.outcomes["skeleton-span^2"]) {
        for (a, b) in row.estimates[1].posterior.iter().zip(&o.belief.posterior) {
            assert!(
                (a - b).abs() < 1e-12,
                "{:?} against {:?}",
                row.estimates[1].posterior,
                o.belief.posterior
            );
        }
    }
    assert!(
        doc.sequences
            .iter()
            .any(|r| r.estimates[0].map_probability != r.estimates[1].map_probability)
    );
    // The rows add up to the report's accuracy, spec by spec.
    for (k, name) in doc.specs.iter().enumerate() {
        let right = doc
            .sequences
            .iter()
            .filter(|r| r.estimates[k].map_count == r.true_count)
            .count();
        let acc = report[name.as_str()]["link_count_accuracy"].as_f64().unwrap();
        assert!(
            (right as f64 / doc.sequences.len() as f64 - acc).abs() < 1e-12,
            "{name}"
        );
    }
    // A path that cannot be written is refused before the evaluation runs, naming it.
    let missing = out.path().join("no-such-dir").join("x.json");
    for (path, says) in [
        (&missing, "its directory does not exist"),
        (&out.path().to_path_buf(), "is a directory"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_morph"))
            .args(["eval", "--estimators", "skeleton-span", "--corpus"])
            .arg(dir.path())
            .arg("--outcomes")
            .arg(path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says) && err.contains(&*path.to_string_lossy()),
            "{err}"
        );
    }
    // Written whole (no temporary left beside it) and the same on a second run.
    let (_, again) = run(&b);
    assert_eq!(text, again);
    let names: Vec<_> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}
