//! The kernels of a learning step (src/model/kernels): one substep's weight pass over the
//! three outputs, with the row length compiled (`Fixed<P>`) and at run time (`Runtime`), on
//! every instruction set this CPU runs (`cargo bench -p shoal-benches --bench kernels`).
//! P = 17 and 18 have no compiled copy in a run (`with_row_len!`), so a run uses the run-time
//! body there; the `Fixed` figures say what a compiled one would give.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use shoal::Vec3;
use shoal::model::kernels::{Fixed, Isa, Pass, PassFactors, RowLen, Runtime, weight_pass_with};
use shoal::model::rbf::weights_from;
use shoal_benches::lattice;
use std::hint::black_box;

fn pass_of<L: RowLen>(c: &mut Criterion, p: u32, len: L, name: &str) {
    let l = lattice(p);
    let n = l.neurons();
    let mut w = weights_from(
        &(0..3 * n)
            .map(|i| libm::sin(i as f64 * 0.37))
            .collect::<Vec<_>>(),
    );
    let mut acts: [_; 4] = std::array::from_fn(|_| l.activation());
    for (r, a) in acts.iter_mut().enumerate() {
        l.activate(&Vec3::new(10.0 * r as f64 - 7.0, 3.0, 0.5 * r as f64), a);
    }
    let mut next = l.activation();
    l.activate(&Vec3::new(1.0, -2.0, 0.3), &mut next);
    let pass = Pass {
        big_p: 1.0 - 1e-6,
        big_q: std::array::from_fn(|r| Vec3::new(1e-4 * r as f64, -2e-4, 3e-5)),
        factors: PassFactors {
            uv: std::array::from_fn(|r| acts[r].row_factors()),
            er: std::array::from_fn(|r| &acts[r].factors()[2][..]),
            next_uv: next.row_factors(),
            next_er: &next.factors()[2],
        },
        reverse: false,
        abs_sum: false,
    };
    let mut g = c.benchmark_group(format!("weight pass/{p}^3"));
    for isa in Isa::ALL.into_iter().filter(|i| *i <= Isa::supported()) {
        g.bench_function(
            BenchmarkId::new(format!("{name} {}", isa.name()), 3 * n),
            |b| b.iter(|| black_box(weight_pass_with(len, isa, black_box(&mut w), None, &pass))),
        );
    }
    g.finish();
}

fn bench(c: &mut Criterion) {
    pass_of(c, 16, Fixed::<16>, "compiled");
    pass_of(c, 16, Runtime::new(16), "run time");
    pass_of(c, 17, Fixed::<17>, "compiled");
    pass_of(c, 17, Runtime::new(17), "run time");
    pass_of(c, 18, Fixed::<18>, "compiled");
    pass_of(c, 18, Runtime::new(18), "run time");
    pass_of(c, 24, Fixed::<24>, "compiled");
    pass_of(c, 24, Runtime::new(24), "run time");
}

criterion_group!(benches, bench);
criterion_main!(benches);
