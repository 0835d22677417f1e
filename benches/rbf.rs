//! S(Z) direct vs separable, and the network products, on the paper's 16³ lattice and
//! on 8³ and 24³ (`cargo bench --bench rbf`).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use shoal::Vec3;
use shoal::model::rbf::weights_from;
use shoal_benches::lattice;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let z = Vec3::new(61.0, -23.5, 1.2);
    for p in [8u32, 16, 24] {
        let l = lattice(p);
        let n = l.neurons();
        // Cache-line aligned, as the simulator's weights.
        let w = weights_from(
            &(0..3 * n)
                .map(|i| libm::sin(i as f64 * 0.37))
                .collect::<Vec<_>>(),
        );
        let mut act = l.activation();
        let mut g = c.benchmark_group(format!("rbf/{p}^3"));
        g.bench_function(BenchmarkId::new("S(Z) direct", n), |b| {
            b.iter(|| black_box(l.direct(black_box(&z))))
        });
        g.bench_function(BenchmarkId::new("S(Z) separable", n), |b| {
            b.iter(|| l.activate(black_box(&z), &mut act))
        });
        l.activate(&z, &mut act);
        g.bench_function(BenchmarkId::new("W^T S (3 outputs)", n), |b| {
            b.iter(|| black_box(act.dot3(black_box(&w))))
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
