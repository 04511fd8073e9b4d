//! `chargran reproduce --quick`: the whole pipeline on shortened ranges. Every figure and table
//! exists, the tables are complete and within tolerance, each protocol found an event.

use std::path::PathBuf;
use std::process::Command;

#[test]
fn quick_reproduction_fills_every_figure_and_table() {
    let out = std::env::temp_dir().join(format!("chargran-reproduce-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(env!("CARGO_BIN_EXE_chargran"))
        .args(["reproduce", "--quick", "--quiet", "--out", out.to_str().unwrap()])
        .status()
        .unwrap();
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
    let table = |name: &str, header: &str| -> Vec<Vec<f64>> {
        let text = std::fs::read_to_string(out.join("tables").join(name)).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap(), header, "{name}");
        let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
        assert!(!rows.is_empty(), "{name} has no rows");
        rows
    };
    for r in table("table1_polarizability.csv", "field_x,slope_numeric,theory,rel_diff") {
        assert!(r[3] <= 1e-6, "Table 1 at E^x = {}: rel_diff {}", r[0], r[3]);
    }
    for r in table("table2_piezoelectric.csv", "strain_xy,slope_numeric,affine_Py,nonaffine,theory_total,rel_diff") {
        assert!(r[5] <= 1e-6, "Table 2 at γ = {}: rel_diff {}", r[0], r[5]);
        assert!((r[2] + r[3] - r[4]).abs() <= 1e-12 * r[4].abs().max(1e-300) + 1e-15);
    }
    for r in table("maxwell.csv", "strain_xy,field_x,e_numeric,rhs_numeric,e_theory,rhs_theory,residual") {
        assert!(r[6] <= 1e-6, "Maxwell at γ = {}: residual {}", r[0], r[6]);
    }
    for run in ["shear", "field", "shear_field"] {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("runs").join(run).join("events.json")).unwrap())
                .unwrap();
        assert!(!v["events"].as_array().unwrap().is_empty(), "no event in the {run} run");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("Table 1") && report.contains("Maxwell") && report.contains("fig07"));
    let _ = std::fs::remove_dir_all(PathBuf::from(&out));
}
