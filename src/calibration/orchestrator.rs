//! The orchestrator (tokio) owns the store and hands trials to worker tasks, each with its
//! own rayon pool, so that the CPU-bound simulations never block the async runtime. Every
//! evaluation first looks for a finished trial with bit-identical parameters under the same
//! study hash: a resumed study retraces its path from the database and then goes on.
//!
//! In queue mode (a server database, or no workers of its own) the orchestrator runs
//! nothing itself: it queues each new trial as pending and waits until a worker
//! (`demcal worker`, or one of this process's, see [`super::worker`]) has stored it.

use super::objective::Objective;
use super::optimise::{Evaluate, Evaluated, Halt};
use super::progress::{Observer, TrialDone};
use super::space::Space;
use crate::store::{Finished, Store, TrialRole, TrialRow, TrialStatus};
use serde_json::json;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How often a queueing orchestrator looks whether its trials are done.
const QUEUE_POLL: Duration = Duration::from_millis(100);

/// One trial as the optimiser saw it, in order of first request.
#[derive(Clone, Debug)]
pub struct Seen {
    /// Unbounded coordinates.
    pub u: Vec<f64>,
    /// Physical parameters.
    pub x: Vec<f64>,
    /// Its result.
    pub result: Evaluated,
    /// Store id.
    pub trial_id: i64,
    /// Whether it came from the store rather than a new run.
    pub reused: bool,
}

/// Owns the store connection, the workers and the record of what this run has asked for.
pub struct Orchestrator {
    store: Store,
    study_id: i64,
    hash: String,
    objective: Arc<Objective>,
    /// The parameter space.
    pub space: Space,
    step: f64,
    max_trials: usize,
    pools: Mutex<Vec<(usize, Arc<rayon::ThreadPool>)>>,
    free: tokio::sync::Semaphore,
    /// Queue the trials for workers instead of running them on `pools`.
    queue: bool,
    seen: Mutex<Vec<Seen>>,
    index: Mutex<HashMap<String, usize>>,
    /// The largest iteration asked for so far (the report's own trials come after it).
    last_iteration: std::sync::atomic::AtomicU64,
    observer: Arc<dyn Observer>,
}

/// Parameters as a JSON object name → value.
fn params_json(names: &[String], x: &[f64]) -> String {
    let map: serde_json::Map<String, serde_json::Value> = names
        .iter()
        .zip(x)
        .map(|(n, v)| (n.clone(), json!(v)))
        .collect();
    serde_json::Value::Object(map).to_string()
}

/// Residuals as stored with a trial: names, values, and the target and simulated quantity
/// of each (values read back bit-exactly: `serde_json` round-trips floats).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct StoredResiduals {
    /// Residual names.
    pub names: Vec<String>,
    /// Residual values.
    pub values: Vec<f64>,
    /// Target value of each.
    pub target: Vec<f64>,
    /// Simulated value of each.
    pub simulated: Vec<f64>,
}

impl StoredResiduals {
    /// The record of a trial result.
    pub fn of(t: &super::objective::TrialResult) -> Self {
        let r = &t.residuals;
        Self {
            names: r.iter().map(|r| r.name.clone()).collect(),
            values: r.iter().map(|r| r.value).collect(),
            target: r.iter().map(|r| r.target).collect(),
            simulated: r.iter().map(|r| r.simulated).collect(),
        }
    }

    /// Parse a stored record.
    pub fn parse(text: &str) -> Option<Self> {
        serde_json::from_str(text).ok()
    }
}

impl Orchestrator {
    /// An orchestrator for study `study_id` with `workers` pools of `threads` threads, or,
    /// with `queue`, none: its trials are queued for workers.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        store: Store,
        study_id: i64,
        hash: String,
        objective: Arc<Objective>,
        workers: usize,
        threads: usize,
        queue: bool,
        observer: Arc<dyn Observer>,
    ) -> Result<Self, String> {
        let space = Space::new(objective.study.parameters.clone());
        let mut pools = Vec::new();
        for w in 0..if queue { 0 } else { workers } {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(move |i| format!("worker-{}-{i}", w + 1))
                .build()
                .map_err(|e| e.to_string())?;
            pools.push((w + 1, Arc::new(pool)));
        }
        let free = pools.len();
        Ok(Self {
            store,
            study_id,
            hash,
            step: objective.study.optimiser.step,
            max_trials: objective.study.optimiser.max_trials,
            objective,
            space,
            pools: Mutex::new(pools),
            free: tokio::sync::Semaphore::new(free),
            queue,
            seen: Mutex::new(Vec::new()),
            index: Mutex::new(HashMap::new()),
            last_iteration: std::sync::atomic::AtomicU64::new(0),
            observer,
        })
    }

    /// Everything this run has asked for, in order.
    pub fn seen(&self) -> Vec<Seen> {
        self.seen.lock().expect("lock").clone()
    }

    /// The largest iteration any batch has been asked for so far (0 before the first).
    pub fn last_iteration(&self) -> u64 {
        self.last_iteration
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Who hears of the progress.
    pub fn observer(&self) -> &dyn Observer {
        self.observer.as_ref()
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    fn describe(&self, x: &[f64]) -> String {
        self.space
            .parameters
            .iter()
            .zip(x)
            .map(|(p, v)| format!("{}={v:.5e}", p.name))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Evaluate a batch: stored trials are reused, the rest run at once on free workers.
    pub async fn batch(
        self: &Arc<Self>,
        points: Vec<(Vec<f64>, TrialRole)>,
        iteration: u64,
    ) -> Result<Vec<Evaluated>, Halt> {
        self.last_iteration
            .fetch_max(iteration, std::sync::atomic::Ordering::Relaxed);
        let names = self.objective.names();
        let keyed: Vec<(Vec<f64>, Vec<f64>, String, TrialRole)> = points
            .into_iter()
            .map(|(u, role)| {
                let x = self.space.to_physical(&u);
                let key = Space::key(&x);
                (u, x, key, role)
            })
            .collect();
        // A non-finite parameter would only reach the engine as a diverged run; it is a fault
        // of the proposal (the study's bounds are checked to make it impossible), never run.
        if let Some((_, x, _, _)) = keyed.iter().find(|k| k.1.iter().any(|v| !v.is_finite())) {
            return Err(Halt::Fault(format!(
                "the optimiser proposed a non-finite parameter ({}); nothing was run",
                self.describe(x)
            )));
        }
        // The budget counts distinct parameter vectors asked for, stored or not, so that a
        // resumed study stops where the uninterrupted one would.
        {
            let index = self.index.lock().expect("lock");
            let mut fresh: Vec<&String> = keyed
                .iter()
                .map(|k| &k.2)
                .filter(|k| !index.contains_key(*k))
                .collect();
            fresh.sort();
            fresh.dedup();
            if index.len() + fresh.len() > self.max_trials {
                return Err(Halt::Budget);
            }
        }
        let mut tasks = tokio::task::JoinSet::new();
        for (slot, (u, x, key, role)) in keyed.iter().cloned().enumerate() {
            if self.index.lock().expect("lock").contains_key(&key) {
                continue;
            }
            let stored = self
                .store
                .find_trial(self.study_id, &self.hash, &key)
                .await
                .map_err(|e| Halt::Fault(e.to_string()))?;
            if let Some(t) = stored.filter(|t| t.status.is_finished()) {
                let result = evaluated_of(&t);
                self.observer.trial_done(&TrialDone {
                    sequence: t.sequence,
                    iteration,
                    role,
                    parameters: self.describe(&x),
                    cost: cost_of(&result),
                    seconds: 0.0,
                    worker: None,
                    queued_by: None,
                });
                self.record(key, u, x, result, t.id, true);
                continue;
            }
            // Reserve the key now so a duplicate in the same batch is not run twice.
            let placeholder = Evaluated {
                residuals: Err("running".into()),
            };
            self.record(key.clone(), u.clone(), x.clone(), placeholder, 0, false);
            let me = Arc::clone(self);
            let pjson = params_json(&names, &x);
            tasks.spawn(async move {
                let r = if me.queue {
                    me.queue_one(&x, &key, &pjson, iteration, role).await
                } else {
                    me.run_one(&x, &key, &pjson, iteration, role).await
                };
                (slot, key, r)
            });
        }
        while let Some(joined) = tasks.join_next().await {
            let (_, key, r) = joined.map_err(|e| Halt::Fault(e.to_string()))?;
            let (id, result) = r?;
            let i = self.index.lock().expect("lock")[&key];
            let mut seen = self.seen.lock().expect("lock");
            seen[i].result = result;
            seen[i].trial_id = id;
        }
        let index = self.index.lock().expect("lock");
        let seen = self.seen.lock().expect("lock");
        Ok(keyed
            .iter()
            .map(|k| seen[index[&k.2]].result.clone())
            .collect())
    }

    fn record(
        &self,
        key: String,
        u: Vec<f64>,
        x: Vec<f64>,
        result: Evaluated,
        id: i64,
        reused: bool,
    ) {
        let mut seen = self.seen.lock().expect("lock");
        self.index.lock().expect("lock").insert(key, seen.len());
        seen.push(Seen {
            u,
            x,
            result,
            trial_id: id,
            reused,
        });
    }

    /// Claim, run on a free worker, store.
    async fn run_one(
        self: &Arc<Self>,
        x: &[f64],
        key: &str,
        pjson: &str,
        iteration: u64,
        role: TrialRole,
    ) -> Result<(i64, Evaluated), Halt> {
        let fault = |e: crate::store::StoreError| Halt::Fault(e.to_string());
        let _permit = self
            .free
            .acquire()
            .await
            .map_err(|e| Halt::Fault(e.to_string()))?;
        let (worker, pool) = self.pools.lock().expect("lock").pop().expect("a free pool");
        let (id, sequence) = self
            .store
            .claim_trial(
                self.study_id,
                &self.hash,
                key,
                pjson,
                iteration as i64,
                role,
                worker as i64,
            )
            .await
            .map_err(fault)?;
        let start = Instant::now();
        let outcome = self.objective.run_on(x, &pool).await;
        self.pools.lock().expect("lock").push((worker, pool));
        let seconds = start.elapsed().as_secs_f64();
        let result = match outcome {
            Ok(t) => {
                let (metrics, res, curves) = stored_parts(&t);
                self.store
                    .finish_trial(
                        id,
                        &Finished {
                            metrics_json: &metrics,
                            residuals_json: &res,
                            cost: t.cost,
                            seconds,
                            curves,
                        },
                    )
                    .await
                    .map_err(fault)?;
                Evaluated {
                    residuals: Ok(t.values()),
                }
            }
            Err(e) => {
                self.store
                    .fail_trial(id, &e, seconds)
                    .await
                    .map_err(fault)?;
                Evaluated { residuals: Err(e) }
            }
        };
        self.observer.trial_done(&TrialDone {
            sequence,
            iteration,
            role,
            parameters: self.describe(x),
            cost: cost_of(&result),
            seconds,
            worker: Some(worker),
            queued_by: None,
        });
        Ok((id, result))
    }
}

impl Orchestrator {
    /// Queue a trial and wait until a worker has stored it (or it was stored already by
    /// an earlier run of this study, queued or running).
    async fn queue_one(
        self: &Arc<Self>,
        x: &[f64],
        key: &str,
        pjson: &str,
        iteration: u64,
        role: TrialRole,
    ) -> Result<(i64, Evaluated), Halt> {
        let fault = |e: crate::store::StoreError| Halt::Fault(e.to_string());
        let (id, sequence, _) = self
            .store
            .enqueue_trial(
                self.study_id,
                &self.hash,
                key,
                pjson,
                iteration as i64,
                role,
            )
            .await
            .map_err(fault)?;
        let row = loop {
            match self.store.trial(id).await.map_err(fault)? {
                Some(t) if t.status.is_finished() => break t,
                Some(_) => tokio::time::sleep(QUEUE_POLL).await,
                None => return Err(Halt::Fault(format!("queued trial {id} disappeared"))),
            }
        };
        let result = evaluated_of(&row);
        self.observer.trial_done(&TrialDone {
            sequence,
            iteration,
            role,
            parameters: self.describe(x),
            cost: cost_of(&result),
            seconds: row.seconds.unwrap_or(0.0),
            worker: None,
            queued_by: row.claimed_by.clone(),
        });
        Ok((id, result))
    }
}

/// The optimiser's view of a finished stored trial.
fn evaluated_of(t: &TrialRow) -> Evaluated {
    let residuals = if t.status == TrialStatus::Done {
        match t.residuals_json.as_deref().and_then(StoredResiduals::parse) {
            Some(r) => Ok(r.values),
            None => Err(format!("trial {} has unreadable residuals", t.id)),
        }
    } else {
        Err(t
            .error
            .clone()
            .unwrap_or_else(|| "failed without a stored reason".into()))
    };
    Evaluated { residuals }
}

/// What a finished trial stores: metrics JSON, residuals JSON, and its curves (name,
/// columns JSON, rows JSON). The same bytes whichever worker ran it.
pub fn stored_parts(
    t: &super::objective::TrialResult,
) -> (String, String, Vec<(String, String, String)>) {
    // Through a Value, so that the stored keys are sorted as they always were.
    let metrics = serde_json::to_value(&t.metrics)
        .expect("serialises")
        .to_string();
    let res = serde_json::to_string(&StoredResiduals::of(t)).expect("serialises");
    let curves = t
        .curves
        .iter()
        .map(|(kind, c)| {
            (
                kind.name().to_string(),
                json!(c.columns).to_string(),
                json!(c.rows).to_string(),
            )
        })
        .collect();
    (metrics, res, curves)
}

fn cost_of(e: &Evaluated) -> Result<f64, String> {
    match &e.residuals {
        Ok(_) => Ok(e.cost()),
        Err(why) => Err(why.clone()),
    }
}

/// The synchronous face of the orchestrator for the optimiser thread.
pub struct Evaluator {
    /// The orchestrator.
    pub orchestrator: Arc<Orchestrator>,
    /// The runtime it lives on.
    pub handle: tokio::runtime::Handle,
}

impl Evaluate for Evaluator {
    fn evaluate(
        &self,
        points: &[(Vec<f64>, TrialRole)],
        iteration: u64,
    ) -> Result<Vec<Evaluated>, Halt> {
        self.handle
            .block_on(self.orchestrator.batch(points.to_vec(), iteration))
    }

    fn fd_step(&self, k: usize, u: f64) -> f64 {
        self.orchestrator
            .space
            .fd_step(k, u, self.orchestrator.step)
    }

    fn trials_left(&self) -> usize {
        let asked = self.orchestrator.index.lock().expect("lock").len();
        self.orchestrator.max_trials.saturating_sub(asked)
    }
}
