//! Non-finite numbers are errors, never numbers (docs/commands.md, "Exit codes"): reductions propagate
//! NaN; an evaluation, a Hessian or a Lanczos run that meets NaN or ∞ is `Error::Numerical`
//! naming the cause; nothing hangs on it.

use chargran::flat::{max_particle_norm, max_propagating_nan};
use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::minimize::{relax, RelaxOptions};
use chargran::observables::{evaluate, ForceField};
use chargran::spectrum::{dense_modes, RestrictedFactor, Solver};
use chargran::state::State;
use chargran::Error;

fn packing() -> State {
    read_extxyz(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/small_packing_n200_rc6.xyz"))
        .unwrap()
}

/// The packing with particle 0's first listed neighbour placed on it: the pair's Coulomb
/// energy is infinite and its Φ'/r is ∞/0 there.
fn coincident() -> State {
    let mut s = packing();
    let ff = ForceField::new(&s).unwrap();
    let j = ff.list.row(0)[0] as usize;
    s.positions[j] = s.positions[0];
    s
}

#[test]
fn reductions_propagate_nan() {
    assert!(max_propagating_nan([1.0, f64::NAN, 3.0]).is_nan());
    assert!(max_propagating_nan([f64::NAN, 1.0]).is_nan());
    assert_eq!(max_propagating_nan([1.0, 3.0, 2.0]), 3.0);
    assert!(max_particle_norm(&[0.0, 1.0, f64::NAN, 0.0]).is_nan());
    assert!(chargran::flat::max_particle_norm(&[0.0, 1.0, 0.0, f64::NAN]).is_nan());
    // An evaluation with NaN forces reports max|F| = NaN, not 0.
    let s = coincident();
    let ff = ForceField::new(&packing()).unwrap();
    let ev = evaluate(&s, &ff.potential, &ff.list);
    assert!(ev.max_force().is_nan(), "max|F| = {}", ev.max_force());
}

#[test]
fn a_non_finite_evaluation_is_a_numerical_error_naming_the_cause() {
    let s = coincident();
    let mut ff = ForceField::new(&packing()).unwrap();
    match ff.evaluate(&s) {
        Err(Error::Numerical(m)) => assert!(m.contains("non-finite electrostatic energy"), "{m}"),
        other => panic!("expected a numerical error, got {other:?}"),
    }
    let mut nan = packing();
    nan.positions[7][1] = f64::NAN;
    match ff.evaluate(&nan) {
        Err(Error::Numerical(m)) => assert!(m.contains("position of particle 7"), "{m}"),
        other => panic!("expected a numerical error, got {other:?}"),
    }
    // relax does not call NaN converged.
    let mut state = coincident();
    let mut ff = ForceField::new(&packing()).unwrap();
    assert!(matches!(
        relax(&mut state, &mut ff, &Solver::default(), &RelaxOptions::default(), None),
        Err(Error::Numerical(_))
    ));
}

#[test]
fn a_non_finite_hessian_is_refused_by_factorization_and_the_dense_eigensolver() {
    let s = coincident();
    let ff = ForceField::new(&packing()).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    assert!(matches!(RestrictedFactor::new(&h), Err(Error::Numerical(_))));
    assert!(matches!(dense_modes(&h, 1), Err(Error::Numerical(_))));
    // Lanczos from a NaN start vector stops at its first coefficient.
    let good = packing();
    let ff = ForceField::new(&good).unwrap();
    let factor = RestrictedFactor::new(&Hessian::assemble(&good, &ff.potential, &ff.list)).unwrap();
    let start = vec![f64::NAN; 2 * good.n()];
    match factor.lowest_modes(1, Some(&start), 1e-10) {
        Err(Error::Numerical(m)) => assert!(m.contains("Lanczos"), "{m}"),
        other => panic!("expected a numerical error, got {:?}", other.map(|m| m.values)),
    }
}
