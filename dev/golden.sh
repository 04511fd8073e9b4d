#!/usr/bin/env bash
# The outputs a refactoring must leave byte for byte as they were: `dev/golden.sh BIN OUT` runs
# a fixed set of commands with the program BIN (through a link ./chargran, so that
# the command lines run.toml and events.json record are the same for any BIN), and
# `dev/golden-compare.py OUT_BEFORE OUT_AFTER` compares two such trees. The set: prepare at
# N = 200, a 40-step shear and a 27-step field ramp of the example packing (with events), a
# four-unit study, and `reproduce --quick`. About 5 min on 2 cores.
#
# run.toml records the input by its absolute path (and the checkpoint a hash of run.toml), so
# the commands run in one fixed directory, one invocation at a time (flock), and the tree is
# then moved to OUT.
set -euo pipefail
bin="$(realpath "$1")"
out="$(realpath -m "$2")"
root="$(cd "$(dirname "$0")/.." && pwd)"
work="${TMPDIR:-/tmp}/chargran-golden"
exec 9>"$work.lock"
flock 9
rm -rf "$work" "$out"
mkdir -p "$work"
cd "$work"
ln -s "$bin" chargran
cp "$root/examples/packing_seed21.xyz" p1000.xyz
./chargran prepare --n 200 --rc 6 --seed 5 -o p200.xyz --no-picture --json > prepare.json
./chargran shear p1000.xyz --out shear --steps 40 --save-every 10 --quiet
./chargran field p1000.xyz --out field --de 0.02 --steps 27 --quiet
cat > study.toml <<'TOML'
version = 1
name = "golden"

[packing]
n = 200
rc = 6
seeds = [1, 2]
kn = [2e4, 1e4]

[[protocol]]
kind = "field"
to = 0.2
step = 0.1

[[protocol]]
kind = "shear"
to = 0.002
step = 1e-3
TOML
./chargran study run study.toml --out study --quiet
./chargran study collect study > /dev/null
./chargran reproduce --quick --out report > reproduce.log 2>&1
rm -f chargran
cd /
mkdir -p "$(dirname "$out")"
mv "$work" "$out"
