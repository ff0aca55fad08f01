#!/usr/bin/env bash
# Resident memory of a one-loop daemon without a plant (issue 5): 10 ms tick, knocker, SCHED_OTHER,
# no mlock; one `stictiond status`, then /proc/PID/status 5 s after start. Prints one line per run.
#
#   bench/rss_one_loop.sh [BINARY] [RUNS]    (default target/production/stictiond, 3 runs)
set -euo pipefail
bin=${1:-target/production/stictiond}
runs=${2:-3}
[[ -x $bin ]] || { echo "rss_one_loop: $bin missing (cargo build --profile production)" >&2; exit 1; }
for ((i = 1; i <= runs; i++)); do
    d=$(mktemp -d) p="rss$$_${i}_"
    cat > "$d/d.toml" <<EOT
[daemon]
tick_period_ms = 10
summary_interval_s = 0
[ipc]
namespace = "rss$$_$i"
prefix = "$p"
[[loop]]
id = 1
compensator = { method = "knocker", amplitude = 2.5, pulse_width = 2, pulse_interval = 5 }
EOT
    "$bin" run --config "$d/d.toml" 2> /dev/null &
    pid=$!
    sleep 3
    "$bin" status --config "$d/d.toml" > /dev/null
    sleep 2
    echo "$(basename "$bin") run $i: $(grep -E '^(VmRSS|RssAnon|RssFile|RssShmem):' /proc/$pid/status | tr -s ' \t' ' ' | tr '\n' ' ')"
    kill -TERM "$pid"; wait "$pid" || true
    rm -rf "$d"; rm -f /dev/shm/"$p"*; find /tmp/iceoryx2 -name "$p*" -delete 2> /dev/null || true
    find /tmp/iceoryx2/nodes -mindepth 1 -maxdepth 1 -type d -empty -delete 2> /dev/null || true
done
