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
    /// Read a password from the terminal (twice, not echoed) or from stdin and print its argon2id
    /// hash for `[[opcua.user]] password_hash` (the password never goes on the command line).
    ///
    /// Example: stictiond-gateway hash-password > /etc/credstore/stictiond-gateway-dcs
    HashPassword,
    /// Manage the OPC UA certificates under opcua.pki_dir: the trust list of client application
    /// certificates (trusted/, rejected/) and the server's own certificate.
    ///
    /// Example: stictiond-gateway pki list --config /etc/stictiond/gateway.toml
    Pki {
        /// Gateway configuration (TOML): its opcua.pki_dir.
        #[arg(long, short, global = true)]
        config: Option<PathBuf>,
        #[command(subcommand)]
        command: PkiCommand,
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

#[derive(Subcommand)]
enum PkiCommand {
    /// List the trusted and the rejected client certificates.
    List,
    /// Show one certificate (file name or thumbprint prefix; `own` for the server's).
    Show {
        /// File name or thumbprint prefix, or `own`.
        name: String,
    },
    /// Trust a client certificate: move it from rejected/ to trusted/ (it may connect at once).
    Trust {
        /// File name or thumbprint prefix.
        name: String,
    },
    /// Trust a client certificate file (DER or PEM) handed over by its owner: copy it into
    /// trusted/ under the name the server looks for.
    Add {
        /// The certificate file.
        file: PathBuf,
    },
    /// Reject a client certificate: move it from trusted/ to rejected/ (new sessions refused).
    Reject {
        /// File name or thumbprint prefix.
        name: String,
    },
    /// Replace the server's key and certificate with new ones (restart the gateway, then
    /// clients must trust the new certificate).
    Renew,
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
        Command::CheckConfig { file } => check_config(&file),
        Command::HashPassword => hash_password(),
        Command::Pki { config, command } => pki(config.as_deref(), command),
        Command::Completions { shell } => {
            stictiond::cli::write_completions(Cli::command(), shell, &mut std::io::stdout());
            Ok(())
        }
        Command::Man { out } => stictiond::cli::man_command(Cli::command(), out.as_deref()),
    }
}

/// `check-config`: validates (reading password hash files), warns about secrets readable by
/// others, prints the effective configuration without secrets.
fn check_config(file: &std::path::Path) -> Result<(), Failure> {
    let cfg: GatewayConfig = stictiond::config::load(file)?;
    stictiond::gateway::opcua::user_hashes(&cfg.opcua).map_err(|(key, reason)| {
        Failure::from(stictiond::config::ConfigError::Invalid {
            path: stictiond::config::shown_path(file),
            key,
            reason,
        })
    })?;
    for w in stictiond::gateway::secret_warnings(&cfg, file) {
        eprintln!(
            "stictiond-gateway: warning: {}",
            stictiond::text::shown(&w, stictiond::cli::MAX_FAILURE_CHARS)
        );
    }
    let text = stictiond::gateway::printable_config(&cfg).map_err(fail)?;
    println!(
        "# {}: valid; effective configuration with defaults filled in (secrets not shown)",
        stictiond::config::shown_path(file)
    );
    print!("{text}");
    Ok(())
}

/// Reads one line from the terminal with echo off (restored afterwards).
fn read_hidden(prompt: &str) -> std::io::Result<String> {
    use std::io::{BufRead, Write};
    eprint!("{prompt}");
    std::io::stderr().flush()?;
    let fd = libc::STDIN_FILENO;
    // SAFETY: tcgetattr/tcsetattr on stdin with a zeroed termios the call fills in.
    let mut old: libc::termios = unsafe { std::mem::zeroed() };
    let have_tty = unsafe { libc::tcgetattr(fd, &mut old) } == 0;
    if have_tty {
        let mut quiet = old;
        quiet.c_lflag &= !libc::ECHO;
        quiet.c_lflag |= libc::ECHONL;
        // SAFETY: as above.
        unsafe { libc::tcsetattr(fd, libc::TCSANOW, &quiet) };
    }
    let mut line = String::new();
    let r = std::io::stdin().lock().read_line(&mut line);
    if have_tty {
        // SAFETY: restores the settings read above.
        unsafe { libc::tcsetattr(fd, libc::TCSANOW, &old) };
    }
    r?;
    Ok(line.trim_end_matches(['\n', '\r']).to_string())
}

fn hash_password() -> Result<(), Failure> {
    use std::io::{IsTerminal, Read};
    let password = if std::io::stdin().is_terminal() {
        let a = read_hidden("password: ").map_err(fail)?;
        let b = read_hidden("again: ").map_err(fail)?;
        if a != b {
            return Err(fail("the two passwords differ"));
        }
        a
    } else {
        let mut s = String::new();
        std::io::stdin()
            .take(4096)
            .read_to_string(&mut s)
            .map_err(fail)?;
        s.lines().next().unwrap_or("").to_string()
    };
    if password.chars().count() < 8 {
        return Err(fail("the password must have at least 8 characters"));
    }
    let h = stictiond::gateway::access::hash_password(&password).map_err(fail)?;
    println!("{h}");
    Ok(())
}

fn pki(config: Option<&std::path::Path>, command: PkiCommand) -> Result<(), Failure> {
    use stictiond::gateway::pki::{self, Trust};
    let Some(config) = config else {
        return Err(fail("pki needs --config FILE (for its opcua.pki_dir)"));
    };
    let cfg: GatewayConfig = stictiond::config::load(config)?;
    let dir = std::path::Path::new(&cfg.opcua.pki_dir);
    let show = |e: &pki::Entry| {
        println!(
            "{:<8} {}  {}  valid {} .. {}  {}",
            match e.trust {
                Trust::Trusted => "trusted",
                Trust::Rejected => "rejected",
            },
            e.thumbprint,
            e.subject,
            e.not_before,
            e.not_after,
            e.path.display()
        )
    };
    match command {
        PkiCommand::List => {
            let all = pki::list(dir);
            if all.is_empty() {
                println!("no client certificates in {}", dir.display());
            }
            all.iter().for_each(show);
        }
        PkiCommand::Show { name } if name == "own" => {
            let path = dir.join(pki::OWN_CERT);
            let c = opcua::crypto::CertificateStore::read_cert(&path)
                .map_err(|e| fail(format!("{}: {e}", path.display())))?;
            let date = |d: Result<_, _>| {
                d.map(|d| opcua::types::DateTime::from(d).to_rfc3339())
                    .unwrap_or_else(|_| "?".into())
            };
            println!(
                "own      {}  {}  valid {} .. {}  {}",
                c.thumbprint().as_hex_string(),
                stictiond::gateway::access::escape(&c.subject_name()),
                date(c.not_before()),
                date(c.not_after()),
                path.display()
            );
        }
        PkiCommand::Show { name } => show(&pki::find(dir, &name).map_err(fail)?),
        PkiCommand::Trust { name } => {
            show(&pki::move_to(dir, &name, Trust::Trusted).map_err(fail)?)
        }
        PkiCommand::Add { file } => show(&pki::add_trusted(dir, &file).map_err(fail)?),
        PkiCommand::Reject { name } => {
            show(&pki::move_to(dir, &name, Trust::Rejected).map_err(fail)?)
        }
        PkiCommand::Renew => {
            let c = pki::create_own(&cfg.opcua, true).map_err(fail)?;
            println!(
                "renewed {}  {}: restart the gateway; clients must trust the new certificate",
                c.thumbprint().as_hex_string(),
                dir.join(pki::OWN_CERT).display()
            );
        }
    }
    Ok(())
}
