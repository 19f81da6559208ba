#!/usr/bin/env bash
# One demcal study on a SLURM allocation: the orchestrator (`calibrate --workers 0`) runs in
# this batch step and queues the trials in the shared database; one `demcal worker` per task
# (srun) runs them. The database is the meeting point; SLURM only places the processes.
#
#   sbatch --ntasks=8 --cpus-per-task=4 deploy/slurm/study.sbatch
#
# Environment (export before sbatch, or edit the defaults):
#   DEMCAL_DATABASE_URL  postgres://user@dbhost/dbname (a server every node reaches; a
#                        password belongs in ~/.pgpass, not here)
#   DEMCAL_TARGET        target file (default targets/steel.json)
#   DEMCAL_STUDY_FILE    study file (default: the target's own, else the built-in default)
#   DEMCAL_STUDY         study name (default: the target's file stem)
#   DEMCAL               the demcal binary (default: demcal on PATH)
#   DEMCAL_LEASE         lease of a running trial, s (default 120): how long a trial whose
#                        worker died waits before another worker takes it
#SBATCH --job-name=demcal-study
#SBATCH --ntasks=2
#SBATCH --cpus-per-task=1
#SBATCH --output=demcal-study-%j.out
#SBATCH --requeue
set -euo pipefail

: "${DEMCAL_DATABASE_URL:?set DEMCAL_DATABASE_URL to the shared database}"
DEMCAL=${DEMCAL:-demcal}
TARGET=${DEMCAL_TARGET:-targets/steel.json}
LEASE=${DEMCAL_LEASE:-120}
THREADS=${SLURM_CPUS_PER_TASK:-1}

study_args=(--target "$TARGET" --workers 0 --out "runs-$SLURM_JOB_ID")
[ -n "${DEMCAL_STUDY_FILE:-}" ] && study_args+=(--config "$DEMCAL_STUDY_FILE")
[ -n "${DEMCAL_STUDY:-}" ] && study_args+=(--study "$DEMCAL_STUDY")

# The orchestrator: light (it waits on the database), so it shares the first task's node.
# A requeued job (preemption, node failure) runs this script again: `calibrate` on the same
# study and configuration continues it by replay, and trials already stored are not rerun.
"$DEMCAL" calibrate "${study_args[@]}" &
orchestrator=$!

# The workers: one per task, each with the task's CPUs as threads. They serve every running
# study in the database and leave after 10 minutes without work.
srun --kill-on-bad-exit=0 --cpus-per-task="$THREADS" \
    "$DEMCAL" worker --threads "$THREADS" --lease "$LEASE" --idle-exit 600 &
workers=$!

status=0
wait "$orchestrator" || status=$?
# The study is over: its workers need not wait for the idle timeout.
kill "$workers" 2>/dev/null || true
wait "$workers" 2>/dev/null || true
exit "$status"
