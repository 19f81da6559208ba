#!/usr/bin/env bash
# The bond pass of demcal against LAMMPS's BPM package on the same bar, one core each,
# interleaved round by round (docs/performance.md, "Against LAMMPS").
#
#   benches/lammps-bond-pass.sh [PARTICLES] [STEPS] [ROUNDS]     (default 100000 100 5)
#
# LAW=central (default) times demcal's central bonds (κ = 0) against bpm/spring; LAW=elastic
# its bonds with shear springs against bpm/rotational. A round runs `demcal bench` (five
# timed runs of STEPS steps on one thread) and then LAMMPS twice on the same bar and load
# (five runs of STEPS steps each, one process, one thread): once with one bond type a bond
# (demcal's per-bond stiffness and dashpot) and once with one bond type for all (LAMMPS's
# fastest setting). Each side's figure is the median of its five runs; the table gives the
# ratios per round and their median.
#
# Needs a release build (cargo build --release) and a LAMMPS binary with the BPM package:
# LMP=/path/to/lmp, else the one `.ci/lammps` installs. Writes under OUT (target/lammps-bench).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-100000}
STEPS=${2:-100}
ROUNDS=${3:-5}
LAW=${LAW:-central}
OUT=${OUT:-target/lammps-bench}
DEMCAL=${DEMCAL:-target/release/demcal}
LMP=${LMP:-$(.ci/lammps)}
mkdir -p "$OUT"
module="$OUT/bar-$N.module"
if [ ! -f "$module" ]; then
  "$DEMCAL" pack --particles "$N" --mean-radius 5e-4 --aspect 1,1,3 --out "$module"
fi
inputs="$OUT/lammps-$LAW-$N"
bench() {
  "$DEMCAL" bench --particles "$N" --module "$module" --steps "$STEPS" --repeat 5 \
    --threads 1 --law "$LAW" --json "$@"
}
bench --lammps "$inputs" > /dev/null
for r in $(seq "$ROUNDS"); do
  bench > "$OUT/demcal-$LAW-$N-$r.json"
  for v in per-bond-types one-bond-type; do
    (cd "$inputs/$v" && OMP_NUM_THREADS=1 "$LMP" -in in.lammps -log "run-$r.log" \
      -screen none -echo none)
  done
  echo "round $r of $ROUNDS done" >&2
done
python3 - "$OUT" "$LAW" "$N" "$ROUNDS" "$inputs" <<'PY'
import json, statistics, sys
out, law, n, rounds, inputs = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]

def lammps(path):
    """Bond seconds and loop seconds of each timed run (the setup run of 0 steps left out)."""
    bond, loop, steps = [], [], []
    for line in open(path):
        if line.startswith("Loop time of"):
            w = line.split()
            loop.append(float(w[3])); steps.append(int(w[8]))
        elif line.startswith("Bond "):
            bond.append(float(line.split("|")[2]))
    keep = [k for k, s in enumerate(steps) if s > 0]
    return [bond[k] for k in keep], [loop[k] for k in keep]

med = statistics.median
style = "bpm/spring" if law == "central" else "bpm/rotational"
print(f"| round | demcal bond pass (s) | {style}, per-bond types (s) | {style}, one type (s) "
      "| ratio, per-bond types | ratio, one type | demcal step (s) | LAMMPS loop, one type (s) "
      "| step ratio, one type |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
ratios_per, ratios_one, step_ratios = [], [], []
for r in range(1, rounds + 1):
    d = json.load(open(f"{out}/demcal-{law}-{n}-{r}.json"))
    bonds, steps = d["bonds"], d["steps"]
    dem_bond = med(d["bond_pass_seconds_runs"])
    dem_step = med([bonds * steps / x for x in d["bond_updates_per_s_runs"]])
    per_bond, _ = lammps(f"{inputs}/per-bond-types/run-{r}.log")
    one_bond, one_loop = lammps(f"{inputs}/one-bond-type/run-{r}.log")
    rp, ro = med(per_bond) / dem_bond, med(one_bond) / dem_bond
    rs = med(one_loop) / dem_step
    ratios_per.append(rp); ratios_one.append(ro); step_ratios.append(rs)
    print(f"| {r} | {dem_bond:.3f} | {med(per_bond):.3f} | {med(one_bond):.3f} | {rp:.2f} | "
          f"{ro:.2f} | {dem_step:.3f} | {med(one_loop):.3f} | {rs:.2f} |")
print(f"\n{d['particles']} spheres, {bonds} bonds, {steps} steps a run, one thread. Median "
      f"ratio (LAMMPS time / demcal time): bond pass {med(ratios_per):.2f} against per-bond "
      f"types, {med(ratios_one):.2f} against one type; whole step {med(step_ratios):.2f} "
      "against one type.")
PY
