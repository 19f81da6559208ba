#!/usr/bin/env bash
# More workers for the studies in a shared database, as a job array: each array task is one
# `demcal worker`. Use it to add capacity to a running study (from `study.sbatch`, or a
# `calibrate --workers 0` on a login node), or in a preemptible partition: a preempted or
# killed worker loses only the trial it ran, which another worker takes once its lease runs
# out.
#
#   sbatch --array=1-16 --cpus-per-task=4 deploy/slurm/workers.sbatch
#
# Environment: DEMCAL_DATABASE_URL (required), DEMCAL (binary), DEMCAL_LEASE (s, default 120).
#SBATCH --job-name=demcal-workers
#SBATCH --array=1-4
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --output=demcal-worker-%A_%a.out
set -euo pipefail
: "${DEMCAL_DATABASE_URL:?set DEMCAL_DATABASE_URL to the shared database}"
exec "${DEMCAL:-demcal}" worker --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --lease "${DEMCAL_LEASE:-120}" --idle-exit 600
