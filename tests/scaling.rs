//! `chargran bench scaling`: the table and figure it writes, its sizes read back against the
//! library's own Hessian and factorization, a second run keeping the N already measured, and
//! bad input refused with the option or the file and line named.

mod common;

use chargran::error::{EXIT_INPUT, EXIT_USAGE};
use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::observables::ForceField;
use chargran::spectrum::Solver;
use common::{run_fail, run_ok, small_fixture, tmp};

#[test]
fn bench_scaling_writes_its_table_and_figure_and_keeps_what_it_measured() {
    let out = tmp("scaling");
    std::fs::create_dir_all(out.join("packings")).unwrap();
    std::fs::copy(small_fixture(), out.join("packings/n200.xyz")).unwrap();
    let o = out.to_str().unwrap();
    let report = run_ok(&["--threads", "1", "bench", "scaling", "--n", "200", "--out", o, "--steps", "2", "--quiet"]);
    assert!(report.contains("scaling.csv"), "{report}");
    let csv = std::fs::read_to_string(out.join("scaling.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "n,force_ms,hessian_ms,factor_ms,lambda_min_ms,step_s,peak_rss_mb,nnz_hessian,nnz_factor");
    assert_eq!(lines.len(), 2, "{csv}");
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(row[0], "200");
    let times: Vec<f64> = row[1..7].iter().map(|v| v.parse().unwrap()).collect();
    assert!(times.iter().all(|t| *t > 0.0 && t.is_finite()), "{row:?}");
    // The sizes are those of the library's own Hessian and factorization of the packing.
    let s = read_extxyz(&small_fixture()).unwrap();
    let ff = ForceField::new(&s).unwrap();
    let h = Hessian::assemble(&s, &ff.potential, &ff.list);
    assert_eq!(row[7].parse::<usize>().unwrap(), 4 * s.n() + 8 * h.pairs.len());
    assert_eq!(row[8].parse::<usize>().unwrap(), Solver::default().factorize(&h, 0.0, &ff.list).unwrap().nnz().1);
    for ext in ["png", "svg"] {
        assert!(std::fs::metadata(out.join(format!("scaling.{ext}"))).unwrap().len() > 1000);
    }
    // A second run keeps the row (nothing measured again).
    let again = common::bin().args(["bench", "scaling", "--n", "200", "--out", o]).output().unwrap();
    assert!(again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("N = 200: in"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert_eq!(std::fs::read_to_string(out.join("scaling.csv")).unwrap(), csv);
    // A table that is not one is refused, naming the file and line.
    std::fs::write(out.join("scaling.csv"), "n,time\n200,1\n").unwrap();
    let (code, err) = run_fail(&["bench", "scaling", "--n", "200", "--out", o]);
    assert_eq!(code, EXIT_INPUT as i32, "{err}");
    assert!(err.contains("scaling.csv:1:"), "{err}");
    // A row that is not a number.
    std::fs::write(out.join("scaling.csv"), format!("{}\n200,x,1,1,1,1,1,1,1\n", lines[0])).unwrap();
    let (_, err) = run_fail(&["bench", "scaling", "--n", "200", "--out", o]);
    assert!(err.contains("scaling.csv:2:") && err.contains("'x'"), "{err}");
    // A packing file of another N.
    std::fs::remove_file(out.join("scaling.csv")).unwrap();
    std::fs::copy(small_fixture(), out.join("packings/n400.xyz")).unwrap();
    let (_, err) = run_fail(&["bench", "scaling", "--n", "400", "--out", o, "--quiet"]);
    assert!(err.contains("n400.xyz") && err.contains("N = 200"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

/// On the preconditioned route λ_min is the factorization's own Davidson check: the table says
/// so with NaN in `lambda_min_ms` (no time of its own), and a second run reads that row back.
#[test]
fn bench_scaling_on_the_preconditioned_route_leaves_lambda_min_to_the_factorization() {
    let out = tmp("scaling-preconditioned");
    std::fs::create_dir_all(out.join("packings")).unwrap();
    std::fs::copy(small_fixture(), out.join("packings/n200.xyz")).unwrap();
    let o = out.to_str().unwrap();
    let args = ["bench", "scaling", "--n", "200", "--out", o, "--steps", "1", "--linear-algebra", "preconditioned"];
    run_ok(&[&["--threads", "1"], &args[..], &["--quiet"]].concat());
    let csv = std::fs::read_to_string(out.join("scaling.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).expect("a row").split(',').collect();
    assert_eq!(row[4], "NaN", "{csv}");
    for (k, v) in row[1..7].iter().enumerate().filter(|(k, _)| *k != 3) {
        let t: f64 = v.parse().unwrap();
        assert!(t > 0.0 && t.is_finite(), "column {}: {csv}", k + 1);
    }
    let again = common::bin().args(args).output().unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(std::fs::read_to_string(out.join("scaling.csv")).unwrap(), csv);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bench_scaling_refuses_bad_sizes_naming_the_option() {
    let out = tmp("scaling-bad");
    let o = out.to_str().unwrap();
    for (n, why) in [
        ("1000,abc", "'abc'"),
        ("1002", "multiple of 4"),
        ("1000,1000", "twice"),
        ("", "not a number"),
        ("1000,1000000000", "8..=1000000"),
    ] {
        let (code, err) = run_fail(&["bench", "scaling", "--n", n, "--out", o]);
        assert_eq!(code, EXIT_USAGE as i32, "--n {n}: {err}");
        assert!(err.contains("--n") && err.contains(why), "--n {n}: {err}");
    }
    let (_, err) = run_fail(&["bench", "scaling", "--n", "1000", "--out", o, "--steps", "0"]);
    assert!(err.contains("--steps"), "{err}");
    assert!(!out.exists(), "a refused command writes nothing");
    // A folder of the user's holding a scaling.csv of its own: refused before anything is made.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("scaling.csv"), "mine,not,yours\n").unwrap();
    let (code, err) = run_fail(&["bench", "scaling", "--n", "1000", "--out", o, "--quiet"]);
    assert_eq!(code, EXIT_INPUT as i32, "{err}");
    assert!(err.contains("scaling.csv:1") && err.contains("not a scaling table"), "{err}");
    let left: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, ["scaling.csv"], "--out gained files");
    let _ = std::fs::remove_dir_all(&out);
}
