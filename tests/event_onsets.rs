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
            let c = continue_branch(&lower, &mut ff, control, target, 8, 0.25 * (br[1] - br[0]), 1e-10).unwrap();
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
    let r = relax(&mut s, &mut ff, &opts, None).unwrap();
    let lower = Point::from_relaxed(s, r, &mut ff).unwrap().expect("the saved lower end is a minimum");
    // A protocol step of 1e-4 that ends 5e-12 past the onset, as in the run.
    let (control, delta) = (Control::StrainXy, 1e-4);
    let last = branch_step(&lower, &mut ff, control, -(delta - 5e-12), 1e-10, 0.02).unwrap().unwrap();
    let prev = branch_step(&last, &mut ff, control, -delta, 1e-10, 0.02).unwrap().unwrap();
    let mut s = last.state.clone();
    control.apply(&mut s, delta);
    let r = relax(&mut s, &mut ff, &opts, None).unwrap();
    let after = Point::from_relaxed(s, r, &mut ff).unwrap().unwrap();
    let a = analyse_event(404, &prev, &last, &after, &mut ff, control, delta, 1e-10, &Default::default()).unwrap();
    let width = reported[1] - reported[0];
    assert!(
        (a.onset - 0.5 * (reported[0] + reported[1])).abs() <= width,
        "onset {:e}, bracket {:?} against {reported:?}",
        a.onset,
        a.bracket
    );
    assert!(a.bracket[1] - a.bracket[0] <= 1e-13);
    assert!(!a.saddle_node, "{a:?}");
    assert_eq!(a.verdict_code, Some(VerdictCode::ContactOpening), "{:?}", a.verdict_reason);
    assert!(a.onset_consistency > 10.0 && a.lambda_at_lower_end > 1e-2, "{a:?}");
    // The contact named, from the configurations alone.
    let change = a.contact_changes[0];
    let [i, j] = change.pair;
    let lower_state = a.state.as_ref().unwrap();
    assert!(gap(lower_state, i, j) < 0.0, "{i}–{j} is not in contact at the lower end");
    assert!(gap(lower_state, i, j) > -1e-6, "{i}–{j} is not about to open");
    assert!(gap(&after.state, i, j) > 0.0, "{i}–{j} is still in contact after the event");
    // And no minimum 3e-11 past the upper end.
    let mut ff = ForceField::new(lower_state).unwrap();
    let c = continue_branch(lower_state, &mut ff, control, a.bracket[1] + 3e-11, 8, 2e-14, 1e-10).unwrap();
    assert!(c.first_failure.is_some() && c.last_minimum < a.bracket[1], "{c:?}");
}
