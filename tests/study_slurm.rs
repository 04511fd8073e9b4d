//! A study on a real Slurm cluster (docs/studies.md, "Studies on Slurm"): `study slurm --submit` runs a
//! 4-unit study as a job array, and each unit's files are byte-identical to `study run`'s; an
//! array task signalled as at its time limit checkpoints, requeues itself and completes from
//! its checkpoint with the same bytes.
//!
//! Skipped, with a message, where no Slurm cluster answers (`sinfo` fails); CI starts one
//! (`.ci/slurm-up.sh`) and sets CHARGRAN_REQUIRE_SLURM=1, under which a missing cluster fails.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_chargran"))
}

/// Whether a cluster answers; panics where one is required and none does.
fn slurm_reachable() -> bool {
    let ok = Command::new("sinfo").arg("-h").output().map(|o| o.status.success()).unwrap_or(false)
        && Command::new("sbatch").arg("--version").output().map(|o| o.status.success()).unwrap_or(false);
    if !ok {
        assert!(
            std::env::var("CHARGRAN_REQUIRE_SLURM").as_deref() != Ok("1"),
            "CHARGRAN_REQUIRE_SLURM=1 but no Slurm cluster answers (sinfo/sbatch): start one with .ci/slurm-up.sh"
        );
        eprintln!("skipped: no Slurm cluster answers here (sinfo/sbatch); .ci/slurm-up.sh starts a one-node cluster");
    }
    ok
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("chargran-slurm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(cmd: &mut Command) -> String {
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{:?}: {}", cmd, String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The job's array tasks still in the queue (their states).
fn queued(job: &str) -> Vec<String> {
    let o = run(Command::new("squeue").args(["-h", "-r", "-j", job, "-o", "%i %T"]));
    o.lines().map(str::to_string).collect()
}

fn wait_until(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn submit(file: &Path, out: &Path) -> String {
    submit_with(file, out, &[])
}

/// `study slurm --submit` with the options `extra`: the job id.
fn submit_with(file: &Path, out: &Path, extra: &[&str]) -> String {
    run(Command::new(bin())
        .args(["study", "slurm"])
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(["--submit", "--cpus-per-task", "1", "--time", "30:00"])
        .args(extra));
    std::fs::read_to_string(out.join("slurm/job_id")).unwrap().trim().to_string()
}

fn study_run(file: &Path, out: &Path) {
    run(Command::new(bin())
        .args(["--threads", "1", "study", "run"])
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(["--jobs", "2", "--quiet"]));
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

fn assert_same_tree(a: &Path, b: &Path) {
    let (ta, tb) = (tree(a), tree(b));
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>(), "{} vs {}", a.display(), b.display());
    for (k, v) in &ta {
        assert!(tb[k] == *v, "{} differs between {} and {}", k.display(), a.display(), b.display());
    }
}

const STUDY: &str = r#"version = 1
name = "slurm-tiny"

[packing]
n = 200
rc = 6
seeds = [1, 2]
kn = [1e4, 2e4]

[[protocol]]
kind = "field"
to = 0.2
step = 0.1

[[protocol]]
kind = "shear"
to = 0.002
step = 1e-3

[analysis]
moduli_at = [0.001]
"#;

#[test]
fn a_job_array_gives_the_units_of_study_run_byte_for_byte() {
    if !slurm_reachable() {
        return;
    }
    let d = scratch("array");
    let file = d.join("study.toml");
    std::fs::write(&file, STUDY).unwrap();
    let on_slurm = d.join("slurm");
    // The options a cluster's users pass, which the real sbatch accepts: an account, a QOS, a
    // setup line, an sbatch option passed through, the warning's lead.
    let job = submit_with(
        &file,
        &on_slurm,
        &[
            "--account",
            "chargran-ci",
            "--qos",
            "normal",
            "--setup",
            "echo \"setup line ran in task $SLURM_ARRAY_TASK_ID\"",
            "--sbatch-option=--comment=chargran-test",
            "--signal-lead",
            "120",
        ],
    );
    let script = std::fs::read_to_string(on_slurm.join("slurm/array.sbatch")).unwrap();
    for line in [
        "#SBATCH --array=0-3\n",
        "#SBATCH --account=chargran-ci\n",
        "#SBATCH --qos=normal\n",
        "#SBATCH --comment=chargran-test\n",
        "#SBATCH --signal=B:USR1@120\n",
        "\necho \"setup line ran in task $SLURM_ARRAY_TASK_ID\"\n",
    ] {
        assert!(script.contains(line), "{line:?} not in\n{script}");
    }
    // Slurm holds the job with them.
    let shown = run(Command::new("scontrol").args(["show", "job", &job]));
    assert!(shown.contains("Account=chargran-ci") && shown.contains("Comment=chargran-test"), "{shown}");
    wait_until("the job array", Duration::from_secs(900), || queued(&job).is_empty());
    for i in 0..4 {
        let log = std::fs::read_to_string(on_slurm.join(format!("slurm/logs/unit-{i}.log"))).unwrap();
        assert!(log.contains(&format!("setup line ran in task {i}\n")), "{log}");
    }
    let status = run(Command::new(bin()).args(["study", "status"]).arg(&on_slurm));
    assert!(status.contains("4 units: 4 done"), "{status}");

    let local = d.join("local");
    study_run(&file, &local);
    assert_same_tree(&on_slurm.join("units"), &local.join("units"));
    assert_same_tree(&on_slurm.join("packings"), &local.join("packings"));
    for dir in [&on_slurm, &local] {
        run(Command::new(bin()).args(["study", "collect"]).arg(dir));
    }
    assert_same_tree(&on_slurm.join("summary"), &local.join("summary"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_task_signalled_before_its_time_limit_requeues_and_completes_from_its_checkpoint() {
    if !slurm_reachable() {
        return;
    }
    let d = scratch("requeue");
    let file = d.join("study.toml");
    // One unit of 500 short steps: long enough to signal it mid-ramp.
    std::fs::write(
        &file,
        "version = 1\nname = \"slurm-requeue\"\n[packing]\nn = 200\nrc = 6\nseeds = [5]\n\
         [[protocol]]\nkind = \"field\"\nto = 10\nstep = 0.02\n[analysis]\nevents = false\n",
    )
    .unwrap();
    let on_slurm = d.join("slurm");
    let job = submit(&file, &on_slurm);
    let ramp = || std::fs::read_dir(on_slurm.join("units")).unwrap().next().unwrap().unwrap().path().join("1-field");
    wait_until("the ramp's first checkpoints", Duration::from_secs(600), || {
        on_slurm.join("units").is_dir()
            && std::fs::read_dir(on_slurm.join("units")).unwrap().next().is_some()
            && std::fs::read_to_string(ramp().join("steps.csv")).map(|s| s.lines().count() > 20).unwrap_or(false)
    });
    // What Slurm sends before the time limit (--signal=B:USR1@60), sent now.
    run(Command::new("scancel").args(["--signal=USR1", "--batch", &format!("{job}_0")]));
    let log = on_slurm.join("slurm/logs/unit-0.log");
    wait_until("the task to stop", Duration::from_secs(120), || {
        std::fs::read_to_string(&log).is_ok_and(|s| s.contains("stopped on request"))
    });
    assert!(!ramp().join("final.xyz").exists(), "the ramp finished before the signal");
    // Requeued (Slurm holds a requeued job for a while: release it now). Not in the same second
    // as the requeue: slurmd revokes the first run's credential when it ends and refuses a
    // credential issued within that second ("Job credential revoked", and the task is lost).
    // Slurm's own hold avoids that; starting the task at once must leave the second to pass.
    wait_until("the requeue", Duration::from_secs(120), || queued(&job).iter().any(|l| l.contains("PENDING")));
    std::thread::sleep(Duration::from_secs(3));
    run(Command::new("scontrol").args(["update", &format!("JobId={job}_0"), "StartTime=now"]));
    let outcome = ramp().parent().unwrap().join("outcome.json");
    wait_until("the requeued task", Duration::from_secs(600), || outcome.exists());
    wait_until("the job to leave the queue", Duration::from_secs(120), || queued(&job).is_empty());
    let log_text = std::fs::read_to_string(&log).unwrap();
    assert!(log_text.contains("finished"), "{log_text}");
    // Requeued once within the cap, and counted by Slurm when it ran again.
    assert!(log_text.contains("restart 0\n") && log_text.contains("restart 1\n"), "{log_text}");
    assert!(log_text.contains("requeued (requeue 1 of at most 10)"), "{log_text}");

    let local = d.join("local");
    study_run(&file, &local);
    assert_same_tree(&on_slurm.join("units"), &local.join("units"));
    let _ = std::fs::remove_dir_all(&d);
}

/// The study of one unit whose field ramp of 500 short steps is long enough to signal mid-ramp.
const LONG_UNIT: &str = "version = 1\nname = \"slurm-cap\"\n[packing]\nn = 200\nrc = 6\nseeds = [5]\n\
    [[protocol]]\nkind = \"field\"\nto = 10\nstep = 0.02\n[analysis]\nevents = false\n";

#[test]
fn a_task_at_its_requeue_cap_ends_resumable_and_says_so() {
    if !slurm_reachable() {
        return;
    }
    let d = scratch("cap");
    let file = d.join("study.toml");
    std::fs::write(&file, LONG_UNIT).unwrap();
    let on_slurm = d.join("slurm");
    let job = submit_with(&file, &on_slurm, &["--max-requeues", "0"]);
    let unit = || std::fs::read_dir(on_slurm.join("units")).unwrap().next().unwrap().unwrap().path();
    wait_until("the ramp's first checkpoints", Duration::from_secs(600), || {
        on_slurm.join("units").is_dir()
            && std::fs::read_dir(on_slurm.join("units")).unwrap().next().is_some()
            && std::fs::read_to_string(unit().join("1-field/steps.csv"))
                .map(|s| s.lines().count() > 20)
                .unwrap_or(false)
    });
    run(Command::new("scancel").args(["--signal=USR1", "--batch", &format!("{job}_0")]));
    let log = on_slurm.join("slurm/logs/unit-0.log");
    wait_until("the task to end at its cap", Duration::from_secs(120), || {
        std::fs::read_to_string(&log).is_ok_and(|s| s.contains("not requeued"))
    });
    wait_until("the job to leave the queue", Duration::from_secs(120), || queued(&job).is_empty());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("0 requeues reached the cap (--max-requeues 0)") && text.contains("study unit"), "{text}");
    assert!(!unit().join("1-field/final.xyz").exists(), "the ramp finished before the signal");
    // Resumable from its checkpoint, as the log says: the unit run here completes it, to the
    // bytes of a study run without interruption.
    run(Command::new(bin()).args(["--threads", "1", "study", "unit"]).arg(&on_slurm).args(["--index", "0"]));
    let local = d.join("local");
    study_run(&file, &local);
    assert_same_tree(&on_slurm.join("units"), &local.join("units"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_submission_sbatch_refuses_exits_10_with_what_sbatch_said() {
    if !slurm_reachable() {
        return;
    }
    let d = scratch("refused");
    let file = d.join("study.toml");
    std::fs::write(&file, STUDY).unwrap();
    for (option, value, said) in [
        ("--partition", "nosuch", "Invalid partition name specified"),
        ("--constraint", "nosuchfeature", "Invalid feature specification"),
    ] {
        let out = d.join(option.trim_start_matches('-'));
        let o = Command::new(bin())
            .args(["study", "slurm"])
            .arg(&file)
            .arg("--out")
            .arg(&out)
            .args(["--submit", option, value])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(chargran::error::EXIT_SUBMISSION_REFUSED as i32), "{err}");
        assert!(err.contains("sbatch refused") && err.contains(said) && err.contains("nothing was submitted"), "{err}");
        assert!(!err.contains("invalid argument"), "{err}");
        assert!(!out.join("slurm/job_id").exists());
        assert!(std::fs::read_to_string(out.join("slurm/array.sbatch"))
            .unwrap()
            .contains(&format!("{option}={value}")));
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `study slurm` with `args` after the study file: exit code, stdout, stderr.
fn study_slurm(file: &Path, out: &Path, args: &[&str]) -> (i32, String, String) {
    let o = Command::new(bin()).args(["study", "slurm"]).arg(file).arg("--out").arg(out).args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn time_limits_are_checked_against_slurms_formats_before_anything_is_written() {
    // No cluster needed: nothing is submitted.
    let d = scratch("time");
    let file = d.join("study.toml");
    std::fs::write(&file, STUDY).unwrap();
    let out = d.join("out");
    for bad in ["1:2:3:4", "2-", "-5", "abc", "1-2:3:4:5", "4h", ""] {
        let (code, _, err) = study_slurm(&file, &out, &["--time", bad]);
        assert_eq!(code, 2, "--time {bad:?}: {err}");
        assert!(err.contains(&format!("--time '{bad}'")) && err.contains("MM:SS, HH:MM:SS, D-HH"), "{err}");
        assert!(!out.exists(), "--time {bad:?} created the study directory");
    }
    // A warning before the task starts: the lead within the limit.
    let (code, _, err) = study_slurm(&file, &out, &["--time", "5", "--signal-lead", "300"]);
    assert!(code == 2 && err.contains("--signal-lead 300") && err.contains("300 s"), "{err}");
    let (code, _, err) = study_slurm(&file, &out, &["--signal-lead", "0"]);
    assert!(code == 2 && err.contains("--signal-lead 0"), "{err}");
    assert!(!out.exists());
    // Each of Slurm's formats is written as given (the real sbatch's parse of them is in the
    // tests above, with --time 30:00; sbatch refuses 1:2:3:4).
    for good in ["30", "30:00", "4:00:00", "2-12", "2-12:30", "2-12:30:15", "infinite"] {
        let (code, _, err) = study_slurm(&file, &out, &["--time", good]);
        assert_eq!(code, 0, "--time {good}: {err}");
        let script = std::fs::read_to_string(out.join("slurm/array.sbatch")).unwrap();
        assert!(script.contains(&format!("#SBATCH --time={good}\n")), "{script}");
        // The defaults: a warning 300 s ahead, at most 10 requeues.
        assert!(script.contains("#SBATCH --signal=B:USR1@300\n") && script.contains("max_requeues=10\n"), "{script}");
    }
    let _ = std::fs::remove_dir_all(&d);
}
