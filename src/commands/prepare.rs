//! `chargran prepare [--n 1000] [--phi 0.9] [--seed S] [--l-in 50·√(N/1000)] -o OUT.xyz [--picture OUT.png]`:
//! the paper's preparation protocol (see `protocols::prepare`).

use crate::io::write_extxyz;
use crate::protocols::prepare::{default_l_in, prepare, PrepareOptions};
use crate::report::picture::write_configuration_picture;
use crate::state::PotentialParams;
use crate::Result;
use std::io::IsTerminal;
use std::path::PathBuf;

/// Prepare a packing: random placement, damped MD, quasi-static compression, final relaxation.
#[derive(Debug, Clone, clap::Args)]
pub struct PrepareArgs {
    /// Number of particles (multiple of 4).
    #[arg(long, default_value_t = 1000)]
    pub n: usize,
    /// Target packing fraction φ (dimensionless).
    #[arg(allow_hyphen_values = true, long, default_value_t = 0.9)]
    pub phi: f64,
    /// Seed of the random placement.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Initial (dilute) box side [d]; default 50·√(N/1000) (50 at N = 1000).
    #[arg(allow_hyphen_values = true, long = "l-in")]
    pub l_in: Option<f64>,
    /// Output configuration.
    #[arg(short = 'o', long = "output", value_name = "OUT.xyz")]
    pub output: PathBuf,
    /// Picture of the packing (PNG, or SVG by extension); default OUT.png.
    #[arg(long, value_name = "OUT.png", conflicts_with = "no_picture")]
    pub picture: Option<PathBuf>,
    /// Write no picture.
    #[arg(long)]
    pub no_picture: bool,
    /// Packing-fraction step Δφ of the compression.
    #[arg(allow_hyphen_values = true, long, default_value_t = 0.01)]
    pub dphi: f64,
    /// Hertz stiffness K_n [q²/d⁴].
    #[arg(allow_hyphen_values = true, long, default_value_t = 20000.0)]
    pub kn: f64,
    /// Coulomb damping α [1/d].
    #[arg(allow_hyphen_values = true, long, default_value_t = 0.1)]
    pub alpha: f64,
    /// Coulomb cutoff R_c [d].
    #[arg(allow_hyphen_values = true, long, default_value_t = 12.5)]
    pub rc: f64,
    /// The linear algebra of the final relaxation (`preconditioned`: trust-region Newton–CG on
    /// the contact network, no factor of H).
    #[command(flatten)]
    pub linear_algebra: super::LinearAlgebraArg,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl PrepareArgs {
    /// The protocol's settings: the options given, the library's defaults for the rest.
    pub(crate) fn options(&self) -> PrepareOptions {
        PrepareOptions {
            n: self.n,
            phi: self.phi,
            seed: self.seed,
            l_in: self.l_in.unwrap_or_else(|| default_l_in(self.n)),
            dphi: self.dphi,
            params: PotentialParams { kn: self.kn, alpha: self.alpha, rc: self.rc },
            linear_algebra: self.linear_algebra.route(),
            ..Default::default()
        }
    }
}

/// Run `prepare`.
pub fn run(cmd: &PrepareArgs) -> Result<String> {
    let options = cmd.options();
    crate::protocols::prepare::validate(&options)?;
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
    let (state, summary) = prepare(&options, |stage, frac| {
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
