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
    run(Command::new(bin()).args(["study", "slurm"]).arg(file).arg("--out").arg(out).args([
        "--submit",
        "--cpus-per-task",
        "1",
        "--time",
        "30:00",
    ]));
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
    let job = submit(&file, &on_slurm);
    let script = std::fs::read_to_string(on_slurm.join("slurm/array.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-3\n") && script.contains("--signal=B:USR1@60"), "{script}");
    wait_until("the job array", Duration::from_secs(900), || queued(&job).is_empty());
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

    let local = d.join("local");
    study_run(&file, &local);
    assert_same_tree(&on_slurm.join("units"), &local.join("units"));
    let _ = std::fs::remove_dir_all(&d);
}
