//! The plant's iceoryx2 transport: OP batches out (`op` service, `op/ready` event), command
//! batches in (`cmd` service, woken by `cmd/ready`), as the daemon's tick expects.

use super::hil::Transport;
use super::HilError;
use crate::config::SimConfig;
use crate::ipc::{self, BatchPublisher, Channel, Command, OpSample};
use crate::sim::PlantOutput;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ipc::Service, Node};
use std::time::Duration;
use stictiond_wire::rt::now_ns;

/// Longest single wait for a command event in lock-step, so `stop` is seen promptly.
const MAX_WAIT_NS: u64 = 20_000_000;
/// How often a free-running plant reclaims what dead nodes left (a SIGKILLed daemon), ns.
const CLEANUP_INTERVAL_NS: u64 = 1_000_000_000;

/// The plant's end of the iceoryx2 channel.
pub(crate) struct Iceoryx2 {
    node: Node<Service>,
    op_pub: BatchPublisher<OpSample>,
    cmd_sub: Subscriber<Service, [Command], ipc::BatchHeader>,
    cmd_listener: Listener<Service>,
    batch: Vec<OpSample>,
    first_id: u32,
    /// Commands answering OPs published before this instant belong to an earlier run.
    run_start: u64,
    last_cleanup: u64,
}

impl Iceoryx2 {
    /// Opens the ports of `cfg.hil`'s channel.
    pub(crate) fn open(cfg: &SimConfig) -> Result<Iceoryx2, HilError> {
        let h = &cfg.hil;
        let n = h.loops as usize;
        let channel =
            Channel::with_root(&h.namespace, h.prefix.as_deref(), h.root_path.as_deref())?;
        let node = channel.node(&format!("plantsim_{}", std::process::id()))?;
        let op_svc = channel.op_service(&node)?;
        let op_events = channel.event_service(&node, ipc::OP_READY)?;
        let op_pub = ipc::batch_publisher::<OpSample>(&op_svc, &op_events, n)?;
        let cmd_sub = channel
            .cmd_service(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc::IpcError(format!("create subscriber: {e:?}")))?;
        let cmd_listener = channel
            .event_service(&node, ipc::CMD_READY)?
            .listener_builder()
            .create()
            .map_err(|e| ipc::IpcError(format!("create listener: {e:?}")))?;
        let now = now_ns();
        Ok(Iceoryx2 {
            node,
            op_pub,
            cmd_sub,
            cmd_listener,
            batch: Vec::with_capacity(n),
            first_id: cfg.run.loop_id,
            run_start: now,
            last_cleanup: now,
        })
    }
}

impl Transport for Iceoryx2 {
    fn publish(
        &mut self,
        outputs: &[PlantOutput],
        seqs: &mut [Option<u64>],
    ) -> Result<(), HilError> {
        let ts = now_ns();
        self.batch.clear();
        self.batch
            .extend(outputs.iter().zip(self.first_id..).map(|(o, id)| OpSample {
                loop_id: id,
                reserved: 0,
                seq: o.k,
                timestamp_ns: ts,
                op: o.op,
                sp: o.sp,
                pv: o.pv,
            }));
        self.op_pub.send(&self.batch)?;
        for (s, o) in seqs.iter_mut().zip(outputs) {
            *s = Some(o.k);
        }
        Ok(())
    }

    fn receive(
        &mut self,
        _seqs: &[Option<u64>],
        latest: &mut [Option<Command>],
    ) -> Result<(), HilError> {
        let (first_id, run_start) = (self.first_id, self.run_start);
        ipc::drain(&self.cmd_sub, |_, _, c| {
            let Some(l) = c
                .loop_id
                .checked_sub(first_id)
                .and_then(|i| latest.get_mut(i as usize))
            else {
                return;
            };
            let newer = l.is_none_or(|l| c.seq >= l.seq || c.op_timestamp_ns > l.op_timestamp_ns);
            if c.op_timestamp_ns >= run_start && newer {
                *l = Some(*c);
            }
        })?;
        Ok(())
    }

    fn wait(&mut self, deadline_ns: u64) {
        let left = deadline_ns.saturating_sub(now_ns()).min(MAX_WAIT_NS);
        let _ = self
            .cmd_listener
            .timed_wait(|_| {}, Duration::from_nanos(left));
    }

    fn idle(&mut self) {
        // Reclaim what a SIGKILLed daemon left, so its restart finds free ports.
        let now = now_ns();
        if now.saturating_sub(self.last_cleanup) > CLEANUP_INTERVAL_NS {
            self.node.try_cleanup_dead_nodes();
            self.last_cleanup = now;
        }
    }
}
