//! Hessian, spectrum and moduli (MODEL.md "Hessian", "Non-affine force and moduli"):
//! H = ∇F and Ξ = ∂F/∂γ by central differences, symmetry and translation null space,
//! μ_Born against FD of σ^xy, iterative vs dense modes, H⁺ by two routes, and every modulus
//! against relaxed central differences at (γ, E^x) = (0, 0) and (0.02, 0.5).

mod common;

use chargran::hessian::{born_shear_modulus, charge_vectors, non_affine_force, Hessian};
use chargran::io::read_extxyz;
use chargran::minimize::{displace, flat_forces, newton_polish, relax, NewtonOptions, RelaxOptions, Warm};
use chargran::moduli::{numeric_moduli, LinearResponse, Maxwell};
use chargran::observables::{polarization, ForceField};
use chargran::potential::Kernel;
use chargran::spectrum::{dense_modes, dot, pseudo_inverse_by_modes, RestrictedFactor};
use chargran::state::State;
use common::*;

fn forces(state: &State) -> Vec<f64> {
    let mut ff = ForceField::with(state, Kernel::Exact, 0.5).unwrap();
    flat_forces(&ff.evaluate(state).unwrap())
}

fn exact_ff(state: &State) -> ForceField {
    ForceField::with(state, Kernel::Exact, 0.5).unwrap()
}

fn random_test_state() -> State {
    let mut s = random_state(200, 27.0, 0.15, 31);
    s.field = [0.4, 0.1];
    s
}

fn example() -> State {
    read_extxyz(&example_path()).unwrap()
}

/// Σ_j |pair force on i| per particle: the magnitude of the sums whose round-off limits a
/// finite difference of F_i.
fn force_magnitude_sums(state: &State) -> Vec<f64> {
    let ff = exact_ff(state);
    let mut s = vec![0.0; state.n()];
    chargran::hessian::for_each_pair(state, &ff.potential, &ff.list, |i, j, _, _, _, t| {
        s[i] += t.d1.abs();
        s[j] += t.d1.abs();
    });
    s
}

/// Check H columns against −∂F/∂r_k by central differences (Richardson) for a few k. Each
/// entry must agree to `tol` relative to the column's largest entry, plus the round-off floor
/// of the difference quotient, 1e-13 · Σ_j|f_ij| / h (≈ 500 ulp of the summed pair forces;
/// random packings have deep overlaps with pair forces ~1e3 whose round-off dominates there).
fn check_hessian_columns(state: &State, ks: &[usize], tol: f64) {
    let ff = exact_ff(state);
    let h = Hessian::assemble(state, &ff.potential, &ff.list).to_dense();
    let fsum = force_magnitude_sums(state);
    for &k in ks {
        let col = |step: f64| {
            let mut s = state.clone();
            s.positions[k / 2][k % 2] += step;
            forces(&s)
        };
        let hstep = 1e-5;
        let (p1, m1, p2, m2) = (col(hstep), col(-hstep), col(2.0 * hstep), col(-2.0 * hstep));
        let scale = (0..h.nrows()).map(|r| h[(r, k)].abs()).fold(0.0, f64::max);
        for r in 0..h.nrows() {
            let d1 = -(p1[r] - m1[r]) / (2.0 * hstep);
            let d2 = -(p2[r] - m2[r]) / (4.0 * hstep);
            let fd = (4.0 * d1 - d2) / 3.0;
            let floor = 1e-13 * fsum[r / 2] / hstep;
            assert!((fd - h[(r, k)]).abs() <= tol * scale + floor, "H[{r},{k}] = {} vs FD {fd}", h[(r, k)]);
        }
    }
}

#[test]
fn hessian_is_gradient_of_forces_on_random_and_relaxed_states() {
    check_hessian_columns(&random_test_state(), &[0, 1, 57, 200, 399], 1e-7);
    check_hessian_columns(&example(), &[0, 1, 1001, 1998], 1e-7);
}

#[test]
fn hessian_is_symmetric_and_annihilates_translations() {
    for state in [random_test_state(), example()] {
        let ff = exact_ff(&state);
        let hb = Hessian::assemble(&state, &ff.potential, &ff.list);
        let h = hb.to_dense();
        let dim = h.nrows();
        let scale = (0..dim).map(|r| h[(r, r)].abs()).fold(0.0, f64::max);
        for r in 0..dim {
            for c in 0..r {
                assert_eq!(h[(r, c)], h[(c, r)]);
            }
        }
        for a in 0..2 {
            let t: Vec<f64> = (0..dim).map(|k| if k % 2 == a { 1.0 } else { 0.0 }).collect();
            let mut y = vec![0.0; dim];
            hb.matvec(&t, &mut y);
            assert!(y.iter().all(|v| v.abs() < 1e-10 * scale), "H t ≠ 0");
        }
        // The CSR form holds the same matrix.
        let (start, cols, vals) = hb.to_csr();
        for r in (0..dim).step_by(37) {
            for k in start[r]..start[r + 1] {
                assert_eq!(vals[k], h[(r, cols[k])]);
            }
        }
    }
}

#[test]
fn non_affine_force_is_minus_strain_derivative_of_forces() {
    for state in [random_test_state(), example()] {
        let ff = exact_ff(&state);
        let xi = non_affine_force(&state, &ff.potential, &ff.list);
        let f_at = |g: f64| {
            let mut s = state.clone();
            s.cell.shear_affinely(&mut s.positions, g);
            forces(&s)
        };
        let h = 1e-6;
        let (p1, m1, p2, m2) = (f_at(h), f_at(-h), f_at(2.0 * h), f_at(-2.0 * h));
        let scale = xi.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for k in 0..xi.len() {
            let d1 = -(p1[k] - m1[k]) / (2.0 * h);
            let d2 = -(p2[k] - m2[k]) / (4.0 * h);
            let fd = (4.0 * d1 - d2) / 3.0;
            assert!((fd - xi[k]).abs() <= 1e-7 * scale, "Ξ[{k}] = {} vs FD {fd}", xi[k]);
        }
    }
}

#[test]
fn born_modulus_is_affine_derivative_of_shear_stress() {
    for state in [random_test_state(), example()] {
        let ff = exact_ff(&state);
        let mu = born_shear_modulus(&state, &ff.potential, &ff.list);
        let s_at = |g: f64| {
            let mut s = state.clone();
            s.cell.shear_affinely(&mut s.positions, g);
            let mut ff = exact_ff(&s);
            ff.evaluate(&s).unwrap().stress()[1]
        };
        let h = 1e-5;
        let d1 = (s_at(h) - s_at(-h)) / (2.0 * h);
        let d2 = (s_at(2.0 * h) - s_at(-2.0 * h)) / (4.0 * h);
        let fd = (4.0 * d1 - d2) / 3.0;
        assert!((fd - mu).abs() < 1e-8 * mu.abs(), "μ_Born {mu} vs FD {fd}");
    }
}

#[test]
fn lanczos_lowest_modes_match_dense_and_pseudo_inverse_routes_agree() {
    let state = example();
    let ff = ForceField::new(&state).unwrap();
    let h = Hessian::assemble(&state, &ff.potential, &ff.list);
    let all = dense_modes(&h, usize::MAX).unwrap();
    assert_eq!(all.values.len(), h.dim() - 2);
    assert!(all.values[0] > 0.0);
    let factor = RestrictedFactor::new(&h).unwrap();
    let lanczos = factor.lowest_modes(10, None, 1e-10).unwrap();
    for k in 0..10 {
        let (a, b) = (lanczos.values[k], all.values[k]);
        assert!((a - b).abs() < 1e-11 * b, "λ_{k}: Lanczos {a} vs dense {b}");
        let overlap = dot(&lanczos.vectors[k], &all.vectors[k]).abs();
        assert!(overlap > 1.0 - 1e-9, "mode {k}: overlap {overlap}");
    }
    // Warm start from the answer converges too.
    let warm = factor.lowest_modes(1, Some(&all.vectors[0]), 1e-10).unwrap();
    assert!((warm.values[0] - all.values[0]).abs() < 1e-11 * all.values[0]);
    // H⁺ by the factorization and by the eigenbasis.
    let (qx, _) = charge_vectors(&state);
    let xi = non_affine_force(&state, &ff.potential, &ff.list);
    for v in [qx, xi] {
        let a = factor.solve(&v);
        let b = pseudo_inverse_by_modes(&all, &v);
        let scale = b.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for k in 0..a.len() {
            assert!((a[k] - b[k]).abs() < 1e-9 * scale, "H⁺v[{k}]: {} vs {}", a[k], b[k]);
        }
    }
}

/// Ramp E^x and γ by linear-response predictor + relaxation (chord / Newton / fallbacks), then
/// polish the end state to the f64 floor.
fn ramp(state: &mut State, ff: &mut ForceField, field_x: f64, strain: f64, steps: usize) {
    let mut lr = LinearResponse::new(state, ff).unwrap();
    for _ in 0..steps {
        let (qx, _) = charge_vectors(state);
        let (de, dg) = (field_x / steps as f64, strain / steps as f64);
        let mut pred = lr.factor.solve(&qx);
        let hxi = lr.factor.solve(&lr.xi);
        pred.iter_mut().zip(&hxi).for_each(|(p, x)| *p = *p * de - x * dg);
        state.field[0] += de;
        state.cell.shear_affinely(&mut state.positions, dg);
        displace(state, &pred, 1.0);
        let relaxed = relax(state, ff, &RelaxOptions::default(), Some(Warm { response: &lr, psi_min: None })).unwrap();
        relaxed.report.ensure_converged().unwrap();
        lr = relaxed.response.unwrap();
    }
    let opts =
        NewtonOptions { tol: 1e-10, max_iter: 40, to_floor: true, allow_indefinite: false, end_at_factorized: false };
    newton_polish(state, ff, &opts).unwrap();
}

fn check_moduli_against_numerics(state: &State, ff: &mut ForceField) {
    let lr = LinearResponse::new(state, ff).unwrap();
    let lambda = lr.factor.lowest_modes(1, None, 1e-10).unwrap().values[0];
    let m = lr.moduli(state, lambda);
    let nm = numeric_moduli(state, ff, &lr).unwrap();
    let chi_scale = m.chi.xx.abs().max(m.chi.xy.abs()).max(m.chi.yy.abs());
    let piezo_scale = m.piezo.affine.abs().max(m.piezo.nonaffine.abs()).max(m.piezo.total.abs());
    let cases = [
        ("chi_xx", nm.chi_xx.value, m.chi.xx, chi_scale),
        ("chi_xy", nm.chi_xy.value, m.chi.xy, chi_scale),
        ("chi_yx", nm.chi_yx.value, m.chi.xy, chi_scale),
        ("chi_yy", nm.chi_yy.value, m.chi.yy, chi_scale),
        ("piezo", nm.piezo.value, m.piezo.total, piezo_scale),
        ("dPy_dgamma", nm.dpy_dgamma.value, m.dpy_dgamma, m.dpy_dgamma.abs()),
        ("electrostriction", nm.electrostriction.value, m.electrostriction, m.electrostriction.abs()),
        ("shear_modulus", nm.shear_modulus.value, m.shear_modulus, m.shear_modulus.abs()),
        ("born_shear", nm.born_shear.value, m.born_shear, m.born_shear.abs()),
    ];
    for (name, numeric, theory, scale) in cases {
        let rel = (numeric - theory).abs() / scale;
        eprintln!(
            "γ={} E^x={}: {name}: theory {theory:e} numeric {numeric:e} rel {rel:e}",
            state.cell.strain_xy, state.field[0]
        );
        assert!(rel <= 1e-6, "{name}: theory {theory} vs numeric {numeric}: rel {rel}");
    }
    let p = polarization(state);
    let ex = state.field[0];
    let num = Maxwell::new(nm.electrostriction.value, p[1], ex, nm.chi_yx.value, nm.piezo.value);
    let th = Maxwell::new(m.electrostriction, p[1], ex, m.chi.xy, m.piezo.total);
    eprintln!("Maxwell residual: numeric {:e}, theory {:e}", num.residual, th.residual);
    assert!(num.residual <= 1e-6, "numeric Maxwell residual {}", num.residual);
    assert!(th.residual <= 1e-12, "theory Maxwell residual {}", th.residual);
}

#[test]
fn moduli_match_relaxed_finite_differences_at_zero_strain_and_field() {
    let mut state = example();
    let mut ff = ForceField::new(&state).unwrap();
    newton_polish(
        &mut state,
        &mut ff,
        &NewtonOptions { tol: 1e-10, max_iter: 20, to_floor: true, allow_indefinite: false, end_at_factorized: false },
    )
    .unwrap();
    check_moduli_against_numerics(&state, &mut ff);
}

#[test]
fn moduli_match_relaxed_finite_differences_under_field_and_strain() {
    let mut state = example();
    let mut ff = ForceField::new(&state).unwrap();
    // E^x: 0 → 0.5, then γ: 0 → 0.02, each by predictor + Newton.
    ramp(&mut state, &mut ff, 0.5, 0.0, 50);
    ramp(&mut state, &mut ff, 0.0, 0.02, 40);
    assert!((state.field[0] - 0.5).abs() < 1e-12 && (state.cell.strain_xy - 0.02).abs() < 1e-12);
    check_moduli_against_numerics(&state, &mut ff);
}
