#!/usr/bin/env bash
# One AQS shear step in LAMMPS and in chargran, on the same packing, one after the other on
# the same machine: `dev/lammps-side-by-side.sh [BIN] [PACKING] [OUT] [RANKS] [LAMMPS_TOL]`
# (defaults: target/release/chargran, examples/packing_n10000_seed1.xyz, a temporary
# directory, 2 ranks, 1e-7).
#
# LAMMPS runs the loop `chargran export --protocol shear --steps 1` writes, as its users write
# it (docs/lammps.md): step 0 minimizes the input, step 1 is `change_box … xy final … remap`
# with Δγ = 1e-4 and `minimize 0.0 TOL` by conjugate gradients. TOL is 1e-7 by default, not
# chargran's 1e-10: the forces of LAMMPS's tables are off by up to ~3e-10 (docs/lammps.md), so
# 1e-10 asks for more than they resolve. chargran runs `shear --steps 1 --no-event-analysis`
# to its own tolerance (1e-10 or the force floor) on the default route.
#
# Printed: each side's wall time for step 1 (LAMMPS: the `Loop time` of its second minimize;
# chargran: the median step of its summary, which with one step is step 1's), LAMMPS's
# iterations and final max|F|, the two energies after the step, and the ratio of the step
# times. Everything is kept in OUT.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="$(realpath "${1:-$root/target/release/chargran}")"
packing="$(realpath "${2:-$root/examples/packing_n10000_seed1.xyz}")"
out="$(realpath -m "${3:-$(mktemp -d)}")"
ranks="${4:-2}"
ltol="${5:-1e-7}"
mkdir -p "$out"
cd "$out"
rm -rf lammps chargran
"$bin" export "$packing" --lammps lammps --protocol shear --steps 1 --tol "$ltol" > /dev/null
(
    cd lammps
    mpirun --oversubscribe --allow-run-as-root -np "$ranks" lmp -in in.lammps -log log.lammps > stdout.txt 2>&1
)
"$bin" shear "$packing" --out chargran --steps 1 --no-event-analysis --quiet > chargran.txt
python3 - "$out" "$ranks" "$ltol" <<'PY'
import csv, re, sys
out, ranks, ltol = sys.argv[1], sys.argv[2], sys.argv[3]
log = open(f"{out}/lammps/log.lammps").read()
loops = [float(m) for m in re.findall(r"Loop time of ([0-9.eE+-]+) on", log)]
rows = [l.split() for l in open(f"{out}/lammps/steps.lammps") if l.strip() and not l.startswith("#")]
lammps_s = loops[1]
iters = int(float(rows[1][2])) - int(float(rows[0][2]))
with open(f"{out}/chargran/steps.csv") as f:
    step1 = [r for r in csv.DictReader(f) if r["step"] == "1"][0]
# The run's summary line: with one step, its median step is step 1's time.
chargran_s = float(re.search(r"median step ([0-9.]+) s", open(f"{out}/chargran.txt").read()).group(1))
print(f"N = {sum(1 for _ in open(f'{out}/chargran/input.xyz')) - 2}")
print(f"LAMMPS ({ranks} MPI ranks, minimize cg to max|F| <= {ltol}): step 1 {lammps_s:.1f} s, "
      f"{iters} iterations, max|F| = {float(rows[1][11]):.2e}, U = {float(rows[1][3]):.10f}")
print(f"chargran (shear --steps 1, default route): step 1 {chargran_s:.2f} s, "
      f"max|F| = {float(step1['max_force']):.2e}, U = {float(step1['energy_total']):.10f}")
print(f"ratio LAMMPS / chargran: {lammps_s / chargran_s:.0f}")
PY
