//! Criterion benches for the geometric estimator's hot paths: the neighbour graph its
//! geodesic walk runs over. (`morph bench estimate` times the whole frame.)

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use morph::config::{Config, MotionKind};
use morph::corpus::generate::sequence_seed;
use morph::sim::{Renderer, SequenceSetup, SequenceSim};

/// Arm clouds of a few seeded sequences, thinned to the estimator's `max_points` as its
/// per-frame fit thins them.
fn arm_clouds(cfg: &Config) -> Vec<Vec<[f32; 3]>> {
    let mut clouds = Vec::new();
    for s in 0..4 {
        let setup = SequenceSetup::draw(cfg, sequence_seed(11, s), None, MotionKind::Paper).expect("setup");
        let mut r = Renderer::new(setup.camera.intrinsics);
        let mut sim = SequenceSim::new(cfg, setup, s);
        for _ in 0..25 {
            let all: Vec<[f32; 3]> = sim.step(&mut r).frame.arm_points().collect();
            let stride = all.len().div_ceil(cfg.geometric.max_points).max(1);
            clouds.push(all.into_iter().step_by(stride).collect());
        }
    }
    clouds
}

fn neighbour_graph(c: &mut Criterion) {
    let cfg = Config::default();
    let clouds = arm_clouds(&cfg);
    let g = &cfg.geometric;
    let mut i = 0;
    c.bench_function("neighbour_graph", |b| {
        b.iter(|| {
            i = (i + 1) % clouds.len();
            black_box(morph::spatial::radius_knn(&clouds[i], g.neighbours, g.max_edge_m).len())
        })
    });
}

criterion_group!(benches, neighbour_graph);
criterion_main!(benches);
