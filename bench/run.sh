#!/bin/sh
# Runs every benchmark and rewrites the generated section of bench/RESULTS.md (issue 5).
#
#   bench/run.sh            # everything, about 8 minutes on 2 CPUs
#   bench/run.sh --quick    # a smoke run with 1/10 of the samples, written to target/ instead
#
# 1. cargo bench --bench core                  per-sample compute (divan), output kept for the report
# 2. cargo test --release --test no_alloc      allocation counts, output kept for the report
# 3. cargo bench --bench latency -- ...        wake-up latency vs cyclictest, round trip vs raw
#                                              iceoryx2, scaling, of the target/production binaries;
#                                              writes the report
#
# Only the part of bench/RESULTS.md between the "BEGIN generated" and "END generated" markers is
# rewritten; the hand-written sections (per-sample compute, discussion) are left as they are.
# Needs: 2 CPUs, cyclictest (rt-tests; installed with apt-get when run as root), and root (or
# CAP_SYS_NICE + CAP_IPC_LOCK) for SCHED_FIFO and mlockall. Not run in CI.
set -eu
cd "$(dirname "$0")/.."

if ! command -v cyclictest >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        apt-get install -y rt-tests >/dev/null
    else
        echo "bench/run.sh: cyclictest not found (apt-get install rt-tests)" >&2
        exit 1
    fi
fi

out=bench/RESULTS.md
for a in "$@"; do
    [ "$a" = --quick ] && out=target/bench-latency-quick.md
done

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

cargo build --release --bins
# The daemon and plant as `make install` ships them (profile production: LTO); the latency bench
# starts these (STICTIOND_BENCH_BINDIR), the per-sample and allocation parts run their own builds.
cargo build --profile production --bins
export STICTIOND_BENCH_BINDIR="$PWD/target/production"
cargo bench --bench latency --no-run
cargo bench --bench core --no-run
cargo test --release --test no_alloc --no-run

echo "== per-sample compute (cargo bench --bench core)" >&2
cargo bench --bench core 2>&1 | tee "$tmp/core.txt" >&2
echo "== allocation (cargo test --release --test no_alloc)" >&2
cargo test --release --test no_alloc 2>&1 | tee "$tmp/no_alloc.txt" >&2
echo "== latency, round trip, scaling (cargo bench --bench latency)" >&2
cargo bench --bench latency -- --out "$out" \
    --core-output "$tmp/core.txt" --no-alloc-output "$tmp/no_alloc.txt" "$@" >/dev/null
echo "bench/run.sh: wrote $out" >&2
