//! `chargran plot RUN_DIR [--out FIGDIR]` (docs/run-directories.md, "Figures of a run"): the figures of a
//! finished, an interrupted and a stopped run, of a field ramp and of a shear under a field, are
//! PNG files of the documented size and SVG documents that hold the plotted series, the event
//! markers and the axis labels; the run directory is left as it was (its lock not taken), and
//! paths that are not run directories, an `--out` that is a file and a broken `steps.csv` are
//! refused with the path (and line).

mod common;

use chargran::error::{EXIT_INPUT, EXIT_IO, EXIT_USAGE};
use common::{files_of, kill_at, run_fail, run_ok, small_fixture, tmp};
use std::path::{Path, PathBuf};

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
/// The colour of the first line of every panel (plot::PALETTE[0]) and of events (EVENT_RED).
const BLUE: &str = "#1F77B4";
const RED: &str = "#D62728";

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A shear run of the small packing to γ = 0.0135: 135 steps, one analysed event (step 127).
fn shear_args(dir: &Path) -> Vec<String> {
    let f = small_fixture();
    ["shear", s(&f), "--out", s(dir), "--to-strain", "0.0135", "--quiet"].iter().map(|a| a.to_string()).collect()
}

fn shear_run(name: &str) -> PathBuf {
    let dir = tmp(name);
    let args = shear_args(&dir);
    run_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    dir
}

/// The files `plot` says it wrote (the lines after "wrote N files to DIR:").
fn listed(stdout: &str) -> Vec<PathBuf> {
    let (_, files) = stdout.split_once(" files to ").unwrap_or_else(|| panic!("no file list in:\n{stdout}"));
    files.lines().skip(1).map(PathBuf::from).collect()
}

/// Width and height of a PNG (its IHDR chunk), after checking the signature.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.len() > 1000, "{}: only {} bytes", path.display(), bytes.len());
    assert_eq!(bytes[..8], PNG_SIGNATURE, "{}: not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}: no IHDR chunk first", path.display());
    let be = |k: usize| u32::from_be_bytes(bytes[k..k + 4].try_into().unwrap());
    (be(16), be(20))
}

/// An SVG figure: checked to be one `<svg>` document whose elements close.
struct Svg(String);

impl Svg {
    fn read(path: &Path) -> Svg {
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(text.starts_with("<svg ") && text.trim_end().ends_with("</svg>"), "{}: not an SVG", path.display());
        assert_eq!(text.matches("<svg").count(), 1, "{}", path.display());
        assert_eq!(text.matches("<text").count(), text.matches("</text>").count(), "{}", path.display());
        for tag in ["<polyline", "<line", "<circle", "<rect"] {
            for element in text.split(tag).skip(1) {
                assert!(element.split('>').next().unwrap().ends_with('/'), "{}: unclosed {tag}", path.display());
            }
        }
        Svg(text)
    }
    /// The elements `<TAG …/>` whose attributes contain `needle`.
    fn elements<'a>(&'a self, tag: &'a str, needle: &'a str) -> impl Iterator<Item = &'a str> + 'a {
        self.0.split(tag).skip(1).map(|e| e.split("/>").next().unwrap()).filter(move |e| e.contains(needle))
    }
    /// Points of the polylines drawn in `colour`.
    fn points(&self, colour: &str) -> usize {
        self.elements("<polyline", colour)
            .map(|e| e.split("points=\"").nth(1).unwrap().split('"').next().unwrap().split_whitespace().count())
            .sum()
    }
    fn has_text(&self, text: &str) -> bool {
        self.0.contains(&format!("\n{text}\n</text>"))
    }
}

fn rows_of(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("steps.csv")).unwrap().lines().count() - 1
}

#[test]
fn a_finished_shear_run_plots_its_figures_and_is_left_untouched() {
    let run = shear_run("plot-finished");
    let rows = rows_of(&run);
    assert_eq!(rows, 136);
    // A process holding the run's lock does not keep plot out: plot does not take it.
    let lock = chargran::rundir::RunLock::acquire(&run).unwrap();
    let before = files_of(&run);
    let out = tmp("plot-finished-figures");
    std::fs::create_dir_all(&out).unwrap();
    // Files of the user's, one named like an event figure, stay: no earlier plot's manifest lists
    // them.
    std::fs::write(out.join("lambda_approach_event_005.png"), b"old").unwrap();
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    let stdout = run_ok(&["plot", s(&run), "--out", s(&out)]);
    drop(lock);
    assert!(stdout.contains("AQS shear at E = 0, steps 0–135 (136 rows), 1 event steps, 1 analysed events; finished"));
    assert!(stdout.contains("event figures: event 0 (step 127)"), "{stdout}");
    assert!(!stdout.contains("removed ") && out.join("lambda_approach_event_005.png").exists(), "{stdout}");
    assert!(out.join("notes.txt").exists());
    let stems = [
        ("stress_energy_polarization_vs_strain", (1000, 1010)),
        ("energy_terms_vs_strain", (1000, 710)),
        ("lambda_min_vs_strain", (1000, 410)),
        ("lambda_approach_event_000", (1000, 1060)),
        ("nonaffine_u_psi_event_000", (1000, 1000)),
    ];
    let expected: Vec<PathBuf> =
        stems.iter().flat_map(|(stem, _)| ["png", "svg"].map(|e| out.join(format!("{stem}.{e}")))).collect();
    assert_eq!(listed(&stdout), expected, "{stdout}");
    for (stem, size) in stems {
        assert_eq!(png_size(&out.join(format!("{stem}.png"))), size, "{stem}.png");
        Svg::read(&out.join(format!("{stem}.svg")));
    }
    // The stacked figure: σ^xy, U and the three polarization lines against γ, the event a red
    // dot on the stress panel, its onset a dashed red line through every panel.
    let fig = Svg::read(&out.join("stress_energy_polarization_vs_strain.svg"));
    for label in ["strain γˣʸ", "(a)  stress σˣʸ [q²/d³]", "(b)  U_elas + U_elec [q²/d]", "(c)  ΔP [q/d]"] {
        assert!(fig.has_text(label), "no axis label {label}");
    }
    // The polarization is drawn as its change from the first row, whose values the legend gives.
    let steps = std::fs::read_to_string(run.join("steps.csv")).unwrap();
    let header: Vec<&str> = steps.lines().next().unwrap().split(',').collect();
    let first: Vec<f64> = steps.lines().nth(1).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    let column = |name: &str| first[header.iter().position(|h| *h == name).unwrap()];
    let (px, py) = (column("polarization_x"), column("polarization_y"));
    for (legend, start) in [("|P|", px.hypot(py)), ("Pˣ", px), ("Pʸ", py)] {
        let text = format!("\nΔ{legend}  (from ");
        let shown =
            fig.0.split(&text).nth(1).unwrap_or_else(|| panic!("no legend Δ{legend}")).split(')').next().unwrap();
        let shown: f64 = shown.parse().unwrap();
        assert!((shown - start).abs() <= 1e-3 * start.abs(), "Δ{legend} from {shown}, the first row {start}");
    }
    // Every row is a point of the first line of each of the three panels (the line is split
    // where it turns back, the pieces sharing their ends).
    assert!(fig.points(BLUE) >= 3 * rows, "{} points for 3 × {rows} rows", fig.points(BLUE));
    assert_eq!(fig.elements("<circle", RED).count(), 1, "one event, one red dot");
    assert!(fig.elements("<polyline", RED).count() > 10, "the onset's dashed line");
    let lam = Svg::read(&out.join("lambda_min_vs_strain.svg"));
    assert!(lam.has_text("(a)  λ_min [q²/d³]") && lam.points(BLUE) >= rows);
    let approach = Svg::read(&out.join("lambda_approach_event_000.svg"));
    assert!(approach.0.contains("λ_min before event 0 (step 127), γ_P = "), "title of the λ_min figure");
    assert!(approach.has_text("γ_P − γˣʸ"));
    // Nothing in the run directory changed.
    assert!(files_of(&run) == before, "plot --out elsewhere changed the run directory");

    // The default folder is RUN_DIR/figures, the only thing created there: the figures and the
    // manifest of what this plot wrote.
    let stdout = run_ok(&["plot", s(&run)]);
    assert_eq!(listed(&stdout).len(), 10);
    let after = files_of(&run);
    let (figures, rest): (Vec<_>, Vec<_>) = after.into_iter().partition(|(name, _)| name.starts_with("figures/"));
    assert!(rest == before, "plot changed the run directory beyond figures/");
    assert_eq!(figures.len(), 11);
    assert!(run.join("figures").join(chargran::report::run_figures::MANIFEST_FILE).is_file());
    choose_the_event(&run);
    let _ = std::fs::remove_dir_all(&run);
    let _ = std::fs::remove_dir_all(&out);
}

/// `--event K` chooses the event of the event figures; by default it is the one with the
/// largest stress drop, not one whose σ^xy jumps up. The run's one analysed event is listed
/// three times in `events.json`, with stress drops −1 (σ^xy jumping up), its own and 10 times
/// its own.
fn choose_the_event(run: &Path) {
    let path = run.join("events.json");
    let mut doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let event = doc["events"][0].clone();
    let drop = event["stress_drop"].as_f64().unwrap();
    assert!(drop > 0.0, "{drop}");
    let with_drop = |d: f64| {
        let mut e = event.clone();
        e["stress_drop"] = serde_json::json!(d);
        e
    };
    doc["events"] = serde_json::json!([with_drop(-1.0), with_drop(drop), with_drop(10.0 * drop)]);
    std::fs::write(&path, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    let out = run.join("chosen");
    let stdout = run_ok(&["plot", s(run), "--out", s(&out)]);
    assert!(stdout.contains("event figures: event 2 (step 127)"), "the largest drop by default: {stdout}");
    assert!(out.join("lambda_approach_event_002.png").is_file());
    for k in ["0", "1"] {
        let stdout = run_ok(&["plot", s(run), "--out", s(&out), "--event", k]);
        assert!(stdout.contains(&format!("event figures: event {k} (step 127)")), "{stdout}");
        assert!(out.join(format!("nonaffine_u_psi_event_00{k}.svg")).is_file(), "{stdout}");
        // The earlier plot's event figures are its own: removed.
        assert!(stdout.contains("removed ") && stdout.contains("_event_00"), "{stdout}");
    }
    let (code, err) = run_fail(&["plot", s(run), "--event", "3"]);
    assert_eq!(code, i32::from(EXIT_USAGE), "{err}");
    assert!(
        err.contains("--event 3") && err.contains("3 analysed events (0 to 2)") && err.contains("events.json"),
        "{err}"
    );
}

#[test]
fn an_interrupted_run_plots_what_steps_csv_holds() {
    let run = tmp("plot-interrupted");
    let args = shear_args(&run);
    kill_at(&args.iter().map(String::as_str).collect::<Vec<_>>(), "after_csv_append:130");
    assert!(!run.join("final.xyz").exists());
    let rows = rows_of(&run);
    assert_eq!(rows, 131);
    let stdout = run_ok(&["plot", s(&run)]);
    assert!(stdout.contains("steps 0–130 (131 rows)") && stdout.contains("unfinished (135 steps planned)"), "{stdout}");
    let files = listed(&stdout);
    assert_eq!(files.len(), 10, "{stdout}");
    let fig = Svg::read(&run.join("figures/stress_energy_polarization_vs_strain.svg"));
    assert!(fig.0.contains("(unfinished: step 130 of 135)"), "the title says the run is unfinished");
    assert!(fig.points(BLUE) >= 3 * rows);
    // A row being appended (no newline yet) is left out, and said so.
    let mut f = std::fs::OpenOptions::new().append(true).open(run.join("steps.csv")).unwrap();
    std::io::Write::write_all(&mut f, b"131,0.0131,0.0,0.0,319.4").unwrap();
    drop(f);
    let stdout = run_ok(&["plot", s(&run)]);
    assert!(stdout.contains("steps.csv:133: the last line has no newline"), "{stdout}");
    assert!(stdout.contains("steps 0–130 (131 rows)"), "{stdout}");
    // It resumes as before (figures/ is not a file of the run).
    run_ok(&["shear", "--resume", s(&run), "--quiet"]);
    assert!(run.join("final.xyz").exists() && run.join("figures").is_dir());
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn a_stopped_field_ramp_and_a_shear_under_the_field_plot() {
    let f = small_fixture();
    let field = tmp("plot-field");
    run_ok(&["field", s(&f), "--out", s(&field), "--to-field", "0.2", "--de", "0.1", "--quiet"]);
    let sheared = tmp("plot-shear-field");
    let start = field.join("final.xyz");
    run_ok(&["shear", s(&start), "--out", s(&sheared), "--to-strain", "0.002", "--dgamma", "1e-3", "--quiet"]);
    // The field ramp as a run that stopped at its last step: no final.xyz, a stopped.json.
    std::fs::remove_file(field.join("final.xyz")).unwrap();
    let stopped = chargran::rundir::Stopped {
        step: 2,
        control: chargran::control::Control::FieldX,
        value: 0.2,
        reason: "no mechanically stable state at field_x = 0.2 (step 2): test".into(),
    };
    chargran::rundir::write_stopped(&field, &stopped).unwrap();
    let stdout = run_ok(&["plot", s(&field)]);
    assert!(
        stdout.contains("field ramp in Eˣ at γ = 0, steps 0–2") && stdout.contains("stopped at step 2"),
        "{stdout}"
    );
    let fig = Svg::read(&field.join("figures/stress_energy_polarization_vs_field_x.svg"));
    assert!(fig.has_text("field Eˣ [q/d²]") && fig.has_text("(a)  stress σˣˣ [q²/d³]"));
    assert!(fig.0.contains("(no stable state at Eˣ = 0.2)"));
    assert!(Svg::read(&field.join("figures/energy_terms_vs_field_x.svg")).has_text("(c)  U_field = −E·P [q²/d]"));

    let stdout = run_ok(&["plot", s(&sheared)]);
    assert!(stdout.contains("AQS shear at Eˣ = 0.2, steps 0–2 (3 rows)"), "{stdout}");
    assert!(stdout.contains("event figures: none"), "{stdout}");
    assert_eq!(listed(&stdout).len(), 6, "{stdout}");
    let fig = Svg::read(&sheared.join("figures/stress_energy_polarization_vs_strain.svg"));
    assert!(fig.has_text("strain γˣʸ") && fig.points(BLUE) >= 9);
    let _ = std::fs::remove_dir_all(&field);
    let _ = std::fs::remove_dir_all(&sheared);
}

#[test]
fn what_is_not_a_run_is_refused_with_its_path() {
    let root = tmp("plot-refused");
    // A study unit's folder: the run directories inside it are named.
    let unit = root.join("units/tiny_seed1");
    let run = unit.join("1-shear");
    let f = small_fixture();
    run_ok(&["shear", s(&f), "--out", s(&run), "--steps", "2", "--quiet"]);
    let (code, err) = run_fail(&["plot", s(&unit)]);
    assert_eq!(code, EXIT_USAGE as i32, "{err}");
    assert!(err.contains(s(&unit)) && err.contains("not a chargran run directory"), "{err}");
    assert!(err.contains("it holds the run directories 1-shear"), "{err}");
    // The unit's run directory itself plots.
    assert_eq!(listed(&run_ok(&["plot", s(&run)])).len(), 6);

    let missing = root.join("nope");
    let (code, err) = run_fail(&["plot", s(&missing)]);
    assert!(code == EXIT_IO as i32 && err.contains(&format!("{}: no such directory", s(&missing))), "{err}");
    let file = run.join("steps.csv");
    let (code, err) = run_fail(&["plot", s(&file)]);
    assert!(code == EXIT_USAGE as i32 && err.contains(&format!("{}: not a directory", s(&file))), "{err}");
    let (code, err) = run_fail(&["plot", s(&run), "--out", s(&file)]);
    assert!(code == EXIT_USAGE as i32 && err.contains(&format!("--out {}: exists and is not a directory", s(&file))));

    // steps.csv: empty, only its header, a bad cell, missing.
    let text = std::fs::read_to_string(&file).unwrap();
    let header = text.lines().next().unwrap().to_string();
    let bad_cell = text.replacen("\n1,", "\n1,x", 1);
    for (content, needle) in [
        ("", format!("{}: empty file", s(&file))),
        (&*format!("{header}\n"), format!("{}: no rows to plot", s(&file))),
        (&*bad_cell, format!("{}:3: column 'strain_xy'", s(&file))),
    ] {
        std::fs::write(&file, content).unwrap();
        let (code, err) = run_fail(&["plot", s(&run)]);
        assert!(code == EXIT_INPUT as i32 && err.contains(&needle), "expected {needle}: {err}");
    }
    std::fs::remove_file(&file).unwrap();
    let (code, err) = run_fail(&["plot", s(&run)]);
    assert!(code == EXIT_INPUT as i32 && err.contains(&format!("{}: no such file", s(&file))), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn plot_removes_only_the_figures_an_earlier_plots_manifest_lists() {
    let with_event = shear_run("plot-manifest-event");
    let without = tmp("plot-manifest-none");
    let f = small_fixture();
    run_ok(&["shear", s(&f), "--out", s(&without), "--steps", "2", "--quiet"]);
    let out = tmp("plot-manifest-figures");
    std::fs::create_dir_all(&out).unwrap();
    // The user's own files, named as event figures are.
    let mine = ["lambda_approach_event_007.png", "nonaffine_u_psi_event_003.svg"];
    for name in mine {
        std::fs::write(out.join(name), b"mine").unwrap();
    }
    let first = listed(&run_ok(&["plot", s(&with_event), "--out", s(&out)]));
    assert_eq!(first.len(), 10);
    // The user edits one of the earlier plot's figures: it is theirs now.
    let edited = out.join("nonaffine_u_psi_event_000.png");
    std::fs::write(&edited, b"annotated by hand").unwrap();
    let stdout = run_ok(&["plot", s(&without), "--out", s(&out)]);
    assert_eq!(listed(&stdout).len(), 6, "{stdout}");
    for stem in ["lambda_approach_event_000.png", "lambda_approach_event_000.svg", "nonaffine_u_psi_event_000.svg"] {
        assert!(!out.join(stem).exists() && stdout.contains(&format!("removed {}", s(&out.join(stem)))), "{stdout}");
    }
    assert_eq!(std::fs::read(&edited).unwrap(), b"annotated by hand", "{stdout}");
    for name in mine {
        assert_eq!(std::fs::read(out.join(name)).unwrap(), b"mine", "{name}: {stdout}");
    }
    // A manifest that is not one of plot's is not overwritten: refused.
    std::fs::write(out.join(chargran::report::run_figures::MANIFEST_FILE), "my notes\n").unwrap();
    let (code, err) = run_fail(&["plot", s(&without), "--out", s(&out)]);
    assert!(code == EXIT_USAGE as i32 && err.contains(chargran::report::run_figures::MANIFEST_FILE), "{err}");
    for d in [with_event, without, out] {
        let _ = std::fs::remove_dir_all(d);
    }
}
