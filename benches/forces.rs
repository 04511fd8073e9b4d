//! `cargo bench --bench forces`: one energy + forces + stress evaluation
//! (`observables::evaluate`) on the paper-default packing `examples/packing_seed21.xyz`
//! (N = 1000, ~1.9e5 pairs inside R_c), the neighbour list built once and reused as inside a
//! minimizer, for the tabulated and the exact Coulomb kernels, on one thread and on rayon's
//! default pool (one thread per core). `portable` is the tabulated kernel's scalar loop, which
//! CPUs without AVX2 + FMA run.
//!
//! Filter as usual, e.g. `cargo bench --bench forces -- tabulated`.

use chargran::io::read_extxyz;
use chargran::neighbor::DEFAULT_SKIN;
use chargran::observables::{evaluate, evaluate_portable, ForceField};
use chargran::potential::Kernel;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

fn forces(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz");
    let state = read_extxyz(&path).expect("example packing");
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let cores = rayon::current_num_threads();

    let mut group = c.benchmark_group("evaluate");
    group.sample_size(60).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for (name, kernel) in [("tabulated", Kernel::Tabulated), ("exact", Kernel::Exact)] {
        let ff = ForceField::with(&state, kernel, DEFAULT_SKIN).expect("force field");
        group.throughput(Throughput::Elements(ff.list.n_pairs() as u64));
        group.bench_function(format!("{name}/1 thread"), |b| {
            one_thread.install(|| b.iter(|| evaluate(black_box(&state), &ff.potential, &ff.list)))
        });
        group.bench_function(format!("{name}/{cores} threads"), |b| {
            b.iter(|| evaluate(black_box(&state), &ff.potential, &ff.list))
        });
        if kernel == Kernel::Tabulated {
            group.bench_function("portable/1 thread", |b| {
                one_thread.install(|| b.iter(|| evaluate_portable(black_box(&state), &ff.potential, &ff.list)))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, forces);
criterion_main!(benches);
