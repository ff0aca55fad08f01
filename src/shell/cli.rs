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
pub(crate) fn write_man_page(cmd: clap::Command, out: &mut dyn Write) -> std::io::Result<()> {
    clap_mangen::Man::new(cmd).render(out)
}

/// Writes `NAME.1` and one `NAME-SUBCOMMAND.1` per visible subcommand into `dir` (created if
/// missing); returns the files written, sorted (only those: the binaries share a man directory).
pub(crate) fn write_man_pages(cmd: clap::Command, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    fn generate(cmd: clap::Command, dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
        for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()).cloned() {
            generate(sub, dir, out)?;
        }
        out.push(clap_mangen::Man::new(cmd).generate_to(dir)?);
        Ok(())
    }
    std::fs::create_dir_all(dir)?;
    // As clap_mangen::generate_to: subcommands named NAME-SUB, no page for `help`.
    let mut cmd = cmd.disable_help_subcommand(true);
    cmd.build();
    let mut pages = Vec::new();
    generate(cmd, dir, &mut pages)?;
    pages.sort();
    Ok(pages)
}

/// The `man` subcommand of each binary: `cmd`'s page to stdout, or with `out` every page into that
/// directory (the files written are printed, one per line).
pub fn man_command(cmd: clap::Command, out: Option<&Path>) -> Result<(), Failure> {
    match out {
        None => write_man_page(cmd, &mut std::io::stdout()).map_err(fail),
        Some(dir) => {
            let pages =
                write_man_pages(cmd, dir).map_err(|e| fail(format!("{}: {e}", dir.display())))?;
            for p in pages {
                println!("{}", p.display());
            }
            Ok(())
        }
    }
}

/// The `check-config` subcommand of each binary: loads and validates `file` as a `T`, then prints
/// it with every default filled in (itself a valid configuration).
pub fn check_config_command<T>(file: &Path) -> Result<(), Failure>
where
    T: serde::de::DeserializeOwned + serde::Serialize + crate::config::Validate,
{
    let cfg: T = crate::config::load(file)?;
    let text = toml::to_string_pretty(&cfg).map_err(fail)?;
    println!(
        "# {}: valid; effective configuration with defaults filled in",
        crate::config::shown_path(file)
    );
    print!("{text}");
    Ok(())
}

/// The `main` of `stictiond` and `stictiond-gateway`: SIGPIPE back to its default for the tools
/// (so `stictiond status | head` ends quietly), but not for a `long_running` command (the daemon,
/// the gateway), which keeps Rust's default (ignored) so a closed log pipe never kills it; then
/// `dispatch`, with a failure printed as `NAME: message` and its exit code. The log lines still
/// queued are written before the process exits (for at most [`crate::logging::FLUSH_TIMEOUT`]).
pub fn main_of(
    name: &str,
    long_running: bool,
    dispatch: impl FnOnce() -> Result<(), Failure>,
) -> std::process::ExitCode {
    if !long_running {
        // SAFETY: setting a signal disposition at start-up, before the command starts any thread.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    let code = match dispatch() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(f) => f.report(name),
    };
    crate::logging::flush(crate::logging::FLUSH_TIMEOUT);
    code
}

/// Longest failure message printed, characters (the longest the commands write is a few hundred;
/// anything quoted at length is cut where it is quoted, this is the last resort).
pub const MAX_FAILURE_CHARS: usize = 2000;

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

    /// Prints `NAME: message` to stderr and returns the exit code: one line, whatever the message
    /// quotes (a path or an argument with a newline or ESC is shown escaped, and cut at
    /// [`MAX_FAILURE_CHARS`]). Never panics: once logging is set up (a daemon, the gateway), the
    /// line goes through its queue like any log line, else straight to stderr with errors ignored.
    pub(crate) fn report(&self, name: &str) -> std::process::ExitCode {
        let message = stictiond_core::text::shown(&self.message, MAX_FAILURE_CHARS);
        crate::logging::enqueue(format!("{name}: {message}\n").as_bytes());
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
