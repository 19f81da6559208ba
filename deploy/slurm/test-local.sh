#!/usr/bin/env bash
# A real SLURM on this one machine, end to end: install Debian's slurm-wlm and munge, start
# munged, slurmctld and slurmd for localhost, start a PostgreSQL server (.ci/postgres), submit
# study.sbatch with two worker tasks on a small synthetic study, and check that the study
# completes with its trials run by the workers SLURM placed. Run as root from the repository
# root: `deploy/slurm/test-local.sh` (`DEMCAL=path/to/demcal` uses that binary instead of
# building one). Everything it starts is stopped at the end.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$(pwd)
WORK=$(mktemp -d /tmp/demcal-slurm.XXXXXX)
chmod 755 "$WORK"
# A server of its own, beside any other test server.
export PGROOT="$WORK/pg" PGPORT=54331

say() { printf '== %s\n' "$*"; }

cleanup() {
    set +e
    scancel --user=root >/dev/null 2>&1
    [ -f "$WORK/slurmd.pid" ] && kill "$(cat "$WORK/slurmd.pid")" 2>/dev/null
    [ -f "$WORK/slurmctld.pid" ] && kill "$(cat "$WORK/slurmctld.pid")" 2>/dev/null
    [ -f "$WORK/munged.pid" ] && kill "$(cat "$WORK/munged.pid")" 2>/dev/null
    "$ROOT/.ci/postgres" stop
    sleep 1
}
trap cleanup EXIT

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge"
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi
say "$(slurmctld -V)"

if [ -n "${DEMCAL:-}" ]; then
    DEMCAL=$(realpath "$DEMCAL")
else
    say "building demcal"
    cargo build --release --quiet
    DEMCAL="$ROOT/target/release/demcal"
fi

say "starting munged"
mkdir -p "$WORK/munge" /run/munge
chown munge:munge "$WORK/munge" /run/munge 2>/dev/null || true
dd if=/dev/urandom bs=1 count=1024 of="$WORK/munge/munge.key" status=none
chown munge:munge "$WORK/munge/munge.key" 2>/dev/null || true
chmod 400 "$WORK/munge/munge.key"
runuser -u munge -- munged --key-file="$WORK/munge/munge.key" \
    --socket=/run/munge/munge.socket.2 --pid-file="$WORK/munge/munged.pid" \
    --log-file="$WORK/munge/munged.log" --seed-file="$WORK/munge/seed" --force
cp "$WORK/munge/munged.pid" "$WORK/munged.pid"

say "starting slurmctld and slurmd for $(hostname)"
HOST=$(hostname -s)
CPUS=$(nproc)
MEM=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
mkdir -p "$WORK/spool/ctld" "$WORK/spool/d" /etc/slurm
cat > "$WORK/slurm.conf" <<CONF
ClusterName=demcal-test
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$WORK/spool/ctld
SlurmdSpoolDir=$WORK/spool/d
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/slurmctld.log
SlurmdLogFile=$WORK/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=main Nodes=$HOST Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
export SLURM_CONF="$WORK/slurm.conf"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
    sinfo -h -o '%T' 2>/dev/null | grep -qE '^(idle|mixed|allocated)' && break
    sleep 1
done
sinfo

say "starting PostgreSQL"
export DEMCAL_DATABASE_URL
DEMCAL_DATABASE_URL=$("$ROOT/.ci/postgres" start)
echo "$DEMCAL_DATABASE_URL"

say "the study: a 1 800-sphere bar, two parameters, 12 trials"
STUDYDIR="$WORK/study"
mkdir -p "$STUDYDIR"
cat > "$STUDYDIR/study.toml" <<'TOML'
name = "slurm-local"
[optimiser]
method = "gauss-newton"
max_trials = 12
stop_at = 1e-4

[[parameter]]
name = "bond.micro_modulus_pa"
min = 1e10
max = 1e12
start = 1.0e11

[[parameter]]
name = "bond.max_strain"
min = 5e-4
max = 2e-2
start = 4e-3

[experiments.tensile]
experiment = "tensile"
[experiments.tensile.specimen]
particles = 1800
mean_radius_mm = 0.25
seed = 3
aspect = [1.0, 1.0, 6.5]
shape = "din50125-b"
dims = { d_mm = 2.0, h_mm = 2.0, r_mm = 1.5, b_mm = 3.0 }
[experiments.tensile.bond]
search_radius = 1.2
micro_modulus_pa = 1.5e11
max_strain = 0.003
[experiments.tensile.tensile]
velocity_m_per_s = [0.0, 0.0, 0.5]
ramp_s = 2e-5
clamp_length_mm = 1.5
max_strain = 0.03
TOML
cat > "$STUDYDIR/target.json" <<'JSON'
{"material": "scheduler test", "source": "round values, not a material: this run checks where the trials run, not the fit",
 "density_kg_per_m3": 7850,
 "tensile": {"youngs_modulus_pa": {"value": 1e11, "tolerance": 0.01},
             "tensile_strength_pa": {"value": 2e8, "tolerance": 0.01}}}
JSON

say "sbatch --ntasks=2 --cpus-per-task=1 deploy/slurm/study.sbatch"
cd "$STUDYDIR"
JOB=$(DEMCAL="$DEMCAL" DEMCAL_TARGET=target.json DEMCAL_STUDY_FILE=study.toml \
    sbatch --parsable --ntasks=2 --cpus-per-task=1 "$ROOT/deploy/slurm/study.sbatch")
echo "job $JOB"
for _ in $(seq 600); do
    state=$(scontrol show job "$JOB" 2>/dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p')
    case "$state" in
        COMPLETED|FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY) break ;;
    esac
    sleep 1
done
scontrol show job "$JOB" | grep -E 'JobState|NumNodes|NumCPUs|NumTasks'
say "job output"
cat "demcal-study-$JOB.out"

say "the study in the database"
"$DEMCAL" history
"$DEMCAL" history slurm-local --format csv | cut -d, -f1-6
ran_by=$("$DEMCAL" history slurm-local --format json |
    python3 -c 'import json,sys; rows=json.load(sys.stdin); print(" ".join(sorted({r["claimed_by"] or "-" for r in rows})))')
echo "trials run by: $ran_by"
status=$("$DEMCAL" history --format json |
    python3 -c 'import json,sys; print([s["status"] for s in json.load(sys.stdin) if s["name"]=="slurm-local"][0])')
[ "$state" = COMPLETED ] || { echo "FAIL: the job ended $state"; exit 1; }
[ "$status" = done ] || { echo "FAIL: the study is $status"; exit 1; }
case "$ran_by" in
    *-*) echo "FAIL: a trial was not run by a worker"; exit 1 ;;
esac
[ "$(echo "$ran_by" | wc -w)" -ge 1 ] || { echo "FAIL: no workers"; exit 1; }
say "PASS: the study completed, its trials run by the workers SLURM placed"
