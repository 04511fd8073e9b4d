//! Ramps that lower their control (docs/commands.md, "Ramps both ways"): a shear forward and back down
//! to 0 from the forward run's `final.xyz` steps down in strain with every row relaxed; the
//! events met while shearing back are bracketed, fitted (β = ½) and confirmed as on the way up,
//! on the small packing and on the N = 1000 paper packing; an elastic segment sheared back
//! retraces the forward branch; a reverse run killed anywhere resumes to the same bytes; a field
//! ramp lowers the field; the run.toml of a raising ramp reads as before.

mod common;

use chargran::control::Control;
use chargran::io::read_extxyz;
use chargran::protocols::ramp;
use common::{assert_same_run, kill_at, run_fail, run_ok, small_fixture, tmp, StopAfter};
use std::path::{Path, PathBuf};

/// The force tolerance of the runs (the default).
const TOL: f64 = 1e-10;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn steps(dir: &Path) -> chargran::rundir::Steps {
    chargran::rundir::read_steps(&dir.join("steps.csv")).unwrap()
}

fn events(dir: &Path) -> Vec<serde_json::Value> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("events.json")).unwrap()).unwrap();
    v["events"].as_array().unwrap().clone()
}

fn num(e: &serde_json::Value, key: &str) -> f64 {
    e[key].as_f64().unwrap_or_else(|| panic!("{key} is not a number: {}", e[key]))
}

/// The small packing sheared forward to γ = 0.0135 (past its first event, at step 127).
fn forward(name: &str) -> PathBuf {
    let d = tmp(name);
    run_ok(&["shear", s(&small_fixture()), "--out", s(&d), "--to-strain", "0.0135", "--quiet"]);
    d
}

/// The arguments of the shear back from `from`'s final state to γ = 0, into `dir`.
fn back_args(from: &Path, dir: &Path) -> Vec<String> {
    let input = from.join("final.xyz");
    ["shear", s(&input), "--out", s(dir), "--to-strain", "0", "--save-every", "40", "--quiet"]
        .iter()
        .map(|a| a.to_string())
        .collect()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(|a| a.as_str()).collect()
}

/// Every analysed event of a ramp that lowers its control c (γ, or E^x): a saddle-node
/// bracketed from above to `width` (1e-13 under shear, the ghost resolution ≤ 5e-10 under a
/// field; the bracket descends: last stable, then first unstable), its λ_min series descending
/// in c with λ_min falling toward the onset, dλ_min/dc > 0 there, the exponent ½ within 3σ
/// (σ ≤ 0.02), the lower end consistent with the bracket, the energy released and, under shear,
/// the stress released in the sense of the ramp. Returns how many were saddle-nodes.
fn check_reverse_events(dir: &Path, control: Control, width: f64) -> usize {
    let shear = control == Control::StrainXy;
    let value = |r: &chargran::rundir::StepRow| if shear { r.strain_xy } else { r.field_x };
    let rows = steps(dir);
    let flagged: Vec<usize> = rows.event_rows().into_iter().map(|i| rows.rows()[i].step).collect();
    let events = events(dir);
    let listed: Vec<usize> = events.iter().map(|e| e["step"].as_u64().unwrap() as usize).collect();
    assert_eq!(flagged, listed, "the flagged steps are the analysed events");
    let mut saddle_nodes = 0;
    for e in &events {
        let k = e["step"].as_u64().unwrap() as usize;
        let (before, after) = (&rows.rows()[k - 1], &rows.rows()[k]);
        let [lo, hi] = [e["bracket"][0].as_f64().unwrap(), e["bracket"][1].as_f64().unwrap()];
        // Shearing back: the last stable strain lies above the first unstable one, both within
        // the step that found the event.
        assert!(lo > hi && lo - hi <= width, "step {k}: bracket [{lo:e}, {hi:e}]");
        assert!(value(before) >= lo && hi >= value(after), "step {k}: bracket outside its step");
        let onset = num(e, "onset");
        assert!(onset < lo && onset > hi);
        let series: Vec<[f64; 2]> = e["lambda_series"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        assert!(series.len() >= 15, "step {k}: {} series points", series.len());
        let [d0, d1] = [e["fit_range"][0].as_f64().unwrap(), e["fit_range"][1].as_f64().unwrap()];
        assert!(d0 > 0.0 && d1 > d0, "step {k}: fit range {d0:e}..{d1:e}");
        for w in series.windows(2) {
            assert!(w[1][0] < w[0][0], "step {k}: the series does not descend in γ: {w:?}");
            // Within the fit range λ_min falls toward the onset.
            if w[0][0] - onset <= 1.001 * d1 {
                assert!(w[1][1] < w[0][1], "step {k}: λ_min does not fall toward the onset: {w:?}");
            }
        }
        assert_eq!(series.last().unwrap()[0], lo, "step {k}: the series ends at the lower end");
        assert!(series.iter().all(|p| p[0] > onset));
        assert!(num(e, "lambda_slope_at_lower_end") > 0.0, "λ_min rises with c below the onset");
        if shear {
            assert!(num(e, "stress_drop") > 0.0, "step {k}: no stress released in the sense of the ramp");
            // σ^xy (negative or falling while shearing back) jumps up at the event.
            assert!(after.stress_xy > before.stress_xy, "step {k}: σ^xy {} → {}", before.stress_xy, after.stress_xy);
        }
        assert!(num(e, "energy_drop") > 0.0);
        assert_eq!(num(e, "post_event_control"), e["bracket"][1].as_f64().unwrap(), "step {k}: drops at two controls");
        assert!(num(e, "overlap") > 0.99);
        if e["saddle_node"].as_bool().unwrap() {
            saddle_nodes += 1;
            let (beta, err) = (num(e, "exponent"), num(e, "exponent_error"));
            assert!(err <= 0.02 && (beta - 0.5).abs() <= 3.0 * err, "step {k}: β = {beta} ± {err}");
            assert!(num(e, "onset_consistency") <= 10.0, "step {k}: {}", e["onset_consistency"]);
        } else {
            assert!(e["verdict_reason"].as_str().is_some_and(|r| !r.is_empty()), "{e}");
        }
    }
    saddle_nodes
}

/// No minimum past the upper end (below it) of any event, by guarded Newton alone.
fn check_no_false_onset(dir: &Path) {
    let out = run_ok(&["verify-events", s(dir), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["false_onsets"].as_u64(), Some(0), "{out}");
    for c in v["events"].as_array().unwrap() {
        // The continuation went down, toward and past the upper end.
        let (hi, last) = (c["bracket"][1].as_f64().unwrap(), c["continuation"]["last_minimum"].as_f64().unwrap());
        assert!(last > hi && c["continuation"]["target"].as_f64().unwrap() < hi, "{c}");
    }
}

#[test]
fn shearing_back_to_zero_steps_down_relaxed_and_analyses_its_events() {
    let fw = forward("reverse-fw");
    let bw = tmp("reverse-bw");
    run_ok(&strs(&back_args(&fw, &bw)));
    let settings = ramp::read_settings(&bw).unwrap();
    assert_eq!((settings.start, settings.step, settings.steps), (0.0135, -1e-4, 135));
    let rows = steps(&bw);
    assert_eq!(rows.len(), 136);
    let fw_rows = steps(&fw);
    assert_eq!(rows.rows()[0].strain_xy, fw_rows.rows()[135].strain_xy, "the shear back starts where it ended");
    for (k, r) in rows.rows().iter().enumerate() {
        assert_eq!(r.step, k);
        assert_eq!(r.strain_xy, 0.0135 + k as f64 * -1e-4, "step {k} is at start + k·step");
        assert!(r.max_force <= TOL && r.lambda_min > 0.0, "step {k}: max|F| {} λ_min {}", r.max_force, r.lambda_min);
        if k > 0 {
            assert!(r.strain_xy < rows.rows()[k - 1].strain_xy);
        }
    }
    let fin = read_extxyz(&bw.join("final.xyz")).unwrap();
    assert!(fin.cell.strain_xy.abs() < 1e-15, "final strain {}", fin.cell.strain_xy);
    assert!(bw.join("snapshots/step_000120.xyz").exists());
    // The small packing has two events on the way back (steps 50 and 82), both saddle-nodes.
    assert!(!events(&bw).is_empty(), "no event while shearing back; the test needs one");
    assert!(check_reverse_events(&bw, Control::StrainXy, 1e-13) >= 1, "no saddle-node while shearing back");
    check_no_false_onset(&bw);
    let _ = std::fs::remove_dir_all(&fw);
    let _ = std::fs::remove_dir_all(&bw);
}

/// The N = 1000 paper packing, sheared (events detected only) to γ = 0.0055, just past its event
/// at γ ≈ 0.00536, then back to 0.0045: its first event on the way back (at γ ≈ 0.00484) is a
/// saddle-node, bracketed to 1e-13 with β = ½. About a minute on two cores.
#[test]
fn an_event_while_shearing_the_paper_packing_back_is_a_saddle_node() {
    let (fw, bw) = (tmp("reverse-1000-fw"), tmp("reverse-1000-bw"));
    let input = common::example_path();
    run_ok(&["shear", s(&input), "--out", s(&fw), "--to-strain", "0.0055", "--no-event-analysis", "--quiet"]);
    run_ok(&["shear", s(&fw.join("final.xyz")), "--out", s(&bw), "--to-strain", "0.0045", "--quiet"]);
    let events = events(&bw);
    assert!(!events.is_empty(), "no event between γ = 0.0055 and 0.0045 on the way back; the test needs one");
    assert_eq!(
        check_reverse_events(&bw, Control::StrainXy, 1e-13),
        events.len(),
        "an event on the way back is not a saddle-node"
    );
    check_no_false_onset(&bw);
    let _ = std::fs::remove_dir_all(&fw);
    let _ = std::fs::remove_dir_all(&bw);
}

/// The N = 1000 paper packing under a field raised (events detected only) to E^x = 0.54, just
/// past its first field event at 0.528, then lowered to 0.28: the event on the way down (at
/// E^x ≈ 0.3015) is a saddle-node, bracketed to the ghost resolution (the fit over the profile
/// interval of the onset) with β = ½. About half a minute on two cores.
#[test]
fn an_event_while_lowering_the_field_on_the_paper_packing_is_a_saddle_node() {
    let (up, down) = (tmp("field-1000-up"), tmp("field-1000-down"));
    let input = common::example_path();
    let flags = ["--de", "0.02", "--quiet"];
    run_ok(&[&["field", s(&input), "--out", s(&up), "--to-field", "0.54", "--no-event-analysis"][..], &flags].concat());
    run_ok(&[&["field", s(&up.join("final.xyz")), "--out", s(&down), "--to-field", "0.28"][..], &flags].concat());
    let events = events(&down);
    assert!(!events.is_empty(), "no event between E^x = 0.54 and 0.28 on the way down; the test needs one");
    let limit = chargran::events::GHOST_LIMITED_BRACKET;
    assert_eq!(check_reverse_events(&down, Control::FieldX, limit), events.len(), "not a saddle-node");
    assert!(events.iter().all(|e| num(e, "bracket_resolution") > 1e-13), "the bracket is not ghost-limited");
    check_no_false_onset(&down);
    let _ = std::fs::remove_dir_all(&up);
    let _ = std::fs::remove_dir_all(&down);
}

/// max_i |r_i − r'_i| once the mean difference (a translation, a zero mode) is removed.
fn distance(a: &chargran::state::State, b: &chargran::state::State) -> f64 {
    common::max_distance_modulo_translation(a, b)
}

/// An elastic segment (no event either way: the small packing's first event is at γ = 0.0127)
/// sheared back retraces the forward branch: at equal γ the states agree to 1e-8 d in position
/// and their energies and stresses to 1e-8.
#[test]
fn shearing_an_elastic_segment_back_retraces_the_forward_branch() {
    let (fw, bw) = (tmp("retrace-fw"), tmp("retrace-bw"));
    let n = 50;
    run_ok(&["shear", s(&small_fixture()), "--out", s(&fw), "--to-strain", "0.005", "--save-every", "1", "--quiet"]);
    run_ok(&["shear", s(&fw.join("final.xyz")), "--out", s(&bw), "--to-strain", "0", "--save-every", "1", "--quiet"]);
    let (up, down) = (steps(&fw), steps(&bw));
    assert_eq!((up.len(), down.len()), (n + 1, n + 1));
    assert!(up.event_rows().is_empty() && down.event_rows().is_empty(), "the segment is not elastic");
    for j in 0..=n {
        let (a, b) = (&up.rows()[n - j], &down.rows()[j]);
        assert!((a.strain_xy - b.strain_xy).abs() < 1e-15, "step {j}: γ {} against {}", b.strain_xy, a.strain_xy);
        for (what, x, y) in [
            ("energy_total", a.energy_total, b.energy_total),
            ("energy_elastic", a.energy_elastic, b.energy_elastic),
            ("energy_electrostatic", a.energy_electrostatic, b.energy_electrostatic),
            ("stress_xy", a.stress_xy, b.stress_xy),
            ("pressure", a.pressure, b.pressure),
        ] {
            assert!((x - y).abs() <= 1e-8, "γ = {}: {what} {y} back, {x} forward", a.strain_xy);
        }
        assert!((a.lambda_min - b.lambda_min).abs() <= 1e-6 * a.lambda_min, "γ = {}: λ_min", a.strain_xy);
        // Positions: the snapshots of both runs (step 0 of either is not one; the forward run's
        // last step is the shear back's start, its final.xyz).
        if (1..n).contains(&j) {
            let sa = read_extxyz(&fw.join(format!("snapshots/step_{:06}.xyz", n - j))).unwrap();
            let sb = read_extxyz(&bw.join(format!("snapshots/step_{j:06}.xyz"))).unwrap();
            let d = distance(&sa, &sb);
            assert!(d <= 1e-8, "γ = {}: positions differ by {d:e}", a.strain_xy);
        }
    }
    let _ = std::fs::remove_dir_all(&fw);
    let _ = std::fs::remove_dir_all(&bw);
}

/// A shear back killed during its first event analysis, and one killed after a checkpoint past
/// both events, resume to the bytes of an uninterrupted shear back.
#[test]
fn a_shear_back_killed_and_resumed_gives_identical_files() {
    let fw = forward("reverse-kill-fw");
    let reference = tmp("reverse-kill-ref");
    run_ok(&strs(&back_args(&fw, &reference)));
    assert!(!events(&reference).is_empty(), "the reference has no event to kill in");
    for point in ["event_analysis", "checkpoint:100"] {
        let b = tmp(&format!("reverse-killed-{}", point.replace(':', "_")));
        kill_at(&strs(&back_args(&fw, &b)), point);
        assert!(!b.join("final.xyz").exists(), "killed at {point} after the run finished");
        run_ok(&["shear", "--resume", s(&b), "--quiet"]);
        assert_same_run(&reference, &b);
        let _ = std::fs::remove_dir_all(&b);
    }
    // A run stopped on request (between steps) resumes the same way.
    let settings = ramp::default_settings(fw.join("final.xyz"), Control::StrainXy, 0.0135, -1e-4, 60);
    let (a, b) = (tmp("reverse-stop-ref"), tmp("reverse-stop"));
    ramp::start(&settings, &a, false, &chargran::observe::Silent).unwrap();
    let stopper = StopAfter { after: 5, done: Default::default() };
    assert!(matches!(ramp::start(&settings, &b, false, &stopper), Err(chargran::Error::Interrupted(_))));
    ramp::resume(&b, &chargran::observe::Silent, Some(&chargran::control::Protocol::Shear)).unwrap();
    assert_same_run(&a, &b);
    for d in [fw, reference, a, b] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn a_field_ramp_lowers_the_field_to_its_target() {
    let (up, down) = (tmp("field-up"), tmp("field-down"));
    run_ok(&["field", s(&small_fixture()), "--out", s(&up), "--to-field", "0.05", "--quiet"]);
    run_ok(&["field", s(&up.join("final.xyz")), "--out", s(&down), "--to-field", "0", "--de", "0.01", "--quiet"]);
    let settings = ramp::read_settings(&down).unwrap();
    assert_eq!((settings.control, settings.step, settings.steps), (Control::FieldX, -0.01, 5));
    assert!((settings.start - 0.05).abs() < 1e-15);
    let (a, b) = (steps(&up), steps(&down));
    assert_eq!(b.len(), 6);
    for (k, r) in b.rows().iter().enumerate() {
        assert_eq!(r.field_x, settings.start + k as f64 * settings.step);
        assert!(r.max_force <= TOL);
        // The field branch is elastic here: down retraces up.
        let f = &a.rows()[5 - k];
        assert!((r.field_x - f.field_x).abs() < 1e-15);
        assert!((r.energy_total - f.energy_total).abs() <= 1e-8 && (r.polarization_x - f.polarization_x).abs() <= 1e-8);
    }
    // A target within half a step of the start: a ramp of no step, refused naming the options.
    let none = tmp("field-none");
    let (code, err) = run_fail(&["field", s(&up.join("final.xyz")), "--out", s(&none), "--to-field", "0.054"]);
    assert!(code == chargran::error::EXIT_USAGE as i32, "{err}");
    assert!(err.contains("--to-field 0.054 with --de 0.01") && err.contains("no step"), "{err}");
    let (_, err) =
        run_fail(&["field", s(&up.join("final.xyz")), "--out", s(&none), "--to-field", "0", "--de", "-0.01"]);
    assert!(err.contains("--de -0.01: the step must be a positive number"), "{err}");
    assert!(!none.exists(), "a refused run created its directory");
    let _ = std::fs::remove_dir_all(&up);
    let _ = std::fs::remove_dir_all(&down);
}

/// The run.toml of a raising ramp as chargran wrote it before ramps could go down: it reads
/// with the same values and is written back to the same bytes (so such runs resume as they
/// did); a zero step is refused naming the key, a negative one is a lowering ramp.
#[test]
fn the_run_toml_of_a_raising_ramp_reads_as_before() {
    let old = r#"format = 2
protocol = "shear"
input = "tests/fixtures/small_packing_n200_rc6.xyz"
control = "strain_xy"
start = 0.0
step = 0.0001
steps = 135
tol = 0.0000000001
save_every = 0
snapshots_at = []
analyse_events = true
analyse_first = 0
event_displacement = 0.02
bracket_tolerance = 0.0000000000001
series_points = 18
series_closest = 0.00000000001
linear_algebra = "dense"

[provenance]
program = "chargran"
version = "0.1.0"
command_line = ["chargran", "shear", "tests/fixtures/small_packing_n200_rc6.xyz", "--out", "fw", "--to-strain", "0.0135", "--quiet"]
threads = 2
"#;
    let d = tmp("old-run-toml");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("run.toml"), old).unwrap();
    let settings = ramp::read_settings(&d).unwrap();
    assert_eq!((settings.start, settings.step, settings.steps), (0.0, 1e-4, 135));
    chargran::rundir::write_settings(&d, &settings).unwrap();
    assert_eq!(std::fs::read_to_string(d.join("run.toml")).unwrap(), old, "run.toml is written differently");
    for (step, ok) in [("-0.0001", true), ("0.0", false), ("nan", false)] {
        std::fs::write(d.join("run.toml"), old.replace("step = 0.0001", &format!("step = {step}"))).unwrap();
        match ramp::read_settings(&d) {
            Ok(s) => assert!(ok && s.step == -1e-4, "step = {step} read"),
            Err(e) => assert!(!ok && e.to_string().contains("key 'step'"), "step = {step}: {e}"),
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}
