//! `chargran prepare [--n 1000] [--phi 0.9] [--seed S] [--l-in 50·√(N/1000)] -o OUT.xyz [--picture OUT.png]`:
//! the paper's preparation protocol (see `protocols::prepare`).

use crate::io::write_extxyz;
use crate::protocols::prepare::{prepare, PrepareOptions};
use crate::report::picture::write_configuration_picture;
use crate::Result;
use std::io::IsTerminal;
use std::path::PathBuf;

/// Options of the `prepare` command.
#[derive(Debug, Clone)]
pub struct PrepareCommand {
    /// Protocol settings.
    pub options: PrepareOptions,
    /// Output configuration.
    pub output: PathBuf,
    /// Picture (PNG or SVG); default: OUT with extension .png.
    pub picture: Option<PathBuf>,
    /// Write no picture.
    pub no_picture: bool,
    /// JSON summary on stdout.
    pub json: bool,
    /// No progress bar.
    pub quiet: bool,
}

/// Run `prepare`.
pub fn run(cmd: &PrepareCommand) -> Result<String> {
    crate::protocols::prepare::validate(&cmd.options)?;
    let picture = (!cmd.no_picture).then(|| cmd.picture.clone().unwrap_or_else(|| cmd.output.with_extension("png")));
    crate::io::check_output_path(&cmd.output, "-o")?;
    if let Some(p) = &picture {
        crate::io::check_output_path(p, "--picture")?;
        crate::io::refuse_same_file(&[("-o", &cmd.output), ("--picture", p)])?;
    }
    let bar = if !cmd.quiet && std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(1000);
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg:<18} [{bar:40}] {percent:>3}% {elapsed}")
                .expect("template")
                .progress_chars("=> "),
        );
        Some(b)
    } else {
        None
    };
    let (state, summary) = prepare(&cmd.options, |stage, frac| {
        if let Some(b) = &bar {
            b.set_message(stage.to_string());
            b.set_position((frac * 1000.0) as u64);
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    write_extxyz(&cmd.output, &state)?;
    if let Some(p) = &picture {
        let title = format!("N = {}, φ = {:.3}, seed {}", summary.n, summary.phi, summary.seed);
        write_configuration_picture(p, &state, &title)?;
    }
    let wrote = match &picture {
        Some(p) => format!("{} and {}", cmd.output.display(), p.display()),
        None => cmd.output.display().to_string(),
    };
    Ok(if cmd.json {
        serde_json::to_string(&summary).expect("serializes") + "\n"
    } else {
        format!(
            "wrote {}\nN {}  L {:.10}  φ {:.6}  pressure {:.6e}  max|F| {:.3e}  λ_min {:.6e}\n\
             contacts/particle {:.3}  rattlers (< 3 contacts) {}  MD steps {}  compression steps {}  wall {:.1} s\n             time in placement {:.1} s, damped MD {:.1} s, compression {:.1} s ({} FIRE iterations), final relaxation {:.1} s ({})\n",
            wrote,
            summary.n,
            summary.box_length,
            summary.phi,
            summary.pressure,
            summary.max_force,
            summary.lambda_min,
            summary.mean_contacts,
            summary.rattlers,
            summary.md_steps,
            summary.compression_steps,
            summary.wall_time_s,
            summary.stage_times_s.placement,
            summary.stage_times_s.damped_md,
            summary.stage_times_s.compression,
            summary.compression_iterations,
            summary.stage_times_s.final_relaxation,
            summary.final_relaxation.path,
        )
    })
}
