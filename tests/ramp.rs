//! The shear and field protocols: per-step states equal independent relaxations, an event is
//! found, bracketed and fitted with exponent 1/2, the event flags agree with a stress-drop
//! detector, bad arguments are refused (kills and resumes: tests/run_directory.rs).

mod common;

use chargran::control::Control;
use chargran::io::read_extxyz;
use chargran::minimize::{relax, Method, RelaxOptions};
use chargran::observables::ForceField;
use chargran::spectrum::Solver;
use std::path::Path;

use common::{bin, run_ok, small_fixture as fixture, tmp};

fn rows(dir: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(dir.join("steps.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

#[test]
fn each_step_equals_an_independent_relaxation_of_the_affinely_stepped_state() {
    let dir = tmp("steps");
    run_ok(&[
        "shear",
        fixture().to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--steps",
        "6",
        "--save-every",
        "1",
        "--quiet",
    ]);
    let header = std::fs::read_to_string(dir.join("steps.csv")).unwrap().lines().next().unwrap().to_string();
    assert_eq!(header, chargran::rundir::STEP_COLUMNS.join(","));
    assert_eq!(rows(&dir).len(), 7);
    for k in 2..=6 {
        let before = read_extxyz(&dir.join(format!("snapshots/step_{:06}.xyz", k - 1))).unwrap();
        let after = read_extxyz(&dir.join(format!("snapshots/step_{k:06}.xyz"))).unwrap();
        let mut s = before.clone();
        Control::StrainXy.apply(&mut s, after.cell.strain_xy - before.cell.strain_xy);
        let mut ff = ForceField::new(&s).unwrap();
        let r = relax(
            &mut s,
            &mut ff,
            &Solver::default(),
            &RelaxOptions { method: Method::Newton, ..Default::default() },
            None,
        )
        .unwrap();
        assert!(r.report.converged);
        let d = common::max_distance_modulo_translation(&s, &after);
        assert!(d < 1e-9, "step {k}: independent relaxation differs by {d}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_shear_event_is_found_bracketed_and_is_a_saddle_node() {
    let dir = tmp("event");
    run_ok(&["shear", fixture().to_str().unwrap(), "--out", dir.to_str().unwrap(), "--to-strain", "0.015", "--quiet"]);
    let rows = rows(&dir);
    let events: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("events.json")).unwrap()).unwrap();
    let events = events["events"].as_array().unwrap();
    assert!(!events.is_empty(), "no event up to γ = 0.015");
    let flagged: Vec<usize> = rows.iter().filter(|r| r[17] == "1").map(|r| r[0].parse().unwrap()).collect();
    let listed: Vec<usize> = events.iter().map(|e| e["step"].as_u64().unwrap() as usize).collect();
    assert_eq!(flagged, listed);
    // A stress-drop detector: σ^xy falls by more than 0.1 over a step. (On a stable branch σ^xy
    // rises by μΔγ ≈ 0.02 per step, but it can also fall smoothly where the branch softens,
    // μ = μ_Born − Ξ·H⁺Ξ/L² < 0 as λ_min dips, by a few 10⁻²; plastic drops here are ~1.)
    let sxy: Vec<f64> = rows.iter().map(|r| r[9].parse().unwrap()).collect();
    let drops: Vec<usize> = (1..sxy.len()).filter(|&k| sxy[k] < sxy[k - 1] - 0.1).collect();
    assert!(!drops.is_empty());
    for k in &drops {
        assert!(flagged.contains(k), "stress drop at step {k} not flagged as an event");
    }
    // No spurious events: every flagged step lowers the stress and the energy.
    for &k in &flagged {
        assert!(sxy[k] < sxy[k - 1], "event at step {k} without a stress drop");
    }
    let mut saddle_nodes = 0;
    for e in events {
        let [lo, hi] = [e["bracket"][0].as_f64().unwrap(), e["bracket"][1].as_f64().unwrap()];
        // Under shear the bracket is narrowed to the requested 1e-13.
        assert!(hi > lo && hi - lo <= 1e-13, "bracket {lo} {hi}");
        let series = e["lambda_series"].as_array().unwrap();
        assert!(series.len() >= 15);
        let beta = e["exponent"].as_f64().unwrap();
        let err = e["exponent_error"].as_f64().unwrap();
        if e["saddle_node"].as_bool().unwrap() {
            saddle_nodes += 1;
            // λ_min at the lower end predicts the onset within the bracket's scale, and the fit
            // resolves β: a saddle-node's exponent is ½ within 3σ, σ ≤ 0.02.
            let consistency = e["onset_consistency"].as_f64().unwrap();
            assert!(consistency <= 10.0, "onset consistency {consistency}");
            assert!(err <= 0.02 && (beta - 0.5).abs() <= 3.0 * err, "β = {beta} ± {err}");
            assert!(e["verdict_reason"].is_null());
        } else {
            assert!(e["verdict_reason"].as_str().is_some_and(|r| !r.is_empty()), "{e}");
        }
        assert!(e["overlap"].as_f64().unwrap() > 0.99);
        assert!(e["stress_drop"].as_f64().unwrap() > 0.0);
        // The drops compare the two minima at one control value, the bracket's upper end.
        assert_eq!(e["post_event_control"].as_f64(), Some(hi), "{e}");
        assert!(e["energy_drop"].as_f64().unwrap() > 0.0, "{e}");
        for key in ["u", "psi"] {
            let (shape, _) = chargran::io::npy::read_npy_f64(&dir.join(e[key].as_str().unwrap())).unwrap();
            assert_eq!(shape, vec![200, 2]);
        }
    }
    assert!(saddle_nodes >= 1, "no saddle-node among {} events", events.len());
    assert!(dir.join("final.xyz").exists() && dir.join("run.toml").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn field_ramp_runs_and_bad_arguments_are_refused() {
    let dir = tmp("field");
    run_ok(&[
        "field",
        fixture().to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--steps",
        "3",
        "--de",
        "0.05",
        "--quiet",
    ]);
    let r = rows(&dir);
    assert_eq!(r.len(), 4);
    let ex: f64 = r[3][2].parse().unwrap();
    assert!((ex - 0.15).abs() < 1e-12, "E^x after 3 steps: {ex}");
    let f = fixture();
    let f = f.to_str().unwrap();
    let d = dir.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["shear", f, "--out", d, "--steps", "3", "--dgamma", "0", "--force"], "--dgamma"),
        (vec!["shear", f, "--out", d, "--steps", "3", "--to-strain", "0.1", "--force"], "not both"),
        (vec!["shear", f, "--out", d, "--force"], "--steps"),
        (vec!["shear", "/nonexistent.xyz", "--out", d, "--steps", "1"], "no such file"),
        (vec!["field", f, "--out", d, "--steps", "1", "--direction", "z", "--force"], "--direction"),
        (vec!["field", f, "--out", d, "--steps", "1"], "already holds"),
        (vec!["shear", "--resume", "/nonexistent-dir"], "no such run directory"),
    ];
    for (args, needle) in cases {
        let out = bin().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_without_a_stable_state_stops_and_says_where() {
    // A field far beyond the yield of the packing: the ± charges flow past each other and no
    // minimum exists at the first step.
    let dir = tmp("flow");
    let out = bin()
        .args([
            "field",
            fixture().to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
            "--de",
            "300",
            "--steps",
            "2",
            "--quiet",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(chargran::error::EXIT_NO_STABLE_STATE as i32), "a run without a stable state");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no mechanically stable state at field_x = 300.0 (step 1)"), "{err}");
    // Stopped by the flow criterion, not by running FIRE to its iteration cap.
    assert!(err.contains("the packing flows: its particles moved"), "{err}");
    let stopped: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("stopped.json")).unwrap()).unwrap();
    assert_eq!(stopped["step"].as_u64(), Some(1));
    // The rows up to the last stable state are kept, and a resume gives the same answer at once.
    assert_eq!(rows(&dir).len(), 1);
    let out = bin().args(["field", "--resume", dir.to_str().unwrap(), "--quiet"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("the run stopped there"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// dλ_min/dc from perturbation theory along the branch tangent (the onset estimate of the event
/// bracketing) equals the central difference of λ_min at relaxed states c ± h, for the strain
/// and for the field.
#[test]
fn lambda_slope_matches_central_differences_of_relaxed_lambda_min() {
    use chargran::branch::{branch_step, lambda_slope, Point};
    let mut state = read_extxyz(&fixture()).unwrap();
    let mut ff = ForceField::new(&state).unwrap();
    let opts = RelaxOptions { tol: 1e-10, ..Default::default() };
    let relaxed = relax(&mut state, &mut ff, &Solver::default(), &opts, None).unwrap();
    let point = Point::from_relaxed(state, relaxed, &mut ff).unwrap().expect("a stable minimum");
    for control in [Control::StrainXy, Control::FieldX] {
        let slope = lambda_slope(&point, &mut ff, control).unwrap();
        // λ(c ± h) on the branch, relaxed by guarded Newton from the point.
        let lambda_at = |h: f64, ff: &mut ForceField| {
            branch_step(&point, ff, &Solver::default(), control, h, 1e-10, 0.02)
                .unwrap()
                .unwrap_or_else(|| panic!("{control:?}: the branch does not continue to {h:e}"))
                .lambda_min
        };
        let central = |h: f64, ff: &mut ForceField| (lambda_at(h, ff) - lambda_at(-h, ff)) / (2.0 * h);
        // Richardson: the O(h²) error of the central difference removed. λ varies on a much
        // smaller scale of strain than of field.
        let h = if control == Control::StrainXy { 1e-5 } else { 1e-4 };
        let (d1, d2) = (central(h, &mut ff), central(h / 2.0, &mut ff));
        let numeric = (4.0 * d2 - d1) / 3.0;
        // Under a field λ changes slowly (λ′ ~ 0.1 here against ~400 under shear), and the
        // perturbation-theory difference of two Rayleigh quotients Ψᵀ H Ψ (each rounded at
        // ~1e-16 Σ|H_ij Ψ_i Ψ_j| ~ 1e-12) over a 1e-5 d move resolves it to ~1e-4; the onset
        // estimate that uses it needs ~1e-2.
        let limit = if control == Control::StrainXy { 1e-7 } else { 2e-4 };
        let rel = (slope - numeric).abs() / numeric.abs();
        assert!(
            rel < limit,
            "{control:?}: perturbation theory {slope:e}, central differences {numeric:e} ({d1:e}, {d2:e})"
        );
    }
}

#[test]
fn analysing_events_does_not_change_the_trajectory() {
    // The analysis relaxes at many states of its own. Had it shared the ramp's neighbour list,
    // the steps after an analysed event would sum their pairs in another order and differ in
    // the last bits (here from step 45 on, after the third event), and after a large event
    // could land in another minimum.
    let (with, without) = (tmp("analysed"), tmp("not-analysed"));
    let input = fixture();
    let mut summaries = Vec::new();
    for (dir, extra) in [(&with, None), (&without, Some("--no-event-analysis"))] {
        let mut args = vec!["shear", input.to_str().unwrap(), "--out", dir.to_str().unwrap(), "--to-strain", "0.05"];
        args.extend(["--dgamma", "1e-3", "--quiet"]);
        args.extend(extra);
        summaries.push(run_ok(&args));
    }
    let events: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(with.join("events.json")).unwrap()).unwrap();
    let analysed = events["events"].as_array().unwrap().len();
    assert!(analysed >= 3, "{events}");
    // Both summaries count the events that steps.csv flags; without analysis none is analysed.
    let steps = std::fs::read_to_string(without.join("steps.csv")).unwrap();
    let flagged = steps.lines().skip(1).filter(|l| l.ends_with(",1")).count();
    assert_eq!(flagged, analysed);
    assert!(summaries[0].contains(&format!(" {flagged} events, ")), "{}", summaries[0]);
    assert!(summaries[1].contains(&format!(" {flagged} events (0 analysed), ")), "{}", summaries[1]);
    assert_eq!(
        std::fs::read(with.join("steps.csv")).unwrap(),
        std::fs::read(without.join("steps.csv")).unwrap(),
        "steps.csv with and without event analysis"
    );
    for d in [with, without] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_step_below_the_controls_resolution_is_refused_naming_the_option() {
    use chargran::protocols::ramp::{default_settings, validate};
    // The small packing at γ = 0.05 and at Eˣ = 0.5 (the refusal comes before any relaxation).
    let d = tmp("resolution");
    std::fs::create_dir_all(&d).unwrap();
    let mut sheared = read_extxyz(&fixture()).unwrap();
    sheared.cell = chargran::geometry::LeesEdwardsBox::new(sheared.cell.length, 0.05);
    let mut fielded = read_extxyz(&fixture()).unwrap();
    fielded.field = [0.5, 0.0];
    let (g, e) = (d.join("gamma_0.05.xyz"), d.join("field_0.5.xyz"));
    chargran::io::write_extxyz(&g, &sheared).unwrap();
    chargran::io::write_extxyz(&e, &fielded).unwrap();
    let out = d.join("run");
    let (g, e, o) = (g.to_str().unwrap(), e.to_str().unwrap(), out.to_str().unwrap());
    for (args, option) in [
        (vec!["shear", g, "--out", o, "--steps", "5", "--dgamma", "1e-19"], "--dgamma"),
        (vec!["shear", g, "--out", o, "--to-strain", "0.05000000000000001", "--dgamma", "1e-18"], "--dgamma"),
        (vec!["field", e, "--out", o, "--steps", "5", "--de", "1e-17"], "--de"),
    ] {
        let res = bin().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&res.stderr);
        assert_eq!(res.status.code(), Some(chargran::error::EXIT_USAGE as i32), "{args:?}: {err}");
        assert!(err.contains(option) && err.contains("resolution"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?}: a refused run created its directory");
    }
    // The bound: 64 units in the last place of the largest |γ| the ramp reaches, here 0.05.
    let ulp = 0.05f64.to_bits();
    let ulp = f64::from_bits(ulp + 1) - 0.05;
    let settings = |step: f64| default_settings(fixture(), Control::StrainXy, 0.05, step, 5);
    assert!(validate(&settings(64.0 * ulp)).is_ok());
    assert!(validate(&settings(-64.0 * ulp)).is_ok());
    let err = validate(&settings(63.0 * ulp)).unwrap_err().to_string();
    assert!(err.contains("--dgamma"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
