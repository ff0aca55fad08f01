//! Documentation generated from the clap definitions of the binaries: shell completions and man
//! pages (`stictiond completions SHELL`, `stictiond man --out DIR`, the same for `plantsim`).

use std::io::Write;
use std::path::{Path, PathBuf};

/// Shells a completion script can be generated for.
pub use clap_complete::Shell;

/// Writes the completion script of `cmd` for `shell` to `out`.
pub fn write_completions(mut cmd: clap::Command, shell: Shell, out: &mut dyn Write) {
    let name = cmd.get_name().to_string();
    clap_complete::generate(shell, &mut cmd, name, out);
}

/// Writes the man page of `cmd` itself (section 1, roff) to `out`.
pub fn write_man_page(cmd: clap::Command, out: &mut dyn Write) -> std::io::Result<()> {
    clap_mangen::Man::new(cmd).render(out)
}

/// Writes `NAME.1` and one `NAME-SUBCOMMAND.1` per visible subcommand into `dir` (created if
/// missing); returns the files written, sorted.
pub fn write_man_pages(cmd: clap::Command, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let name = cmd.get_name().to_string();
    std::fs::create_dir_all(dir)?;
    clap_mangen::generate_to(cmd, dir)?;
    let mut pages: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let f = p.file_name().unwrap_or_default().to_string_lossy();
            f.ends_with(".1") && (f == format!("{name}.1") || f.starts_with(&format!("{name}-")))
        })
        .collect();
    pages.sort();
    Ok(pages)
}

/// Why a command of one of the binaries failed: the message printed after the binary's name, and
/// the process exit code (1 in general, [`crate::config::EXIT_CONFIG`] for a bad configuration).
#[derive(Debug)]
pub struct Failure {
    /// Process exit code.
    pub code: u8,
    /// What to print (one line, without the binary's name).
    pub message: String,
}

impl Failure {
    /// A failure with exit code `code`.
    pub fn new(code: u8, message: impl std::fmt::Display) -> Failure {
        Failure {
            code,
            message: message.to_string(),
        }
    }

    /// Prints `NAME: message` to stderr and returns the exit code.
    pub fn report(&self, name: &str) -> std::process::ExitCode {
        eprintln!("{name}: {}", self.message);
        std::process::ExitCode::from(self.code)
    }
}

impl From<crate::config::ConfigError> for Failure {
    fn from(e: crate::config::ConfigError) -> Self {
        Failure::new(
            crate::config::EXIT_CONFIG as u8,
            format!("config error: {e}"),
        )
    }
}

/// A general failure (exit code 1).
pub fn fail(message: impl std::fmt::Display) -> Failure {
    Failure::new(1, message)
}

impl From<crate::report::ReportError> for Failure {
    fn from(e: crate::report::ReportError) -> Self {
        let code = if e.is_data_error() {
            crate::report::EXIT_DATA as u8
        } else {
            1
        };
        Failure::new(code, e)
    }
}
