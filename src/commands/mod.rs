//! The command-line programs, as library functions: `main.rs` only parses arguments and
//! dispatches here, so every command is usable (and testable) from Rust.

pub mod bench;
pub mod export;
pub mod inspect;
pub mod plot;
pub mod prepare;
pub mod progress;
pub mod ramp;
pub mod relax;
pub mod scaling;
pub mod study;
pub mod verify;

use crate::{Error, Result};

/// Most worker threads a command may ask for.
pub const MAX_THREADS: usize = 1024;

/// Run `f` on a rayon pool of `threads` threads (None: rayon's default, the core count).
pub fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> Result<T> {
    match threads {
        None => Ok(f()),
        Some(0) => Err(Error::InvalidArgument("--threads must be at least 1".into())),
        Some(t) if t > MAX_THREADS => Err(Error::InvalidArgument(format!(
            "--threads {t}: at most {MAX_THREADS} (the work splits into at most 16 blocks per evaluation; more threads only \
             cost their stacks)"
        ))),
        Some(t) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::InvalidArgument(format!("--threads {t}: {e}")))?;
            Ok(pool.install(f))
        }
    }
}
