//! Run directories (docs/run-directories.md, "Run directories"): runs killed with SIGKILL at every stage resume
//! to the bytes of an uninterrupted run; `--force` replaces only a run directory and only
//! chargran's files in it, after the input is read; `--out` refuses a foreign directory; a
//! second process is locked out; `--resume` refuses other settings, another protocol, edited
//! or inconsistent `run.toml`, `checkpoint.json` and `steps.csv`, and restores what the
//! checkpoint covers.

mod common;

use chargran::error::{EXIT_BUSY, EXIT_INPUT, EXIT_USAGE};
use common::{assert_same_run, bin, kill_at, kill_at_with, run_fail, run_ok, small_fixture, tmp, StopAfter};
use std::path::Path;

/// A shear run of the small packing with one analysed event (at step 127) and snapshots.
fn shear_args(input: &Path, dir: &Path) -> Vec<String> {
    [
        "shear",
        input.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--to-strain",
        "0.0135",
        "--save-every",
        "40",
        "--quiet",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(|s| s.as_str()).collect()
}

/// The uninterrupted reference run (once per test: tests run in parallel).
fn reference(name: &str) -> std::path::PathBuf {
    let a = tmp(name);
    run_ok(&strs(&shear_args(&small_fixture(), &a)));
    let events: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("events.json")).unwrap()).unwrap();
    assert!(!events["events"].as_array().unwrap().is_empty(), "the reference run has no event to kill in");
    a
}

/// Kill a run at `point`, resume it, and compare every file with the uninterrupted run.
fn kill_resume_compare(point: &str) {
    let tag = point.replace(':', "_");
    let a = reference(&format!("ref-{tag}"));
    let b = tmp(&format!("killed-{tag}"));
    kill_at(&strs(&shear_args(&small_fixture(), &b)), point);
    // Without --resume or --force the directory is refused.
    let (code, err) = run_fail(&strs(&shear_args(&small_fixture(), &b)));
    assert!(code == EXIT_USAGE as i32 && err.contains("--resume"), "{err}");
    run_ok(&["shear", "--resume", b.to_str().unwrap(), "--quiet"]);
    assert_same_run(&a, &b);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn killed_during_the_initial_relaxation_resumes_to_identical_files() {
    kill_resume_compare("initial_relaxation");
}

#[test]
fn killed_during_an_event_analysis_resumes_to_identical_files() {
    kill_resume_compare("event_analysis");
}

#[test]
fn killed_while_event_files_are_written_resumes_to_identical_files() {
    kill_resume_compare("event_files");
}

#[test]
fn killed_between_the_csv_append_and_the_checkpoint_resumes_to_identical_files() {
    kill_resume_compare("after_csv_append:57");
}

#[test]
fn killed_after_a_checkpoint_resumes_to_identical_files() {
    kill_resume_compare("checkpoint:80");
}

#[test]
fn killed_between_the_last_checkpoint_and_final_xyz_resumes_to_identical_files() {
    kill_resume_compare("checkpoint:135");
}

/// The files of a run directory, less the lock (which holds the PID of the last process that
/// took it, refused or not).
fn files(d: &Path) -> Vec<(String, Vec<u8>)> {
    common::files_of(d).into_iter().filter(|f| f.0 != "run.lock").collect()
}

/// A short run to edit: 4 steps, finished.
fn short_run(name: &str) -> std::path::PathBuf {
    let d = tmp(name);
    run_ok(&["shear", small_fixture().to_str().unwrap(), "--out", d.to_str().unwrap(), "--steps", "4", "--quiet"]);
    d
}

fn replace_in(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} lacks {from:?}", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

#[test]
fn edited_run_files_are_refused_on_resume_naming_file_and_key() {
    let base = short_run("edit-base");
    let cases: Vec<(&str, &str, &str, &str)> = vec![
        ("run.toml", "protocol = \"shear\"", "protocol = \"banana\"", "key 'protocol'"),
        ("run.toml", "control = \"strain_xy\"", "control = \"field_x\"", "key 'control'"),
        ("run.toml", "start = 0.0", "start = nan", "key 'start'"),
        ("run.toml", "steps = 4", "steps = 0", "key 'steps'"),
        ("run.toml", "tol = 0.0000000001", "tol = -1.0", "key 'tol'"),
        ("run.toml", "series_points = 18", "series_points = 100000000", "key 'series_points'"),
        ("run.toml", "format = 2", "format = 1", "key 'format'"),
        ("run.toml", "steps = 4", "steps = 4\nstepz = 5", "unknown field `stepz`"),
        ("checkpoint.json", "\"step\":4", "\"step\":9", "key 'step'"),
        ("checkpoint.json", "\"current_psi\":[", "\"current_psi\":[0.5,", "key 'current_psi'"),
        ("checkpoint.json", "\"current_lambda\":", "\"current_lambda\":-", "key 'current_psi'"),
    ];
    for (k, (file, from, to, needle)) in cases.iter().enumerate() {
        let d = tmp(&format!("edit-{k}"));
        std::fs::create_dir_all(&d).unwrap();
        for e in std::fs::read_dir(&base).unwrap().flatten() {
            if e.file_type().unwrap().is_file() {
                std::fs::copy(e.path(), d.join(e.file_name())).unwrap();
            }
        }
        replace_in(&d.join(file), from, to);
        let (code, err) = run_fail(&["shear", "--resume", d.to_str().unwrap(), "--quiet"]);
        assert!(
            code == EXIT_INPUT as i32 && err.contains(file) && err.contains(needle),
            "{file}: {from} → {to}: exit {code}: {err}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// A run killed between its CSV append at step 3 and the checkpoint: the rows go to step 3,
/// the checkpoint covers step 2.
fn killed_run(name: &str) -> std::path::PathBuf {
    let d = tmp(name);
    kill_at(
        &["shear", small_fixture().to_str().unwrap(), "--out", d.to_str().unwrap(), "--steps", "6", "--quiet"],
        "after_csv_append:3",
    );
    d
}

#[test]
fn steps_csv_is_restored_to_the_checkpoint_or_the_resume_is_refused() {
    let whole = tmp("csv-whole");
    run_ok(&["shear", small_fixture().to_str().unwrap(), "--out", whole.to_str().unwrap(), "--steps", "6", "--quiet"]);
    let csv = |d: &Path| std::fs::read_to_string(d.join("steps.csv")).unwrap();
    // A torn last line (half a row written when the process died): dropped on resume.
    let torn = killed_run("csv-torn");
    let text = csv(&torn);
    std::fs::write(torn.join("steps.csv"), format!("{text}4,0.0004,0.0,0.0,-3")).unwrap();
    run_ok(&["shear", "--resume", torn.to_str().unwrap(), "--quiet"]);
    assert_eq!(csv(&torn), csv(&whole), "torn row not dropped");
    assert_same_run(&whole, &torn);
    // A row lost: refused, the file left as it was.
    let lost = killed_run("csv-lost");
    let text = csv(&lost);
    let short: String = text.lines().take(3).map(|l| format!("{l}\n")).collect();
    std::fs::write(lost.join("steps.csv"), &short).unwrap();
    let (code, err) = run_fail(&["shear", "--resume", lost.to_str().unwrap(), "--quiet"]);
    assert!(code == EXIT_INPUT as i32 && err.contains("steps.csv") && err.contains("rows were lost"), "{err}");
    assert_eq!(csv(&lost), short);
    // A row edited in place (same length): refused.
    let edited = killed_run("csv-edited");
    let text = csv(&edited);
    let line2 = text.lines().nth(2).unwrap().to_string();
    // The event flag of step 1 (same length).
    let changed = format!("{}1", line2.strip_suffix('0').unwrap());
    std::fs::write(edited.join("steps.csv"), text.replacen(&line2, &changed, 1)).unwrap();
    let (code, err) = run_fail(&["shear", "--resume", edited.to_str().unwrap(), "--quiet"]);
    assert!(code == EXIT_INPUT as i32 && err.contains("the file was changed"), "{err}");
    for d in [whole, torn, lost, edited] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn resume_refuses_other_settings_and_another_protocol() {
    let d = short_run("flags");
    let ds = d.to_str().unwrap();
    let f = small_fixture();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["shear", "--resume", ds, "--steps", "50", "--dgamma", "0.5"], "takes no --steps, --dgamma"),
        (vec!["shear", "--resume", ds, "--to-strain", "0.5"], "--to-strain"),
        (vec!["shear", "--resume", ds, "--tol", "1e-8"], "--tol"),
        (vec!["shear", "--resume", ds, "--force"], "--force"),
        (vec!["shear", "--resume", ds, "--out", ds], "--out"),
        (vec!["shear", f.to_str().unwrap(), "--resume", ds], "input configuration"),
        (vec!["field", "--resume", ds], "holds a shear run: continue it with `chargran shear --resume"),
    ];
    let before = files(&d);
    for (args, needle) in cases {
        let (code, err) = run_fail(&args);
        assert!(code == EXIT_USAGE as i32 && err.contains(needle), "{args:?}: exit {code}: {err}");
    }
    assert!(before == files(&d), "a refused resume changed the run directory");
    // The settings may still be printed: --quiet and --threads are allowed.
    run_ok(&["shear", "--resume", ds, "--quiet", "--threads", "1"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_second_process_is_locked_out_of_a_run_directory() {
    use std::io::BufRead;
    let d = tmp("lock");
    let mut child = bin()
        .args(["shear", small_fixture().to_str().unwrap(), "--out", d.to_str().unwrap(), "--steps", "6", "--quiet"])
        .env("CHARGRAN_TEST_PAUSE_AT", "checkpoint:2")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    assert!(lines.next().unwrap().unwrap().contains("paused at checkpoint"));
    let (code, err) = run_fail(&["shear", "--resume", d.to_str().unwrap(), "--quiet"]);
    assert!(
        code == EXIT_BUSY as i32 && err.contains(&format!("run directory in use by PID {}", child.id())),
        "exit {code}: {err}"
    );
    let (code, err) = run_fail(&[
        "shear",
        small_fixture().to_str().unwrap(),
        "--out",
        d.to_str().unwrap(),
        "--steps",
        "6",
        "--force",
        "--quiet",
    ]);
    assert!(code == EXIT_BUSY as i32 && err.contains("in use by PID"), "exit {code}: {err}");
    child.kill().unwrap();
    child.wait().unwrap();
    // The lock dies with the process.
    run_ok(&["shear", "--resume", d.to_str().unwrap(), "--quiet"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn force_replaces_only_a_run_directory_and_only_its_own_files() {
    let d = short_run("force");
    let ds = d.to_str().unwrap();
    std::fs::write(d.join("notes.txt"), "mine").unwrap();
    std::fs::create_dir_all(d.join("events")).unwrap();
    std::fs::write(d.join("events/my_analysis.py"), "print(1)").unwrap();
    let before = files(&d);
    // The input is a file of the run directory: refused, nothing removed.
    let input = d.join("final.xyz");
    let (code, err) = run_fail(&["shear", input.to_str().unwrap(), "--out", ds, "--steps", "2", "--force", "--quiet"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("copy it elsewhere"), "{err}");
    assert!(before == files(&d), "a refused run changed the run directory");
    // A missing input: refused before anything is touched.
    let (_, err) = run_fail(&["shear", "/nonexistent.xyz", "--out", ds, "--steps", "2", "--force", "--quiet"]);
    assert!(err.contains("no such file"), "{err}");
    assert!(before == files(&d), "a refused run changed the run directory");
    // A bad setting: refused before anything is touched.
    run_fail(&["shear", small_fixture().to_str().unwrap(), "--out", ds, "--steps", "0", "--force", "--quiet"]);
    assert!(before == files(&d), "a refused run changed the run directory");
    // A good one: the run is replaced, the user's files stay.
    run_ok(&["shear", small_fixture().to_str().unwrap(), "--out", ds, "--steps", "2", "--force", "--quiet"]);
    assert_eq!(std::fs::read_to_string(d.join("notes.txt")).unwrap(), "mine");
    assert_eq!(std::fs::read_to_string(d.join("events/my_analysis.py")).unwrap(), "print(1)");
    assert_eq!(std::fs::read_to_string(d.join("steps.csv")).unwrap().lines().count(), 4);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn out_refuses_a_directory_that_is_not_a_run_directory() {
    let d = tmp("foreign");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("steps.csv"), "my own table\n").unwrap();
    let ds = d.to_str().unwrap();
    let f = small_fixture();
    for force in [false, true] {
        let mut args = vec!["shear", f.to_str().unwrap(), "--out", ds, "--steps", "2", "--quiet"];
        if force {
            args.push("--force");
        }
        let (code, err) = run_fail(&args);
        assert!(code == EXIT_USAGE as i32 && err.contains("not a chargran run directory"), "{err}");
        assert_eq!(std::fs::read_to_string(d.join("steps.csv")).unwrap(), "my own table\n");
    }
    // An empty directory is fine.
    let e = tmp("empty-out");
    std::fs::create_dir_all(&e).unwrap();
    run_ok(&["shear", small_fixture().to_str().unwrap(), "--out", e.to_str().unwrap(), "--steps", "1", "--quiet"]);
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&e);
}

#[test]
fn a_run_stopped_on_request_resumes_to_identical_files() {
    use chargran::control::Control;
    use chargran::protocols::ramp;
    let settings = ramp::default_settings(small_fixture(), Control::StrainXy, 0.0, 1e-4, 12);
    let (a, b) = (tmp("stop-ref"), tmp("stop-requested"));
    ramp::start(&settings, &a, false, &chargran::observe::Silent).unwrap();
    let stopper = StopAfter { after: 5, done: Default::default() };
    match ramp::start(&settings, &b, false, &stopper) {
        Err(chargran::Error::Interrupted(m)) => assert!(m.contains("after step 5") && m.contains("--resume"), "{m}"),
        other => panic!("expected a stop on request, got {other:?}"),
    }
    let rows = std::fs::read_to_string(b.join("steps.csv")).unwrap().lines().count();
    assert_eq!(rows, 1 + 6, "steps 0..=5 are written when the run stops");
    assert!(!b.join("final.xyz").exists() && !b.join("stopped.json").exists());
    // What a SIGKILL in the middle of an atomic write leaves: the temporary beside the intact
    // file. The resume removes it, so the directory ends as an uninterrupted run's.
    std::fs::write(b.join(".checkpoint.json.tmp999999"), "{\"step\":").unwrap();
    std::fs::write(b.join("events/.event_000_u.npy.tmp999999"), "partial").unwrap();
    ramp::resume(&b, &chargran::observe::Silent, Some(&chargran::control::Protocol::Shear)).unwrap();
    assert_same_run(&a, &b);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// A field ramp of the small packing to E^x = 35 in steps of 5 (with or without event
/// analysis): large steps, four of them events, one of 3933 iterations at E^x = 30.
fn field_args(dir: &Path, analysis: bool) -> Vec<String> {
    let mut args: Vec<String> = ["field", small_fixture().to_str().unwrap(), "--out", dir.to_str().unwrap()]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.extend(["--to-field", "35", "--de", "5", "--quiet"].map(String::from));
    if !analysis {
        args.push("--no-event-analysis".into());
    }
    args
}

/// The steps that `dir/steps.csv` flags as events.
fn event_steps(dir: &Path) -> Vec<usize> {
    let text = std::fs::read_to_string(dir.join("steps.csv")).unwrap();
    text.lines().skip(1).filter(|l| l.ends_with(",1")).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect()
}

#[test]
fn a_field_ramp_killed_after_any_of_its_checkpoints_resumes_to_identical_files() {
    // Large field steps and their events move particles by more than half the skin, so the
    // neighbour list is rebuilt during those steps. A resume after such a step must go on with
    // the list the uninterrupted run had. One that evaluated the previous state with the ramp's
    // list rebuilt the list there, and the steps after it differed in the last bits (here after
    // a kill at checkpoint 6, the large event).
    let a = tmp("field-ref");
    run_ok(&strs(&field_args(&a, false)));
    assert!(event_steps(&a).len() >= 2, "the ramp should hold events: {:?}", event_steps(&a));
    for k in 1..7 {
        let b = tmp(&format!("field-killed-{k}"));
        kill_at(&strs(&field_args(&b, false)), &format!("checkpoint:{k}"));
        if k == 6 {
            // The large event rebuilt the list: the checkpoint keeps the list the previous
            // point was computed with.
            let cp: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(b.join("checkpoint.json")).unwrap()).unwrap();
            assert!(cp["previous_list_reference"].is_string(), "no previous_list_reference at checkpoint 6");
            assert_ne!(cp["previous_list_reference"], cp["list_reference"]);
        }
        run_ok(&["field", "--resume", b.to_str().unwrap(), "--quiet"]);
        assert_same_run(&a, &b);
        let _ = std::fs::remove_dir_all(&b);
    }
    let _ = std::fs::remove_dir_all(&a);
    // With every event analysed, killed at the checkpoint before each event: the analysis
    // starts from the previous point, whose factorization the resume recomputes with the list
    // that point was computed with.
    let a = tmp("field-ref-analysed");
    run_ok(&strs(&field_args(&a, true)));
    for k in event_steps(&a).into_iter().filter(|&e| e > 1).map(|e| e - 1) {
        let b = tmp(&format!("field-killed-analysed-{k}"));
        kill_at(&strs(&field_args(&b, true)), &format!("checkpoint:{k}"));
        run_ok(&["field", "--resume", b.to_str().unwrap(), "--quiet"]);
        assert_same_run(&a, &b);
        let _ = std::fs::remove_dir_all(&b);
    }
    let _ = std::fs::remove_dir_all(&a);
}

/// The small packing's shear to γ = 0.003 on the sparse route, where a factorization serves
/// several steps (MODEL.md, "Lagged factorization").
fn sparse_shear_args(dir: &Path) -> Vec<String> {
    let mut args = shear_args(&small_fixture(), dir);
    let at = args.iter().position(|s| s == "--to-strain").unwrap() + 1;
    args[at] = "0.003".into();
    args.extend(["--linear-algebra", "sparse", "--no-event-analysis"].map(String::from));
    args
}

#[test]
fn a_sparse_shear_killed_while_its_factorization_is_lagged_resumes_to_identical_files() {
    // The next step's chord iterations run on the factorization of a state some steps back: a
    // resume must factorize that state again, with the list its Hessian was assembled over,
    // or its chord iterates (and the trajectory's last bits) differ.
    let a = tmp("sparse-lagged-ref");
    run_ok(&strs(&sparse_shear_args(&a)));
    // Which checkpoints hold a lagged factorization: kill after each kind once or more.
    let mut lagged = Vec::new();
    let mut own = Vec::new();
    for k in 1..=30 {
        let b = tmp(&format!("sparse-lagged-probe-{k}"));
        kill_at(&strs(&sparse_shear_args(&b)), &format!("checkpoint:{k}"));
        let cp: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(b.join("checkpoint.json")).unwrap()).unwrap();
        if cp["chord_base"].is_string() {
            let age = cp["chord_base_age"].as_u64().unwrap();
            assert!((1..=chargran::branch::LAGGED_MAX_AGE as u64).contains(&age), "age {age}");
            assert!(cp["chord_base_list_reference"].is_string());
            lagged.push(k);
        } else {
            assert!(cp.get("chord_base_age").is_none() && cp.get("chord_base_list_reference").is_none());
            own.push(k);
        }
        let resume_now = (lagged.len() <= 3 && lagged.last() == Some(&k)) || (own.len() <= 2 && own.last() == Some(&k));
        if resume_now {
            run_ok(&["shear", "--resume", b.to_str().unwrap(), "--quiet"]);
            assert_same_run(&a, &b);
        }
        let _ = std::fs::remove_dir_all(&b);
        if lagged.len() > 3 && own.len() > 2 {
            break;
        }
    }
    assert!(lagged.len() >= 3, "steps with a lagged factorization: {lagged:?} (own: {own:?})");
    assert!(!own.is_empty(), "steps with their own factorization: {own:?}");
    let _ = std::fs::remove_dir_all(&a);
}

/// The small packing's shear on the preconditioned route (no factor of H), events analysed.
fn preconditioned_shear_args(dir: &Path) -> Vec<String> {
    let mut args = shear_args(&small_fixture(), dir);
    args.extend(["--linear-algebra", "preconditioned"].map(String::from));
    args
}

#[test]
fn a_preconditioned_shear_killed_after_a_checkpoint_or_in_an_event_resumes_to_identical_files() {
    // Each point's Davidson check starts from the previous point's Ψ_min, which the checkpoint
    // holds: a resumed run must start it from the same vector, or λ_min's last bits differ.
    let a = tmp("preconditioned-ref");
    run_ok(&strs(&preconditioned_shear_args(&a)));
    let settings = std::fs::read_to_string(a.join("run.toml")).unwrap();
    assert!(settings.contains("linear_algebra = \"preconditioned\""), "run.toml records the route");
    for point in ["checkpoint:3", "checkpoint:7", "event_analysis"] {
        let b = tmp(&format!("preconditioned-killed-{}", point.replace(':', "-")));
        kill_at(&strs(&preconditioned_shear_args(&b)), point);
        run_ok(&["shear", "--resume", b.to_str().unwrap(), "--quiet"]);
        assert_same_run(&a, &b);
        let _ = std::fs::remove_dir_all(&b);
    }
    let _ = std::fs::remove_dir_all(&a);
}

#[test]
fn a_sparse_shear_whose_davidson_fails_factorizes_its_own_and_follows_the_same_branch() {
    // Davidson's λ_min on a lagged factorization made to fail at every step (the test hook):
    // each point factorizes its own Hessian and takes shift-invert Lanczos instead, and the
    // run follows the branch of the lagging run to the tolerances of the sparse-vs-dense tests.
    let a = tmp("sparse-davidson-ref");
    run_ok(&strs(&sparse_shear_args(&a)));
    let forced = [("CHARGRAN_TEST_FAIL", "davidson")];
    // A checkpoint where the lagging run holds a lagged factorization: the forced run holds
    // none there.
    let mut probed = false;
    for k in 1..=10 {
        let b = tmp(&format!("sparse-davidson-probe-{k}"));
        kill_at(&strs(&sparse_shear_args(&b)), &format!("checkpoint:{k}"));
        let lagged = std::fs::read_to_string(b.join("checkpoint.json")).unwrap().contains("\"chord_base\"");
        let _ = std::fs::remove_dir_all(&b);
        if lagged {
            kill_at_with(&strs(&sparse_shear_args(&b)), &format!("checkpoint:{k}"), &forced);
            let text = std::fs::read_to_string(b.join("checkpoint.json")).unwrap();
            assert!(!text.contains("\"chord_base\""), "step {k}: the forced run kept a lagged factorization");
            let _ = std::fs::remove_dir_all(&b);
            probed = true;
            break;
        }
    }
    assert!(probed, "no lagged factorization in the first 10 checkpoints");
    let b = tmp("sparse-davidson-forced");
    let out = bin().args(strs(&sparse_shear_args(&b))).envs(forced).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let steps = |d: &Path| chargran::rundir::steps::read_steps(&d.join("steps.csv")).unwrap().rows().to_vec();
    let (ra, rb) = (steps(&a), steps(&b));
    assert_eq!(ra.len(), rb.len());
    assert!(ra.len() > 20, "{} steps", ra.len());
    for (x, y) in ra.iter().zip(&rb) {
        assert_eq!(x.event, y.event, "step {}", x.step);
        // Both runs stop at max|F| ≤ 1e-10, so their minima differ by up to ~1e-10/λ_min in
        // position: the shear stress, which crosses zero along the branch, is compared on the
        // scale of the packing's stresses (its pressure), the energy and pressure on their own.
        for (name, u, v, scale) in [
            ("energy_total", x.energy_total, y.energy_total, x.energy_total),
            ("stress_xy", x.stress_xy, y.stress_xy, x.pressure),
            ("pressure", x.pressure, y.pressure, x.pressure),
        ] {
            assert!(((u - v) / scale).abs() <= 1e-10, "step {}: {name} {u} against {v}", x.step);
        }
        let dl = ((x.lambda_min - y.lambda_min) / x.lambda_min).abs();
        assert!(dl <= 1e-8, "step {}: λ_min {} against {} ({dl:e})", x.step, x.lambda_min, y.lambda_min);
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn an_edited_lagged_factorization_in_the_checkpoint_is_refused_naming_the_key() {
    let a = tmp("sparse-lagged-edited");
    let args = sparse_shear_args(&a);
    // Find a checkpoint with a lagged factorization.
    let mut found = false;
    for k in 1..=30 {
        let _ = std::fs::remove_dir_all(&a);
        kill_at(&strs(&args), &format!("checkpoint:{k}"));
        let text = std::fs::read_to_string(a.join("checkpoint.json")).unwrap();
        let cp: serde_json::Value = serde_json::from_str(&text).unwrap();
        if !cp["chord_base"].is_string() {
            continue;
        }
        found = true;
        let mut edited = cp.clone();
        edited["chord_base_age"] = serde_json::json!(chargran::branch::LAGGED_MAX_AGE + 1);
        std::fs::write(a.join("checkpoint.json"), serde_json::to_string(&edited).unwrap()).unwrap();
        let (code, err) = run_fail(&["shear", "--resume", a.to_str().unwrap(), "--quiet"]);
        assert_eq!(code, EXIT_INPUT as i32, "{err}");
        assert!(err.contains("checkpoint.json") && err.contains("chord_base_age"), "{err}");
        let mut edited = cp.clone();
        edited.as_object_mut().unwrap().remove("chord_base_list_reference");
        std::fs::write(a.join("checkpoint.json"), serde_json::to_string(&edited).unwrap()).unwrap();
        let (code, err) = run_fail(&["shear", "--resume", a.to_str().unwrap(), "--quiet"]);
        assert_eq!(code, EXIT_INPUT as i32, "{err}");
        assert!(err.contains("checkpoint.json") && err.contains("chord_base"), "{err}");
        break;
    }
    assert!(found, "no checkpoint with a lagged factorization in 30 steps");
    let _ = std::fs::remove_dir_all(&a);
}

/// Copy the directory `from` (files and folders, recursively) to a fresh `to`.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn force_refuses_a_directory_that_does_not_prove_itself_a_run() {
    let f = small_fixture();
    let force = |d: &Path| {
        run_fail(&["shear", f.to_str().unwrap(), "--out", d.to_str().unwrap(), "--steps", "1", "--force", "--quiet"])
    };
    // A user's folder with a run.toml (or a checkpoint.json) of their own beside files that bear
    // the names chargran writes: nothing is removed, and the refusal names what failed.
    let user = tmp("force-user");
    std::fs::create_dir_all(user.join("snapshots")).unwrap();
    for name in ["run.toml", "steps.csv", "final.xyz", "input.xyz", "checkpoint.json", "snapshots/step_000001.xyz"] {
        std::fs::write(user.join(name), format!("my own {name}\n")).unwrap();
    }
    let before = common::files_of(&user);
    let (code, err) = force(&user);
    assert!(code == EXIT_USAGE as i32 && err.contains(user.to_str().unwrap()) && err.contains("run.toml"), "{err}");
    assert!(common::files_of(&user) == before, "a refused --force changed the user's folder");
    std::fs::remove_file(user.join("run.toml")).unwrap();
    let before = common::files_of(&user);
    let (code, err) = force(&user);
    assert!(code == EXIT_USAGE as i32 && err.contains(user.to_str().unwrap()), "{err}");
    assert!(common::files_of(&user) == before, "a refused --force changed the user's folder");
    // A run directory whose files are not those its run wrote: the run.toml of another program
    // (provenance), a steps.csv that is not the one the checkpoint describes, a final.xyz that is
    // not the run's last state, a foreign snapshot.
    let run = short_run("force-proof-base");
    let cases: Vec<(&str, Box<dyn Fn(&Path)>, &str)> = vec![
        (
            "provenance",
            Box::new(|d: &Path| replace_in(&d.join("run.toml"), "program = \"chargran\"", "program = \"mine\"")),
            "provenance",
        ),
        ("steps", Box::new(|d: &Path| std::fs::write(d.join("steps.csv"), "my own table\n").unwrap()), "steps.csv"),
        ("final", Box::new(|d: &Path| std::fs::write(d.join("final.xyz"), "my own state\n").unwrap()), "final.xyz"),
        ("input", Box::new(|d: &Path| std::fs::write(d.join("input.xyz"), "my own input\n").unwrap()), "input.xyz"),
        (
            "snapshot",
            Box::new(|d: &Path| {
                std::fs::create_dir_all(d.join("snapshots")).unwrap();
                std::fs::write(d.join("snapshots/step_000001.xyz"), "mine\n").unwrap()
            }),
            "snapshots/step_000001.xyz",
        ),
        (
            "events",
            Box::new(|d: &Path| std::fs::write(d.join("events.json"), "{\"events\": []}").unwrap()),
            "events.json",
        ),
    ];
    for (tag, edit, needle) in cases {
        let d = tmp(&format!("force-proof-{tag}"));
        copy_dir(&run, &d);
        edit(&d);
        // The lock (chargran's, in a directory whose run.toml is) holds the PID of the last taker.
        let before = files(&d);
        let (code, err) = force(&d);
        assert!(code == EXIT_USAGE as i32 && err.contains(d.to_str().unwrap()) && err.contains(needle), "{tag}: {err}");
        assert!(files(&d) == before, "{tag}: a refused --force changed the directory");
        let _ = std::fs::remove_dir_all(&d);
    }
    // The run itself proves itself and is replaced.
    run_ok(&["shear", f.to_str().unwrap(), "--out", run.to_str().unwrap(), "--steps", "1", "--force", "--quiet"]);
    assert_eq!(std::fs::read_to_string(run.join("steps.csv")).unwrap().lines().count(), 3);
    let _ = std::fs::remove_dir_all(&run);
    let _ = std::fs::remove_dir_all(&user);
}

#[test]
fn an_edited_run_toml_of_an_unfinished_run_is_refused_on_resume() {
    // Other valid values: each would be taken up by the resume, the run then mixing settings.
    let base = killed_run("edited-settings-base");
    let cases = [
        ("tol = 0.0000000001", "tol = 0.000000001"),
        ("steps = 6", "steps = 8"),
        ("analyse_events = true", "analyse_events = false"),
        ("event_displacement = 0.02", "event_displacement = 0.03"),
        ("save_every = 0", "save_every = 2"),
        ("linear_algebra = \"dense\"", "linear_algebra = \"sparse\""),
        ("\"--quiet\"]", "\"--quiet\", \"--threads\", \"1\"]"),
    ];
    for (k, (from, to)) in cases.iter().enumerate() {
        let d = tmp(&format!("edited-settings-{k}"));
        copy_dir(&base, &d);
        replace_in(&d.join("run.toml"), from, to);
        let before = files(&d);
        let (code, err) = run_fail(&["shear", "--resume", d.to_str().unwrap(), "--quiet"]);
        assert!(
            code == EXIT_INPUT as i32 && err.contains(d.join("run.toml").to_str().unwrap()) && err.contains("edited"),
            "{from} → {to}: exit {code}: {err}"
        );
        assert!(before == files(&d), "{from} → {to}: a refused resume changed the run directory");
        let _ = std::fs::remove_dir_all(&d);
    }
    // Untouched, it resumes.
    run_ok(&["shear", "--resume", base.to_str().unwrap(), "--quiet"]);
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_run_killed_before_its_input_copy_resumes_from_the_recorded_input_or_refuses() {
    let (here, elsewhere) = (tmp("input-cwd-here"), tmp("input-cwd-elsewhere"));
    std::fs::create_dir_all(&here).unwrap();
    std::fs::create_dir_all(&elsewhere).unwrap();
    std::fs::copy(small_fixture(), here.join("in.xyz")).unwrap();
    let args = |d: &Path| -> Vec<String> {
        ["shear", "in.xyz", "--out", d.to_str().unwrap(), "--steps", "3", "--quiet"].map(String::from).to_vec()
    };
    let a = tmp("input-ref");
    let out = bin().current_dir(&here).args(args(&a)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Another state under the same relative name where the resume runs.
    std::fs::copy(a.join("final.xyz"), elsewhere.join("in.xyz")).unwrap();
    // Killed between run.toml and input.xyz (input.xyz removed after a kill just past it).
    let b = tmp("input-killed");
    common::kill_at_in(&here, &strs(&args(&b)), "initial_relaxation");
    std::fs::remove_file(b.join("input.xyz")).unwrap();
    let out =
        bin().current_dir(&elsewhere).args(["shear", "--resume", b.to_str().unwrap(), "--quiet"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_same_run(&a, &b);
    // The recorded input replaced by another state: refused, naming both files.
    let c = tmp("input-replaced");
    common::kill_at_in(&here, &strs(&args(&c)), "initial_relaxation");
    std::fs::remove_file(c.join("input.xyz")).unwrap();
    std::fs::copy(a.join("final.xyz"), here.join("in.xyz")).unwrap();
    let before = files(&c);
    let (code, err) = run_fail(&["shear", "--resume", c.to_str().unwrap(), "--quiet"]);
    assert!(code == EXIT_INPUT as i32, "exit {code}: {err}");
    assert!(
        err.contains(c.join("run.toml").to_str().unwrap()) && err.contains(here.join("in.xyz").to_str().unwrap()),
        "{err}"
    );
    assert!(before == files(&c), "a refused resume changed the run directory");
    // An edited input.xyz of a checkpointed run: refused.
    let d = killed_run("input-edited");
    let text = std::fs::read_to_string(d.join("input.xyz")).unwrap();
    let line = text.lines().nth(2).unwrap().to_string();
    let moved = line.replacen("A ", "A 1", 1);
    std::fs::write(d.join("input.xyz"), text.replacen(&line, &moved, 1)).unwrap();
    let (code, err) = run_fail(&["shear", "--resume", d.to_str().unwrap(), "--quiet"]);
    assert!(code == EXIT_INPUT as i32 && err.contains(d.join("input.xyz").to_str().unwrap()), "exit {code}: {err}");
    for x in [here, elsewhere, a, b, c, d] {
        let _ = std::fs::remove_dir_all(x);
    }
}

/// Shift particle 0 of the extended XYZ `text` by `dx` in x.
fn shifted(text: &str, dx: f64) -> String {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[2].split(' ').map(String::from).collect();
    cells[1] = format!("{:?}", cells[1].parse::<f64>().unwrap() + dx);
    lines[2] = cells.join(" ");
    lines.join("\n") + "\n"
}

#[test]
fn a_tampered_checkpoint_or_event_file_is_refused_naming_it() {
    // Killed after the checkpoint of step 130: one analysed event (step 127) in the checkpoint.
    let base = tmp("tampered-base");
    kill_at(&strs(&shear_args(&small_fixture(), &base)), "checkpoint:130");
    let cp: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(base.join("checkpoint.json")).unwrap()).unwrap();
    assert_eq!(cp["events"].as_array().unwrap().len(), 1);
    type Edit = Box<dyn Fn(&Path, &mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        ("onset", Box::new(|_, cp| cp["events"][0]["onset"] = serde_json::json!(0.5)), "key 'events[0].onset'"),
        (
            "exponent",
            Box::new(|_, cp| cp["events"][0]["exponent"] = serde_json::json!(7.0)),
            "key 'events[0].exponent'",
        ),
        (
            "bracket",
            Box::new(|_, cp| {
                let b = cp["events"][0]["bracket"].clone();
                cp["events"][0]["bracket"] = serde_json::json!([b[1], b[0]]);
            }),
            "key 'events[0].bracket'",
        ),
        ("no events", Box::new(|_, cp| cp["events"] = serde_json::json!([])), "key 'events'"),
        (
            "positions",
            Box::new(|_, cp| cp["current"] = serde_json::json!(shifted(cp["current"].as_str().unwrap(), 1e-3))),
            "key 'current'",
        ),
        (
            "missing u",
            Box::new(|d, _| std::fs::remove_file(d.join("events/event_000_u.npy")).unwrap()),
            "events/event_000_u.npy",
        ),
        (
            "corrupt psi",
            Box::new(|d, _| {
                let p = d.join("events/event_000_psi.npy");
                let bytes = std::fs::read(&p).unwrap();
                std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
            }),
            "events/event_000_psi.npy",
        ),
        (
            "missing state",
            Box::new(|d, _| std::fs::remove_file(d.join("events/event_000_state.xyz")).unwrap()),
            "events/event_000_state.xyz",
        ),
    ];
    for (tag, edit, needle) in cases {
        let d = tmp(&format!("tampered-{}", tag.replace(' ', "-")));
        copy_dir(&base, &d);
        let mut edited = cp.clone();
        edit(&d, &mut edited);
        if edited != cp {
            std::fs::write(d.join("checkpoint.json"), serde_json::to_string(&edited).unwrap()).unwrap();
        }
        let before = files(&d);
        let (code, err) = run_fail(&["shear", "--resume", d.to_str().unwrap(), "--quiet"]);
        let named = if edited != cp { err.contains("checkpoint.json") } else { true };
        assert!(code == EXIT_INPUT as i32 && named && err.contains(needle), "{tag}: exit {code}: {err}");
        assert!(before == files(&d), "{tag}: a refused resume changed the run directory");
        let _ = std::fs::remove_dir_all(&d);
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// Records the sub-stages and the progress of a ramp, in order.
#[derive(Default)]
struct Stages(std::sync::Mutex<Vec<(Option<u64>, String)>>);

impl chargran::observe::Observer for Stages {
    fn advanced(&self, done: u64, status: &str) {
        self.0.lock().unwrap().push((Some(done), status.to_string()));
    }
    fn stage(&self, status: &str) {
        self.0.lock().unwrap().push((None, status.to_string()));
    }
}

#[test]
fn an_event_analysis_reports_each_of_its_trials_as_a_sub_stage_of_its_step() {
    use chargran::control::Control;
    use chargran::protocols::ramp;
    // The small packing's shear to its first event (at step 127).
    let settings = ramp::default_settings(small_fixture(), Control::StrainXy, 0.0, 1e-4, 127);
    let d = tmp("stages");
    let seen = Stages::default();
    ramp::start(&settings, &d, false, &seen).unwrap();
    let seen = seen.0.into_inner().unwrap();
    let events: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("events.json")).unwrap()).unwrap();
    let event = &events["events"][0];
    let step = event["step"].as_u64().unwrap();
    let trials = event["trials"].as_array().unwrap().len();
    // The sub-stages come between the step before and the step of the event, trial 1, 2, … in
    // turn, one per trial that events.json records.
    let before = seen.iter().position(|(d, _)| *d == Some(step - 1)).expect("the step before");
    let at = seen.iter().position(|(d, _)| *d == Some(step)).expect("the event's step");
    assert!(seen[before + 1..at].iter().all(|(d, _)| d.is_none()), "a step between the two");
    let stages: Vec<&String> = seen[before + 1..at].iter().map(|(_, s)| s).collect();
    assert_eq!(stages.len(), trials, "{stages:#?}");
    for (j, s) in stages.iter().enumerate() {
        assert!(s.starts_with(&format!("event 1 (step {step}): analysis, trial {} (", j + 1)), "{s}");
    }
    assert!(stages[0].ends_with("(bracket)"), "{}", stages[0]);
    // No other step has sub-stages.
    assert_eq!(seen.iter().filter(|(d, _)| d.is_none()).count(), trials);
    let _ = std::fs::remove_dir_all(&d);
}
