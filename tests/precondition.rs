//! The contact-network preconditioner (src/precondition.rs) on the paper's packing: P keeps H's
//! translation invariance, conjugate gradients preconditioned by it solve H x = b to 10⁻¹⁰ in a
//! handful of iterations with the solution the direct factor gives, the Ritz range of P⁻¹H is
//! close to 1, and the iteration count does not grow with N (the same packing tiled 2 × 2).

mod common;

use chargran::flat::{dot, project_out_translations};
use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::observables::ForceField;
use chargran::spectrum::precondition::{
    preconditioned_cg, restricted_to_pairs, ContactPreconditioner, PreconditionerPairs,
};
use chargran::spectrum::RestrictedFactor;
use chargran::state::State;
use common::*;

fn hessian_of(s: &State) -> Hessian {
    let ff = ForceField::new(s).unwrap();
    Hessian::assemble(s, &ff.potential, &ff.list)
}

fn norm(v: &[f64]) -> f64 {
    dot(v, v).sqrt()
}

/// A pseudo-random right-hand side on the complement of the translations.
fn rhs(dim: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng(seed);
    let mut b: Vec<f64> = (0..dim).map(|_| rng.uniform() - 0.5).collect();
    project_out_translations(&mut b);
    b
}

/// ‖b − H x‖ / ‖b‖, computed afresh (not CG's recurrence).
fn true_residual(h: &Hessian, x: &[f64], b: &[f64]) -> f64 {
    let mut hx = vec![0.0; x.len()];
    h.matvec(x, &mut hx);
    let r: Vec<f64> = b.iter().zip(&hx).map(|(b, y)| b - y).collect();
    norm(&r) / norm(b)
}

#[test]
fn the_contact_network_keeps_the_translation_invariance_and_only_contacts() {
    let s = read_extxyz(&example_path()).unwrap();
    let h = hessian_of(&s);
    let p = restricted_to_pairs(&h, &s, PreconditionerPairs::Contacts);
    // Disks at φ = 0.9 have ~3 contacts each (z ≈ 6 per particle, each pair counted once)
    // against the ~380 neighbours within R_c = 12.5.
    let contacts_per_particle = p.pairs.len() as f64 / s.n() as f64;
    assert!((2.0..5.0).contains(&contacts_per_particle), "{contacts_per_particle} contacts per particle");
    assert!(p.pairs.len() * 20 < h.pairs.len(), "{} of {} pairs", p.pairs.len(), h.pairs.len());
    // P t = 0 for both rigid translations, to round-off of the blocks' scale.
    let scale = p.diagonal.iter().fold(0.0f64, |m, b| m.max(b[0].abs()).max(b[2].abs()));
    for axis in 0..2 {
        let t: Vec<f64> = (0..2 * s.n()).map(|k| if k % 2 == axis { 1.0 } else { 0.0 }).collect();
        let mut pt = vec![0.0; t.len()];
        p.matvec(&t, &mut pt);
        let worst = pt.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(worst <= 1e-12 * scale, "P t = {worst:e} (block scale {scale:e})");
    }
}

/// CG on H preconditioned by P at N = 1000 and N = 4000: converged to 10⁻¹⁰ (checked by a
/// fresh residual), within ‖H⁺‖‖r‖ = ‖r‖/λ_min of the direct factor's solution, in a number of
/// iterations that does not grow with N, and with the Ritz range of P⁻¹H near 1.
#[test]
fn preconditioned_cg_solves_h_with_few_iterations_at_any_n() {
    let base = read_extxyz(&example_path()).unwrap();
    let mut iterations = Vec::new();
    for (k, s) in [(1, base.clone()), (2, tiled(&base, 2))] {
        let h = hessian_of(&s);
        let p = ContactPreconditioner::new(&h, &s, PreconditionerPairs::Contacts).unwrap();
        let direct = RestrictedFactor::sparse(&h, 0.0, None).unwrap();
        let lambda_min = direct.lowest_modes(1, None, 1e-10).unwrap().values[0];
        for seed in [1, 2] {
            let b = rhs(h.dim(), seed);
            let sol = preconditioned_cg(&h, &p, &b, 1e-10, 50).unwrap();
            let residual = true_residual(&h, &sol.x, &b);
            assert!(residual <= 2e-10, "N = {}: true residual {residual:e}", s.n());
            let exact = direct.solve(&b);
            let error: Vec<f64> = sol.x.iter().zip(&exact).map(|(a, e)| a - e).collect();
            // ‖x − x*‖ ≤ ‖H⁺‖ ‖b − Hx‖, up to the direct solve's own round-off.
            let bound = 1.01 * residual * norm(&b) / lambda_min + 1e-12 * norm(&exact);
            assert!(norm(&error) <= bound, "N = {}: ‖x − x*‖ = {:e} > {bound:e}", s.n(), norm(&error));
            let [lo, hi] = sol.ritz_range;
            assert!(lo > 0.8 && hi < 1.25, "N = {}: Ritz range of P⁻¹H [{lo}, {hi}]", s.n());
            iterations.push((k, sol.iterations));
            eprintln!(
                "N = {}: {} iterations, true residual {residual:.1e}, Ritz range [{lo:.4}, {hi:.4}], {} contact blocks, factor of P {} entries",
                s.n(),
                sol.iterations,
                p.pairs,
                p.nnz().1
            );
        }
    }
    let most = iterations.iter().map(|x| x.1).max().unwrap();
    let at_1000 = iterations.iter().filter(|x| x.0 == 1).map(|x| x.1).max().unwrap();
    assert!(most <= 12, "{iterations:?}");
    assert!(most <= at_1000 + 2, "iterations grow with N: {iterations:?}");
}

/// Pairs within 2 d (the contacts and the first Coulomb shell) precondition at least as well as
/// the contacts alone.
#[test]
fn a_wider_preconditioner_needs_no_more_iterations() {
    let s = read_extxyz(&example_path()).unwrap();
    let h = hessian_of(&s);
    let b = rhs(h.dim(), 7);
    let contacts = ContactPreconditioner::new(&h, &s, PreconditionerPairs::Contacts).unwrap();
    let within = ContactPreconditioner::new(&h, &s, PreconditionerPairs::Within(2.0)).unwrap();
    assert!(within.pairs > contacts.pairs);
    let a = preconditioned_cg(&h, &contacts, &b, 1e-10, 50).unwrap();
    let w = preconditioned_cg(&h, &within, &b, 1e-10, 50).unwrap();
    assert!(w.iterations <= a.iterations, "{} vs {}", w.iterations, a.iterations);
    assert!(w.ritz_range[1] - w.ritz_range[0] <= a.ritz_range[1] - a.ritz_range[0] + 1e-3, "{a:?} {w:?}");
}

/// A budget too small to converge is an error naming the residual, not a silent answer.
#[test]
fn a_solve_that_does_not_converge_says_so() {
    let s = read_extxyz(&example_path()).unwrap();
    let h = hessian_of(&s);
    let p = ContactPreconditioner::new(&h, &s, PreconditionerPairs::Contacts).unwrap();
    let b = rhs(h.dim(), 3);
    match preconditioned_cg(&h, &p, &b, 1e-14, 2) {
        Err(chargran::Error::NotConverged(m)) => assert!(m.contains("after 2 iterations"), "{m}"),
        other => panic!("expected NotConverged, got {:?}", other.map(|s| s.iterations)),
    }
}

/// λ_min and Ψ_min by Davidson preconditioned with P (no factor of H) against shift-invert
/// Lanczos on the direct factor, at N = 1000, cold and warm-started from the direct mode.
#[test]
fn the_lowest_mode_preconditioned_by_the_contact_network_is_the_direct_one() {
    use chargran::spectrum::lowest_mode_preconditioned;
    let s = read_extxyz(&example_path()).unwrap();
    let h = hessian_of(&s);
    let p = ContactPreconditioner::new(&h, &s, PreconditionerPairs::Contacts).unwrap();
    let direct = RestrictedFactor::sparse(&h, 0.0, None).unwrap().lowest_modes(1, None, 1e-10).unwrap();
    let cold_start = rhs(h.dim(), 5);
    for (start, label) in [(&cold_start, "cold"), (&direct.vectors[0], "warm")] {
        let (mode, solves) = lowest_mode_preconditioned(&h, &p, start, 1e-10).unwrap();
        let dl = (mode.values[0] - direct.values[0]).abs() / direct.values[0];
        let overlap = dot(&mode.vectors[0], &direct.vectors[0]).abs();
        eprintln!(
            "{label}: λ_min {} against {} (relative {dl:.1e}), overlap 1 − {:.1e}, {solves} solves",
            mode.values[0],
            direct.values[0],
            1.0 - overlap
        );
        assert!(dl <= 1e-10, "{label}: λ_min {} against {}", mode.values[0], direct.values[0]);
        assert!(1.0 - overlap <= 1e-8, "{label}: overlap {overlap}");
        assert!(solves <= 30, "{label}: {solves} solves");
    }
}
