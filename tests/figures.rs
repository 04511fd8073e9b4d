//! The paper's Figs. 2–11 from a synthetic run directory: every figure function writes a PNG
//! that decodes (signature) and a non-empty SVG; the readers of steps.csv and events.json
//! accept the documented schema and refuse a table without a required column.
//!
//! Set CHARGRAN_KEEP_FIGURES=1 to keep the output (its folder is printed) for a look.

use chargran::control::Control;
use chargran::geometry::LeesEdwardsBox;
use chargran::io::npy::write_npy_f64;
use chargran::report::figures::*;
use chargran::report::plot::{fig_arrow_field, fig_lambda_approach, fig_observables_vs_control, ArrowView, Panel};
use chargran::rundir::{read_events, read_steps, StepColumn, StepQuantity, STEP_COLUMNS};
use chargran::state::{PotentialParams, State, LARGE_DIAMETER, SMALL_DIAMETER};
use std::path::{Path, PathBuf};

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];

/// A fresh folder under the system's temp dir, unique per test and process.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("chargran_figures_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn clean(dir: &Path) {
    if std::env::var_os("CHARGRAN_KEEP_FIGURES").is_some() {
        eprintln!("figures kept in {}", dir.display());
    } else {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// Which protocol a synthetic table imitates.
#[derive(Clone, Copy)]
enum Protocol {
    Shear,
    Field,
    ShearUnderField,
}

/// 50 rows of smooth made-up data with saw-tooth drops at two event rows (20 and 37); the
/// shear-under-field table starts with a short field ramp at γ = 0.
fn steps_csv(protocol: Protocol) -> String {
    let header = "step,strain_xy,field_x,field_y,energy_total,energy_elastic,energy_electrostatic,energy_field,\
                  stress_xx,stress_xy,stress_yy,pressure,polarization_x,polarization_y,max_force,lambda_min,\
                  iterations,event";
    let mut out = String::from(header);
    out.push('\n');
    let events = [20usize, 37];
    let ramp = 5;
    for i in 0..50usize {
        // Loading since the last event (a saw tooth).
        let since = i - events.iter().filter(|&&e| e <= i).copied().max().unwrap_or(0);
        let load = since as f64 * 0.02;
        let (gamma, ex) = match protocol {
            Protocol::Shear => (i as f64 * 1e-4, 0.0),
            Protocol::Field => (0.0, i as f64 * 1e-2),
            Protocol::ShearUnderField if i < ramp => (0.0, i as f64 * 0.1),
            Protocol::ShearUnderField => ((i - ramp) as f64 * 1e-4, 0.5),
        };
        let u_el = 40.0 + 30.0 * load * load + 0.1 * i as f64;
        let u_ec = -350.0 - 2.0 * load + 0.3 * (i as f64 * 0.3).sin();
        let u_f = -ex * 3.0;
        let sxy = 0.01 + load * 0.5;
        let sxx = -1.5 + 0.2 * load;
        let syy = -1.4 + 0.1 * load;
        let px = 0.30 + 0.01 * (i as f64 * 0.2).sin() + if i >= 20 { 0.02 } else { 0.0 };
        let py = 0.15 - 0.005 * (i as f64 * 0.25).cos() - if i >= 37 { 0.01 } else { 0.0 };
        let lam = 0.5 * (1.0 - load).max(0.01).sqrt();
        let event = u8::from(events.contains(&i));
        out.push_str(&format!(
            "{i},{gamma},{ex},0,{},{u_el},{u_ec},{u_f},{sxx},{sxy},{syy},{},{px},{py},1e-11,{lam},{},{event}\n",
            u_el + u_ec + u_f,
            -(sxx + syy) / 2.0,
            100 + i
        ));
    }
    out
}

/// 8 particles (4 small, 4 large, each class neutral) spread over an L = 30 box at γ = 0.02,
/// tracked positions partly outside the cell so that wrapping is exercised.
fn small_state() -> State {
    let l = 30.0;
    let positions = vec![
        [3.0, 4.0],
        [12.0, 5.0],
        [25.0, 6.0],
        [7.0, 14.0],
        [17.0, 15.0],
        [28.0 + 30.0, 24.0],
        [4.0, 25.0 - 30.0],
        [15.0, 26.0],
    ];
    State {
        positions,
        diameters: vec![
            SMALL_DIAMETER,
            SMALL_DIAMETER,
            SMALL_DIAMETER,
            SMALL_DIAMETER,
            LARGE_DIAMETER,
            LARGE_DIAMETER,
            LARGE_DIAMETER,
            LARGE_DIAMETER,
        ],
        charges: vec![1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
        cell: LeesEdwardsBox::new(l, 0.02),
        field: [0.0, 0.0],
        params: PotentialParams::default(),
    }
}

/// A quadrupole-like u and a Ψ close to it (normalized, N × 2).
fn fields(state: &State) -> (Vec<f64>, Vec<f64>) {
    let c = [15.0, 15.0];
    let mut u = Vec::new();
    let mut psi = Vec::new();
    for (k, p) in state.positions.iter().enumerate() {
        let (s, t) = state.cell.reduced_wrapped(*p);
        let (x, y) = (s * 30.0 - c[0], t * 30.0 - c[1]);
        let r2 = (x * x + y * y).max(1.0);
        let (ux, uy) = (x / r2, -y / r2);
        u.extend([ux, uy]);
        // Ψ: same up to a sign and a small perturbation.
        psi.extend([-(ux + 0.01 * k as f64 * 1e-2), -(uy - 0.005)]);
    }
    let norm = |v: &mut Vec<f64>| {
        let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        v.iter_mut().for_each(|a| *a /= n);
    };
    norm(&mut u);
    norm(&mut psi);
    (u, psi)
}

fn events_json(control: &str, onset: f64) -> String {
    // λ = 2 (onset − c)^0.5 on a log grid of distances 1e-8 … 1e-3, c approaching from below.
    let series: Vec<String> = (0..=20)
        .rev()
        .map(|k| {
            let d = 10f64.powf(-8.0 + 5.0 * k as f64 / 20.0);
            format!("[{:?}, {:?}]", onset - d, 2.0 * d.sqrt())
        })
        .collect();
    format!(
        r#"{{"events": [{{"step": 20, "control": "{control}", "onset": {onset}, "bracket": [{lo}, {hi}],
  "exponent": 0.502, "prefactor": 2.05, "exponent_error": 0.004, "fit_range": [1e-8, 1e-5],
  "lambda_series": [{series}], "overlap": 0.994, "overlap_regular_step": 0.41, "overlap_across_event": null,
  "stress_drop": 0.19, "energy_drop": 1.2, "polarization_jump": [0.02, -0.001],
  "u": "event_0000_u.npy", "psi": "event_0000_psi.npy", "state": "event_0000_state.xyz",
  "a_key_from_the_future": {{"ignored": true}}}}]}}"#,
        lo = onset - 1e-9,
        hi = onset + 1e-9,
        series = series.join(", ")
    )
}

/// A run directory with steps.csv, events.json, u, Ψ and the state.
fn run_dir(root: &Path, name: &str, protocol: Protocol, control: &str, onset: f64) -> PathBuf {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("steps.csv"), steps_csv(protocol)).unwrap();
    std::fs::write(dir.join("events.json"), events_json(control, onset)).unwrap();
    let state = small_state();
    chargran::io::write_extxyz(&dir.join("event_0000_state.xyz"), &state).unwrap();
    let (u, psi) = fields(&state);
    write_npy_f64(&dir.join("event_0000_u.npy"), &[8, 2], &u).unwrap();
    write_npy_f64(&dir.join("event_0000_psi.npy"), &[8, 2], &psi).unwrap();
    dir
}

fn assert_figure(stem: &Path) {
    let png = PathBuf::from(format!("{}.png", stem.display()));
    let svg = PathBuf::from(format!("{}.svg", stem.display()));
    let bytes = std::fs::read(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert!(bytes.len() > 1000, "{}: only {} bytes", png.display(), bytes.len());
    assert_eq!(bytes[..8], PNG_SIGNATURE, "{}: not a PNG", png.display());
    let text = std::fs::read_to_string(&svg).unwrap_or_else(|e| panic!("{}: {e}", svg.display()));
    assert!(text.len() > 1000, "{}: only {} bytes", svg.display(), text.len());
    assert!(text.contains("<svg") && text.trim_end().ends_with("</svg>"), "{}: not an SVG document", svg.display());
}

#[test]
fn every_figure_is_written_as_png_and_svg() {
    let root = scratch("all");
    let shear = run_dir(&root, "shear", Protocol::Shear, "strain_xy", 0.0020);
    let field = run_dir(&root, "field", Protocol::Field, "field_x", 0.20);
    let shear_field = run_dir(&root, "shear_field", Protocol::ShearUnderField, "strain_xy", 0.0015);
    let out = root.join("figures");

    let steps = read_steps(&shear.join("steps.csv")).unwrap();
    assert_eq!(steps.len(), 50);
    assert_eq!(steps.event_rows(), vec![20, 37]);
    let events = read_events(&shear.join("events.json")).unwrap();
    assert_eq!(events.len(), 1);
    let event = &events[0];
    assert_eq!(event.analysis.control, Control::StrainXy);
    assert_eq!(event.analysis.lambda_series.len(), 21);
    assert!(event.analysis.rearrangement.overlap_across_event.is_nan(), "null reads as NaN");
    assert_eq!(event.files.u, "event_0000_u.npy");
    assert!(select_event(&events).is_some());

    let onset = [event.analysis.bracketing.onset];
    let f = |name: &str| out.join(name);
    fig02(&f("fig02"), &steps, &onset, &[]).unwrap();
    fig03(&f("fig03"), &steps, &onset, &[]).unwrap();
    fig06(&f("fig06"), event).unwrap();
    fig07(&f("fig07"), &shear, event, ArrowView::FullBox).unwrap();
    fig07(&f("fig07_zoom"), &shear, event, ArrowView::Zoom { side: 15.0 }).unwrap();

    let fsteps = read_steps(&field.join("steps.csv")).unwrap();
    let fevent = &read_events(&field.join("events.json")).unwrap()[0];
    fig04(&f("fig04"), &fsteps, &[fevent.analysis.bracketing.onset], &[]).unwrap();
    fig08(&f("fig08"), fevent).unwrap();
    fig09(&f("fig09"), &field, fevent, ArrowView::FullBox).unwrap();

    let ssteps = read_steps(&shear_field.join("steps.csv")).unwrap();
    let sevent = &read_events(&shear_field.join("events.json")).unwrap()[0];
    fig05(&f("fig05"), &ssteps, &[sevent.analysis.bracketing.onset], &[]).unwrap();
    fig10(&f("fig10"), sevent).unwrap();
    fig11(&f("fig11"), &shear_field, sevent, ArrowView::FullBox).unwrap();

    // The generic functions directly.
    fig_observables_vs_control(
        &f("generic_observables"),
        &steps,
        StepColumn::StrainXy,
        "strain γˣʸ",
        &[
            Panel {
                series: &[(StepQuantity::Column(StepColumn::Pressure), "p")],
                y_label: "pressure p [q²/d³]",
                mark_events: true,
                from_start: false,
                mark_jumps: true,
            },
            Panel {
                series: &[(StepQuantity::Column(StepColumn::LambdaMin), "λ_min")],
                y_label: "λ_min [q²/d³]",
                mark_events: true,
                from_start: true,
                mark_jumps: false,
            },
        ],
        "pressure and λ_min",
        &[],
        &[],
    )
    .unwrap();
    fig_lambda_approach(&f("generic_lambda"), event, "λ_min").unwrap();
    let state = small_state();
    let (u, psi) = fields(&state);
    let pairs = |v: &[f64]| v.chunks(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>();
    fig_arrow_field(&f("generic_arrows"), &state, &pairs(&u), &pairs(&psi), f64::NAN, "arrows", ArrowView::FullBox)
        .unwrap();

    for name in [
        "fig02",
        "fig03",
        "fig04",
        "fig05",
        "fig06",
        "fig07",
        "fig07_zoom",
        "fig08",
        "fig09",
        "fig10",
        "fig11",
        "generic_observables",
        "generic_lambda",
        "generic_arrows",
    ] {
        assert_figure(&f(name));
    }

    // All ten from the three run directories.
    let written =
        write_paper_figures(&root.join("paper"), Some(&shear), Some(&field), Some(&shear_field), ArrowView::FullBox)
            .unwrap();
    assert_eq!(written.len(), 10, "{written:?}");
    for stem in &written {
        assert_figure(stem);
    }
    clean(&root);
}

#[test]
fn read_steps_names_a_missing_column_and_the_file() {
    let root = scratch("missing");
    let path = root.join("steps.csv");
    let text = steps_csv(Protocol::Shear).replacen(",lambda_min,", ",lambda_smallest,", 1);
    std::fs::write(&path, text).unwrap();
    let err = read_steps(&path).unwrap_err().to_string();
    assert!(err.contains("lambda_min"), "{err}");
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains("missing column"), "{err}");

    // A short row and a non-number are refused with their line.
    let mut short = steps_csv(Protocol::Shear);
    short.push_str("1,2,3\n");
    std::fs::write(&path, short).unwrap();
    let err = read_steps(&path).unwrap_err().to_string();
    assert!(err.contains(":52:"), "{err}");
    let bad = steps_csv(Protocol::Shear).replacen("\n0,0,", "\n0,zero,", 1);
    std::fs::write(&path, bad).unwrap();
    let err = read_steps(&path).unwrap_err().to_string();
    assert!(err.contains(":2:") && err.contains("strain_xy") && err.contains("zero"), "{err}");

    // A missing file says so.
    let err = read_steps(&root.join("nope.csv")).unwrap_err().to_string();
    assert!(err.contains("no such file"), "{err}");
    clean(&root);
}

#[test]
fn steps_lookup_and_derived_columns() {
    let root = scratch("lookup");
    let path = root.join("steps.csv");
    std::fs::write(&path, steps_csv(Protocol::Shear)).unwrap();
    let steps = read_steps(&path).unwrap();
    let u = steps.values(StepQuantity::EnergyPair);
    let (a, b) = (steps.column(StepColumn::EnergyElastic), steps.column(StepColumn::EnergyElectrostatic));
    assert_eq!(u[7], a[7] + b[7]);
    let p = steps.values(StepQuantity::PolarizationMagnitude);
    let (px, py) = (steps.column(StepColumn::PolarizationX)[3], steps.column(StepColumn::PolarizationY)[3]);
    assert!((p[3] - px.hypot(py)).abs() < 1e-15);
    // The columns figures refer to are the file's, by name and in order.
    let names: Vec<&str> = StepColumn::ALL.iter().map(|c| c.name()).collect();
    assert_eq!(names, STEP_COLUMNS);
    assert_eq!(steps.column(StepColumn::Step), steps.rows().iter().map(|r| r.step as f64).collect::<Vec<_>>());
    // An event file that is not of the schema is refused with the file.
    let events = root.join("events.json");
    std::fs::write(&events, r#"{"evts": []}"#).unwrap();
    let err = read_events(&events).unwrap_err().to_string();
    assert!(err.contains("events.json"), "{err}");
    clean(&root);
}

/// A paper-size configuration (the N = 1000 example packing, sheared to γ = 0.08) with a
/// quadrupolar u and a Ψ close to it, and a long saw-tooth table: the figures stay readable and
/// the writers handle 1000 arrows and 2000 rows.
#[test]
fn paper_size_inputs_are_drawn() {
    let example = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz");
    let mut state = chargran::io::read_extxyz(&example).unwrap();
    let mut positions = state.positions.clone();
    state.cell.shear_affinely(&mut positions, 0.08);
    state.positions = positions;
    let root = scratch("paper_size");
    let c = [20.0, 12.0];
    let mut u = Vec::new();
    let mut psi = Vec::new();
    for (k, p) in state.positions.iter().enumerate() {
        let (x, y) = state.cell.minimum_image(p[0] - c[0], p[1] - c[1]);
        let r2 = x * x + y * y + 4.0;
        // A quadrupole: u ∝ (x, −y) / r², plus a little noise in Ψ.
        let (ux, uy) = (x / r2 * (1.0 + 0.3 * (k as f64).sin()), -y / r2);
        u.extend([ux, uy]);
        psi.extend([ux + 0.002 * (k as f64 * 1.7).cos(), uy + 0.002 * (k as f64 * 0.9).sin()]);
    }
    let pairs = |v: &[f64]| v.chunks(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>();
    let stem = root.join("fig07_paper_size");
    fig_arrow_field(
        &stem,
        &state,
        &pairs(&u),
        &pairs(&psi),
        f64::NAN,
        "Fig. 7  synthetic quadrupole",
        ArrowView::FullBox,
    )
    .unwrap();
    assert_figure(&stem);
    let stem = root.join("fig07_paper_size_zoom");
    fig_arrow_field(&stem, &state, &pairs(&u), &pairs(&psi), 0.994, "Fig. 7  zoom", ArrowView::Zoom { side: 18.0 })
        .unwrap();
    assert_figure(&stem);

    // 2000 rows, an event every ~90 steps, polarization jumping both ways.
    let mut text = String::from(
        "step,strain_xy,field_x,field_y,energy_total,energy_elastic,energy_electrostatic,energy_field,stress_xx,\
         stress_xy,stress_yy,pressure,polarization_x,polarization_y,max_force,lambda_min,iterations,event\n",
    );
    let (mut load, mut px, mut py) = (0.0f64, 0.8f64, 0.4f64);
    for i in 0..2000usize {
        let event = i > 0 && (i * 7919) % 89 == 0;
        if event {
            load *= 0.4;
            px += 0.01 * ((i as f64).sin());
            py += 0.005 * ((i as f64 * 1.3).cos());
        } else {
            load += 1e-4;
        }
        let g = i as f64 * 1e-4;
        let (u_el, u_ec) = (60.0 + 2e4 * load * load, -400.0 - 300.0 * load);
        let sxy = 30.0 * load;
        text.push_str(&format!(
            "{i},{g},0,0,{},{u_el},{u_ec},0,-1.5,{sxy},-1.4,1.45,{px},{py},1e-11,0.1,100,{}\n",
            u_el + u_ec,
            u8::from(event)
        ));
    }
    let path = root.join("steps.csv");
    std::fs::write(&path, text).unwrap();
    let steps = read_steps(&path).unwrap();
    assert!(steps.event_rows().len() > 10);
    let stem = root.join("fig02_paper_size");
    fig02(&stem, &steps, &[0.0795], &[]).unwrap();
    assert_figure(&stem);
    clean(&root);
}
