//! The test plant the integration tests drive by hand: the plant's side of the daemon's iceoryx2
//! channel (publish OP batches, read commands), without plantsim's controller or valve.

use super::Rig;
use std::time::{Duration, Instant};
use stictiond::ipc::{self, Channel, Command, OpSample};

type Service = iceoryx2::prelude::ipc::Service;

/// An OP publisher and a command subscriber on a rig's channel.
pub struct RawPlant {
    _node: iceoryx2::prelude::Node<Service>,
    /// OP batches of up to the `max_batch` given to [`RawPlant::new`], with the OP-ready event.
    pub publisher: ipc::BatchPublisher<OpSample>,
    /// The daemon's command batches.
    pub subscriber: iceoryx2::port::subscriber::Subscriber<Service, [Command], ipc::BatchHeader>,
}

impl RawPlant {
    /// Opens the plant's ports on `rig`'s channel; OP batches hold up to `max_batch` samples.
    pub fn new(rig: &Rig, max_batch: usize) -> RawPlant {
        let ch = Channel::new(&rig.namespace, Some(&rig.prefix)).unwrap();
        let node = ch.node("test_plant").unwrap();
        let op = ch.op_service(&node).unwrap();
        let ev = ch.event_service(&node, ipc::OP_READY).unwrap();
        let publisher = ipc::batch_publisher(&op, &ev, max_batch).unwrap();
        let cmd = ch.cmd_service(&node).unwrap();
        let subscriber = cmd.subscriber_builder().create().unwrap();
        RawPlant {
            _node: node,
            publisher,
            subscriber,
        }
    }

    /// Publishes one sample of `loop_id`; returns its OP timestamp.
    pub fn publish(&mut self, loop_id: u32, seq: u64, op: f64) -> u64 {
        let timestamp_ns = ipc::monotonic_ns();
        self.publisher
            .send(&[OpSample {
                loop_id,
                seq,
                timestamp_ns,
                op,
                ..Default::default()
            }])
            .unwrap();
        timestamp_ns
    }

    /// Publishes one sample of `loop_id` and returns the command answering it (by OP timestamp),
    /// or None if none came within 5 s.
    pub fn exchange(&mut self, loop_id: u32, seq: u64, op: f64) -> Option<Command> {
        let ts = self.publish(loop_id, seq, op);
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until {
            let mut found = None;
            ipc::drain(&self.subscriber, |_, _, c| {
                if c.op_timestamp_ns == ts {
                    found = Some(*c)
                }
            })
            .unwrap();
            if found.is_some() {
                return found;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        None
    }

    /// Every command waiting now.
    pub fn drain_all(&self) -> Vec<Command> {
        let mut v = Vec::new();
        ipc::drain(&self.subscriber, |_, _, c| v.push(*c)).unwrap();
        v
    }

    /// Receives for `ticks` daemon ticks of 10 ms (bounded: at most 10 s), calling `each_tick`
    /// before each; returns the number of batches and every command received.
    pub fn collect(
        &mut self,
        ticks: u64,
        mut each_tick: impl FnMut(&mut Self, u64),
    ) -> (u64, Vec<Command>) {
        let until = Instant::now() + Duration::from_secs(10);
        let (mut batches, mut cmds) = (0, Vec::new());
        for k in 0..ticks {
            each_tick(self, k);
            std::thread::sleep(Duration::from_millis(10));
            let st = ipc::drain(&self.subscriber, |_, _, c| cmds.push(*c)).unwrap();
            batches += st.batches;
            if Instant::now() > until {
                break;
            }
        }
        (batches, cmds)
    }
}
