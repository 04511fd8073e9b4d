//! Trust-region Newton–CG on the contact network (`minimize::trust_region`): from far starts (an
//! affine shear of the paper's packing, through states where H has negative directions and P_c
//! is not positive definite) to the minimum the dense route's Newton reaches; from an unstable
//! start to a minimum; the same minimum from starts perturbed by 1e-14; the preconditioned
//! route's `relax` taking it as its Newton stage.

mod common;

use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::minimize::{relax, trust_region_newton, TrustRegionOptions, TrustRegionReport};
use chargran::observables::ForceField;
use chargran::sparse::LinearAlgebra;
use chargran::spectrum::precondition::ContactPreconditioner;
use chargran::spectrum::{dense_modes, Solver};
use chargran::state::State;
use common::*;

/// The paper's packing (N = 1000) sheared affinely by `strain`.
fn sheared_packing(strain: f64) -> State {
    let mut s = read_extxyz(&example_path()).unwrap();
    s.cell.shear_affinely(&mut s.positions, strain);
    s
}

const OPTIONS: TrustRegionOptions = TrustRegionOptions { tol: 1e-10, max_iter: 500, accept_force_floor: true };

/// `start` minimized by trust-region Newton–CG: the minimum and the report.
fn trust_region_minimum(start: &State) -> (State, TrustRegionReport, ForceField) {
    let mut s = start.clone();
    let mut ff = ForceField::new(&s).unwrap();
    let report = trust_region_newton(&mut s, &mut ff, &OPTIONS).unwrap();
    (s, report, ff)
}

/// λ_min of the restricted H at `s`, by the dense eigensolver.
fn dense_lambda_min(s: &State, ff: &mut ForceField) -> f64 {
    ff.list.update(s).unwrap();
    let h = Hessian::assemble(s, &ff.potential, &ff.list);
    dense_modes(&h, 1).unwrap().values[0]
}

/// Sheared affinely by 2e-3 and 5e-3 the packing starts far from its minimum (max|F| ≈ 6 and 15,
/// against 0.3 after an AQS step); the trust-region steps pass through states where H has
/// negative directions and P_c is not positive definite (both counted), and end at the minimum
/// the dense route's `relax` reaches: max|Δr| modulo the uniform translation, U and λ_min to 1e-10.
#[test]
fn far_starts_relax_to_the_dense_routes_minimum() {
    for strain in [2e-3, 5e-3] {
        let start = sheared_packing(strain);
        let (s, report, mut ff) = trust_region_minimum(&start);
        eprintln!(
            "γ = {strain}: {} iterations ({} rejected), {} CG, {} along negative curvature, largest shift {}; \
             max|F| = {:.2e}",
            report.iterations,
            report.rejected,
            report.cg_iterations,
            report.negative_curvature_steps,
            report.largest_shift,
            report.max_force
        );
        assert!(report.converged && report.max_force <= 1e-10, "{report:?}");
        assert!(report.negative_curvature_steps >= 1 && report.largest_shift > 0.0, "the path this test is for");
        let lambda = dense_lambda_min(&s, &mut ff);
        assert!(lambda > 0.0);

        let mut dense = start.clone();
        let mut ffd = ForceField::new(&dense).unwrap();
        let r = relax(&mut dense, &mut ffd, &Solver::new(LinearAlgebra::Dense), &Default::default(), None).unwrap();
        assert!(r.report.converged);
        let d = max_distance_modulo_translation(&s, &dense);
        let de = ((ff.evaluate(&s).unwrap().energy_total() - r.report.energy) / r.report.energy).abs();
        let dl = ((lambda - r.report.lambda_min) / r.report.lambda_min).abs();
        eprintln!("γ = {strain}: against the dense route's minimum max|Δr| = {d:e}, U {de:e}, λ_min {dl:e}");
        assert!(d <= 1e-10 && de <= 1e-10 && dl <= 1e-10);
    }
}

/// The small packing (N = 200) sheared affinely by 0.01 is unstable (λ_min < 0 by the dense
/// eigensolver) and its contact network is not positive definite: trust-region Newton–CG steps
/// along the negative curvature, shifts P_c, and ends at a minimum (λ_min > 0, max|F| ≤ 1e-10)
/// below the start's energy.
#[test]
fn an_unstable_start_relaxes_to_a_minimum() {
    let mut start = read_extxyz(&small_fixture()).unwrap();
    start.cell.shear_affinely(&mut start.positions, 0.01);
    let mut ff = ForceField::new(&start).unwrap();
    let lambda_start = dense_lambda_min(&start, &mut ff);
    let h = Hessian::assemble(&start, &ff.potential, &ff.list);
    assert!(lambda_start < 0.0 && ContactPreconditioner::shifted(&h, 0.0).is_err());
    let u_start = ff.evaluate(&start).unwrap().energy_total();
    let (s, report, mut ff) = trust_region_minimum(&start);
    eprintln!(
        "N = 200 at γ = 0.01 (λ_min {lambda_start:.3e}): {} iterations, {} along negative curvature, shift {}",
        report.iterations, report.negative_curvature_steps, report.largest_shift
    );
    assert!(report.converged && report.max_force <= 1e-10, "{report:?}");
    assert!(report.negative_curvature_steps >= 1 && report.largest_shift > 0.0);
    assert!(dense_lambda_min(&s, &mut ff) > 0.0);
    assert!(ff.evaluate(&s).unwrap().energy_total() < u_start);
}

/// The start perturbed by 1e-14 (one coordinate, every coordinate alternately, the box's strain)
/// ends at the same minimum to 1e-10: the path through the negative directions does not hinge on
/// the last bits.
#[test]
fn starts_perturbed_by_1e_14_end_at_the_same_minimum() {
    let start = sheared_packing(5e-3);
    let (reference, _, _) = trust_region_minimum(&start);
    let mut one = start.clone();
    one.positions[17][0] += 1e-14;
    let mut all = start.clone();
    for (i, p) in all.positions.iter_mut().enumerate() {
        p[i % 2] += if i % 3 == 0 { 1e-14 } else { -1e-14 };
    }
    let mut strained = start.clone();
    strained.cell.strain_xy += 1e-14;
    for (label, s) in [("one coordinate", one), ("every coordinate", all), ("the strain", strained)] {
        let (m, report, _) = trust_region_minimum(&s);
        assert!(report.converged, "{label}: {report:?}");
        let d = max_distance_modulo_translation(&m, &reference);
        eprintln!("perturbed by 1e-14 in {label}: max|Δr| = {d:e} from the unperturbed minimum");
        assert!(d <= 1e-10, "{label}: {d:e}");
    }
}

/// On the preconditioned route `relax` without a warm start takes trust-region Newton–CG as its
/// Newton stage, and its end is checked as every minimum is (λ_min > 0 by Davidson on P_c).
#[test]
fn relax_on_the_preconditioned_route_takes_the_trust_region_stage() {
    let mut s = sheared_packing(2e-3);
    let mut ff = ForceField::new(&s).unwrap();
    let r = relax(&mut s, &mut ff, &Solver::new(LinearAlgebra::Preconditioned), &Default::default(), None).unwrap();
    assert!(r.report.converged, "{}", r.report.path);
    assert_eq!(r.report.path, "trust-region");
    assert!(r.report.lambda_min > 0.0);
    // The dense route keeps its Levenberg–Marquardt Newton.
    let mut d = sheared_packing(2e-3);
    let mut ffd = ForceField::new(&d).unwrap();
    let rd = relax(&mut d, &mut ffd, &Solver::new(LinearAlgebra::Dense), &Default::default(), None).unwrap();
    assert_eq!(rd.report.path, "newton");
}
