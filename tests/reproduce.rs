//! `chargran reproduce --quick`: the whole pipeline on shortened ranges, killed with SIGKILL in
//! the middle of its protocol runs and re-run to completion. Every figure and table exists; the
//! tables' differences, recomputed here from their numeric and theory columns, are within
//! tolerance; every run's steps.csv is whole; each protocol found an event; the runs are the
//! units of the report's study directory, which `chargran study status` finds done. A re-run
//! with another seed, or into a report of the earlier layout, is refused.

mod common;

use std::path::{Path, PathBuf};

fn table(out: &Path, name: &str, header: &str) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(out.join("tables").join(name)).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), header, "{name}");
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert!(!rows.is_empty(), "{name} has no rows");
    rows
}

#[test]
fn quick_reproduction_killed_midway_fills_every_figure_and_table() {
    let out = std::env::temp_dir().join(format!("chargran-reproduce-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let args = ["reproduce", "--quick", "--quiet", "--out", out.to_str().unwrap()];
    // Killed while its protocol chains run (the first to append row 20 of its steps.csv), then
    // re-run: finished stages are kept, the runs resume from their checkpoints.
    common::kill_at(&args, "after_csv_append:20");
    let status = common::bin().args(args).status().unwrap();
    assert!(status.success());
    let figs = out.join("figures");
    let names: Vec<String> =
        std::fs::read_dir(&figs).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    for n in 1..=11 {
        for ext in ["png", "svg"] {
            let prefix = format!("fig{n:02}_");
            let f = names.iter().find(|f| f.starts_with(&prefix) && f.ends_with(ext));
            let f = f.unwrap_or_else(|| panic!("no {prefix}*.{ext} in {names:?}"));
            assert!(std::fs::metadata(figs.join(f)).unwrap().len() > 1000, "{f} is empty");
        }
    }
    // Table 1: |numeric − χ^xx| / |χ^xx| (at least the written rel_diff, whose scale also
    // counts |χ^xy| and |χ^yy|).
    for r in table(&out, "table1_polarizability.csv", "field_x,slope_numeric,theory,rel_diff") {
        let rel = (r[1] - r[2]).abs() / r[2].abs();
        assert!(rel <= 1e-6, "Table 1 at E^x = {}: numeric {} vs theory {}: {rel:e}", r[0], r[1], r[2]);
        assert!(r[3] <= rel * (1.0 + 1e-12), "Table 1 at E^x = {}: rel_diff {} above {rel}", r[0], r[3]);
    }
    // Table 2: |numeric − (A + B)| / max(|A|, |B|, |A + B|) from the A and B columns.
    let t2 =
        table(&out, "table2_piezoelectric.csv", "strain_xy,slope_numeric,affine_Py,nonaffine,theory_total,rel_diff");
    for r in &t2 {
        let (a, b) = (r[2], r[3]);
        let scale = a.abs().max(b.abs()).max((a + b).abs());
        let rel = (r[1] - (a + b)).abs() / scale;
        assert!(rel <= 1e-6, "Table 2 at γ = {}: numeric {} vs A + B = {}: {rel:e}", r[0], r[1], a + b);
        assert!(
            (r[5] - rel).abs() <= 1e-9 * rel.max(1e-300) + 1e-15,
            "Table 2 at γ = {}: rel_diff {} vs {rel}",
            r[0],
            r[5]
        );
    }
    // Maxwell: |e − (P^y + E^x χ^yx − Σ)| / max(|e|, |P^y|, |Σ|), with P^y and Σ from Table 2.
    for r in table(&out, "maxwell.csv", "strain_xy,field_x,e_numeric,rhs_numeric,e_theory,rhs_theory,residual") {
        let row2 = t2.iter().find(|q| q[0] == r[0]).expect("Maxwell row without a Table 2 row");
        let (py, sigma) = (row2[2], row2[1]);
        let residual = (r[2] - r[3]).abs() / r[2].abs().max(py.abs()).max(sigma.abs());
        assert!(residual <= 1e-6, "Maxwell at γ = {}: {} vs {}: {residual:e}", r[0], r[2], r[3]);
        let theory = (r[4] - r[5]).abs() / r[4].abs().max(py.abs()).max(sigma.abs());
        assert!(theory <= 1e-12, "Maxwell theory at γ = {}: {} vs {}", r[0], r[4], r[5]);
    }
    // The runs are the study's units (`units/UNIT/K-PROTOCOL`), all done.
    let study = out.join("study");
    let status = common::bin().args(["study", "status", study.to_str().unwrap()]).output().unwrap();
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{text}");
    assert!(text.contains("study paper-quick: 3 units: 3 done"), "{text}");
    let units: Vec<PathBuf> = std::fs::read_dir(study.join("units")).unwrap().flatten().map(|e| e.path()).collect();
    assert_eq!(units.len(), 3, "{units:?}");
    for u in &units {
        assert!(u.join("outcome.json").is_file(), "{}", u.display());
    }
    // The file or directory NAME of the one unit that holds it.
    let run_dir = |name: &str| -> PathBuf {
        let found: Vec<PathBuf> = units.iter().map(|u| u.join(name)).filter(|d| d.exists()).collect();
        assert_eq!(found.len(), 1, "{name}: {found:?}");
        found[0].clone()
    };
    for (run, dir_name) in
        [("shear", "1-shear"), ("field", "1-field"), ("field05", "1-field05"), ("shear_field", "2-shear_field")]
    {
        let dir = run_dir(dir_name);
        // Whole rows, steps 0, 1, 2, … in order: nothing lost or doubled by the kill.
        let csv = std::fs::read_to_string(dir.join("steps.csv")).unwrap();
        assert!(csv.ends_with('\n'));
        for (k, line) in csv.lines().skip(1).enumerate() {
            assert_eq!(line.split(',').count(), chargran::rundir::STEP_COLUMNS.len(), "{run}: row {k} is torn: {line}");
            assert_eq!(line.split(',').next().unwrap(), k.to_string(), "{run}: row {k} out of order");
        }
        if run == "field05" {
            continue;
        }
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("events.json")).unwrap()).unwrap();
        assert!(!v["events"].as_array().unwrap().is_empty(), "no event in the {run} run");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("Table 1") && report.contains("Maxwell") && report.contains("fig07"));
    // The tables are the study's moduli files: Table 1's E^x = 0.5 row is the field unit's.
    let moduli: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir("1-field.moduli.json")).unwrap()).unwrap();
    let point = &moduli["points"][0];
    assert_eq!(point["at"].as_f64(), Some(0.5));
    let row = &table(&out, "table1_polarizability.csv", "field_x,slope_numeric,theory,rel_diff")[0];
    assert_eq!(
        (row[1], row[2]),
        (point["relaxed"]["chi"]["xx"].as_f64().unwrap(), point["hplus"]["chi"]["xx"].as_f64().unwrap())
    );
    // Another seed into the same report: refused, nothing mixed.
    let other = common::bin()
        .args(["reproduce", "--quick", "--quiet", "--seed", "2", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!other.status.success());
    assert!(
        String::from_utf8_lossy(&other.stderr).contains("another seed"),
        "{}",
        String::from_utf8_lossy(&other.stderr)
    );
    // A report of the earlier layout (runs/ and packing.xyz beside the figures): refused.
    let earlier = out.join("earlier");
    std::fs::create_dir_all(earlier.join("runs").join("shear")).unwrap();
    let old =
        common::bin().args(["reproduce", "--quick", "--quiet", "--out", earlier.to_str().unwrap()]).output().unwrap();
    assert!(!old.status.success());
    let e = String::from_utf8_lossy(&old.stderr);
    assert!(e.contains("earlier version") && e.contains("runs"), "{e}");
    assert!(!earlier.join("study").exists());
    let _ = std::fs::remove_dir_all(PathBuf::from(&out));
}
