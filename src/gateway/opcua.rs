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
//! to the daemon like over Modbus. Security: message security mode None; sessions are anonymous
//! only if `opcua.anonymous = true`, otherwise user name and password, the password encrypted with
//! the server's certificate (Basic256Sha256).

use super::state::{State, QUALITY_NO_COMMAND};
use crate::config::OpcUaConfig;
use crate::ipc::{method_code, monotonic_ns};
use opcua::crypto::SecurityPolicy;
use opcua::nodes::{ObjectBuilder, VariableBuilder};
use opcua::server::authenticator::{
    user_pass_security_policy_id, AuthManager, Password, UserToken,
};
use opcua::server::node_manager::memory::{simple_node_manager, SimpleNodeManager};
use opcua::server::{
    ServerBuilder, ServerEndpoint, ServerHandle, ServerUserToken, ANONYMOUS_USER_TOKEN_ID,
};
use opcua::types::{
    BuildInfo, DataTypeId, DataValue, DateTime, MessageSecurityMode, NodeId, NumericRange,
    ObjectId, QualifiedName, StatusCode, UAString, UserTokenPolicy, UserTokenType, Variant,
};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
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
        0 => StatusCode::Good,
        1 => StatusCode::UncertainLastUsableValue,
        3 => StatusCode::UncertainSubstituteValue,
        QUALITY_NO_COMMAND => StatusCode::BadNoCommunication,
        5 => StatusCode::BadInternalError,
        6 => StatusCode::BadConfigurationError,
        _ => StatusCode::Bad,
    }
}

/// The quality code a `Quality` status code stands for (inverse of [`status_of`]).
pub fn quality_of_status(s: StatusCode) -> u8 {
    if s == StatusCode::Good {
        0
    } else if s == StatusCode::UncertainLastUsableValue {
        1
    } else if s == StatusCode::UncertainSubstituteValue {
        3
    } else if s == StatusCode::BadNoCommunication {
        QUALITY_NO_COMMAND
    } else if s == StatusCode::BadInternalError {
        5
    } else if s == StatusCode::BadConfigurationError {
        6
    } else {
        2
    }
}

/// Name of a method code.
pub fn method_name(code: u8) -> &'static str {
    match code {
        method_code::KNOCKER => "knocker",
        method_code::SINUSOID => "sinusoid",
        method_code::CONSTANT_REINFORCEMENT => "constant_reinforcement",
        _ => "none",
    }
}

/// OPC UA counters.
#[derive(Debug, Default)]
pub struct OpcUaStats {
    /// Writes of OP/SP/PV accepted.
    pub writes: AtomicU64,
    /// Writes rejected (wrong type, index range).
    pub rejected: AtomicU64,
}

/// A built server, ready to run on its listener.
pub struct OpcUaServer {
    server: opcua::server::Server,
    handle: ServerHandle,
    listener: TcpListener,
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

/// User name/password checks, and the token policies the server advertises: unlike the library's
/// default (which names no policy, so clients send passwords in plain text on a None endpoint),
/// the user-name policy names Basic256Sha256, so clients encrypt the password with the server's
/// certificate.
struct Authenticator {
    anonymous: bool,
    users: Vec<(String, String)>,
}

/// Policy id of anonymous tokens (async-opcua's `POLICY_ID_ANONYMOUS`, which it checks).
const POLICY_ANONYMOUS: &str = "anonymous";

/// Compares without an early exit on the first differing byte.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[async_trait::async_trait]
impl AuthManager for Authenticator {
    async fn authenticate_anonymous_token(
        &self,
        _endpoint: &ServerEndpoint,
    ) -> Result<(), opcua::types::Error> {
        if self.anonymous {
            Ok(())
        } else {
            Err(opcua::types::Error::new(
                StatusCode::BadIdentityTokenRejected,
                "anonymous sessions are not allowed (opcua.anonymous = false)",
            ))
        }
    }

    async fn authenticate_username_identity_token(
        &self,
        _endpoint: &ServerEndpoint,
        username: &str,
        password: &Password,
    ) -> Result<UserToken, opcua::types::Error> {
        let mut found = None;
        for (i, (u, p)) in self.users.iter().enumerate() {
            if u == username && same_secret(p.as_bytes(), password.get().as_bytes()) {
                found = Some(i);
            }
        }
        found.map(|i| UserToken(format!("user{i}"))).ok_or_else(|| {
            tracing::warn!(user = %username, "OPC UA session refused: wrong user name or password");
            opcua::types::Error::new(
                StatusCode::BadUserAccessDenied,
                "wrong user name or password",
            )
        })
    }

    fn user_token_policies(&self, endpoint: &ServerEndpoint) -> Vec<UserTokenPolicy> {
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
        if !self.users.is_empty() {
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

/// Builds the server for `cfg` over `state` and binds its listener.
pub async fn build(
    cfg: &OpcUaConfig,
    state: Arc<State>,
    stats: Arc<OpcUaStats>,
) -> Result<OpcUaServer, OpcUaError> {
    let addr: SocketAddr = cfg
        .listen
        .parse()
        .map_err(|_| OpcUaError::Build(format!("bad opcua.listen {:?}", cfg.listen)))?;
    let mut token_ids: Vec<String> = Vec::new();
    if cfg.anonymous {
        token_ids.push(ANONYMOUS_USER_TOKEN_ID.to_string());
    }
    let mut builder = ServerBuilder::new()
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
        .certificate_path("own/cert.der")
        .private_key_path("private/private.pem")
        .create_sample_keypair(true)
        .trust_client_certs(false)
        .max_sessions(cfg.max_sessions)
        .with_authenticator(Arc::new(Authenticator {
            anonymous: cfg.anonymous,
            users: cfg
                .users
                .iter()
                .map(|u| (u.user.clone(), u.password.clone()))
                .collect(),
        }))
        .discovery_urls(vec!["/".to_owned()])
        .with_node_manager(simple_node_manager(
            opcua::server::diagnostics::NamespaceMetadata {
                namespace_uri: NAMESPACE_URI.to_owned(),
                ..Default::default()
            },
            "stictiond",
        ));
    for (i, u) in cfg.users.iter().enumerate() {
        let id = format!("user{i}");
        builder = builder.add_user_token(&id, ServerUserToken::user_pass(&u.user, &u.password));
        token_ids.push(id);
    }
    let mut endpoint = ServerEndpoint::new_none("/", &token_ids);
    if !cfg.users.is_empty() {
        // Passwords travel encrypted with the server's certificate, though messages are not.
        endpoint.password_security_policy = Some(SecurityPolicy::Basic256Sha256.to_str().into());
    }
    debug_assert_eq!(
        endpoint.security_mode,
        MessageSecurityMode::None.to_string()
    );
    let builder = builder
        .add_endpoint("none", endpoint)
        .default_endpoint("none");
    let (server, handle) = builder.build().map_err(OpcUaError::Build)?;
    let cert = std::path::Path::new(&cfg.pki_dir).join("own/cert.der");
    if !cfg.users.is_empty() && !cert.is_file() {
        // Without its key the server cannot decrypt passwords: refuse to start rather than
        // refuse every login.
        return Err(OpcUaError::Build(format!(
            "opcua.pki_dir: no server certificate at {} and none could be created there",
            cert.display()
        )));
    }
    populate(&handle, &state, &stats)?;
    let listener = TcpListener::bind(addr)
        .await
        .map_err(|source| OpcUaError::Bind { addr, source })?;
    Ok(OpcUaServer {
        server,
        handle,
        listener,
    })
}

impl OpcUaServer {
    /// A handle to stop the server (`cancel`).
    pub fn handle(&self) -> ServerHandle {
        self.handle.clone()
    }

    /// Serves until cancelled.
    pub async fn run(self) -> Result<(), String> {
        let _handle = self.handle;
        self.server.run_with(self.listener).await
    }
}

fn populate(
    handle: &ServerHandle,
    state: &Arc<State>,
    stats: &Arc<OpcUaStats>,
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
        let obj = NodeId::new(ns, l.tag.clone());
        ObjectBuilder::new(&obj, QualifiedName::new(ns, l.tag.as_str()), l.tag.as_str())
            .description(format!("stiction-compensated loop {}", l.id))
            .organized_by(ObjectId::ObjectsFolder)
            .insert(&mut *space);
        let var = |name: &str| NodeId::new(ns, format!("{}.{name}", l.tag));
        let add = |space: &mut opcua::server::address_space::AddressSpace,
                   name: &str,
                   data_type: DataTypeId,
                   initial: Variant,
                   writable: bool| {
            let mut b = VariableBuilder::new(&var(name), QualifiedName::new(ns, name), name)
                .data_type(data_type)
                .value(initial)
                .component_of(obj.clone());
            if writable {
                b = b.writable();
            }
            b.insert(space);
        };
        for name in ["OP", "SP", "PV"] {
            add(&mut space, name, DataTypeId::Double, 0.0f64.into(), true);
        }
        add(
            &mut space,
            "Command",
            DataTypeId::Double,
            0.0f64.into(),
            false,
        );
        add(
            &mut space,
            "CompensationTerm",
            DataTypeId::Double,
            0.0f64.into(),
            false,
        );
        add(
            &mut space,
            "Quality",
            DataTypeId::StatusCode,
            Variant::StatusCode(StatusCode::BadNoCommunication),
            false,
        );
        add(
            &mut space,
            "Method",
            DataTypeId::String,
            "none".into(),
            false,
        );
        add(
            &mut space,
            "Enabled",
            DataTypeId::Boolean,
            false.into(),
            false,
        );
        add(
            &mut space,
            "Heartbeat",
            DataTypeId::UInt32,
            0u32.into(),
            false,
        );
        add(&mut space, "OpSeq", DataTypeId::UInt64, 0u64.into(), false);
        add(
            &mut space,
            "CommandSeq",
            DataTypeId::UInt64,
            0u64.into(),
            false,
        );
        add(
            &mut space,
            "CommandAge",
            DataTypeId::Double,
            (-1.0f64).into(),
            false,
        );

        type Getter = fn(&super::state::View) -> Variant;
        let getters: [(&str, Getter); 12] = [
            ("OP", |v| v.op.into()),
            ("SP", |v| v.sp.into()),
            ("PV", |v| v.pv.into()),
            ("Command", |v| v.u.into()),
            ("CompensationTerm", |v| v.fk.into()),
            ("Quality", |v| Variant::StatusCode(status_of(v.quality))),
            ("Method", |v| method_name(v.method).into()),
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
            inner.add_read_callback(var(name), move |_range, _ts, _age| {
                Ok(DataValue::new_now(get(&st.view(i, monotonic_ns()))))
            });
        }
        for name in ["OP", "SP", "PV"] {
            let (st, stats) = (Arc::clone(state), Arc::clone(stats));
            let which = name.to_string();
            inner.add_write_callback(var(name), move |value, range: &NumericRange| {
                let Some(x) = number(&value).filter(|_| matches!(range, NumericRange::None)) else {
                    stats.rejected.fetch_add(1, Ordering::Relaxed);
                    return StatusCode::BadTypeMismatch;
                };
                match which.as_str() {
                    "OP" => st.write(i, Some(x), None, None),
                    "SP" => st.write(i, None, Some(x), None),
                    _ => st.write(i, None, None, Some(x)),
                };
                stats.writes.fetch_add(1, Ordering::Relaxed);
                StatusCode::Good
            });
        }
    }
    Ok(())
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
        assert!(status_of(QUALITY_NO_COMMAND).is_bad());
        assert!(status_of(200).is_bad());
        for q in [0, 1, 2, 3, QUALITY_NO_COMMAND, 5, 6] {
            assert_eq!(quality_of_status(status_of(q)), q);
        }
        for q in crate::loop_core::Quality::ALL {
            let code = q as u8;
            assert_eq!(quality_of_status(status_of(code)), code, "{}", q.name());
            assert_eq!(
                status_of(code).is_good(),
                q == crate::loop_core::Quality::Good
            );
            assert_eq!(crate::gateway::state::quality_name(code), q.name());
        }
        assert_eq!(method_name(method_code::SINUSOID), "sinusoid");
    }
}
