//! `stictiond-gateway`: a Modbus TCP and OPC UA gateway between a plant's control system (DCS) and
//! the daemon, as a process of its own (never on the daemon's tick thread).
//!
//! ```text
//!  DCS ──Modbus TCP / OPC UA──► gateway ──iceoryx2 ns/op──► stictiond run
//!  DCS ◄─Modbus TCP / OPC UA─── gateway ◄─iceoryx2 ns/cmd── stictiond run
//! ```
//!
//! * The DCS writes OP. **Every OP write is one sample**: the loop's seq advances by one and the
//!   gateway publishes at once. A DCS that stops writing leaves the seq where it is, so the daemon
//!   goes stale after `daemon.stale_ticks` exactly as with a dead plant; a dead gateway likewise.
//! * The DCS reads the daemon's newest command per loop (u, f_k, quality, method, enabled), the seq
//!   it answers, and a heartbeat that counts daemon commands, so it can alarm on a frozen daemon.
//!   With no command within `gateway.command_timeout_ms`, the gateway shows quality `no_command`,
//!   u = the DCS's own OP and f_k = 0: pass-through, as everywhere else.
//! * NaN/Inf written as OP is forwarded: the daemon counts it as bad input and passes through.
//!
//! tokio (two worker threads) runs both servers; two plain threads own the iceoryx2 ports
//! ([`bridge`]). The register map and the OPC UA address space are in `docs/gateway.md`.

pub mod access;
pub mod bridge;
pub mod config;
pub mod front;
pub mod modbus;
pub mod opcua;
pub mod pki;
pub mod state;

use stictiond_shell::logging;
use stictiond_wire::ipc;

use crate::config::{ConfigError, GatewayConfig};
use crate::ipc::{Channel, IpcError};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;
use tracing::{error, info};

/// Why the gateway stopped with an error.
#[derive(Debug, Error)]
pub enum GatewayError {
    /// Configuration unusable.
    #[error("config error: {0}")]
    Config(#[from] ConfigError),
    /// Shared memory could not be set up.
    #[error("{0}")]
    Ipc(#[from] IpcError),
    /// A server could not start (bind, certificates, runtime).
    #[error("{0}")]
    Startup(String),
}

/// Runs the gateway with the configuration at `path` until SIGTERM/SIGINT.
pub fn run(path: &Path) -> Result<(), GatewayError> {
    let cfg: GatewayConfig = config::load(path)?;
    // The OPC UA library's own chatter kept to warnings.
    crate::logging::init(&cfg.log.level, Some("opcua=warn,stictiond::audit=info"));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("gateway-io")
        .enable_all()
        .build()
        .map_err(|e| GatewayError::Startup(format!("tokio runtime: {e}")))?;
    runtime.block_on(serve(cfg))
}

async fn serve(cfg: GatewayConfig) -> Result<(), GatewayError> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate())
        .map_err(|e| GatewayError::Startup(format!("SIGTERM: {e}")))?;
    let mut int = signal(SignalKind::interrupt())
        .map_err(|e| GatewayError::Startup(format!("SIGINT: {e}")))?;

    let channel = Channel::with_root(
        &cfg.ipc.namespace,
        cfg.ipc.prefix.as_deref(),
        cfg.ipc.root_path.as_deref(),
    )?;
    let (state, wake) = state::State::new(&cfg);
    let state = Arc::new(state);
    let stop = Arc::new(AtomicBool::new(false));
    let bridge = bridge::Bridge::start(&channel, Arc::clone(&state), wake, Arc::clone(&stop))?;

    let modbus_stats = Arc::new(modbus::ModbusStats::default());
    let opcua_stats = Arc::new(opcua::OpcUaStats::default());
    let mut modbus_task = None;
    let mut opcua_task = None;
    let started = async {
        if cfg.modbus.enabled {
            modbus_task = Some(start_modbus(&cfg, &state, &modbus_stats).await?);
        }
        if cfg.opcua.enabled {
            opcua_task = Some(start_opcua(&cfg, &state, &opcua_stats).await?);
        }
        Ok::<_, GatewayError>(())
    }
    .await;
    if let Err(e) = started {
        if let Some(t) = &modbus_task {
            t.abort();
        }
        stop.store(true, Ordering::Relaxed);
        bridge.join();
        return Err(e);
    }
    info!(
        namespace = %cfg.ipc.namespace,
        loops = state.loops().len(),
        "gateway ready"
    );
    // systemd (Type=notify): the servers are listening and the bridge has its iceoryx2 ports.
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready]);

    let mut summary = tokio::time::interval(Duration::from_secs(60));
    summary.tick().await;
    loop {
        tokio::select! {
            _ = term.recv() => break,
            _ = int.recv() => break,
            _ = summary.tick() => log_summary(&state, &modbus_stats, &opcua_stats),
        }
    }
    info!("stopping");
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping]);
    if let Some((handle, task)) = opcua_task {
        handle.cancel();
        let _ = tokio::time::timeout(Duration::from_secs(2), task).await;
    }
    if let Some(t) = modbus_task {
        t.abort();
    }
    stop.store(true, Ordering::Relaxed);
    let joiner = tokio::task::spawn_blocking(move || bridge.join());
    let _ = tokio::time::timeout(Duration::from_secs(2), joiner).await;
    log_summary(&state, &modbus_stats, &opcua_stats);
    Ok(())
}

/// Binds the Modbus TCP listener and spawns its server.
async fn start_modbus(
    cfg: &GatewayConfig,
    state: &Arc<state::State>,
    stats: &Arc<modbus::ModbusStats>,
) -> Result<tokio::task::JoinHandle<()>, GatewayError> {
    let addr = config::parse_listen(&cfg.modbus.listen, "modbus.listen")
        .map_err(|(k, r)| GatewayError::Startup(format!("{k}: {r}")))?;
    let listener = modbus::bind(addr)
        .await
        .map_err(|e| GatewayError::Startup(format!("modbus.listen {addr}: {e}")))?;
    let mut opts = modbus::ModbusOptions::of(&cfg.modbus);
    opts.read_only = cfg.loops.iter().map(|l| l.read_only).collect();
    info!(listen = %addr, word_order = ?opts.word_order, loops = state.loops().len(), "Modbus TCP server listening");
    Ok(tokio::spawn(modbus::serve(
        listener,
        Arc::clone(state),
        opts,
        Arc::clone(stats),
    )))
}

/// Builds the OPC UA server, binds it and spawns it; returns its stop handle and task.
async fn start_opcua(
    cfg: &GatewayConfig,
    state: &Arc<state::State>,
    stats: &Arc<opcua::OpcUaStats>,
) -> Result<(::opcua::server::ServerHandle, tokio::task::JoinHandle<()>), GatewayError> {
    let server = opcua::build(&cfg.opcua, &cfg.loops, Arc::clone(state), Arc::clone(stats))
        .await
        .map_err(|e| GatewayError::Startup(e.to_string()))?;
    let handle = server.handle();
    info!(
        endpoint = %format!("opc.tcp://{}/", cfg.opcua.listen),
        anonymous = cfg.opcua.anonymous,
        users = cfg.opcua.users.len(),
        security_policies = %cfg.opcua.security_policies.join(","),
        "OPC UA server listening"
    );
    let task = tokio::spawn(async move {
        if let Err(e) = server.run().await {
            error!(error = %e, "OPC UA server stopped");
        }
    });
    Ok((handle, task))
}

fn log_summary(st: &state::State, m: &modbus::ModbusStats, o: &opcua::OpcUaStats) {
    let c = &st.counters;
    let r = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    info!(
        op_writes = r(&c.op_writes),
        batches = r(&c.batches),
        commands = r(&c.commands),
        unknown_loop = r(&c.unknown_loop),
        ipc_errors = r(&c.ipc_errors),
        modbus_ok = r(&m.ok),
        modbus_illegal_function = r(&m.exceptions[1]),
        modbus_illegal_address = r(&m.exceptions[2]),
        modbus_illegal_value = r(&m.exceptions[3]),
        modbus_connections = r(&m.connections),
        modbus_refused = r(&m.refused),
        modbus_dropped = r(&m.dropped),
        opcua_writes = r(&o.writes),
        opcua_rejected = r(&o.rejected),
        opcua_connections = r(&o.front.connections),
        opcua_refused = r(&o.front.refused),
        opcua_handshake_failed = r(&o.front.handshake_failed),
        log_lines_dropped = crate::logging::dropped_lines(),
        "gateway summary"
    );
}

/// Warnings about secrets on disk: a `password_hash_file` (or, with hashes inline, the
/// configuration file itself) readable by group or others. Never contains a secret.
pub fn secret_warnings(cfg: &GatewayConfig, config_path: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut warn_if_open = |what: String, path: &Path| {
        if let Some((true, mode)) = access::readable_by_others(path) {
            out.push(format!(
                "{what}: {} is readable by group or others (mode {mode:03o}): chmod 600 it",
                path.display()
            ));
        }
    };
    for (i, u) in cfg.opcua.users.iter().enumerate() {
        if let Some(p) = u.hash_file_path() {
            warn_if_open(format!("opcua.user[{i}].password_hash_file"), &p);
        }
    }
    if cfg.opcua.users.iter().any(|u| u.password_hash.is_some()) {
        warn_if_open("opcua.user[].password_hash (inline)".into(), config_path);
    }
    let key = Path::new(&cfg.opcua.pki_dir).join(pki::OWN_KEY);
    warn_if_open("opcua.pki_dir (server private key)".into(), &key);
    out
}

/// The configuration as `check-config` prints it: every default filled in, password hashes
/// replaced by a placeholder.
pub fn printable_config(cfg: &GatewayConfig) -> Result<String, toml::ser::Error> {
    let mut shown = cfg.clone();
    for u in &mut shown.opcua.users {
        if u.password_hash.is_some() {
            u.password_hash = Some("(argon2 hash, not shown)".into());
        }
    }
    toml::to_string_pretty(&shown)
}
