//! The preconditioned route (`--linear-algebra preconditioned`: no factor of H; conjugate
//! gradients and Davidson's method preconditioned by the Cholesky factor of H's contact
//! network, `spectrum::precondition`) against the dense route on the paper's packing (N = 1000):
//! λ_min, the 10 lowest modes and every modulus, relaxed minima, a shear branch; an unstable
//! state refused as on the other routes, and its lowest mode found all the same.

mod common;

use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::observables::ForceField;
use chargran::response::LinearResponse;
use chargran::sparse::LinearAlgebra;
use chargran::spectrum::{dense_modes, Solver};
use chargran::state::State;
use common::*;

fn example_packing() -> State {
    read_extxyz(&example_path()).unwrap()
}

/// λ_min, the 10 lowest modes and every modulus on the preconditioned route agree with the
/// dense route to 1e-10 relative, with a handful of CG iterations per solve.
#[test]
fn n1000_modes_and_moduli_agree_with_the_dense_route() {
    let s = example_packing();
    let (dense, pre) = (Solver::new(LinearAlgebra::Dense), Solver::new(LinearAlgebra::Preconditioned));
    let (mut ffd, mut ffp) = (ForceField::new(&s).unwrap(), ForceField::new(&s).unwrap());
    let lrd = LinearResponse::new(&s, &mut ffd, &dense).unwrap();
    let lrp = LinearResponse::new(&s, &mut ffp, &pre).unwrap();
    let stats = lrp.factor().iterative_statistics().expect("the preconditioned route");
    eprintln!("N = 1000: positive-definiteness check by Davidson: {} block solves by P", stats.check_solves);
    assert_eq!(lrp.factor().fallback(), None);

    let md = lrd.factor().lowest_modes(10, None, 1e-10).unwrap();
    let mp = lrp.factor().lowest_modes(10, None, 1e-10).unwrap();
    let worst = mp.values.iter().zip(&md.values).fold(0.0f64, |m, (a, b)| m.max(((a - b) / b).abs()));
    eprintln!("N = 1000: 10 lowest modes, preconditioned vs dense: max relative difference {worst:e}");
    assert!(worst <= 1e-10, "10 lowest modes: {worst:e}");
    // λ_min alone is the check's Davidson mode.
    let lowest = lrp.factor().lowest_modes(1, None, 1e-10).unwrap();
    let r = ((lowest.values[0] - md.values[0]) / md.values[0]).abs();
    let overlap = chargran::flat::dot(&lowest.vectors[0], &md.vectors[0]).abs();
    eprintln!("N = 1000: λ_min by Davidson on P: relative difference {r:e}, 1 − |Ψ·Ψ'| = {:e}", 1.0 - overlap);
    assert!(r <= 1e-10 && 1.0 - overlap <= 1e-10);

    let worst = worst_relative_difference(&lrd.moduli(&s, md.values[0]), &lrp.moduli(&s, lowest.values[0]));
    eprintln!("N = 1000: moduli, preconditioned vs dense: max relative difference {:e} ({})", worst.0, worst.1);
    assert!(worst.0 <= 1e-10, "modulus {}: {:e}", worst.1, worst.0);
    let stats = lrp.factor().iterative_statistics().unwrap();
    let per_solve = stats.iterations as f64 / stats.solves as f64;
    eprintln!("N = 1000: {} CG solves, {per_solve:.1} iterations each, {} fallbacks", stats.solves, stats.fallbacks);
    assert_eq!(stats.fallbacks, 0);
    assert!(per_solve <= 20.0, "{per_solve} CG iterations per solve: P does not precondition H");
}

/// A sheared packing (Δγ = 2e-3, some contacts change) relaxes to the same minimum on the
/// preconditioned route as on the dense one: max|Δr| modulo the uniform translation, λ_min and
/// U to 1e-10.
#[test]
fn n1000_relaxed_minima_agree_with_the_dense_route() {
    let mut base = example_packing();
    base.cell.shear_affinely(&mut base.positions, 2e-3);
    let routes = [LinearAlgebra::Dense, LinearAlgebra::Preconditioned];
    let (d, dl, de) = relaxed_minima_differences(&base, routes, "N = 1000 after Δγ = 2e-3", |route, r| {
        let factor = r.response.as_ref().unwrap().factor();
        assert_eq!(factor.iterative_statistics().is_some(), route == LinearAlgebra::Preconditioned);
    });
    assert!(d <= 1e-10 && dl <= 1e-10 && de <= 1e-10);
}

/// At N = 4000 (the paper's packing tiled 2 × 2: a minimum of the larger box) against the direct
/// sparse route: λ_min and Ψ_min, every modulus, and the minimum relaxed after an affine shear of
/// 2e-3 (trust-region Newton–CG on the preconditioned route, Newton on the sparse factor) to
/// 1e-10 relative.
#[test]
fn n4000_modes_moduli_and_minima_agree_with_the_direct_sparse_route() {
    let s = tiled(&example_packing(), 2);
    let (sparse, pre) = (Solver::new(LinearAlgebra::Sparse), Solver::new(LinearAlgebra::Preconditioned));
    let (mut ffs, mut ffp) = (ForceField::new(&s).unwrap(), ForceField::new(&s).unwrap());
    let lrs = LinearResponse::new(&s, &mut ffs, &sparse).unwrap();
    let lrp = LinearResponse::new(&s, &mut ffp, &pre).unwrap();
    assert!(lrs.factor().is_sparse());
    assert_eq!(lrp.factor().fallback(), None);
    let ms = lrs.factor().lowest_modes(1, None, 1e-10).unwrap();
    let mp = lrp.factor().lowest_modes(1, None, 1e-10).unwrap();
    let (ls, psi_s, lp, psi_p) = (ms.values[0], &ms.vectors[0], mp.values[0], &mp.vectors[0]);
    let r = ((lp - ls) / ls).abs();
    let overlap = chargran::flat::dot(psi_s, psi_p).abs();
    eprintln!("N = 4000: λ_min {ls:.6e}, preconditioned vs sparse {r:e}, 1 − |Ψ·Ψ'| = {:e}", 1.0 - overlap);
    assert!(r <= 1e-10 && 1.0 - overlap <= 1e-8);
    let worst = worst_relative_difference(&lrs.moduli(&s, ls), &lrp.moduli(&s, lp));
    eprintln!("N = 4000: moduli, preconditioned vs sparse: max relative difference {:e} ({})", worst.0, worst.1);
    assert!(worst.0 <= 1e-10, "modulus {}: {:e}", worst.1, worst.0);

    let mut sheared = s.clone();
    sheared.cell.shear_affinely(&mut sheared.positions, 2e-3);
    let routes = [LinearAlgebra::Sparse, LinearAlgebra::Preconditioned];
    let (d, dl, de) = relaxed_minima_differences(&sheared, routes, "N = 4000 after Δγ = 2e-3", |route, r| {
        if route == LinearAlgebra::Preconditioned {
            assert!(r.report.path.starts_with("trust-region"), "{}", r.report.path);
        }
    });
    assert!(d <= 1e-10 && dl <= 1e-10 && de <= 1e-10);
}

/// `chargran shear` on both routes, `steps` AQS steps with Δγ = 1e-4 and the event analysis on:
/// energies and stresses step by step to 1e-10 relative, the same steps flagged as events, and
/// each event's onset inside the other route's bracket.
fn shear_branch_agrees_with_the_dense_route(steps: usize) {
    use chargran::rundir::steps::read_steps;
    let input = example_path();
    let mut rows = Vec::new();
    let mut events = Vec::new();
    for route in ["dense", "preconditioned"] {
        let dir = tmp(&format!("preconditioned-shear-{steps}-{route}"));
        let steps = steps.to_string();
        run_ok(&[
            "shear",
            input.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
            "--steps",
            &steps,
            "--quiet",
            "--linear-algebra",
            route,
        ]);
        let settings = std::fs::read_to_string(dir.join("run.toml")).unwrap();
        assert!(settings.contains(&format!("linear_algebra = \"{route}\"")), "run.toml records the route");
        rows.push(read_steps(&dir.join("steps.csv")).unwrap().rows().to_vec());
        let text = std::fs::read_to_string(dir.join("events.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let brackets: Vec<[f64; 5]> = v["events"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                let b = &e["bracket"];
                let end = |k: usize| b[k].as_f64().unwrap_or(f64::NAN);
                let num = |key: &str| e[key].as_f64().unwrap_or(f64::NAN);
                // The drops compare the two minima at the bracket's upper end.
                assert_eq!(num("post_event_control"), end(1), "{route}: {e}");
                [end(0), end(1), num("onset"), num("stress_drop"), num("energy_drop")]
            })
            .collect();
        events.push(brackets);
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert_eq!(rows[0].len(), steps + 1);
    assert_eq!(rows[1].len(), steps + 1);
    let worst = worst_energy_and_stress_difference(&rows[0], &rows[1]);
    eprintln!(
        "N = 1000, {steps} shear steps: energies and stresses, max relative difference {:e} ({})",
        worst.0, worst.1
    );
    assert!(worst.0 <= 1e-10, "{}: {:e}", worst.1, worst.0);
    assert_eq!(events[0].len(), events[1].len(), "the same number of events");
    for (k, (d, p)) in events[0].iter().zip(&events[1]).enumerate() {
        eprintln!("event {k}: dense bracket [{}, {}], preconditioned [{}, {}]", d[0], d[1], p[0], p[1]);
        // An open end (null) on one route is one on the other.
        assert_eq!([d[0].is_nan(), d[1].is_nan()], [p[0].is_nan(), p[1].is_nan()], "event {k}: open ends");
        if d[0].is_nan() || d[1].is_nan() {
            continue;
        }
        // Each bracket is 1e-13 wide: the two must overlap within their widths.
        let width = (d[1] - d[0]).max(p[1] - p[0]);
        assert!(d[0] <= p[1] + width && p[0] <= d[1] + width, "event {k}: brackets {d:?} and {p:?} apart");
        // The same drops, from the same two minima. The lower ends lie at distances D ≤ 1e-13 from
        // the onset that differ between the routes, and a state there sits ~√D along Ψ_min from
        // the saddle-node (the √ law), so its σ^xy and U differ by up to ~3e-7 of the mode's
        // share of them: 1e-5 of the drop.
        for i in [3, 4] {
            eprintln!(
                "event {k}: drop {} relative difference {:e}",
                ["σ", "U"][i - 3],
                (d[i] - p[i]).abs() / d[i].abs()
            );
            assert!((d[i] - p[i]).abs() <= 1e-5 * d[i].abs(), "event {k}: drops {d:?} and {p:?}");
        }
    }
}

/// 20 AQS steps, event analysis on.
#[test]
fn n1000_shear_branch_agrees_with_the_dense_route() {
    shear_branch_agrees_with_the_dense_route(20);
}

/// 100 AQS steps, event analysis on (the events near γ = 0.004 and on).
#[test]
#[ignore = "slow: two 100-step shear runs at N = 1000 with their events; run with --ignored"]
fn n1000_shear_branch_of_100_steps_agrees_with_the_dense_route() {
    shear_branch_agrees_with_the_dense_route(100);
}

/// An unstable state (a random packing a few FIRE steps into its relaxation) is refused by the
/// preconditioned factorization as by the dense one (the same error kind), and its lowest mode
/// is Davidson's on H itself, the dense eigensolver's to 1e-9.
#[test]
fn an_unstable_state_is_refused_and_its_lowest_mode_found() {
    use chargran::minimize::{fire, FireParams};
    let mut s = random_state(64, 9.6, 0.0, 5);
    s.params.rc = 4.0;
    let mut ff = ForceField::new(&s).unwrap();
    fire(&mut s, &mut ff, &FireParams::default(), 1e-12, 200, |_| false).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    let reference = dense_modes(&h, 1).unwrap();
    assert!(reference.values[0] < 0.0, "the state is unstable (λ_min = {})", reference.values[0]);
    let pre = Solver::new(LinearAlgebra::Preconditioned);
    let dense = Solver::new(LinearAlgebra::Dense);
    let kind = |r: chargran::Result<chargran::spectrum::RestrictedFactor>| match r {
        Ok(_) => "accepted".to_string(),
        Err(e) => format!("{:?}", std::mem::discriminant(&e)),
    };
    assert_eq!(kind(pre.factorize(&h, 0.0, &ff.list)), kind(dense.factorize(&h, 0.0, &ff.list)));
    assert_ne!(kind(pre.factorize(&h, 0.0, &ff.list)), "accepted");
    let modes = pre.restricted_modes(&h, 1, &ff.list).unwrap();
    let r = ((modes.values[0] - reference.values[0]) / reference.values[0]).abs();
    eprintln!("unstable state: λ_min = {:.6e}, preconditioned vs eigensolver {r:e}", reference.values[0]);
    assert!(r < 1e-9, "{} vs {}", modes.values[0], reference.values[0]);
}

/// At N = 10⁴ (`examples/packing_n10000_seed1.xyz`) the first event of a shear on the
/// preconditioned route, as its analysis writes it: a saddle-node whose post-event minimum was
/// brought back to the bracket's upper end, so that the drops compare two minima at one strain
/// and the event releases energy, as a fall from a vanishing minimum must. (σ^xy need not
/// fall: this event raises it by 1.7e-3 q²/d³.) Guarded Newton cannot bring it back there: its
/// start, the post-event minimum stepped back affinely by 6.7e-5, is not positive definite.
#[test]
#[ignore = "slow: a 7-step shear at N = 10⁴ with its event analysed (~1.5 min on 2 cores); run with --ignored"]
fn n10000_an_event_compares_two_minima_at_its_upper_end() {
    let input = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/packing_n10000_seed1.xyz");
    let dir = tmp("preconditioned-event-n10000");
    let input = input.to_str().unwrap();
    let out = dir.to_str().unwrap();
    run_ok(&["shear", input, "--out", out, "--steps", "7", "--quiet", "--linear-algebra", "preconditioned"]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("events.json")).unwrap()).unwrap();
    let events = v["events"].as_array().unwrap();
    assert_eq!(events.len(), 1, "{v}");
    let e = &events[0];
    let num = |key: &str| e[key].as_f64().unwrap_or_else(|| panic!("{key}: {e}"));
    assert_eq!(num("post_event_control"), e["bracket"][1].as_f64().unwrap(), "{e}");
    assert!(num("energy_drop") > 0.0 && num("stress_drop").is_finite(), "{e}");
    assert!(e["saddle_node"].as_bool().unwrap(), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
