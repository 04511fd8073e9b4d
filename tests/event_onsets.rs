//! Event onsets that can be trusted (MODEL.md, "Plastic events"): every onset of a short shear
//! and a short field run on the N = 1000 paper-default packing is confirmed by an independent
//! continuation (guarded Newton alone, in fine steps from the lower end, finds no minimum past
//! the upper end), and stays put when the protocol's step is halved; a saved event whose branch
//! ends at a Hertz contact is judged not a saddle-node, for that reason.

mod common;

use chargran::branch::{branch_step, Point};
use chargran::control::Control;
use chargran::events::verify::continue_branch;
use chargran::events::{analyse_event, VerdictCode};
use chargran::io::read_extxyz;
use chargran::minimize::{relax, RelaxOptions};
use chargran::observables::ForceField;
use chargran::potential::Hertz;
use chargran::spectrum::Solver;
use chargran::state::State;
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("chargran-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_chargran")).args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn events(dir: &Path) -> Vec<serde_json::Value> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("events.json")).unwrap()).unwrap();
    v["events"].as_array().unwrap().clone()
}

fn bracket(e: &serde_json::Value) -> [f64; 2] {
    [e["bracket"][0].as_f64().unwrap(), e["bracket"][1].as_f64().unwrap()]
}

/// Run a protocol twice, at its step and at half of it, over the same range, and check every
/// event: (1) from the saved lower-end state, guarded Newton in 8 steps to `past` beyond the
/// upper end (at least one bracket width) finds no minimum there, and the last minimum it finds
/// lies within the bracket; (2) the two runs' brackets of the same event overlap, i.e. the
/// midpoints differ by at most the half-widths' sum; (3) the record accounts for every trial.
fn check_protocol(protocol: &str, step_flag: &str, step: f64, steps: usize, past: f64) {
    let input = common::example_path();
    let control = if protocol == "shear" { Control::StrainXy } else { Control::FieldX };
    let mut runs = Vec::new();
    for (k, (dc, n)) in [(step, steps), (0.5 * step, 2 * steps)].into_iter().enumerate() {
        let dir = tmp(&format!("onsets-{protocol}-{k}"));
        let (dc, n) = (format!("{dc:e}"), n.to_string());
        run(&[
            protocol,
            input.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
            step_flag,
            &dc,
            "--steps",
            &n,
            "--quiet",
        ]);
        runs.push(dir);
    }
    let (coarse, fine) = (events(&runs[0]), events(&runs[1]));
    assert!(!coarse.is_empty(), "{protocol}: no event in the range; the test needs one");
    assert_eq!(coarse.len(), fine.len(), "{protocol}: the halved step found another number of events");
    for (e, f) in coarse.iter().zip(&fine) {
        let (b, bf) = (bracket(e), bracket(f));
        let (w, wf) = (b[1] - b[0], bf[1] - bf[0]);
        let (mid, midf) = (0.5 * (b[0] + b[1]), 0.5 * (bf[0] + bf[1]));
        assert!(
            (mid - midf).abs() <= 0.5 * (w + wf),
            "{protocol} step {}: onset {mid:e} ± {:e} at the step, {midf:e} ± {:e} at half of it",
            e["step"],
            0.5 * w,
            0.5 * wf
        );
        // Every trial is recorded with an outcome, and the stable ones are minima.
        let trials = e["trials"].as_array().unwrap();
        assert!(trials.len() >= e["bracketing_trials"].as_u64().unwrap() as usize);
        for t in trials {
            let outcome = t["outcome"].as_str().unwrap();
            assert!(
                ["stable", "crossed", "indefinite", "not_converged", "floor_not_reached"].contains(&outcome),
                "{t}"
            );
            if outcome == "stable" {
                assert!(t["lambda_min"].as_f64().unwrap() > 0.0 && t["max_force"].as_f64().unwrap() <= 1e-10, "{t}");
            }
        }
        assert!(e["saddle_node"].is_boolean() && e["onset_consistency"].is_number(), "{e}");
        for (run_dir, ev) in [(&runs[0], e), (&runs[1], f)] {
            let lower = read_extxyz(&run_dir.join(ev["state"].as_str().unwrap())).unwrap();
            let br = bracket(ev);
            assert_eq!(control.value(&lower), br[0]);
            let mut ff = ForceField::new(&lower).unwrap();
            let target = br[1] + past.max(br[1] - br[0]);
            let c =
                continue_branch(&lower, &mut ff, &Solver::default(), control, target, 8, 0.25 * (br[1] - br[0]), 1e-10)
                    .unwrap();
            assert!(
                c.first_failure.is_some() && c.last_minimum < br[1],
                "{protocol} step {}: a minimum at {:e}, past the upper end {:e} ({c:?})",
                ev["step"],
                c.last_minimum,
                br[1]
            );
        }
    }
    for d in runs {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn every_shear_onset_is_confirmed_by_continuation_and_by_a_halved_step() {
    // The example packing's first shear event lies at γ ≈ 5.4e-4.
    check_protocol("shear", "--dgamma", 1e-4, 7, 3e-11);
}

#[test]
fn every_field_onset_is_confirmed_by_continuation_and_by_a_halved_step() {
    // The example packing's first field event lies at E^x ≈ 0.528; under a field the bracket is
    // as wide as the ghost resolution, and the continuation looks one bracket width past it.
    check_protocol("field", "--de", 0.02, 27, 3e-11);
}

/// The lower end of the seed-21 shear event at step 404 (γ_P = 0.0403464126), saved from a run
/// of the example packing at Δγ = 1e-4 (`chargran shear examples/packing_seed21.xyz --steps 420`).
fn step_404_lower_end() -> State {
    read_extxyz(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/events/seed21_step404_lower_end.xyz"))
        .unwrap()
}

fn gap(s: &State, i: usize, j: usize) -> f64 {
    let (pi, pj) = (s.positions[i], s.positions[j]);
    let (dx, dy) = s.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
    dx.hypot(dy) - Hertz::contact(s.diameters[i], s.diameters[j])
}

/// The seed-21 event at step 404: λ_min is still 0.014 at 5e-14 from the onset, because the
/// branch ends where a Hertz contact opens (its stiffness Φ'' ∝ overlap^{1/2} falls to zero
/// with infinite slope). The analysis, started 1e-4 below the saved lower end, finds the same
/// onset within the bracket that run reported, judges the event not a saddle-node with the
/// contact as the reason, and the contact is confirmed from the configurations: in contact at
/// the lower end, open in the relaxed state after the event.
#[test]
fn an_event_at_an_opening_contact_is_not_a_saddle_node() {
    // The bracket reported for this event by the analysis of that run (before the verdict
    // existed), confirmed independently: no minimum 3e-11 past its upper end.
    let reported = [0.040346412558130776, 0.04034641255822077];
    let mut s = step_404_lower_end();
    let mut ff = ForceField::new(&s).unwrap();
    let opts = RelaxOptions::default();
    let r = relax(&mut s, &mut ff, &Solver::default(), &opts, None).unwrap();
    let lower = Point::from_relaxed(s, r, &mut ff).unwrap().expect("the saved lower end is a minimum");
    // A protocol step of 1e-4 that ends 5e-12 past the onset, as in the run.
    let (control, delta) = (Control::StrainXy, 1e-4);
    let last =
        branch_step(&lower, &mut ff, &Solver::default(), control, -(delta - 5e-12), 1e-10, 0.02).unwrap().unwrap();
    let prev = branch_step(&last, &mut ff, &Solver::default(), control, -delta, 1e-10, 0.02).unwrap().unwrap();
    let mut s = last.state.clone();
    control.apply(&mut s, delta);
    let r = relax(&mut s, &mut ff, &Solver::default(), &opts, None).unwrap();
    let after = Point::from_relaxed(s, r, &mut ff).unwrap().unwrap();
    let a = analyse_event(
        404,
        &prev,
        &last,
        &after,
        &mut ff,
        &Solver::default(),
        control,
        delta,
        1e-10,
        &Default::default(),
    )
    .unwrap();
    let width = reported[1] - reported[0];
    assert!(
        (a.bracketing.onset - 0.5 * (reported[0] + reported[1])).abs() <= width,
        "onset {:e}, bracket {:?} against {reported:?}",
        a.bracketing.onset,
        a.bracketing.bracket
    );
    assert!(a.bracketing.bracket[1] - a.bracketing.bracket[0] <= 1e-13);
    assert_eq!(a.verdict.saddle_node, Some(false), "{a:?}");
    assert_eq!(a.verdict.code, Some(VerdictCode::ContactOpening), "{:?}", a.verdict.reason);
    assert!(a.bracketing.onset_consistency > 10.0 && a.bracketing.lambda_at_lower_end > 1e-2, "{a:?}");
    // The contact named, from the configurations alone.
    let change = a.verdict.contact_changes[0];
    let [i, j] = change.pair;
    let lower_state = a.state.as_ref().unwrap();
    assert!(gap(lower_state, i, j) < 0.0, "{i}–{j} is not in contact at the lower end");
    assert!(gap(lower_state, i, j) > -1e-6, "{i}–{j} is not about to open");
    assert!(gap(&after.state, i, j) > 0.0, "{i}–{j} is still in contact after the event");
    // And no minimum 3e-11 past the upper end.
    let mut ff = ForceField::new(lower_state).unwrap();
    let c = continue_branch(
        lower_state,
        &mut ff,
        &Solver::default(),
        control,
        a.bracketing.bracket[1] + 3e-11,
        8,
        2e-14,
        1e-10,
    )
    .unwrap();
    assert!(c.first_failure.is_some() && c.last_minimum < a.bracketing.bracket[1], "{c:?}");
}

/// N = 200 (`chargran prepare --n 200 --rc 6 --seed 5`), whose shear at Δγ = 5e-4 detects at
/// step 44 a step that is no event: a loosely caged particle's relaxation moves it 0.023 d
/// (past the criterion) while its branch goes on, λ_min rising from 0.12 to 16.6 where its
/// contact closes, and σ^xy rising as on every other step.
fn packing_n200_seed5() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/events/packing_n200_rc6_seed5.xyz")
}

fn steps_event_column(dir: &Path) -> Vec<bool> {
    let text = std::fs::read_to_string(dir.join("steps.csv")).unwrap();
    text.lines().skip(1).map(|l| l.rsplit(',').next().unwrap() == "1").collect()
}

/// A detection whose analysis finds the same minimum on both sides of its bracket is not an
/// event: steps.csv does not flag it, events.json has no record of it, the run says why, and
/// every event it keeps moved some particle across its bracket. `verify-events` finds no false
/// onset in that run (exit 0), and exits 9 on a run that reports one.
#[test]
fn a_detection_without_a_rearrangement_is_not_an_event() {
    let dir = tmp("no-rearrangement");
    let out = Command::new(env!("CARGO_BIN_EXE_chargran"))
        .args(["shear", packing_n200_seed5().to_str().unwrap(), "--out", dir.to_str().unwrap()])
        .args(["--to-strain", "0.03", "--dgamma", "5e-4", "--save-every", "25", "--threads", "1"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("step 44: not an event"), "{stderr}");
    let flagged = steps_event_column(&dir);
    assert!(!flagged[44], "step 44 is flagged an event");
    let evs = events(&dir);
    let steps: Vec<u64> = evs.iter().map(|e| e["step"].as_u64().unwrap()).collect();
    assert!(!steps.contains(&44), "{steps:?}");
    assert_eq!(steps.len(), flagged.iter().filter(|&&f| f).count(), "flagged steps and records differ");
    assert!(steps.len() >= 4, "{steps:?}: the range holds the events at steps 18, 20, 26, 37, 42");
    for e in &evs {
        let d = e["displacement_across_event"].as_f64().unwrap();
        assert!(d > 2e-5 && e["energy_drop"].as_f64().unwrap() != 0.0, "{e}");
    }
    let verify = |dir: &Path| {
        Command::new(env!("CARGO_BIN_EXE_chargran"))
            .args(["verify-events", dir.to_str().unwrap(), "--threads", "1"])
            .output()
            .unwrap()
    };
    let v = verify(&dir);
    assert_eq!(v.status.code(), Some(0), "{}", String::from_utf8_lossy(&v.stdout));
    // A record whose lower end lies well before its onset (the snapshot of step 25 given as the
    // lower end of the event at step 26): continuation finds a minimum past its upper end.
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("events.json")).unwrap()).unwrap();
    let k = steps.iter().position(|&s| s == 26).expect("the event at step 26");
    let snapshot = read_extxyz(&dir.join("snapshots/step_000025.xyz")).unwrap();
    let c = Control::StrainXy.value(&snapshot);
    doc["events"][k]["bracket"] = serde_json::json!([c, c + 9e-14]);
    doc["events"][k]["state"] = serde_json::json!("snapshots/step_000025.xyz");
    std::fs::write(dir.join("events.json"), serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    let v = verify(&dir);
    let stdout = String::from_utf8_lossy(&v.stdout);
    assert_eq!(v.status.code(), Some(9), "{stdout}{}", String::from_utf8_lossy(&v.stderr));
    assert!(stdout.contains("1 false onsets") && stdout.contains("FALSE ONSET"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pre-event points of one event: the last two stable protocol states and the relaxed
/// state after the step, with the step's increment.
struct PreEvent {
    step: usize,
    prev: Point,
    last: Point,
    after: Point,
    delta: f64,
}

/// The shear of the example packing at Δγ = 1e-4 to `last_step`, as `chargran shear` runs it
/// (the same regular steps on one force field; an analysis works on a copy and leaves the ramp
/// alone), keeping the pre-event points of the steps in `wanted`.
fn shear_to(last_step: usize, wanted: &[usize]) -> (Vec<PreEvent>, ForceField) {
    use chargran::branch::regular_step;
    let mut s = read_extxyz(&common::example_path()).unwrap();
    let mut ff = ForceField::new(&s).unwrap();
    let r = relax(&mut s, &mut ff, &Solver::default(), &RelaxOptions::default(), None).unwrap();
    let mut cur = Point::from_relaxed(s, r, &mut ff).unwrap().unwrap();
    let mut prev = cur.clone();
    let opts = RelaxOptions { max_iter: 50_000, flow_displacement: Some(1.0), ..Default::default() };
    let control = Control::StrainXy;
    let mut kept = Vec::new();
    for k in 1..=last_step {
        let delta = k as f64 * 1e-4 - control.value(&cur.state);
        let step = regular_step(&cur, &mut ff, &Solver::default(), control, delta, &opts, 0.02).unwrap();
        if wanted.contains(&k) {
            assert!(step.event, "step {k} is not an event");
            kept.push(PreEvent { step: k, prev: prev.clone(), last: cur.clone(), after: step.point.clone(), delta });
        }
        prev = std::mem::replace(&mut cur, step.point);
    }
    (kept, ff)
}

/// The analyses of one event from its pre-event points and from ten perturbations of them:
/// six of the last stable state's positions by independent uniform displacements of at most
/// 1e-14 d per coordinate (relaxed again), and four of the protocol step by ±1e-12 and ±2e-12
/// (the state after the step relaxed again from the affinely stepped last state).
fn perturbed_analyses(e: &PreEvent, ff: &ForceField) -> Vec<(String, chargran::events::EventAnalysis)> {
    use chargran::branch::regular_step;
    let control = Control::StrainXy;
    let opts = RelaxOptions { max_iter: 50_000, flow_displacement: Some(1.0), ..Default::default() };
    let analyse = |prev: &Point, last: &Point, after: &Point, delta: f64| {
        let mut ff = ff.clone();
        analyse_event(
            e.step,
            prev,
            last,
            after,
            &mut ff,
            &Solver::default(),
            control,
            delta,
            1e-10,
            &Default::default(),
        )
        .unwrap()
    };
    let mut out = vec![("as run".to_string(), analyse(&e.prev, &e.last, &e.after, e.delta))];
    let mut rng = common::Rng(0x5eed_0000 + e.step as u64);
    for k in 0..6 {
        let mut s = e.last.state.clone();
        for p in &mut s.positions {
            p[0] += 1e-14 * (2.0 * rng.uniform() - 1.0);
            p[1] += 1e-14 * (2.0 * rng.uniform() - 1.0);
        }
        let mut ff_k = ff.clone();
        let r = relax(&mut s, &mut ff_k, &Solver::default(), &RelaxOptions::default(), None).unwrap();
        let last = Point::from_relaxed(s, r, &mut ff_k).unwrap().expect("a minimum");
        out.push((format!("positions perturbed ({k})"), analyse(&e.prev, &last, &e.after, e.delta)));
    }
    for dd in [1e-12, -1e-12, 2e-12, -2e-12] {
        let mut ff_k = ff.clone();
        let step = regular_step(&e.last, &mut ff_k, &Solver::default(), control, e.delta + dd, &opts, 0.02).unwrap();
        assert!(step.event, "step {} with Δγ {dd:+e}: no event", e.step);
        out.push((format!("Δγ {dd:+e}"), analyse(&e.prev, &e.last, &step.point, e.delta + dd)));
    }
    out
}

/// The verdict does not depend on where in its last 1e-13 the bracket lands (MODEL.md,
/// "Plastic events"; src/events/verdict.rs). The seed-21 shear's event at step 404, where a
/// Hertz contact opens within the bracket, is `contact_opening` along the run, from the saved
/// lower end, and under ten perturbations of each; the five saddle-nodes before it stay
/// saddle-nodes with β within 3σ of ½ under the same perturbations, and every analysis finds
/// the onset inside the bracket of the unperturbed one, give or take its width (or, at the
/// event of step 345, whose mode sits on one particle, give or take its floor resolution).
/// (~10 min on 2 cores: run with `--ignored`.)
#[test]
#[ignore]
fn verdicts_do_not_flip_under_perturbations_of_1e_14() {
    let saddle_nodes = [318, 345, 375, 394, 395];
    let mut wanted = saddle_nodes.to_vec();
    wanted.push(404);
    let (events, ff) = shear_to(404, &wanted);
    // The step-404 event from the saved lower end as well (the fixture's construction).
    let mut s = step_404_lower_end();
    let mut ff0 = ForceField::new(&s).unwrap();
    let r = relax(&mut s, &mut ff0, &Solver::default(), &RelaxOptions::default(), None).unwrap();
    let lower = Point::from_relaxed(s, r, &mut ff0).unwrap().unwrap();
    let control = Control::StrainXy;
    let last =
        branch_step(&lower, &mut ff0, &Solver::default(), control, -(1e-4 - 5e-12), 1e-10, 0.02).unwrap().unwrap();
    let prev = branch_step(&last, &mut ff0, &Solver::default(), control, -1e-4, 1e-10, 0.02).unwrap().unwrap();
    let mut s = last.state.clone();
    control.apply(&mut s, 1e-4);
    let r = relax(&mut s, &mut ff0, &Solver::default(), &RelaxOptions::default(), None).unwrap();
    let after = Point::from_relaxed(s, r, &mut ff0).unwrap().unwrap();
    let fixture = PreEvent { step: 404, prev, last, after, delta: 1e-4 };
    let mut failures = Vec::new();
    for (e, f) in events.iter().map(|e| (e, &ff)).chain([(&fixture, &ff0)]) {
        let analyses = perturbed_analyses(e, f);
        let reference = &analyses[0].1;
        let from = if std::ptr::eq(e, &fixture) { "fixture" } else { "run" };
        for (how, a) in &analyses {
            let w = a.bracketing.bracket[1] - a.bracketing.bracket[0];
            let line = format!(
                "step {} ({from}, {how}): saddle_node {:?} {:?}, β = {:.4} ± {:.4}, λ_lo {:.2e}, bracket [{:e}, {:e}], floor resolution {:.1e}",
                e.step,
                a.verdict.saddle_node,
                a.verdict.code,
                a.fit.map_or(f64::NAN, |f| f.exponent),
                a.fit.map_or(f64::NAN, |f| f.exponent_error),
                a.bracketing.lambda_at_lower_end,
                a.bracketing.bracket[0],
                a.bracketing.bracket[1],
                a.bracketing.floor_resolution
            );
            eprintln!("{line}");
            let ok = if e.step == 404 {
                a.verdict.code == Some(VerdictCode::ContactOpening)
            } else {
                a.verdict.saddle_node == Some(true)
                    && a.fit.is_some_and(|f| (f.exponent - 0.5).abs() <= 3.0 * f.exponent_error)
            };
            // The onset moves by at most the brackets' widths, or where the force floor resolves
            // it less well (a mode on one particle), by about its floor resolution.
            let spread = w + (reference.bracketing.bracket[1] - reference.bracketing.bracket[0]);
            let floor = 2.0 * (a.bracketing.floor_resolution + reference.bracketing.floor_resolution);
            let same_onset = (a.bracketing.onset - reference.bracketing.onset).abs() <= spread.max(floor);
            if !ok || !same_onset || a.verdict.saddle_node != reference.verdict.saddle_node {
                failures.push(line);
            }
        }
    }
    assert!(failures.is_empty(), "verdicts that flipped or onsets that moved:\n{}", failures.join("\n"));
}

/// The lower end of `reproduce`'s shear event at step 354 (seed 1, N = 1000), λ_min = 7.0e-4
/// within 1e-13 of its onset: guarded Newton's polish from it crosses the saddle (its round-off
/// step F_floor/λ_min is longer than the distance between minimum and saddle), so
/// `verify-events` refused the run ("the lower-end state … is not a minimum"). The state is a
/// minimum to the tolerance, and the continuation starts from it as it is: no minimum 3e-11 past
/// the upper end, and the last one inside the bracket.
#[test]
fn a_lower_end_next_to_its_fold_is_continued_as_it_is() {
    let lower = read_extxyz(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/events/seed1_shear_step354_lower_end.xyz"),
    )
    .unwrap();
    let bracket = [0.03538567546048536, 0.035385675460575944];
    let control = Control::StrainXy;
    assert_eq!(control.value(&lower), bracket[0]);
    let mut ff = ForceField::new(&lower).unwrap();
    let c = continue_branch(
        &lower,
        &mut ff,
        &Solver::default(),
        control,
        bracket[1] + 3e-11,
        8,
        0.25 * (bracket[1] - bracket[0]),
        1e-10,
    )
    .unwrap();
    assert!(c.first_failure.is_some() && c.last_minimum < bracket[1], "{c:?}");
}
