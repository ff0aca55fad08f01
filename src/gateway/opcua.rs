//! The OPC UA server (async-opcua): one object per loop under `Objects`, in the namespace
//! [`NAMESPACE_URI`], with node ids `ns=<that namespace>;s=<TAG>` and `s=<TAG>.<Variable>`.
//!
//! | variable          | type       | access     | meaning                                        |
//! |-------------------|------------|------------|------------------------------------------------|
//! | `OP`              | Double     | read/write | controller output; every write is one sample   |
//! | `SP`, `PV`        | Double     | read/write | monitoring only                                |
//! | `Command`         | Double     | read       | valve command u                                |
//! | `CompensationTerm`| Double     | read       | f_k                                            |
//! | `Quality`         | StatusCode | read       | Good / Uncertain… / Bad… (see [`status_of`])   |
//! | `Method`          | String     | read       | none, knocker, sinusoid, constant_reinforcement|
//! | `Enabled`         | Boolean    | read       | compensation switched on in the daemon         |
//! | `Heartbeat`       | UInt32     | read       | +1 per daemon command for this loop            |
//! | `OpSeq`           | UInt64     | read       | seq of the last OP sample                      |
//! | `CommandSeq`      | UInt64     | read       | seq of the OP the command answers              |
//! | `CommandAge`      | Double     | read       | ms since the last daemon command (-1: never)   |
//!
//! Values are read live from the shared state on every Read (and sampled for subscriptions).
//! A write of anything but a number to `OP`, `SP` or `PV` gets `BadTypeMismatch`; NaN is forwarded
//! to the daemon like over Modbus. On a `read_only` loop `OP`, `SP` and `PV` are not writable.
//!
//! Security: endpoints Sign and SignAndEncrypt for each policy of `opcua.security_policies`
//! (Basic256Sha256, Aes128_Sha256_RsaOaep, Aes256_Sha256_RsaPss by default); a None endpoint only
//! if that list names it, and never with a user-name token. Client certificates are checked
//! against `pki_dir/trusted` ([`super::pki`]). Passwords are checked against argon2 hashes, failed
//! logins lock the client address out ([`super::access::LoginGuard`], the address from the front
//! door, [`super::front`]), and every login, refusal and
//! accepted write is one `audit` log line.

use super::access::{escape, verify_password, LoginGuard, Verdict, DUMMY_HASH};
use super::front::{Front, FrontOptions, FrontStats, Peer, Peers};
use super::state::{LoopInfo, State};
use crate::config::{GatewayLoop, OpcUaConfig};
use crate::ipc::{method_name_of, monotonic_ns, quality_code};
use opcua::crypto::SecurityPolicy;
use opcua::nodes::{ObjectBuilder, VariableBuilder};
use opcua::server::address_space::AccessLevel;
use opcua::server::authenticator::{
    user_pass_security_policy_id, AuthManager, Password, UserToken,
};
use opcua::server::node_manager::memory::{
    simple_node_manager, SimpleNodeManager, SimpleNodeManagerImpl,
};
use opcua::server::{ServerBuilder, ServerEndpoint, ServerHandle};
use opcua::types::{
    BuildInfo, DataTypeId, DataValue, DateTime, MessageSecurityMode, NodeId, NumericRange,
    ObjectId, QualifiedName, StatusCode, UAString, UserTokenPolicy, UserTokenType, Variant,
};
use std::cell::RefCell;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::TcpListener;

/// Namespace URI of the gateway's nodes.
pub const NAMESPACE_URI: &str = "urn:stictiond:gateway";

/// The OPC UA status code shown in `Quality` for a quality code.
///
/// good → Good; stale_input → UncertainLastUsableValue; bypass → UncertainSubstituteValue;
/// bad_input → Bad; no_command → BadNoCommunication; bad_output → BadInternalError;
/// multiple_publishers → BadConfigurationError.
pub fn status_of(quality: u8) -> StatusCode {
    match quality {
        quality_code::GOOD => StatusCode::Good,
        quality_code::STALE_INPUT => StatusCode::UncertainLastUsableValue,
        quality_code::BYPASS => StatusCode::UncertainSubstituteValue,
        quality_code::NO_COMMAND => StatusCode::BadNoCommunication,
        quality_code::BAD_OUTPUT => StatusCode::BadInternalError,
        quality_code::MULTIPLE_PUBLISHERS => StatusCode::BadConfigurationError,
        _ => StatusCode::Bad,
    }
}

/// The quality code a `Quality` status code stands for (inverse of [`status_of`]).
pub fn quality_of_status(s: StatusCode) -> u8 {
    if s == StatusCode::Good {
        quality_code::GOOD
    } else if s == StatusCode::UncertainLastUsableValue {
        quality_code::STALE_INPUT
    } else if s == StatusCode::UncertainSubstituteValue {
        quality_code::BYPASS
    } else if s == StatusCode::BadNoCommunication {
        quality_code::NO_COMMAND
    } else if s == StatusCode::BadInternalError {
        quality_code::BAD_OUTPUT
    } else if s == StatusCode::BadConfigurationError {
        quality_code::MULTIPLE_PUBLISHERS
    } else {
        quality_code::BAD_INPUT
    }
}

/// OPC UA counters.
#[derive(Debug, Default)]
pub struct OpcUaStats {
    /// Writes of OP/SP/PV accepted.
    pub writes: AtomicU64,
    /// Writes rejected (wrong type, index range).
    pub rejected: AtomicU64,
    /// The front door's counters (connections refused, handshakes failed).
    pub front: Arc<FrontStats>,
}

/// A built server, ready to run on its listener.
pub struct OpcUaServer {
    server: opcua::server::Server,
    handle: ServerHandle,
    /// The library's own listener (loopback, reached only through the front).
    internal: TcpListener,
    /// The gateway's listener on `opcua.listen`.
    public: TcpListener,
    front: Front,
}

/// Why the OPC UA server could not start.
#[derive(Debug, thiserror::Error)]
pub enum OpcUaError {
    /// Binding the listen address failed.
    #[error("opcua.listen {addr}: {source}")]
    Bind {
        /// Address.
        addr: SocketAddr,
        /// OS error.
        source: std::io::Error,
    },
    /// The server library refused the configuration.
    #[error("OPC UA server: {0}")]
    Build(String),
}

/// User name/password checks against argon2 hashes, the lock-out of client addresses after
/// failed logins, and the token policies the server advertises: anonymous if allowed, user name
/// only on secure endpoints (so a password never crosses a None endpoint), naming the endpoint's
/// policy so clients encrypt the password with the server's certificate.
struct Authenticator {
    anonymous: bool,
    /// (user name, argon2 hash).
    users: Vec<(String, String)>,
    /// Failed logins per client address.
    guard: Arc<LoginGuard<IpAddr>>,
    /// Which client each library connection serves ([`super::front`]).
    peers: Arc<Peers>,
}

/// Policy id of anonymous tokens (async-opcua's `POLICY_ID_ANONYMOUS`, which it checks).
const POLICY_ANONYMOUS: &str = "anonymous";

thread_local! {
    /// The user of the request being served on this thread: set by the access-level check that
    /// async-opcua makes, synchronously, right before it calls a write callback.
    static CURRENT_USER: RefCell<String> = const { RefCell::new(String::new()) };
}

fn current_user() -> String {
    CURRENT_USER.with(|u| u.borrow().clone())
}

/// The user token of a login: the user name, the client's address and its certificate subject
/// (so each write's audit line can name all three), NUL-separated.
fn token_of(user: &str, peer: &Peer) -> UserToken {
    UserToken(format!("{user}\0{}\0{}", peer.addr, peer.subject()))
}

/// (user, peer, certificate subject) of a user token, for a log line (escaped).
fn who_of(token: &UserToken) -> (String, String, String) {
    if token.is_anonymous() {
        return ("(anonymous)".into(), "-".into(), "-".into());
    }
    let mut it = token.0.rsplitn(3, '\0');
    let (subject, peer, user) = (it.next(), it.next(), it.next());
    match (user, peer, subject) {
        (Some(u), Some(p), Some(s)) => (escape(u), escape(p), s.to_string()),
        _ => (escape(&token.0), "-".into(), "-".into()),
    }
}

fn secure(endpoint: &ServerEndpoint) -> bool {
    endpoint.security_mode != MessageSecurityMode::None.to_string()
}

#[async_trait::async_trait]
impl AuthManager for Authenticator {
    async fn authenticate_anonymous_token(
        &self,
        endpoint: &ServerEndpoint,
    ) -> Result<(), opcua::types::Error> {
        let peer = self.peers.current();
        let addr = peer
            .as_ref()
            .map_or("-".to_string(), |p| p.addr.to_string());
        let subject = peer.as_ref().map_or("-", |p| p.subject());
        if self.anonymous {
            tracing::info!(target: "stictiond::audit", audit = "login", protocol = "opcua", peer = %addr, subject, user = "(anonymous)", endpoint = %endpoint.security_policy, mode = %endpoint.security_mode, "OPC UA session activated");
            Ok(())
        } else {
            tracing::warn!(target: "stictiond::audit", audit = "login_refused", protocol = "opcua", peer = %addr, subject, user = "(anonymous)", reason = "anonymous not allowed", "OPC UA session refused");
            Err(opcua::types::Error::new(
                StatusCode::BadIdentityTokenRejected,
                "anonymous sessions are not allowed (opcua.anonymous = false)",
            ))
        }
    }

    async fn authenticate_username_identity_token(
        &self,
        endpoint: &ServerEndpoint,
        username: &str,
        password: &Password,
    ) -> Result<UserToken, opcua::types::Error> {
        let user = escape(username);
        let denied = |reason: &str| {
            opcua::types::Error::new(StatusCode::BadUserAccessDenied, reason.to_string())
        };
        let Some(peer) = self.peers.current() else {
            tracing::warn!(target: "stictiond::audit", audit = "login_refused", protocol = "opcua", peer = "-", user = %user, reason = "connection not through the gateway's front door", "OPC UA session refused");
            return Err(denied("connection not identified"));
        };
        let (addr, subject) = (peer.addr, peer.subject());
        if !secure(endpoint) {
            tracing::warn!(target: "stictiond::audit", audit = "login_refused", protocol = "opcua", peer = %addr, subject, user = %user, reason = "user name over a None endpoint", "OPC UA session refused");
            return Err(denied("user names are accepted over secure endpoints only"));
        }
        let key = addr.ip();
        if let Verdict::Locked(left) = self.guard.check(&key, Instant::now()) {
            tracing::warn!(target: "stictiond::audit", audit = "login_refused", protocol = "opcua", peer = %addr, subject, user = %user, reason = "address locked out", locked_for_s = left.as_secs_f64().ceil(), "OPC UA session refused");
            return Err(denied("too many failed logins: locked out for a while"));
        }
        let known = self.users.iter().position(|(u, _)| u == username);
        let hash = known.map_or(DUMMY_HASH.to_string(), |i| self.users[i].1.clone());
        let pw = password.get().to_string();
        // argon2 costs tens of milliseconds: off the I/O threads.
        let ok = tokio::task::spawn_blocking(move || verify_password(&pw, &hash))
            .await
            .unwrap_or(false)
            && known.is_some();
        if ok {
            self.guard.succeeded(&key);
            tracing::info!(target: "stictiond::audit", audit = "login", protocol = "opcua", peer = %addr, subject, user = %user, endpoint = %endpoint.security_policy, mode = %endpoint.security_mode, "OPC UA session activated");
            Ok(token_of(username, &peer))
        } else {
            let (failures, locked) = self.guard.failed(&key, Instant::now());
            tracing::warn!(target: "stictiond::audit", audit = "login_refused", protocol = "opcua", peer = %addr, subject, user = %user, reason = "wrong user name or password", failures, locked, "OPC UA session refused");
            Err(denied("wrong user name or password"))
        }
    }

    fn effective_user_access_level(
        &self,
        token: &UserToken,
        user_access_level: AccessLevel,
        _node_id: &NodeId,
    ) -> AccessLevel {
        CURRENT_USER.with(|u| {
            let mut u = u.borrow_mut();
            if u.as_str() != token.0 {
                u.clear();
                u.push_str(&token.0);
            }
        });
        user_access_level
    }

    /// True with any user configured, on every endpoint: a user-name token sent to a None
    /// endpoint anyway (not advertised there) reaches [`Self::authenticate_username_identity_token`],
    /// which refuses it with an audit line.
    fn supports_user_pass(&self, _endpoint: &ServerEndpoint) -> bool {
        !self.users.is_empty()
    }

    /// Also tells the front door which library task serves the client whose HELLO it forwards
    /// (the library describes its endpoints, from that task, while it answers the HELLO).
    fn user_token_policies(&self, endpoint: &ServerEndpoint) -> Vec<UserTokenPolicy> {
        self.peers.note_task();
        let mut out = Vec::new();
        if self.anonymous {
            out.push(UserTokenPolicy {
                policy_id: POLICY_ANONYMOUS.into(),
                token_type: UserTokenType::Anonymous,
                issued_token_type: UAString::null(),
                issuer_endpoint_url: UAString::null(),
                security_policy_uri: UAString::null(),
            });
        }
        if !self.users.is_empty() && secure(endpoint) {
            out.push(UserTokenPolicy {
                policy_id: user_pass_security_policy_id(endpoint),
                token_type: UserTokenType::UserName,
                issued_token_type: UAString::null(),
                issuer_endpoint_url: UAString::null(),
                security_policy_uri: endpoint.password_security_policy().to_uri().into(),
            });
        }
        out
    }
}

/// The library's policy for a configured name (validated: one of
/// [`crate::config::SECURITY_POLICIES`] or `None`).
pub fn policy_of(name: &str) -> SecurityPolicy {
    match name {
        "Basic256Sha256" => SecurityPolicy::Basic256Sha256,
        "Aes128_Sha256_RsaOaep" => SecurityPolicy::Aes128Sha256RsaOaep,
        "Aes256_Sha256_RsaPss" => SecurityPolicy::Aes256Sha256RsaPss,
        "None" => SecurityPolicy::None,
        _ => SecurityPolicy::Unknown,
    }
}

/// Reads each user's hash (inline, or from its `password_hash_file`), naming the key on failure.
pub fn user_hashes(cfg: &OpcUaConfig) -> Result<Vec<(String, String)>, (String, String)> {
    let mut out = Vec::new();
    for (i, u) in cfg.users.iter().enumerate() {
        let hash = match (&u.password_hash, u.hash_file_path()) {
            (Some(h), _) => h.trim().to_string(),
            (None, Some(path)) => {
                let key = format!("opcua.user[{i}].password_hash_file");
                let text = std::fs::read_to_string(&path)
                    .map_err(|e| (key.clone(), format!("{}: {e}", path.display())))?;
                let h = text.trim().to_string();
                super::access::check_hash(&h)
                    .map_err(|r| (key, format!("{}: {r}", path.display())))?;
                h
            }
            (None, None) => String::new(),
        };
        out.push((u.user.clone(), hash));
    }
    Ok(out)
}

fn number(v: &DataValue) -> Option<f64> {
    match v.value.as_ref()? {
        Variant::Double(x) => Some(*x),
        Variant::Float(x) => Some(*x as f64),
        other @ (Variant::SByte(_)
        | Variant::Byte(_)
        | Variant::Int16(_)
        | Variant::UInt16(_)
        | Variant::Int32(_)
        | Variant::UInt32(_)
        | Variant::Int64(_)
        | Variant::UInt64(_)) => other.as_f64(),
        _ => None,
    }
}

/// Creates the server's own certificate if there is none (logged), and warns when it expires
/// within 30 days.
fn check_own_certificate(cfg: &OpcUaConfig) -> Result<(), OpcUaError> {
    let (own, created) =
        super::pki::ensure_own(cfg).map_err(|e| OpcUaError::Build(e.to_string()))?;
    if created {
        tracing::info!(pki_dir = %cfg.pki_dir, thumbprint = %own.thumbprint().as_hex_string(), "OPC UA server certificate created");
    }
    if let Ok(until) = own.not_after() {
        let left = until.timestamp() - DateTime::now().as_chrono().timestamp();
        if left < 30 * 86400 {
            tracing::warn!(not_after = %DateTime::from(until), "the OPC UA server certificate expires within 30 days (or has): `stictiond-gateway pki renew`");
        }
    }
    Ok(())
}

/// One endpoint per configured policy and mode (`None` only unsecured; the others sign, and sign
/// and encrypt); the first is the default.
fn with_endpoints(mut builder: ServerBuilder, policies: &[String]) -> ServerBuilder {
    let mut first = None;
    for name in policies {
        let policy = policy_of(name);
        let modes: &[MessageSecurityMode] = if policy == SecurityPolicy::None {
            &[MessageSecurityMode::None]
        } else {
            &[
                MessageSecurityMode::Sign,
                MessageSecurityMode::SignAndEncrypt,
            ]
        };
        for &mode in modes {
            let id = format!("{name}-{mode}");
            builder = builder.add_endpoint(&id, ServerEndpoint::new("/", policy, mode, &[]));
            first.get_or_insert(id);
        }
    }
    builder.default_endpoint(first.expect("validated: at least one policy"))
}

/// Builds the server for `cfg` over `state` and binds its listener.
pub async fn build(
    cfg: &OpcUaConfig,
    loops: &[GatewayLoop],
    state: Arc<State>,
    stats: Arc<OpcUaStats>,
) -> Result<OpcUaServer, OpcUaError> {
    let addr: SocketAddr = cfg
        .listen
        .parse()
        .map_err(|_| OpcUaError::Build(format!("bad opcua.listen {:?}", cfg.listen)))?;
    let users = user_hashes(cfg).map_err(|(k, r)| OpcUaError::Build(format!("{k}: {r}")))?;
    check_own_certificate(cfg)?;
    let guard = Arc::new(LoginGuard::new(
        cfg.login_max_failures,
        Duration::from_secs_f64(cfg.login_lockout_s),
    ));
    let peers = Arc::new(Peers::default());
    let builder = ServerBuilder::new()
        .application_name("stictiond gateway")
        .application_uri("urn:stictiond:gateway:server")
        .product_uri("urn:stictiond")
        .build_info(BuildInfo {
            product_uri: "urn:stictiond".into(),
            manufacturer_name: "stictiond".into(),
            product_name: "stictiond gateway".into(),
            software_version: env!("CARGO_PKG_VERSION").into(),
            build_number: "0".into(),
            build_date: DateTime::now(),
        })
        .host(addr.ip().to_string())
        .port(addr.port())
        .pki_dir(&cfg.pki_dir)
        .certificate_path(super::pki::OWN_CERT)
        .private_key_path(super::pki::OWN_KEY)
        .create_sample_keypair(false)
        .trust_client_certs(false)
        .check_cert_time(true)
        .max_sessions(cfg.max_sessions)
        .max_session_timeout_ms((cfg.session_timeout_s * 1000.0) as u64)
        .with_authenticator(Arc::new(Authenticator {
            anonymous: cfg.anonymous,
            users,
            guard,
            peers: Arc::clone(&peers),
        }))
        .discovery_urls(vec!["/".to_owned()])
        .with_node_manager(simple_node_manager(
            opcua::server::diagnostics::NamespaceMetadata {
                namespace_uri: NAMESPACE_URI.to_owned(),
                ..Default::default()
            },
            "stictiond",
        ));
    let builder = with_endpoints(builder, &cfg.security_policies);
    let (server, handle) = builder.build().map_err(OpcUaError::Build)?;
    populate(&handle, &state, &stats, loops)?;
    let public = TcpListener::bind(addr)
        .await
        .map_err(|source| OpcUaError::Bind { addr, source })?;
    let loopback = SocketAddr::from(([127, 0, 0, 1], 0));
    let internal = TcpListener::bind(loopback)
        .await
        .map_err(|source| OpcUaError::Bind {
            addr: loopback,
            source,
        })?;
    let internal_addr = internal
        .local_addr()
        .map_err(|e| OpcUaError::Build(format!("internal listener: {e}")))?;
    let front = Front::new(
        internal_addr,
        peers,
        FrontOptions::of(cfg),
        Arc::clone(&stats.front),
    );
    Ok(OpcUaServer {
        server,
        handle,
        internal,
        public,
        front,
    })
}

impl OpcUaServer {
    /// A handle to stop the server (`cancel`).
    pub fn handle(&self) -> ServerHandle {
        self.handle.clone()
    }

    /// Serves until cancelled: the library on its loopback listener, clients through the front.
    pub async fn run(self) -> Result<(), String> {
        let info = Arc::clone(self.handle.info());
        let internal_port = self
            .internal
            .local_addr()
            .map_err(|e| e.to_string())?
            .port();
        let public_port = self.public.local_addr().map_err(|e| e.to_string())?.port();
        let server = self.server.run_with(self.internal);
        tokio::pin!(server);
        // The library describes its endpoints with the port it listens on: once it has stored
        // that, it is told the public one (the only one clients see).
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            tokio::select! {
                r = &mut server => return r,
                _ = tokio::time::sleep(Duration::from_millis(2)) => {}
            }
            if info.port.load(Ordering::Relaxed) == internal_port || Instant::now() > until {
                info.port.store(public_port, Ordering::Relaxed);
                break;
            }
        }
        let front = self.front.serve(self.public);
        tokio::select! {
            r = &mut server => r,
            _ = front => Ok(()),
        }
    }
}

/// The address space: one object per loop with its variables, their read callbacks (the live
/// view of the state) and, unless the loop is read-only, the write callbacks of OP, SP and PV.
fn populate(
    handle: &ServerHandle,
    state: &Arc<State>,
    stats: &Arc<OpcUaStats>,
    loops: &[GatewayLoop],
) -> Result<(), OpcUaError> {
    let nm = handle
        .node_managers()
        .get_of_type::<SimpleNodeManager>()
        .ok_or_else(|| OpcUaError::Build("no simple node manager".into()))?;
    let ns = handle
        .get_namespace_index(NAMESPACE_URI)
        .ok_or_else(|| OpcUaError::Build("namespace not registered".into()))?;
    let mut space = nm.address_space().write();
    let inner = nm.inner();
    for (i, l) in state.loops().iter().enumerate() {
        let writable = !loops.get(i).is_some_and(|c| c.read_only);
        add_loop_nodes(&mut space, ns, l, writable);
        add_read_callbacks(inner, ns, state, i);
        if writable {
            add_write_callbacks(inner, ns, state, stats, i);
        }
    }
    Ok(())
}

/// Loop `l`'s object and its variables (OP, SP and PV writable if `writable`).
fn add_loop_nodes(
    space: &mut opcua::server::address_space::AddressSpace,
    ns: u16,
    l: &LoopInfo,
    writable: bool,
) {
    let obj = NodeId::new(ns, l.tag.clone());
    ObjectBuilder::new(&obj, QualifiedName::new(ns, l.tag.as_str()), l.tag.as_str())
        .description(format!("stiction-compensated loop {}", l.id))
        .organized_by(ObjectId::ObjectsFolder)
        .insert(space);
    let vars: [(&str, DataTypeId, Variant, bool); 12] = [
        ("OP", DataTypeId::Double, 0.0f64.into(), writable),
        ("SP", DataTypeId::Double, 0.0f64.into(), writable),
        ("PV", DataTypeId::Double, 0.0f64.into(), writable),
        ("Command", DataTypeId::Double, 0.0f64.into(), false),
        ("CompensationTerm", DataTypeId::Double, 0.0f64.into(), false),
        (
            "Quality",
            DataTypeId::StatusCode,
            Variant::StatusCode(StatusCode::BadNoCommunication),
            false,
        ),
        ("Method", DataTypeId::String, "none".into(), false),
        ("Enabled", DataTypeId::Boolean, false.into(), false),
        ("Heartbeat", DataTypeId::UInt32, 0u32.into(), false),
        ("OpSeq", DataTypeId::UInt64, 0u64.into(), false),
        ("CommandSeq", DataTypeId::UInt64, 0u64.into(), false),
        ("CommandAge", DataTypeId::Double, (-1.0f64).into(), false),
    ];
    for (name, data_type, initial, writable) in vars {
        let var = NodeId::new(ns, format!("{}.{name}", l.tag));
        let mut b = VariableBuilder::new(&var, QualifiedName::new(ns, name), name)
            .data_type(data_type)
            .value(initial)
            .component_of(obj.clone());
        if writable {
            b = b.writable();
        }
        b.insert(space);
    }
}

/// Every variable of loop `i` reads the state's current view of the loop.
fn add_read_callbacks(inner: &SimpleNodeManagerImpl, ns: u16, state: &Arc<State>, i: usize) {
    let tag = &state.loops()[i].tag;
    type Getter = fn(&super::state::View) -> Variant;
    let getters: [(&str, Getter); 12] = [
        ("OP", |v| v.op.into()),
        ("SP", |v| v.sp.into()),
        ("PV", |v| v.pv.into()),
        ("Command", |v| v.u.into()),
        ("CompensationTerm", |v| v.fk.into()),
        ("Quality", |v| Variant::StatusCode(status_of(v.quality))),
        ("Method", |v| method_name_of(v.method).into()),
        ("Enabled", |v| (v.enabled != 0).into()),
        ("Heartbeat", |v| v.heartbeat.into()),
        ("OpSeq", |v| v.op_seq.into()),
        ("CommandSeq", |v| v.cmd_seq.into()),
        ("CommandAge", |v| {
            v.cmd_age_ms.map_or(-1.0, |a| a as f64).into()
        }),
    ];
    for (name, get) in getters {
        let st = Arc::clone(state);
        inner.add_read_callback(
            NodeId::new(ns, format!("{tag}.{name}")),
            move |_range, _ts, _age| Ok(DataValue::new_now(get(&st.view(i, monotonic_ns())))),
        );
    }
}

/// OP, SP and PV of loop `i` take a number and write it to the state, audited.
fn add_write_callbacks(
    inner: &SimpleNodeManagerImpl,
    ns: u16,
    state: &Arc<State>,
    stats: &Arc<OpcUaStats>,
    i: usize,
) {
    let l = &state.loops()[i];
    for name in ["OP", "SP", "PV"] {
        let (st, stats) = (Arc::clone(state), Arc::clone(stats));
        let which = name.to_string();
        let tag = l.tag.clone();
        inner.add_write_callback(NodeId::new(ns, format!("{}.{name}", l.tag)), move |value, range: &NumericRange| {
            let (user, peer, subject) = who_of(&UserToken(current_user()));
            let Some(x) = number(&value).filter(|_| matches!(range, NumericRange::None)) else {
                stats.rejected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(target: "stictiond::audit", audit = "write_refused", protocol = "opcua", peer = %peer, subject = %subject, user = %user, r#loop = %tag, var = %which, reason = "not a number", "OPC UA write refused");
                return StatusCode::BadTypeMismatch;
            };
            let before = st.view(i, monotonic_ns());
            let old = match which.as_str() {
                "OP" => {
                    st.write(i, Some(x), None, None);
                    before.op
                }
                "SP" => {
                    st.write(i, None, Some(x), None);
                    before.sp
                }
                _ => {
                    st.write(i, None, None, Some(x));
                    before.pv
                }
            };
            stats.writes.fetch_add(1, Ordering::Relaxed);
            tracing::info!(target: "stictiond::audit", audit = "write", protocol = "opcua", peer = %peer, subject = %subject, user = %user, r#loop = %tag, var = %which, old, new = x, "OPC UA write accepted");
            StatusCode::Good
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qualities_map_to_status_code_severities() {
        assert!(status_of(0).is_good());
        assert!(status_of(1).is_uncertain());
        assert!(status_of(3).is_uncertain());
        assert!(status_of(2).is_bad());
        assert!(status_of(quality_code::NO_COMMAND).is_bad());
        assert!(status_of(200).is_bad());
        for q in [0, 1, 2, 3, quality_code::NO_COMMAND, 5, 6] {
            assert_eq!(quality_of_status(status_of(q)), q);
        }
        for q in stictiond_core::loop_core::Quality::ALL {
            let code = q as u8;
            assert_eq!(quality_of_status(status_of(code)), code, "{}", q.name());
            assert_eq!(
                status_of(code).is_good(),
                q == stictiond_core::loop_core::Quality::Good
            );
        }
    }
}
