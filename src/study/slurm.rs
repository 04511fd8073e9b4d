//! The Slurm job array of a study (docs/studies.md, "Studies on Slurm"): one array task per unit, each
//! running `chargran study unit DIR --index $SLURM_ARRAY_TASK_ID`. Slurm schedules; nothing
//! here waits or polls. The script asks for a warning signal before the time limit
//! (`--signal=B:USR1@LEAD`, [`DEFAULT_SIGNAL_LEAD_S`] by default) and forwards it to the
//! program, which checkpoints the unit's ramp and exits with status 8; the script then requeues
//! its task, which resumes from the checkpoint, up to a cap of requeues
//! ([`DEFAULT_MAX_REQUEUES`]): past it the task ends, its unit resumable from its checkpoint.

use super::expand::ResolvedStudy;
use crate::io::write_text;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Seconds between Slurm's warning signal and the time limit, by default. The program stops at
/// its next checkpoint, after the step (and the event analysis) under way: an N = 2000 event
/// analysis took 144 s (docs/large-systems.md, "Large systems"), so 300 s leaves that and a few steps of
/// margin, at the cost of 5 min of each task's time limit.
pub(crate) const DEFAULT_SIGNAL_LEAD_S: u32 = 300;

/// Requeues of an array task at its time limit, by default: a unit that needs more than 10
/// task time limits is better given a longer `--time` than requeued on.
pub(crate) const DEFAULT_MAX_REQUEUES: u32 = 10;

/// The longest lead Slurm's `--signal` takes [s].
const MAX_SIGNAL_LEAD_S: u32 = 65535;

/// Options of the job array.
#[derive(Debug, Clone, Default)]
pub(crate) struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (one of Slurm's formats, [`time_limit_s`]).
    pub time: Option<String>,
    /// `--cpus-per-task` (also the unit's thread count).
    pub cpus_per_task: usize,
    /// `--mem` (e.g. 2G).
    pub mem: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// `--qos`.
    pub qos: Option<String>,
    /// `--constraint` (node features).
    pub constraint: Option<String>,
    /// Further `#SBATCH` options, passed through as they are (e.g. `--mail-type=END`).
    pub sbatch_options: Vec<String>,
    /// Shell lines run before the program (e.g. `module load …`).
    pub setup: Vec<String>,
    /// Seconds between the warning signal and the time limit.
    pub signal_lead_s: u32,
    /// Most requeues of a task stopped at its time limit.
    pub max_requeues: u32,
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

/// The seconds of a time limit in one of Slurm's formats (MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM,
/// D-HH:MM:SS), `None` for no limit (`infinite`, `unlimited`, 0); an error naming the formats otherwise.
pub(crate) fn time_limit_s(t: &str) -> Result<Option<u64>> {
    if t.eq_ignore_ascii_case("infinite") || t.eq_ignore_ascii_case("unlimited") {
        return Ok(None);
    }
    let refused = || {
        Error::InvalidArgument(format!(
            "--time '{t}': not one of Slurm's time formats MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM, D-HH:MM:SS (e.g. \
             30, 4:00:00, 2-12)"
        ))
    };
    let number = |s: &str| -> Result<u64> {
        if s.is_empty() || s.len() > 6 || !s.chars().all(|c| c.is_ascii_digit()) {
            return Err(refused());
        }
        s.parse().map_err(|_| refused())
    };
    let (days, rest) = match t.split_once('-') {
        Some((d, rest)) => (Some(number(d)?), rest),
        None => (None, t),
    };
    let parts = rest.split(':').map(number).collect::<Result<Vec<u64>>>()?;
    let s = match (days, parts.as_slice()) {
        (None, [m]) => m * 60,
        (None, [m, s]) => m * 60 + s,
        (None, [h, m, s]) => h * 3600 + m * 60 + s,
        (Some(d), [h]) => d * 86400 + h * 3600,
        (Some(d), [h, m]) => d * 86400 + h * 3600 + m * 60,
        (Some(d), [h, m, s]) => d * 86400 + h * 3600 + m * 60 + s,
        _ => return Err(refused()),
    };
    // Slurm reads a limit of 0 as no limit.
    Ok((s > 0).then_some(s))
}

/// The `#SBATCH` lines of the options given (`--partition`, `--time`, … and those passed
/// through), each checked.
fn option_lines(opts: &SlurmOptions) -> Result<String> {
    let mut s = String::new();
    let named = [
        ("--partition", &opts.partition),
        ("--time", &opts.time),
        ("--mem", &opts.mem),
        ("--account", &opts.account),
        ("--qos", &opts.qos),
        ("--constraint", &opts.constraint),
    ];
    for (option, value) in named {
        if let Some(v) = value {
            check_value(option, v)?;
            s += &format!("#SBATCH {option}={v}\n");
        }
    }
    if let Some(limit) = opts.time.as_deref().map(time_limit_s).transpose()?.flatten() {
        if u64::from(opts.signal_lead_s) >= limit {
            return Err(Error::InvalidArgument(format!(
                "--signal-lead {} s: the warning would come before the task starts (--time {} is {limit} s)",
                opts.signal_lead_s,
                opts.time.as_deref().unwrap_or_default()
            )));
        }
    }
    for o in &opts.sbatch_options {
        if !o.starts_with('-') || o.chars().any(|c| c == '\n' || c == '\r') {
            return Err(Error::InvalidArgument(format!(
                "--sbatch-option '{o}': expected one sbatch option on one line, as `--name=value` (e.g. \
                 --sbatch-option=--mail-type=END)"
            )));
        }
        s += &format!("#SBATCH {o}\n");
    }
    Ok(s)
}

/// The shell part of the script: the setup lines, the program in the background with the
/// warning forwarded to it, and the requeue (within the cap) of a task it stopped.
fn body(dir_s: &str, program: &str, opts: &SlurmOptions) -> String {
    let mut s = String::new();
    s += &format!("program={}\n", quote(program));
    s += &format!("study={}\n", quote(dir_s));
    s += &format!("max_requeues={}\n", opts.max_requeues);
    s += "restarts=\"${SLURM_RESTART_COUNT:-0}\"\n";
    s += "echo \"chargran: task $SLURM_ARRAY_TASK_ID of job $SLURM_ARRAY_JOB_ID, restart $restarts\"\n";
    if !opts.setup.is_empty() {
        s += "# The environment the program needs (--setup).\n";
    }
    for line in &opts.setup {
        s += line;
        s += "\n";
    }
    s += "# The program checkpoints its unit and exits with status 8 on SIGUSR1 or SIGTERM.\n";
    s += "\"$program\" --threads \"${SLURM_CPUS_PER_TASK:-1}\" study unit \"$study\" --index \"$SLURM_ARRAY_TASK_ID\" &\n";
    s += "pid=$!\n";
    s += "trap 'kill -USR1 \"$pid\" 2>/dev/null' USR1 TERM\n";
    s += "# wait returns early when a trapped signal arrives: wait until the program has exited.\n";
    s += "while :; do\n  wait \"$pid\"\n  rc=$?\n  kill -0 \"$pid\" 2>/dev/null || break\ndone\n";
    s += "if [ \"$rc\" -eq 8 ]; then\n";
    s += "  # Stopped at a checkpoint (the time limit is near): run again later, from there.\n";
    s += "  if [ \"$restarts\" -lt \"$max_requeues\" ]; then\n";
    s += "    echo \"chargran: requeued (requeue $((restarts + 1)) of at most $max_requeues)\"\n";
    s += "    scontrol requeue \"${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}\"\n";
    s += "  else\n";
    s += "    echo \"chargran: not requeued: $restarts requeues reached the cap (--max-requeues $max_requeues);\" \\\n";
    s += "      \"the unit is resumable from its checkpoint: submit the array again, or run\" \\\n";
    s += "      \"chargran study unit $study --index $SLURM_ARRAY_TASK_ID\"\n";
    s += "  fi\n";
    s += "fi\n";
    s += "exit \"$rc\"\n";
    s
}

/// Check the options of the job array, each error naming its option: what the script's lines
/// are made of (one word per `#SBATCH` value, one line per setup line), `--time` in Slurm's
/// formats, and a warning that comes within the time limit.
pub(crate) fn check_options(opts: &SlurmOptions) -> Result<()> {
    if opts.cpus_per_task == 0 {
        return Err(Error::InvalidArgument("--cpus-per-task must be at least 1".into()));
    }
    if opts.max_running == Some(0) {
        return Err(Error::InvalidArgument("--max-running must be at least 1".into()));
    }
    if !(1..=MAX_SIGNAL_LEAD_S).contains(&opts.signal_lead_s) {
        return Err(Error::InvalidArgument(format!(
            "--signal-lead {}: between 1 and {MAX_SIGNAL_LEAD_S} s (Slurm's --signal)",
            opts.signal_lead_s
        )));
    }
    if let Some(line) = opts.setup.iter().find(|l| l.chars().any(|c| c == '\n' || c == '\r')) {
        return Err(Error::InvalidArgument(format!("--setup '{line}': one shell line each (repeat --setup)")));
    }
    // The time limit's format before the generic check of its characters, for its own message.
    opts.time.as_deref().map(time_limit_s).transpose()?;
    option_lines(opts).map(drop)
}

/// The text of `DIR/slurm/array.sbatch` for the study in `dir` (an absolute path).
pub(crate) fn array_script(dir: &Path, study: &ResolvedStudy, opts: &SlurmOptions) -> Result<String> {
    let n = study.unit.len();
    check_options(opts)?;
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
    let limit = opts.max_running.map(|k| format!("%{k}")).unwrap_or_default();
    s += &format!("#SBATCH --array=0-{}{limit}\n", n.saturating_sub(1));
    s += &format!("#SBATCH --cpus-per-task={}\n", opts.cpus_per_task);
    s += "#SBATCH --ntasks=1\n";
    s += &option_lines(opts)?;
    s += &format!("#SBATCH --output={dir_s}/slurm/logs/unit-%a.log\n");
    s += "#SBATCH --open-mode=append\n";
    // The warning before the time limit, to the batch shell (B:), which forwards it.
    s += &format!("#SBATCH --signal=B:USR1@{}\n", opts.signal_lead_s);
    s += "#SBATCH --requeue\n";
    s += "\n";
    s += &body(dir_s, program, opts);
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
    let out = std::process::Command::new("sbatch").arg("--parsable").arg(&script).output().map_err(|e| {
        Error::submission_refused(
            "sbatch",
            format!(
                "could not run sbatch ({e}): is Slurm installed here, and sbatch on the PATH? {}",
                script.display()
            ),
        )
    })?;
    if !out.status.success() {
        let status = out.status.code().map_or("a signal".to_string(), |c| format!("exit status {c}"));
        return Err(Error::submission_refused(
            "sbatch",
            format!(
                "sbatch refused {} ({status}); nothing was submitted. sbatch said: {}",
                script.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        ));
    }
    // --parsable prints "ID" or "ID;CLUSTER".
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(Error::submission_refused("sbatch", format!("sbatch printed '{}', not a job id", text.trim())));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slurms_time_formats_are_read_as_slurm_reads_them() {
        let (m, h, d) = (60, 3600, 86400);
        for (t, s) in [
            ("30", Some(30 * m)),
            ("30:15", Some(30 * m + 15)),
            ("4:00:00", Some(4 * h)),
            ("2-12", Some(2 * d + 12 * h)),
            ("2-12:30", Some(2 * d + 12 * h + 30 * m)),
            ("2-12:30:15", Some(2 * d + 12 * h + 30 * m + 15)),
            ("0", None),
            ("UNLIMITED", None),
            ("infinite", None),
        ] {
            assert_eq!(time_limit_s(t).unwrap(), s, "{t}");
        }
        for t in ["", "1:2:3:4", "2-", "-3", "1-2:3:4:5", "4h", "1.5", "1::2", "9999999"] {
            let e = time_limit_s(t).unwrap_err().to_string();
            assert!(e.contains(&format!("--time '{t}'")) && e.contains("D-HH:MM:SS"), "{e}");
        }
    }
}
