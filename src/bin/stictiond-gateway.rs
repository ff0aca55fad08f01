//! `stictiond-gateway`: the bridge between a plant's control system (DCS) and the daemon — Modbus
//! TCP and OPC UA servers on one side, the daemon's iceoryx2 services on the other. Its own binary
//! (and unit), so the daemon's binary carries no network stack.

use clap::{CommandFactory, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use stictiond::cli::{fail, Failure};
use stictiond::config::GatewayConfig;

/// Bridge a plant's control system (DCS) to stictiond: Modbus TCP and OPC UA servers on one side,
/// the daemon's iceoryx2 services on the other. The register map and the OPC UA objects are in
/// docs/gateway.md.
#[derive(Parser)]
#[command(name = "stictiond-gateway", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gateway until SIGTERM/SIGINT (a separate process beside `stictiond run`).
    ///
    /// Example: stictiond-gateway run --config /etc/stictiond/gateway.toml
    Run {
        /// Gateway configuration (TOML).
        #[arg(long, short)]
        config: PathBuf,
    },
    /// Validate a gateway configuration and print it with every default filled in.
    ///
    /// Example: stictiond-gateway check-config config/gateway.toml
    CheckConfig {
        /// Gateway configuration (TOML).
        file: PathBuf,
    },
    /// Print a shell completion script for stictiond-gateway to stdout.
    ///
    /// Example: stictiond-gateway completions bash > /usr/share/bash-completion/completions/stictiond-gateway
    #[command(hide = true)]
    Completions {
        /// Shell: bash, zsh, fish, elvish or powershell.
        #[arg(value_enum)]
        shell: stictiond::cli::Shell,
    },
    /// Write man pages (roff): stictiond-gateway.1 to stdout, or with --out every page into DIR.
    ///
    /// Example: stictiond-gateway man --out /usr/share/man/man1
    #[command(hide = true)]
    Man {
        /// Directory for stictiond-gateway.1 and stictiond-gateway-SUBCOMMAND.1 (created if missing).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let long_running = matches!(cli.command, Command::Run { .. });
    stictiond::cli::main_of("stictiond-gateway", long_running, || dispatch(cli))
}

fn dispatch(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Run { config } => stictiond::gateway::run(&config).map_err(|e| match e {
            stictiond::gateway::GatewayError::Config(c) => Failure::from(c),
            other => fail(other),
        }),
        Command::CheckConfig { file } => {
            stictiond::cli::check_config_command::<GatewayConfig>(&file)
        }
        Command::Completions { shell } => {
            stictiond::cli::write_completions(Cli::command(), shell, &mut std::io::stdout());
            Ok(())
        }
        Command::Man { out } => stictiond::cli::man_command(Cli::command(), out.as_deref()),
    }
}
