//! The wire contract between the plant side and the daemon: payload layouts, service names and
//! iceoryx2 setup, shared by `stictiond` and `plantsim` (one source of truth).
//!
//! Services under a namespace `ns` (default `stictiond`):
//!
//! | service          | pattern          | payload                       | direction        |
//! |------------------|------------------|-------------------------------|------------------|
//! | `ns/op`          | publish-subscribe| `[OpSample]` + [`BatchHeader`]| plant → daemon   |
//! | `ns/op/ready`    | event            | –                             | plant → daemon   |
//! | `ns/cmd`         | publish-subscribe| `[Command]` + [`BatchHeader`] | daemon → plant   |
//! | `ns/cmd/ready`   | event            | –                             | daemon → plant   |
//! | `ns/ctl`         | request-response | [`ControlRequest`] → `[u8]`   | tools ↔ daemon   |
//! | `ns/ctl/ready`   | event            | –                             | tools → daemon   |
//!
//! A batch carries one element per loop, so one daemon can serve many loops (10 000 in one batch is
//! 480 kB of shared memory) through two services. Latest-value semantics: each side drains its
//! subscriber every tick and keeps the newest element per loop. Layouts carry a version in their
//! iceoryx2 type name, so mismatched binaries fail to open the service instead of misreading it.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

/// Version of the payload layouts below; bumped on any change.
pub(crate) const LAYOUT_VERSION: u32 = 1;

/// Process-independent monotonic time, ns (CLOCK_MONOTONIC): both sides run on one machine.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Header of every batch.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("stictiond::BatchHeader.v1")]
pub struct BatchHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout_version: u32,
    /// Process id of the sender.
    pub sender_pid: u32,
    /// Batch counter of the sender.
    pub batch_seq: u64,
    /// When the batch was sent, [`monotonic_ns`].
    pub sent_ns: u64,
}

/// One OP sample of one loop (plant → daemon).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stictiond::OpSample.v1")]
pub struct OpSample {
    /// Loop id (configured on both sides).
    pub loop_id: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// Sample sequence number, +1 per plant sample.
    pub seq: u64,
    /// When the sample was taken, [`monotonic_ns`].
    pub timestamp_ns: u64,
    /// Controller output, % of valve span.
    pub op: f64,
    /// Setpoint (monitoring only).
    pub sp: f64,
    /// Process variable (monitoring only).
    pub pv: f64,
}

/// Method codes on the wire.
pub mod method_code {
    /// No compensation.
    pub(crate) const NONE: u8 = 0;
    /// Knocker.
    pub const KNOCKER: u8 = 1;
    /// Sinusoid.
    pub const SINUSOID: u8 = 2;
    /// Constant reinforcement.
    pub const CONSTANT_REINFORCEMENT: u8 = 3;
}

/// The configuration name of a method code (`none` for an unknown code), the name
/// [`crate::compensator::Method::name`] gives the method.
pub fn method_name_of(code: u8) -> &'static str {
    match code {
        method_code::KNOCKER => "knocker",
        method_code::SINUSOID => "sinusoid",
        method_code::CONSTANT_REINFORCEMENT => "constant_reinforcement",
        _ => "none",
    }
}

/// Wire code of a method.
pub fn method_code_of(m: &crate::compensator::Method) -> u8 {
    use crate::compensator::Method;
    match m {
        Method::None => method_code::NONE,
        Method::Knocker { .. } => method_code::KNOCKER,
        Method::Sinusoid { .. } => method_code::SINUSOID,
        Method::ConstantReinforcement { .. } => method_code::CONSTANT_REINFORCEMENT,
    }
}

/// One valve command of one loop (daemon → plant).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stictiond::Command.v1")]
pub struct Command {
    /// Loop id.
    pub loop_id: u32,
    /// [`stictiond_core::loop_core::Quality`] as u8.
    pub quality: u8,
    /// [`method_code`] of the configured method.
    pub method: u8,
    /// 1 if compensation is switched on.
    pub enabled: u8,
    /// Reserved, 0.
    pub reserved: u8,
    /// Seq of the OP sample this command answers.
    pub seq: u64,
    /// When the command was computed, [`monotonic_ns`].
    pub timestamp_ns: u64,
    /// Timestamp of the OP sample it answers (for round-trip latency).
    pub op_timestamp_ns: u64,
    /// Compensation term f_k, %.
    pub fk: f64,
    /// Valve command u, %.
    pub u: f64,
}

/// Control request kinds.
pub mod request_kind {
    /// Ask for the status as JSON.
    pub const STATUS: u8 = 0;
    /// Apply a JSON-encoded control command (see `daemon::control`).
    pub const CONTROL: u8 = 1;
}

/// Maximum JSON body of a control request, bytes.
pub(crate) const CONTROL_BODY_MAX: usize = 1024;

/// A control request: a kind and a JSON body (fixed size, so it needs no dynamic allocation in shm).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("stictiond::ControlRequest.v1")]
pub struct ControlRequest {
    /// [`request_kind`].
    pub kind: u8,
    /// Reserved, 0.
    pub reserved: [u8; 3],
    /// Length of the body.
    pub len: u32,
    /// JSON body (UTF-8), `len` bytes used.
    pub body: [u8; CONTROL_BODY_MAX],
}

impl ControlRequest {
    /// A request of `kind` with `body`; `None` if the body is too long.
    pub fn new(kind: u8, body: &str) -> Option<ControlRequest> {
        let bytes = body.as_bytes();
        if bytes.len() > CONTROL_BODY_MAX {
            return None;
        }
        let mut r = ControlRequest {
            kind,
            reserved: [0; 3],
            len: bytes.len() as u32,
            body: [0; CONTROL_BODY_MAX],
        };
        r.body[..bytes.len()].copy_from_slice(bytes);
        Some(r)
    }

    /// The body as text (empty if malformed).
    pub fn body(&self) -> &str {
        let len = (self.len as usize).min(CONTROL_BODY_MAX);
        std::str::from_utf8(&self.body[..len]).unwrap_or("")
    }
}

/// Where and under which names the services live.
#[derive(Debug, Clone)]
pub struct Channel {
    /// Service namespace.
    pub namespace: String,
    /// iceoryx2 configuration (prefix, root path).
    pub config: Config,
    /// Used by an operator tool (`status`, `ctl`), not by the daemon or its plant side: it never
    /// creates iceoryx2's global segment (no daemon ran there if it is missing), never changes its
    /// mode, and as root accepts the segment of the daemon's user (see [`crate::guard`]).
    pub tool: bool,
}

/// iceoryx2 error, as text (its error types differ per call).
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {0}")]
pub struct IpcError(pub String);

fn err(what: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError(format!("{what}: {e:?}"))
}

/// Environment variable that overrides the iceoryx2 resource prefix (tests use one per test).
pub const PREFIX_ENV: &str = "STICTIOND_IOX2_PREFIX";

/// Publish-subscribe factory for OP batches.
pub(crate) type OpService = publish_subscribe::PortFactory<ipc::Service, [OpSample], BatchHeader>;
/// Publish-subscribe factory for command batches.
pub(crate) type CmdService = publish_subscribe::PortFactory<ipc::Service, [Command], BatchHeader>;
/// Event factory.
pub(crate) type EventService = event::PortFactory<ipc::Service>;
/// Request-response factory for control.
pub(crate) type CtlService =
    request_response::PortFactory<ipc::Service, ControlRequest, (), [u8], ()>;

/// Largest number of publishers/subscribers per service (daemon, plant, tools, restarts in flight).
const MAX_PORTS: usize = 8;

/// The event service (under the namespace) the OP publishers (plant, gateway) notify after each
/// OP batch; the daemon's event mode waits on it.
pub const OP_READY: &str = "op/ready";

/// The event service (under the namespace) the daemon notifies after each command batch.
pub const CMD_READY: &str = "cmd/ready";

/// Quality codes on the wire ([`Command::quality`], the gateway's Modbus register and OPC UA
/// status): the daemon's `stictiond_core::loop_core::Quality` values, and the gateway's
/// [`NO_COMMAND`](quality_code::NO_COMMAND), which the daemon never sends.
pub mod quality_code {
    use stictiond_core::loop_core::Quality;

    /// [`Quality::Good`].
    pub const GOOD: u8 = Quality::Good as u8;
    /// [`Quality::StaleInput`].
    pub const STALE_INPUT: u8 = Quality::StaleInput as u8;
    /// [`Quality::BadInput`] (also what an unknown code reads as).
    pub const BAD_INPUT: u8 = Quality::BadInput as u8;
    /// [`Quality::Bypass`].
    pub const BYPASS: u8 = Quality::Bypass as u8;
    /// [`Quality::BadOutput`].
    pub const BAD_OUTPUT: u8 = Quality::BadOutput as u8;
    /// [`Quality::MultiplePublishers`].
    pub const MULTIPLE_PUBLISHERS: u8 = Quality::MultiplePublishers as u8;
    /// Shown by the gateway when no command from the daemon answers its OP within
    /// `gateway.command_timeout_ms` (daemon dead, not started, not serving the loop, or not
    /// commanding it because it never had a usable OP).
    pub const NO_COMMAND: u8 = 4;

    // NO_COMMAND is none of the daemon's codes.
    const _: () = {
        let mut i = 0;
        while i < Quality::ALL.len() {
            assert!(Quality::ALL[i] as u8 != NO_COMMAND);
            i += 1;
        }
    };
}

/// [`quality_code::NO_COMMAND`], by its older name.
pub use quality_code::NO_COMMAND as QUALITY_NO_COMMAND;

/// The event service (under the namespace) that control clients notify after sending a request,
/// so the daemon's control thread can sleep until one comes.
pub const CTL_READY: &str = "ctl/ready";

/// Largest number of control clients (`stictiond status`/`ctl` processes) at once; more wait for
/// a free one (see `daemon::control::request`).
pub const MAX_CONTROL_CLIENTS: usize = 4;

/// How many connections to peers that went away a port keeps while they still hold unread data
/// (iceoryx2's default is 128). Each slot is a few KiB of heap in every port, initialised when the
/// port is created, so the default cost about 0.5 MiB of resident memory per subscriber and
/// server. The daemon drains every port each tick, so a handful is plenty; on overflow iceoryx2
/// drops the oldest expired connection (with a warning) and its unread, by then outdated, data.
const EXPIRED_CONNECTION_BUFFER: usize = 8;

impl Channel {
    /// A channel in `namespace`, with iceoryx2 resources named with `prefix` (if given; the
    /// [`PREFIX_ENV`] environment variable overrides it), under iceoryx2's default root path.
    pub fn new(namespace: &str, prefix: Option<&str>) -> Result<Channel, IpcError> {
        Channel::with_root(namespace, prefix, None)
    }

    /// Like [`Channel::new`], with iceoryx2's root path (its node, service and event files; the
    /// shared-memory segments stay in /dev/shm) moved to `root_path` when given. Both sides of a
    /// channel must use the same root path. The directory is created if missing.
    pub fn with_root(
        namespace: &str,
        prefix: Option<&str>,
        root_path: Option<&std::path::Path>,
    ) -> Result<Channel, IpcError> {
        let mut config = Config::default();
        config
            .defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = EXPIRED_CONNECTION_BUFFER;
        config
            .defaults
            .request_response
            .server_expired_connection_buffer = EXPIRED_CONNECTION_BUFFER;
        config
            .defaults
            .request_response
            .client_expired_connection_buffer = EXPIRED_CONNECTION_BUFFER;
        let env_prefix = std::env::var(PREFIX_ENV).ok().filter(|p| !p.is_empty());
        if let Some(p) = env_prefix.as_deref() {
            // The variable is checked as `ipc.prefix` is (the config's value already was).
            stictiond_core::config::validate_prefix(p, PREFIX_ENV)
                .map_err(|(key, reason)| IpcError(format!("{key}: {reason}")))?;
        }
        if let Some(p) = env_prefix.as_deref().or(prefix) {
            config.global.prefix = FileName::new(p.as_bytes()).map_err(|e| err("prefix", e))?;
        }
        if let Some(root) = root_path {
            let bytes = root.as_os_str().as_encoded_bytes();
            let path = Path::new(bytes).map_err(|e| err("root path", e))?;
            std::fs::create_dir_all(root).map_err(|e| {
                let shown = stictiond_core::text::shown_path(root);
                IpcError(format!("root path {shown}: {e}"))
            })?;
            config.global.set_root_path(&path);
        }
        Ok(Channel {
            namespace: namespace.to_string(),
            config,
            tool: false,
        })
    }

    /// The iceoryx2 resource prefix in effect.
    pub fn prefix(&self) -> String {
        self.config.global.prefix.to_string()
    }

    /// iceoryx2's root path in effect.
    pub(crate) fn root_dir(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(self.config.global.root_path().to_string())
    }

    /// The daemon's instance lock file of this channel ([`crate::guard::InstanceLock`]).
    pub(crate) fn lock_path(&self) -> std::path::PathBuf {
        self.root_dir().join(crate::guard::lock_file_name(
            &self.prefix(),
            &self.namespace,
        ))
    }

    /// Takes the one-daemon-per-namespace lock, or says which process holds it.
    pub fn lock_instance(&self) -> Result<crate::guard::InstanceLock, IpcError> {
        let root = self.root_dir();
        std::fs::create_dir_all(&root)
            .map_err(|e| IpcError(format!("root path {}: {e}", root.display())))?;
        crate::guard::InstanceLock::acquire(&self.lock_path(), &self.namespace)
            .map_err(|e| IpcError(e.0))
    }

    /// For a tool: whether this user may use the daemon's files ([`crate::guard::check_access`]),
    /// and whether a daemon ever ran under this prefix (its global segment exists).
    pub fn check_access(&self) -> Result<(), IpcError> {
        crate::guard::check_access(&self.root_dir(), &self.lock_path())
            .map_err(|e| IpcError(e.0))?;
        let seg = crate::guard::global_segment_path(&self.prefix());
        if self.tool && std::fs::symlink_metadata(&seg).is_err() {
            return Err(IpcError(format!(
                "no answer from a daemon in namespace {:?}: none is running, no iceoryx2 program ever ran under prefix {:?} ({} is missing)",
                self.namespace,
                self.prefix(),
                seg.display()
            )));
        }
        Ok(())
    }

    /// One line about iceoryx2's global segment of this prefix (owner, mode, size), for errors.
    pub fn diagnose(&self) -> String {
        use std::os::unix::fs::MetadataExt;
        let seg = crate::guard::global_segment_path(&self.prefix());
        match std::fs::symlink_metadata(&seg) {
            Ok(m) => format!(
                "{} belongs to {}, mode {:o}, {} bytes",
                seg.display(),
                crate::guard::user(m.uid()),
                m.mode() & 0o7777,
                m.len()
            ),
            Err(e) => format!("{}: {e}", seg.display()),
        }
    }

    /// Whether any iceoryx2 node of this channel's prefix and root path is alive.
    fn any_alive_node(&self) -> bool {
        let mut alive = false;
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if matches!(state, NodeState::Alive(_)) {
                alive = true;
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        alive
    }

    fn name(&self, suffix: &str) -> Result<ServiceName, IpcError> {
        ServiceName::new(&format!("{}/{}", self.namespace, suffix))
            .map_err(|e| err("service name", e))
    }

    /// Creates a node with iceoryx2's signal handling disabled (signals are ours), after removing
    /// what dead nodes (e.g. a SIGKILLed peer) left behind.
    ///
    /// Before that, iceoryx2's global segment is checked ([`crate::guard::check_global_segment`]):
    /// a corrupt one of ours is removed, one another user can misuse is an error naming the file
    /// and its owner. After it, the daemon's side makes the segment of its own prefix private.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, IpcError> {
        let node_name = NodeName::new(name).map_err(|e| err("node name", e))?;
        let prefix = self.prefix();
        let strict = !(self.tool && crate::guard::euid() == 0);
        let repair = !self.tool;
        match crate::guard::check_global_segment(&prefix, strict, repair, || self.any_alive_node())
        {
            Ok(crate::guard::SegmentState::Foreign(why)) if !self.tool => {
                tracing::warn!("{why}")
            }
            Ok(crate::guard::SegmentState::Removed(why)) => tracing::warn!("{why}"),
            Ok(_) => {}
            Err(e) => return Err(IpcError(e.0)),
        }
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err("create node", e))?;
        if !self.tool {
            if let Err(e) = crate::guard::make_global_segment_private(&prefix) {
                tracing::warn!("{e}");
            }
        }
        node.try_cleanup_dead_nodes();
        Ok(node)
    }

    /// The OP batch service.
    pub fn op_service(&self, node: &Node<ipc::Service>) -> Result<OpService, IpcError> {
        node.service_builder(&self.name("op")?)
            .publish_subscribe::<[OpSample]>()
            .user_header::<BatchHeader>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .max_publishers(MAX_PORTS)
            .max_subscribers(MAX_PORTS)
            .max_nodes(2 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| err("open op service", e))
    }

    /// The command batch service.
    pub fn cmd_service(&self, node: &Node<ipc::Service>) -> Result<CmdService, IpcError> {
        node.service_builder(&self.name("cmd")?)
            .publish_subscribe::<[Command]>()
            .user_header::<BatchHeader>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .max_publishers(MAX_PORTS)
            .max_subscribers(MAX_PORTS)
            .max_nodes(2 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| err("open cmd service", e))
    }

    /// An event service (`op/ready` or `cmd/ready`).
    pub fn event_service(
        &self,
        node: &Node<ipc::Service>,
        suffix: &str,
    ) -> Result<EventService, IpcError> {
        node.service_builder(&self.name(suffix)?)
            .event()
            .max_notifiers(MAX_PORTS)
            .max_listeners(MAX_PORTS)
            .max_nodes(2 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| err("open event service", e))
    }

    /// The control service: one request at a time per client, answered by one response.
    ///
    /// The limits are what `stictiond status`/`ctl` need. They matter because a server
    /// preallocates, on its heap, a reference counter for every response it could have in flight
    /// in each of its up to 255 resizable segments: clients × 2 × active requests × (response
    /// buffer + borrowed + loaned responses). iceoryx2's defaults (8 × 2 × 4 × 6 = 384) made that
    /// 0.78 MiB, resident from the start; these (4 × 2 × 2 × 3 = 48) make it 98 KiB.
    pub fn ctl_service(&self, node: &Node<ipc::Service>) -> Result<CtlService, IpcError> {
        node.service_builder(&self.name("ctl")?)
            .request_response::<ControlRequest, [u8]>()
            .max_clients(MAX_CONTROL_CLIENTS)
            .max_active_requests_per_client(2)
            .max_loaned_requests(1)
            .max_response_buffer_size(1)
            .max_borrowed_responses_per_pending_response(1)
            .max_servers(2)
            .max_nodes(2 * MAX_PORTS)
            .open_or_create()
            .map_err(|e| err("open ctl service", e))
    }
}

/// Publishes batches of `T` with a header, reusing one loan per send (no heap allocation).
pub struct BatchPublisher<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [T], BatchHeader>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    batch_seq: u64,
    pid: u32,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> BatchPublisher<T> {
    /// Sends `items` as one batch and notifies listeners.
    pub fn send(&mut self, items: &[T]) -> Result<(), IpcError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(items.len())
            .map_err(|e| err("loan", e))?;
        self.batch_seq += 1;
        *sample.user_header_mut() = BatchHeader {
            layout_version: LAYOUT_VERSION,
            sender_pid: self.pid,
            batch_seq: self.batch_seq,
            sent_ns: monotonic_ns(),
        };
        let sample = sample.write_from_slice(items);
        sample.send().map_err(|e| err("send", e))?;
        self.notifier.notify().map_err(|e| err("notify", e))?;
        Ok(())
    }
}

/// Builds a batch publisher on `service` with room for `max_items` per batch, notifying on `events`.
/// A larger batch grows its shared memory (in power-of-two steps).
pub fn batch_publisher<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    service: &publish_subscribe::PortFactory<ipc::Service, [T], BatchHeader>,
    events: &EventService,
    max_items: usize,
) -> Result<BatchPublisher<T>, IpcError> {
    batch_publisher_with(service, events, max_items, AllocationStrategy::PowerOfTwo)
}

/// Like [`batch_publisher`], but a batch of more than `max_items` fails instead of growing the
/// shared memory. A growable publisher preallocates, on its heap, bookkeeping for all 255
/// segments it might grow to (about 0.4 MiB with the services' limits, resident from the start);
/// a fixed one has one segment. For a sender whose batch size is known (the daemon: one command
/// per configured loop, its ports reopened when a reload adds loops).
pub fn fixed_batch_publisher<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    service: &publish_subscribe::PortFactory<ipc::Service, [T], BatchHeader>,
    events: &EventService,
    max_items: usize,
) -> Result<BatchPublisher<T>, IpcError> {
    batch_publisher_with(service, events, max_items, AllocationStrategy::Static)
}

fn batch_publisher_with<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    service: &publish_subscribe::PortFactory<ipc::Service, [T], BatchHeader>,
    events: &EventService,
    max_items: usize,
    strategy: AllocationStrategy,
) -> Result<BatchPublisher<T>, IpcError> {
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(max_items.max(1))
        .allocation_strategy(strategy)
        .max_loaned_samples(2)
        .create()
        .map_err(|e| err("create publisher", e))?;
    let notifier = events
        .notifier_builder()
        .create()
        .map_err(|e| err("create notifier", e))?;
    Ok(BatchPublisher {
        publisher,
        notifier,
        batch_seq: 0,
        pid: std::process::id(),
    })
}

/// Result of draining a subscriber.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct DrainStats {
    /// Batches received.
    pub batches: u64,
    /// Batches dropped for a wrong layout version.
    pub bad_version: u64,
}

/// Receives every pending batch on `subscriber`, calling `each` for every element of every batch
/// whose header has the right layout version, in arrival order, with the element's index in its batch.
pub fn drain<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    subscriber: &iceoryx2::port::subscriber::Subscriber<ipc::Service, [T], BatchHeader>,
    mut each: impl FnMut(&BatchHeader, usize, &T),
) -> Result<DrainStats, IpcError> {
    let mut stats = DrainStats::default();
    while let Some(sample) = subscriber.receive().map_err(|e| err("receive", e))? {
        let header = *sample.user_header();
        if header.layout_version != LAYOUT_VERSION {
            stats.bad_version += 1;
            continue;
        }
        stats.batches += 1;
        for (i, item) in sample.payload().iter().enumerate() {
            each(&header, i, item);
        }
    }
    Ok(stats)
}

/// Removes every iceoryx2 file named with `prefix` (in /dev/shm and under the default iceoryx2 root
/// path), and the node directories that this leaves empty. Only for prefixes no live process uses
/// (a finished test or demo); returns how many files and directories were removed.
pub fn remove_prefix_files(prefix: &str) -> usize {
    remove_prefix_files_in(prefix, None)
}

/// Like [`remove_prefix_files`], under `root_path` instead of the default root path when given.
pub fn remove_prefix_files_in(prefix: &str, root_path: Option<&std::path::Path>) -> usize {
    fn walk(dir: &std::path::Path, prefix: &str, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() {
                let before = *removed;
                walk(&p, prefix, removed);
                // A node's directory (root/nodes/<id>/) holds only that node's files: once they
                // are gone, the empty directory would be left behind for every node that ever
                // ran, and iceoryx2 lists them all at every node creation.
                if *removed > before && std::fs::remove_dir(&p).is_ok() {
                    *removed += 1;
                }
            } else if name.starts_with(prefix) && std::fs::remove_file(&p).is_ok() {
                *removed += 1;
            }
        }
    }
    let mut removed = 0;
    if prefix.is_empty() {
        return 0;
    }
    walk(std::path::Path::new("/dev/shm"), prefix, &mut removed);
    let root = match root_path {
        Some(r) => r.to_path_buf(),
        None => std::path::PathBuf::from(Config::default().global.root_path().to_string()),
    };
    walk(&root, prefix, &mut removed);
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_codes_name_the_methods_as_configuration_does() {
        use crate::compensator::Method;
        for m in [
            Method::None,
            Method::Knocker {
                amplitude: 1.0,
                pulse_width: 2,
                pulse_interval: 5,
            },
            Method::Sinusoid {
                amplitude: 1.0,
                omega: None,
                multiplier: None,
                period: Some(30.0),
            },
            Method::ConstantReinforcement { amplitude: 1.0 },
        ] {
            assert_eq!(method_name_of(method_code_of(&m)), m.name());
        }
        assert_eq!(method_name_of(200), "none");
    }

    #[test]
    fn control_request_round_trips_body() {
        let r = ControlRequest::new(request_kind::CONTROL, r#"{"loop":1}"#).unwrap();
        assert_eq!(r.body(), r#"{"loop":1}"#);
        assert!(ControlRequest::new(0, &"x".repeat(CONTROL_BODY_MAX + 1)).is_none());
    }

    #[test]
    fn batches_flow_between_ports() {
        let ch = Channel::new("unit", Some(&format!("t{}_", std::process::id()))).unwrap();
        let node = ch.node("unit_test").unwrap();
        let svc = ch.op_service(&node).unwrap();
        let ev = ch.event_service(&node, OP_READY).unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        let mut publ = batch_publisher(&svc, &ev, 2).unwrap();
        let items = [
            OpSample {
                loop_id: 1,
                seq: 7,
                op: 50.5,
                ..Default::default()
            },
            OpSample {
                loop_id: 2,
                seq: 9,
                op: 12.0,
                ..Default::default()
            },
        ];
        publ.send(&items).unwrap();
        // A larger batch than the initial slice length grows the segment.
        let many = vec![OpSample::default(); 100];
        publ.send(&many).unwrap();
        let mut got = Vec::new();
        let stats = drain(&sub, |h, _, s| got.push((h.batch_seq, *s))).unwrap();
        assert_eq!(stats.batches, 2);
        assert_eq!(got.len(), 102);
        assert_eq!(got[0].1, items[0]);
        assert_eq!(got[1].1.seq, 9);
        drop((publ, sub, ev, svc, node));
        assert!(remove_prefix_files(&format!("t{}_", std::process::id())) >= 1);
    }

    #[test]
    fn fixed_batch_publisher_refuses_a_larger_batch() {
        let prefix = format!("f{}_", std::process::id());
        let ch = Channel::new("unit_fixed", Some(&prefix)).unwrap();
        let node = ch.node("unit_fixed").unwrap();
        let svc = ch.cmd_service(&node).unwrap();
        let ev = ch.event_service(&node, CMD_READY).unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        let mut publ = fixed_batch_publisher(&svc, &ev, 3).unwrap();
        let items = [Command::default(); 3];
        publ.send(&items).unwrap();
        publ.send(&items[..1]).unwrap();
        assert!(publ.send(&[Command::default(); 4]).is_err());
        let mut n = 0;
        assert_eq!(drain(&sub, |_, _, _| n += 1).unwrap().batches, 2);
        assert_eq!(n, 4);
        drop((publ, sub, ev, svc, node));
        remove_prefix_files(&prefix);
    }
}
