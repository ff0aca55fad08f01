//! `stictiond`: the stiction-compensation daemon and its operator tools (status, ctl,
//! check-config). Nothing else: the DCS bridge is `stictiond-gateway`, the simulated plant and the
//! demo are `plantsim`, so the binary a plant runs carries only the daemon's code (resident memory).

use clap::{CommandFactory, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use stictiond::cli::{fail, Failure};
use stictiond::config::{self, DaemonConfig};
use stictiond::daemon::control::{self, ControlCommand, ControlReply};
use stictiond::ipc::{request_kind, Channel};

/// Real-time soft-PLC daemon that compensates control-valve stiction: reads each loop's controller
/// output (OP) from shared memory every tick, adds a compensation term, writes the valve command.
#[derive(Parser)]
#[command(name = "stictiond", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Where to find a running daemon.
#[derive(clap::Args, Clone)]
struct Target {
    /// Daemon configuration to take namespace and prefix from.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Service namespace (default: from --config, else "stictiond").
    #[arg(long)]
    namespace: Option<String>,
    /// iceoryx2 resource prefix (default: from --config, else iceoryx2's).
    #[arg(long)]
    prefix: Option<String>,
    /// iceoryx2 root path (default: from --config, else iceoryx2's, /tmp/iceoryx2/).
    #[arg(long, value_name = "DIR")]
    root_path: Option<PathBuf>,
    /// How long to wait for the daemon's answer, s (0.1 to 600).
    #[arg(long, default_value = "3", value_parser = parse_timeout)]
    timeout: Duration,
}

#[derive(Subcommand)]
enum Command {
    /// Run the daemon until SIGTERM/SIGINT (SIGHUP reloads the configuration).
    ///
    /// Example: stictiond run --config /etc/stictiond/stictiond.toml
    Run {
        /// Daemon configuration (TOML).
        #[arg(long, short)]
        config: PathBuf,
    },
    /// Show each loop's method, state, last OP/command/quality, counters, and tick statistics.
    ///
    /// Example: stictiond status --config config/stictiond.toml --json
    Status {
        #[command(flatten)]
        target: Target,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Change a loop at run time without a restart (applied at the next tick, bumplessly).
    ///
    /// Examples:
    ///   stictiond ctl --loop 1 --disable
    ///   stictiond ctl --loop 1 --compensator 'method = "knocker", amplitude = 2.5, pulse_width = 2, pulse_interval = 5'
    #[command(verbatim_doc_comment)]
    Ctl {
        #[command(flatten)]
        target: Target,
        /// Loop id.
        #[arg(long = "loop")]
        loop_id: u32,
        /// Switch compensation on.
        #[arg(long, conflicts_with = "disable")]
        enable: bool,
        /// Switch compensation off (the valve gets the controller's own OP).
        #[arg(long)]
        disable: bool,
        /// New method and parameters, as the fields of a TOML inline table.
        #[arg(long)]
        compensator: Option<String>,
    },
    /// Validate a configuration and print it with every default filled in.
    ///
    /// Example: stictiond check-config config/stictiond.toml
    CheckConfig {
        /// Daemon configuration (TOML).
        file: PathBuf,
    },
    /// Print a shell completion script for stictiond to stdout.
    ///
    /// Examples:
    ///   stictiond completions bash > /usr/share/bash-completion/completions/stictiond
    ///   stictiond completions zsh > /usr/share/zsh/vendor-completions/_stictiond
    ///   stictiond completions fish > /usr/share/fish/vendor_completions.d/stictiond.fish
    #[command(hide = true, verbatim_doc_comment)]
    Completions {
        /// Shell: bash, zsh, fish, elvish or powershell.
        #[arg(value_enum)]
        shell: stictiond::cli::Shell,
    },
    /// Write man pages (roff): stictiond.1 to stdout, or with --out every page into DIR.
    ///
    /// Examples:
    ///   stictiond man | man -l -
    ///   stictiond man --out /usr/share/man/man1
    #[command(hide = true, verbatim_doc_comment)]
    Man {
        /// Directory for stictiond.1 and stictiond-SUBCOMMAND.1 (created if missing).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let long_running = matches!(cli.command, Command::Run { .. });
    stictiond::cli::main_of("stictiond", long_running, || dispatch(cli))
}

fn dispatch(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Completions { shell } => {
            stictiond::cli::write_completions(Cli::command(), shell, &mut std::io::stdout());
            Ok(())
        }
        Command::Man { out } => stictiond::cli::man_command(Cli::command(), out.as_deref()),
        Command::Run { config } => stictiond::daemon::run(&config).map_err(|e| match e {
            stictiond::daemon::DaemonError::Config(c) => Failure::from(c),
            other => fail(other),
        }),
        Command::Status { target, json } => status(&target, json),
        Command::Ctl {
            target,
            loop_id,
            enable,
            disable,
            compensator,
        } => {
            let compensator = match compensator {
                Some(text) => Some(parse_inline_method(&text)?),
                None => None,
            };
            let enabled = if enable {
                Some(true)
            } else if disable {
                Some(false)
            } else {
                None
            };
            let cmd = ControlCommand {
                loop_id,
                enabled,
                compensator,
            };
            let body = serde_json::to_string(&cmd).map_err(fail)?;
            let answer = ask(&target, request_kind::CONTROL, &body)?;
            let reply: ControlReply = serde_json::from_str(&answer)
                .map_err(|e| fail(format!("bad answer from daemon: {e}")))?;
            if reply.ok {
                println!("loop {loop_id}: applied");
                Ok(())
            } else {
                Err(fail(format!(
                    "loop {loop_id}: {}",
                    config::shown_reason(&reply.error.unwrap_or_default())
                )))
            }
        }
        Command::CheckConfig { file } => {
            stictiond::cli::check_config_command::<DaemonConfig>(&file)
        }
    }
}

/// Parses `method = "...", key = value, ...` (the fields of a TOML inline table) into a method.
fn parse_inline_method(text: &str) -> Result<stictiond::compensator::Method, Failure> {
    #[derive(serde::Deserialize)]
    struct Wrapper {
        compensator: stictiond::compensator::Method,
    }
    let doc = format!("compensator = {{ {text} }}");
    let w: Wrapper = toml::from_str(&doc).map_err(|e| Failure {
        code: 2,
        message: format!("--compensator: {}", config::shown_reason(e.message())),
    })?;
    w.compensator.validate().map_err(|(k, r)| Failure {
        code: 2,
        message: format!("--compensator: {k}: {r}"),
    })?;
    Ok(w.compensator)
}

fn channel(target: &Target) -> Result<Channel, Failure> {
    let (mut ns, mut prefix, mut root) = ("stictiond".to_string(), None, None);
    if let Some(path) = &target.config {
        let cfg: DaemonConfig = config::load(path)?;
        ns = cfg.ipc.namespace;
        prefix = cfg.ipc.prefix;
        root = cfg.ipc.root_path;
    }
    // The flags are checked as the config's `[ipc]` keys are (a usage error naming the flag).
    let usage = |(key, reason): config::Invalid| Failure::new(2, format!("{key}: {reason}"));
    if let Some(n) = &target.namespace {
        config::validate_namespace(n, "--namespace").map_err(usage)?;
        ns = n.clone();
    }
    if let Some(p) = &target.prefix {
        config::validate_prefix(p, "--prefix").map_err(usage)?;
        prefix = Some(p.clone());
    }
    if let Some(r) = &target.root_path {
        config::validate_root_path(r, prefix.as_deref(), "--root-path").map_err(usage)?;
        root = Some(r.clone());
    }
    let mut ch = Channel::with_root(&ns, prefix.as_deref(), root.as_deref()).map_err(fail)?;
    ch.tool = true;
    Ok(ch)
}

/// `--timeout`: a finite number of seconds from 0.1 to 600 (a usage error otherwise, exit 2).
fn parse_timeout(text: &str) -> Result<Duration, String> {
    let s: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("must be a number of seconds, got {text:?}"))?;
    if !(s.is_finite() && (0.1..=600.0).contains(&s)) {
        return Err(format!("must be from 0.1 to 600 s, got {text}"));
    }
    Ok(Duration::from_secs_f64(s))
}

fn ask(target: &Target, kind: u8, body: &str) -> Result<String, Failure> {
    let ch = channel(target)?;
    control::request_bounded(&ch, kind, body, target.timeout).map_err(fail)
}

fn status(target: &Target, json: bool) -> Result<(), Failure> {
    let answer = ask(target, request_kind::STATUS, "")?;
    if json {
        println!("{}", control::json_for_terminal(&answer));
        return Ok(());
    }
    let report: stictiond::daemon::status::StatusReport =
        serde_json::from_str(&answer).map_err(|e| fail(format!("bad answer from daemon: {e}")))?;
    print!("{}", stictiond::daemon::control::format_status(&report));
    Ok(())
}
