//! What the gateway knows about each loop: the DCS's newest OP (with the gateway's own seq) and the
//! daemon's newest command. Shared by the protocol servers (tokio tasks) and the two iceoryx2
//! threads; every access is a short critical section without I/O.

use crate::config::GatewayConfig;
use crate::ipc::{monotonic_ns, Command, OpSample};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::Mutex;

use crate::ipc::quality_code::NO_COMMAND as QUALITY_NO_COMMAND;

/// A configured loop.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoopInfo {
    /// Loop id on the wire.
    pub id: u32,
    /// Tag (OPC UA object name).
    pub tag: String,
    /// First Modbus register of its block.
    pub modbus_base: u16,
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    op: f64,
    sp: f64,
    pv: f64,
    /// 0 until the DCS first writes OP; +1 per OP write.
    seq: u64,
    op_ts: u64,
    /// Newest command answering an OP of this gateway instance.
    cmd: Option<Command>,
    cmd_rx_ns: u64,
    /// When any command for this loop last arrived (0: never).
    last_rx_ns: u64,
    heartbeat: u32,
    method: u8,
    enabled: u8,
}

/// What a DCS sees of one loop at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Last OP written by the DCS (0 before the first write).
    pub op: f64,
    /// Last setpoint written (monitoring).
    pub sp: f64,
    /// Last PV written (monitoring).
    pub pv: f64,
    /// Seq of the last OP sample (0: none yet).
    pub op_seq: u64,
    /// Valve command: the daemon's u, or the DCS's own OP when there is no usable command.
    pub u: f64,
    /// Compensation term (0 without a usable command).
    pub fk: f64,
    /// Quality code: as on the wire, [`QUALITY_NO_COMMAND`] without a usable command.
    pub quality: u8,
    /// Method code of the daemon's loop ([`crate::ipc::method_code`]).
    pub method: u8,
    /// 1 if the daemon has compensation switched on.
    pub enabled: u8,
    /// Commands received from the daemon for this loop (one per daemon tick), wrapping.
    pub heartbeat: u32,
    /// Seq of the OP sample the shown command answers (0: none).
    pub cmd_seq: u64,
    /// Time since the last command for this loop arrived, ms (`None`: never).
    pub cmd_age_ms: Option<u64>,
}

/// Gateway-wide counters.
#[derive(Debug, Default)]
pub struct Counters {
    /// OP writes by any client.
    pub op_writes: AtomicU64,
    /// Commands received from the daemon (all loops).
    pub commands: AtomicU64,
    /// Commands for loop ids this gateway does not serve.
    pub unknown_loop: AtomicU64,
    /// OP batches published.
    pub batches: AtomicU64,
    /// iceoryx2 errors (publish/receive).
    pub ipc_errors: AtomicU64,
}

/// The shared state of all loops.
pub struct State {
    loops: Vec<LoopInfo>,
    index: HashMap<u32, usize>,
    slots: Mutex<Vec<Slot>>,
    start_ns: u64,
    command_timeout_ns: u64,
    wake: SyncSender<()>,
    /// Counters.
    pub counters: Counters,
}

impl State {
    /// State for the loops of `cfg`, and the receiver the OP publisher waits on (one wake-up per
    /// burst of OP writes).
    pub fn new(cfg: &GatewayConfig) -> (State, Receiver<()>) {
        let loops: Vec<LoopInfo> = cfg
            .loops
            .iter()
            .enumerate()
            .map(|(i, l)| LoopInfo {
                id: l.id,
                tag: l.tag(),
                modbus_base: cfg.modbus_base(i),
            })
            .collect();
        let index = loops.iter().enumerate().map(|(i, l)| (l.id, i)).collect();
        let (wake, rx) = std::sync::mpsc::sync_channel(1);
        let n = loops.len();
        (
            State {
                loops,
                index,
                slots: Mutex::new(vec![Slot::default(); n]),
                start_ns: monotonic_ns(),
                command_timeout_ns: cfg.gateway.command_timeout_ms * 1_000_000,
                wake,
                counters: Counters::default(),
            },
            rx,
        )
    }

    /// The configured loops, in order.
    pub fn loops(&self) -> &[LoopInfo] {
        &self.loops
    }

    fn slots(&self) -> std::sync::MutexGuard<'_, Vec<Slot>> {
        // A panic while holding the lock cannot leave a slot half-written (plain Copy data).
        self.slots.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Writes the values given for loop `i`. Writing `op` (any value, NaN included: the daemon
    /// judges it) is one new OP sample: its seq advances by one and the publisher is woken.
    /// Returns the loop's OP seq after the write.
    pub fn write(&self, i: usize, op: Option<f64>, sp: Option<f64>, pv: Option<f64>) -> u64 {
        let seq = {
            let mut slots = self.slots();
            let s = &mut slots[i];
            if let Some(v) = sp {
                s.sp = v;
            }
            if let Some(v) = pv {
                s.pv = v;
            }
            if let Some(v) = op {
                s.op = v;
                s.seq += 1;
                s.op_ts = monotonic_ns();
            }
            s.seq
        };
        if op.is_some() {
            self.counters.op_writes.fetch_add(1, Ordering::Relaxed);
            // Full means a wake-up is already pending: it will publish this write too.
            let _ = self.wake.try_send(());
        }
        seq
    }

    /// The current OP sample of every loop the DCS has written at least once, in configuration
    /// order (a full image each time: a dropped batch loses nothing but intermediate values).
    pub fn samples_into(&self, out: &mut Vec<OpSample>) {
        out.clear();
        let slots = self.slots();
        for (l, s) in self.loops.iter().zip(slots.iter()) {
            if s.seq > 0 {
                out.push(OpSample {
                    loop_id: l.id,
                    reserved: 0,
                    seq: s.seq,
                    timestamp_ns: s.op_ts,
                    op: s.op,
                    sp: s.sp,
                    pv: s.pv,
                });
            }
        }
    }

    /// Takes in one command from the daemon, received at `now` ([`monotonic_ns`]).
    pub fn on_command(&self, c: &Command, now: u64) {
        self.counters.commands.fetch_add(1, Ordering::Relaxed);
        let Some(&i) = self.index.get(&c.loop_id) else {
            self.counters.unknown_loop.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let mut slots = self.slots();
        let s = &mut slots[i];
        s.heartbeat = s.heartbeat.wrapping_add(1);
        s.last_rx_ns = now.max(1);
        s.method = c.method;
        s.enabled = c.enabled;
        // Only a command answering an OP this gateway instance published (and not older than
        // the one shown) is shown: a daemon that outlived a gateway restart still answers the
        // old gateway's seqs.
        let ours = s.seq > 0 && c.op_timestamp_ns >= self.start_ns && c.seq <= s.seq;
        let newer = s.cmd.is_none_or(|p| {
            c.op_timestamp_ns > p.op_timestamp_ns
                || (c.op_timestamp_ns == p.op_timestamp_ns && c.timestamp_ns >= p.timestamp_ns)
        });
        if ours && newer {
            s.cmd = Some(*c);
            s.cmd_rx_ns = now;
        }
    }

    /// What the DCS sees of loop `i` at `now`.
    pub fn view(&self, i: usize, now: u64) -> View {
        let s = self.slots()[i];
        let usable = s
            .cmd
            .filter(|_| now.saturating_sub(s.cmd_rx_ns) <= self.command_timeout_ns);
        let (u, fk, quality, cmd_seq) = match usable {
            Some(c) => (c.u, c.fk, c.quality, c.seq),
            None => (
                s.op,
                0.0,
                QUALITY_NO_COMMAND,
                s.cmd.map(|c| c.seq).unwrap_or(0),
            ),
        };
        View {
            op: s.op,
            sp: s.sp,
            pv: s.pv,
            op_seq: s.seq,
            u,
            fk,
            quality,
            method: s.method,
            enabled: s.enabled,
            heartbeat: s.heartbeat,
            cmd_seq,
            cmd_age_ms: (s.last_rx_ns > 0).then(|| now.saturating_sub(s.last_rx_ns) / 1_000_000),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> (State, Receiver<()>) {
        let cfg: GatewayConfig = crate::config::parse(
            "[gateway]\ncommand_timeout_ms = 100\n[[loop]]\nid = 7\n[[loop]]\nid = 8\n",
            "t.toml",
        )
        .unwrap();
        State::new(&cfg)
    }

    fn answer(sample: &OpSample, u: f64) -> Command {
        Command {
            loop_id: sample.loop_id,
            quality: 0,
            method: 1,
            enabled: 1,
            seq: sample.seq,
            timestamp_ns: monotonic_ns(),
            op_timestamp_ns: sample.timestamp_ns,
            fk: u - sample.op,
            u,
            ..Default::default()
        }
    }

    #[test]
    fn seq_advances_only_on_op_writes_and_unwritten_loops_are_not_published() {
        let (st, wake) = state();
        let mut batch = Vec::new();
        st.samples_into(&mut batch);
        assert!(
            batch.is_empty(),
            "nothing is published before the DCS writes OP"
        );
        assert_eq!(st.write(0, None, Some(1.0), Some(2.0)), 0);
        assert!(wake.try_recv().is_err(), "SP/PV alone are not a sample");
        assert_eq!(st.write(0, Some(40.0), None, None), 1);
        assert_eq!(st.write(0, Some(40.0), None, None), 2);
        assert!(wake.try_recv().is_ok());
        assert!(wake.try_recv().is_err(), "wake-ups coalesce");
        st.samples_into(&mut batch);
        assert_eq!(batch.len(), 1);
        assert_eq!(
            (batch[0].loop_id, batch[0].seq, batch[0].op, batch[0].sp),
            (7, 2, 40.0, 1.0)
        );
    }

    #[test]
    fn commands_are_shown_until_they_time_out_then_op_passes_through() {
        let (st, _wake) = state();
        let now = monotonic_ns();
        assert_eq!(st.view(0, now).quality, QUALITY_NO_COMMAND);
        st.write(0, Some(30.0), None, None);
        let mut batch = Vec::new();
        st.samples_into(&mut batch);
        let c = answer(&batch[0], 32.5);
        st.on_command(&c, now);
        let v = st.view(0, now);
        assert_eq!(
            (v.quality, v.u, v.fk, v.cmd_seq, v.heartbeat),
            (0, 32.5, 2.5, 1, 1)
        );
        assert_eq!((v.method, v.enabled, v.cmd_age_ms), (1, 1, Some(0)));
        let later = now + 200_000_000;
        let v = st.view(0, later);
        assert_eq!((v.quality, v.u, v.fk), (QUALITY_NO_COMMAND, 30.0, 0.0));
        assert_eq!(v.cmd_age_ms, Some(200));
        // The other loop never saw anything.
        assert_eq!(st.view(1, later).cmd_age_ms, None);
    }

    #[test]
    fn commands_answering_another_gateway_instance_count_only_as_heartbeat() {
        let (st, _wake) = state();
        st.write(0, Some(30.0), None, None);
        let old = Command {
            loop_id: 7,
            seq: 5000,
            op_timestamp_ns: 1,
            u: 99.0,
            ..Default::default()
        };
        let now = monotonic_ns();
        st.on_command(&old, now);
        let v = st.view(0, now);
        assert_eq!((v.quality, v.heartbeat, v.u), (QUALITY_NO_COMMAND, 1, 30.0));
        st.on_command(&Command { loop_id: 99, ..old }, now);
        assert_eq!(st.counters.unknown_loop.load(Ordering::Relaxed), 1);
    }
}
