//! Criterion benches of the geometric ground truth: the parry2d-f64 signed distance of the
//! 7-link paper arm against one convex polygon (forward kinematics included), and against
//! many small boxes.

use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::{paper_arm, paper_scene};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::time::Duration;

fn signed_distance(c: &mut Criterion) {
    let scene = paper_scene(0, 7).expect("paper scene");
    let qs = uniform_configurations(&**scene.arm().expect("the paper's scene is planar"), 256, 1);
    let mut g = c.benchmark_group("signed_distance_7_links");
    g.measurement_time(Duration::from_secs(3));
    g.bench_function("one_polygon", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % qs.len();
            black_box(scene.signed_distance(black_box(&qs[i])))
        })
    });
    g.bench_function("one_polygon_with_gradient", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % qs.len();
            black_box(scene.signed_distance_gradient(black_box(&qs[i])))
        })
    });
    let boxes: Vec<Obstacle> = (0..100)
        .map(|i| {
            let t = i as f64 * 0.61;
            let r = 1.5 + (i % 10) as f64 * 0.5;
            Obstacle::rectangle(i, [r * t.cos(), r * t.sin()], [0.1, 0.1]).expect("box")
        })
        .collect();
    let many = Scene::new(paper_arm(7), boxes);
    g.bench_function("hundred_boxes", |b| {
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % qs.len();
            black_box(many.signed_distance(black_box(&qs[i])))
        })
    });
    g.finish();
}

// No plots: this crate turns on plotters' `ab_glyph` font backend for the whole build, which
// has no font registered inside criterion, and criterion's plotting would fail on text.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = signed_distance
}
criterion_main!(benches);
