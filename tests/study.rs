//! Studies (docs/studies.md, "Studies"): the study file's schema errors (file, line and key named), the
//! expansion of sweeps into units with stable names, `study run` killed with SIGKILL and run
//! again (finished units kept, the summary byte-identical to an uninterrupted run),
//! `--allow-changed`, and the moduli at `moduli_at` (H⁺ and relaxed slopes) that a unit
//! measures after each ramp and `collect` reads back.

mod common;

use chargran::study::{expand, parse_study};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_chargran"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("chargran-study-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const BASE: &str = r#"version = 1
name = "tiny"

[packing]
n = 200
rc = 6
seeds = [1, 2]

[[protocol]]
kind = "field"
to = 0.2
step = 0.1

[[protocol]]
kind = "shear"
to = 0.002
step = 1e-3
"#;

/// The error of `text` as a study file: it must name `study.toml:LINE:` and the key.
fn refused(text: &str, line: usize, key: &str) -> String {
    let e = parse_study(text, Path::new("study.toml")).and_then(|s| expand(&s).map(|_| s)).err().unwrap_or_else(|| {
        panic!("accepted:\n{text}");
    });
    let m = e.to_string();
    assert!(m.starts_with(&format!("study.toml:{line}: ")), "expected line {line}: {m}");
    assert!(m.contains(&format!("'{key}'")) || m.contains(&format!("`{key}`")), "expected key {key}: {m}");
    m
}

#[test]
fn schema_errors_name_the_file_line_and_key() {
    // 1. an unknown top-level key
    refused(&BASE.replace("name = \"tiny\"", "name = \"tiny\"\ncolour = 1"), 3, "colour");
    // 2. an unknown key in [packing]
    refused(&BASE.replace("rc = 6", "rc = 6\nkappa = 2"), 7, "kappa");
    // 3. an unknown key in a [[protocol]]
    let m = refused(&BASE.replace("step = 0.1", "step = 0.1\nsteps = 4"), 13, "steps");
    assert!(m.contains("unknown field"), "{m}");
    // 4. a wrong type
    let m = refused(&BASE.replace("n = 200", "n = \"200\""), 5, "packing.n");
    assert!(m.contains("string"), "{m}");
    // 5. N not a multiple of 4
    refused(&BASE.replace("n = 200", "n = 202"), 5, "packing.n");
    // 6. φ out of range
    refused(&BASE.replace("rc = 6", "rc = 6\nphi = 1.2"), 7, "packing.phi");
    // 7. an empty sweep
    let m = refused(&BASE.replace("rc = 6", "rc = 6\nkn = []"), 7, "packing.kn");
    assert!(m.contains("empty"), "{m}");
    // 8. more units than max_units
    let m = refused(
        &BASE
            .replace("name = \"tiny\"", "name = \"tiny\"\nmax_units = 3")
            .replace("seeds = [1, 2]", "seeds = { first = 1, count = 4 }"),
        3,
        "max_units",
    );
    assert!(m.contains("4 units"), "{m}");
    // 9. a version this program does not read
    refused(&BASE.replace("version = 1", "version = 2"), 1, "version");
    // 10. a missing kind
    refused(&BASE.replace("kind = \"field\"\n", ""), 9, "protocol[1].kind");
    // 11. an unknown kind
    refused(&BASE.replace("kind = \"field\"", "kind = \"compress\""), 10, "protocol[1].kind");
    // 12. a bad direction
    refused(&BASE.replace("kind = \"field\"", "kind = \"field\"\ndirection = \"z\""), 11, "protocol[1].direction");
    // 13. a negative step (the step is a magnitude; `to` gives the direction)
    let m = refused(&BASE.replace("step = 1e-3", "step = -1e-3"), 17, "protocol[2].step");
    assert!(m.contains("magnitude"), "{m}");
    // 14. cycles of a field ramp, and no cycle at all
    let m = refused(&BASE.replace("step = 0.1", "step = 0.1\nrepeat = 3"), 13, "protocol[1].repeat");
    assert!(m.contains("shear protocols only"), "{m}");
    refused(&BASE.replace("step = 1e-3", "step = 1e-3\nrepeat = 0"), 18, "protocol[2].repeat");
    // 15. a field in a field ramp
    refused(&BASE.replace("step = 0.1", "step = 0.1\nfield = 0.5"), 13, "protocol[1].field");
    // 16. a `to` within half a step of the protocol's start (a ramp of no step)
    let m =
        refused(&format!("{BASE}\n[[protocol]]\nkind = \"shear\"\nto = 0.0024\nstep = 1e-3\n"), 21, "protocol[3].to");
    assert!(m.contains("no step"), "{m}");
    // 17. a seed listed twice
    refused(&BASE.replace("seeds = [1, 2]", "seeds = [1, 2, 1]"), 7, "packing.seeds");
    // 18. seeds = { first, count } with count 0
    refused(&BASE.replace("seeds = [1, 2]", "seeds = { first = 1, count = 0 }"), 7, "packing.seeds");
    // 19. a name that cannot name files
    refused(&BASE.replace("name = \"tiny\"", "name = \"my study\""), 2, "name");
    // 20. analysis.moduli_at not numbers
    refused(&format!("{BASE}\n[analysis]\nmoduli_at = [\"a\"]\n"), 20, "analysis.moduli_at");
    // 21. analysis.events not a boolean
    refused(&format!("{BASE}\n[analysis]\nevents = 1\n"), 20, "analysis.events");
    // 22. no protocol at all
    refused(BASE.split("[[protocol]]").next().unwrap(), 1, "protocol");
    // 23. a packing prepare refuses (the box does not hold the cutoff)
    let m = refused(&BASE.replace("n = 200", "n = 8"), 4, "packing");
    assert!(m.contains("cutoff"), "{m}");
    // 24. a TOML syntax error
    let e = parse_study(&BASE.replace("to = 0.2", "to = = 0.2"), Path::new("study.toml")).unwrap_err().to_string();
    assert!(e.starts_with("study.toml:11: "), "{e}");
}

#[test]
fn each_n_may_have_its_own_count_of_seeds() {
    let counted = |count: &str| {
        BASE.replace("n = 200", "n = [200, 400]")
            .replace("seeds = [1, 2]", &format!("seeds = {{ first = 5, count = {count} }}"))
    };
    let study = parse_study(&counted("{ 200 = 3, 400 = 1 }"), Path::new("s.toml")).unwrap();
    assert_eq!(study.packing.seeds, [5, 6, 7]);
    assert_eq!(study.packing.seed_counts, [3, 1]);
    let units = expand(&study).unwrap();
    let made: Vec<(usize, u64)> = units.iter().map(|u| (u.packing.n, u.packing.seed)).collect();
    assert_eq!(made, [(200, 5), (200, 6), (200, 7), (400, 5)]);
    assert!(units.iter().enumerate().all(|(i, u)| u.index == i));
    // The same units as a study of every seed at each N, where the two share them.
    let all = expand(&parse_study(&counted("3"), Path::new("s.toml")).unwrap()).unwrap();
    assert_eq!(all.len(), 6);
    for u in &units {
        assert!(all.iter().any(|a| a.name == u.name && a.packing == u.packing), "{}", u.name);
    }
    // The keys in any order; a resolved study keeps the counts.
    let swapped = parse_study(&counted("{ 400 = 1, 200 = 3 }"), Path::new("s.toml")).unwrap();
    assert_eq!(swapped.packing.seed_counts, [3, 1]);
    // Every N needs its count, every key must be an N, counts are positive integers.
    let m = refused(&counted("{ 200 = 3 }"), 7, "packing.seeds");
    assert!(m.contains("N = 400"), "{m}");
    let m = refused(&counted("{ 200 = 3, 400 = 1, 800 = 2 }"), 7, "packing.seeds");
    assert!(m.contains("'800'"), "{m}");
    refused(&counted("{ 200 = 3, 400 = 0 }"), 7, "packing.seeds");
    refused(&counted("{ 200 = 3, 400 = -1 }"), 7, "packing.seeds");
    refused(&counted("{ 200 = 3, 400 = 1.5 }"), 7, "packing.seeds");
    let m = refused(&counted("{ 200 = 3, 400 = 1, 0400 = 2 }"), 7, "packing.seeds");
    assert!(m.contains("twice"), "{m}");
    // The unit count is the sum of the counts.
    let m = refused(
        &counted("{ 200 = 3, 400 = 2 }").replace("name = \"tiny\"", "name = \"tiny\"\nmax_units = 4"),
        3,
        "max_units",
    );
    assert!(m.contains("5 units"), "{m}");
}

#[test]
fn sweeps_expand_into_the_cartesian_product_with_stable_names() {
    let text = BASE
        .replace("seeds = [1, 2]", "seeds = { first = 3, count = 2 }\nkn = [1e4, 2e4, 4e4]")
        .replace("step = 1e-3", "step = 1e-3\nfield = [0.0, 0.5]");
    let study = parse_study(&text, Path::new("s.toml")).unwrap();
    let units = expand(&study).unwrap();
    assert_eq!(units.len(), 2 * 3 * 2);
    // The seeds innermost, then the protocol's field, then K_n.
    let seeds: Vec<u64> = units.iter().map(|u| u.packing.seed).collect();
    assert_eq!(&seeds[..4], &[3, 4, 3, 4]);
    let fields: Vec<Option<f64>> = units.iter().map(|u| u.protocol[1].field).collect();
    assert_eq!(&fields[..4], &[Some(0.0), Some(0.0), Some(0.5), Some(0.5)]);
    assert_eq!(units[4].packing.kn, 2e4);
    // Every combination once; indices in order; names unique and readable.
    let mut names: Vec<&str> = units.iter().map(|u| u.name.as_str()).collect();
    assert!(units.iter().enumerate().all(|(i, u)| u.index == i));
    assert!(units[0].name.starts_with("kn10000_p2field0_seed3-"), "{}", units[0].name);
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), units.len());
    // The chain's starts follow the protocols: the shear starts at γ = 0, after a field ramp.
    assert_eq!(units[0].protocol[0].steps, 2);
    assert_eq!(units[0].protocol[1].start, 0.0);
    // Stable: the same parameters give the same names, whatever the file's layout, and the
    // hash is the FNV-1a 64 of their canonical text (the same on every machine).
    let again = expand(&parse_study(&format!("# a comment\n{text}"), Path::new("t.toml")).unwrap()).unwrap();
    assert_eq!(units, again);
    assert_eq!(units[0].hash.len(), 16);
    assert!(units[0].name.ends_with(&units[0].hash[..12]));
    // A changed parameter changes the hash of the units it touches only.
    let other = expand(&parse_study(&text.replace("to = 0.002", "to = 0.003"), Path::new("u.toml")).unwrap()).unwrap();
    assert!(units.iter().zip(&other).all(|(a, b)| a.hash != b.hash));
    let one = expand(&parse_study(&text.replace("count = 2", "count = 3"), Path::new("v.toml")).unwrap()).unwrap();
    assert!(units.iter().all(|u| one.iter().any(|v| v.name == u.name)));
    // Defaults are filled in.
    assert_eq!(units[0].packing.phi, 0.9);
    assert_eq!(units[0].packing.alpha, 0.1);
    assert_eq!(units[0].protocol[0].tol, 1e-10);
    assert_eq!(units[0].protocol[0].direction, chargran::control::Direction::X);
    // L_in left out follows N as `prepare`'s default does (50 √(N/1000)), so an N sweep
    // prepares every N from the same initial packing fraction; a given L_in holds at every N.
    assert_eq!(units[0].packing.l_in, chargran::protocols::prepare::default_l_in(200));
    let sweep = BASE.replace("n = 200", "n = [1000, 4000]");
    let by_n = expand(&parse_study(&sweep, Path::new("w.toml")).unwrap()).unwrap();
    assert_eq!(
        by_n.iter().map(|u| (u.packing.n, u.packing.l_in)).collect::<Vec<_>>()[..4],
        [(1000, 50.0), (1000, 50.0), (4000, 100.0), (4000, 100.0)]
    );
    let given =
        expand(&parse_study(&sweep.replace("rc = 6", "rc = 6\nl_in = 120"), Path::new("x.toml")).unwrap()).unwrap();
    assert!(given.iter().all(|u| u.packing.l_in == 120.0));
}

/// Every file under `dir` (relative path → bytes), the locks (which hold a PID) left out.
fn tree(dir: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut std::collections::BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.file_name().unwrap() != "run.lock" {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = Default::default();
    walk(dir, dir, &mut out);
    out
}

fn study_run(file: &Path, out: &Path, jobs: &str) -> std::process::Output {
    Command::new(bin())
        .args(["--threads", "1", "study", "run"])
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(["--jobs", jobs, "--quiet"])
        .output()
        .unwrap()
}

fn collect(out: &Path) {
    let o = Command::new(bin()).args(["study", "collect"]).arg(out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_killed_study_run_resumes_keeps_finished_units_and_collects_the_same_bytes() {
    let d = scratch("kill");
    let file = d.join("study.toml");
    // Three units; the field ramp of more steps leaves time to kill a unit mid-ramp.
    let text = BASE.replace("seeds = [1, 2]", "seeds = [1, 2, 3]").replace("to = 0.2", "to = 0.6");
    std::fs::write(&file, &text).unwrap();

    let whole = d.join("whole");
    let o = study_run(&file, &whole, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    collect(&whole);

    // Killed once the first unit is done and the second has a checkpoint.
    let killed = d.join("killed");
    let mut child = Command::new(bin())
        .args(["--threads", "1", "study", "run"])
        .arg(&file)
        .arg("--out")
        .arg(&killed)
        .args(["--jobs", "1", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    let units = || -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(killed.join("units"))
            .map(|r| r.flatten().map(|e| e.path()).collect())
            .unwrap_or_default();
        v.sort();
        v
    };
    let first_done = loop {
        let us = units();
        let done: Vec<&PathBuf> = us.iter().filter(|u| u.join("outcome.json").exists()).collect();
        let mid = us.iter().any(|u| !u.join("outcome.json").exists() && u.join("1-field/checkpoint.json").exists());
        if done.len() == 1 && mid {
            break done[0].clone();
        }
        assert!(child.try_wait().unwrap().is_none(), "the study finished before it could be killed");
        assert!(t.elapsed() < Duration::from_secs(600), "no unit finished");
        std::thread::sleep(Duration::from_millis(20));
    };
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let kept = std::fs::metadata(first_done.join("2-shear/final.xyz")).unwrap().modified().unwrap();
    let o = study_run(&file, &killed, "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = String::from_utf8_lossy(&o.stderr);
    assert_eq!(std::fs::metadata(first_done.join("2-shear/final.xyz")).unwrap().modified().unwrap(), kept, "{log}");
    collect(&killed);
    // The summary, and every file of every unit (ramps, checkpoints, events), byte for byte.
    let (a, b) = (tree(&whole.join("summary")), tree(&killed.join("summary")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert!(a == b, "summary differs");
    let (a, b) = (tree(&whole.join("units")), tree(&killed.join("units")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(b[k] == *v, "{} differs", k.display());
    }
    let status = Command::new(bin()).args(["study", "status"]).arg(&killed).output().unwrap();
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(status.contains("3 units: 3 done"), "{status}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn an_edited_study_file_is_refused_unless_allow_changed_which_adds_units_and_keeps_finished_ones() {
    let d = scratch("changed");
    let file = d.join("study.toml");
    let one = BASE.replace("seeds = [1, 2]", "seeds = [1]").replace("to = 0.002", "to = 0.001");
    std::fs::write(&file, &one).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let first = std::fs::read_dir(out.join("units")).unwrap().next().unwrap().unwrap().path();
    let kept = std::fs::metadata(first.join("2-shear/final.xyz")).unwrap().modified().unwrap();

    std::fs::write(&file, one.replace("seeds = [1]", "seeds = [1, 2]")).unwrap();
    let o = study_run(&file, &out, "1");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--allow-changed") && err.contains("study.toml"), "{err}");

    let o = Command::new(bin())
        .args(["--threads", "1", "study", "run"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .args(["--allow-changed", "--quiet"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::metadata(first.join("2-shear/final.xyz")).unwrap().modified().unwrap(), kept);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("2 units: 1 finished, 0 stopped, 0 failed, 1 done before"), "{stdout}");
    // The earlier file is kept; the resolved study lists both units.
    assert_eq!(std::fs::read_to_string(out.join("study.1.toml")).unwrap(), one);
    let resolved = std::fs::read_to_string(out.join("study.resolved.toml")).unwrap();
    assert_eq!(resolved.matches("[[unit]]").count(), 2);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_packing_that_flows_under_the_field_ends_its_chain_and_records_the_breakdown_field() {
    let d = scratch("breakdown");
    let file = d.join("study.toml");
    // Seed 1 at N = 200, R_c = 6 has no stable state at E^x = 39 (the ± charges drift apart).
    let text = "version = 1\nname = \"breakdown\"\n[packing]\nn = 200\nrc = 6\nl_in = 50\nseeds = [1]\n\
                [[protocol]]\nkind = \"field\"\nto = 40\nstep = 1.0\n\
                [[protocol]]\nkind = \"shear\"\nto = 0.001\nstep = 1e-3\n[analysis]\nevents = false\n\
                moduli_at = [10.0, 39.0]\n";
    std::fs::write(&file, text).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("1 units: 0 finished, 1 stopped, 0 failed"), "{stdout}");
    let unit = std::fs::read_dir(out.join("units")).unwrap().next().unwrap().unwrap().path();
    assert!(unit.join("1-field/stopped.json").exists());
    assert!(!unit.join("2-shear").exists(), "the chain goes on after the breakdown");
    let outcome = std::fs::read_to_string(unit.join("outcome.json")).unwrap();
    assert!(outcome.contains("\"value\": 39.0") && outcome.contains("\"last_stable\": 38.0"), "{outcome}");
    let status = Command::new(bin()).args(["study", "status"]).arg(&out).output().unwrap();
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(status.contains("stopped") && status.contains("field_x = 39"), "{status}");
    collect(&out);
    let units = std::fs::read_to_string(out.join("summary/units.csv")).unwrap();
    let (head, row) = units.split_once('\n').unwrap();
    let col = head.split(',').position(|c| c == "stopped_value").unwrap();
    assert_eq!(row.trim().split(',').nth(col), Some("39.0"), "{units}");
    // The moduli of the stopped ramp at the value it reached (E^x = 10), none at 39.
    let moduli: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(unit.join("1-field.moduli.json")).unwrap()).unwrap();
    let points = moduli["points"].as_array().unwrap();
    assert_eq!(points.len(), 1, "{moduli}");
    assert_eq!((points[0]["at"].as_f64(), points[0]["step"].as_u64()), (Some(10.0), Some(10)));
    let cell = |name: &str| {
        let col = head.split(',').position(|c| c == name).unwrap_or_else(|| panic!("no column {name}"));
        row.trim().split(',').nth(col).unwrap().to_string()
    };
    let relaxed_mu = points[0]["relaxed"]["shear_modulus"].as_f64().unwrap();
    assert_eq!(cell("protocol[1].at_10.relaxed.mu"), format!("{relaxed_mu:?}"));
    assert_eq!(cell("protocol[1].at_39.relaxed.mu"), "");
    assert_eq!(cell("protocol[1].at_39.mu"), "");
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(md.contains("| 1 | 1 | 39.00 (n = 1) |"), "{md}");
    // Run again: nothing to do.
    let o = study_run(&file, &out, "1");
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 done before"));
    let _ = std::fs::remove_dir_all(&d);
}

/// One unit: a field ramp and a shear, with a `moduli_at` value on each (E^x = 0.1 is step 1 of
/// the field ramp, γ = 0.002 step 2 of the shear; neither lands on the other ramp).
const MODULI: &str = r#"version = 1
name = "moduli"

[packing]
n = 200
rc = 6
seeds = [1]

[[protocol]]
kind = "field"
to = 0.2
step = 0.1

[[protocol]]
kind = "shear"
to = 0.002
step = 1e-3

[analysis]
events = false
moduli_at = [0.1, 0.002]
"#;

/// The only unit's directory of a one-unit study.
fn only_unit(out: &Path) -> PathBuf {
    let units: Vec<PathBuf> = std::fs::read_dir(out.join("units")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(units.len(), 1, "{units:?}");
    units[0].clone()
}

/// units.csv as (header, first row).
fn units_csv(out: &Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(out.join("summary/units.csv")).unwrap();
    let mut lines = text.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect::<Vec<_>>();
    let row = lines.next().unwrap().split(',').map(String::from).collect::<Vec<_>>();
    assert_eq!(head.len(), row.len());
    head.into_iter().zip(row).collect()
}

fn column<'a>(csv: &'a [(String, String)], name: &str) -> &'a str {
    &csv.iter().find(|c| c.0 == name).unwrap_or_else(|| panic!("no column {name}")).1
}

fn num(v: &serde_json::Value, path: &str) -> f64 {
    v.pointer(path).and_then(serde_json::Value::as_f64).unwrap_or_else(|| panic!("no number at {path} in {v}"))
}

/// The columns of one moduli point and where the file holds each.
const COLUMNS: [(&str, &str); 13] = [
    ("mu", "/hplus/shear_modulus"),
    ("chi_xx", "/hplus/chi/xx"),
    ("chi_yy", "/hplus/chi/yy"),
    ("sigma", "/hplus/piezo/total"),
    ("e", "/hplus/electrostriction"),
    ("lambda_min", "/hplus/lambda_min"),
    ("relaxed.mu", "/relaxed/shear_modulus"),
    ("relaxed.chi_xx", "/relaxed/chi/xx"),
    ("relaxed.chi_yy", "/relaxed/chi/yy"),
    ("relaxed.sigma", "/relaxed/piezo/total"),
    ("relaxed.e", "/relaxed/electrostriction"),
    ("relaxed.worst_rel_diff", "/worst_rel_diff"),
    ("relaxed.maxwell_residual", "/relaxed/maxwell/residual"),
];

#[test]
fn units_measure_hplus_and_relaxed_moduli_at_moduli_at_and_collect_reads_their_files() {
    use chargran::numerical::numeric_moduli;
    use chargran::observables::{polarization, ForceField};
    use chargran::response::LinearResponse;
    use chargran::spectrum::Solver;
    let d = scratch("moduli");
    let file = d.join("study.toml");
    std::fs::write(&file, MODULI).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let unit = only_unit(&out);
    collect(&out);
    let csv = units_csv(&out);
    for (protocol, run, at, step, control) in
        [(1, "1-field", "0.1", 1usize, "field_x"), (2, "2-shear", "0.002", 2, "strain_xy")]
    {
        let path = unit.join(format!("{run}.moduli.json"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let m: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(m["format"], 1);
        assert_eq!(m["protocol"], protocol);
        assert_eq!(m["run"], run);
        assert_eq!(m["control"], control);
        let points = m["points"].as_array().unwrap();
        assert_eq!(points.len(), 1, "{text}");
        let p = &points[0];
        let at_value: f64 = at.parse().unwrap();
        assert_eq!(num(p, "/at"), at_value);
        assert_eq!(p["step"], step);
        assert!((num(p, "/value") - at_value).abs() < 1e-15, "{text}");
        let snapshot = format!("{run}/snapshots/step_{step:06}.xyz");
        assert_eq!(p["snapshot"], snapshot.as_str());
        assert!(p.get("failed").is_none(), "{text}");

        // The same measurement, made here on the snapshot (one thread, as the unit ran).
        let state = chargran::io::read_extxyz(&unit.join(&snapshot)).unwrap();
        let steps = chargran::rundir::read_steps(&unit.join(run).join("steps.csv")).unwrap();
        let lambda = steps.rows().iter().find(|r| r.step == step).unwrap().lambda_min;
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let (h, n) = pool.install(|| {
            let mut ff = ForceField::new(&state).unwrap();
            let solver = Solver::default();
            let lr = LinearResponse::new(&state, &mut ff, &solver).unwrap();
            let h = lr.moduli(&state, lambda);
            let n = numeric_moduli(&state, &mut ff, &solver, &lr).unwrap();
            (h, n)
        });
        let direct = [
            ("/hplus/shear_modulus", h.shear_modulus),
            ("/hplus/chi/xx", h.chi.xx),
            ("/hplus/chi/yy", h.chi.yy),
            ("/hplus/piezo/total", h.piezo.total),
            ("/hplus/electrostriction", h.electrostriction),
            ("/hplus/lambda_min", lambda),
            ("/relaxed/shear_modulus", n.shear_modulus.value),
            ("/relaxed/chi/xx", n.chi_xx.value),
            ("/relaxed/chi/yx", n.chi_yx.value),
            ("/relaxed/chi/yy", n.chi_yy.value),
            ("/relaxed/piezo/total", n.piezo.value),
            ("/relaxed/electrostriction", n.electrostriction.value),
            ("/relaxed/dPy_dgamma", n.dpy_dgamma.value),
        ];
        for (key, v) in direct {
            assert_eq!(num(p, key).to_bits(), v.to_bits(), "{run} {key}: file {} vs direct {v}", num(p, key));
        }

        // The relaxed slopes agree with H⁺ to what numerical.rs achieves on a stable state.
        let chi_scale = h.chi.xx.abs().max(h.chi.xy.abs()).max(h.chi.yy.abs());
        let piezo_scale = h.piezo.affine.abs().max(h.piezo.nonaffine.abs()).max(h.piezo.total.abs());
        for (name, numeric, theory, scale) in [
            ("mu", n.shear_modulus.value, h.shear_modulus, h.shear_modulus.abs()),
            ("chi_xx", n.chi_xx.value, h.chi.xx, chi_scale),
            ("chi_yx", n.chi_yx.value, h.chi.xy, chi_scale),
            ("chi_yy", n.chi_yy.value, h.chi.yy, chi_scale),
            ("sigma", n.piezo.value, h.piezo.total, piezo_scale),
            ("e", n.electrostriction.value, h.electrostriction, h.electrostriction.abs()),
        ] {
            let rel = (numeric - theory).abs() / scale;
            assert!(rel <= 1e-6, "{run} {name}: relaxed {numeric} vs H⁺ {theory}: rel {rel}");
        }
        let worst = num(p, "/worst_rel_diff");
        assert!(worst <= 1e-6 && worst > 0.0, "{run}: worst relative difference {worst}");
        let mut leaves = Vec::new();
        fn walk(v: &serde_json::Value, out: &mut Vec<f64>) {
            match v {
                serde_json::Value::Object(m) => m.values().for_each(|x| walk(x, out)),
                v => out.push(v.as_f64().unwrap()),
            }
        }
        walk(&p["relaxed"]["rel_diff"], &mut leaves);
        assert_eq!(leaves.len(), 9);
        assert_eq!(worst, leaves.iter().copied().fold(0.0, f64::max));
        let py = polarization(&state)[1];
        let maxwell = chargran::numerical::Maxwell::new(
            n.electrostriction.value,
            py,
            state.field[0],
            n.chi_yx.value,
            n.piezo.value,
        );
        assert_eq!(num(p, "/relaxed/maxwell/residual"), maxwell.residual);
        assert!(maxwell.residual <= 1e-6, "{run}: Maxwell residual {}", maxwell.residual);

        // units.csv holds the file's values.
        for (c, key) in COLUMNS {
            let name = format!("protocol[{protocol}].at_{at}.{c}");
            assert_eq!(column(&csv, &name), format!("{:?}", num(p, key)), "{name}");
        }
    }

    // collect reads the files and measures nothing: a value changed in a file is what it reports.
    let path = unit.join("2-shear.moduli.json");
    let original = std::fs::read_to_string(&path).unwrap();
    let mut m: serde_json::Value = serde_json::from_str(&original).unwrap();
    m["points"][0]["relaxed"]["shear_modulus"] = serde_json::json!(123.25);
    m["points"][0]["hplus"]["chi"]["xx"] = serde_json::json!(7.5);
    m["points"][0]["relaxed"] = {
        let mut r = m["points"][0]["relaxed"].clone();
        r["maxwell"]["residual"] = serde_json::Value::Null;
        r
    };
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    collect(&out);
    let csv = units_csv(&out);
    assert_eq!(column(&csv, "protocol[2].at_0.002.relaxed.mu"), "123.25");
    assert_eq!(column(&csv, "protocol[2].at_0.002.chi_xx"), "7.5");
    assert_eq!(column(&csv, "protocol[2].at_0.002.relaxed.maxwell_residual"), "");
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(md.contains("`protocol[2].at_0.002.relaxed.mu`") && md.contains("| 123.2 (n = 1) |"), "{md}");
    // A file without a key collect needs is refused, naming the file and the key.
    m["points"][0]["relaxed"].as_object_mut().unwrap().remove("electrostriction");
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let o = Command::new(bin()).args(["study", "collect"]).arg(&out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && err.contains("2-shear.moduli.json")
            && err.contains("points[0].relaxed.electrostriction"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_unit_killed_after_a_ramp_before_its_moduli_file_resumes_writes_it_and_collects_the_same_bytes() {
    let d = scratch("moduli-kill");
    let file = d.join("study.toml");
    std::fs::write(&file, MODULI).unwrap();
    let whole = d.join("whole");
    let o = study_run(&file, &whole, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    collect(&whole);
    for protocol in [1, 2] {
        let killed = d.join(format!("killed{protocol}"));
        let args =
            ["--threads", "1", "study", "run", file.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--quiet"];
        // Paused once protocol k's ramp has finished, before its moduli are measured.
        common::kill_at(&args, &format!("study_moduli:{protocol}"));
        let unit = only_unit(&killed);
        let run = ["1-field", "2-shear"][protocol - 1];
        assert!(unit.join(run).join("final.xyz").exists());
        assert!(!unit.join(format!("{run}.moduli.json")).exists());
        assert!(!unit.join("outcome.json").exists(), "a unit without its moduli is not done");
        // The next protocol starts only once the moduli are written.
        assert_eq!(unit.join("2-shear").exists(), protocol == 2);
        assert_eq!(unit.join("1-field.moduli.json").exists(), protocol == 2);
        let status = Command::new(bin()).args(["study", "status"]).arg(&killed).output().unwrap();
        let status = String::from_utf8_lossy(&status.stdout);
        assert!(status.contains("started"), "{status}");
        // What a kill in the middle of writing the file leaves: a partial temporary beside it.
        std::fs::write(unit.join(format!(".{run}.moduli.json.tmp4242")), "{\"format\": 1, \"poi").unwrap();

        let o = study_run(&file, &killed, "1");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(unit.join(format!("{run}.moduli.json")).exists());
        collect(&killed);
        for sub in ["units", "summary", "packings"] {
            let (a, b) = (tree(&whole.join(sub)), tree(&killed.join(sub)));
            assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "{sub}");
            for (k, v) in &a {
                assert!(b[k] == *v, "{} differs after a kill at protocol {protocol}'s moduli", k.display());
            }
        }
        // Done: a further run measures nothing again.
        let kept = std::fs::metadata(unit.join(format!("{run}.moduli.json"))).unwrap().modified().unwrap();
        let o = study_run(&file, &killed, "1");
        assert!(String::from_utf8_lossy(&o.stdout).contains("1 done before"));
        assert_eq!(std::fs::metadata(unit.join(format!("{run}.moduli.json"))).unwrap().modified().unwrap(), kept);
    }
    let _ = std::fs::remove_dir_all(&d);
}

const CHAINS: &str = r#"version = 1
name = "chains"

[packing]
n = 200
rc = 6
seeds = [1, 2]

[analysis]
analyse_first = 1

[[chain]]
name = "sheared"
[[chain.protocol]]
kind = "shear"
to = 0.002
step = 1e-3

[[chain]]
name = "under_field"
[[chain.protocol]]
kind = "field"
name = "field02"
to = 0.2
step = 0.1
moduli_at = [0.1]
[[chain.protocol]]
kind = "shear"
to = [0.002, 0.003]
step = 1e-3
"#;

#[test]
fn chains_of_a_study_are_errors_by_their_own_keys() {
    // Top-level protocols and chains together.
    refused(
        &format!("{BASE}\n[[chain]]\nname = \"x\"\n[[chain.protocol]]\nkind = \"shear\"\nto = 0.1\nstep = 0.1\n"),
        19,
        "chain",
    );
    // A chain without a name, twice the same name, a chain without protocols.
    refused(&CHAINS.replacen("name = \"sheared\"\n", "", 1), 12, "chain[1].name");
    refused(&CHAINS.replace("name = \"under_field\"", "name = \"sheared\""), 20, "chain[2].name");
    refused(
        &CHAINS.replace("[[chain.protocol]]\nkind = \"shear\"\nto = 0.002\nstep = 1e-3\n", ""),
        12,
        "chain[1].protocol",
    );
    // A protocol's key in a chain, its name and moduli_at.
    refused(&CHAINS.replace("step = 0.1", "step = -0.1"), 25, "chain[2].protocol[1].step");
    refused(&CHAINS.replace("name = \"field02\"", "name = \"field/02\""), 23, "chain[2].protocol[1].name");
    refused(&CHAINS.replace("moduli_at = [0.1]", "moduli_at = [\"x\"]"), 26, "chain[2].protocol[1].moduli_at");
    refused(&CHAINS.replace("to = [0.002, 0.003]", "to = [0.002, 0.0]"), 29, "chain[2].protocol[2].to");
    // analysis.analyse_first.
    refused(&CHAINS.replace("analyse_first = 1", "analyse_first = -1"), 10, "analysis.analyse_first");
}

#[test]
fn chains_expand_each_with_its_own_protocols_and_run_and_collect_as_one_study() {
    let study = parse_study(CHAINS, Path::new("chains.toml")).unwrap();
    let units = expand(&study).unwrap();
    // 2 seeds for the first chain; 2 seeds × 2 values of `to` for the second.
    assert_eq!(units.len(), 2 + 4);
    let chains: Vec<Option<&str>> = units.iter().map(|u| u.chain.as_deref()).collect();
    assert_eq!(chains, [Some("sheared"); 2].into_iter().chain([Some("under_field"); 4]).collect::<Vec<_>>());
    assert!(units.iter().enumerate().all(|(i, u)| u.index == i));
    assert!(units[0].name.starts_with("sheared_seed1-"), "{}", units[0].name);
    assert!(units[2].name.starts_with("under_field_p2to0.002_seed1-"), "{}", units[2].name);
    assert_eq!((units[0].protocol.len(), units[2].protocol.len()), (1, 2));
    // The chain's name is a parameter: the same protocols in a chain of another name hash
    // otherwise, and a study of top-level protocols hashes without it.
    let renamed =
        expand(&parse_study(&CHAINS.replace("\"sheared\"", "\"other\""), Path::new("c.toml")).unwrap()).unwrap();
    assert_ne!(units[0].hash, renamed[0].hash);
    assert_eq!(units[2].hash, renamed[2].hash);
    let plain = BASE.replace("[[protocol]]\nkind = \"field\"\nto = 0.2\nstep = 0.1\n\n", "");
    let plain = expand(&parse_study(&plain, Path::new("p.toml")).unwrap()).unwrap();
    assert_eq!((plain[0].chain.as_ref(), plain[0].protocol.clone()), (None, units[0].protocol.clone()));
    assert_ne!(plain[0].hash, units[0].hash);

    // Run and collect: each chain's run directories, named by kind or by `name`.
    let d = scratch("chains");
    let file = d.join("chains.toml");
    std::fs::write(&file, CHAINS).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for u in &units {
        let udir = out.join("units").join(&u.name);
        let dirs: Vec<&str> = if u.protocol.len() == 1 { vec!["1-shear"] } else { vec!["1-field02", "2-shear"] };
        for run in dirs {
            assert!(udir.join(run).join("final.xyz").is_file(), "{}/{run}", u.name);
        }
    }
    // The moduli of the field protocol are measured at E = 0.1 (its own moduli_at).
    collect(&out);
    let csv = std::fs::read_to_string(out.join("summary/units.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(&header[..4], ["index", "name", "hash", "chain"]);
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("{name}: {header:?}"));
    let (events2, mu) = (col("protocol[2].events"), col("protocol[1].at_0.1.mu"));
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 6);
    for (u, row) in units.iter().zip(&rows) {
        assert_eq!(row.len(), header.len());
        assert_eq!(row[3], u.chain.as_deref().unwrap());
        assert_eq!(row[col("outcome")], "done", "{row:?}");
        // The one-protocol chain has no second protocol and no moduli there.
        let single = u.protocol.len() == 1;
        assert_eq!(row[events2].is_empty(), single, "{row:?}");
        assert_eq!(row[mu].is_empty(), single, "{row:?}");
        if !single {
            assert!(row[mu].parse::<f64>().unwrap() > 0.0, "{row:?}");
        }
    }
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(
        md.contains("`sheared`: shear to 0.002") && md.contains("`under_field`: field to 0.2, then shear to"),
        "{md}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn shear_reversal_and_cycles_expand_into_legs_that_run_down_and_back() {
    // A field ramp, shear to γ = 0.002 and back twice, then a reversal of a further shear.
    let text = format!(
        "{}\nrepeat = 2\n\n[[protocol]]\nkind = \"shear\"\nto = 0.003\nstep = 1e-3\n\n[[protocol]]\nkind = \
         \"shear\"\nto = 0.001\nstep = 1e-3\n",
        BASE.replace("seeds = [1, 2]", "seeds = [1]").trim_end()
    );
    let study = parse_study(&text, Path::new("cycles.toml")).unwrap();
    let units = expand(&study).unwrap();
    assert_eq!(units.len(), 1);
    let legs: Vec<(f64, f64, usize, Option<u32>)> =
        units[0].protocol.iter().map(|p| (p.start, p.to, p.steps, p.cycle)).collect();
    assert_eq!(
        legs,
        [
            (0.0, 0.2, 2, None),
            (0.0, 0.002, 2, Some(1)),
            (0.002, 0.0, 2, Some(1)),
            (0.0, 0.002, 2, Some(2)),
            (0.002, 0.0, 2, Some(2)),
            (0.0, 0.003, 3, None),
            (0.003, 0.001, 2, None),
        ]
    );
    let dirs: Vec<String> =
        units[0].protocol.iter().enumerate().map(|(k, p)| chargran::study::run::protocol_dir_name(k, p)).collect();
    assert_eq!(
        dirs,
        [
            "1-field",
            "2-shear-cycle1-up",
            "3-shear-cycle1-back",
            "4-shear-cycle2-up",
            "5-shear-cycle2-back",
            "6-shear",
            "7-shear"
        ]
    );
    // Each leg runs from the one before; the legs back step the strain down.
    let d = scratch("cycles");
    let file = d.join("cycles.toml");
    std::fs::write(&file, &text).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let udir = out.join("units").join(&units[0].name);
    let mut strain_before: Option<f64> = None;
    for (dir, p) in dirs.iter().zip(&units[0].protocol).skip(1) {
        let steps = chargran::rundir::read_steps(&udir.join(dir).join("steps.csv")).unwrap();
        let gammas: Vec<f64> = steps.rows().iter().map(|r| r.strain_xy).collect();
        assert_eq!(gammas.len(), p.steps + 1, "{dir}");
        if let Some(g) = strain_before {
            assert_eq!(gammas[0], g, "{dir} starts where the leg before ended");
        }
        let sign = if p.to < p.start { -1.0 } else { 1.0 };
        for (k, g) in gammas.iter().enumerate() {
            assert!((g - (p.start + sign * k as f64 * 1e-3)).abs() < 1e-15, "{dir}: step {k} at γ = {g}");
        }
        strain_before = gammas.last().copied();
        assert!(udir.join(dir).join("final.xyz").is_file(), "{dir}");
    }
    assert!((strain_before.unwrap() - 0.001).abs() < 1e-15);
    collect(&out);
    let _ = std::fs::remove_dir_all(&d);
}

/// The rows of a CSV file as maps from its header's names.
fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            assert_eq!(cells.len(), head.len(), "{l}");
            head.iter().zip(cells).map(|(h, c)| (h.to_string(), c.to_string())).collect()
        })
        .collect()
}

#[test]
fn collect_counts_every_detected_event_whether_or_not_it_was_analysed() {
    // The same field ramp (N = 200, E^x to 22 in steps of 1) with events flagged only, and with
    // only the first analysed: units.csv counts the steps that steps.csv flags in both, and the
    // analysed ones apart; events.csv has a row per flagged step.
    let d = scratch("detected");
    let text = |analysis: &str| {
        format!(
            "version = 1\nname = \"detected\"\n[packing]\nn = 200\nrc = 6\nseeds = [1]\n\
             [[protocol]]\nkind = \"field\"\nto = 22\nstep = 1.0\n[analysis]\n{analysis}\n"
        )
    };
    let mut trees = Vec::new();
    for (name, analysis) in [("flagged", "events = false"), ("first", "analyse_first = 1")] {
        let file = d.join(format!("{name}.toml"));
        std::fs::write(&file, text(analysis)).unwrap();
        let out = d.join(name);
        let o = study_run(&file, &out, "1");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        collect(&out);
        let unit = only_unit(&out);
        let steps = std::fs::read_to_string(unit.join("1-field/steps.csv")).unwrap();
        let head: Vec<&str> = steps.lines().next().unwrap().split(',').collect();
        let (event, field, stress) =
            ["event", "field_x", "stress_xy"].map(|c| head.iter().position(|h| *h == c).unwrap()).into();
        let rows: Vec<Vec<&str>> = steps.lines().skip(1).map(|l| l.split(',').collect()).collect();
        let flagged: Vec<usize> = (0..rows.len()).filter(|&i| rows[i][event] == "1").collect();
        assert!(flagged.len() >= 2, "the ramp should have several events: {flagged:?}");
        let analysed = if name == "flagged" { 0 } else { 1 };
        let events_json = std::fs::read_to_string(unit.join("1-field/events.json")).unwrap();
        let listed =
            serde_json::from_str::<serde_json::Value>(&events_json).unwrap()["events"].as_array().unwrap().len();
        assert_eq!(listed, analysed);

        let units = csv_rows(&out.join("summary/units.csv"));
        assert_eq!(units[0]["events"], flagged.len().to_string());
        assert_eq!(units[0]["protocol[1].events"], flagged.len().to_string());
        assert_eq!(units[0]["analysed_events"], analysed.to_string());
        assert_eq!(units[0]["protocol[1].analysed_events"], analysed.to_string());
        let events = csv_rows(&out.join("summary/events.csv"));
        assert_eq!(events.len(), flagged.len());
        for (k, (e, &i)) in events.iter().zip(&flagged).enumerate() {
            assert_eq!(e["step"], rows[i][0]);
            assert_eq!(e["value"].parse::<f64>().unwrap(), rows[i][field].parse::<f64>().unwrap());
            let drop: f64 = rows[i - 1][stress].parse::<f64>().unwrap() - rows[i][stress].parse::<f64>().unwrap();
            assert_eq!(e["step_stress_drop"].parse::<f64>().unwrap(), drop);
            let is_analysed = k < analysed;
            assert_eq!(e["analysed"], is_analysed.to_string());
            assert_eq!(e["event"], if is_analysed { "0".to_string() } else { String::new() });
            if is_analysed {
                // The onset lies within the step that ended at the event.
                let onset: f64 = e["onset"].parse().unwrap();
                let before: f64 = rows[i - 1][field].parse().unwrap();
                assert!(before < onset && onset <= e["value"].parse::<f64>().unwrap(), "{e:?}");
            } else {
                assert!(e["onset"].is_empty() && e["exponent"].is_empty() && e["verdict"].is_empty(), "{e:?}");
            }
        }
        let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
        let title = format!("## Events ({} detected, {analysed} of them analysed)", flagged.len());
        assert!(md.contains(&title), "{md}");
        trees.push(std::fs::read(unit.join("1-field/steps.csv")).unwrap());
    }
    // Analysing the first event leaves the ramp as it was.
    assert!(trees[0] == trees[1], "steps.csv differs between the two analyses");
    let _ = std::fs::remove_dir_all(&d);
}

/// A one-unit study of the smallest packing: N = 100, R_c = 5, a shear of two steps.
const ONE_UNIT: &str = r#"version = 1
name = "one"

[packing]
n = 100
rc = 5
seeds = [3]

[[protocol]]
kind = "shear"
to = 0.002
step = 1e-3
"#;

/// `chargran ARGS` with its exit status, stdout and stderr.
fn chargran(args: &[&std::ffi::OsStr]) -> (i32, String, String) {
    let o = Command::new(bin()).args(args).output().unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (o.status.code().unwrap_or(-1), text(&o.stdout), text(&o.stderr))
}

#[test]
fn a_value_listed_twice_in_a_sweep_is_refused_as_a_seed_listed_twice_is() {
    let m = refused(&BASE.replace("rc = 6", "rc = 6\nkn = [2e4, 2e4]"), 7, "packing.kn");
    assert!(m.contains("listed twice") && m.contains("items 1 and 2"), "{m}");
    refused(&BASE.replace("to = 0.002", "to = [0.002, 0.001, 0.002]"), 16, "protocol[2].to");
    refused(&BASE.replace("n = 200", "n = [200, 200]"), 5, "packing.n");
    // 0 and −0 are one field.
    refused(&BASE.replace("step = 1e-3", "step = 1e-3\nfield = [0.0, -0.0]"), 18, "protocol[2].field");
    refused(&BASE.replace("step = 1e-3", "step = 1e-3\ntol = [1e-10, 1e-10]"), 18, "protocol[2].tol");
}

#[test]
fn a_product_beyond_max_units_is_refused_at_once_and_max_units_has_a_ceiling() {
    // Six lists of 100 values: 10¹² units, refused before any unit or packing is looked at.
    let list = |from: f64, by: f64| {
        let v: Vec<String> = (0..100).map(|i| format!("{:?}", from + by * i as f64)).collect();
        format!("[{}]", v.join(", "))
    };
    let text = BASE.replace(
        "rc = 6",
        &format!(
            "rc = {}\nphi = {}\nkn = {}\nalpha = {}\nl_in = {}\ndphi = {}",
            list(6.0, 0.01),
            list(0.85, 0.001),
            list(1e4, 100.0),
            list(0.05, 0.0001),
            list(50.0, 0.1),
            list(0.01, 0.0001)
        ),
    );
    let t = Instant::now();
    let m = refused(&text, 1, "max_units");
    assert!(m.contains("2000000000000 units"), "{m}");
    assert!(t.elapsed() < Duration::from_secs(2), "took {:?}", t.elapsed());
    // A ceiling that the study directory's files fit in memory.
    let m = refused(&BASE.replace("name = \"tiny\"", "name = \"tiny\"\nmax_units = 10000000"), 3, "max_units");
    assert!(m.contains("1..=100000"), "{m}");
    let m =
        refused(&BASE.replace("seeds = [1, 2]", "seeds = { first = 1, count = 1000000000000 }"), 7, "packing.seeds");
    assert!(m.contains("100000"), "{m}");
}

#[test]
fn seeds_beyond_tomls_integers_are_refused_and_leave_no_study_directory() {
    let text = BASE.replace("seeds = [1, 2]", "seeds = { first = 9223372036854775807, count = 2 }");
    let m = refused(&text, 7, "packing.seeds");
    assert!(m.contains("9223372036854775807"), "{m}");
    let d = scratch("seeds-overflow");
    let file = d.join("study.toml");
    std::fs::write(&file, &text).unwrap();
    let out = d.join("out");
    for command in ["run", "slurm"] {
        let (code, _, err) =
            chargran(&["study".as_ref(), command.as_ref(), file.as_os_str(), "--out".as_ref(), out.as_os_str()]);
        assert_eq!(code, 3, "{command}: {err}");
        assert!(err.contains("study.toml:7: key 'packing.seeds'"), "{err}");
        assert!(!out.exists(), "{command} left {}", out.display());
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn study_values_are_checked_as_the_commands_check_them_and_unit_names_stay_short() {
    // `shear --tol` refuses a tolerance that any state meets; so does the study.
    let m = refused(&BASE.replace("step = 1e-3", "step = 1e-3\ntol = [1e300, 1e-10]"), 18, "protocol[2].tol");
    assert!(m.contains("1e300") && m.contains("at most 1e-3"), "{m}");
    // α = 1e-300 is a value `prepare` takes: its unit's name says 1e-300, not 300 digits.
    let text = BASE.replace("rc = 6", "rc = 6\nalpha = [1e-300, 0.1]");
    let study = parse_study(&text, Path::new("study.toml")).unwrap();
    let units = expand(&study).unwrap();
    assert!(units[0].name.starts_with("alpha1e-300_seed1-"), "{}", units[0].name);
    // And the summary of its units, collected before any has run.
    let d = scratch("brief-values");
    let file = d.join("study.toml");
    std::fs::write(&file, &text).unwrap();
    let out = d.join("out");
    let (code, _, err) =
        chargran(&["study".as_ref(), "slurm".as_ref(), file.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    assert_eq!(code, 0, "{err}");
    collect(&out);
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(md.contains("| 1e-300 |") && !md.contains("0.0000000000"), "{md}");
    let _ = std::fs::remove_dir_all(&d);
    // A packing that cannot be prepared names its values briefly too.
    let m = refused(&BASE.replace("n = 200", "n = 8").replace("rc = 6", "rc = 6\nalpha = 1e-300"), 4, "packing");
    assert!(m.contains("α = 1e-300") && !m.contains("0.0000000000"), "{m}");
    // Many swept keys of long values: the readable part is cut, the hash keeps names apart.
    let long = BASE
        .replace(
            "rc = 6",
            "rc = [6.123456789012345, 6.223456789012345]\nkn = [20000.123456789012, 20001.123456789012]\n\
             alpha = [0.1123456789012345, 0.1223456789012345]\ndphi = [0.01123456789012345, 0.01223456789012345]\n\
             phi = [0.9123456789012345, 0.9023456789012345]",
        )
        .replace("to = 0.2", "to = [0.2123456789012345, 0.3123456789012345]")
        .replace(
            "step = 1e-3",
            "step = [1.123456789012345e-3, 1.223456789012345e-3]\ntol = [1.123456789012345e-10, 1e-10]",
        );
    let units = expand(&parse_study(&long, Path::new("study.toml")).unwrap()).unwrap();
    assert_eq!(units.len(), 512);
    let mut names: Vec<&str> = units.iter().map(|u| u.name.as_str()).collect();
    let longest = names.iter().map(|n| n.len()).max().unwrap();
    assert_eq!(longest, chargran::study::expand::MAX_UNIT_NAME, "{}", names[0]);
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), 512, "two units of one name");
}

#[test]
fn a_study_file_that_is_not_utf8_is_bad_input_naming_its_line() {
    let d = scratch("not-utf8");
    let file = d.join("study.toml");
    std::fs::write(&file, b"version = 1\nname = \"x\xff\"\n").unwrap();
    let out = d.join("out");
    let (code, _, err) =
        chargran(&["study".as_ref(), "run".as_ref(), file.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("study.toml:2: byte 0xFF at column 10 is not UTF-8"), "{err}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_done_unit_that_lost_results_is_damaged_for_status_collect_and_run() {
    let d = scratch("damaged");
    let file = d.join("study.toml");
    std::fs::write(&file, ONE_UNIT).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    collect(&out);
    let unit = only_unit(&out);
    let status = |out: &Path| chargran(&["study".as_ref(), "status".as_ref(), out.as_os_str()]);
    assert_eq!(status(&out).0, 0);
    // The protocol's steps.csv and events.json deleted: a done unit with fewer events.
    std::fs::remove_file(unit.join("1-shear/steps.csv")).unwrap();
    std::fs::remove_file(unit.join("1-shear/events.json")).unwrap();
    let (code, text, err) = status(&out);
    assert_eq!(code, 3, "{text}{err}");
    assert!(text.contains("damaged") && text.contains("missing: 1-shear/steps.csv, 1-shear/events.json"), "{text}");
    assert!(text.contains("1 damaged"), "{text}");
    let (code, _, err) = chargran(&["study".as_ref(), "collect".as_ref(), out.as_os_str()]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("1-shear/steps.csv, 1-shear/events.json") && err.contains("fewer events"), "{err}");
    let o = study_run(&file, &out, "1");
    assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 damaged"), "{}", String::from_utf8_lossy(&o.stdout));
    // The whole run directory deleted.
    std::fs::remove_dir_all(unit.join("1-shear")).unwrap();
    let (code, text, _) = status(&out);
    assert_eq!(code, 3);
    assert!(text.contains("1-shear/run.toml, 1-shear/steps.csv, 1-shear/events.json, 1-shear/final.xyz"), "{text}");
    // A steps.csv that lost rows.
    std::fs::remove_dir_all(&unit).unwrap();
    assert!(study_run(&file, &out, "1").status.success());
    let steps = unit.join("1-shear/steps.csv");
    let text = std::fs::read_to_string(&steps).unwrap();
    let kept: Vec<&str> = text.lines().collect();
    std::fs::write(&steps, kept[..kept.len() - 1].join("\n") + "\n").unwrap();
    let (code, _, err) = chargran(&["study".as_ref(), "collect".as_ref(), out.as_os_str()]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("rows of steps 0..=2 (it holds 2 complete rows)"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

/// [`ONE_UNIT`] in a scratch directory `name`, its study directory `out` opened (by `study
/// slurm`, which runs nothing): (scratch, study file, out, the resolved study).
fn one_unit_opened(name: &str) -> (PathBuf, PathBuf, PathBuf, chargran::study::ResolvedStudy) {
    let d = scratch(name);
    let file = d.join("study.toml");
    std::fs::write(&file, ONE_UNIT).unwrap();
    let out = d.join("out");
    let (code, _, err) =
        chargran(&["study".as_ref(), "slurm".as_ref(), file.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    assert_eq!(code, 0, "{err}");
    let resolved = chargran::study::read_resolved(&out).unwrap();
    (d, file, out, resolved)
}

#[test]
fn study_run_exits_with_the_status_of_its_failed_unit() {
    let (d, file, out, resolved) = one_unit_opened("failed-unit");
    // The unit's packing is not a configuration: the unit fails with bad input.
    std::fs::write(out.join("packings").join(resolved.unit[0].packing.file_name()), "not a configuration\n").unwrap();
    let o = study_run(&file, &out, "1");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("0 finished, 0 stopped, 1 failed"), "{stdout}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 of 1 units failed; the first, unit 0"));
    // As `study unit` exits for it.
    let (code, _, _) =
        chargran(&["study".as_ref(), "unit".as_ref(), out.as_os_str(), "--index".as_ref(), "0".as_ref()]);
    assert_eq!(code, 3);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_unit_another_process_runs_is_running_elsewhere_not_failed() {
    let (d, file, out, resolved) = one_unit_opened("elsewhere");
    // This process holds the unit's lock, as another `study run` or a Slurm task would.
    let udir = out.join("units").join(&resolved.unit[0].name);
    std::fs::create_dir_all(&udir).unwrap();
    let lock = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(udir.join("run.lock"))
        .unwrap();
    lock.lock().unwrap();
    let o = study_run(&file, &out, "1");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("0 failed") && stdout.contains("1 running elsewhere"), "{stdout}");
    assert!(!udir.join("outcome.json").exists(), "no outcome is written for a unit held elsewhere");
    drop(lock);
    let _ = std::fs::remove_dir_all(&d);
}

/// The texts of an SVG figure (what its `<text>` elements show).
fn svg_texts(path: &Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    svg.split("<text")
        .skip(1)
        .map(|t| t.split_once('>').unwrap().1.split("</text>").next().unwrap().trim().to_string())
        .collect()
}

#[test]
fn study_figures_name_parameters_with_units_protocols_by_name_and_count_every_stress_drop() {
    // K_n swept over two values at seed 2: at K_n = 2e4 the shear meets an event whose σ^xy
    // jumps up (a negative stress drop) beside two that release it.
    let d = scratch("figures");
    let file = d.join("study.toml");
    let text = "version = 1\nname = \"kn-figures\"\n[packing]\nn = 200\nrc = 6\nseeds = [2]\nkn = [1e4, 2e4]\n\
                [[protocol]]\nkind = \"shear\"\nname = \"sheared\"\nto = 0.02\nstep = 1e-3\n\
                [analysis]\nevents = true\nmoduli_at = [0.01]\n";
    std::fs::write(&file, text).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    collect(&out);
    let summary = out.join("summary");
    let mut figures: Vec<PathBuf> = std::fs::read_dir(&summary)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
        .collect();
    figures.sort();
    let by_kn: Vec<&PathBuf> = figures.iter().filter(|p| p.to_string_lossy().ends_with("_vs_packing_kn.svg")).collect();
    assert!(by_kn.len() >= 4, "{figures:?}");
    for path in &by_kn {
        let texts = svg_texts(path);
        assert!(texts.iter().any(|t| t == "K_n [q²/d⁴]"), "{}: no K_n axis label in {texts:?}", path.display());
        for raw in ["packing.kn", "protocol[", "control "] {
            assert!(!texts.iter().any(|t| t.contains(raw)), "{}: '{raw}' in {texts:?}", path.display());
        }
    }
    // The moduli at γ = 0.01 of the protocol named "sheared".
    let mu = summary.join("fig_protocol1_at_0_01_mu_vs_packing_kn.svg");
    let texts = svg_texts(&mu);
    assert!(texts.iter().any(|t| t.contains("shear modulus μ in sheared at γ = 0.01")), "{texts:?}");
    assert!(texts.iter().any(|t| t == "μ [q²/d³]"), "{texts:?}");
    // The stress drops: every analysed event's, as summary.md bins them.
    let md = std::fs::read_to_string(summary.join("summary.md")).unwrap();
    let (_, bins) = md.split_once("| from | to | count |\n|---|---|---|\n").expect("the stress-drop bins");
    let binned: usize = bins
        .lines()
        .take_while(|l| l.starts_with('|'))
        .map(|l| l.trim_end_matches(" |").rsplit("| ").next().unwrap().parse::<usize>().unwrap())
        .sum();
    let csv = std::fs::read_to_string(summary.join("events.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "stress_drop").unwrap_or_else(|| panic!("{header:?}"));
    let drops: Vec<f64> = csv.lines().skip(1).filter_map(|l| l.split(',').nth(col)?.parse().ok()).collect();
    let negative = drops.iter().filter(|x| **x < 0.0).count();
    assert!(negative >= 1 && binned == drops.len(), "{binned} binned, drops {drops:?}");
    let texts = svg_texts(&summary.join("fig_stress_drops.svg"));
    let title = format!("kn-figures: stress drops of {binned} analysed events ({negative} negative: σˣʸ jumps up)");
    assert!(texts.iter().any(|t| *t == title), "no title '{title}' in {texts:?}");
    // summary.md gives means to significant figures, not fixed decimals.
    assert!(!md.contains(" 0.0000 ") && !md.contains("0.0000 ±"), "{md}");
    let _ = std::fs::remove_dir_all(&d);
}

/// Records what a study reports: each status of the progress and each log line, in order.
#[derive(Default)]
struct Recorder(std::sync::Mutex<Vec<String>>);

impl chargran::observe::Observer for Recorder {
    fn advanced(&self, done: u64, status: &str) {
        self.0.lock().unwrap().push(format!("advanced {done}: {status}"));
    }
    fn log(&self, line: &str) {
        self.0.lock().unwrap().push(format!("log {line}"));
    }
}

#[test]
fn the_study_progress_counts_a_unit_as_running_while_it_runs() {
    let (d, _, out, resolved) = one_unit_opened("running");
    // A unit that fails at once (its packing is not a configuration) still runs first.
    std::fs::write(out.join("packings").join(resolved.unit[0].packing.file_name()), "not a configuration\n").unwrap();
    let seen = Recorder::default();
    let tally = chargran::study::run_study(&out, &resolved, 1, 1, &seen).unwrap();
    assert_eq!(tally.failed, 1);
    let seen = seen.0.into_inner().unwrap();
    let ended = seen.iter().position(|l| l.starts_with("log   unit 0 ")).expect("the unit's line");
    let running = seen.iter().position(|l| l.starts_with("advanced 0:") && l.contains("running 1"));
    assert!(running.is_some_and(|r| r < ended), "no progress said `running 1` before the unit ended: {seen:#?}");
    // Once it ended: done, failed, none running.
    assert!(seen[ended..]
        .iter()
        .any(|l| l.starts_with("advanced 1:") && l.contains("failed 1") && l.contains("running 0")));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_target_within_half_a_step_gives_half_the_step() {
    // to = 0.0024 from 0.002 with steps of 1e-3: within half a step, which is 5e-4.
    let m =
        refused(&format!("{BASE}\n[[protocol]]\nkind = \"shear\"\nto = 0.0024\nstep = 1e-3\n"), 21, "protocol[3].to");
    assert!(m.contains("within half a step (0.0005, half the step 0.001)"), "{m}");
}

/// A finite-size study in small: N = 200 and 400 with 2 and 1 seeds, sheared with every event
/// analysed. `collect` gives, per N, the events per unit strain, the saddle-nodes among the
/// analysed events, their β and the stress drops counted per N, each checked here against the
/// rows of `units.csv` and `events.csv`.
#[test]
fn collect_gives_the_events_of_each_n_per_unit_strain_their_saddle_nodes_and_drops() {
    let d = scratch("finite-size");
    let file = d.join("study.toml");
    let text = "version = 1\nname = \"fs\"\n[packing]\nn = [200, 400]\nrc = 6\n\
                seeds = { first = 1, count = { 200 = 2, 400 = 1 } }\n\
                [[protocol]]\nkind = \"shear\"\nto = 0.03\nstep = 1e-3\n";
    std::fs::write(&file, text).unwrap();
    let out = d.join("out");
    let o = study_run(&file, &out, "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    collect(&out);
    let summary = out.join("summary");
    let md = std::fs::read_to_string(summary.join("summary.md")).unwrap();
    assert!(md.contains("3 units (3 done); seeds per parameter set: 2 at N = 200, 1 at N = 400."), "{md}");
    let table = |name: &str| -> (Vec<String>, Vec<Vec<String>>) {
        let text = std::fs::read_to_string(summary.join(name)).unwrap();
        let mut lines = text.lines().map(|l| l.split(',').map(String::from).collect::<Vec<_>>());
        (lines.next().unwrap(), lines.collect())
    };
    let at = |head: &[String], row: &[String], name: &str| {
        row[head.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name}"))].clone()
    };
    let (uh, units) = table("units.csv");
    for u in &units {
        let strain: f64 = at(&uh, u, "strain_sheared").parse().unwrap();
        assert!((strain - 0.03).abs() < 1e-15, "{strain}");
        let events: f64 = at(&uh, u, "events").parse().unwrap();
        let rate: f64 = at(&uh, u, "events_per_strain").parse().unwrap();
        assert_eq!(rate, events / strain);
    }
    let (eh, events) = table("events.csv");
    let mut drops_in_table = 0;
    for n in ["200", "400"] {
        let of_n: Vec<&Vec<String>> = events.iter().filter(|e| at(&eh, e, "packing.n") == n).collect();
        let saddle: Vec<&&Vec<String>> = of_n.iter().filter(|e| at(&eh, e, "saddle_node") == "true").collect();
        assert!(!of_n.is_empty(), "no event at N = {n}: the test needs some");
        let pooled = format!("| {} of {} (", saddle.len(), of_n.len());
        let row = md.lines().find(|l| l.starts_with(&format!("| {n} |"))).unwrap_or_else(|| panic!("{md}"));
        assert!(row.contains(&pooled), "{row}");
        let betas = saddle.iter().filter(|e| !at(&eh, e, "exponent").is_empty()).count();
        assert!(row.ends_with(&format!("(n = {betas}) |")), "{row}");
        drops_in_table +=
            of_n.iter().filter(|e| at(&eh, e, "stress_drop").parse::<f64>().is_ok_and(|x| x != 0.0)).count();
    }
    // The drops per N: each column of the per-set table sums to that N's drops.
    let per_set = md.split("per parameter set (the bins above").nth(1).expect("the per-set table");
    let counted: usize = per_set
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| from"))
        .flat_map(|l| l.split('|').skip(3).filter_map(|c| c.trim().parse::<usize>().ok()).collect::<Vec<_>>())
        .sum();
    assert_eq!(counted, drops_in_table, "{per_set}");
    for fig in [
        "fig_stress_drops_by_set",
        "fig_events_per_strain_vs_packing_n",
        "fig_events_per_strain_vs_packing_n_loglog",
        "fig_mean_stress_drop_vs_packing_n_loglog",
        "fig_saddle_node_share_vs_packing_n",
        "fig_saddle_node_exponent_vs_packing_n",
    ] {
        assert!(summary.join(format!("{fig}.png")).is_file() && summary.join(format!("{fig}.svg")).is_file(), "{fig}");
    }
    let _ = std::fs::remove_dir_all(&d);
}
