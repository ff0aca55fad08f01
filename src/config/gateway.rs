//! Configuration of the DCS gateway (`stictiond-gateway`) and of the plant simulator's gateway
//! client (`plantsim run` with `hil.transport = "modbus"` or `"opcua"`). Every key is documented
//! in `docs/gateway.md`.

use super::{check, validate_namespace, Invalid, IpcConfig, LogConfig, Validate};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

/// Registers per loop in the Modbus map (see `docs/gateway.md`).
pub const MODBUS_BLOCK_LEN: u16 = 32;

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

/// Order of the two 16-bit registers of a 32-bit value (bytes within a register are always
/// big-endian, as Modbus says).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum WordOrder {
    /// High word first, at the lower address ("ABCD").
    #[default]
    Big,
    /// Low word first, at the lower address ("CDAB", word swap).
    Little,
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
}

fn yes() -> bool {
    true
}
fn default_modbus_listen() -> String {
    "127.0.0.1:5020".into()
}
fn default_max_connections() -> usize {
    16
}
fn default_idle_timeout_s() -> f64 {
    60.0
}

impl Default for ModbusConfig {
    fn default() -> Self {
        ModbusConfig {
            enabled: true,
            listen: default_modbus_listen(),
            word_order: WordOrder::default(),
            max_connections: default_max_connections(),
            idle_timeout_s: default_idle_timeout_s(),
        }
    }
}

/// One OPC UA user (user name and password).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OpcUaUser {
    /// User name.
    pub user: String,
    /// Password (keep the file readable by the service user only).
    pub password: String,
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

impl Default for OpcUaConfig {
    fn default() -> Self {
        OpcUaConfig {
            enabled: false,
            listen: default_opcua_listen(),
            anonymous: false,
            users: Vec::new(),
            pki_dir: default_pki_dir(),
            max_sessions: default_max_sessions(),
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

/// Parses a listen address (`IP:port`), naming `key` on failure.
pub fn parse_listen(addr: &str, key: &str) -> Result<SocketAddr, Invalid> {
    addr.parse::<SocketAddr>().map_err(|_| {
        (
            key.to_string(),
            format!("must be IP:port (e.g. 127.0.0.1:5020), got {addr:?}"),
        )
    })
}

impl Validate for GatewayConfig {
    fn validate(&self) -> Result<(), Invalid> {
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
            super::validate_root_path(r, self.ipc.prefix.as_deref(), "ipc.root_path")?;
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
        let m = &self.modbus;
        let modbus_addr = parse_listen(&m.listen, "modbus.listen")?;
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
        let o = &self.opcua;
        let opcua_addr = parse_listen(&o.listen, "opcua.listen")?;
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
        let mut names = std::collections::HashSet::new();
        for (i, u) in o.users.iter().enumerate() {
            let key = |k: &str| format!("opcua.user[{i}].{k}");
            check(
                !u.user.is_empty() && u.user.len() <= 64 && !u.user.chars().any(char::is_control),
                &key("user"),
                || "must be 1-64 printable characters".into(),
            )?;
            check(names.insert(u.user.as_str()), &key("user"), || {
                format!("duplicate user {:?}", u.user)
            })?;
            check(!u.password.is_empty(), &key("password"), || {
                "must not be empty".into()
            })?;
        }
        check(!o.pki_dir.is_empty(), "opcua.pki_dir", || {
            "must not be empty".into()
        })?;
        check(
            o.max_sessions >= 1 && o.max_sessions <= 1024,
            "opcua.max_sessions",
            || format!("must be between 1 and 1024, got {}", o.max_sessions),
        )?;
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

/// How `plantsim run` reaches the daemon.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum HilTransport {
    /// Shared memory, straight to the daemon.
    #[default]
    Iceoryx2,
    /// Modbus TCP to a `stictiond-gateway`, as a DCS would.
    Modbus,
    /// OPC UA to a `stictiond-gateway`, as a DCS would.
    Opcua,
}

/// `[hil.gateway]`: where the plant finds the gateway when `hil.transport` is not iceoryx2.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HilGatewayConfig {
    /// The gateway's Modbus TCP address.
    #[serde(default = "default_modbus_listen")]
    pub modbus_server: String,
    /// Word order of 32-bit values (must match the gateway's `modbus.word_order`).
    #[serde(default)]
    pub word_order: WordOrder,
    /// First register of the block of the first loop (`run.loop_id`).
    #[serde(default)]
    pub modbus_base: u16,
    /// Distance between the blocks of consecutive loops.
    #[serde(default = "default_stride")]
    pub modbus_stride: u16,
    /// The gateway's OPC UA endpoint.
    #[serde(default = "default_opcua_endpoint")]
    pub opcua_endpoint: String,
    /// OPC UA object names of the loops, in order (default `LOOP<id>`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub opcua_objects: Vec<String>,
    /// OPC UA user name (anonymous when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opcua_user: Option<String>,
    /// OPC UA password.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opcua_password: Option<String>,
    /// Timeout of one request to the gateway, ms.
    #[serde(default = "default_request_timeout_ms")]
    pub request_timeout_ms: u64,
}

fn default_stride() -> u16 {
    MODBUS_BLOCK_LEN
}
fn default_opcua_endpoint() -> String {
    "opc.tcp://127.0.0.1:4840/".into()
}
fn default_request_timeout_ms() -> u64 {
    1000
}

impl Default for HilGatewayConfig {
    fn default() -> Self {
        HilGatewayConfig {
            modbus_server: default_modbus_listen(),
            word_order: WordOrder::default(),
            modbus_base: 0,
            modbus_stride: default_stride(),
            opcua_endpoint: default_opcua_endpoint(),
            opcua_objects: Vec::new(),
            opcua_user: None,
            opcua_password: None,
            request_timeout_ms: default_request_timeout_ms(),
        }
    }
}

/// Checks `[hil.gateway]` for `transport` serving `loops` loops.
pub fn validate_hil_gateway(
    transport: HilTransport,
    g: &HilGatewayConfig,
    loops: u32,
) -> Result<(), Invalid> {
    match transport {
        HilTransport::Iceoryx2 => {}
        HilTransport::Modbus => {
            parse_listen(&g.modbus_server, "hil.gateway.modbus_server")?;
            check(
                g.modbus_stride >= MODBUS_BLOCK_LEN,
                "hil.gateway.modbus_stride",
                || {
                    format!(
                        "must be at least {MODBUS_BLOCK_LEN} (one block), got {}",
                        g.modbus_stride
                    )
                },
            )?;
            let last = g.modbus_base as u64
                + (loops as u64 - 1) * g.modbus_stride as u64
                + MODBUS_BLOCK_LEN as u64;
            check(last <= 65536, "hil.gateway.modbus_base", || {
                format!(
                    "{loops} blocks from {} do not fit below 65536",
                    g.modbus_base
                )
            })?;
        }
        HilTransport::Opcua => {
            check(
                g.opcua_endpoint.starts_with("opc.tcp://"),
                "hil.gateway.opcua_endpoint",
                || format!("must start with opc.tcp://, got {:?}", g.opcua_endpoint),
            )?;
            check(
                g.opcua_objects.is_empty() || g.opcua_objects.len() == loops as usize,
                "hil.gateway.opcua_objects",
                || {
                    format!(
                        "must name all {loops} loops (or none), got {}",
                        g.opcua_objects.len()
                    )
                },
            )?;
            check(
                g.opcua_user.is_some() == g.opcua_password.is_some(),
                "hil.gateway.opcua_password",
                || "opcua_user and opcua_password go together".into(),
            )?;
        }
    }
    check(
        g.request_timeout_ms >= 1 && g.request_timeout_ms <= 600_000,
        "hil.gateway.request_timeout_ms",
        || {
            format!(
                "must be between 1 and 600000 ms, got {}",
                g.request_timeout_ms
            )
        },
    )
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
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
        let c: GatewayConfig = crate::config::load(&path).unwrap();
        assert_eq!(c.modbus.listen, "127.0.0.1:5020");
        assert!(!c.opcua.enabled);
    }

    #[test]
    fn hil_gateway_checks_the_transport_it_uses() {
        let g = HilGatewayConfig::default();
        validate_hil_gateway(HilTransport::Modbus, &g, 4).unwrap();
        let bad = HilGatewayConfig {
            modbus_stride: 8,
            ..g.clone()
        };
        assert_eq!(
            validate_hil_gateway(HilTransport::Modbus, &bad, 2)
                .unwrap_err()
                .0,
            "hil.gateway.modbus_stride"
        );
        validate_hil_gateway(HilTransport::Iceoryx2, &bad, 2).unwrap();
        let bad = HilGatewayConfig {
            opcua_endpoint: "http://x".into(),
            ..g
        };
        assert_eq!(
            validate_hil_gateway(HilTransport::Opcua, &bad, 1)
                .unwrap_err()
                .0,
            "hil.gateway.opcua_endpoint"
        );
    }
}
