//! The sparse route to H⁺ against the dense one (MODEL.md, "Hessian", "The translation zero
//! modes on the sparse route"): the pinned solve and the shifted solve against the dense H'
//! factorization and against H⁺ from the full eigenbasis, the symbolic reuse against a fresh
//! analysis (same bits), the independence from the thread count, and, at N = 1000 on the
//! paper's packing, minima, modes, moduli and a shear branch on both routes.

mod common;

use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::observables::ForceField;
use chargran::sparse::{LinearAlgebra, SymbolicCache};
use chargran::spectrum::{dense_modes, pseudo_inverse_by_modes, RestrictedFactor, Solver};
use chargran::state::State;
use common::*;

/// max_k |a_k − b_k| / max_k |b_k|.
fn max_rel(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// A pseudo-random vector (2N), not orthogonal to the translations.
fn test_vector(dim: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng(seed);
    (0..dim).map(|_| rng.uniform() - 0.5).collect()
}

fn small_packing() -> State {
    read_extxyz(&small_fixture()).unwrap()
}

/// A small stable packing of its own: N = 64 random disks relaxed by the library.
fn random_stable_packing(seed: u64) -> State {
    use chargran::minimize::{relax, RelaxOptions};
    let mut s = random_state(64, 9.6, 0.0, seed);
    s.params.rc = 4.0;
    let mut ff = ForceField::new(&s).unwrap();
    let r = relax(&mut s, &mut ff, &Solver::new(LinearAlgebra::Dense), &RelaxOptions::default(), None).unwrap();
    assert!(r.report.converged, "the random packing relaxes to a minimum");
    s
}

/// The pinned sparse solve (μ = 0) is H⁺ v: against the dense H' factorization and against
/// Σ ψ (ψ·v)/λ over the full eigenbasis, on the fixture and on random stable packings.
#[test]
fn pinned_sparse_solve_is_the_pseudo_inverse() {
    let mut states = vec![small_packing()];
    for seed in [3, 11] {
        states.push(random_stable_packing(seed));
    }
    for s in &states {
        let ff = ForceField::new(s).unwrap();
        let h = Hessian::assemble(s, &ff.potential, &ff.list);
        let dense = RestrictedFactor::new(&h).unwrap();
        let sparse = RestrictedFactor::sparse(&h, 0.0, Some((&ff.list, &SymbolicCache::default()))).unwrap();
        assert!(sparse.is_sparse() && !dense.is_sparse());
        let modes = dense_modes(&h, usize::MAX).unwrap();
        for seed in 0..3 {
            let v = test_vector(h.dim(), 100 + seed);
            let xs = sparse.solve(&v);
            let xd = dense.solve(&v);
            let mut vp = v.clone();
            chargran::flat::project_out_translations(&mut vp);
            let xm = pseudo_inverse_by_modes(&modes, &vp);
            let (a, b) = (max_rel(&xs, &xd), max_rel(&xs, &xm));
            assert!(a < 1e-11 && b < 1e-10, "N = {}: sparse vs dense {a:e}, vs eigenbasis {b:e}", s.n());
            // The result lies on the complement and solves H x = v there.
            let t: [f64; 2] = [xs.iter().step_by(2).sum(), xs.iter().skip(1).step_by(2).sum()];
            assert!(t[0].abs() < 1e-12 * xs.len() as f64 && t[1].abs() < 1e-12 * xs.len() as f64);
            let mut hx = vec![0.0; h.dim()];
            h.matvec(&xs, &mut hx);
            assert!(max_rel(&hx, &vp) < 1e-10, "H x = v: {:e}", max_rel(&hx, &vp));
        }
    }
}

/// The shifted sparse solve (μ > 0, no pinning) is the dense (H' + μ1)⁻¹ on the complement;
/// several right-hand sides at once agree with one at a time.
#[test]
fn shifted_sparse_solve_matches_the_dense_one() {
    let s = small_packing();
    let ff = ForceField::new(&s).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    for mu in [1e-2, 0.7, 30.0] {
        let dense = RestrictedFactor::with_diagonal_shift(&h, mu).unwrap();
        let sparse = RestrictedFactor::sparse(&h, mu, Some((&ff.list, &SymbolicCache::default()))).unwrap();
        let vs: Vec<Vec<f64>> = (0..3).map(|k| test_vector(h.dim(), 7 + k)).collect();
        let many = sparse.solve_many(&vs);
        for (v, m) in vs.iter().zip(&many) {
            let xs = sparse.solve(v);
            let d = max_rel(&xs, &dense.solve(v));
            assert!(d < 1e-11, "μ = {mu}: sparse vs dense {d:e}");
            assert!(max_rel(m, &xs) < 1e-14, "solve_many vs solve");
        }
    }
    // A negative shift is refused on the sparse route (H + μ1 is indefinite on T).
    assert!(RestrictedFactor::sparse(&h, -1.0, None).is_err());
}

/// An unstable state is refused on both routes with the same error kind.
#[test]
fn sparse_route_refuses_an_unstable_state_like_the_dense_one() {
    let s = random_state(200, 27.0, 0.15, 31);
    let ff = ForceField::new(&s).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    let dense = RestrictedFactor::new(&h).err().expect("a random overlapping state is unstable");
    let sparse = RestrictedFactor::sparse(&h, 0.0, None).err().expect("the sparse route refuses it too");
    assert_eq!(std::mem::discriminant(&dense), std::mem::discriminant(&sparse));
}

/// A factorization from a kept symbolic analysis has the same bits as one from a fresh
/// analysis, and the cache analyses a pattern once: a Hessian assembled at a moved state over
/// the same list (some pairs now outside the cutoff) reuses it.
#[test]
fn symbolic_reuse_gives_the_bits_of_a_fresh_analysis() {
    let s = small_packing();
    let ff = ForceField::new(&s).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    let cache = SymbolicCache::default();
    let first = RestrictedFactor::sparse(&h, 0.0, Some((&ff.list, &cache))).unwrap();
    let mut moved = s.clone();
    moved.cell.strain_xy += 1e-3;
    assert!(!ff.list.needs_rebuild(&moved));
    let h2 = Hessian::assemble(&moved, &ff.potential, &ff.list);
    assert_ne!(h.pairs.len(), h2.pairs.len(), "the strain moves pairs across the cutoff");
    let reused = RestrictedFactor::sparse(&h2, 0.0, Some((&ff.list, &cache))).unwrap();
    assert_eq!(cache.analyses(), 1, "one analysis for one pattern");
    let fresh = RestrictedFactor::sparse(&h2, 0.0, Some((&ff.list, &SymbolicCache::default()))).unwrap();
    let v = test_vector(h.dim(), 5);
    let (a, b) = (reused.solve(&v), fresh.solve(&v));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "reused and fresh analyses differ");
    assert!(max_rel(&first.solve(&v), &a) > 0.0, "the two states differ");
    // The shifted operator has an analysis of its own, kept beside the pinned one.
    RestrictedFactor::sparse(&h2, 0.5, Some((&ff.list, &cache))).unwrap();
    RestrictedFactor::sparse(&h, 0.5, Some((&ff.list, &cache))).unwrap();
    RestrictedFactor::sparse(&h, 0.0, Some((&ff.list, &cache))).unwrap();
    assert_eq!(cache.analyses(), 2);
}

/// The sparse factorization and solve give the same bits in a pool of one thread and of
/// three.
#[test]
fn sparse_route_is_independent_of_the_thread_count() {
    let s = small_packing();
    let ff = ForceField::new(&s).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    let v = test_vector(h.dim(), 9);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let f = RestrictedFactor::sparse(&h, 0.0, None).unwrap();
            let m = f.lowest_modes(3, None, 1e-10).unwrap();
            (f.solve(&v), m.values)
        })
    };
    let (a, b) = (run(1), run(3));
    assert!(a.0.iter().zip(&b.0).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a.1.iter().zip(&b.1).all(|(x, y)| x.to_bits() == y.to_bits()));
}

// ---- N = 1000, the paper's packing ----

fn example_packing() -> State {
    read_extxyz(&example_path()).unwrap()
}

/// A force field for `s` and a solver on `route`.
fn force_field(s: &State, route: LinearAlgebra) -> (ForceField, Solver) {
    (ForceField::new(s).unwrap(), Solver::new(route))
}

/// λ_min, the 10 lowest modes and every modulus on the sparse route agree with the dense route
/// to 1e-10 relative, and the sparse Lanczos values with the dense eigensolver's.
#[test]
fn n1000_modes_and_moduli_agree_with_the_dense_route() {
    use chargran::response::LinearResponse;
    let s = example_packing();
    let (mut ffd, dense) = force_field(&s, LinearAlgebra::Dense);
    let (mut ffs, sparse) = force_field(&s, LinearAlgebra::Sparse);
    let lrd = LinearResponse::new(&s, &mut ffd, &dense).unwrap();
    let lrs = LinearResponse::new(&s, &mut ffs, &sparse).unwrap();
    assert!(lrs.factor().is_sparse() && !lrd.factor().is_sparse());
    let md = lrd.factor().lowest_modes(10, None, 1e-10).unwrap();
    let ms = lrs.factor().lowest_modes(10, None, 1e-10).unwrap();
    let mut worst = 0.0f64;
    for (a, b) in ms.values.iter().zip(&md.values) {
        worst = worst.max(((a - b) / b).abs());
    }
    eprintln!("N = 1000: 10 lowest modes, sparse vs dense Lanczos: max relative difference {worst:e}");
    assert!(worst <= 1e-10, "10 lowest modes: {worst:e}");
    let reference = dense_modes(&lrd.hessian, 10).unwrap();
    let mut worst_ref = 0.0f64;
    for (a, b) in ms.values.iter().zip(&reference.values) {
        worst_ref = worst_ref.max(((a - b) / b).abs());
    }
    eprintln!("N = 1000: 10 lowest modes, sparse Lanczos vs dense eigensolver: {worst_ref:e}");
    assert!(worst_ref <= 1e-10, "vs the eigensolver: {worst_ref:e}");
    let psi_overlap = chargran::flat::dot(&ms.vectors[0], &md.vectors[0]);
    eprintln!("N = 1000: 1 − Ψ_min·Ψ_min' = {:e}", 1.0 - psi_overlap);
    assert!(1.0 - psi_overlap < 1e-10);

    let (mod_d, mod_s) = (lrd.moduli(&s, md.values[0]), lrs.moduli(&s, ms.values[0]));
    let worst = worst_relative_difference(&mod_d, &mod_s);
    eprintln!("N = 1000: moduli, sparse vs dense: max relative difference {:e} ({})", worst.0, worst.1);
    assert!(worst.0 <= 1e-10, "modulus {}: {:e}", worst.1, worst.0);
}

/// A sheared packing relaxes to the same minimum on both routes (max|Δr| modulo the uniform
/// translation ≤ 1e-10), with the same λ_min.
#[test]
fn n1000_relaxed_minima_agree_with_the_dense_route() {
    relaxed_minima_agree_with_the_dense_route(example_packing(), "N = 1000");
}

/// The same at N = 4000 (the paper's packing tiled 2 × 2).
#[test]
#[ignore = "slow: dense Newton at N = 4000 (about 1 min on 2 cores); run with --ignored"]
fn n4000_relaxed_minima_agree_with_the_dense_route() {
    relaxed_minima_agree_with_the_dense_route(tiled(&example_packing(), 2), "N = 4000");
}

/// `base` sheared affinely by Δγ = 2e-3 and relaxed on each route.
fn relaxed_minima_agree_with_the_dense_route(mut base: State, label: &str) {
    let dgamma = 2e-3;
    base.cell.shear_affinely(&mut base.positions, dgamma);
    let routes = [LinearAlgebra::Dense, LinearAlgebra::Sparse];
    let (d, dl, de) =
        relaxed_minima_differences(&base, routes, &format!("{label} after Δγ = {dgamma}"), |route, r| {
            assert_eq!(r.response.as_ref().unwrap().factor().is_sparse(), route == LinearAlgebra::Sparse);
        });
    assert!(d <= 1e-10 && dl <= 1e-10 && de <= 1e-10);
}

/// 100 AQS steps (Δγ = 1e-4) of `chargran shear` on each route: energies, stresses and λ_min
/// step by step to 1e-10 relative.
#[test]
#[ignore = "slow: two 100-step shear runs at N = 1000 (310 s on a loaded 2-core machine); run with --ignored"]
fn n1000_shear_branch_agrees_with_the_dense_route() {
    shear_branch_agrees_with_the_dense_route(&example_path(), "n1000");
}

/// The same at N = 4000 (the paper's packing tiled 2 × 2), where the sparse route lags its
/// factorizations and retakes steps on its own (MODEL.md, "Lagged factorization").
#[test]
#[ignore = "slow: 100 dense steps at N = 4000 and 100 sparse ones (about 8 min on 2 cores); run with --ignored"]
fn n4000_shear_branch_agrees_with_the_dense_route() {
    let input = tmp("sparse-dense-shear-n4000.xyz");
    chargran::io::write_extxyz(&input, &tiled(&example_packing(), 2)).unwrap();
    shear_branch_agrees_with_the_dense_route(&input, "n4000");
    let _ = std::fs::remove_file(&input);
}

/// `chargran shear INPUT --steps 100` on the dense and on the sparse route, compared step by step.
fn shear_branch_agrees_with_the_dense_route(input: &std::path::Path, label: &str) {
    use chargran::rundir::steps::read_steps;
    let mut rows = Vec::new();
    for route in ["dense", "sparse"] {
        let dir = tmp(&format!("sparse-dense-shear-{label}-{route}"));
        run_ok(&[
            "shear",
            input.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
            "--steps",
            "100",
            "--quiet",
            "--no-event-analysis",
            "--linear-algebra",
            route,
        ]);
        let settings = std::fs::read_to_string(dir.join("run.toml")).unwrap();
        assert!(settings.contains(&format!("linear_algebra = \"{route}\"")), "run.toml records the route");
        rows.push(read_steps(&dir.join("steps.csv")).unwrap().rows().to_vec());
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert_eq!(rows[0].len(), 101);
    assert_eq!(rows[1].len(), 101);
    // Energies and stresses to 1e-10 relative. λ_min is reported beside them with a bound of
    // its own: each route stops at max|F| ≤ 1e-10, so the two minima differ by up to
    // ~1e-10/λ_min in position, and λ_min moves with position through the third derivatives of
    // the Hertz contacts (H's entries are ~1e4); the Lanczos error itself is ~1e-20.
    let worst = worst_energy_and_stress_difference(&rows[0], &rows[1]);
    let mut worst_lambda = (0.0f64, 0);
    for (a, b) in rows[0].iter().zip(&rows[1]) {
        let r = ((a.lambda_min - b.lambda_min) / a.lambda_min).abs();
        if r > worst_lambda.0 {
            worst_lambda = (r, a.step);
        }
    }
    eprintln!("{label}, 100 shear steps: energies and stresses, max relative difference {:e} ({})", worst.0, worst.1);
    eprintln!(
        "{label}, 100 shear steps: λ_min, max relative difference {:e} (step {})",
        worst_lambda.0, worst_lambda.1
    );
    assert!(worst.0 <= 1e-10, "{}: {:e}", worst.1, worst.0);
    assert!(worst_lambda.0 <= 1e-8, "λ_min at step {}: {:e}", worst_lambda.1, worst_lambda.0);
}

/// At an unstable state (λ_min < 0) the sparse route's lowest modes (Lanczos on the
/// LM-shifted operator, the saddle push of `relax` and `inspect` use them) are the dense
/// eigensolver's.
#[test]
fn sparse_modes_at_an_unstable_state_are_the_eigensolvers() {
    use chargran::minimize::{fire, FireParams};
    // A random packing a few FIRE steps into its relaxation: overlaps resolved in part, the
    // Hessian still indefinite.
    let mut s = random_state(64, 9.6, 0.0, 5);
    s.params.rc = 4.0;
    let (mut ff, solver) = force_field(&s, LinearAlgebra::Sparse);
    fire(&mut s, &mut ff, &FireParams::default(), 1e-12, 200, |_| false).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    let reference = dense_modes(&h, 3).unwrap();
    assert!(reference.values[0] < 0.0, "the state is unstable (λ_min = {})", reference.values[0]);
    let sparse = solver.restricted_modes(&h, 3, &ff.list).unwrap();
    for (k, (a, b)) in sparse.values.iter().zip(&reference.values).enumerate() {
        let r = ((a - b) / b).abs();
        eprintln!("unstable state: mode {k}: λ = {b:.6e}, sparse vs eigensolver {r:e}");
        assert!(r < 1e-9, "mode {k}: {a} vs {b}");
    }
    let overlap = chargran::flat::dot(&sparse.vectors[0], &reference.vectors[0]).abs();
    assert!(1.0 - overlap < 1e-9, "Ψ_min overlap {overlap}");
}

/// `--linear-algebra` on the command line: both routes give `inspect` the same modes, an unknown
/// route is bad usage (exit 2), `--resume` refuses it, and a run.toml without the key (written
/// before the choice existed) reads as dense.
#[test]
fn linear_algebra_on_the_command_line_and_in_run_toml() {
    let f = small_fixture();
    let f = f.to_str().unwrap();
    let modes = |route: &str| -> Vec<f64> {
        let out = run_ok(&["inspect", f, "--modes", "4", "--json", "--linear-algebra", route]);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        v["modes"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    };
    let (d, s) = (modes("dense"), modes("sparse"));
    assert_eq!(d.len(), 4);
    assert!(max_rel(&s, &d) < 1e-10, "inspect modes: {:e}", max_rel(&s, &d));
    let (code, err) = run_fail(&["inspect", f, "--linear-algebra", "cholmod"]);
    assert_eq!(code, 2, "{err}");
    let dir = tmp("sparse-dense-run-toml");
    run_ok(&["shear", f, "--out", dir.to_str().unwrap(), "--steps", "2", "--quiet", "--no-event-analysis"]);
    let settings = chargran::rundir::read_settings(&dir).unwrap();
    assert_eq!(settings.linear_algebra, LinearAlgebra::Dense, "auto is recorded resolved (N = 200: dense)");
    let (code, err) = run_fail(&["shear", "--resume", dir.to_str().unwrap(), "--linear-algebra", "sparse"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--linear-algebra"), "{err}");
    let path = dir.join("run.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let old: String = text.lines().filter(|l| !l.starts_with("linear_algebra")).map(|l| format!("{l}\n")).collect();
    assert_ne!(old, text);
    std::fs::write(&path, old).unwrap();
    assert_eq!(chargran::rundir::read_settings(&dir).unwrap().linear_algebra, LinearAlgebra::Dense);
    let _ = std::fs::remove_dir_all(&dir);
}

/// At N = 4000 (the paper's packing tiled 2 × 2): λ_min, the 10 lowest modes and every modulus
/// on the sparse route against the dense one, 1e-10 relative.
#[test]
#[ignore = "slow: dense factorizations at N = 4000 (14 s on a shared 2-core machine); run with --ignored"]
fn n4000_modes_and_moduli_agree_with_the_dense_route() {
    use chargran::response::LinearResponse;
    let s = tiled(&example_packing(), 2);
    assert_eq!(s.n(), 4000);
    let (mut ffd, dense) = force_field(&s, LinearAlgebra::Dense);
    let (mut ffs, sparse) = force_field(&s, LinearAlgebra::Sparse);
    let fmax = ffd.evaluate(&s).unwrap().max_force();
    assert!(fmax < 1e-9, "the tiling is a minimum (max|F| = {fmax:e})");
    let lrd = LinearResponse::new(&s, &mut ffd, &dense).unwrap();
    let lrs = LinearResponse::new(&s, &mut ffs, &sparse).unwrap();
    let md = lrd.factor().lowest_modes(10, None, 1e-10).unwrap();
    let ms = lrs.factor().lowest_modes(10, None, 1e-10).unwrap();
    let worst = ms.values.iter().zip(&md.values).fold(0.0f64, |m, (a, b)| m.max(((a - b) / b).abs()));
    eprintln!("N = 4000: 10 lowest modes, sparse vs dense: max relative difference {worst:e}");
    assert!(worst <= 1e-10);
    let worst = worst_relative_difference(&lrd.moduli(&s, md.values[0]), &lrs.moduli(&s, ms.values[0]));
    eprintln!("N = 4000: moduli, sparse vs dense: max relative difference {:e} ({})", worst.0, worst.1);
    assert!(worst.0 <= 1e-10, "modulus {}: {:e}", worst.1, worst.0);
}

/// A released factorization is computed again from the stored Hessian with the same bits, on
/// both routes, with N = 200 (solves and the lowest modes compared exactly).
#[test]
fn a_released_factor_is_computed_again_bit_for_bit() {
    use chargran::response::LinearResponse;
    let s = small_packing();
    for route in [LinearAlgebra::Dense, LinearAlgebra::Sparse] {
        let mut ff = ForceField::new(&s).unwrap();
        let mut lr = LinearResponse::new(&s, &mut ff, &Solver::new(route)).unwrap();
        assert_eq!(lr.factor().is_sparse(), route == LinearAlgebra::Sparse);
        let v = test_vector(2 * s.n(), 5);
        let before = lr.factor().solve(&v);
        let modes_before = lr.factor().lowest_modes(3, None, 1e-10).unwrap();
        lr.release_factor();
        assert!(!lr.holds_factor());
        let after = lr.factor().solve(&v);
        assert!(lr.holds_factor());
        let modes_after = lr.factor().lowest_modes(3, None, 1e-10).unwrap();
        let bits = |x: &[f64]| x.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&before), bits(&after), "{route:?}: the solve changed after refactorization");
        assert_eq!(bits(&modes_before.values), bits(&modes_after.values), "{route:?}: λ changed");
        for (a, b) in modes_before.vectors.iter().zip(&modes_after.vectors) {
            assert_eq!(bits(a), bits(b), "{route:?}: a mode changed");
        }
        // A clone keeps its own share: releasing one leaves the other's factor in place.
        let kept = lr.clone();
        lr.release_factor();
        assert!(kept.holds_factor() && !lr.holds_factor());
    }
}

/// Davidson's method preconditioned with a factorization (MODEL.md, "Lagged factorization"):
/// with the state's own factorization it finds shift-invert Lanczos' λ_min and Ψ_min; with
/// that of a state five AQS steps back (Δγ = 5·10⁻⁴, relaxed) it finds the new state's, against
/// the dense eigensolver of the new Hessian, to 1e-10 relative.
#[test]
fn n1000_preconditioned_lambda_min_is_the_eigensolvers_with_own_and_lagged_factors() {
    use chargran::minimize::{relax, RelaxOptions};
    use chargran::response::LinearResponse;
    use chargran::spectrum::lowest_mode_preconditioned;
    let base = example_packing();
    let (mut ff, solver) = force_field(&base, LinearAlgebra::Sparse);
    let old = LinearResponse::new(&base, &mut ff, &solver).unwrap();
    let lanczos = old.factor().lowest_modes(1, None, 1e-10).unwrap();
    let exact = dense_modes(&old.hessian, 1).unwrap();
    let start = &lanczos.vectors[0];
    let (own, solves) = lowest_mode_preconditioned(&old.hessian, old.factor(), start, 1e-10).unwrap();
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    eprintln!(
        "own factorization: λ_min {:e} relative to the eigensolver's ({solves} solves), Lanczos {:e}",
        rel(own.values[0], exact.values[0]),
        rel(lanczos.values[0], exact.values[0])
    );
    assert!(rel(own.values[0], exact.values[0]) <= 1e-10);
    assert!(1.0 - chargran::flat::dot(&own.vectors[0], &exact.vectors[0]).abs() <= 1e-10);

    let mut s = base.clone();
    s.cell.shear_affinely(&mut s.positions, 5e-4);
    let r = relax(&mut s, &mut ff, &solver, &RelaxOptions::default(), None).unwrap();
    assert!(r.report.converged);
    let new_h = Hessian::assemble(&s, &ff.potential, &ff.list);
    let exact_new = dense_modes(&new_h, 1).unwrap();
    // The old λ_min is far from the new one: the test is not passed by the start vector.
    assert!(rel(exact.values[0], exact_new.values[0]) > 1e-4, "{} {}", exact.values[0], exact_new.values[0]);
    let (lagged, solves) = lowest_mode_preconditioned(&new_h, old.factor(), start, 1e-10).unwrap();
    let overlap = chargran::flat::dot(&lagged.vectors[0], &exact_new.vectors[0]).abs();
    eprintln!(
        "lagged factorization: λ_min {:e} relative to the eigensolver's ({solves} solves), 1 − |Ψ·Ψ'| = {:e}",
        rel(lagged.values[0], exact_new.values[0]),
        1.0 - overlap
    );
    assert!(rel(lagged.values[0], exact_new.values[0]) <= 1e-10);
    assert!(1.0 - overlap <= 1e-10);
    // A preconditioner of another system is refused, not used.
    let small = small_packing();
    let (mut ffs, sparse) = force_field(&small, LinearAlgebra::Sparse);
    let small_response = LinearResponse::new(&small, &mut ffs, &sparse).unwrap();
    assert!(lowest_mode_preconditioned(&new_h, small_response.factor(), start, 1e-10).is_err());
}

/// The age cap of lagged factorizations (MODEL.md, "Lagged factorization"): along small shear
/// steps on the sparse route a factorization serves the next `LAGGED_MAX_AGE` steps and the
/// step after them factorizes its own, so the ages run 1, 2, …, 8, 0, 1. Every lagged point's
/// λ_min (Davidson on the lagged factorization) is shift-invert Lanczos' on the point's own
/// factorization to 1e-10 relative.
#[test]
fn n1000_a_lagged_factorization_serves_at_most_its_age_cap() {
    use chargran::branch::{fast_step, Point, LAGGED_MAX_AGE};
    use chargran::control::Control;
    use chargran::minimize::{relax, RelaxOptions};
    let mut s = example_packing();
    let (mut ff, solver) = force_field(&s, LinearAlgebra::Sparse);
    let relaxed = relax(&mut s, &mut ff, &solver, &RelaxOptions::default(), None).unwrap();
    let mut p = Point::from_relaxed(s, relaxed, &mut ff).unwrap().expect("the packing is stable");
    let mut ages = Vec::new();
    for step in 0..LAGGED_MAX_AGE + 2 {
        // Steps of 1e-6 in strain: the chord iterations converge in a few, so only the cap
        // decides when a point factorizes its own.
        p = fast_step(&p, &mut ff, &solver, Control::StrainXy, 1e-6, 1e-10).unwrap().expect("a regular step");
        ages.push(p.chord_age());
        if p.chord_age() > 0 {
            let eager = p.response.factor().lowest_modes(1, Some(&p.psi_min), 1e-10).unwrap();
            let rel = ((p.lambda_min - eager.values[0]) / eager.values[0]).abs();
            assert!(rel <= 1e-10, "step {step}: lagged λ_min {} against {} ({rel:e})", p.lambda_min, eager.values[0]);
        }
    }
    let expected: Vec<usize> = (1..=LAGGED_MAX_AGE).chain([0, 1]).collect();
    assert_eq!(ages, expected, "ages of the chord factorization step by step");
}

/// A point set aside frees its factorizations, its own and a lagged one: nothing else holds
/// them. An event analysis keeps every stable point it finds (tens of them, a 32 MB dense factor
/// each at N = 1000); before a lagged factorization's holder released its share too, setting a
/// point aside left its own factor alive and an analysis peaked at 1.4 GB. N = 200, both routes.
#[test]
fn a_point_set_aside_frees_its_factorizations() {
    use chargran::branch::{fast_step, Point};
    use chargran::control::Control;
    use chargran::minimize::{relax, RelaxOptions};
    use std::sync::Arc;
    for route in [LinearAlgebra::Dense, LinearAlgebra::Sparse] {
        let mut s = small_packing();
        let (mut ff, solver) = force_field(&s, route);
        let relaxed = relax(&mut s, &mut ff, &solver, &RelaxOptions::default(), None).unwrap();
        let mut p0 = Point::from_relaxed(s, relaxed, &mut ff).unwrap().expect("the packing is stable");
        let own0 = Arc::downgrade(&p0.response.shared_factor());
        let mut p1 = fast_step(&p0, &mut ff, &solver, Control::StrainXy, 1e-6, 1e-10).unwrap().expect("a regular step");
        // On the sparse route the step lags: its next step uses p0's factorization.
        let lagged = route == LinearAlgebra::Sparse;
        assert_eq!(p1.chord_age(), usize::from(lagged), "{route:?}");
        let own1 = Arc::downgrade(&p1.response.shared_factor());
        assert!(p0.holds_factor() && p1.holds_factor());
        p0.set_aside();
        assert!(!p0.holds_factor());
        assert_eq!(own0.upgrade().is_some(), lagged, "{route:?}: p0's factor is alive only as p1's lagged one");
        p1.set_aside();
        assert!(!p1.holds_factor());
        assert!(own0.upgrade().is_none() && own1.upgrade().is_none(), "{route:?}: a factorization outlived set_aside");
        // Asked for again, the own factorization is computed anew.
        assert!(p1.response.factor().solve(&vec![1.0; 2 * p1.state.n()]).iter().all(|x| x.is_finite()));
    }
}

/// A step whose chord iterations stall on the sparse route is finished by Newton steps solved
/// with conjugate gradients on the same factorization (MODEL.md, "Lagged factorization"), not
/// by a new factorization: at N = 200 a shear step of Δγ = 10⁻³ changes contacts, the chord
/// iterations from the predictor stall, and the sparse route's point (its next step still on
/// the start's factorization, age 1) is the one guarded Newton (a factorized Hessian at every
/// iterate) reaches on the dense route, to 1e-9 in position and 1e-8 in λ_min.
#[test]
fn a_stalled_chord_is_finished_by_preconditioned_newton_on_the_same_factorization() {
    use chargran::branch::{branch_step, fast_step, Budgets, Point, BRANCH_DISPLACEMENT_LIMIT};
    use chargran::control::Control;
    use chargran::minimize::{accelerated_chord, relax, RelaxOptions};
    let delta = 1e-3;
    let start = |route| {
        let mut s = small_packing();
        let (mut ff, solver) = force_field(&s, route);
        let relaxed = relax(&mut s, &mut ff, &solver, &RelaxOptions::default(), None).unwrap();
        let p0 = Point::from_relaxed(s, relaxed, &mut ff).unwrap().expect("the packing is stable");
        (p0, ff, solver)
    };
    let (p0, mut ff, sparse_solver) = start(LinearAlgebra::Sparse);
    // The chord iterations alone do not reach the minimum of this step.
    let mut chord_only = p0.state.clone();
    Control::StrainXy.apply(&mut chord_only, delta);
    p0.response.predict(&p0.state, Control::StrainXy, delta, &mut chord_only);
    let chord =
        accelerated_chord(&mut chord_only, &mut ff, p0.response.factor(), 1e-10, Budgets::FAST.chord, false).unwrap();
    assert!(
        !chord.converged,
        "the chord iterations converged (max|F| {:e}), so the step tests nothing",
        chord.max_force
    );
    let sparse =
        fast_step(&p0, &mut ff, &sparse_solver, Control::StrainXy, delta, 1e-10).unwrap().expect("a regular step");
    assert!(sparse.evaluation.max_force() <= 1e-10, "max|F| {:e}", sparse.evaluation.max_force());
    assert_eq!(sparse.chord_age(), 1, "the sparse route factorized again");
    let (q0, mut dense_ff, dense_solver) = start(LinearAlgebra::Dense);
    let newton =
        branch_step(&q0, &mut dense_ff, &dense_solver, Control::StrainXy, delta, 1e-10, BRANCH_DISPLACEMENT_LIMIT)
            .unwrap()
            .expect("guarded Newton follows the branch");
    let d = max_distance_modulo_translation(&sparse.state, &newton.state);
    let rel = ((sparse.lambda_min - newton.lambda_min) / newton.lambda_min).abs();
    eprintln!("preconditioned Newton (sparse) and guarded Newton (dense): max|Δr| {d:e}, λ_min relative {rel:e}");
    assert!(d <= 1e-9, "the minima differ by {d:e}");
    assert!(rel <= 1e-8, "λ_min differs by {rel:e}");
}
