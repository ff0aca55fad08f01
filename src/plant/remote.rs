//! The plant's transports through a `stictiond-gateway`, as a DCS would talk to it: Modbus TCP
//! (tokio-modbus client) or OPC UA (async-opcua client) instead of iceoryx2, so the whole chain
//! DCS protocol → gateway → daemon → gateway → valve runs.
//!
//! Per loop and sample: write OP (with SP and PV) once, which is one sample for the gateway; read
//! the command back with the gateway's seqs. The plant loop (`hil.rs`) stays synchronous: a
//! [`Gateway`] owns a current-thread tokio runtime and `block_on`s each exchange. A failed request
//! leaves that loop's sample undelivered or its command missing (the valve follows OP) and is
//! retried the next time; a lost Modbus connection is reopened; the run goes on.

use super::hil::{self, Transport};
use super::{HilError, HilSummary};
use crate::config::{HilTransport, SimConfig, WordOrder};
use crate::gateway::modbus::{join32, reg, split32};
use crate::ipc::Command;
use crate::ipc::QUALITY_NO_COMMAND;
use crate::sim::PlantOutput;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use stictiond_wire::rt::now_ns;
use tracing::{info, warn};

/// Lock-step: how long to sleep between polls of the gateway for the answer (the gateway cannot
/// push it; the plant is the only task of its runtime, so a blocking sleep is finer than tokio's
/// millisecond timer).
const POLL_NS: u64 = 200_000;

/// What the plant reads back for one loop.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Readback {
    op_seq: u64,
    cmd_seq: u64,
    u: f64,
    fk: f64,
    quality: u8,
}

impl Readback {
    /// As a daemon command (None when the gateway has no usable command).
    fn command(&self) -> Option<Command> {
        (self.quality != QUALITY_NO_COMMAND).then_some(Command {
            quality: self.quality,
            seq: self.cmd_seq,
            u: self.u,
            fk: self.fk,
            ..Default::default()
        })
    }
}

struct ModbusClient {
    addr: SocketAddr,
    order: WordOrder,
    bases: Vec<u16>,
    ctx: Option<tokio_modbus::client::Context>,
}

struct OpcUaClient {
    session: std::sync::Arc<opcua::client::Session>,
    /// Per loop: node ids of OP, SP, PV, OpSeq, CommandSeq, Command, CompensationTerm, Quality.
    nodes: Vec<[opcua::types::NodeId; 8]>,
    _event_loop: tokio::task::JoinHandle<opcua::types::StatusCode>,
}

/// One gateway protocol: writes one loop's OP and reads its command back.
trait GatewayClient {
    /// Writes sample `o` of loop `i`; returns the gateway's seq of it.
    async fn write(
        &mut self,
        i: usize,
        o: &PlantOutput,
        timeout: Duration,
    ) -> Result<u64, HilError>;
    /// Reads loop `i`'s command and seqs.
    async fn read(&mut self, i: usize, timeout: Duration) -> Result<Readback, HilError>;
}

fn gw_err(e: impl std::fmt::Display) -> HilError {
    HilError::Gateway(e.to_string())
}

impl ModbusClient {
    async fn ctx(
        &mut self,
        timeout: Duration,
    ) -> Result<&mut tokio_modbus::client::Context, HilError> {
        if self.ctx.is_none() {
            let c = tokio::time::timeout(timeout, tokio_modbus::client::tcp::connect(self.addr))
                .await
                .map_err(|_| gw_err(format!("connecting to {}: timed out", self.addr)))?
                .map_err(|e| gw_err(format!("connecting to {}: {e}", self.addr)))?;
            self.ctx = Some(c);
        }
        Ok(self.ctx.as_mut().expect("just connected"))
    }

    fn decode(&self, r: &[u16]) -> Readback {
        let o = self.order;
        let f = |at: u16| f32::from_bits(join32([r[at as usize], r[at as usize + 1]], o)) as f64;
        let u32_at = |at: u16| join32([r[at as usize], r[at as usize + 1]], o) as u64;
        Readback {
            op_seq: u32_at(reg::OP_SEQ),
            cmd_seq: u32_at(reg::CMD_SEQ),
            u: f(reg::U),
            fk: f(reg::FK),
            quality: r[reg::QUALITY as usize].min(255) as u8,
        }
    }
}

impl GatewayClient for ModbusClient {
    async fn write(
        &mut self,
        i: usize,
        o: &PlantOutput,
        timeout: Duration,
    ) -> Result<u64, HilError> {
        use tokio_modbus::client::Reader;
        let mut words = Vec::with_capacity(6);
        for v in [o.op, o.sp, o.pv] {
            words.extend_from_slice(&split32((v as f32).to_bits(), self.order));
        }
        let base = self.bases[i];
        let ctx = self.ctx(timeout).await?;
        let r = tokio::time::timeout(
            timeout,
            ctx.read_write_multiple_registers(base, reg::RESERVED, base, &words),
        )
        .await;
        let regs = match r {
            Ok(Ok(Ok(regs))) if regs.len() == reg::RESERVED as usize => regs,
            other => {
                self.ctx = None;
                return Err(gw_err(format!("writing OP: {other:?}")));
            }
        };
        Ok(self.decode(&regs).op_seq)
    }

    async fn read(&mut self, i: usize, timeout: Duration) -> Result<Readback, HilError> {
        use tokio_modbus::client::Reader;
        let base = self.bases[i];
        let ctx = self.ctx(timeout).await?;
        let r =
            tokio::time::timeout(timeout, ctx.read_holding_registers(base, reg::RESERVED)).await;
        match r {
            Ok(Ok(Ok(regs))) if regs.len() == reg::RESERVED as usize => Ok(self.decode(&regs)),
            other => {
                self.ctx = None;
                Err(gw_err(format!("reading the command: {other:?}")))
            }
        }
    }
}

impl GatewayClient for OpcUaClient {
    async fn write(
        &mut self,
        i: usize,
        o: &PlantOutput,
        timeout: Duration,
    ) -> Result<u64, HilError> {
        use opcua::types::{AttributeId, DataValue, NumericRange, WriteValue};
        let n = &self.nodes[i];
        // SP and PV first: the OP write is the sample.
        let writes: Vec<WriteValue> = [(1, o.sp), (2, o.pv), (0, o.op)]
            .into_iter()
            .map(|(k, v)| WriteValue {
                node_id: n[k].clone(),
                attribute_id: AttributeId::Value as u32,
                index_range: NumericRange::None,
                value: DataValue::value_only(v),
            })
            .collect();
        let st = tokio::time::timeout(timeout, self.session.write(&writes))
            .await
            .map_err(|_| gw_err("OPC UA write timed out"))?
            .map_err(gw_err)?;
        if let Some(bad) = st.iter().find(|s| !s.is_good()) {
            return Err(gw_err(format!("OPC UA write: {bad}")));
        }
        Ok(self.read(i, timeout).await?.op_seq)
    }

    async fn read(&mut self, i: usize, timeout: Duration) -> Result<Readback, HilError> {
        use opcua::types::{ReadValueId, TimestampsToReturn, Variant};
        let ids: Vec<ReadValueId> = self.nodes[i][3..].iter().map(ReadValueId::from).collect();
        let v = tokio::time::timeout(
            timeout,
            self.session.read(&ids, TimestampsToReturn::Neither, 0.0),
        )
        .await
        .map_err(|_| gw_err("OPC UA read timed out"))?
        .map_err(gw_err)?;
        let get = |k: usize| v.get(k).and_then(|d| d.value.clone());
        let num = |k: usize| match get(k) {
            Some(Variant::Double(x)) => Ok(x),
            other => Err(gw_err(format!("OPC UA read: unexpected {other:?}"))),
        };
        let seq = |k: usize| match get(k) {
            Some(Variant::UInt64(x)) => Ok(x),
            other => Err(gw_err(format!("OPC UA read: unexpected {other:?}"))),
        };
        let quality = match get(4) {
            Some(Variant::StatusCode(s)) => crate::gateway::opcua::quality_of_status(s),
            other => return Err(gw_err(format!("OPC UA read: unexpected {other:?}"))),
        };
        Ok(Readback {
            op_seq: seq(0)?,
            cmd_seq: seq(1)?,
            u: num(2)?,
            fk: num(3)?,
            quality,
        })
    }
}

async fn connect_modbus(cfg: &SimConfig) -> Result<ModbusClient, HilError> {
    let h = &cfg.hil;
    let g = &h.gateway;
    let n = h.loops as usize;
    let addr: SocketAddr = g.modbus_server.parse().map_err(|_| {
        gw_err(format!(
            "bad hil.gateway.modbus_server {:?}",
            g.modbus_server
        ))
    })?;
    let bases = (0..n)
        .map(|i| g.modbus_base + i as u16 * g.modbus_stride)
        .collect();
    let mut m = ModbusClient {
        addr,
        order: g.word_order,
        bases,
        ctx: None,
    };
    m.ctx(Duration::from_millis(g.request_timeout_ms)).await?;
    info!(server = %addr, loops = n, "plant connected to the gateway over Modbus TCP");
    Ok(m)
}

async fn connect_opcua(cfg: &SimConfig) -> Result<OpcUaClient, HilError> {
    use opcua::client::{ClientBuilder, IdentityToken, Password};
    use opcua::types::{EndpointDescription, MessageSecurityMode, UserTokenPolicy};
    let h = &cfg.hil;
    let g = &h.gateway;
    let mut client = ClientBuilder::new()
        .application_name("plantsim")
        .application_uri("urn:stictiond:plantsim")
        .product_uri("urn:stictiond")
        .pki_dir(&g.opcua_pki_dir)
        .create_sample_keypair(true)
        .trust_server_certs(true)
        .session_retry_limit(-1)
        .client()
        .map_err(|e| gw_err(format!("OPC UA client: {}", e.join("; "))))?;
    let identity = match (&g.opcua_user, &g.opcua_password_file) {
        (Some(u), Some(f)) => {
            IdentityToken::UserName(u.clone(), Password::new(read_password_file(f)?))
        }
        _ => IdentityToken::Anonymous,
    };
    let policy = crate::gateway::opcua::policy_of(&g.opcua_security_policy);
    let mode = match g.opcua_security_mode.as_str() {
        "Sign" => MessageSecurityMode::Sign,
        "SignAndEncrypt" => MessageSecurityMode::SignAndEncrypt,
        _ => MessageSecurityMode::None,
    };
    let endpoint: EndpointDescription = (
        g.opcua_endpoint.as_str(),
        policy.to_uri(),
        mode,
        UserTokenPolicy::anonymous(),
    )
        .into();
    let timeout = Duration::from_millis(g.request_timeout_ms.max(2000));
    let (session, event_loop) = tokio::time::timeout(
        timeout,
        client.connect_to_matching_endpoint(endpoint, identity),
    )
    .await
    .map_err(|_| gw_err(format!("connecting to {}: timed out", g.opcua_endpoint)))?
    .map_err(|e| gw_err(format!("connecting to {}: {e}", g.opcua_endpoint)))?;
    let event_loop = event_loop.spawn();
    if !tokio::time::timeout(timeout, session.wait_for_connection())
        .await
        .unwrap_or(false)
    {
        return Err(gw_err(format!(
            "no OPC UA session with {}",
            g.opcua_endpoint
        )));
    }
    let ns = namespace_index(&session).await?;
    let nodes = (0..h.loops as usize)
        .map(|i| loop_nodes(cfg, i, ns))
        .collect();
    info!(endpoint = %g.opcua_endpoint, loops = h.loops, "plant connected to the gateway over OPC UA");
    Ok(OpcUaClient {
        session,
        nodes,
        _event_loop: event_loop,
    })
}

/// The index of the stictiond-gateway namespace on the server of `session`.
async fn namespace_index(session: &opcua::client::Session) -> Result<u16, HilError> {
    use opcua::types::{NodeId, ReadValueId, TimestampsToReturn, VariableId, Variant};
    let ns_array = session
        .read(
            &[ReadValueId::from(NodeId::from(
                VariableId::Server_NamespaceArray,
            ))],
            TimestampsToReturn::Neither,
            0.0,
        )
        .await
        .map_err(gw_err)?;
    match ns_array.first().and_then(|d| d.value.clone()) {
        Some(Variant::Array(a)) => a
            .values
            .iter()
            .position(|v| matches!(v, Variant::String(s) if s.as_ref() == crate::gateway::opcua::NAMESPACE_URI))
            .map(|i| i as u16)
            .ok_or_else(|| gw_err("the server has no stictiond-gateway namespace")),
        other => Err(gw_err(format!("namespace array: {other:?}"))),
    }
}

/// Node ids of loop `i`'s OP, SP, PV, OpSeq, CommandSeq, Command, CompensationTerm and Quality
/// in namespace `ns`.
fn loop_nodes(cfg: &SimConfig, i: usize, ns: u16) -> [opcua::types::NodeId; 8] {
    let tag = cfg
        .hil
        .gateway
        .opcua_objects
        .get(i)
        .cloned()
        .unwrap_or_else(|| format!("LOOP{}", cfg.run.loop_id + i as u32));
    [
        "OP",
        "SP",
        "PV",
        "OpSeq",
        "CommandSeq",
        "Command",
        "CompensationTerm",
        "Quality",
    ]
    .map(|v| opcua::types::NodeId::new(ns, format!("{tag}.{v}")))
}

/// Runs the plant against a gateway (`hil.transport` = modbus or opcua).
pub(crate) fn run(
    cfg: &SimConfig,
    samples: u64,
    csv: Option<&Path>,
    stop: &AtomicBool,
) -> Result<HilSummary, HilError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| gw_err(format!("tokio runtime: {e}")))?;
    match cfg.hil.transport {
        HilTransport::Modbus => {
            let client = rt.block_on(connect_modbus(cfg))?;
            hil::run(cfg, Gateway::new(cfg, rt, client), samples, csv, stop)
        }
        HilTransport::Opcua => {
            let client = rt.block_on(connect_opcua(cfg))?;
            hil::run(cfg, Gateway::new(cfg, rt, client), samples, csv, stop)
        }
        HilTransport::Iceoryx2 => Err(gw_err("iceoryx2 is not a gateway transport")),
    }
}

/// The plant's transport through a gateway speaking protocol `C`. The plant loop is synchronous
/// (so the iceoryx2 path needs no runtime at all); this transport owns a current-thread runtime
/// and blocks on each exchange, one task, no thread hand-over.
struct Gateway<C> {
    // Dropped before the runtime it was connected on.
    client: C,
    rt: tokio::runtime::Runtime,
    timeout: Duration,
    /// Per loop: the gateway's seq of the first sample of this run (older answers belong to
    /// another plant).
    first_seq: Vec<Option<u64>>,
    request_errors: u64,
}

impl<C: GatewayClient> Gateway<C> {
    fn new(cfg: &SimConfig, rt: tokio::runtime::Runtime, client: C) -> Gateway<C> {
        Gateway {
            client,
            rt,
            timeout: Duration::from_millis(cfg.hil.gateway.request_timeout_ms),
            first_seq: vec![None; cfg.hil.loops as usize],
            request_errors: 0,
        }
    }
}

/// Counts a failed request; logs the 1st, 2nd, 4th, 8th, ...
fn note(request_errors: &mut u64, e: HilError) {
    *request_errors += 1;
    if request_errors.is_power_of_two() {
        warn!(error = %e, count = *request_errors, "gateway request failed; valve follows OP");
    }
}

impl<C: GatewayClient> Transport for Gateway<C> {
    fn publish(
        &mut self,
        outputs: &[PlantOutput],
        seqs: &mut [Option<u64>],
    ) -> Result<(), HilError> {
        let Gateway {
            client,
            rt,
            timeout,
            first_seq,
            request_errors,
        } = self;
        rt.block_on(async {
            for (i, o) in outputs.iter().enumerate() {
                seqs[i] = match client.write(i, o, *timeout).await {
                    Ok(s) => {
                        first_seq[i].get_or_insert(s);
                        Some(s)
                    }
                    Err(e) => {
                        note(request_errors, e);
                        None
                    }
                };
            }
        });
        Ok(())
    }

    fn receive(
        &mut self,
        seqs: &[Option<u64>],
        latest: &mut [Option<Command>],
    ) -> Result<(), HilError> {
        let Gateway {
            client,
            rt,
            timeout,
            first_seq,
            request_errors,
        } = self;
        rt.block_on(async {
            for (i, l) in latest.iter_mut().enumerate() {
                let Some(s) = seqs[i] else { continue };
                if l.is_some_and(|c| c.seq == s) {
                    continue;
                }
                *l = match client.read(i, *timeout).await {
                    Ok(r) => r
                        .command()
                        .filter(|c| first_seq[i].is_some_and(|f| c.seq >= f)),
                    Err(e) => {
                        note(request_errors, e);
                        None
                    }
                };
            }
        });
        Ok(())
    }

    fn wait(&mut self, deadline_ns: u64) {
        let left = deadline_ns.saturating_sub(now_ns()).min(POLL_NS);
        std::thread::sleep(Duration::from_nanos(left));
    }

    fn sleep_until(&mut self, t_ns: u64) {
        // On the runtime, so the OPC UA session's event loop runs meanwhile.
        let at = Instant::now() + Duration::from_nanos(t_ns.saturating_sub(now_ns()));
        self.rt
            .block_on(async { tokio::time::sleep_until(at.into()).await });
    }

    fn finish(&mut self) {
        if self.request_errors > 0 {
            warn!(
                count = self.request_errors,
                "gateway requests failed during the run"
            );
        }
    }
}

/// The OPC UA password from `hil.gateway.opcua_password_file` (relative: in
/// `$CREDENTIALS_DIRECTORY`, else the working directory): its first line. Warns when group or
/// others can read it; an error names the key and the path, never the content.
fn read_password_file(file: &str) -> Result<String, HilError> {
    let path = crate::gateway::access::credential_path(file);
    let shown = stictiond_shell::config::shown_path(&path);
    if let Some((true, mode)) = crate::gateway::access::readable_by_others(&path) {
        warn!(
            "hil.gateway.opcua_password_file: {shown} is readable by group or others (mode \
             {mode:03o}): chmod 600 it"
        );
    }
    let text = std::fs::read_to_string(&path)
        .map_err(|e| gw_err(format!("hil.gateway.opcua_password_file {shown}: {e}")))?;
    let password = text.lines().next().unwrap_or("").to_string();
    if password.is_empty() {
        return Err(gw_err(format!(
            "hil.gateway.opcua_password_file {shown}: the file is empty"
        )));
    }
    Ok(password)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loop_core::Quality;

    /// A gateway in memory: each write is the next sample of its own numbering; reads return
    /// `readback` (or fail).
    struct Mem {
        next_seq: u64,
        fail_writes: bool,
        readback: Option<Readback>,
        reads: u32,
    }

    impl GatewayClient for Mem {
        async fn write(&mut self, _: usize, _: &PlantOutput, _: Duration) -> Result<u64, HilError> {
            if self.fail_writes {
                return Err(gw_err("refused"));
            }
            self.next_seq += 1;
            Ok(self.next_seq)
        }

        async fn read(&mut self, _: usize, _: Duration) -> Result<Readback, HilError> {
            self.reads += 1;
            self.readback.ok_or_else(|| gw_err("timed out"))
        }
    }

    fn gateway(next_seq: u64) -> Gateway<Mem> {
        let mut cfg: SimConfig = crate::config::parse(crate::demo::PAPER_TOML, "paper").unwrap();
        cfg.hil.loops = 1;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let mem = Mem {
            next_seq,
            fail_writes: false,
            readback: None,
            reads: 0,
        };
        Gateway::new(&cfg, rt, mem)
    }

    fn readback(cmd_seq: u64, quality: u8) -> Option<Readback> {
        Some(Readback {
            op_seq: cmd_seq,
            cmd_seq,
            u: 51.0,
            fk: 1.0,
            quality,
        })
    }

    const OUT: PlantOutput = PlantOutput {
        k: 0,
        t: 0.0,
        sp: 0.0,
        pv: 0.0,
        op: 50.0,
    };

    #[test]
    fn commands_of_an_earlier_run_or_without_a_command_are_not_received() {
        let mut g = gateway(100);
        let mut seqs = [None];
        g.publish(&[OUT], &mut seqs).unwrap();
        assert_eq!(seqs, [Some(101)]);
        let mut latest = [None];
        let good = Quality::Good as u8;
        for (rb, want) in [
            (readback(100, good), None),
            (readback(101, QUALITY_NO_COMMAND), None),
            (None, None),
            (readback(101, good), Some(101)),
        ] {
            g.client.readback = rb;
            g.receive(&seqs, &mut latest).unwrap();
            assert_eq!(latest[0].map(|c| c.seq), want, "{rb:?}");
        }
        assert_eq!(g.request_errors, 1);
        // Answered: not read again until the next sample.
        g.receive(&seqs, &mut latest).unwrap();
        assert_eq!(g.client.reads, 4);
        g.publish(&[OUT], &mut seqs).unwrap();
        g.receive(&seqs, &mut latest).unwrap();
        assert_eq!(g.client.reads, 5);
        // Still this run's, one sample old: the plant loop's filter decides.
        assert_eq!(latest[0].map(|c| c.seq), Some(101));
    }

    #[test]
    fn an_undelivered_sample_is_not_polled() {
        let mut g = gateway(7);
        g.client.fail_writes = true;
        let mut seqs = [Some(3)];
        g.publish(&[OUT], &mut seqs).unwrap();
        assert_eq!(seqs, [None]);
        let mut latest = [None];
        g.receive(&seqs, &mut latest).unwrap();
        assert_eq!((g.client.reads, g.request_errors), (0, 1));
    }

    #[test]
    fn sleeping_drives_the_runtime_until_the_tick() {
        let mut g = gateway(0);
        let t = now_ns() + 3_000_000;
        g.sleep_until(t);
        assert!(now_ns() >= t);
    }
}
