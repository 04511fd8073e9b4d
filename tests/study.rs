//! Studies (README, "Studies"): the study file's schema errors (file, line and key named), the
//! expansion of sweeps into units with stable names, `study run` killed with SIGKILL and run
//! again (finished units kept, the summary byte-identical to an uninterrupted run), and
//! `--allow-changed`.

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
    // 13. a negative step
    let m = refused(&BASE.replace("step = 1e-3", "step = -1e-3"), 17, "protocol[2].step");
    assert!(m.contains("not supported yet"), "{m}");
    // 14. shear cycles are not supported yet
    let m = refused(&BASE.replace("step = 1e-3", "step = 1e-3\nrepeat = 3"), 18, "protocol[2].repeat");
    assert!(m.contains("not supported yet"), "{m}");
    // 15. a field in a field ramp
    refused(&BASE.replace("step = 0.1", "step = 0.1\nfield = 0.5"), 13, "protocol[1].field");
    // 16. a `to` below the start (shear reversal)
    let m =
        refused(&format!("{BASE}\n[[protocol]]\nkind = \"shear\"\nto = 0.001\nstep = 1e-3\n"), 21, "protocol[3].to");
    assert!(m.contains("not supported yet"), "{m}");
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
    assert_eq!(units[0].protocol[0].direction, "x");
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
    let text = "version = 1\nname = \"breakdown\"\n[packing]\nn = 200\nrc = 6\nseeds = [1]\n\
                [[protocol]]\nkind = \"field\"\nto = 40\nstep = 1.0\n\
                [[protocol]]\nkind = \"shear\"\nto = 0.001\nstep = 1e-3\n[analysis]\nevents = false\n";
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
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(md.contains("| 1 | 1 | 39.0000 (n = 1) |"), "{md}");
    // Run again: nothing to do.
    let o = study_run(&file, &out, "1");
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 done before"));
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
