//! The plant simulator's gateway client (`plantsim run` with `hil.transport = "modbus"` or
//! `"opcua"`): `[hil.gateway]`, and the Modbus map and OPC UA names it shares with the gateway
//! (`stictiond-gateway`, whose own configuration is in that crate).

use super::{check, Invalid};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

/// Registers per loop in the Modbus map (see `docs/gateway.md`).
pub const MODBUS_BLOCK_LEN: u16 = 32;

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

/// The default Modbus TCP address of the gateway (loopback).
pub fn default_modbus_listen() -> String {
    "127.0.0.1:5020".into()
}

/// The security policies offered by default (each with Sign and SignAndEncrypt).
pub const SECURITY_POLICIES: [&str; 3] = [
    "Basic256Sha256",
    "Aes128_Sha256_RsaOaep",
    "Aes256_Sha256_RsaPss",
];

/// Parses a listen address (`IP:port`), naming `key` on failure.
pub fn parse_listen(addr: &str, key: &str) -> Result<SocketAddr, Invalid> {
    addr.parse::<SocketAddr>().map_err(|_| {
        (
            key.to_string(),
            format!("must be IP:port (e.g. 127.0.0.1:5020), got {addr:?}"),
        )
    })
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
    /// A file holding the OPC UA password (its first line; relative: in
    /// `$CREDENTIALS_DIRECTORY`, systemd's `LoadCredential=`, else the working directory).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opcua_password_file: Option<String>,
    /// Refused: a clear-text password in the config file. Only here to name the key in the error.
    #[serde(default, skip_serializing)]
    pub opcua_password: Option<String>,
    /// Security policy of the endpoint to use (`Basic256Sha256`, `Aes128_Sha256_RsaOaep`,
    /// `Aes256_Sha256_RsaPss`, or `None`).
    #[serde(default = "default_client_policy")]
    pub opcua_security_policy: String,
    /// Message security mode: `SignAndEncrypt`, `Sign` or `None` (with policy None).
    #[serde(default = "default_client_mode")]
    pub opcua_security_mode: String,
    /// The plant's own OPC UA certificate and key (created at first connection; the gateway must
    /// trust `own/cert.der`: `stictiond-gateway pki trust`).
    #[serde(default = "default_client_pki_dir")]
    pub opcua_pki_dir: String,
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
fn default_client_policy() -> String {
    "Basic256Sha256".into()
}
fn default_client_mode() -> String {
    "SignAndEncrypt".into()
}
fn default_client_pki_dir() -> String {
    "pki-plantsim".into()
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
            opcua_password_file: None,
            opcua_password: None,
            opcua_security_policy: default_client_policy(),
            opcua_security_mode: default_client_mode(),
            opcua_pki_dir: default_client_pki_dir(),
            request_timeout_ms: default_request_timeout_ms(),
        }
    }
}

/// Checks `[hil.gateway]` for `transport` serving `loops` loops.
pub(crate) fn validate_hil_gateway(
    transport: HilTransport,
    g: &HilGatewayConfig,
    loops: u32,
) -> Result<(), Invalid> {
    // Whatever the transport, no string here may reach a log or `check-config` raw.
    for (s, key) in [
        (g.modbus_server.as_str(), "hil.gateway.modbus_server"),
        (&g.opcua_endpoint, "hil.gateway.opcua_endpoint"),
        (
            &g.opcua_security_policy,
            "hil.gateway.opcua_security_policy",
        ),
        (&g.opcua_security_mode, "hil.gateway.opcua_security_mode"),
        (&g.opcua_pki_dir, "hil.gateway.opcua_pki_dir"),
        (
            g.opcua_user.as_deref().unwrap_or(""),
            "hil.gateway.opcua_user",
        ),
        (
            g.opcua_password_file.as_deref().unwrap_or(""),
            "hil.gateway.opcua_password_file",
        ),
    ] {
        super::printable(s, key)?;
    }
    // Whatever the transport: no clear-text secret in a config file.
    check(
        g.opcua_password.is_none(),
        "hil.gateway.opcua_password",
        || {
            "a clear-text password is not accepted in a config file: put it in a file (chmod 600) \
             and name that in hil.gateway.opcua_password_file"
                .into()
        },
    )?;
    for (i, o) in g.opcua_objects.iter().enumerate() {
        super::printable(o, &format!("hil.gateway.opcua_objects[{i}]"))?;
    }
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
                g.opcua_user.is_some() == g.opcua_password_file.is_some(),
                "hil.gateway.opcua_password_file",
                || "opcua_user and opcua_password_file go together".into(),
            )?;
            let policy = g.opcua_security_policy.as_str();
            check(
                SECURITY_POLICIES.contains(&policy) || policy == "None",
                "hil.gateway.opcua_security_policy",
                || {
                    format!(
                        "must be one of {}, None; got {policy:?}",
                        SECURITY_POLICIES.join(", ")
                    )
                },
            )?;
            let mode = g.opcua_security_mode.as_str();
            check(
                if policy == "None" {
                    mode == "None"
                } else {
                    mode == "Sign" || mode == "SignAndEncrypt"
                },
                "hil.gateway.opcua_security_mode",
                || format!("must be SignAndEncrypt or Sign (None with policy None), got {mode:?}"),
            )?;
            check(
                !g.opcua_pki_dir.is_empty(),
                "hil.gateway.opcua_pki_dir",
                || "must not be empty".into(),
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
