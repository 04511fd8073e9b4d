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
use chargran::spectrum::{dense_modes, pseudo_inverse_by_modes, RestrictedFactor};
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
    ff.linear_algebra = LinearAlgebra::Dense;
    let r = relax(&mut s, &mut ff, &RelaxOptions::default(), None).unwrap();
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
        let sparse = RestrictedFactor::sparse(&h, 0.0, Some((&ff.list, &ff.symbolic))).unwrap();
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
        let sparse = RestrictedFactor::sparse(&h, mu, Some((&ff.list, &ff.symbolic))).unwrap();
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
