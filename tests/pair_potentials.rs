//! The pair potential as an extension point (src/potential): the generic loops over
//! [`PairTerm`] against finite differences for a second registered potential (harmonic-dsf:
//! harmonic contacts and damped shifted Coulomb), the paper's fast path against the generic loop
//! at N = 1000, and the file keys coming from the potential's parameter list.

mod common;

use chargran::hessian::Hessian;
use chargran::io::{parse_extxyz, read_extxyz};
use chargran::neighbor::{NeighborList, DEFAULT_SKIN};
use chargran::observables::{evaluate, evaluate_reference, Evaluation};
use chargran::potential::{
    interaction_range, lookup, Kernel, Model, Pair, PairPotential, PairTerm, PotentialParams, REGISTRY,
};
use chargran::state::State;
use common::*;

/// Σ over pairs within range of f(pair, r, Φ terms of `pot`) per particle (both ends) and in total.
fn pair_sums(
    state: &State,
    pot: &impl PairTerm,
    list: &NeighborList,
    f: impl Fn(&Pair, f64) -> f64,
) -> (Vec<f64>, f64) {
    let mut per = vec![0.0; state.n()];
    let mut total = 0.0;
    for (i, j) in list.pairs() {
        let (a, b) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
        let r = (dx * dx + dy * dy).sqrt();
        let pair = Pair::of(&state.diameters, &state.charges, i, j);
        if r < pot.cutoff(&pair) {
            let v = f(&pair, r);
            per[i] += v;
            per[j] += v;
            total += v;
        }
    }
    (per, total)
}

/// A small overlapping state (N = 40 in a 14 × 14 box at γ = 0.3, positions tracked over a few
/// images, field on) and the harmonic-dsf potential at its defaults but R_c = 3, so that the box
/// holds its range.
fn harmonic_case() -> (State, Model, NeighborList) {
    let reg = lookup("harmonic-dsf").expect("registered");
    let mut values: Vec<f64> = reg.parameters.iter().map(|p| p.default).collect();
    let rc = reg.parameters.iter().position(|p| p.key == "rc").unwrap();
    values[rc] = 3.0;
    let model = reg.build(&values).unwrap();
    let mut state = random_state(40, 14.0, 0.3, 2);
    state.field = [0.4, -0.3];
    let list =
        NeighborList::new(&state, interaction_range(&model, &state.diameters, &state.charges), DEFAULT_SKIN).unwrap();
    (state, model, list)
}

/// Σ|Φ| over pairs plus Σ|q_i r_i·E|: the magnitude of the terms summed into U, so ~1e-16 of it
/// is U's rounding error; a difference quotient of step h amplifies it by 1/h (1/h² for second
/// differences). Tolerances add 10 ε × this magnitude / h (or / h²) to the relative criterion:
/// the Richardson combination (4 D(h/2) − D(h))/3 weighs errors by up to 5/3 and by 4 for h/2, and
/// each U carries a few ulp of its terms.
fn energy_magnitude(state: &State, model: &Model, list: &NeighborList) -> f64 {
    let (_, pairs) = pair_sums(state, model, list, |p, r| model.terms(r, p).energy.abs());
    let field: f64 = state
        .positions
        .iter()
        .zip(&state.charges)
        .map(|(x, q)| (q * (x[0] * state.field[0] + x[1] * state.field[1])).abs())
        .sum();
    pairs + field
}

fn total_energy(state: &State, model: &Model, list: &NeighborList) -> f64 {
    evaluate_reference(state, model, list).energy_total()
}

fn displaced(state: &State, moves: &[(usize, f64)]) -> State {
    let mut s = state.clone();
    for &(k, h) in moves {
        s.positions[k / 2][k % 2] += h;
    }
    s
}

/// The smallest |r − R_ij| over pairs: a finite difference of step h sees Φ'' = k on one side of
/// contact and 0 on the other when a pair is within h of R_ij, so the test state must keep away.
fn contact_margin(state: &State, list: &NeighborList) -> f64 {
    let mut m = f64::INFINITY;
    for (i, j) in list.pairs() {
        let (a, b) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
        m = m.min(((dx * dx + dy * dy).sqrt() - 0.5 * (state.diameters[i] + state.diameters[j])).abs());
    }
    m
}

/// Generic loop, harmonic contacts: F = −∇U by central differences (one Richardson step) of the
/// total energy, every coordinate, to 1e-8 of the particle's Σ_j |Φ'_ij| + |E| plus the
/// rounding floor of [`energy_magnitude`].
#[test]
fn harmonic_forces_are_minus_gradient_of_total_energy() {
    let (state, model, list) = harmonic_case();
    let h = 1e-3;
    assert!(contact_margin(&state, &list) > 4.0 * h, "a pair is within 4h of contact: choose another seed");
    let ev = evaluate_reference(&state, &model, &list);
    assert!(ev.energy_elastic > 0.0 && ev.energy_electrostatic != 0.0, "both terms must be exercised");
    let (scale, _) = pair_sums(&state, &model, &list, |p, r| model.terms(r, p).d1.abs());
    let field = (state.field[0].powi(2) + state.field[1].powi(2)).sqrt();
    let floor = 10.0 * f64::EPSILON * energy_magnitude(&state, &model, &list) / h;
    let forces = ev.flat_forces();
    let (mut worst, mut worst_rel) = (0.0f64, 0.0f64);
    for k in 0..2 * state.n() {
        let d = |h: f64| {
            (total_energy(&displaced(&state, &[(k, h)]), &model, &list)
                - total_energy(&displaced(&state, &[(k, -h)]), &model, &list))
                / (2.0 * h)
        };
        let fd = -(4.0 * d(h / 2.0) - d(h)) / 3.0;
        let (err, allowed) = ((fd - forces[k]).abs(), 1e-8 * (scale[k / 2] + field) + floor);
        worst = worst.max(err / allowed);
        worst_rel = worst_rel.max(err / (scale[k / 2] + field));
        assert!(
            err <= allowed,
            "F[{k}]: loop {} vs −∂U/∂x by differences {fd} (error {err:e} > {allowed:e})",
            forces[k]
        );
    }
    eprintln!("harmonic-dsf: F vs −∇U: worst error {worst_rel:e} of Σ|Φ'|, {worst:.2} of the allowed");
}

/// Generic Hessian, harmonic contacts: every entry against the mixed central second difference
/// of the total energy, (U(+h_a, +h_b) − U(+h_a, −h_b) − U(−h_a, +h_b) + U(−h_a, −h_b))/(4h²),
/// with one Richardson step, to 1e-6 of the column's largest entry plus the rounding floor.
#[test]
fn harmonic_hessian_is_second_derivative_of_total_energy() {
    let (state, model, list) = harmonic_case();
    let h = 1e-3;
    assert!(contact_margin(&state, &list) > 4.0 * h, "a pair is within 4h of contact: choose another seed");
    let hess = Hessian::assemble(&state, &model, &list).to_dense();
    let floor = 10.0 * f64::EPSILON * energy_magnitude(&state, &model, &list) / (h * h);
    let dim = 2 * state.n();
    let (mut worst, mut worst_rel) = (0.0f64, 0.0f64);
    for a in 0..dim {
        let col_max = (0..dim).map(|b| hess[(b, a)].abs()).fold(0.0, f64::max);
        assert!(col_max > 0.0);
        for b in 0..=a {
            let d = |h: f64| {
                let u = |sa: f64, sb: f64| total_energy(&displaced(&state, &[(a, sa * h), (b, sb * h)]), &model, &list);
                (u(1.0, 1.0) - u(1.0, -1.0) - u(-1.0, 1.0) + u(-1.0, -1.0)) / (4.0 * h * h)
            };
            let fd = (4.0 * d(h / 2.0) - d(h)) / 3.0;
            let (err, allowed) = ((fd - hess[(b, a)]).abs(), 1e-6 * col_max + floor);
            worst = worst.max(err / allowed);
            worst_rel = worst_rel.max(err / col_max);
            assert!(
                err <= allowed,
                "H[{b}, {a}]: assembled {} vs ∂²U by differences {fd} (error {err:e} > {allowed:e})",
                hess[(b, a)]
            );
        }
    }
    eprintln!(
        "harmonic-dsf: H vs ∂²U: worst error {worst_rel:e} of the column's largest entry, {worst:.2} of the allowed"
    );

    // The same columns against −∂F/∂x_a of the generic loop's forces, whose rounding floor
    // (10 ε Σ_pairs |Φ'| / h) is far below that of second differences of U: a sharper check of
    // the small entries (pairs near R_c, weakly bound particles).
    let (_, force_magnitude) = pair_sums(&state, &model, &list, |p, r| model.terms(r, p).d1.abs());
    let floor = 10.0 * f64::EPSILON * force_magnitude / h;
    let forces = |s: &State| evaluate_reference(s, &model, &list).flat_forces();
    let (mut worst, mut worst_rel) = (0.0f64, 0.0f64);
    for a in 0..dim {
        let col_max = (0..dim).map(|b| hess[(b, a)].abs()).fold(0.0, f64::max);
        let d = |h: f64| {
            let (p, m) = (forces(&displaced(&state, &[(a, h)])), forces(&displaced(&state, &[(a, -h)])));
            p.iter().zip(&m).map(|(p, m)| -(p - m) / (2.0 * h)).collect::<Vec<f64>>()
        };
        let (half, full) = (d(h / 2.0), d(h));
        for b in 0..dim {
            let fd = (4.0 * half[b] - full[b]) / 3.0;
            let (err, allowed) = ((fd - hess[(b, a)]).abs(), 1e-8 * col_max + floor);
            worst = worst.max(err / allowed);
            worst_rel = worst_rel.max(err / col_max);
            assert!(
                err <= allowed,
                "H[{b}, {a}]: assembled {} vs −∂F/∂x by differences {fd} (error {err:e} > {allowed:e})",
                hess[(b, a)]
            );
        }
    }
    eprintln!(
        "harmonic-dsf: H vs −∇F: worst error {worst_rel:e} of the column's largest entry, {worst:.2} of the allowed"
    );
}

/// Worst |a − b| / scale over matching entries, asserting each below `tol`.
fn check(a: &[f64], b: &[f64], scale: &[f64], tol: f64, what: &str) -> f64 {
    let mut worst = 0.0f64;
    for k in 0..a.len() {
        let rel = (a[k] - b[k]).abs() / scale[k];
        worst = worst.max(rel);
        assert!(rel <= tol, "{what}[{k}]: {} vs {} ({rel:e})", a[k], b[k]);
    }
    worst
}

/// The fast energy/force/stress loop of the paper's potential (tables in s = r², the vector loop
/// where the CPU has AVX2 + FMA) against the generic loop over the registry's exact `hertz-dsf`,
/// on the N = 1000 example packing; and the fast loop with the exact kernel, which differs from
/// the generic loop only by rounding. Scales: Σ_j |Φ'_ij| per particle for forces, Σ |Φ| of the
/// term for each energy, Σ |Φ'| r for the virial.
fn compare_evaluations(state: &State, fast: &Evaluation, reference: &Evaluation, tol: f64, what: &str) -> f64 {
    let model = state.params.model();
    let list =
        NeighborList::new(state, interaction_range(&model, &state.diameters, &state.charges), DEFAULT_SKIN).unwrap();
    let (fscale, _) = pair_sums(state, &model, &list, |p, r| model.terms(r, p).d1.abs());
    let (_, elas) = pair_sums(state, &model, &list, |p, r| model.elastic.terms(r, p).energy.abs());
    let (_, elec) = pair_sums(state, &model, &list, |p, r| model.electrostatic.terms(r, p).energy.abs());
    let (_, vir) = pair_sums(state, &model, &list, |p, r| model.terms(r, p).d1.abs() * r);
    let fscale: Vec<f64> = fscale.iter().flat_map(|&s| [s, s]).collect();
    let mut worst = check(&fast.flat_forces(), &reference.flat_forces(), &fscale, tol, &format!("{what}: F"));
    worst =
        worst.max(check(&[fast.energy_elastic], &[reference.energy_elastic], &[elas], tol, &format!("{what}: U_elas")));
    worst = worst.max(check(
        &[fast.energy_electrostatic],
        &[reference.energy_electrostatic],
        &[elec],
        tol,
        &format!("{what}: U_elec"),
    ));
    worst = worst.max(check(&fast.virial, &reference.virial, &[vir; 3], tol, &format!("{what}: virial")));
    assert_eq!(fast.energy_field, reference.energy_field);
    worst
}

#[test]
fn fast_evaluation_matches_generic_loop_at_n1000() {
    let state = read_extxyz(&example_path()).unwrap();
    let model = state.params.model();
    let list =
        NeighborList::new(&state, interaction_range(&model, &state.diameters, &state.charges), DEFAULT_SKIN).unwrap();
    assert_eq!(
        list.range(),
        NeighborList::new(&state, PairPotential::new(&state.params).cutoff(), DEFAULT_SKIN).unwrap().range()
    );
    let reference = evaluate_reference(&state, &model, &list);
    let tabulated = evaluate(&state, &PairPotential::new(&state.params), &list);
    let exact = evaluate(&state, &PairPotential::new(&state.params).with_kernel(Kernel::Exact), &list);
    // The tables' own criterion at pair level is 1e-12 of the term's scale; the exact kernel
    // differs from the generic loop by rounding in sums of ~400 terms per particle.
    let wt = compare_evaluations(&state, &tabulated, &reference, 1e-12, "tabulated");
    let we = compare_evaluations(&state, &exact, &reference, 1e-13, "exact kernel");
    eprintln!("fast loop vs generic loop at N = 1000: tabulated {wt:e}, exact kernel {we:e}");
}

/// The Hessian of the paper's potential as the protocols assemble it (tabulated Coulomb in r)
/// against the generic loop over the registry's exact `hertz-dsf`, N = 1000: every pair block and
/// diagonal block to 1e-12 (the tables' pair-level criterion) of the pair's scale below (summed
/// over a particle's pairs for the diagonal).
#[test]
fn fast_hessian_matches_generic_loop_at_n1000() {
    let state = read_extxyz(&example_path()).unwrap();
    let model = state.params.model();
    let fast = PairPotential::new(&state.params);
    let list = NeighborList::new(&state, fast.cutoff(), DEFAULT_SKIN).unwrap();
    let (hr, hf) = (Hessian::assemble(&state, &model, &list), Hessian::assemble(&state, &fast, &list));
    assert_eq!(hr.pairs.len(), hf.pairs.len());
    assert!(hr.pairs.len() > 100_000, "{} pairs", hr.pairs.len());
    // Per pair: |Φ''| + 2|Φ'|/r of each term, the Coulomb term's floored by its floating-point
    // scale (`unit_scale`, |q_i q_j| = 1) as in the tables' pair-level criterion: near R_c
    // Φ_elec vanishes like (R_c − r)⁵ but no formula for it is closer than ~1e-16 of that scale.
    let scale_of = |i: usize, j: usize| {
        let (a, b) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
        let r = (dx * dx + dy * dy).sqrt();
        let (e, c) = model.split_terms(r, &Pair::of(&state.diameters, &state.charges, i, j));
        let u = fast.coulomb.unit_scale(r);
        e.d2.abs() + 2.0 * e.d1.abs() / r + c.d2.abs().max(u.d2) + 2.0 * c.d1.abs().max(u.d1) / r
    };
    let mut diag_scale = vec![0.0; state.n()];
    let mut worst = 0.0f64;
    for (pr, pf) in hr.pairs.iter().zip(&hf.pairs) {
        assert_eq!((pr.0, pr.1), (pf.0, pf.1));
        let (i, j) = (pr.0 as usize, pr.1 as usize);
        let s = scale_of(i, j);
        diag_scale[i] += s;
        diag_scale[j] += s;
        worst = worst.max(check(&pr.2, &pf.2, &[s; 3], 1e-12, &format!("H block ({i}, {j})")));
    }
    for (i, (dr, df)) in hr.diagonal.iter().zip(&hf.diagonal).enumerate() {
        worst = worst.max(check(dr, df, &[diag_scale[i]; 3], 1e-12, &format!("H diagonal block {i}")));
    }
    eprintln!("fast Hessian vs generic loop at N = 1000: worst {worst:e}");
}

/// The registry: unique names and keys, defaults that build, refusals that name the key, and the
/// paper's entry equal to the parameters a state carries.
#[test]
fn registry_entries_build_and_refuse_bad_values() {
    for (k, reg) in REGISTRY.iter().enumerate() {
        assert!(REGISTRY[..k].iter().all(|o| o.name != reg.name), "name {} twice", reg.name);
        let keys: Vec<&str> = reg.parameters.iter().map(|p| p.key).collect();
        for (a, key) in keys.iter().enumerate() {
            assert!(!keys[..a].contains(key), "{}: key {key} twice", reg.name);
        }
        let defaults: Vec<f64> = reg.parameters.iter().map(|p| p.default).collect();
        assert_eq!(reg.build(&defaults).unwrap(), reg.build_default());
        assert!(reg.build(&defaults[1..]).is_err());
        for (a, key) in keys.iter().enumerate() {
            let mut bad = defaults.clone();
            bad[a] = -1.0;
            let msg = reg.build(&bad).unwrap_err();
            assert!(msg.contains(&format!("'{key}'")), "{msg}");
        }
    }
    assert_eq!(REGISTRY[0].name, "hertz-dsf");
    let p = PotentialParams { kn: 123.0, alpha: 0.2, rc: 7.0 };
    assert_eq!(REGISTRY[0].build(&p.values()).unwrap(), p.model());
    assert_eq!(REGISTRY[0].parameters, &PotentialParams::PARAMETERS[..]);
    assert_eq!(
        PotentialParams::from_values(PotentialParams::PARAMETERS.map(|p| p.default)),
        PotentialParams::default()
    );
}

/// A configuration file must carry every parameter of the potential: dropping any one of
/// [`PotentialParams::PARAMETERS`] from the info line is refused, naming that key.
#[test]
fn files_require_every_parameter_key() {
    let text = std::fs::read_to_string(example_path()).unwrap();
    let path = std::path::Path::new("example.xyz");
    assert!(parse_extxyz(&text, path).is_ok());
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let info = lines[1].clone();
    for p in PotentialParams::PARAMETERS {
        let kept: Vec<&str> = info.split(' ').filter(|w| !w.starts_with(&format!("{}=", p.key))).collect();
        assert!(kept.len() < info.split(' ').count(), "the example's info line has no key {}", p.key);
        lines[1] = kept.join(" ");
        let err = parse_extxyz(&lines.join("\n"), path).unwrap_err().to_string();
        assert!(err.contains(&format!("'{}'", p.key)), "{err}");
    }
}
