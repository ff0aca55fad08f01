//! Configuration of the DCS gateway (`stictiond-gateway`); the plant simulator's gateway client
//! (`[hil.gateway]`) and the Modbus map constants both share are in the core's `config::hil`. Every
//! key is documented in `docs/gateway.md`.

use serde::{Deserialize, Serialize};
pub use stictiond_shell::config::*;

/// Top-level gateway configuration.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    /// Behaviour common to both protocols.
    #[serde(default)]
    pub gateway: GatewaySection,
    /// iceoryx2 channel to the daemon (must match the daemon's `[ipc]`).
    #[serde(default)]
    pub ipc: IpcConfig,
    /// Logging.
    #[serde(default)]
    pub log: LogConfig,
    /// The Modbus TCP server.
    #[serde(default)]
    pub modbus: ModbusConfig,
    /// The OPC UA server.
    #[serde(default)]
    pub opcua: OpcUaConfig,
    /// The loops bridged between the DCS and the daemon.
    #[serde(rename = "loop", default)]
    pub loops: Vec<GatewayLoop>,
}

/// `[gateway]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GatewaySection {
    /// A command older than this (no command from the daemon for this long) is not shown: the
    /// gateway shows quality `no_command`, u = the DCS's own OP and f_k = 0, ms.
    #[serde(default = "default_command_timeout_ms")]
    pub command_timeout_ms: u64,
}

fn default_command_timeout_ms() -> u64 {
    3000
}

impl Default for GatewaySection {
    fn default() -> Self {
        GatewaySection {
            command_timeout_ms: default_command_timeout_ms(),
        }
    }
}

/// `[modbus]`: the Modbus TCP server the DCS talks to.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModbusConfig {
    /// Serve Modbus TCP.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// Address and port to listen on.
    #[serde(default = "default_modbus_listen")]
    pub listen: String,
    /// Word order of 32-bit values (float32 and uint32).
    #[serde(default)]
    pub word_order: WordOrder,
    /// Most simultaneous client connections; more are closed at once.
    #[serde(default = "default_max_connections")]
    pub max_connections: usize,
    /// A connection that sends nothing for this long is closed, s.
    #[serde(default = "default_idle_timeout_s")]
    pub idle_timeout_s: f64,
    /// Clients allowed to connect: addresses (`10.0.0.5`) and CIDR ranges (`10.0.0.0/24`); any
    /// other peer is closed on accept. Empty: nobody.
    #[serde(default = "default_allow")]
    pub allow: Vec<String>,
    /// Most simultaneous connections from one address.
    #[serde(default = "default_max_connections_per_address")]
    pub max_connections_per_address: usize,
    /// A request frame must be complete this long after its first byte, s (a trickled frame is
    /// closed even though bytes keep coming).
    #[serde(default = "default_frame_timeout_s")]
    pub frame_timeout_s: f64,
    /// Addresses and CIDR ranges of the DCS: they may use the last `dcs_reserved_connections`
    /// connection slots, which other allowed clients cannot take.
    #[serde(default)]
    pub dcs: Vec<String>,
    /// Connection slots (of `max_connections`) only `dcs` addresses may use.
    #[serde(default)]
    pub dcs_reserved_connections: usize,
}

fn yes() -> bool {
    true
}
fn default_max_connections() -> usize {
    16
}
fn default_idle_timeout_s() -> f64 {
    60.0
}
fn default_allow() -> Vec<String> {
    vec!["127.0.0.1".into(), "::1".into()]
}
fn default_max_connections_per_address() -> usize {
    4
}
fn default_frame_timeout_s() -> f64 {
    2.0
}

impl Default for ModbusConfig {
    fn default() -> Self {
        ModbusConfig {
            enabled: true,
            listen: default_modbus_listen(),
            word_order: WordOrder::default(),
            max_connections: default_max_connections(),
            idle_timeout_s: default_idle_timeout_s(),
            allow: default_allow(),
            max_connections_per_address: default_max_connections_per_address(),
            frame_timeout_s: default_frame_timeout_s(),
            dcs: Vec::new(),
            dcs_reserved_connections: 0,
        }
    }
}

/// One OPC UA user: a user name and the argon2 hash of its password (never the password).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OpcUaUser {
    /// User name.
    pub user: String,
    /// The password's hash (PHC string `$argon2id$…`, from `stictiond-gateway hash-password`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub password_hash: Option<String>,
    /// A file holding the hash instead (relative: in `$CREDENTIALS_DIRECTORY`, systemd's
    /// `LoadCredential=`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub password_hash_file: Option<String>,
    /// Refused: a clear-text password. Only here to name the key in the error.
    #[serde(default, skip_serializing)]
    pub password: Option<String>,
}

impl OpcUaUser {
    /// Where `password_hash_file` is: as written if absolute, else in `$CREDENTIALS_DIRECTORY`
    /// (or the working directory without one).
    pub fn hash_file_path(&self) -> Option<std::path::PathBuf> {
        Some(super::access::credential_path(
            self.password_hash_file.as_deref()?,
        ))
    }
}

/// `[opcua]`: the OPC UA server the DCS talks to.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OpcUaConfig {
    /// Serve OPC UA.
    #[serde(default)]
    pub enabled: bool,
    /// Address and port to listen on (the endpoint is `opc.tcp://<listen>/`).
    #[serde(default = "default_opcua_listen")]
    pub listen: String,
    /// Accept anonymous sessions.
    #[serde(default)]
    pub anonymous: bool,
    /// Users allowed to open a session with user name and password.
    #[serde(default, rename = "user")]
    pub users: Vec<OpcUaUser>,
    /// Directory of the server's certificate and key (created, with a self-signed certificate,
    /// when users are configured: passwords travel encrypted with it).
    #[serde(default = "default_pki_dir")]
    pub pki_dir: String,
    /// Most simultaneous sessions.
    #[serde(default = "default_max_sessions")]
    pub max_sessions: usize,
    /// Security policies offered, each with Sign and SignAndEncrypt endpoints. `"None"` (no
    /// security at all, never with a user name) only if listed here by name.
    #[serde(default = "default_security_policies")]
    pub security_policies: Vec<String>,
    /// Host names and addresses put into the server certificate besides the listen address,
    /// `localhost` and this machine's name (the names clients use to reach the gateway).
    #[serde(default)]
    pub host_names: Vec<String>,
    /// Validity of a server certificate created at first start or by `pki renew`, days.
    #[serde(default = "default_certificate_days")]
    pub certificate_days: u32,
    /// Failed logins from one client before it is locked out.
    #[serde(default = "default_login_max_failures")]
    pub login_max_failures: u32,
    /// How long a locked-out client is refused, s.
    #[serde(default = "default_login_lockout_s")]
    pub login_lockout_s: f64,
    /// A session the client stops using expires after this long (the longest timeout a client
    /// may ask for), s.
    #[serde(default = "default_session_timeout_s")]
    pub session_timeout_s: f64,
    /// Most simultaneous OPC UA connections (the gateway's front door refuses more on accept).
    #[serde(default = "default_opcua_max_connections")]
    pub max_connections: usize,
    /// Most simultaneous OPC UA connections from one address.
    #[serde(default = "default_max_connections_per_address")]
    pub max_connections_per_address: usize,
    /// Addresses and CIDR ranges of the DCS: they may use the last `dcs_reserved_connections`
    /// connection slots.
    #[serde(default)]
    pub dcs: Vec<String>,
    /// Connection slots (of `max_connections`) only `dcs` addresses may use.
    #[serde(default)]
    pub dcs_reserved_connections: usize,
    /// The HELLO and the OpenSecureChannel request must each be complete this long after the
    /// previous step (connect, the server's answer), s.
    #[serde(default = "default_handshake_timeout_s")]
    pub handshake_timeout_s: f64,
}

fn default_opcua_max_connections() -> usize {
    32
}
fn default_handshake_timeout_s() -> f64 {
    5.0
}

fn default_opcua_listen() -> String {
    "127.0.0.1:4840".into()
}
fn default_pki_dir() -> String {
    "pki".into()
}
fn default_max_sessions() -> usize {
    16
}
fn default_security_policies() -> Vec<String> {
    SECURITY_POLICIES.iter().map(|s| s.to_string()).collect()
}
fn default_certificate_days() -> u32 {
    730
}
fn default_login_max_failures() -> u32 {
    5
}
fn default_login_lockout_s() -> f64 {
    60.0
}
fn default_session_timeout_s() -> f64 {
    60.0
}

impl Default for OpcUaConfig {
    fn default() -> Self {
        OpcUaConfig {
            enabled: false,
            listen: default_opcua_listen(),
            anonymous: false,
            users: Vec::new(),
            pki_dir: default_pki_dir(),
            max_sessions: default_max_sessions(),
            security_policies: default_security_policies(),
            host_names: Vec::new(),
            certificate_days: default_certificate_days(),
            login_max_failures: default_login_max_failures(),
            login_lockout_s: default_login_lockout_s(),
            session_timeout_s: default_session_timeout_s(),
            max_connections: default_opcua_max_connections(),
            max_connections_per_address: default_max_connections_per_address(),
            dcs: Vec::new(),
            dcs_reserved_connections: 0,
            handshake_timeout_s: default_handshake_timeout_s(),
        }
    }
}

/// `[[loop]]`: one loop bridged by the gateway.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GatewayLoop {
    /// Loop id on the wire (the daemon's `loop.id`).
    pub id: u32,
    /// Tag, used as the OPC UA object name (default `LOOP<id>`).
    #[serde(default)]
    pub name: String,
    /// First holding register of this loop's block of 32 (default: 32 × its position in the list).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modbus_base: Option<u16>,
    /// Monitoring only: OP, SP and PV cannot be written (Modbus: exception 02, OPC UA: not
    /// writable).
    #[serde(default)]
    pub read_only: bool,
}

impl GatewayLoop {
    /// The tag: `name`, or `LOOP<id>` when empty.
    pub fn tag(&self) -> String {
        if self.name.is_empty() {
            format!("LOOP{}", self.id)
        } else {
            self.name.clone()
        }
    }
}

impl GatewayConfig {
    /// The first register of loop `i`'s block (configured, or `32 i`).
    pub fn modbus_base(&self, i: usize) -> u16 {
        self.loops[i]
            .modbus_base
            .unwrap_or((i as u32 * MODBUS_BLOCK_LEN as u32).min(u16::MAX as u32) as u16)
    }
}

/// The checks of a gateway configuration, in the order the first failure is reported.
impl Validate for GatewayConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.validate_gateway_ipc_log()?;
        let (m, o) = (&self.modbus, &self.opcua);
        let modbus_addr = parse_listen(&m.listen, "modbus.listen")?;
        validate_modbus(m)?;
        let opcua_addr = parse_listen(&o.listen, "opcua.listen")?;
        validate_opcua_security(o)?;
        validate_opcua_connections(o)?;
        if o.enabled {
            check(o.anonymous || !o.users.is_empty(), "opcua.user", || {
                "with opcua.anonymous = false at least one [[opcua.user]] is needed".into()
            })?;
            if m.enabled {
                check(opcua_addr != modbus_addr, "opcua.listen", || {
                    format!("is the same address as modbus.listen ({modbus_addr})")
                })?;
            }
        }
        validate_opcua_users(&o.users)?;
        check(!o.pki_dir.is_empty(), "opcua.pki_dir", || {
            "must not be empty".into()
        })?;
        printable(&o.pki_dir, "opcua.pki_dir")?;
        check(
            o.max_sessions >= 1 && o.max_sessions <= 1024,
            "opcua.max_sessions",
            || format!("must be between 1 and 1024, got {}", o.max_sessions),
        )?;
        self.validate_loops()
    }
}

impl GatewayConfig {
    /// `[gateway]`, `[ipc]`, `[log]`, and that at least one server is on.
    fn validate_gateway_ipc_log(&self) -> Result<(), Invalid> {
        check(
            self.gateway.command_timeout_ms >= 1 && self.gateway.command_timeout_ms <= 3_600_000,
            "gateway.command_timeout_ms",
            || {
                format!(
                    "must be between 1 and 3600000 ms, got {}",
                    self.gateway.command_timeout_ms
                )
            },
        )?;
        validate_namespace(&self.ipc.namespace, "ipc.namespace")?;
        if let Some(p) = &self.ipc.prefix {
            check(
                !p.is_empty()
                    && p.len() <= 32
                    && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
                "ipc.prefix",
                || format!("must be 1-32 characters of A-Z a-z 0-9 _, got {p:?}"),
            )?;
        }
        if let Some(r) = &self.ipc.root_path {
            validate_root_path(r, self.ipc.prefix.as_deref(), "ipc.root_path")?;
        }
        check(
            matches!(
                self.log.level.as_str(),
                "error" | "warn" | "info" | "debug" | "trace"
            ),
            "log.level",
            || {
                format!(
                    "must be one of error, warn, info, debug, trace, got {:?}",
                    self.log.level
                )
            },
        )?;
        check(
            self.modbus.enabled || self.opcua.enabled,
            "modbus.enabled",
            || "at least one of modbus.enabled and opcua.enabled must be true".into(),
        )?;
        Ok(())
    }

    /// `[[loop]]`: ids and names unique, each Modbus block inside the register space and apart
    /// from the others.
    fn validate_loops(&self) -> Result<(), Invalid> {
        check(!self.loops.is_empty(), "loop", || {
            "at least one [[loop]] is needed".into()
        })?;
        check(self.loops.len() <= 2048, "loop", || {
            format!("at most 2048 loops, got {}", self.loops.len())
        })?;
        let mut ids = std::collections::HashSet::new();
        let mut tags = std::collections::HashSet::new();
        let mut blocks: Vec<(u32, usize)> = Vec::new();
        for (i, l) in self.loops.iter().enumerate() {
            let key = |k: &str| format!("loop[{i}].{k}");
            check(ids.insert(l.id), &key("id"), || {
                format!("duplicate loop id {}", l.id)
            })?;
            check(
                l.name.len() <= 64
                    && l.name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
                &key("name"),
                || {
                    format!(
                    "must be at most 64 characters of A-Z a-z 0-9 _ - (it names the OPC UA object), got {:?}",
                    l.name
                )
                },
            )?;
            check(tags.insert(l.tag()), &key("name"), || {
                format!("duplicate loop name {:?}", l.tag())
            })?;
            let base = match l.modbus_base {
                Some(b) => b as u32,
                None => i as u32 * MODBUS_BLOCK_LEN as u32,
            };
            check(
                base + MODBUS_BLOCK_LEN as u32 <= 65536,
                &key("modbus_base"),
                || {
                    format!(
                    "the block of {MODBUS_BLOCK_LEN} registers at {base} does not fit below 65536"
                )
                },
            )?;
            blocks.push((base, i));
        }
        blocks.sort_unstable();
        for w in blocks.windows(2) {
            let ((a, ia), (b, ib)) = (w[0], w[1]);
            check(
                b >= a + MODBUS_BLOCK_LEN as u32,
                &format!("loop[{}].modbus_base", ia.max(ib)),
                || {
                    format!(
                    "the blocks of loop[{ia}] (at {a}) and loop[{ib}] (at {b}) overlap: each has {MODBUS_BLOCK_LEN} registers"
                )
                },
            )?;
        }
        Ok(())
    }
}

/// `[modbus]` (its `listen` is parsed by the caller).
fn validate_modbus(m: &ModbusConfig) -> Result<(), Invalid> {
    check(
        m.max_connections >= 1 && m.max_connections <= 1024,
        "modbus.max_connections",
        || format!("must be between 1 and 1024, got {}", m.max_connections),
    )?;
    check(
        m.idle_timeout_s.is_finite() && m.idle_timeout_s >= 0.1 && m.idle_timeout_s <= 86400.0,
        "modbus.idle_timeout_s",
        || format!("must be between 0.1 and 86400 s, got {}", m.idle_timeout_s),
    )?;
    for (list, name) in [(&m.allow, "modbus.allow"), (&m.dcs, "modbus.dcs")] {
        for (i, a) in list.iter().enumerate() {
            crate::access::AddrRule::parse(a).map_err(|r| (format!("{name}[{i}]"), r))?;
        }
    }
    check(
        m.max_connections_per_address >= 1 && m.max_connections_per_address <= m.max_connections,
        "modbus.max_connections_per_address",
        || {
            format!(
                "must be between 1 and modbus.max_connections ({}), got {}",
                m.max_connections, m.max_connections_per_address
            )
        },
    )?;
    check(
        m.dcs_reserved_connections < m.max_connections,
        "modbus.dcs_reserved_connections",
        || {
            format!(
                "must be less than modbus.max_connections ({}), got {}",
                m.max_connections, m.dcs_reserved_connections
            )
        },
    )?;
    check(
        m.dcs_reserved_connections == 0 || !m.dcs.is_empty(),
        "modbus.dcs",
        || "modbus.dcs_reserved_connections > 0 needs the DCS addresses in modbus.dcs".into(),
    )?;
    check(
        m.frame_timeout_s.is_finite() && m.frame_timeout_s >= 0.1 && m.frame_timeout_s <= 60.0,
        "modbus.frame_timeout_s",
        || format!("must be between 0.1 and 60 s, got {}", m.frame_timeout_s),
    )?;
    Ok(())
}

/// `[opcua]`: security policies, host names, certificate life and login lockout.
fn validate_opcua_security(o: &OpcUaConfig) -> Result<(), Invalid> {
    check(
        !o.security_policies.is_empty(),
        "opcua.security_policies",
        || "must name at least one policy".into(),
    )?;
    let mut seen = std::collections::HashSet::new();
    for (i, p) in o.security_policies.iter().enumerate() {
        check(
            SECURITY_POLICIES.contains(&p.as_str()) || p == "None",
            &format!("opcua.security_policies[{i}]"),
            || {
                format!(
                    "must be one of {}, None; got {p:?}",
                    SECURITY_POLICIES.join(", ")
                )
            },
        )?;
        check(
            seen.insert(p.as_str()),
            &format!("opcua.security_policies[{i}]"),
            || format!("{p:?} listed twice"),
        )?;
    }
    if o.enabled && !o.users.is_empty() {
        check(
            o.security_policies.iter().any(|p| p != "None"),
            "opcua.security_policies",
            || "users log in only over a secure policy: list one besides None".into(),
        )?;
    }
    for (i, h) in o.host_names.iter().enumerate() {
        check(
            !h.is_empty()
                && h.len() <= 253
                && h.chars()
                    .all(|c| c.is_ascii_alphanumeric() || ".-:".contains(c)),
            &format!("opcua.host_names[{i}]"),
            || format!("must be a host name or IP address, got {h:?}"),
        )?;
    }
    check(
        (1..=7300).contains(&o.certificate_days),
        "opcua.certificate_days",
        || format!("must be between 1 and 7300, got {}", o.certificate_days),
    )?;
    check(
        (1..=1000).contains(&o.login_max_failures),
        "opcua.login_max_failures",
        || format!("must be between 1 and 1000, got {}", o.login_max_failures),
    )?;
    check(
        o.login_lockout_s.is_finite() && o.login_lockout_s >= 0.0 && o.login_lockout_s <= 86400.0,
        "opcua.login_lockout_s",
        || format!("must be between 0 and 86400 s, got {}", o.login_lockout_s),
    )?;
    Ok(())
}

/// `[opcua]`: sessions, connection limits and the DCS reservation.
fn validate_opcua_connections(o: &OpcUaConfig) -> Result<(), Invalid> {
    check(
        o.session_timeout_s.is_finite()
            && o.session_timeout_s >= 1.0
            && o.session_timeout_s <= 3600.0,
        "opcua.session_timeout_s",
        || format!("must be between 1 and 3600 s, got {}", o.session_timeout_s),
    )?;
    check(
        o.max_connections >= 1 && o.max_connections <= 1024,
        "opcua.max_connections",
        || format!("must be between 1 and 1024, got {}", o.max_connections),
    )?;
    check(
        o.max_connections_per_address >= 1 && o.max_connections_per_address <= o.max_connections,
        "opcua.max_connections_per_address",
        || {
            format!(
                "must be between 1 and opcua.max_connections ({}), got {}",
                o.max_connections, o.max_connections_per_address
            )
        },
    )?;
    for (i, a) in o.dcs.iter().enumerate() {
        crate::access::AddrRule::parse(a).map_err(|r| (format!("opcua.dcs[{i}]"), r))?;
    }
    check(
        o.dcs_reserved_connections < o.max_connections,
        "opcua.dcs_reserved_connections",
        || {
            format!(
                "must be less than opcua.max_connections ({}), got {}",
                o.max_connections, o.dcs_reserved_connections
            )
        },
    )?;
    check(
        o.dcs_reserved_connections == 0 || !o.dcs.is_empty(),
        "opcua.dcs",
        || "opcua.dcs_reserved_connections > 0 needs the DCS addresses in opcua.dcs".into(),
    )?;
    check(
        o.handshake_timeout_s.is_finite()
            && o.handshake_timeout_s >= 0.1
            && o.handshake_timeout_s <= 60.0,
        "opcua.handshake_timeout_s",
        || {
            format!(
                "must be between 0.1 and 60 s, got {}",
                o.handshake_timeout_s
            )
        },
    )?;
    Ok(())
}

/// `[[opcua.user]]`: unique printable names, a password hash (never a clear-text password).
fn validate_opcua_users(users: &[OpcUaUser]) -> Result<(), Invalid> {
    let mut names = std::collections::HashSet::new();
    for (i, u) in users.iter().enumerate() {
        let key = |k: &str| format!("opcua.user[{i}].{k}");
        check(
            !u.user.is_empty()
                && u.user.len() <= 64
                && !u.user.chars().any(stictiond_core::text::is_unsafe),
            &key("user"),
            || "must be 1-64 printable characters".into(),
        )?;
        check(names.insert(u.user.as_str()), &key("user"), || {
            format!("duplicate user {:?}", u.user)
        })?;
        check(u.password.is_none(), &key("password"), || {
            "clear-text passwords are not accepted: store password_hash (from \
             `stictiond-gateway hash-password`) or password_hash_file"
                .into()
        })?;
        check(
            u.password_hash.is_some() != u.password_hash_file.is_some(),
            &key("password_hash"),
            || "give exactly one of password_hash and password_hash_file".into(),
        )?;
        if let Some(h) = &u.password_hash {
            crate::access::check_hash(h).map_err(|r| (key("password_hash"), r))?;
        }
        if let Some(f) = &u.password_hash_file {
            check(!f.is_empty(), &key("password_hash_file"), || {
                "must not be empty".into()
            })?;
            printable(f, &key("password_hash_file"))?;
        }
    }
    Ok(())
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::parse;

    const BASE: &str =
        "[ipc]\nnamespace = \"gw\"\n\n[[loop]]\nid = 1\n\n[[loop]]\nid = 2\nname = \"FIC102\"\n";

    #[test]
    fn defaults_are_loopback_and_blocks_follow_the_list() {
        let c: GatewayConfig = parse(BASE, "gw.toml").unwrap();
        assert_eq!(c.modbus.listen, "127.0.0.1:5020");
        assert_eq!(c.opcua.listen, "127.0.0.1:4840");
        assert!(c.modbus.enabled && !c.opcua.enabled);
        assert_eq!((c.modbus_base(0), c.modbus_base(1)), (0, 32));
        assert_eq!(
            (c.loops[0].tag(), c.loops[1].tag()),
            ("LOOP1".into(), "FIC102".into())
        );
    }

    #[test]
    fn errors_name_the_key() {
        let cases = [
            (
                "[[loop]]\nid = 1\n",
                "[[loop]]\nid = 1\nmodbus_bse = 3\n",
                "loop[0].modbus_bse",
            ),
            (
                "[[loop]]\nid = 1\n",
                "[[loop]]\nid = 1\nmodbus_base = 40\n",
                "loop[1].modbus_base",
            ),
            ("[[loop]]\nid = 1\n", "[[loop]]\nid = 2\n", "loop[1].id"),
            (
                "[[loop]]\nid = 1\n",
                "[[loop]]\nid = 1\nmodbus_base = 65530\n",
                "loop[0].modbus_base",
            ),
            (
                "[[loop]]\nid = 1\n",
                "[[loop]]\nid = 1\nname = \"a b\"\n",
                "loop[0].name",
            ),
            (
                "[ipc]\n",
                "[modbus]\nlisten = \"localhost\"\n[ipc]\n",
                "modbus.listen",
            ),
            (
                "[ipc]\n",
                "[modbus]\nword_order = \"middle\"\n[ipc]\n",
                "modbus.word_order",
            ),
            ("[ipc]\n", "[opcua]\nenabled = true\n[ipc]\n", "opcua.user"),
            (
                "[ipc]\n",
                "[opcua]\nenabled = true\n[[opcua.user]]\nuser = \"op\"\npassword = \"\"\n[ipc]\n",
                "opcua.user[0].password",
            ),
            (
                "[ipc]\n",
                "[modbus]\nenabled = false\n[ipc]\n",
                "modbus.enabled",
            ),
            (
                "[ipc]\n",
                "[gateway]\ncommand_timeout_ms = 0\n[ipc]\n",
                "gateway.command_timeout_ms",
            ),
        ];
        for (from, to, key) in cases {
            let text = BASE.replacen(from, to, 1);
            let e = parse::<GatewayConfig>(&text, "gw.toml").unwrap_err();
            assert_eq!(e.key(), key, "{e}\n{text}");
            assert_eq!(e.to_string().lines().count(), 1);
        }
    }

    #[test]
    fn the_example_config_is_valid() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/gateway.toml");
        let c: GatewayConfig = crate::config::load(&path).unwrap();
        assert_eq!(c.modbus.listen, "127.0.0.1:5020");
        assert!(!c.opcua.enabled);
    }
}
