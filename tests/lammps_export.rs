//! `chargran export --lammps`: LAMMPS, running the exported input script, reproduces chargran's
//! energies, stress and forces (the values `chargran inspect` prints) to 1e-8 relative.
//! `chargran export --lammps --protocol shear|field`: LAMMPS on two MPI ranks, running the
//! exported AQS loop, and `chargran import-lammps`, give the energies and stress of `chargran
//! shear` (`field`) step for step to 1e-8 relative (`aqs_matches_chargran`); `mpirun` is needed
//! as LAMMPS is.
//!
//! LAMMPS is found as `$CHARGRAN_LAMMPS`, else `lmp` on the PATH. Where there is none the test
//! reports itself skipped, unless `CHARGRAN_REQUIRE_LAMMPS=1` (set by .ci/run, which installs
//! Debian's `lammps`): then a missing LAMMPS is a failure.
//!
//! The measures, all of them asserted below 1e-8:
//! - energies: |ΔU_elas| / |U_elas|, |ΔU_elec| / |U_elec|, |ΔU_field| / |U_field| and
//!   |ΔU| / |U|, each part against itself;
//! - stress: |Δσ^αβ| / |σ^αβ| for each component (LAMMPS's pressure tensor is −σ);
//! - forces: max_i |ΔF_i| / max_(i<j) |Φ′(r_ij)|, the largest force difference of a particle
//!   against the largest pair force of the state. A relaxed packing has |F_i| ~ 1e-11 (sums of
//!   pair forces ~ 10³ that cancel), so a ratio to max_i |F_i| would measure rounding there; for
//!   the states out of equilibrium max_i |ΔF_i| / max_i |F_i| is asserted as well.

mod common;

use chargran::io::lammps::{FORCES_FILE, INPUT_FILE};
use chargran::io::{read_extxyz, write_extxyz};
use chargran::neighbor::brute_force_pairs;
use chargran::observables::{Evaluation, ForceField};
use chargran::potential::{Pair, PairPotential, PairTerm};
use chargran::state::State;
use common::{bin, example_path, run_fail, tmp};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The agreement the export promises.
const TOLERANCE: f64 = 1e-8;

/// The LAMMPS binary, or None (after reporting the skip) where there is none and none is
/// required.
fn lammps() -> Option<PathBuf> {
    let required = std::env::var("CHARGRAN_REQUIRE_LAMMPS").is_ok_and(|v| v == "1");
    let candidates = std::env::var("CHARGRAN_LAMMPS").ok().into_iter().chain(["lmp".to_string()]);
    for c in candidates {
        let ok = std::process::Command::new(&c)
            .arg("-h")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            return Some(PathBuf::from(c));
        }
    }
    if required {
        panic!("CHARGRAN_REQUIRE_LAMMPS=1 but no LAMMPS binary: set CHARGRAN_LAMMPS or put lmp on the PATH");
    }
    chargran::testhook::report_skipped("lammps_export", "no LAMMPS binary (CHARGRAN_LAMMPS or lmp)", false);
    None
}

/// Run `in.lammps` in `dir`; the thermo values of step 0 by column name.
fn run_lammps(lmp: &Path, dir: &Path) -> HashMap<String, f64> {
    let out = std::process::Command::new(lmp)
        .args(["-in", INPUT_FILE, "-log", "log.lammps", "-screen", "none"])
        .current_dir(dir)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .unwrap();
    let log = std::fs::read_to_string(dir.join("log.lammps")).unwrap_or_default();
    assert!(out.status.success(), "LAMMPS failed in {}:\n{log}", dir.display());
    assert!(!log.contains("ERROR"), "{log}");
    let lines: Vec<&str> = log.lines().collect();
    let k = lines.iter().position(|l| l.trim_start().starts_with("Step ")).expect("a thermo header");
    let names: Vec<&str> = lines[k].split_whitespace().collect();
    let values: Vec<f64> = lines[k + 1].split_whitespace().map(|v| v.parse().unwrap()).collect();
    assert_eq!(names.len(), values.len(), "{}\n{}", lines[k], lines[k + 1]);
    names.into_iter().map(String::from).zip(values).collect()
}

/// The forces of `forces.dump`, in id order (ids must be 1..=N, sorted).
fn read_forces(dir: &Path) -> Vec<[f64; 2]> {
    let text = std::fs::read_to_string(dir.join(FORCES_FILE)).unwrap();
    let mut lines = text.lines();
    for l in lines.by_ref() {
        if l.starts_with("ITEM: ATOMS") {
            assert_eq!(l.trim(), "ITEM: ATOMS id fx fy");
            break;
        }
    }
    lines
        .enumerate()
        .map(|(k, l)| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v[0] as usize, k + 1, "forces.dump is sorted by id");
            [v[1], v[2]]
        })
        .collect()
}

/// max_(i<j) |Φ′(r_ij)|: the scale of the pair forces each F_i sums.
fn largest_pair_force(state: &State) -> f64 {
    let pot = PairPotential::new(&state.params);
    let mut worst = 0.0f64;
    for (i, j) in brute_force_pairs(state, pot.cutoff()) {
        let (pi, pj) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
        let r = (dx * dx + dy * dy).sqrt();
        worst = worst.max(pot.terms(r, &Pair::of(&state.diameters, &state.charges, i, j)).d1.abs());
    }
    worst
}

/// Export `state` with the program, run LAMMPS, compare; print and return the worst measure.
fn compare(lmp: &Path, name: &str, state: &State) -> f64 {
    let dir = tmp(&format!("lammps-{name}"));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("input.xyz");
    write_extxyz(&input, state).unwrap();
    let out_dir = dir.join("lammps");
    let out = bin().args(["export", input.to_str().unwrap(), "--lammps", out_dir.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success(), "export: {}", String::from_utf8_lossy(&out.stderr));
    // chargran's values: the library evaluation that `inspect` prints, of the file as written.
    let state = read_extxyz(&input).unwrap();
    let ev: Evaluation = ForceField::new(&state).unwrap().evaluate(&state).unwrap();
    let thermo = run_lammps(lmp, &out_dir);
    let forces = read_forces(&out_dir);
    assert_eq!(forces.len(), state.n());

    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    let s = ev.stress();
    let mut measures = vec![
        ("U_elas", rel(thermo["c_uelas"], ev.energy_elastic)),
        ("U_elec", rel(thermo["c_uelec"], ev.energy_electrostatic)),
        ("U", rel(thermo["PotEng"], ev.energy_total())),
        ("sigma_xx", rel(-thermo["Pxx"], s[0])),
        ("sigma_xy", rel(-thermo["Pxy"], s[1])),
        ("sigma_yy", rel(-thermo["Pyy"], s[2])),
        ("pressure", rel(thermo["Press"], ev.pressure())),
    ];
    if ev.energy_field != 0.0 {
        measures.push(("U_field", rel(thermo["f_efield"], ev.energy_field)));
    } else {
        assert_eq!(thermo["f_efield"], 0.0);
    }
    let df = forces
        .iter()
        .zip(&ev.forces)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .fold(0.0f64, f64::max);
    let pair_scale = largest_pair_force(&state);
    measures.push(("max|dF| / max pair force", df / pair_scale));
    let fmax = ev.max_force();
    if fmax > 1e-6 {
        measures.push(("max|dF| / max|F|", df / fmax));
    }
    eprintln!(
        "{name}: N = {}, U = {:.12e}, max pair force {pair_scale:.3e}, max|F| {fmax:.3e}, max|dF| {df:.3e}",
        state.n(),
        ev.energy_total()
    );
    let mut worst = 0.0f64;
    for (what, m) in &measures {
        eprintln!("  {what:<26} {m:.3e}");
        assert!(*m < TOLERANCE, "{name}: {what} differs by {m:e} relative (tolerance {TOLERANCE:e})");
        worst = worst.max(*m);
    }
    let _ = std::fs::remove_dir_all(&dir);
    worst
}

/// The paper packing at γ = 0, E = 0; sheared affinely to γ = 0.01 under E = (0.5, 0.2) (out of
/// equilibrium: forces O(1) and more); and that state again at γ + 1, the same Lees–Edwards
/// lattice, with every particle tracked in another image (positions shifted by lattice vectors:
/// the pair terms are unchanged, U_field counts the tracked images, and LAMMPS's tilt is the
/// reduced γ − round(γ)).
#[test]
fn lammps_reproduces_energy_stress_and_forces() {
    let Some(lmp) = lammps() else { return };
    let packing = read_extxyz(&example_path()).unwrap();
    compare(&lmp, "packing", &packing);

    let mut sheared = packing.clone();
    let mut cell = sheared.cell;
    cell.shear_affinely(&mut sheared.positions, 0.01);
    sheared.cell = cell;
    sheared.field = [0.5, 0.2];
    compare(&lmp, "sheared-field", &sheared);

    let mut images = sheared.clone();
    let l = images.cell.length;
    images.cell.strain_xy += 1.0;
    let g = images.cell.strain_xy;
    for (i, p) in images.positions.iter_mut().enumerate() {
        let (n, m) = ((i % 3) as f64 - 1.0, (i % 5) as f64 - 2.0);
        p[0] += n * l + m * g * l;
        p[1] += m * l;
    }
    compare(&lmp, "images", &images);
}

#[test]
fn export_refuses_what_it_cannot_write_faithfully() {
    let dir = tmp("lammps-refusals");
    std::fs::create_dir_all(&dir).unwrap();
    let example = example_path();
    let ex = example.to_str().unwrap();
    // A missing input names the file.
    let (code, err) = run_fail(&["export", dir.join("missing.xyz").to_str().unwrap(), "--lammps", "out"]);
    assert!(err.contains("missing.xyz"), "{code}: {err}");
    // A non-finite coordinate: the reader's file:line error, and nothing written.
    let text = std::fs::read_to_string(&example).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut fields: Vec<String> = lines[7].split_whitespace().map(String::from).collect();
    fields[1] = "NaN".into();
    lines[7] = fields.join(" ");
    let nan = dir.join("nan.xyz");
    std::fs::write(&nan, lines.join("\n") + "\n").unwrap();
    let out = dir.join("nan-out");
    let (code, err) = run_fail(&["export", nan.to_str().unwrap(), "--lammps", out.to_str().unwrap()]);
    assert!(err.contains("nan.xyz:8"), "{code}: {err}");
    assert_eq!(code, chargran::error::EXIT_INPUT as i32);
    assert!(!out.exists());
    // An overlap beyond --max-overlap: the pair, its size and the option.
    let out = dir.join("small");
    let (code, err) = run_fail(&["export", ex, "--lammps", out.to_str().unwrap(), "--max-overlap", "0.01"]);
    assert!(err.contains("--max-overlap") && err.contains("overlap by") && err.contains("packing_seed21.xyz"), "{err}");
    assert_eq!(code, chargran::error::EXIT_INPUT as i32);
    assert!(!out.exists(), "nothing is written for a refused state");
    // A --max-overlap out of range is the option's fault, not the input's.
    for bad in ["0", "-1", "nan", "0.6", "1e9"] {
        let (code, err) = run_fail(&["export", ex, "--lammps", out.to_str().unwrap(), "--max-overlap", bad]);
        assert_eq!(code, chargran::error::EXIT_USAGE as i32, "{bad}: {err}");
        assert!(err.contains("--max-overlap") && !err.contains("packing_seed21.xyz"), "{bad}: {err}");
    }
    let (_, err) = run_fail(&["export", ex, "--lammps", out.to_str().unwrap(), "--tolerance", "0"]);
    assert!(err.contains("--tolerance"), "{err}");
    // A non-empty directory needs --force, which replaces the export's files and keeps the rest.
    let full = dir.join("full");
    std::fs::create_dir_all(&full).unwrap();
    std::fs::write(full.join("notes.txt"), "mine").unwrap();
    let (_, err) = run_fail(&["export", ex, "--lammps", full.to_str().unwrap()]);
    assert!(err.contains("not empty") && err.contains("--force"), "{err}");
    let out = bin().args(["export", ex, "--lammps", full.to_str().unwrap(), "--force", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["n"], 1000);
    // The program's default tolerance is the library's.
    let help = String::from_utf8(bin().args(["export", "--help"]).output().unwrap().stdout).unwrap();
    assert!(help.contains("[default: 1e-9]") && chargran::io::lammps::DEFAULT_TOLERANCE == 1e-9, "{help}");
    for t in report["hertz"].as_array().unwrap().iter().chain(report["coulomb"].as_array().unwrap()) {
        assert!(t["force_error"].as_f64().unwrap() <= chargran::io::lammps::DEFAULT_TOLERANCE, "{t}");
    }
    assert_eq!(std::fs::read_to_string(full.join("notes.txt")).unwrap(), "mine");
    for f in chargran::io::lammps::EXPORT_FILES {
        assert!(full.join(f).is_file(), "{f}");
    }
    // A file where the directory should be.
    let (_, err) = run_fail(&["export", ex, "--lammps", full.join("notes.txt").to_str().unwrap()]);
    assert!(err.contains("not a directory"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// LAMMPS's own interpolant (`pair_write` through the exported pair styles) is the one the
/// exporter sizes its tables by ([`LammpsSpline`]), and it is within the export's tolerance of
/// the exact potential: checked at 4001 points evenly spaced in r (not the tables' knots) over
/// the contact range, over its last 1e-4 (where the error peaks) and over the Coulomb range of
/// three type pairs.
#[test]
fn lammps_interpolates_the_tables_as_the_exporter_predicts() {
    use chargran::io::lammps::{export, write_export, ExportOptions, LammpsSpline, TableSection, DEFAULT_TOLERANCE};
    use chargran::potential::{DampedShiftedCoulomb, Hertz, PairTerms};
    let Some(lmp) = lammps() else { return };
    let state = read_extxyz(&example_path()).unwrap();
    let exported = export(&state, &ExportOptions::default()).unwrap();
    let dir = tmp("lammps-pair-write");
    std::fs::create_dir_all(&dir).unwrap();
    write_export(&dir, &exported).unwrap();
    let report = &exported.report;
    let section = |sections: &[TableSection], k: &str| sections.iter().find(|s| s.keyword == k).unwrap().clone();
    let hertz = Hertz { kn: state.params.kn };
    let coulomb = DampedShiftedCoulomb::new(state.params.alpha, state.params.rc);
    // (types, diameters, charge product, Hertz and Coulomb sections)
    let cases = [
        ((1, 1), (1.0, 1.0), 1.0, "HERTZ_AA", "DSF_LIKE"),
        ((1, 4), (1.0, 1.4), -1.0, "HERTZ_AB", "DSF_UNLIKE"),
        ((3, 4), (1.4, 1.4), -1.0, "HERTZ_BB", "DSF_UNLIKE"),
    ];
    let points = 4001;
    let mut script: String =
        exported.input.lines().take_while(|l| !l.starts_with("fix ")).map(|l| format!("{l}\n")).collect();
    for ((ti, tj), _, _, hk, ck) in &cases {
        let (h, c) = (section(&report.hertz, hk), section(&report.coulomb, ck));
        // Contact range (Hertz + Coulomb), then beyond contact (Coulomb alone) to just inside R_c.
        script.push_str(&format!("pair_write {ti} {tj} {points} r {:e} {:e} pw.txt C{ti}{tj}\n", h.r_lo, h.r_hi));
        // The last 1e-4 before contact, where the Hertz kink makes the interpolation error peak.
        script.push_str(&format!(
            "pair_write {ti} {tj} {points} r {:e} {:e} pw.txt K{ti}{tj}\n",
            h.r_hi - 1e-4,
            h.r_hi
        ));
        script.push_str(&format!(
            "pair_write {ti} {tj} {points} r {:e} {:e} pw.txt F{ti}{tj}\n",
            h.r_hi,
            c.r_hi * (1.0 - 1e-9)
        ));
    }
    std::fs::write(dir.join("pw.lammps"), script).unwrap();
    let out = std::process::Command::new(&lmp)
        .args(["-in", "pw.lammps", "-log", "none", "-screen", "none"])
        .current_dir(&dir)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    let text = std::fs::read_to_string(dir.join("pw.txt")).unwrap();
    let mut sections: HashMap<String, Vec<[f64; 3]>> = HashMap::new();
    let mut current = String::new();
    for line in text.lines() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        match fields.as_slice() {
            [k] if k.starts_with(['C', 'K', 'F']) => current = k.to_string(),
            [_, r, e, f] => sections.entry(current.clone()).or_default().push([
                r.parse().unwrap(),
                e.parse().unwrap(),
                f.parse().unwrap(),
            ]),
            _ => {}
        }
    }
    for ((ti, tj), (di, dj), qq, hk, ck) in cases {
        let (h, c) = (section(&report.hertz, hk), section(&report.coulomb, ck));
        let pair = Pair { di, dj, qi: 1.0, qj: qq };
        let hertz_terms = move |r: f64| hertz.terms(r, &pair);
        let coulomb_terms = move |r: f64| coulomb.unit_terms(r).scaled(qq);
        let hs = LammpsSpline::new(h.r_lo, h.r_hi, h.points, &hertz_terms);
        let cs = LammpsSpline::new(c.r_lo, c.r_hi, c.points, &coulomb_terms);
        let contact_scale = h.force_scale.max(c.force_scale);
        for (region, scale) in [("C", contact_scale), ("K", contact_scale), ("F", c.force_scale)] {
            let rows = &sections[&format!("{region}{ti}{tj}")];
            assert_eq!(rows.len(), points);
            let (mut vs_exact, mut vs_emulated) = (0.0f64, 0.0f64);
            for &[r, _e, f] in rows {
                // pair_write prints r to 15 digits: evaluate both references at that r.
                let in_contact = r < h.r_hi;
                let exact: PairTerms = if in_contact { hertz_terms(r) + coulomb_terms(r) } else { coulomb_terms(r) };
                let emulated = cs.evaluate(r).1 + if in_contact { hs.evaluate(r).1 } else { 0.0 };
                vs_exact = vs_exact.max((f + exact.d1).abs() / scale);
                vs_emulated = vs_emulated.max((f - emulated).abs() / scale);
            }
            eprintln!(
                "types {ti} {tj} ({hk} + {ck}), {}: LAMMPS vs exact {vs_exact:.3e}, vs the exporter's spline {vs_emulated:.3e}",
                match region {
                    "C" => "contact range",
                    "K" => "last 1e-4 before contact",
                    _ => "beyond contact",
                }
            );
            assert!(vs_emulated < 1e-12, "LAMMPS's interpolant is not the exporter's: {vs_emulated:e}");
            assert!(vs_exact < DEFAULT_TOLERANCE, "LAMMPS's interpolation error {vs_exact:e}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `mpirun` that runs two ranks here (as root, on 2 cores: `--allow-run-as-root
/// --oversubscribe`), or None (after reporting the skip) where there is none and none is
/// required (`CHARGRAN_REQUIRE_LAMMPS=1` requires it as it requires LAMMPS).
fn mpirun(lmp: &Path) -> Option<Vec<String>> {
    let required = std::env::var("CHARGRAN_REQUIRE_LAMMPS").is_ok_and(|v| v == "1");
    let args: Vec<String> =
        ["mpirun", "--oversubscribe", "--allow-run-as-root", "-np", "2"].iter().map(|s| s.to_string()).collect();
    let ok = std::process::Command::new(&args[0])
        .args(&args[1..])
        .arg(lmp)
        .arg("-h")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        return Some(args);
    }
    if required {
        panic!("CHARGRAN_REQUIRE_LAMMPS=1 but `mpirun -np 2 lmp -h` does not run");
    }
    chargran::testhook::report_skipped("lammps_export", "no mpirun that runs LAMMPS on 2 ranks", false);
    None
}

/// Run `args` (the program's), asserting success; its stdout.
fn chargran_ok(args: &[&str]) -> String {
    let out = bin().args(args).output().unwrap();
    assert!(out.status.success(), "chargran {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// For each energy and stress column, the largest |Δ| / |value| (|Δ| where chargran's value is
/// 0) between two runs' rows, and its step.
fn worst_differences(a: &chargran::rundir::Steps, b: &chargran::rundir::Steps) -> Vec<(&'static str, f64, usize)> {
    let mut worst: Vec<(&str, f64, usize)> = Vec::new();
    let columns = [
        "energy_total",
        "energy_elastic",
        "energy_electrostatic",
        "energy_field",
        "stress_xx",
        "stress_xy",
        "stress_yy",
        "pressure",
    ];
    for c in columns {
        let mut w = (c, 0.0f64, 0usize);
        for (ra, rb) in a.rows().iter().zip(b.rows()) {
            let (x, y) = (ra.value(c).unwrap(), rb.value(c).unwrap());
            let m = if x == 0.0 { (y - x).abs() } else { (y - x).abs() / x.abs() };
            if m > w.1 {
                w = (c, m, ra.step);
            }
        }
        worst.push(w);
    }
    worst
}

/// The exported AQS loop, run by LAMMPS on two MPI ranks and imported, against `chargran
/// shear` (or `field`) of the same packing, step for step: energies and stresses to 1e-8 of
/// each quantity itself (|Δ| / |value|; U_field, zero under shear, absolutely), the control
/// values identical and the event flags equal. Then `plot` and `inspect --modes` read the
/// imported run. Returns the LAMMPS wall time.
fn aqs_matches_chargran(lmp: &Path, name: &str, ramp: &[&str], steps: usize) -> f64 {
    let Some(mpirun) = mpirun(lmp) else { return 0.0 };
    let dir = tmp(&format!("lammps-aqs-{name}"));
    std::fs::create_dir_all(&dir).unwrap();
    let example = example_path();
    let ex = example.to_str().unwrap();
    let (ours, export, run) = (dir.join("chargran"), dir.join("lammps"), dir.join("run"));
    let n = steps.to_string();
    let command = ramp[0];
    let mut args = vec![command, ex, "--out", ours.to_str().unwrap(), "--steps", &n, "--quiet", "--no-event-analysis"];
    args.extend(&ramp[1..]);
    chargran_ok(&args);
    let mut args = vec!["export", ex, "--lammps", export.to_str().unwrap(), "--protocol", command, "--steps", &n];
    args.extend(&ramp[1..]);
    chargran_ok(&args);
    let started = std::time::Instant::now();
    let out = std::process::Command::new(&mpirun[0])
        .args(&mpirun[1..])
        .arg(lmp)
        .args(["-in", INPUT_FILE, "-log", "log.lammps", "-screen", "none"])
        .current_dir(&export)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .unwrap();
    let wall = started.elapsed().as_secs_f64();
    let log = std::fs::read_to_string(export.join("log.lammps")).unwrap_or_default();
    assert!(out.status.success() && !log.contains("ERROR"), "LAMMPS failed in {}:\n{log}", export.display());
    chargran_ok(&["import-lammps", export.to_str().unwrap(), "-o", run.to_str().unwrap()]);
    let a = chargran::rundir::read_steps(&ours.join("steps.csv")).unwrap();
    let b = chargran::rundir::read_steps(&run.join("steps.csv")).unwrap();
    assert_eq!(a.len(), steps + 1);
    assert_eq!(b.len(), steps + 1);
    let worst = worst_differences(&a, &b);
    for (ra, rb) in a.rows().iter().zip(b.rows()) {
        assert_eq!((ra.step, ra.strain_xy, ra.field_x, ra.field_y), (rb.step, rb.strain_xy, rb.field_x, rb.field_y));
        assert_eq!(ra.event, rb.event, "step {}: event flags differ", ra.step);
        assert!(rb.max_force <= 1e-10, "step {}: LAMMPS's max|F| {:e}", rb.step, rb.max_force);
    }
    let dp =
        a.rows().iter().zip(b.rows()).map(|(x, y)| (x.polarization_x - y.polarization_x).abs()).fold(0.0, f64::max);
    eprintln!("{name}: {steps} steps under mpirun -np 2 in {wall:.1} s; max |ΔP^x| {dp:.3e} [q/d]");
    for (c, m, step) in &worst {
        eprintln!("  {c:<22} {m:.3e} (step {step})");
        assert!(*m <= TOLERANCE, "{name}: {c} differs by {m:e} at step {step} (tolerance {TOLERANCE:e})");
    }
    // The figures of the run and the Hessian of a snapshot, as for a chargran run.
    chargran_ok(&["plot", run.to_str().unwrap()]);
    assert!(run.join("figures").read_dir().unwrap().count() > 0);
    let middle = (steps / 2).max(1);
    let snapshot = run.join(format!("snapshots/step_{middle:06}.xyz"));
    let modes = chargran_ok(&["inspect", snapshot.to_str().unwrap(), "--modes", "3", "--json"]);
    let modes: serde_json::Value = serde_json::from_str(&modes).unwrap();
    // λ_min of the LAMMPS state against chargran's at the same step: the same minimum.
    let lambda = modes["modes"][0].as_f64().unwrap();
    let ours = a.rows()[middle].lambda_min;
    eprintln!("  inspect --modes on step {middle}: lambda_min {lambda:.12e}, chargran's {ours:.12e}");
    assert!((lambda - ours).abs() <= 1e-6 * ours.abs(), "lambda_min {lambda:e} against chargran's {ours:e}");
    let _ = std::fs::remove_dir_all(&dir);
    wall
}

/// The steps of an AQS comparison: `$CHARGRAN_LAMMPS_AQS_STEPS`, else `default`. LAMMPS's
/// conjugate gradients take ~550 iterations (~1100 force evaluations, ~20 ms each on one core
/// at N = 1000) a shear step to max|F| ≤ 1e-10, where chargran's Newton steps take ~10: a
/// machine shared with other work may ask for fewer steps (7 still cross the event at step 6).
fn aqs_steps(default: usize) -> usize {
    std::env::var("CHARGRAN_LAMMPS_AQS_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// 20 AQS shear steps of the N = 1000 packing (a plastic event at step 6 among them) in LAMMPS
/// on two MPI ranks, step for step against `chargran shear`.
#[test]
fn lammps_aqs_shear_under_mpi_matches_chargran_shear() {
    let Some(lmp) = lammps() else { return };
    aqs_matches_chargran(&lmp, "shear", &["shear"], aqs_steps(20));
}

/// A field ramp, E^x raised in steps of 0.01 from 0 (the field as q E on every particle, its
/// energy −Σ q r·E over the unwrapped positions in `pe`), against `chargran field`.
#[test]
fn lammps_aqs_field_under_mpi_matches_chargran_field() {
    let Some(lmp) = lammps() else { return };
    aqs_matches_chargran(&lmp, "field", &["field"], aqs_steps(5).min(5));
}
