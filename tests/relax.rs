//! Minimizers: FIRE 2.0 on a closed-form bowl and on a packing, Newton's quadratic convergence,
//! Anderson-accelerated against plain chord iterations,
//! FIRE and the fast path landing on the same minimum, and relaxation next to a saddle.

mod common;

use chargran::control::Control;
use chargran::flat::displace;
use chargran::io::read_extxyz;
use chargran::minimize::{
    accelerated_chord, chord_polish, conjugate_gradient, fire_core, newton_polish, preconditioned_newton, relax,
    FireParams, Method, NewtonOptions, RelaxOptions, Stage, Warm,
};
use chargran::observables::ForceField;
use chargran::response::LinearResponse;
use chargran::sparse::LinearAlgebra;
use chargran::spectrum::Solver;
use chargran::state::State;
use std::path::PathBuf;

fn small_packing() -> State {
    read_extxyz(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/small_packing_n200_rc6.xyz")).unwrap()
}

#[test]
fn fire_minimizes_an_anisotropic_quadratic_bowl() {
    // U = ½ Σ k_i (x_i − c_i)², stiffness ratio 10⁴ like a packing's spectrum.
    let k: Vec<f64> = (0..20).map(|i| 10f64.powf(4.0 * i as f64 / 19.0)).collect();
    let c: Vec<f64> = (0..20).map(|i| (i as f64 * 0.37).sin()).collect();
    let mut x = vec![0.0; 20];
    let eval = |x: &[f64]| {
        let e = x.iter().zip(&k).zip(&c).map(|((x, k), c)| 0.5 * k * (x - c) * (x - c)).sum::<f64>();
        let f = x.iter().zip(&k).zip(&c).map(|((x, k), c)| -k * (x - c)).collect();
        Ok((e, f))
    };
    let params = FireParams::default();
    let trace = fire_core(
        &mut x,
        eval,
        |f| f.iter().all(|v| v.abs() <= 1e-10),
        &params,
        100_000,
        |_, _, _| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    assert!(trace.converged, "FIRE did not converge in {} iterations", trace.iterations);
    for (xi, ci) in x.iter().zip(&c) {
        assert!((xi - ci).abs() < 1e-10);
    }
    // With the kinetic energy removed at each restart, the potential there does not increase.
    for w in trace.restart_energies.windows(2) {
        assert!(w[1] <= w[0] + 1e-12 * w[0].abs().max(1.0), "restart energy rose: {} → {}", w[0], w[1]);
    }
}

#[test]
fn fire_relaxes_a_packing_and_matches_the_fast_path() {
    let base = small_packing();
    let mut ff = ForceField::new(&base).unwrap();
    let mut sheared = base.clone();
    Control::StrainXy.apply(&mut sheared, 1e-4);
    // FIRE alone.
    let mut by_fire = sheared.clone();
    let rf = relax(
        &mut by_fire,
        &mut ff,
        &Solver::default(),
        &RelaxOptions { method: Method::Fire, ..Default::default() },
        None,
    )
    .unwrap();
    assert!(rf.report.converged && rf.report.max_force <= 1e-10 && rf.report.lambda_min > 0.0, "{:?}", rf.report);
    // The fast path: predictor + chord on the base factorization.
    let lr = LinearResponse::new(&base, &mut ff, &Solver::default()).unwrap();
    let mut fast = sheared.clone();
    let pred = lr.factor().solve(&lr.xi);
    displace(&mut fast, &pred, -1e-4);
    let r = relax(
        &mut fast,
        &mut ff,
        &Solver::default(),
        &RelaxOptions::default(),
        Some(Warm { response: &lr, psi_min: None }),
    )
    .unwrap();
    assert!(r.report.converged && r.report.path.starts_with("chord"), "{:?}", r.report);
    // Newton alone, cold.
    let mut newton = sheared.clone();
    let rn = relax(
        &mut newton,
        &mut ff,
        &Solver::default(),
        &RelaxOptions { method: Method::Newton, ..Default::default() },
        None,
    )
    .unwrap();
    assert!(rn.report.converged);
    // Same minimum: the translation is a zero mode, so compare after removing the mean shift.
    for other in [&fast, &newton] {
        let d = common::max_distance_modulo_translation(&by_fire, other);
        assert!(d <= 1e-9, "minima differ by {d}");
    }
}

/// The small packing's force field and factorized response, and the state a shear step of
/// Δγ = 2·10⁻⁴ with the linear-response predictor starts from: a step large enough for
/// contacts to change, so the base factorization is only approximate there.
fn contact_changing_step() -> (ForceField, LinearResponse, State) {
    let base = small_packing();
    let mut ff = ForceField::new(&base).unwrap();
    let lr = LinearResponse::new(&base, &mut ff, &Solver::default()).unwrap();
    let mut start = base.clone();
    Control::StrainXy.apply(&mut start, 2e-4);
    displace(&mut start, &lr.factor().solve(&lr.xi), -2e-4);
    (ff, lr, start)
}

#[test]
fn accelerated_chord_reaches_the_minimum_of_plain_chord_in_fewer_iterations() {
    let (mut ff, lr, start) = contact_changing_step();
    let mut plain = start.clone();
    let rp = chord_polish(&mut plain, &mut ff, lr.factor(), 1e-10, 500, false).unwrap();
    let mut fast = start.clone();
    let ra = accelerated_chord(&mut fast, &mut ff, lr.factor(), 1e-10, 500, false).unwrap();
    assert!(
        rp.converged && ra.converged,
        "plain {} its to {:e}, Anderson {} its to {:e}",
        rp.iterations,
        rp.max_force,
        ra.iterations,
        ra.max_force
    );
    assert!(ra.iterations < rp.iterations, "Anderson {} vs plain {}", ra.iterations, rp.iterations);
    let d = common::max_distance_modulo_translation(&plain, &fast);
    assert!(d <= 1e-9, "minima differ by {d}");
}

/// Conjugate gradients on the Hessian of a sheared, relaxed state preconditioned with the
/// factorization of the unsheared one solve H x = b to the solution of the state's own
/// factorization; with the own factorization as preconditioner they take one or two
/// iterations; on a negative-definite operator they stop at the first direction instead of
/// returning its "solution".
#[test]
fn conjugate_gradient_with_a_lagged_preconditioner_solves_the_new_hessian() {
    use chargran::hessian::Hessian;
    let base = small_packing();
    let mut ff = ForceField::new(&base).unwrap();
    let old = LinearResponse::new(&base, &mut ff, &Solver::default()).unwrap();
    let mut s = base.clone();
    Control::StrainXy.apply(&mut s, 5e-4);
    assert!(relax(&mut s, &mut ff, &Solver::default(), &RelaxOptions::default(), None).unwrap().report.converged);
    let new = LinearResponse::new(&s, &mut ff, &Solver::default()).unwrap();
    let b = {
        let mut b = new.xi.clone();
        chargran::flat::project_out_translations(&mut b);
        b
    };
    let direct = new.factor().solve(&b);
    use chargran::flat::norm;
    let rel_diff = |x: &[f64]| norm(&x.iter().zip(&direct).map(|(a, b)| a - b).collect::<Vec<_>>()) / norm(&direct);
    let lagged = conjugate_gradient(&new.hessian, old.factor(), &b, 1e-13, 0.0, 200);
    let x = lagged.solution.as_deref().expect("CG converges on a positive-definite H");
    eprintln!("lagged preconditioner: {} iterations, relative difference {:e}", lagged.iterations, rel_diff(x));
    assert!(rel_diff(x) <= 1e-9, "{:e}", rel_diff(x));
    assert!(lagged.iterations > 2, "the lagged factorization is not the new one: {}", lagged.iterations);
    let own = conjugate_gradient(&new.hessian, new.factor(), &b, 1e-13, 0.0, 200);
    assert!(own.iterations <= 2, "exact preconditioner: {} iterations", own.iterations);
    assert!(rel_diff(own.solution.as_deref().unwrap()) <= 1e-9);
    let negated = Hessian {
        n: new.hessian.n,
        pairs: new.hessian.pairs.iter().map(|&(i, j, b)| (i, j, b.map(|x| -x))).collect(),
        diagonal: new.hessian.diagonal.iter().map(|b| b.map(|x| -x)).collect(),
        contacts: new.hessian.contacts.clone(),
    };
    let refused = conjugate_gradient(&negated, new.factor(), &b, 1e-13, 0.0, 200);
    assert!(refused.solution.is_none() && refused.iterations == 1, "{} iterations", refused.iterations);
}

/// Preconditioned Newton from the state the chord test starts from (a step that changes
/// contacts) reaches the chord iterations' minimum in at most 4 Newton steps, each costing a
/// few CG iterations on the base factorization.
#[test]
fn preconditioned_newton_reaches_the_chord_minimum() {
    let (mut ff, lr, start) = contact_changing_step();
    let mut plain = start.clone();
    assert!(chord_polish(&mut plain, &mut ff, lr.factor(), 1e-10, 500, false).unwrap().converged);
    let mut krylov = start.clone();
    let rk = preconditioned_newton(&mut krylov, &mut ff, lr.factor(), 1e-10, 8).unwrap();
    eprintln!(
        "{} Newton steps, {} CG iterations, max|F| {:e}",
        rk.chord.iterations, rk.cg_iterations, rk.chord.max_force
    );
    assert!(rk.chord.converged && rk.chord.max_force <= 1e-10, "{rk:?}");
    assert!(rk.chord.iterations <= 4, "{} Newton steps", rk.chord.iterations);
    let d = common::max_distance_modulo_translation(&plain, &krylov);
    assert!(d <= 1e-9, "minima differ by {d}");
}

#[test]
fn newton_converges_quadratically_near_a_minimum() {
    let base = small_packing();
    let mut ff = ForceField::new(&base).unwrap();
    let mut s = base.clone();
    Control::StrainXy.apply(&mut s, 1e-4);
    let rep = newton_polish(&mut s, &mut ff, &Solver::default(), &NewtonOptions::to_floor(1e-10, 20)).unwrap();
    assert!(rep.converged);
    let h = &rep.history;
    let floor = *h.last().unwrap();
    let mut checked = 0;
    for w in h.windows(2) {
        // In the asymptotic regime and above the round-off floor (the last, stalled value):
        // F_{k+1} ≤ C F_k².
        if w[0] < 1e-2 && w[1] > 10.0 * floor {
            assert!(w[1] <= 1e3 * w[0] * w[0], "not quadratic: {} → {} (history {h:?})", w[0], w[1]);
            checked += 1;
        }
    }
    assert!(checked >= 1, "no iteration in the asymptotic regime: {h:?}");
}

/// The relaxed `base` as a stable point.
fn relaxed_point(base: &State, ff: &mut ForceField, opts: &RelaxOptions) -> chargran::branch::Point {
    let mut s = base.clone();
    let r = relax(&mut s, ff, &Solver::default(), opts, None).unwrap();
    chargran::branch::Point::from_relaxed(s, r, ff).unwrap().unwrap()
}

/// A regular AQS shear step of Δγ = 1e-4 from `from`, with the default event criterion.
fn shear_step(from: &chargran::branch::Point, ff: &mut ForceField, opts: &RelaxOptions) -> chargran::branch::Step {
    chargran::branch::regular_step(
        from,
        ff,
        &Solver::default(),
        Control::StrainXy,
        1e-4,
        opts,
        chargran::events::EVENT_DISPLACEMENT,
    )
    .unwrap()
}

#[test]
fn relaxation_next_to_a_saddle_ends_at_a_minimum() {
    // Shear the small packing to its first plastic event, bracket it, and start just past the
    // onset from the last stable state: the saddle and the minimum have just annihilated.
    let base = small_packing();
    let mut ff = ForceField::new(&base).unwrap();
    let opts = RelaxOptions::default();
    let mut cur = relaxed_point(&base, &mut ff, &opts);
    let mut prev = cur.clone();
    let mut found = None;
    for _ in 0..400 {
        let step = shear_step(&cur, &mut ff, &opts);
        if step.event {
            found = Some(step.point);
            break;
        }
        prev = std::mem::replace(&mut cur, step.point);
    }
    let after = found.expect("an event within γ = 0.04");
    let a = chargran::events::analyse_event(
        1,
        &prev,
        &cur,
        &after,
        &mut ff,
        &Solver::default(),
        Control::StrainXy,
        1e-4,
        1e-10,
        &Default::default(),
    )
    .unwrap();
    let last = a.state.clone().unwrap();
    let mut s = last.clone();
    Control::StrainXy.apply(&mut s, (a.bracketing.bracket[1] - last.cell.strain_xy) + 1e-12);
    let r = relax(&mut s, &mut ff, &Solver::default(), &opts, None).unwrap();
    assert!(r.report.converged, "{:?}", r.report);
    assert!(r.report.max_force <= 1e-10 && r.report.lambda_min > 0.0, "{:?}", r.report);
    let u =
        chargran::branch::nonaffine_displacement(&last, &s, Control::StrainXy, s.cell.strain_xy - last.cell.strain_xy);
    assert!(
        chargran::flat::max_particle_norm(&u) > chargran::events::EVENT_DISPLACEMENT,
        "did not leave the old basin"
    );
}

#[test]
fn the_flow_criterion_stops_a_packing_that_flows_and_changes_nothing_else() {
    // Far above breakdown the ± charges drift apart: there is no minimum, and FIRE would run to
    // its cap. With the criterion the relaxation stops once the mean move passes 1 d.
    let mut flowing = small_packing();
    flowing.field = [100.0, 0.0];
    let mut ff = ForceField::new(&flowing).unwrap();
    let opts = RelaxOptions { max_iter: 50_000, flow_displacement: Some(1.0), ..Default::default() };
    let start = flowing.clone();
    let r = relax(&mut flowing, &mut ff, &Solver::default(), &opts, None).unwrap();
    let flow = r.report.flowed.expect("the criterion stopped it");
    assert!(!r.report.converged && r.report.path.ends_with("fire+flows"), "{:?}", r.report);
    assert!(r.report.iterations < opts.max_iter, "{:?}", r.report);
    let moved = chargran::minimize::mean_displacement(&flowing.flat_positions(), &start.flat_positions());
    assert_eq!(moved, flow.mean_displacement);
    assert!(moved > 1.0 && flow.criterion == 1.0);
    let message = r.report.ensure_converged().unwrap_err().to_string();
    assert!(message.contains("the packing flows"), "{message}");
    // Without the criterion, the same iterations give the same state bit for bit (the criterion
    // only reads the positions), and the relaxation is not converged there either.
    let mut free = start.clone();
    let mut ff = ForceField::new(&free).unwrap();
    let cap = RelaxOptions { max_iter: r.report.iterations, ..Default::default() };
    let rf = relax(&mut free, &mut ff, &Solver::default(), &cap, None).unwrap();
    assert!(!rf.report.converged && rf.report.flowed.is_none(), "{:?}", rf.report);
    assert_eq!(free.positions, flowing.positions);
    // A regular relaxation (a small shear step) is unchanged by the criterion.
    let mut sheared = small_packing();
    Control::StrainXy.apply(&mut sheared, 1e-3);
    let mut with = sheared.clone();
    let mut ff = ForceField::new(&sheared).unwrap();
    let a = relax(
        &mut with,
        &mut ff,
        &Solver::default(),
        &RelaxOptions { flow_displacement: Some(1.0), ..Default::default() },
        None,
    )
    .unwrap();
    let b = relax(&mut sheared, &mut ff, &Solver::default(), &RelaxOptions::default(), None).unwrap();
    assert!(a.report.converged && a.report.flowed.is_none());
    assert_eq!((with.positions, a.report.iterations), (sheared.positions, b.report.iterations));
}

/// The force floor (MODEL.md, "The force floor") has the scale it claims: moving every
/// coordinate by one f64 spacing up or down (at random) changes max|F| by the order of the
/// estimate, at N = 1000 and at N = 4000 (the paper's packing tiled 2 × 2, whose coordinates
/// are twice as large). At the paper's N = 1000 it lies below the default tol = 1e-10, so runs
/// there never end at the floor.
#[test]
fn the_force_floor_is_the_force_change_of_one_ulp_moves() {
    use chargran::hessian::Hessian;
    use chargran::minimize::force_floor;
    let paper = read_extxyz(&common::example_path()).unwrap();
    let mut floors = Vec::new();
    for s in [paper.clone(), common::tiled(&paper, 2)] {
        let ff = ForceField::new(&s).unwrap();
        let h = Hessian::assemble(&s, &ff.potential, &ff.list);
        let floor = force_floor(&s, &h);
        let f0 = ff.clone().evaluate(&s).unwrap().flat_forces();
        let mut rng = common::Rng(7);
        let mut moved = s.clone();
        for p in moved.positions.iter_mut() {
            for x in p.iter_mut() {
                *x = if rng.uniform() < 0.5 { x.next_up() } else { x.next_down() };
            }
        }
        let f1 = ff.clone().evaluate(&moved).unwrap().flat_forces();
        let change = f0.iter().zip(&f1).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        eprintln!("N = {}: floor {floor:.3e}, one-ulp moves change F by {change:.3e}", s.n());
        assert!(
            change > 0.25 * floor && change < 4.0 * floor,
            "N = {}: one-ulp moves change F by {change:.3e}, floor {floor:.3e}",
            s.n()
        );
        floors.push(floor);
    }
    assert!(floors[0] < 1e-10, "N = 1000: floor {:.3e}", floors[0]);
    assert!(floors[1] > 1e-10, "N = 4000: floor {:.3e}", floors[1]);
}

/// At N = 4000 on the sparse route an AQS step's chord iterations stall within the force floor, above tol = 1e-10
/// (the floor there is 1.7e-10). `relax` accepts that state as the minimum, with λ_min > 0 and
/// no refactorization for Newton, and records the floor; Newton polishing the same predicted
/// state, allowed to stop at the floor, lands on the same minimum.
#[test]
fn an_aqs_step_at_n4000_ends_at_the_force_floor_without_newton() {
    use chargran::minimize::force_floor;
    let base = common::tiled(&read_extxyz(&common::example_path()).unwrap(), 2);
    let mut ff = ForceField::new(&base).unwrap();
    let lr0 = LinearResponse::new(&base, &mut ff, &Solver::new(LinearAlgebra::Sparse)).unwrap();
    let psi0 = lr0.factor().lowest_modes(1, None, 1e-10).unwrap().vectors.remove(0);
    let mut predicted = base.clone();
    predicted.cell.shear_affinely(&mut predicted.positions, 1e-4);
    lr0.predict(&base, Control::StrainXy, 1e-4, &mut predicted);
    let mut s = predicted.clone();
    let opts = RelaxOptions::default();
    let r = relax(
        &mut s,
        &mut ff,
        &Solver::new(LinearAlgebra::Sparse),
        &opts,
        Some(Warm { response: &lr0, psi_min: Some(&psi0) }),
    )
    .unwrap();
    let rep = &r.report;
    assert!(rep.converged && rep.lambda_min > 0.0, "{rep:?}");
    assert_eq!(rep.path, "chord", "{rep:?}");
    let floor = force_floor(&s, &r.response.as_ref().unwrap().hessian);
    assert!(rep.max_force <= floor, "{rep:?}, floor {floor:.3e}");
    if rep.max_force > opts.tol {
        let recorded = rep.force_floor.expect("a minimum above tol records its floor");
        assert!(rep.max_force <= recorded, "{rep:?}");
    } else {
        assert!(rep.force_floor.is_none());
    }
    let mut n = predicted.clone();
    let nrep = newton_polish(
        &mut n,
        &mut ff,
        &Solver::new(LinearAlgebra::Sparse),
        &NewtonOptions::to_tolerance(opts.tol, 20).accepting_force_floor(),
    )
    .unwrap();
    assert!(nrep.converged, "Newton: max|F| {:.3e}", nrep.max_force);
    let dr = common::max_distance_modulo_translation(&s, &n);
    eprintln!("chord: max|F| {:.3e} (floor {floor:.3e}); Newton: {:.3e}; |Δr| {dr:.3e}", rep.max_force, nrep.max_force);
    assert!(dr < 1e-9, "chord and Newton minima differ by {dr:.3e}");
}

/// The shear protocol's fast path on the sparse route (`branch::fast_step`: predictor, chord on the last
/// factorization, at most one refactorization) finds the minimum of an AQS step at N = 4000,
/// where tol = 1e-10 lies below the force floor: its chord stalls within the floor and the
/// step is taken there, instead of falling back to guarded Newton and relaxation (which cost
/// a shear step ~10× more before). The minimum agrees with Newton's from the same start.
#[test]
fn the_protocol_fast_path_takes_an_aqs_step_at_n4000() {
    use chargran::branch::{fast_step, Point};
    let base = common::tiled(&read_extxyz(&common::example_path()).unwrap(), 2);
    let mut ff = ForceField::new(&base).unwrap();
    let mut s = base.clone();
    let relaxed = relax(&mut s, &mut ff, &Solver::new(LinearAlgebra::Sparse), &RelaxOptions::default(), None).unwrap();
    let from = Point::from_relaxed(s, relaxed, &mut ff).unwrap().expect("a stable packing");
    let p = fast_step(&from, &mut ff, &Solver::new(LinearAlgebra::Sparse), Control::StrainXy, 1e-4, 1e-10)
        .unwrap()
        .expect("the fast path takes the step");
    let floor = chargran::minimize::force_floor(&p.state, &p.response.hessian);
    assert!(
        p.evaluation.max_force() <= floor && p.lambda_min > 0.0,
        "max|F| {:.3e}, floor {floor:.3e}",
        p.evaluation.max_force()
    );
    let mut n = from.state.clone();
    n.cell.shear_affinely(&mut n.positions, 1e-4);
    newton_polish(
        &mut n,
        &mut ff,
        &Solver::new(LinearAlgebra::Sparse),
        &NewtonOptions::to_tolerance(1e-10, 20).accepting_force_floor(),
    )
    .unwrap();
    let dr = common::max_distance_modulo_translation(&p.state, &n);
    assert!(dr < 1e-9, "fast path and Newton minima differ by {dr:.3e}");
}

/// On the sparse route `relax` leaves a state far from a minimum (max|F| > 1) to FIRE before
/// Newton, whose sparse factorizations would crawl there; from nearer a minimum (an affine
/// shear step), and on the dense route from anywhere, Newton goes first. Both routes reach a stable minimum.
#[test]
fn sparse_relaxation_starts_with_fire_far_from_a_minimum() {
    use chargran::sparse::LinearAlgebra;
    let base = small_packing();
    let mut far = base.clone();
    for (i, p) in far.positions.iter_mut().enumerate() {
        p[0] += 0.05 * (i as f64 * 1.7).sin();
        p[1] += 0.05 * (i as f64 * 2.3).cos();
    }
    let mut near = base.clone();
    Control::StrainXy.apply(&mut near, 1e-4);
    for (start, label) in [(&far, "far"), (&near, "near")] {
        let mut ff = ForceField::new(start).unwrap();
        let f0 = ff.evaluate(start).unwrap().max_force();
        for route in [LinearAlgebra::Dense, LinearAlgebra::Sparse] {
            let mut s = start.clone();
            let r = relax(&mut s, &mut ff, &Solver::new(route), &RelaxOptions::default(), None).unwrap();
            assert!(r.report.converged && r.report.lambda_min > 0.0, "{label}, {route}: {:?}", r.report);
            let fire_first = route == LinearAlgebra::Sparse && f0 > 1.0;
            eprintln!("{label} (max|F| = {f0:.2e}), {route}: {}", r.report.path);
            assert_eq!(r.report.path.starts_with("fire+newton"), fire_first, "{label}, {route}: {:?}", r.report);
            assert_eq!(r.report.path.starts_with("newton"), !fire_first, "{label}, {route}: {:?}", r.report);
        }
        assert!(label == "near" || f0 > 1.0, "the far start is not far: max|F| = {f0:e}");
        assert!(label == "far" || f0 < 1.0, "the near start is not near: max|F| = {f0:e}");
    }
}

/// On the sparse route a relaxation whose first Newton attempt fails (the affine state of a
/// shear step past a plastic event) goes on by FIRE only down to max|F| = 1e-2 before Newton is
/// tried again, as after a start far from a minimum, not down to 1e-4: the last two decades of
/// FIRE are where it crawls along the soft modes. The relaxation is checked step for step
/// against that composition of the public minimizers, at the first event of the small packing's
/// shear where Newton's first attempt (20 iterations on the sparse route) fails.
#[test]
fn sparse_relaxation_after_a_failed_newton_attempt_hands_off_to_fire_at_1e_2() {
    use chargran::minimize::fire;
    use chargran::sparse::LinearAlgebra;
    let base = small_packing();
    let mut ff = ForceField::new(&base).unwrap();
    let opts = RelaxOptions::default();
    let first_newton = NewtonOptions::to_tolerance(opts.tol, 20).allowing_indefinite(true).accepting_force_floor();
    let sparse = Solver::new(LinearAlgebra::Sparse);
    let mut cur = relaxed_point(&base, &mut ff, &opts);
    let mut found = None;
    for k in 1..=1500 {
        let step = shear_step(&cur, &mut ff, &opts);
        if step.event {
            let mut start = cur.state.clone();
            Control::StrainXy.apply(&mut start, 1e-4);
            let mut sparse_ff = ForceField::new(&start).unwrap();
            assert!(sparse_ff.evaluate(&start).unwrap().max_force() < 1.0, "step {k} starts far from a minimum");
            let mut first = start.clone();
            match newton_polish(&mut first, &mut sparse_ff, &sparse, &first_newton) {
                Ok(rep) if rep.converged => {}
                Ok(rep) => {
                    found = Some((k, start, first, rep.iterations, sparse_ff));
                    break;
                }
                Err(_) => {
                    found = Some((k, start.clone(), start, 0, sparse_ff));
                    break;
                }
            }
        }
        cur = step.point;
    }
    let (k, start, after_newton, newton_iterations, mut ff) =
        found.expect("no event to γ = 0.15 where the first Newton attempt fails");
    // A fresh force field, so that its neighbour list goes through what `ff`'s did.
    let mut relax_ff = ForceField::new(&start).unwrap();
    let mut s = start.clone();
    let r = relax(&mut s, &mut relax_ff, &sparse, &opts, None).unwrap();
    assert!(r.report.converged, "step {k}: {:?}", r.report);
    assert_eq!(r.report.path, "newton+fire+newton", "step {k}: {:?}", r.report);
    assert_eq!(r.report.stages, [Stage::Newton, Stage::Fire, Stage::Newton]);
    // The same path by hand: FIRE from the failed attempt's last iterate to 1e-2, then Newton.
    let mut by_hand = after_newton;
    let f = fire(&mut by_hand, &mut ff, &opts.fire, 1e-2, opts.max_iter - newton_iterations, |_| false).unwrap();
    assert!(f.converged);
    let at_handoff = by_hand.clone();
    let second_newton = NewtonOptions::to_tolerance(opts.tol, 50).allowing_indefinite(true).accepting_force_floor();
    let second = newton_polish(&mut by_hand, &mut ff, &sparse, &second_newton).unwrap();
    assert!(second.converged);
    assert_eq!(r.report.iterations, newton_iterations + f.iterations + second.iterations, "step {k}");
    assert_eq!(s.positions, by_hand.positions, "step {k}: relax and the composition end apart");
    // What FIRE would have added from there down to the old hand-off at 1e-4 (reported only).
    let mut deeper = at_handoff;
    let more = fire(&mut deeper, &mut ff, &opts.fire, 1e-4, opts.max_iter, |_| false).unwrap();
    eprintln!(
        "step {k}: Newton {newton_iterations}, FIRE to 1e-2 {}, Newton {}; FIRE from 1e-2 to 1e-4 would add {}",
        f.iterations, second.iterations, more.iterations
    );
}
