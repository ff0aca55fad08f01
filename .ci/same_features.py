#!/usr/bin/env python3
"""Fails when a dependency of the README's demo build is built with other features by the test build.

Reads two `cargo tree -f '{p} [{f}]' --prefix none` listings: the demo build's and the test build's.
A crate of the first that the second builds with more features is compiled twice on a fresh
machine (once per build); Cargo.toml's feature-unification dependencies prevent that.
"""
import sys


def features(path):
    crates = {}
    with open(path) as f:
        for line in f:
            line = line.strip().replace(" (*)", "").replace(" (proc-macro)", "")
            if "[" not in line:
                continue
            name = line.split(" [")[0]
            feats = line[line.index("[") + 1 : line.rindex("]")]
            crates.setdefault(name, set()).update(x for x in feats.split(",") if x)
    return crates


demo, test = features(sys.argv[1]), features(sys.argv[2])
bad = 0
for crate in sorted(demo):
    if crate.startswith("stictiond") or crate not in test or demo[crate] == test[crate]:
        continue
    extra = ",".join(sorted(test[crate] - demo[crate]))
    print(f"{crate}: the test build adds features {extra}; add them in Cargo.toml's feature unification")
    bad += 1
sys.exit(1 if bad else 0)
