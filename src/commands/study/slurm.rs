//! `chargran study slurm STUDY.toml --out DIR [--submit]`: a Slurm job array of a study's units.

use crate::study::{self, slurm as slurm_script, slurm::SlurmOptions};
use crate::{Error, Result};
use std::path::PathBuf;

/// Write DIR/slurm/array.sbatch, a job array with one task per unit; --submit calls sbatch.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct SlurmArgs {
    /// The study file (TOML).
    pub study: PathBuf,
    /// The study directory (on a file system the compute nodes share).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Submit the array with sbatch and record the job id in DIR/slurm/job_id.
    #[arg(long)]
    pub submit: bool,
    /// Slurm partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit of a task, in one of Slurm's formats: MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM,
    /// D-HH:MM:SS (e.g. 4:00:00).
    #[arg(long, allow_hyphen_values = true)]
    pub time: Option<String>,
    /// CPUs (and threads) per task.
    #[arg(long = "cpus-per-task", default_value_t = 1)]
    pub cpus_per_task: usize,
    /// Memory per task (e.g. 2G).
    #[arg(long)]
    pub mem: Option<String>,
    /// Most tasks running at once (the array's %K).
    #[arg(long = "max-running")]
    pub max_running: Option<usize>,
    /// Account charged for the tasks.
    #[arg(long)]
    pub account: Option<String>,
    /// Quality of service of the tasks.
    #[arg(long)]
    pub qos: Option<String>,
    /// Node features the tasks need (Slurm's --constraint, e.g. intel&ib; no spaces).
    #[arg(long)]
    pub constraint: Option<String>,
    /// A shell line run before the program in each task, e.g. 'module load gcc' (repeatable,
    /// run in order).
    #[arg(long, value_name = "LINE")]
    pub setup: Vec<String>,
    /// A further sbatch option written as it is into the script's #SBATCH lines, e.g.
    /// --sbatch-option=--mail-type=END (repeatable).
    #[arg(long = "sbatch-option", value_name = "OPTION", allow_hyphen_values = true)]
    pub sbatch_option: Vec<String>,
    /// Seconds between Slurm's warning signal and the time limit: the task stops at its next
    /// checkpoint, after the step and event analysis under way (an N = 2000 analysis took 144 s).
    #[arg(long = "signal-lead", value_name = "S", default_value_t = slurm_script::DEFAULT_SIGNAL_LEAD_S)]
    pub signal_lead: u32,
    /// Most times a task stopped at its time limit is requeued; past it the task ends and its
    /// unit stays resumable from its checkpoint (the log says so).
    #[arg(long = "max-requeues", value_name = "K", default_value_t = slurm_script::DEFAULT_MAX_REQUEUES)]
    pub max_requeues: u32,
    /// Accept an edited study file: add its new units, keep the finished ones.
    #[arg(long)]
    pub allow_changed: bool,
}

/// Run `study slurm`; returns what it prints.
pub(crate) fn run(cmd: &SlurmArgs) -> Result<String> {
    let options = SlurmOptions {
        partition: cmd.partition.clone(),
        time: cmd.time.clone(),
        cpus_per_task: cmd.cpus_per_task,
        mem: cmd.mem.clone(),
        max_running: cmd.max_running,
        account: cmd.account.clone(),
        qos: cmd.qos.clone(),
        constraint: cmd.constraint.clone(),
        sbatch_options: cmd.sbatch_option.clone(),
        setup: cmd.setup.clone(),
        signal_lead_s: cmd.signal_lead,
        max_requeues: cmd.max_requeues,
        program: std::env::current_exe().map_err(|e| Error::io("the program's path", e))?,
    };
    // The options are checked before the study directory is opened (created).
    slurm_script::check_options(&options)?;
    let file = study::read_study(&cmd.study)?;
    let resolved = study::open_study(&file, &cmd.out, cmd.allow_changed)?;
    let dir = std::fs::canonicalize(&cmd.out).map_err(|e| Error::io(&cmd.out, e))?;
    let script = slurm_script::write_array_script(&dir, &resolved, &options)?;
    let mut out = format!("wrote {} ({} array tasks)\n", script.display(), resolved.unit.len());
    if cmd.submit {
        let id = slurm_script::submit(&dir)?;
        out += &format!("submitted job {id} (recorded in {})\n", slurm_script::job_id_path(&dir).display());
    } else {
        out += &format!("submit it with: sbatch {}\n", script.display());
    }
    Ok(out)
}
