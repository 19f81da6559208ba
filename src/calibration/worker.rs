//! Workers of the trial queue (`demcal worker`, and a queueing study's own): take a pending
//! trial from the store, hold a lease on it that is renewed while it runs, run it, store
//! the result. A worker killed mid-trial loses only that trial: its lease runs out and
//! another worker takes the trial again. Results are the same bits whichever worker runs a
//! trial (the engine is deterministic for any thread count), so the study does not depend
//! on where its trials ran.
//!
//! A worker knows a study only from the store: its stored configuration and target, packed
//! once per study and configuration hash, as `demcal resume` does.

use super::objective::Objective;
use super::orchestrator::stored_parts;
use super::space::Space;
use super::study::Study;
use super::target::Target;
use crate::store::{Finished, QueuedTrial, Store, StoreError, TRIAL_FORMAT};
use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The shortest lease a worker takes, s: a renewal every third of it must get through a
/// busy database.
pub const MIN_LEASE_S: f64 = 1.0;
/// The longest lease, s (a day): a killed worker's trial waits this long at most.
pub const MAX_LEASE_S: f64 = 86_400.0;

/// How a worker runs.
#[derive(Clone)]
pub struct WorkerOptions {
    /// Its name in the store (`host:pid`, with a suffix for a process's several workers).
    pub name: String,
    /// Threads of its rayon pool.
    pub threads: usize,
    /// Stop after this many trials (None: no limit).
    pub max_trials: Option<u64>,
    /// Stop after this long without a trial to run, s (None: wait for ever).
    pub idle_exit_s: Option<f64>,
    /// Lease on a running trial, s; renewed every third of it.
    pub lease_s: f64,
    /// Serve only this study (None: every running study in the store).
    pub study: Option<i64>,
    /// Hears one line per trial.
    pub report: Option<Arc<dyn Fn(String) + Send + Sync>>,
}

/// What a worker did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Served {
    /// Trials run and stored.
    pub stored: u64,
    /// Trials run whose result was not stored: the lease had run out and another worker
    /// held the trial.
    pub discarded: u64,
}

/// A study whose process renewed its claim within this many seconds is being run: an idle
/// worker packs it ahead of its first trial (the claim is renewed every 10 s).
const LIVE_STUDY_S: f64 = 60.0;

/// How often an idle worker looks for live studies to pack.
const STUDY_LOOK: Duration = Duration::from_secs(2);

/// How long an idle worker waits before it looks at the queue again.
const IDLE_POLL: Duration = Duration::from_millis(200);

/// Serve the queue until `stop` turns true, `max_trials` are done or the worker has been
/// idle for `idle_exit_s`. `known` is an objective already packed for (study id, hash),
/// which a study's own workers share instead of packing it again.
pub async fn serve(
    store: Store,
    opts: WorkerOptions,
    known: Option<(i64, String, Arc<Objective>)>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> Result<Served, String> {
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(opts.threads)
            .thread_name(|i| format!("queue-worker-{i}"))
            .build()
            .map_err(|e| e.to_string())?,
    );
    let mut objectives: HashMap<(i64, String), Result<Arc<Objective>, String>> = HashMap::new();
    if let Some((id, hash, objective)) = known {
        objectives.insert((id, hash), Ok(objective));
    }
    let fault = |e: StoreError| e.to_string();
    let mut served = Served::default();
    let mut idle_since = Instant::now();
    let mut looked_for_studies: Option<Instant> = None;
    loop {
        if *stop.borrow() || opts.max_trials.is_some_and(|k| served.stored >= k) {
            return Ok(served);
        }
        let Some(trial) = store
            .take_queued(&opts.name, opts.lease_s, opts.study)
            .await
            .map_err(fault)?
        else {
            if opts
                .idle_exit_s
                .is_some_and(|s| idle_since.elapsed().as_secs_f64() >= s)
            {
                return Ok(served);
            }
            // Idle: pack the running studies now, so that a batch finds every worker ready
            // rather than waiting on the ones that pack at their first trial. Looked for
            // less often than the queue: studies start far more rarely than trials.
            let due = looked_for_studies.is_none_or(|t| t.elapsed() >= STUDY_LOOK);
            let running = if due {
                looked_for_studies = Some(Instant::now());
                store.live_studies(LIVE_STUDY_S).await.map_err(fault)?
            } else {
                Vec::new()
            };
            let mut packed = false;
            for (study_id, hash) in running {
                let wanted = opts.study.is_none_or(|only| only == study_id);
                if wanted && !objectives.contains_key(&(study_id, hash.clone())) {
                    let _ = objective_for(&store, study_id, &hash, &pool, &mut objectives).await;
                    packed = true;
                }
            }
            if packed {
                continue;
            }
            tokio::select! {
                _ = tokio::time::sleep(IDLE_POLL) => {}
                _ = stopped(&mut stop) => {}
            }
            continue;
        };
        let renewal = renew_while_running(&store, &trial, &opts);
        let objective = if trial.format > TRIAL_FORMAT {
            Err(format!(
                "trial format {} is newer than this demcal's ({TRIAL_FORMAT}); run a newer \
                 demcal worker",
                trial.format
            ))
        } else {
            objective_for(
                &store,
                trial.study_id,
                &trial.config_hash,
                &pool,
                &mut objectives,
            )
            .await
        };
        // The trial's time, as in-process: without packing the study's specimens.
        let start = Instant::now();
        let outcome = match objective {
            Ok(objective) => tokio::select! {
                r = run(&objective, &trial, &pool) => r,
                // Asked to stop mid-trial (SIGTERM: preemption, scancel): give the trial
                // back to the queue now rather than leave it to its lease.
                _ = stopped(&mut stop) => {
                    renewal.abort();
                    store
                        .release_queued(trial.id, &opts.name)
                        .await
                        .map_err(fault)?;
                    if let Some(report) = &opts.report {
                        report(format!("trial {} given back to the queue", trial.id));
                    }
                    return Ok(served);
                }
            },
            Err(why) => Err(why),
        };
        renewal.abort();
        let seconds = start.elapsed().as_secs_f64();
        let (kept, line) = keep_outcome(&store, &trial, &opts.name, &outcome, seconds).await?;
        if kept {
            served.stored += 1;
        } else {
            served.discarded += 1;
        }
        report_trial(&opts, &trial, kept, &line, seconds);
        idle_since = Instant::now();
    }
}

/// Store a trial's outcome as `worker`: finished with its results, or failed with its
/// error. Returns whether the store kept it (the lease may have gone to another worker) and
/// the line that says how it ended.
async fn keep_outcome(
    store: &Store,
    trial: &QueuedTrial,
    worker: &str,
    outcome: &Result<super::objective::TrialResult, String>,
    seconds: f64,
) -> Result<(bool, String), String> {
    let fault = |e: StoreError| e.to_string();
    Ok(match outcome {
        Ok(t) => {
            let (metrics, residuals, curves) = stored_parts(t);
            let kept = store
                .finish_queued(
                    trial.id,
                    worker,
                    &Finished {
                        metrics_json: &metrics,
                        residuals_json: &residuals,
                        cost: t.cost,
                        seconds,
                        curves,
                    },
                )
                .await
                .map_err(fault)?;
            (kept, format!("cost {:.4e}", t.cost))
        }
        Err(why) => {
            let kept = store
                .fail_queued(trial.id, worker, why, seconds)
                .await
                .map_err(fault)?;
            (kept, format!("failed ({why})"))
        }
    })
}

/// Say how a trial ended, when the worker reports.
fn report_trial(opts: &WorkerOptions, trial: &QueuedTrial, kept: bool, line: &str, seconds: f64) {
    if let Some(report) = &opts.report {
        let attempt = if trial.attempts > 1 {
            format!(", attempt {}", trial.attempts)
        } else {
            String::new()
        };
        let note = if kept {
            ""
        } else {
            " — not stored: the lease ran out and another worker holds the trial"
        };
        report(format!(
            "trial {} (study {}, #{}) → {line} ({seconds:.1} s{attempt}){note}",
            trial.id, trial.study_id, trial.sequence
        ));
    }
}

/// Returns once `stop` reads true; never, if its sender is gone without saying so.
async fn stopped(stop: &mut tokio::sync::watch::Receiver<bool>) {
    if stop.wait_for(|s| *s).await.is_err() {
        std::future::pending::<()>().await;
    }
}

/// Renew the lease every third of its length until aborted, or until a renewal finds the
/// trial held by another worker (then the result will not be stored).
fn renew_while_running(
    store: &Store,
    trial: &QueuedTrial,
    opts: &WorkerOptions,
) -> tokio::task::JoinHandle<()> {
    let (store, id, name, lease) = (store.clone(), trial.id, opts.name.clone(), opts.lease_s);
    tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_secs_f64(lease / 3.0));
        every.tick().await;
        loop {
            every.tick().await;
            match store.renew_lease(id, &name, lease).await {
                Ok(true) => {}
                Ok(false) => return,
                Err(e) => tracing::warn!("{e}"),
            }
        }
    })
}

/// The packed objective of study `study_id` under configuration `hash`, from the cache or
/// packed now; an error is kept too, so that a study this worker cannot read fails each of
/// its trials at once.
async fn objective_for(
    store: &Store,
    study_id: i64,
    hash: &str,
    pool: &Arc<rayon::ThreadPool>,
    cache: &mut HashMap<(i64, String), Result<Arc<Objective>, String>>,
) -> Result<Arc<Objective>, String> {
    let key = (study_id, hash.to_string());
    if let Some(known) = cache.get(&key) {
        return known.clone();
    }
    let prepared = prepare(store, study_id, hash, pool).await;
    cache.insert(key, prepared.clone());
    prepared
}

async fn prepare(
    store: &Store,
    study_id: i64,
    hash: &str,
    pool: &Arc<rayon::ThreadPool>,
) -> Result<Arc<Objective>, String> {
    let row = store
        .study_by_id(study_id)
        .await
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("study {study_id} is not in the store"))?;
    if row.config_hash != hash {
        return Err(format!(
            "queued under another configuration of study '{}' than it now has",
            row.name
        ));
    }
    let target: Target = serde_json::from_str(&row.target_json)
        .map_err(|e| format!("stored target of study '{}' unreadable: {e}", row.name))?;
    let study: Study = serde_json::from_str(&row.config_json)
        .map_err(|e| format!("stored study '{}' unreadable: {e}", row.name))?;
    let shown = PathBuf::from(format!("study '{}'", row.name));
    let pool = Arc::clone(pool);
    let (tx, rx) = tokio::sync::oneshot::channel();
    pool.clone().spawn(move || {
        let r = std::panic::catch_unwind(AssertUnwindSafe(|| {
            Objective::prepare(study, target, &shown, &pool).map_err(|e| e.to_string())
        }))
        .unwrap_or_else(|_| Err("packing the study's specimens panicked".into()));
        let _ = tx.send(r);
    });
    rx.await
        .map_err(|e| e.to_string())?
        .map(Arc::new)
        .map_err(|e| format!("cannot prepare study '{}': {e}", row.name))
}

/// Run the trial on the worker's pool; a panic is a failed trial.
async fn run(
    objective: &Arc<Objective>,
    trial: &QueuedTrial,
    pool: &Arc<rayon::ThreadPool>,
) -> Result<super::objective::TrialResult, String> {
    let x = parameters(objective, trial)?;
    objective.run_on(&x, pool).await
}

/// The trial's parameter vector in the study's order, checked against its key: the bits
/// the orchestrator asked for, or an error.
fn parameters(objective: &Objective, trial: &QueuedTrial) -> Result<Vec<f64>, String> {
    let map: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&trial.params_json)
        .map_err(|e| format!("unreadable parameters: {e}"))?;
    let x = objective
        .names()
        .iter()
        .map(|n| {
            map.get(n)
                .and_then(serde_json::Value::as_f64)
                .ok_or_else(|| format!("parameter {n} missing from the queued trial"))
        })
        .collect::<Result<Vec<f64>, String>>()?;
    if Space::key(&x) != trial.params_key {
        return Err("the queued parameters do not match their key".into());
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{NewStudy, TrialRole, TrialStatus};

    #[tokio::test]
    async fn a_trial_of_a_newer_format_or_of_an_unreadable_study_fails_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        for location in crate::store::tests::test_locations(dir.path()).await {
            let store = Store::open(&location).await.unwrap();
            // The example study's stored target `{}` is none this demcal reads.
            let study = store
                .create_study(&NewStudy::EXAMPLE, &crate::store::this_process())
                .await
                .unwrap();
            let (unreadable, ..) = store
                .enqueue_trial(study.id, "h", "ka", "{}", 0, TrialRole::Start)
                .await
                .unwrap();
            let (newer, ..) = store
                .enqueue_trial(study.id, "h", "kb", "{}", 0, TrialRole::Jacobian(1))
                .await
                .unwrap();
            store.set_trial_format(newer, TRIAL_FORMAT + 1).await;
            let options = WorkerOptions {
                name: "test:1".into(),
                threads: 1,
                max_trials: None,
                idle_exit_s: Some(0.0),
                lease_s: 60.0,
                study: None,
                report: None,
            };
            let (_keep, stop) = tokio::sync::watch::channel(false);
            let served = serve(store.clone(), options, None, stop).await.unwrap();
            assert_eq!(
                served,
                Served {
                    stored: 2,
                    discarded: 0
                }
            );
            for (id, reason) in [
                (unreadable, "stored target of study 's' unreadable"),
                (newer, "trial format 2 is newer"),
            ] {
                let t = store.trial(id).await.unwrap().unwrap();
                assert_eq!(t.status, TrialStatus::Failed);
                let why = t.error.unwrap();
                assert!(why.contains(reason), "{why}");
            }
        }
    }
}
