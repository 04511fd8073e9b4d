//! The Slurm job array of a study (docs/studies.md, "Studies on Slurm"): one array task per unit, each
//! running `chargran study unit DIR --index $SLURM_ARRAY_TASK_ID`. Slurm schedules; nothing
//! here waits or polls. The script asks for a warning signal before the time limit
//! (`--signal=B:USR1@60`) and forwards it to the program, which checkpoints the unit's ramp and
//! exits with status 8; the script then requeues its task, which resumes from the checkpoint.

use super::expand::ResolvedStudy;
use crate::io::write_text;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Options of the job array.
#[derive(Debug, Clone, Default)]
pub(crate) struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (Slurm's format, e.g. 2:00:00).
    pub time: Option<String>,
    /// `--cpus-per-task` (also the unit's thread count).
    pub cpus_per_task: usize,
    /// `--mem` (e.g. 2G).
    pub mem: Option<String>,
    /// The most array tasks running at once (`%K`).
    pub max_running: Option<usize>,
    /// The program the tasks run (an absolute path).
    pub program: PathBuf,
}

/// The job array script's path in a study directory.
pub(crate) fn script_path(dir: &Path) -> PathBuf {
    dir.join("slurm").join("array.sbatch")
}

/// The file that records the submitted job's id.
pub(crate) fn job_id_path(dir: &Path) -> PathBuf {
    dir.join("slurm").join("job_id")
}

/// Quote a word for the shell.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// A `#SBATCH` value must be one word without quotes (sbatch reads these lines itself).
fn check_value(option: &str, v: &str) -> Result<()> {
    if v.is_empty() || v.chars().any(|c| c.is_whitespace() || c == '\'' || c == '"' || c == '#') {
        return Err(Error::InvalidArgument(format!("{option} '{v}': expected one word without spaces or quotes")));
    }
    Ok(())
}

/// The text of `DIR/slurm/array.sbatch` for the study in `dir` (an absolute path).
pub(crate) fn array_script(dir: &Path, study: &ResolvedStudy, opts: &SlurmOptions) -> Result<String> {
    let n = study.unit.len();
    if opts.cpus_per_task == 0 {
        return Err(Error::InvalidArgument("--cpus-per-task must be at least 1".into()));
    }
    let dir_s = dir.to_str().ok_or_else(|| Error::InvalidArgument(format!("--out {}: not UTF-8", dir.display())))?;
    if dir_s.chars().any(|c| c.is_whitespace() || c == '%') {
        return Err(Error::InvalidArgument(format!(
            "--out {dir_s}: Slurm's #SBATCH lines take no spaces or '%' in the log path"
        )));
    }
    let program =
        opts.program.to_str().ok_or_else(|| Error::InvalidArgument("the program's path is not UTF-8".into()))?;
    let mut s = String::new();
    s += "#!/bin/bash\n";
    s += &format!("# The job array of study {}: task I runs unit I (study.resolved.toml).\n", study.name);
    s += &format!("#SBATCH --job-name=chargran-{}\n", study.name);
    let limit = match opts.max_running {
        Some(0) => return Err(Error::InvalidArgument("--max-running must be at least 1".into())),
        Some(k) => format!("%{k}"),
        None => String::new(),
    };
    s += &format!("#SBATCH --array=0-{}{limit}\n", n.saturating_sub(1));
    s += &format!("#SBATCH --cpus-per-task={}\n", opts.cpus_per_task);
    s += "#SBATCH --ntasks=1\n";
    for (option, value) in [("--partition", &opts.partition), ("--time", &opts.time), ("--mem", &opts.mem)] {
        if let Some(v) = value {
            check_value(option, v)?;
            s += &format!("#SBATCH {option}={v}\n");
        }
    }
    s += &format!("#SBATCH --output={dir_s}/slurm/logs/unit-%a.log\n");
    s += "#SBATCH --open-mode=append\n";
    // A warning 60 s before the time limit, to the batch shell (B:), which forwards it.
    s += "#SBATCH --signal=B:USR1@60\n";
    s += "#SBATCH --requeue\n";
    s += "\n";
    s += &format!("program={}\n", quote(program));
    s += &format!("study={}\n", quote(dir_s));
    s += "# The program checkpoints its unit and exits with status 8 on SIGUSR1 or SIGTERM.\n";
    s += "\"$program\" --threads \"${SLURM_CPUS_PER_TASK:-1}\" study unit \"$study\" --index \"$SLURM_ARRAY_TASK_ID\" &\n";
    s += "pid=$!\n";
    s += "trap 'kill -USR1 \"$pid\" 2>/dev/null' USR1 TERM\n";
    s += "# wait returns early when a trapped signal arrives: wait until the program has exited.\n";
    s += "while :; do\n  wait \"$pid\"\n  rc=$?\n  kill -0 \"$pid\" 2>/dev/null || break\ndone\n";
    s += "if [ \"$rc\" -eq 8 ]; then\n";
    s += "  # Stopped at a checkpoint (the time limit is near): run again later, from there.\n";
    s += "  scontrol requeue \"${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}\"\n";
    s += "fi\n";
    s += "exit \"$rc\"\n";
    Ok(s)
}

/// Write the job array script of the study in `dir`; returns its path.
pub(crate) fn write_array_script(dir: &Path, study: &ResolvedStudy, opts: &SlurmOptions) -> Result<PathBuf> {
    let text = array_script(dir, study, opts)?;
    std::fs::create_dir_all(dir.join("slurm").join("logs")).map_err(|e| Error::io(dir, e))?;
    let path = script_path(dir);
    write_text(&path, &text)?;
    Ok(path)
}

/// Submit the job array with `sbatch` and record its id in `DIR/slurm/job_id`.
pub(crate) fn submit(dir: &Path) -> Result<String> {
    let script = script_path(dir);
    let out = std::process::Command::new("sbatch")
        .arg("--parsable")
        .arg(&script)
        .output()
        .map_err(|e| Error::io("sbatch", e))?;
    if !out.status.success() {
        return Err(Error::InvalidArgument(format!(
            "sbatch {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    // --parsable prints "ID" or "ID;CLUSTER".
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(Error::InvalidArgument(format!("sbatch printed '{}', not a job id", text.trim())));
    }
    write_text(&job_id_path(dir), &format!("{id}\n"))?;
    Ok(id)
}

/// The Slurm states of the recorded job's array tasks (task index → state), where a job id is
/// recorded and `squeue` answers; tasks that have left the queue are absent.
pub(crate) fn squeue_states(dir: &Path) -> Option<std::collections::HashMap<usize, String>> {
    let id = std::fs::read_to_string(job_id_path(dir)).ok()?;
    let id = id.trim();
    let out = std::process::Command::new("squeue").args(["-h", "-r", "-j", id, "-o", "%i %T"]).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let mut states = std::collections::HashMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let mut parts = line.split_whitespace();
        let (Some(task), Some(state)) = (parts.next(), parts.next()) else { continue };
        if let Some(index) = task.rsplit('_').next().and_then(|i| i.parse().ok()) {
            states.insert(index, state.to_string());
        }
    }
    Some(states)
}
