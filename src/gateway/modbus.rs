//! The Modbus TCP server (tokio-modbus): the register map of `docs/gateway.md`.
//!
//! Each loop owns a block of [`MODBUS_BLOCK_LEN`] holding registers (function 03 reads them,
//! function 04 reads the same addresses as input registers, 16 writes, 23 writes then reads). A
//! 32-bit value takes two registers in the configured [`WordOrder`] and must be written whole, in
//! one request. Anything else is answered with an exception, never a crash:
//!
//! * 01 illegal function: every other function code;
//! * 02 illegal data address: a register outside every block, a read-only or reserved register
//!   written, half of a 32-bit value written (function 06 on a float register, for one);
//! * 03 illegal data value: a quantity of 0, or more than 125 registers read / 123 written
//!   (121 for function 23).
//!
//! A frame tokio-modbus cannot decode at all (wrong protocol id, length 0, function code ≥ 0x80,
//! byte count not matching the quantity) closes that connection; other connections go on.
//!
//! Access: only peers on `modbus.allow` are served (others are closed on accept); at most
//! `max_connections_per_address` connections per address, and the last `dcs_reserved_connections`
//! slots are for `modbus.dcs` addresses only. A request frame must be complete within
//! `frame_timeout_s` of its first byte, and a connection without a complete frame for
//! `idle_timeout_s` is closed (a byte now and then keeps nothing open). A write to a `read_only`
//! loop gets exception 02 (illegal data address), like every other register that cannot be
//! written: the function itself is supported, the address is not writable. Every accepted write
//! and every refused connection is one `audit` log line with the peer address.

use super::access::AddrList;
use super::state::{State, View};
use crate::config::{ModbusConfig, WordOrder, MODBUS_BLOCK_LEN};
use crate::ipc::monotonic_ns;
use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::net::IpAddr;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::sync::Mutex;
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio_modbus::{ExceptionCode, Request, Response};
use tracing::{debug, info, warn};

/// Offsets within a loop's block (see `docs/gateway.md`).
pub mod reg {
    /// OP, float32, read-write: each write is one OP sample.
    pub const OP: u16 = 0;
    /// Setpoint, float32, read-write (monitoring only).
    pub const SP: u16 = 2;
    /// PV, float32, read-write (monitoring only).
    pub const PV: u16 = 4;
    /// Seq of the last OP sample, uint32, read-only.
    pub const OP_SEQ: u16 = 6;
    /// Valve command u, float32, read-only.
    pub const U: u16 = 8;
    /// Compensation term f_k, float32, read-only.
    pub const FK: u16 = 10;
    /// Quality code, uint16, read-only.
    pub const QUALITY: u16 = 12;
    /// Method code, uint16, read-only.
    pub const METHOD: u16 = 13;
    /// Compensation switched on (0/1), uint16, read-only.
    pub const ENABLED: u16 = 14;
    /// Heartbeat: +1 per daemon command for this loop, uint16, wrapping, read-only.
    pub const HEARTBEAT: u16 = 15;
    /// Seq of the OP the command answers, uint32, read-only.
    pub const CMD_SEQ: u16 = 16;
    /// Age of the last daemon command, ms, uint16 (65535: ≥ 65.535 s or never), read-only.
    pub const CMD_AGE_MS: u16 = 18;
    /// Registers 19..32 are reserved: they read 0 and cannot be written.
    pub const RESERVED: u16 = 19;
}

/// Most registers one read may ask for (Modbus: 125).
pub const MAX_READ: u16 = 125;
/// Most registers one write may carry (Modbus: 123).
pub const MAX_WRITE: u16 = 123;
/// Most registers the write part of function 23 may carry (Modbus: 121).
pub const MAX_RW_WRITE: u16 = 121;

/// Splits a 32-bit value into two registers in `order`.
pub fn split32(v: u32, order: WordOrder) -> [u16; 2] {
    let (hi, lo) = ((v >> 16) as u16, v as u16);
    match order {
        WordOrder::Big => [hi, lo],
        WordOrder::Little => [lo, hi],
    }
}

/// Joins two registers (in address order) holding a 32-bit value in `order`.
pub fn join32(r: [u16; 2], order: WordOrder) -> u32 {
    let (hi, lo) = match order {
        WordOrder::Big => (r[0], r[1]),
        WordOrder::Little => (r[1], r[0]),
    };
    ((hi as u32) << 16) | lo as u32
}

/// The register image of one block.
pub fn encode_block(v: &View, order: WordOrder) -> [u16; MODBUS_BLOCK_LEN as usize] {
    let mut b = [0u16; MODBUS_BLOCK_LEN as usize];
    let mut put32 = |at: u16, x: u32| {
        let [a, c] = split32(x, order);
        b[at as usize] = a;
        b[at as usize + 1] = c;
    };
    put32(reg::OP, (v.op as f32).to_bits());
    put32(reg::SP, (v.sp as f32).to_bits());
    put32(reg::PV, (v.pv as f32).to_bits());
    put32(reg::OP_SEQ, v.op_seq as u32);
    put32(reg::U, (v.u as f32).to_bits());
    put32(reg::FK, (v.fk as f32).to_bits());
    put32(reg::CMD_SEQ, v.cmd_seq as u32);
    b[reg::QUALITY as usize] = v.quality as u16;
    b[reg::METHOD as usize] = v.method as u16;
    b[reg::ENABLED as usize] = v.enabled as u16;
    b[reg::HEARTBEAT as usize] = v.heartbeat as u16;
    b[reg::CMD_AGE_MS as usize] = v.cmd_age_ms.map_or(u16::MAX, |a| a.min(65535) as u16);
    b
}

/// Where each loop's block lies.
#[derive(Debug, Clone)]
pub struct RegisterMap {
    /// (base, loop index), sorted by base.
    blocks: Vec<(u16, usize)>,
    order: WordOrder,
    /// Loop indices whose OP, SP, PV cannot be written.
    read_only: Vec<bool>,
}

/// Values a write sets on one loop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct LoopWrite {
    op: Option<f64>,
    sp: Option<f64>,
    pv: Option<f64>,
}

impl RegisterMap {
    /// The map of `state`'s loops with 32-bit values in `order`.
    pub fn new(state: &State, order: WordOrder) -> RegisterMap {
        let mut blocks: Vec<(u16, usize)> = state
            .loops()
            .iter()
            .enumerate()
            .map(|(i, l)| (l.modbus_base, i))
            .collect();
        blocks.sort_unstable();
        RegisterMap {
            blocks,
            order,
            read_only: Vec::new(),
        }
    }

    /// The same map with the loops `read_only[i]` not writable.
    pub fn with_read_only(mut self, read_only: Vec<bool>) -> RegisterMap {
        self.read_only = read_only;
        self
    }

    /// The loop and offset of register `addr`, if it lies in a block.
    fn locate(&self, addr: u16) -> Option<(usize, u16)> {
        let pos = self.blocks.partition_point(|&(b, _)| b <= addr);
        let (base, i) = *self.blocks.get(pos.checked_sub(1)?)?;
        let off = addr - base;
        (off < MODBUS_BLOCK_LEN).then_some((i, off))
    }

    fn check_range(addr: u16, qty: u16, max: u16) -> Result<(), ExceptionCode> {
        if qty == 0 || qty > max {
            return Err(ExceptionCode::IllegalDataValue);
        }
        if addr as u32 + qty as u32 > 65536 {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        Ok(())
    }

    fn check_read(&self, addr: u16, qty: u16) -> Result<(), ExceptionCode> {
        Self::check_range(addr, qty, MAX_READ)?;
        for a in addr..=(addr + (qty - 1)) {
            self.locate(a).ok_or(ExceptionCode::IllegalDataAddress)?;
        }
        Ok(())
    }

    /// Reads `qty` registers from `addr` (every one must lie in a block).
    pub fn read(&self, state: &State, addr: u16, qty: u16) -> Result<Vec<u16>, ExceptionCode> {
        self.check_read(addr, qty)?;
        let now = monotonic_ns();
        let mut out = Vec::with_capacity(qty as usize);
        let mut cached: Option<(usize, [u16; MODBUS_BLOCK_LEN as usize])> = None;
        for a in addr..=(addr + (qty - 1)) {
            let (i, off) = self.locate(a).ok_or(ExceptionCode::IllegalDataAddress)?;
            let block = match cached {
                Some((ci, b)) if ci == i => b,
                _ => {
                    let b = encode_block(&state.view(i, now), self.order);
                    cached = Some((i, b));
                    b
                }
            };
            out.push(block[off as usize]);
        }
        Ok(out)
    }

    /// Checks a write of `values` at `addr` and returns what it sets, per loop index.
    fn parse_write(
        &self,
        addr: u16,
        values: &[u16],
        max: u16,
    ) -> Result<Vec<(usize, LoopWrite)>, ExceptionCode> {
        let qty = u16::try_from(values.len()).map_err(|_| ExceptionCode::IllegalDataValue)?;
        Self::check_range(addr, qty, max)?;
        let mut out: Vec<(usize, LoopWrite)> = Vec::new();
        let mut k = 0usize;
        while k < values.len() {
            let a = addr + k as u16;
            let (i, off) = self.locate(a).ok_or(ExceptionCode::IllegalDataAddress)?;
            // Only whole float32 fields OP, SP, PV are writable, and not on a read-only loop.
            if off >= reg::OP_SEQ
                || off % 2 != 0
                || k + 1 >= values.len()
                || self.read_only.get(i).copied().unwrap_or(false)
            {
                return Err(ExceptionCode::IllegalDataAddress);
            }
            let v = f32::from_bits(join32([values[k], values[k + 1]], self.order)) as f64;
            let w = match out.last_mut() {
                Some((li, w)) if *li == i => w,
                _ => {
                    out.push((i, LoopWrite::default()));
                    &mut out.last_mut().expect("just pushed").1
                }
            };
            match off {
                reg::OP => w.op = Some(v),
                reg::SP => w.sp = Some(v),
                _ => w.pv = Some(v),
            }
            k += 2;
        }
        Ok(out)
    }

    /// Writes `values` at `addr`: all or nothing.
    pub fn write(&self, state: &State, addr: u16, values: &[u16]) -> Result<(), ExceptionCode> {
        let writes = self.parse_write(addr, values, MAX_WRITE)?;
        Self::apply(state, writes, None);
        Ok(())
    }

    /// Applies parsed writes; with a `peer`, each is one audit line (old → new).
    fn apply(state: &State, writes: Vec<(usize, LoopWrite)>, peer: Option<SocketAddr>) {
        for (i, w) in writes {
            let before = peer.map(|_| state.view(i, monotonic_ns()));
            state.write(i, w.op, w.sp, w.pv);
            if let (Some(peer), Some(b)) = (peer, before) {
                // One line per loop and request; SP and PV (monitoring only) ride along.
                let tag = &state.loops()[i].tag;
                let (var, old, new) = match (w.op, w.sp, w.pv) {
                    (Some(x), _, _) => ("OP", b.op, x),
                    (None, Some(x), _) => ("SP", b.sp, x),
                    (None, None, Some(x)) => ("PV", b.pv, x),
                    _ => continue,
                };
                info!(target: "stictiond::audit", audit = "write", protocol = "modbus", %peer, r#loop = %tag, var, old, new, sp = ?w.sp, pv = ?w.pv, "Modbus write accepted");
            }
        }
    }

    /// Serves one request.
    pub fn handle(&self, state: &State, req: Request<'_>) -> Result<Response, ExceptionCode> {
        self.handle_from(state, req, None)
    }

    /// Serves one request from `peer` (audit lines for its writes).
    pub fn handle_from(
        &self,
        state: &State,
        req: Request<'_>,
        peer: Option<SocketAddr>,
    ) -> Result<Response, ExceptionCode> {
        match req {
            Request::ReadHoldingRegisters(addr, qty) => self
                .read(state, addr, qty)
                .map(Response::ReadHoldingRegisters),
            Request::ReadInputRegisters(addr, qty) => self
                .read(state, addr, qty)
                .map(Response::ReadInputRegisters),
            Request::WriteMultipleRegisters(addr, values) => {
                let writes = self.parse_write(addr, &values, MAX_WRITE)?;
                Self::apply(state, writes, peer);
                Ok(Response::WriteMultipleRegisters(addr, values.len() as u16))
            }
            Request::WriteSingleRegister(addr, value) => {
                // Every writable field is a float32: one register is half of one.
                let writes = self.parse_write(addr, &[value], MAX_WRITE)?;
                Self::apply(state, writes, peer);
                Ok(Response::WriteSingleRegister(addr, value))
            }
            Request::ReadWriteMultipleRegisters(raddr, rqty, waddr, values) => {
                self.check_read(raddr, rqty)?;
                let writes = self.parse_write(waddr, &values, MAX_RW_WRITE)?;
                Self::apply(state, writes, peer);
                self.read(state, raddr, rqty)
                    .map(Response::ReadWriteMultipleRegisters)
            }
            _ => Err(ExceptionCode::IllegalFunction),
        }
    }
}

/// Modbus server counters.
#[derive(Debug, Default)]
pub struct ModbusStats {
    /// Requests answered normally.
    pub ok: AtomicU64,
    /// Exception responses, by code 1, 2, 3 (index 0 unused).
    pub exceptions: [AtomicU64; 4],
    /// Connections accepted.
    pub connections: AtomicU64,
    /// Connections refused (over a connection limit).
    pub refused: AtomicU64,
    /// Connections refused: the peer is not on `modbus.allow`.
    pub not_allowed: AtomicU64,
    /// Connections closed because a frame did not complete within `modbus.frame_timeout_s`.
    pub frame_timeouts: AtomicU64,
    /// Connections closed for an undecodable frame, an I/O error or idleness.
    pub dropped: AtomicU64,
    /// Connections open now.
    pub open: AtomicUsize,
}

#[derive(Clone)]
struct Service {
    map: Arc<RegisterMap>,
    state: Arc<State>,
    stats: Arc<ModbusStats>,
    peer: Option<SocketAddr>,
}

impl tokio_modbus::server::Service for Service {
    type Request = Request<'static>;
    type Response = Response;
    type Exception = ExceptionCode;
    type Future = std::future::Ready<Result<Response, ExceptionCode>>;

    fn call(&self, req: Self::Request) -> Self::Future {
        let r = self.map.handle_from(&self.state, req, self.peer);
        match &r {
            Ok(_) => {
                self.stats.ok.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                let code = u8::from(*e) as usize;
                if let Some(c) = self.stats.exceptions.get(code) {
                    c.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        std::future::ready(r)
    }
}

/// Open connections per client address.
type PerAddress = Arc<Mutex<HashMap<IpAddr, usize>>>;

/// Tracks MBAP frame boundaries in the bytes a client sends: 6 header bytes, the last two of
/// which give the length of the rest.
#[derive(Debug, Default, Clone, Copy)]
struct FrameTracker {
    header: [u8; 6],
    header_len: usize,
    body_left: usize,
}

impl FrameTracker {
    /// Feeds `bytes`; returns whether a frame is incomplete afterwards, and whether a frame
    /// started within them.
    fn feed(&mut self, mut bytes: &[u8]) -> (bool, bool) {
        let mut started = false;
        while !bytes.is_empty() {
            if self.header_len < 6 {
                if self.header_len == 0 {
                    started = true;
                }
                self.header[self.header_len] = bytes[0];
                self.header_len += 1;
                bytes = &bytes[1..];
                if self.header_len == 6 {
                    self.body_left = u16::from_be_bytes([self.header[4], self.header[5]]) as usize;
                    if self.body_left == 0 {
                        self.header_len = 0;
                    }
                }
            } else {
                let n = self.body_left.min(bytes.len());
                self.body_left -= n;
                bytes = &bytes[n..];
                if self.body_left == 0 {
                    self.header_len = 0;
                }
            }
        }
        (self.header_len != 0, started)
    }
}

/// A client connection: closed when a frame is not complete `frame_timeout` after its first byte,
/// or when no frame starts for `idle`; gives its slots back when dropped.
struct Conn {
    stream: TcpStream,
    idle: Duration,
    frame_timeout: Duration,
    frames: FrameTracker,
    mid_frame: bool,
    timer: Pin<Box<tokio::time::Sleep>>,
    stats: Arc<ModbusStats>,
    per_address: PerAddress,
    peer: SocketAddr,
}

impl Drop for Conn {
    fn drop(&mut self) {
        self.stats.open.fetch_sub(1, Ordering::Relaxed);
        release(&self.per_address, self.peer.ip());
    }
}

fn release(per_address: &PerAddress, ip: IpAddr) {
    let mut m = per_address.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(n) = m.get_mut(&ip) {
        *n -= 1;
        if *n == 0 {
            m.remove(&ip);
        }
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        let before = buf.filled().len();
        match Pin::new(&mut this.stream).poll_read(cx, buf) {
            Poll::Ready(Ok(())) => {
                let (mid, started) = this.frames.feed(&buf.filled()[before..]);
                let now = tokio::time::Instant::now();
                if mid && (started || !this.mid_frame) {
                    // A new frame: it must be complete within frame_timeout of now.
                    this.timer.as_mut().reset(now + this.frame_timeout);
                } else if !mid && (this.mid_frame || started) {
                    // Frames complete: the idle time runs from here.
                    this.timer.as_mut().reset(now + this.idle);
                }
                this.mid_frame = mid;
                Poll::Ready(Ok(()))
            }
            Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
            Poll::Pending => match this.timer.as_mut().poll(cx) {
                Poll::Ready(()) => {
                    let why = if this.mid_frame {
                        this.stats.frame_timeouts.fetch_add(1, Ordering::Relaxed);
                        warn!(target: "stictiond::audit", audit = "connection_closed", protocol = "modbus", peer = %this.peer, reason = "frame not complete within modbus.frame_timeout_s", "Modbus connection closed");
                        "frame not complete in time"
                    } else {
                        "idle connection closed"
                    };
                    Poll::Ready(Err(io::Error::new(io::ErrorKind::TimedOut, why)))
                }
                Poll::Pending => Poll::Pending,
            },
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

/// How the Modbus server runs.
#[derive(Debug, Clone)]
pub struct ModbusOptions {
    /// Word order of 32-bit values.
    pub word_order: WordOrder,
    /// Most simultaneous connections.
    pub max_connections: usize,
    /// Idle connections are closed after this long.
    pub idle_timeout: Duration,
    /// Peers allowed to connect.
    pub allow: AddrList,
    /// Most simultaneous connections from one address.
    pub max_connections_per_address: usize,
    /// A frame must be complete this long after its first byte.
    pub frame_timeout: Duration,
    /// DCS addresses, which may use the reserved slots.
    pub dcs: AddrList,
    /// Slots only DCS addresses may use.
    pub dcs_reserved_connections: usize,
    /// Loop indices (configuration order) that cannot be written.
    pub read_only: Vec<bool>,
}

impl ModbusOptions {
    /// The options of `[modbus]` (loops all writable: see [`ModbusOptions::read_only`]).
    pub fn of(m: &ModbusConfig) -> ModbusOptions {
        ModbusOptions {
            word_order: m.word_order,
            max_connections: m.max_connections,
            idle_timeout: Duration::from_secs_f64(m.idle_timeout_s),
            allow: AddrList::new(&m.allow),
            max_connections_per_address: m.max_connections_per_address,
            frame_timeout: Duration::from_secs_f64(m.frame_timeout_s),
            dcs: AddrList::new(&m.dcs),
            dcs_reserved_connections: m.dcs_reserved_connections,
            read_only: Vec::new(),
        }
    }
}

/// Binds `addr` (errors are reported before anything else starts).
pub async fn bind(addr: SocketAddr) -> io::Result<TcpListener> {
    TcpListener::bind(addr).await
}

/// Serves Modbus TCP on `listener` until the task is dropped.
pub async fn serve(
    listener: TcpListener,
    state: Arc<State>,
    opts: ModbusOptions,
    stats: Arc<ModbusStats>,
) {
    let service = Service {
        map: Arc::new(
            RegisterMap::new(&state, opts.word_order).with_read_only(opts.read_only.clone()),
        ),
        state,
        stats: Arc::clone(&stats),
        peer: None,
    };
    let per_address: PerAddress = Arc::default();
    let server = tokio_modbus::server::tcp::Server::new(listener);
    let on_connected = |stream: TcpStream, peer: SocketAddr| {
        let mut service = service.clone();
        let stats = Arc::clone(&stats);
        let opts = opts.clone();
        let per_address = Arc::clone(&per_address);
        async move {
            let refuse = |reason: &str, counter: &AtomicU64| {
                counter.fetch_add(1, Ordering::Relaxed);
                warn!(target: "stictiond::audit", audit = "connection_refused", protocol = "modbus", %peer, reason, "Modbus connection refused");
            };
            if !opts.allow.contains(peer.ip()) {
                refuse("not on modbus.allow", &stats.not_allowed);
                return Ok(None);
            }
            let dcs = opts.dcs.contains(peer.ip());
            let limit = if dcs {
                opts.max_connections
            } else {
                opts.max_connections - opts.dcs_reserved_connections
            };
            if stats.open.fetch_add(1, Ordering::Relaxed) >= limit {
                stats.open.fetch_sub(1, Ordering::Relaxed);
                refuse(
                    if dcs || opts.dcs_reserved_connections == 0 {
                        "too many connections (modbus.max_connections)"
                    } else {
                        "too many connections (the rest are reserved for modbus.dcs)"
                    },
                    &stats.refused,
                );
                return Ok(None);
            }
            {
                let mut m = per_address.lock().unwrap_or_else(|p| p.into_inner());
                let n = m.entry(peer.ip()).or_insert(0);
                if *n >= opts.max_connections_per_address {
                    drop(m);
                    stats.open.fetch_sub(1, Ordering::Relaxed);
                    refuse(
                        "too many connections from this address (modbus.max_connections_per_address)",
                        &stats.refused,
                    );
                    return Ok(None);
                }
                *n += 1;
            }
            let _ = stream.set_nodelay(true);
            stats.connections.fetch_add(1, Ordering::Relaxed);
            debug!(%peer, "Modbus client connected");
            service.peer = Some(peer);
            let conn = Conn {
                stream,
                idle: opts.idle_timeout,
                frame_timeout: opts.frame_timeout,
                frames: FrameTracker::default(),
                mid_frame: false,
                timer: Box::pin(tokio::time::sleep(opts.idle_timeout)),
                stats,
                per_address,
                peer,
            };
            Ok(Some((service, conn)))
        }
    };
    let on_error = {
        let stats = Arc::clone(&stats);
        move |e: io::Error| {
            let n = stats.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                info!(error = %e, dropped = n, "Modbus connection closed");
            }
        }
    };
    loop {
        // `serve` only returns when accept() fails (e.g. out of file descriptors): go on.
        if let Err(e) = server.serve(&on_connected, on_error.clone()).await {
            warn!(error = %e, "Modbus accept failed; retrying");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GatewayConfig;
    use std::borrow::Cow;

    fn rig(order: &str) -> (State, RegisterMap) {
        let cfg: GatewayConfig = crate::config::parse(
            &format!(
                "[modbus]\nword_order = \"{order}\"\n[[loop]]\nid = 1\n[[loop]]\nid = 2\nmodbus_base = 100\n"
            ),
            "t.toml",
        )
        .unwrap();
        let (st, _rx) = State::new(&cfg);
        let map = RegisterMap::new(&st, cfg.modbus.word_order);
        (st, map)
    }

    fn float_regs(v: f32, order: WordOrder) -> [u16; 2] {
        split32(v.to_bits(), order)
    }

    #[test]
    fn word_order_swaps_registers_not_bytes() {
        let bits = 1.5f32.to_bits(); // 0x3FC00000
        assert_eq!(split32(bits, WordOrder::Big), [0x3FC0, 0x0000]);
        assert_eq!(split32(bits, WordOrder::Little), [0x0000, 0x3FC0]);
        for o in [WordOrder::Big, WordOrder::Little] {
            assert_eq!(join32(split32(0xDEADBEEF, o), o), 0xDEADBEEF);
        }
    }

    #[test]
    fn op_write_reads_back_with_its_seq_in_both_word_orders() {
        for (name, order) in [("big", WordOrder::Big), ("little", WordOrder::Little)] {
            let (st, map) = rig(name);
            let op = float_regs(42.25, order);
            map.write(&st, 100, &op).unwrap();
            map.write(&st, 100, &op).unwrap();
            let r = map.read(&st, 100, 19).unwrap();
            assert_eq!(f32::from_bits(join32([r[0], r[1]], order)), 42.25);
            assert_eq!(join32([r[6], r[7]], order), 2, "two writes, two samples");
            assert_eq!(r[12], 4, "no command yet");
            assert_eq!(f32::from_bits(join32([r[8], r[9]], order)), 42.25, "u = OP");
            assert_eq!(r[18], 65535, "never heard from the daemon");
            assert_eq!(
                map.read(&st, 0, 8).unwrap()[6..8],
                [0, 0],
                "loop 1 untouched"
            );
        }
    }

    #[test]
    fn malformed_requests_get_the_right_exception() {
        let (st, map) = rig("big");
        let op = float_regs(1.0, WordOrder::Big);
        use ExceptionCode::*;
        let cases: Vec<(Request<'static>, ExceptionCode)> = vec![
            (Request::ReadCoils(0, 1), IllegalFunction),
            (Request::WriteSingleCoil(0, true), IllegalFunction),
            (Request::ReportServerId, IllegalFunction),
            (Request::MaskWriteRegister(0, 0, 0), IllegalFunction),
            (
                Request::Custom(0x41, Cow::Borrowed(&[1, 2])),
                IllegalFunction,
            ),
            (Request::ReadHoldingRegisters(32, 1), IllegalDataAddress),
            (Request::ReadHoldingRegisters(30, 4), IllegalDataAddress),
            (Request::ReadHoldingRegisters(65535, 2), IllegalDataAddress),
            (Request::ReadHoldingRegisters(0, 0), IllegalDataValue),
            (Request::ReadHoldingRegisters(0, 126), IllegalDataValue),
            (Request::ReadInputRegisters(5000, 1), IllegalDataAddress),
            (Request::WriteSingleRegister(0, 1), IllegalDataAddress),
            (
                Request::WriteMultipleRegisters(1, Cow::Owned(op.to_vec())),
                IllegalDataAddress,
            ),
            (
                Request::WriteMultipleRegisters(8, Cow::Owned(op.to_vec())),
                IllegalDataAddress,
            ),
            (
                Request::WriteMultipleRegisters(20, Cow::Owned(op.to_vec())),
                IllegalDataAddress,
            ),
            (
                Request::WriteMultipleRegisters(0, Cow::Owned(vec![0; 3])),
                IllegalDataAddress,
            ),
            (
                Request::WriteMultipleRegisters(0, Cow::Owned(vec![0; 124])),
                IllegalDataValue,
            ),
            (
                Request::ReadWriteMultipleRegisters(0, 200, 0, Cow::Owned(op.to_vec())),
                IllegalDataValue,
            ),
        ];
        for (req, want) in cases {
            let shown = format!("{req:?}");
            assert_eq!(map.handle(&st, req).unwrap_err(), want, "{shown}");
        }
        assert_eq!(
            st.view(0, 0).op_seq,
            0,
            "no rejected request wrote anything"
        );
    }

    #[test]
    fn a_write_spanning_op_sp_pv_is_one_sample_and_fc23_reads_after_writing() {
        let (st, map) = rig("big");
        let mut v = Vec::new();
        for x in [55.0f32, 50.0, 49.5] {
            v.extend_from_slice(&float_regs(x, WordOrder::Big));
        }
        let r = map
            .handle(
                &st,
                Request::ReadWriteMultipleRegisters(0, 8, 0, Cow::Owned(v)),
            )
            .unwrap();
        let Response::ReadWriteMultipleRegisters(r) = r else {
            panic!("{r:?}")
        };
        assert_eq!(join32([r[6], r[7]], WordOrder::Big), 1);
        let view = st.view(0, 0);
        assert_eq!((view.op, view.sp, view.pv), (55.0, 50.0, 49.5));
    }

    #[test]
    fn a_read_only_loop_answers_writes_with_illegal_data_address_and_reads_normally() {
        let (st, map) = rig("big");
        let map = map.with_read_only(vec![false, true]);
        let op = float_regs(3.0, WordOrder::Big);
        assert_eq!(
            map.write(&st, 100, &op),
            Err(ExceptionCode::IllegalDataAddress)
        );
        assert_eq!(
            map.handle(
                &st,
                Request::WriteMultipleRegisters(0, Cow::Owned(op.to_vec()))
            )
            .map(|_| ()),
            Ok(()),
            "the other loop stays writable"
        );
        assert_eq!(st.view(1, 0).op_seq, 0);
        assert!(map.read(&st, 100, 19).is_ok());
    }

    #[test]
    fn frame_tracker_sees_mbap_boundaries_across_reads() {
        let mut f = FrameTracker::default();
        // Read holding registers: 6 header bytes, length 6.
        let frame = [0, 1, 0, 0, 0, 6, 1, 3, 0, 0, 0, 1];
        assert_eq!(f.feed(&frame), (false, true));
        assert_eq!(f.feed(&frame[..3]), (true, true));
        assert_eq!(f.feed(&frame[3..9]), (true, false));
        assert_eq!(f.feed(&frame[9..]), (false, false));
        // Length 0xFFFF and a trickle: the frame stays incomplete.
        assert_eq!(f.feed(&[0, 1, 0, 0, 0xFF, 0xFF]), (true, true));
        for _ in 0..1000 {
            assert_eq!(f.feed(&[7]), (true, false));
        }
        let mut two = frame.to_vec();
        two.extend_from_slice(&frame[..4]);
        let mut g = FrameTracker::default();
        assert_eq!(g.feed(&two), (true, true));
    }

    #[test]
    fn nan_op_is_forwarded_as_a_sample() {
        let (st, map) = rig("big");
        map.write(&st, 0, &float_regs(f32::NAN, WordOrder::Big))
            .unwrap();
        let mut b = Vec::new();
        st.samples_into(&mut b);
        assert!(b[0].op.is_nan() && b[0].seq == 1);
    }
}
