//! Hessian, spectrum and moduli (MODEL.md "Hessian", "Non-affine force and moduli"):
//! H = ∇F and Ξ = ∂F/∂γ by central differences, symmetry by differences in both orders, the
//! translation null space, the tabulated kernel against the exact one at Hessian level,
//! μ_Born against FD of σ^xy, iterative vs dense modes, H⁺ by two routes, and every modulus
//! against relaxed central differences at (γ, E^x) = (0, 0) and (0.02, 0.5).

mod common;

use chargran::flat::charge_vectors;
use chargran::flat::displace;
use chargran::flat::dot;
use chargran::hessian::{born_shear_modulus, non_affine_force, Hessian};
use chargran::io::read_extxyz;
use chargran::minimize::{newton_polish, relax, NewtonOptions, RelaxOptions, Warm};
use chargran::numerical::{numeric_moduli, Maxwell};
use chargran::observables::{polarization, ForceField};
use chargran::potential::Kernel;
use chargran::response::LinearResponse;
use chargran::spectrum::{dense_modes, pseudo_inverse_by_modes, RestrictedFactor, Solver};
use chargran::state::State;
use common::*;

fn forces(state: &State) -> Vec<f64> {
    let mut ff = ForceField::with(state, Kernel::Exact, 0.5).unwrap();
    ff.evaluate(state).unwrap().flat_forces()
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
fn hessian_annihilates_translations_and_its_csr_form_is_the_dense_one() {
    for state in [random_test_state(), example()] {
        let ff = exact_ff(&state);
        let hb = Hessian::assemble(&state, &ff.potential, &ff.list);
        let h = hb.to_dense();
        let dim = h.nrows();
        let scale = (0..dim).map(|r| h[(r, r)].abs()).fold(0.0, f64::max);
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
    let mut lr = LinearResponse::new(state, ff, &Solver::default()).unwrap();
    for _ in 0..steps {
        let (qx, _) = charge_vectors(state);
        let (de, dg) = (field_x / steps as f64, strain / steps as f64);
        let mut pred = lr.factor().solve(&qx);
        let hxi = lr.factor().solve(&lr.xi);
        pred.iter_mut().zip(&hxi).for_each(|(p, x)| *p = *p * de - x * dg);
        state.field[0] += de;
        state.cell.shear_affinely(&mut state.positions, dg);
        displace(state, &pred, 1.0);
        let relaxed =
            relax(state, ff, &Solver::default(), &RelaxOptions::default(), Some(Warm { response: &lr, psi_min: None }))
                .unwrap();
        relaxed.report.ensure_converged().unwrap();
        lr = relaxed.response.unwrap();
    }
    let opts = NewtonOptions::to_floor(1e-10, 40);
    newton_polish(state, ff, &Solver::default(), &opts).unwrap();
}

fn check_moduli_against_numerics(state: &State, ff: &mut ForceField) {
    let lr = LinearResponse::new(state, ff, &Solver::default()).unwrap();
    let lambda = lr.factor().lowest_modes(1, None, 1e-10).unwrap().values[0];
    let m = lr.moduli(state, lambda);
    let nm = numeric_moduli(state, ff, &Solver::default(), &lr).unwrap();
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
    newton_polish(&mut state, &mut ff, &Solver::default(), &NewtonOptions::to_floor(1e-10, 20)).unwrap();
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

/// Symmetry of H checked without the library's mirror writes: entries H_ab and H_ba are the
/// finite differences −∂F_a/∂r_b and −∂F_b/∂r_a of independently evaluated forces, in both
/// orders, for coordinates of particles in contact (off-diagonal and diagonal blocks); the
/// library's block for (a, b), read from `pairs` or `diagonal` (not `to_dense`), equals both, and
/// `matvec` applied to unit vectors reproduces each entry at (a, b) and (b, a).
#[test]
fn hessian_is_symmetric_by_finite_differences_of_forces_in_both_orders() {
    let state = read_extxyz(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/small_packing_n200_rc6.xyz"),
    )
    .unwrap();
    let ff = exact_ff(&state);
    let hb = Hessian::assemble(&state, &ff.potential, &ff.list);
    // Particles of the first Hertz contacts (Φ'' large: the stiff entries).
    let mut particles: Vec<usize> = Vec::new();
    for &(i, j, _) in &hb.pairs {
        let (i, j) = (i as usize, j as usize);
        let (a, b) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
        if (dx * dx + dy * dy).sqrt() < 0.5 * (state.diameters[i] + state.diameters[j]) && particles.len() < 8 {
            for k in [i, j] {
                if !particles.contains(&k) {
                    particles.push(k);
                }
            }
        }
    }
    assert!(particles.len() >= 6, "too few contacts");
    let coords: Vec<usize> = particles.iter().flat_map(|&i| [2 * i, 2 * i + 1]).collect();
    let hstep = 1e-5;
    let fd_column = |k: usize| -> Vec<f64> {
        let f = |step: f64| {
            let mut s = state.clone();
            s.positions[k / 2][k % 2] += step;
            forces(&s)
        };
        let (p1, m1, p2, m2) = (f(hstep), f(-hstep), f(2.0 * hstep), f(-2.0 * hstep));
        (0..p1.len())
            .map(|r| {
                let d1 = -(p1[r] - m1[r]) / (2.0 * hstep);
                let d2 = -(p2[r] - m2[r]) / (4.0 * hstep);
                (4.0 * d1 - d2) / 3.0
            })
            .collect()
    };
    let columns: Vec<(usize, Vec<f64>)> = coords.iter().map(|&k| (k, fd_column(k))).collect();
    let fd = |row: usize, col: usize| columns.iter().find(|c| c.0 == col).unwrap().1[row];
    // The library's entry (a, b) from its stored blocks.
    let entry = |a: usize, b: usize| -> f64 {
        let (i, j, alpha, beta) = (a / 2, b / 2, a % 2, b % 2);
        let block = if i == j {
            Some(hb.diagonal[i])
        } else {
            hb.pairs.iter().find(|p| (p.0 as usize, p.1 as usize) == (i.min(j), i.max(j))).map(|p| p.2)
        };
        block.map_or(0.0, |b| [[b[0], b[1]], [b[1], b[2]]][alpha][beta])
    };
    let by_matvec = |a: usize, b: usize| -> f64 {
        let mut e = vec![0.0; hb.dim()];
        e[b] = 1.0;
        let mut y = vec![0.0; hb.dim()];
        hb.matvec(&e, &mut y);
        y[a]
    };
    let fsum = force_magnitude_sums(&state);
    let scale = coords.iter().map(|&k| entry(k, k).abs()).fold(0.0, f64::max);
    let mut checked = 0;
    for &a in &coords {
        for &b in &coords {
            let floor = 1e-13 * fsum[a / 2].max(fsum[b / 2]) / hstep;
            let (ab, ba) = (fd(a, b), fd(b, a));
            let tol = 1e-7 * scale + floor;
            assert!((ab - ba).abs() <= tol, "−∂F_{a}/∂r_{b} = {ab} but −∂F_{b}/∂r_{a} = {ba}");
            assert!((entry(a, b) - ab).abs() <= tol, "H[{a},{b}] = {} vs FD {ab}", entry(a, b));
            assert!((entry(b, a) - ba).abs() <= tol, "H[{b},{a}] = {} vs FD {ba}", entry(b, a));
            assert_eq!(by_matvec(a, b), entry(a, b), "matvec at ({a}, {b})");
            if entry(a, b) != 0.0 {
                checked += 1;
            }
        }
    }
    assert!(checked > 20, "only {checked} non-zero entries checked");
}

/// The tabulated Coulomb kernel at Hessian level on the example packing: every pair block of H,
/// Ξ and μ_Born against the exact kernel, to the kernel's pair-level criterion (1e-12 relative
/// to the scale of the pair's Coulomb terms, max(|Φ''|, s₂) + 2 max(|Φ'|, s₁)/r with the scales s
/// of the pair-level test, summed with the weights of each quantity).
#[test]
fn tabulated_kernel_matches_exact_for_hessian_nonaffine_force_and_born_modulus() {
    use chargran::potential::{Kernel, PairPotential};
    let state = example();
    let exact = ForceField::with(&state, Kernel::Exact, 0.5).unwrap();
    let fast = ForceField::with(&state, Kernel::Tabulated, 0.5).unwrap();
    let (he, hf) = (
        Hessian::assemble(&state, &exact.potential, &exact.list),
        Hessian::assemble(&state, &fast.potential, &fast.list),
    );
    assert_eq!(he.pairs.len(), hf.pairs.len());
    // Per pair: the scale of its Coulomb terms (by the exact kernel).
    let pot = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
    let mut pair_scale = Vec::with_capacity(he.pairs.len());
    let mut xi_scale = vec![0.0; 2 * state.n()];
    let mut born_scale = 0.0;
    for &(i, j, _) in &he.pairs {
        let (i, j) = (i as usize, j as usize);
        let (a, b) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
        let r = (dx * dx + dy * dy).sqrt();
        let c = pot.coulomb_terms(r, state.charges[i] * state.charges[j]);
        // The pair-level criterion's own scale of each term (`unit_scale`, |q_i q_j| = 1).
        let u = pot.coulomb.unit_scale(r);
        let s = c.d2.abs().max(u.d2) + 2.0 * c.d1.abs().max(u.d1) / r;
        pair_scale.push(s);
        for k in [i, j] {
            xi_scale[2 * k] += s * r;
            xi_scale[2 * k + 1] += s * r;
        }
        born_scale += s * r * r;
    }
    let mut worst = 0.0f64;
    for ((pe, pf), s) in he.pairs.iter().zip(&hf.pairs).zip(&pair_scale) {
        assert_eq!((pe.0, pe.1), (pf.0, pf.1));
        for k in 0..3 {
            let rel = (pe.2[k] - pf.2[k]).abs() / s;
            worst = worst.max(rel);
            assert!(
                rel <= 1e-12,
                "H block ({}, {})[{k}]: exact {} tabulated {} ({rel:e})",
                pe.0,
                pe.1,
                pe.2[k],
                pf.2[k]
            );
        }
    }
    let (xe, xf) = (
        non_affine_force(&state, &exact.potential, &exact.list),
        non_affine_force(&state, &fast.potential, &fast.list),
    );
    for k in 0..xe.len() {
        let rel = (xe[k] - xf[k]).abs() / xi_scale[k];
        worst = worst.max(rel);
        assert!(rel <= 1e-12, "Ξ[{k}]: exact {} tabulated {} ({rel:e})", xe[k], xf[k]);
    }
    let (be, bf) = (
        born_shear_modulus(&state, &exact.potential, &exact.list),
        born_shear_modulus(&state, &fast.potential, &fast.list),
    );
    let rel = (be - bf).abs() * state.cell.area() / born_scale;
    assert!(rel <= 1e-12, "μ_Born: exact {be} tabulated {bf} ({rel:e})");
    eprintln!("tabulated vs exact at Hessian level: worst {:e}", worst.max(rel));
}

/// The factorization, H⁺ and the Lanczos modes are bit-identical whatever the size of the
/// rayon pool they run in, with no process-wide setting (the library fixes the split of its
/// dense kernels itself): N = 1000, pools of 1 and 2 threads.
#[test]
fn dense_kernels_are_bit_identical_across_pool_sizes() {
    let state = example();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut ff = ForceField::new(&state).unwrap();
            let lr = LinearResponse::new(&state, &mut ff, &Solver::default()).unwrap();
            let h_xi = lr.factor().solve(&lr.xi);
            let modes = lr.factor().lowest_modes(2, None, 1e-10).unwrap();
            (h_xi, modes.values, modes.vectors)
        })
    };
    let (a, b) = (run(1), run(2));
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.0), bits(&b.0), "H⁺ Ξ differs between pools of 1 and 2 threads");
    assert_eq!(bits(&a.1), bits(&b.1), "λ differ between pools of 1 and 2 threads");
    for (u, v) in a.2.iter().zip(&b.2) {
        assert_eq!(bits(u), bits(v), "Ψ differ between pools of 1 and 2 threads");
    }
}

/// Every H⁺ modulus of `inspect --moduli --numeric --json` on `path` against its relaxed
/// central difference (≤ 1e-6 relative), and the Maxwell relation of the differences.
fn check_inspect_moduli_against_relaxed_differences(path: &std::path::Path) {
    let out = common::run_ok(&["inspect", path.to_str().unwrap(), "--moduli", "--numeric", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mut worst = 0.0f64;
    fn leaves(v: &serde_json::Value, out: &mut Vec<f64>) {
        match v {
            serde_json::Value::Object(m) => m.values().for_each(|x| leaves(x, out)),
            serde_json::Value::Number(x) => out.push(x.as_f64().unwrap()),
            _ => {}
        }
    }
    let mut diffs = Vec::new();
    leaves(&v["numeric"]["rel_diff"], &mut diffs);
    assert!(diffs.len() >= 8, "{}", v["numeric"]["rel_diff"]);
    for d in diffs {
        assert!(d.is_finite());
        worst = worst.max(d);
    }
    eprintln!("N = {}: worst relative difference {worst:.3e}", v["n"]);
    assert!(worst <= 1e-6, "worst relative difference {worst:.3e}: {}", v["numeric"]["rel_diff"]);
    let residual = v["numeric"]["maxwell"]["residual"].as_f64().unwrap();
    assert!(residual <= 1e-6, "Maxwell residual {residual:.3e}");
}

/// At N = 4000 (the paper's packing tiled 2 × 2), where tol = 1e-10 lies below the force floor
/// of the positions, the relaxed central differences still end at minima (within the floor)
/// and every H⁺ modulus agrees with them to 1e-6 relative, as does the Maxwell relation
/// (`inspect --moduli --numeric`; before the floor was recognised it failed with "no stable
/// state found").
#[test]
fn moduli_at_n4000_agree_with_relaxed_differences_below_the_force_floor() {
    let packing = common::tiled(&chargran::io::read_extxyz(&common::example_path()).unwrap(), 2);
    let dir = common::tmp("moduli-n4000");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("n4000.xyz");
    chargran::io::write_extxyz(&path, &packing).unwrap();
    check_inspect_moduli_against_relaxed_differences(&path);
    let _ = std::fs::remove_dir_all(&dir);
}

/// At N = 10⁴ (examples/packing_n10000_seed1.xyz, `prepare --n 10000 --seed 1`), on the
/// sparse route, the same check.
#[test]
#[ignore = "slow: about 64 sparse relaxations at N = 10⁴ (4.3 min, 2.1 GB on 2 cores); run with --ignored"]
fn moduli_at_n10000_agree_with_relaxed_differences() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/packing_n10000_seed1.xyz");
    check_inspect_moduli_against_relaxed_differences(&path);
}
