#!/usr/bin/env python3
"""Latency from a Modbus write of OP to the answering command readable back, through the whole
chain pymodbus -> stictiond-gateway -> iceoryx2 -> stictiond run -> iceoryx2 -> gateway -> pymodbus.

Starts its own daemon and gateway (unique iceoryx2 prefix, free loopback port), then per sample:

  t0 = now; write OP (function 16, one sample); read the block (function 03) until cmd_seq equals
  the seq of that write; latency = now - t0.

In the event case the read loop polls without sleeping, so the result includes up to one Modbus
round trip of polling granularity; in the tick case it pauses --tick-poll-us between polls (on 2
cores a busy poll starves the daemon's tick). Reported side by side, in the same invocation:

  * reference: one bare Modbus read round trip (function 03, 19 registers) through the gateway;
  * the daemon's own op_to_cmd histogram (gateway's OP timestamp -> command published), from
    `stictiond status --json`.

Cases: the daemon in trigger = "event" (woken by each OP batch) and in trigger = "tick" with a
10 ms period (the command waits for the next tick; writes are made at a random phase against
it). Loopback only.

  python3 bench/gateway_latency.py --stictiond target/release/stictiond --samples 5000
"""

import argparse
import json
import os
import platform
import random
import socket
import subprocess
import sys
import tempfile
import time

from pymodbus.client import ModbusTcpClient

DT = ModbusTcpClient.DATATYPE
OP_SEQ, CMD_SEQ, QUALITY, USED = 6, 16, 12, 19


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def summary(xs):
    us = [x * 1e6 for x in xs]
    return {"n": len(us), "min_us": min(us), "p50_us": pct(us, 0.5), "p90_us": pct(us, 0.9),
            "p99_us": pct(us, 0.99), "p999_us": pct(us, 0.999), "max_us": max(us)}


def u32(regs, at):
    return ModbusTcpClient.convert_from_registers(regs[at:at + 2], DT.UINT32)


def wait_line(path, text, proc, timeout=20):
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if proc.poll() is not None:
            sys.exit(f"{proc.args} exited:\n{open(path).read()}")
        if text in open(path).read():
            return
        time.sleep(0.02)
    sys.exit(f"timed out waiting for {text!r} in {path}")


def run_case(args, trigger, tick_ms, tmp, n):
    tag = f"lat{os.getpid()}{trigger}"
    prefix = f"{tag}_"
    port = free_port()
    stale = 1000000 if trigger == "event" else 1000
    daemon_toml = os.path.join(tmp, f"d-{trigger}.toml")
    with open(daemon_toml, "w") as f:
        f.write(f'[daemon]\ntick_period_ms = {tick_ms}\ntrigger = "{trigger}"\nstale_ticks = {stale}\n'
                f'summary_interval_s = 0\n[ipc]\nnamespace = "{tag}"\nprefix = "{prefix}"\n'
                f'[log]\nlevel = "warn"\n[[loop]]\nid = 1\n'
                'compensator = { method = "sinusoid", amplitude = 2.0, omega = 1.0 }\n')
    gw_toml = os.path.join(tmp, f"g-{trigger}.toml")
    with open(gw_toml, "w") as f:
        f.write(f'[ipc]\nnamespace = "{tag}"\nprefix = "{prefix}"\n[log]\nlevel = "info"\n'
                f'[modbus]\nlisten = "127.0.0.1:{port}"\n[[loop]]\nid = 1\n')
    dlog, glog = os.path.join(tmp, f"d-{trigger}.log"), os.path.join(tmp, f"g-{trigger}.log")
    daemon = subprocess.Popen([args.stictiond, "run", "--config", daemon_toml],
                              stderr=open(dlog, "w"), stdout=subprocess.DEVNULL)
    gateway = subprocess.Popen([args.gateway, "run", "--config", gw_toml],
                               stderr=open(glog, "w"), stdout=subprocess.DEVNULL)
    try:
        wait_line(glog, "gateway ready", gateway)
        time.sleep(0.3)
        c = ModbusTcpClient("127.0.0.1", port=port, timeout=3, retries=0)
        assert c.connect()
        ref, lat, polls, bad = [], [], 0, 0
        seq = 0
        for k in range(args.warmup + n):
            t0 = time.perf_counter()
            r = c.read_holding_registers(0, count=USED)
            t1 = time.perf_counter()
            assert not r.isError()
            if k >= args.warmup:
                ref.append(t1 - t0)
            seq = u32(r.registers, OP_SEQ)
            op = 40.0 + (k % 20)
            if trigger == "tick":
                # A random phase against the daemon's tick, or every write would land just after
                # one (the previous answer came right after it) and wait a whole period.
                time.sleep(random.uniform(0.0, tick_ms / 1e3))
            t0 = time.perf_counter()
            w = c.write_registers(0, ModbusTcpClient.convert_to_registers(op, DT.FLOAT32))
            assert not w.isError()
            while True:
                r = c.read_holding_registers(0, count=USED)
                polls += 1
                if u32(r.registers, CMD_SEQ) == seq + 1:
                    break
                if trigger == "tick":
                    time.sleep(args.tick_poll_us / 1e6)
            t1 = time.perf_counter()
            if r.registers[QUALITY] != 0:
                bad += 1
            if k >= args.warmup:
                lat.append(t1 - t0)
        c.close()
        st = subprocess.run([args.stictiond, "status", "--json", "--config", daemon_toml],
                            capture_output=True, text=True, check=True)
        o2c = json.loads(st.stdout)["op_to_cmd"]
        return {
            "trigger": trigger, "tick_ms": tick_ms,
            "write_to_command": summary(lat),
            "modbus_read_round_trip": summary(ref),
            "daemon_op_to_cmd_us": {k.replace("_ns", "_us"): (v / 1e3 if k.endswith("_ns") else v)
                                    for k, v in o2c.items()},
            "reads_per_sample": polls / (args.warmup + n),
            "not_good_answers": bad,
        }
    finally:
        for p in (gateway, daemon):
            p.terminate()
        for p in (gateway, daemon):
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
        for root in ("/dev/shm", "/tmp/iceoryx2"):
            for d, _, files in os.walk(root):
                for name in files:
                    if name.startswith(prefix):
                        try:
                            os.remove(os.path.join(d, name))
                        except OSError:
                            pass


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stictiond", default="target/release/stictiond")
    p.add_argument("--gateway", default=None,
                   help="the gateway binary (default: stictiond-gateway beside --stictiond)")
    p.add_argument("--samples", type=int, default=5000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--tick-poll-us", type=float, default=200.0,
                   help="pause between polls in the tick case, so polling does not starve the daemon")
    p.add_argument("--json", action="store_true", help="print JSON only")
    args = p.parse_args()
    if args.gateway is None:
        args.gateway = os.path.join(os.path.dirname(args.stictiond), "stictiond-gateway")
    with tempfile.TemporaryDirectory() as tmp:
        results = [run_case(args, "event", 1000, tmp, args.samples),
                   run_case(args, "tick", 10, tmp, args.samples)]
    meta = {"python": platform.python_version(), "pymodbus": __import__("pymodbus").__version__,
            "kernel": platform.release(), "nproc": os.cpu_count(),
            "loadavg": os.getloadavg(), "samples": args.samples}
    if args.json:
        print(json.dumps({"meta": meta, "results": results}, indent=1))
        return
    print(f"# {meta}")
    print(f"{'case':<22}{'what':<34}{'p50 us':>10}{'p90 us':>10}{'p99 us':>10}{'p99.9 us':>10}{'max us':>10}")
    for r in results:
        case = f"{r['trigger']}" + (f" {r['tick_ms']} ms" if r["trigger"] == "tick" else "")
        for what, s in [("write OP -> command readable", r["write_to_command"]),
                        ("reference: one Modbus read", r["modbus_read_round_trip"])]:
            print(f"{case:<22}{what:<34}{s['p50_us']:>10.0f}{s['p90_us']:>10.0f}{s['p99_us']:>10.0f}"
                  f"{s['p999_us']:>10.0f}{s['max_us']:>10.0f}")
        d = r["daemon_op_to_cmd_us"]
        print(f"{case:<22}{'daemon op_to_cmd (status)':<34}{d['p50_us']:>10.0f}{'':>10}{d['p99_us']:>10.0f}"
              f"{d['p999_us']:>10.0f}{d['max_us']:>10.0f}")
        print(f"{case:<22}reads per sample {r['reads_per_sample']:.2f}, answers not good: {r['not_good_answers']}")


if __name__ == "__main__":
    main()
