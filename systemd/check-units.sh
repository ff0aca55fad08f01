#!/usr/bin/env bash
# Offline checks of systemd/stictiond.service, plantsim.service and stictiond-gateway.service, no
# running systemd needed:
#
#  1. `systemd-analyze verify` of both units, with ExecStart pointing at the built binaries and the
#     generated man pages on MANPATH (Documentation=man:... is checked too). ANY output fails.
#  2. `systemd-analyze security --offline=true`: the overall exposure of each unit, which must be at
#     most MAX_EXPOSURE (default 3.0).
#  3. The units' SystemCallFilter= against the system calls the binaries really make: a short
#     hardware-in-the-loop run (daemon with SCHED_FIFO, affinity and mlockall requested, plant,
#     status, SIGHUP reload, SIGTERM) under strace, and the gateway answering a Modbus write and
#     read (raw frames through bash's /dev/tcp); every call must be in the unit's allow list
#     (skipped with a message if strace is missing).
#
# Usage: systemd/check-units.sh [BINDIR]   (BINDIR: where the three binaries are; default
# target/release, built with `cargo build --release`)
set -euo pipefail
cd "$(dirname "$0")/.."
BINDIR=$(realpath "${1:-target/release}")
MAX_EXPOSURE=${MAX_EXPOSURE:-3.0}
UNITS=(stictiond plantsim stictiond-gateway)
BINARIES=(stictiond stictiond-gateway plantsim)

for b in "${BINARIES[@]}"; do
    [[ -x $BINDIR/$b ]] || { echo "check-units: $BINDIR/$b missing (cargo build --release)" >&2; exit 1; }
done
command -v systemd-analyze >/dev/null || { echo "check-units: systemd-analyze missing (apt-get install systemd)" >&2; exit 1; }

work=$(mktemp -d)
cleanup() {
    [[ -n ${gateway_pid:-} ]] && pkill -KILL -P "$gateway_pid" 2>/dev/null
    [[ -n ${daemon_pid:-} ]] && pkill -KILL -P "$daemon_pid" 2>/dev/null
    rm -rf "$work"
    rm -f /dev/shm/chk$$_* 2>/dev/null || true
}
trap cleanup EXIT

# The units as installed with BINDIR, and their man pages.
mkdir -p "$work/units" "$work/man/man1"
for u in "${UNITS[@]}"; do
    sed "s#/usr/local/bin/#$BINDIR/#g" "systemd/$u.service" > "$work/units/$u.service"
done
for b in "${BINARIES[@]}"; do
    "$BINDIR/$b" man --out "$work/man/man1" > /dev/null
done

echo "-- systemd-analyze verify"
man_opt=()
if ! command -v man >/dev/null; then
    echo "   (man is not installed: Documentation=man:... not checked; apt-get install man-db)"
    man_opt=(--man=no)
fi
unit_files=()
for u in "${UNITS[@]}"; do unit_files+=("$work/units/$u.service"); done
out=$(MANPATH="$work/man" systemd-analyze verify "${man_opt[@]}" "${unit_files[@]}" 2>&1) || {
    echo "$out"; echo "check-units: systemd-analyze verify failed" >&2; exit 1; }
if [[ -n $out ]]; then
    echo "$out"; echo "check-units: systemd-analyze verify printed warnings" >&2; exit 1
fi
echo "   ${UNITS[*]}: no warnings"

echo "-- systemd-analyze security --offline=true (target <= $MAX_EXPOSURE)"
for u in "${UNITS[@]}"; do
    level=$(systemd-analyze security --offline=true "$work/units/$u.service" 2>&1 \
        | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
    [[ -n $level ]] || { echo "check-units: no exposure level for $u.service" >&2; exit 1; }
    echo "   $u.service: $level"
    awk -v l="$level" -v m="$MAX_EXPOSURE" 'BEGIN { exit !(l <= m) }' || {
        echo "check-units: $u.service exposure $level > $MAX_EXPOSURE" >&2; exit 1; }
done

echo "-- SystemCallFilter= against the calls the binaries make"
if ! command -v strace >/dev/null; then
    echo "   SKIPPED: strace is not installed (apt-get install strace)"
    exit 0
fi
# All system calls of a filter expression like "@system-service" or "~@privileged @resources".
expand() {
    local g
    for g in "$@"; do
        if [[ $g == @* ]]; then
            systemd-analyze syscall-filter "$g" | tail -n +2 | sed 's/#.*//' | awk 'NF { print $1 }' \
                | while read -r e; do expand "$e"; done
        else
            echo "$g"
        fi
    done
}
allowed_of() {  # unit file -> allowed system calls, one a line
    local allow=() deny=() line
    while read -r line; do
        line=${line#SystemCallFilter=}
        if [[ $line == ~* ]]; then
            read -ra parts <<< "${line#\~}"; deny+=("${parts[@]}")
        else
            read -ra parts <<< "$line"; allow+=("${parts[@]}")
        fi
    done < <(grep '^SystemCallFilter=' "$1")
    comm -23 <(expand "${allow[@]}" | sort -u) <(expand "${deny[@]}" | sort -u)
}
calls_of() {  # strace output -> system call names, one a line
    sed -E 's/^[0-9]+ +//; s/^([a-z0-9_]+)\(.*/\1/' "$1" | grep -E '^[a-z0-9_]+$' | sort -u
}

prefix="chk$$_"
root="$work/iox"
cat > "$work/d.toml" <<EOF
[daemon]
tick_period_ms = 10
summary_interval_s = 0.5
[realtime]
priority = 10
cpu = 0
mlock = true
[ipc]
namespace = "check_units"
prefix = "$prefix"
root_path = "$root"
[[loop]]
id = 1
compensator = { method = "knocker", amplitude = 2.5, pulse_width = 2, pulse_interval = 5 }
EOF
sed -e 's/^namespace = "stictiond"/namespace = "check_units"/' -e 's/^tick_ms = 1000 /tick_ms = 10 /' \
    -e "s|^# root_path = .*|root_path = \"$root\"\nprefix = \"$prefix\"|" config/plantsim.toml > "$work/p.toml"

strace -f -qq -o "$work/stictiond.trace" "$BINDIR/stictiond" run --config "$work/d.toml" 2> "$work/d.log" &
daemon_pid=$!
for _ in $(seq 100); do
    "$BINDIR/stictiond" status --config "$work/d.toml" --timeout 0.2 > /dev/null 2>&1 && break
    sleep 0.1
done
strace -f -qq -o "$work/plantsim.trace" "$BINDIR/plantsim" run --config "$work/p.toml" --samples 100 > /dev/null 2> "$work/p.log" \
    || { cat "$work/p.log"; echo "check-units: plantsim run failed" >&2; exit 1; }
"$BINDIR/stictiond" status --config "$work/d.toml" > /dev/null \
    || { cat "$work/d.log"; echo "check-units: stictiond status failed" >&2; exit 1; }
daemon=$(pgrep -P "$daemon_pid" -x stictiond || true)

# The gateway as the plant side: one Modbus write of OP (function 16) and one read of the loop's
# block (function 03), raw frames, then SIGTERM.
port=$(( 20000 + $$ % 20000 ))
sed -e 's/^namespace = "stictiond"/namespace = "check_units"/' -e "s/^listen = \"127.0.0.1:5020\"/listen = \"127.0.0.1:$port\"/" \
    -e "s|^# root_path = .*|root_path = \"$root\"\nprefix = \"$prefix\"|" config/gateway.toml > "$work/g.toml"
strace -f -qq -o "$work/gateway.trace" "$BINDIR/stictiond-gateway" run --config "$work/g.toml" 2> "$work/g.log" &
gateway_pid=$!
reply=
for _ in $(seq 50); do
    if exec 3<> "/dev/tcp/127.0.0.1/$port"; then
        printf '\x00\x01\x00\x00\x00\x0b\x01\x10\x00\x00\x00\x02\x04\x42\x48\x00\x00' >&3
        w=$(timeout 2 head -c 12 <&3 | od -An -tx1 | tr -d ' \n')
        printf '\x00\x02\x00\x00\x00\x06\x01\x03\x00\x00\x00\x13' >&3
        reply=$(timeout 2 head -c 47 <&3 | od -An -tx1 | tr -d ' \n')
        exec 3>&-
        break
    fi 2> /dev/null
    sleep 0.1
done
gateway=$(pgrep -P "$gateway_pid" -f "^$BINDIR/stictiond-gateway run" || true)
kill -TERM "${gateway:-$gateway_pid}"; wait "$gateway_pid" || true
gateway_pid=
# Write echoed (fc 16, address 0, 2 registers); the read returns 38 bytes starting with OP = 50.0.
[[ ${w:-} == 000100000006011000000002 && $reply == 0002000000290103264248* ]] || {
    cat "$work/g.log"; echo "check-units: the gateway did not answer the Modbus write/read (write: ${w:-none}, read: ${reply:-none})" >&2; exit 1; }
echo "   gateway: Modbus write and read answered"

kill -HUP "${daemon:-$daemon_pid}"; sleep 0.5
kill -TERM "${daemon:-$daemon_pid}"; wait "$daemon_pid" || true
daemon_pid=
grep -q "configuration reloaded" "$work/d.log" || { cat "$work/d.log"; echo "check-units: no reload seen" >&2; exit 1; }

fail=0
for pair in stictiond:stictiond plantsim:plantsim gateway:stictiond-gateway; do
    trace=${pair%%:*} unit=${pair#*:}
    bad=$(comm -23 <(calls_of "$work/$trace.trace") <(allowed_of "systemd/$unit.service"))
    n=$(calls_of "$work/$trace.trace" | wc -l)
    if [[ -n $bad ]]; then
        echo "   $trace: calls outside $unit.service's SystemCallFilter=: $(echo $bad)"; fail=1
    else
        echo "   $trace: all $n distinct system calls allowed by $unit.service"
    fi
done
exit $fail
