//! The calibration service: a study (parameters, experiments, optimiser) is run against a
//! target; an orchestrator stores every trial, workers run them, and the optimiser walks
//! the parameter space. See `calibrate` and `resume`.

pub mod history;
pub mod objective;
pub mod optimise;
pub mod orchestrator;
pub mod param;
pub mod progress;
pub mod report;
pub mod space;
pub mod study;
pub mod target;
pub mod worker;

use crate::run::{ConfigError, RunError};
use crate::store::{Location, NewStudy, Store, StudyRow, StudyStatus};
use objective::Objective;
use orchestrator::{Evaluator, Orchestrator};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use study::{config_hash, Method, Study};
use target::Target;

/// Why a calibration did not finish.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// Bad input: a target, study or experiment file, or a study that cannot be resumed as
    /// asked (exit code 2; nothing is written to the database).
    #[error(transparent)]
    Input(#[from] ConfigError),
    /// The database cannot be used as given: unreachable, refused the login, of another
    /// program, or migrated by a newer demcal (exit code 2; nothing is written to it).
    #[error("{0}")]
    Database(String),
    /// A command-line option out of range, named as the option (exit code 2; nothing is
    /// written to the database).
    #[error("{0}")]
    Usage(String),
    /// Something failed while running (exit code 1).
    #[error("{0}")]
    Failed(String),
}

impl From<crate::store::StoreError> for CalibrateError {
    fn from(e: crate::store::StoreError) -> Self {
        if e.is_unusable() {
            CalibrateError::Database(e.to_string())
        } else {
            CalibrateError::Failed(e.to_string())
        }
    }
}

/// How to run a study.
#[derive(Clone)]
pub struct Options {
    /// The database: an SQLite file, or a PostgreSQL URL shared with `demcal worker`
    /// processes.
    pub db: Location,
    /// Worker tasks of this process (trials at once); default: the study's, else 2. Zero:
    /// none, the trials are queued for `demcal worker` processes.
    pub workers: Option<usize>,
    /// Threads per worker; default: the cores shared among the workers.
    pub threads_per_worker: Option<usize>,
    /// Folder for the report folder (`NNNN-calibration-<study>`).
    pub out: PathBuf,
    /// Also write the report JSON here.
    pub report: Option<PathBuf>,
    /// Resume an existing study even if its configuration changed.
    pub allow_changed_config: bool,
    /// Who hears of the study's progress (default: `tracing` events).
    pub observer: Option<Arc<dyn progress::Observer>>,
}

fn input(file: &Path, field: &str, message: impl Into<String>) -> CalibrateError {
    CalibrateError::Input(ConfigError::new(file, field, message))
}

/// The most threads per core that `--workers × --threads-per-worker` may ask for: enough to
/// oversubscribe on purpose, not so many that a typo makes thousands of threads.
const THREADS_PER_CORE: usize = 4;

/// Worker tasks and threads per worker for `opts` and the study, checked against the cores.
/// A number from the command line is refused as the option it is (`--workers: …`); one from
/// the study as its field in `study_file`.
fn worker_layout(
    opts: &Options,
    study: &Study,
    study_file: &Path,
) -> Result<(usize, usize), CalibrateError> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let limit = THREADS_PER_CORE * cores;
    let workers = opts.workers.or(study.optimiser.workers).unwrap_or(2);
    if workers > limit {
        let message = format!("{workers} worker(s) on {cores} core(s): at most {limit}");
        return Err(match opts.workers {
            Some(_) => CalibrateError::Usage(format!("--workers: {message}")),
            None => input(study_file, "optimiser.workers", message),
        });
    }
    let threads = opts
        .threads_per_worker
        .unwrap_or((cores / workers.max(1)).max(1));
    if workers * threads > limit {
        let option = if opts.threads_per_worker.is_some() {
            "--threads-per-worker"
        } else {
            "--workers"
        };
        return Err(CalibrateError::Usage(format!(
            "{option}: {workers} worker(s) × {threads} thread(s) on {cores} core(s): at most \
             {limit} threads in all"
        )));
    }
    Ok((workers, threads))
}

/// A study name is one line of printable text (it names the study in the database and its
/// report folder).
fn check_name(name: &str, file: &Path) -> Result<(), CalibrateError> {
    if name.trim().is_empty() || name.len() > 200 || name.chars().any(char::is_control) {
        return Err(input(
            file,
            "study",
            format!(
                "the study name must be 1 to 200 printable characters on one line, got {:?}",
                name
            ),
        ));
    }
    Ok(())
}

/// Make sure the report folder and file can be written before any trial runs.
fn check_outputs(opts: &Options) -> Result<(), CalibrateError> {
    let unusable =
        |p: &Path, e: std::io::Error| input(p, "file", format!("cannot write here: {e}"));
    std::fs::create_dir_all(&opts.out).map_err(|e| unusable(&opts.out, e))?;
    let probe = opts
        .out
        .join(format!(".demcal-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| unusable(&opts.out, e))?;
    let _ = std::fs::remove_file(&probe);
    if let Some(report) = &opts.report {
        let existed = report.exists();
        std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(report)
            .map_err(|e| unusable(report, e))?;
        if !existed {
            let _ = std::fs::remove_file(report);
        }
    }
    Ok(())
}

fn runtime() -> Result<tokio::runtime::Runtime, CalibrateError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| CalibrateError::Failed(e.to_string()))
}

/// Run (or continue) the study for `target_path`: `study_path` names a study file (else the
/// default study), `name` the study (else the file's name, else the target's file stem).
pub fn calibrate(
    target_path: &Path,
    study_path: Option<&Path>,
    name: Option<&str>,
    opts: &Options,
) -> Result<report::Report, CalibrateError> {
    let target = Target::load(target_path)?;
    // The target's own study, when it names one and the command names none.
    let own_study = target
        .study
        .as_ref()
        .map(|s| target_path.parent().unwrap_or(Path::new(".")).join(s));
    let study_path = study_path.or(own_study.as_deref());
    let study = match study_path {
        Some(p) => Study::load(p, &target)?,
        None => Study::default_for(&target)?,
    };
    let name = name
        .map(String::from)
        .or_else(|| study.name.clone())
        .unwrap_or_else(|| {
            target_path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "study".into())
        });
    check_name(&name, target_path)?;

    let layout = worker_layout(
        opts,
        &study,
        study_path.unwrap_or(Path::new(study::DEFAULT_STUDY_PATH)),
    )?;
    check_outputs(opts)?;
    let target_json = serde_json::to_string(&target).expect("serialises");
    let study_json = study.to_json();
    let hash = config_hash(&study_json, &target_json);
    let rt = runtime()?;
    // Look before writing anything: a changed config is refused without touching the file.
    let existing = if !opts.db.is_missing_file() {
        let store = rt.block_on(Store::open(&opts.db))?;
        let row = rt.block_on(store.study(&name))?;
        rt.block_on(store.close());
        row
    } else {
        None
    };
    // A study that another process runs, or that was made with another configuration, is
    // refused before this one packs anything (and a claim taken for it is given back).
    if let Some(row) = &existing {
        let store = rt.block_on(Store::open(&opts.db))?;
        let held = claim(&rt, &store, row, opts);
        let changed = row.config_hash != hash && !opts.allow_changed_config;
        if let (Ok(owner), true) = (&held, changed) {
            let _ = rt.block_on(store.release_study(row.id, owner));
        }
        rt.block_on(store.close());
        held?;
        if changed {
            return Err(changed_config(target_path, &name, opts));
        }
    }
    let shown_path = study_path
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(study::DEFAULT_STUDY_PATH));
    let objective = prepare_objective(study, target, &shown_path);
    let store = rt.block_on(Store::open(&opts.db))?;
    let objective = match objective {
        Ok(o) => o,
        Err(e) => {
            if let Some(row) = &existing {
                let _ = rt.block_on(store.release_study(row.id, &crate::store::this_process()));
            }
            return Err(e);
        }
    };
    let row = match existing {
        Some(row) => row,
        None => rt.block_on(store.create_study(
            &NewStudy {
                name: &name,
                target_path: &target_path.display().to_string(),
                target_json: &target_json,
                config_json: &study_json,
                config_hash: &hash,
                optimiser: objective.study.optimiser.method.name(),
            },
            &crate::store::this_process(),
        ))?,
    };
    let owner = claim(&rt, &store, &row, opts)?;
    // Another process may have made the study between the look-up and the creation.
    if row.config_hash != hash && !opts.allow_changed_config {
        let _ = rt.block_on(store.release_study(row.id, &owner));
        return Err(changed_config(target_path, &name, opts));
    }
    if row.config_hash != hash {
        rt.block_on(store.replace_config(row.id, &study_json, &hash, &target_json))?;
    }
    recorded(row.id, &owner, opts, || {
        drive(
            rt, store, row.id, &owner, &name, hash, objective, layout, opts,
        )
    })
}

/// Warnings about the target's measured specimens (one far from the others), said before
/// any trial so that a misread curve is seen before it is fitted.
fn specimen_notes(target: &Target) -> Vec<String> {
    target
        .tensile
        .as_ref()
        .and_then(|t| t.specimens.as_ref())
        .map_or_else(Vec::new, |c| c.outliers())
}

/// The refusal of a stored study whose configuration or target differs from the one given.
fn changed_config(target_path: &Path, name: &str, opts: &Options) -> CalibrateError {
    input(
        target_path,
        "study",
        format!(
            "study '{name}' in {} was made with another configuration or target; \
             name a new study with --study, or pass --allow-changed-config",
            opts.db
        ),
    )
}

/// Seconds after which a study's claim by a process on another host, not renewed, lapses;
/// and how often a running study renews its own.
const CLAIM_LAPSES_S: f64 = 60.0;
const CLAIM_RENEWED_S: u64 = 10;
/// The lease of a queueing study's own workers on their trials, s.
const LOCAL_LEASE_S: f64 = 60.0;

/// Take the study for this process, or say which process runs it: two processes on one
/// study would each compute every trial.
fn claim(
    rt: &tokio::runtime::Runtime,
    store: &Store,
    row: &StudyRow,
    opts: &Options,
) -> Result<String, CalibrateError> {
    let owner = crate::store::this_process();
    match rt.block_on(store.claim_study(row.id, &owner, CLAIM_LAPSES_S))? {
        None => Ok(owner),
        Some(holder) => Err(CalibrateError::Failed(format!(
            "study '{}' in {} is being run by process {} (heard from {:.0} s ago); \
             wait for it to end, or stop it and run `demcal resume {}`",
            row.name, opts.db, holder.owner, holder.seen_s_ago, row.name
        ))),
    }
}

/// Continue a stored study from the database alone.
pub fn resume(name: &str, opts: &Options) -> Result<report::Report, CalibrateError> {
    let rt = runtime()?;
    if opts.db.is_missing_file() {
        return Err(input(&opts.db.as_error_path(), "file", "no such database"));
    }
    let store = rt.block_on(Store::open(&opts.db))?;
    let row: StudyRow = rt.block_on(store.study(name))?.ok_or_else(|| {
        input(
            &opts.db.as_error_path(),
            "study",
            format!("no study named '{}'", name.escape_debug()),
        )
    })?;
    let target: Target = serde_json::from_str(&row.target_json)
        .map_err(|e| CalibrateError::Failed(format!("stored target of {name}: {e}")))?;
    let study: Study = serde_json::from_str(&row.config_json)
        .map_err(|e| CalibrateError::Failed(format!("stored study {name}: {e}")))?;
    let hash = row.config_hash.clone();
    // Claimed before packing, so that a second process on the study is refused at once.
    let owner = claim(&rt, &store, &row, opts)?;
    let shown = opts.db.as_error_path();
    let prepared = worker_layout(opts, &study, &shown).and_then(|layout| {
        check_outputs(opts)?;
        Ok((layout, prepare_objective(study, target, &shown)?))
    });
    let (layout, objective) = match prepared {
        Ok(p) => p,
        Err(e) => {
            let _ = rt.block_on(store.release_study(row.id, &owner));
            return Err(e);
        }
    };
    recorded(row.id, &owner, opts, || {
        drive(
            rt, store, row.id, &owner, name, hash, objective, layout, opts,
        )
    })
}

/// Run a stored study's `work`; when it ends by an error or a panic, the study reads
/// `failed` with the reason, instead of `running` for ever, and `owner` lets it go.
fn recorded(
    study_id: i64,
    owner: &str,
    opts: &Options,
    work: impl FnOnce() -> Result<report::Report, CalibrateError>,
) -> Result<report::Report, CalibrateError> {
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
    let error = match outcome {
        Ok(Ok(report)) => return Ok(report),
        Ok(Err(e)) => e,
        Err(panic) => {
            CalibrateError::Failed(format!("internal error: {}", panic_text(panic.as_ref())))
        }
    };
    // The study's own runtime and store went down with it: open them anew.
    let reason = error.to_string();
    let marked = runtime().and_then(|rt| {
        rt.block_on(async {
            let store = Store::open(&opts.db).await?;
            store
                .set_status(study_id, StudyStatus::Failed, Some(&reason))
                .await?;
            store.release_study(study_id, owner).await?;
            store.close().await;
            Ok(())
        })
    });
    if let Err(e) = marked {
        tracing::error!("could not mark the study failed: {e}");
    }
    Err(error)
}

/// The message a panic carried (empty if it was not text).
fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

fn prepare_objective(
    study: Study,
    target: Target,
    study_path: &Path,
) -> Result<Objective, CalibrateError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .map_err(|e| CalibrateError::Failed(e.to_string()))?;
    Objective::prepare(study, target, study_path, &pool).map_err(|e| match e {
        RunError::Config(c) => CalibrateError::Input(c),
        RunError::Failed(f) => CalibrateError::Failed(f),
    })
}

/// Run the study; `layout` is the (workers, threads per worker) checked before anything
/// was written.
#[allow(clippy::too_many_arguments)]
fn drive(
    rt: tokio::runtime::Runtime,
    store: Store,
    study_id: i64,
    owner: &str,
    name: &str,
    hash: String,
    objective: Objective,
    layout: (usize, usize),
    opts: &Options,
) -> Result<report::Report, CalibrateError> {
    let failed = |e: String| CalibrateError::Failed(e);
    let (workers, threads) = layout;
    // Renew the claim while the study runs (a trial can take longer than the claim lasts).
    let renewal = {
        let (store, owner) = (store.clone(), owner.to_string());
        rt.spawn(async move {
            let mut every = tokio::time::interval(std::time::Duration::from_secs(CLAIM_RENEWED_S));
            loop {
                every.tick().await;
                if let Err(e) = store.keep_claim(study_id, &owner).await {
                    tracing::warn!("{e}");
                }
            }
        })
    };
    let objective = Arc::new(objective);
    // A server database is shared with `demcal worker` processes, and a study without
    // workers of its own needs them: either way its trials go through the queue, and this
    // process's workers (if any) serve the queue like any other.
    let queue = opts.db.is_server() || workers == 0;
    let (stop_local, stopped) = tokio::sync::watch::channel(false);
    let local = spawn_local_workers(
        &rt,
        &store,
        study_id,
        owner,
        &hash,
        &objective,
        if queue { workers } else { 0 },
        threads,
        &stopped,
    );
    let orchestrator = Arc::new(
        Orchestrator::new(
            store.clone(),
            study_id,
            hash,
            Arc::clone(&objective),
            workers,
            threads,
            queue,
            opts.observer
                .clone()
                .unwrap_or_else(|| Arc::new(progress::Log)),
        )
        .map_err(failed)?,
    );
    let space = orchestrator.space.clone();
    let u0: Vec<f64> = objective
        .start()
        .iter()
        .enumerate()
        .map(|(k, x)| space.unbounded(k, *x))
        .collect();
    let o = objective.study.optimiser.clone();
    orchestrator
        .observer()
        .study_started(&progress::StudyStart {
            name: name.to_string(),
            method: o.method.name(),
            parameters: space.len(),
            workers,
            threads,
            max_trials: o.max_trials,
            notes: start_notes(&objective, queue, workers, opts),
        });
    let evaluator = Evaluator {
        orchestrator: Arc::clone(&orchestrator),
        handle: rt.handle().clone(),
    };
    let outcome = run_optimiser(&evaluator, &o, u0, space.len());
    // The optimiser is done: the report's own trials (a Jacobian for Nelder–Mead) follow.
    orchestrator.observer().study_finished();
    let (best_u, reason, jacobian) = match outcome {
        Ok(x) => x,
        Err(e) => {
            let _ = rt.block_on(store.set_status(study_id, StudyStatus::Failed, Some(&e)));
            return Err(failed(e));
        }
    };
    // A solver that stops on its own test when every trial of the budget is spent has
    // spent the budget: say so, rather than that it converged.
    let reason = match reason {
        optimise::StopReason::TargetMet { .. } | optimise::StopReason::TargetMetAtStart => reason,
        _ if orchestrator.seen().len() >= o.max_trials => optimise::StopReason::BudgetExhausted,
        other => other,
    };
    let seen = orchestrator.seen();
    let best = seen
        .iter()
        .position(|s| s.u == best_u && s.result.residuals.is_ok())
        .or_else(|| report::best(&seen))
        .ok_or_else(|| failed("no trial finished".into()))?;
    // The report's confidence intervals need the Jacobian at the best point; Nelder–Mead
    // does not make one, so it is computed when the budget allows.
    let jacobian = match jacobian {
        Some(j) if seen[best].u == best_u => Some(j),
        _ => {
            let r = seen[best].result.residuals.clone().unwrap_or_default();
            // Labelled as the iteration after the optimiser's last.
            let iteration = orchestrator.last_iteration() + 1;
            optimise::jacobian(&evaluator, &seen[best].u, &r, iteration).ok()
        }
    };
    let seen = orchestrator.seen();
    let rep = rt
        .block_on(report::build(
            &store,
            name,
            &objective,
            &space,
            &seen,
            best,
            jacobian.as_ref(),
            &reason.to_string(),
        ))
        .map_err(failed)?;
    rt.block_on(store.set_status(study_id, StudyStatus::Done, Some(&reason.to_string())))
        .map_err(|e| failed(e.to_string()))?;
    let dir = crate::output::next_run_dir(&opts.out, &format!("calibration-{name}"))
        .map_err(|e| failed(format!("{}: {e}", opts.out.display())))?;
    rep.write(&dir, &seen).map_err(failed)?;
    if let Some(p) = &opts.report {
        std::fs::write(p, serde_json::to_string_pretty(&rep).expect("serialises"))
            .map_err(|e| failed(format!("{}: {e}", p.display())))?;
    }
    renewal.abort();
    let _ = stop_local.send(true);
    for w in local {
        if let Ok(Err(e)) = rt.block_on(w) {
            tracing::warn!("a local queue worker ended with: {e}");
        }
    }
    rt.block_on(store.release_study(study_id, owner))
        .map_err(|e| failed(e.to_string()))?;
    rt.block_on(store.close());
    Ok(rep)
}

/// What the study says once, before any trial: the quantities it cannot reach (reported,
/// not fitted), warnings about the target's specimens, and where its trials are queued.
fn start_notes(objective: &Objective, queue: bool, workers: usize, opts: &Options) -> Vec<String> {
    objective
        .unreachable
        .iter()
        .map(|u| {
            format!(
                "{} = {} cannot be reached: {}; reported, not fitted",
                u.name, u.target, u.reason
            )
        })
        .chain(specimen_notes(&objective.target))
        .chain(queue.then(|| {
            format!(
                "trials are queued in {} for `demcal worker --db …` processes{}",
                opts.db,
                if workers > 0 {
                    format!(" and this process's {workers} worker(s)")
                } else {
                    String::new()
                }
            )
        }))
        .collect()
}

/// Where an optimiser ended: the best point (unbounded space), why it stopped, and its
/// Jacobian there when it made one.
type OptimiserEnd = (
    Vec<f64>,
    optimise::StopReason,
    Option<nalgebra::DMatrix<f64>>,
);

/// The best point, why the optimiser stopped and its last Jacobian. The optimiser blocks
/// on the orchestrator's futures: it runs on a thread of its own.
fn run_optimiser(
    evaluator: &Evaluator,
    o: &study::OptimiserConfig,
    u0: Vec<f64>,
    parameters: usize,
) -> Result<OptimiserEnd, String> {
    std::thread::scope(|s| {
        s.spawn(|| match o.method {
            Method::GaussNewton => optimise::levenberg_marquardt(
                evaluator,
                u0.clone(),
                o.stop_at,
                o.stagnation,
                o.max_trials as u64,
                o.jacobian == study::JacobianUpdate::Broyden,
            )
            .map(|r| (r.best, r.reason, r.jacobian)),
            Method::NelderMead => optimise::nelder_mead(
                evaluator,
                u0.clone(),
                3.0,
                o.stop_at,
                10 * o.max_trials as u64,
            )
            .map(|(best, reason)| (best, reason, None)),
            Method::DesignLm => optimise::design_then_lm(
                evaluator,
                u0.clone(),
                o.design_size(parameters),
                o.starts.unwrap_or(1),
                o.stop_at,
                o.stagnation,
                o.max_trials as u64,
                o.jacobian == study::JacobianUpdate::Broyden,
            )
            .map(|r| (r.best, r.reason, r.jacobian)),
        })
        .join()
        .unwrap_or_else(|_| Err("the optimiser panicked".into()))
    })
}

/// This process's `count` queue workers for the study, each serving until `stopped`.
#[allow(clippy::too_many_arguments)]
fn spawn_local_workers(
    rt: &tokio::runtime::Runtime,
    store: &Store,
    study_id: i64,
    owner: &str,
    hash: &str,
    objective: &Arc<Objective>,
    count: usize,
    threads: usize,
    stopped: &tokio::sync::watch::Receiver<bool>,
) -> Vec<tokio::task::JoinHandle<Result<worker::Served, String>>> {
    (1..=count)
        .map(|w| {
            let options = worker::WorkerOptions {
                name: format!("{owner}/{w}"),
                threads,
                max_trials: None,
                idle_exit_s: None,
                lease_s: LOCAL_LEASE_S,
                study: Some(study_id),
                report: None,
            };
            let known = Some((study_id, hash.to_string(), Arc::clone(objective)));
            rt.spawn(worker::serve(
                store.clone(),
                options,
                known,
                stopped.clone(),
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_study_that_fails_or_panics_reads_failed_with_the_reason_and_is_let_go() {
        let dir = tempfile::tempdir().unwrap();
        let opts = Options {
            db: dir.path().join("t.sqlite").into(),
            workers: None,
            threads_per_worker: None,
            out: dir.path().to_path_buf(),
            report: None,
            allow_changed_config: false,
            observer: None,
        };
        let rt = runtime().unwrap();
        let owner = crate::store::this_process();
        let id = rt.block_on(async {
            let store = Store::open(&opts.db).await.unwrap();
            let row = store
                .create_study(&NewStudy::EXAMPLE, &crate::store::this_process())
                .await
                .unwrap();
            assert_eq!(store.claim_study(row.id, &owner, 60.0).await.unwrap(), None);
            store.close().await;
            row.id
        });
        let read_back = |rt: &tokio::runtime::Runtime| {
            rt.block_on(async {
                let store = Store::open(&opts.db).await.unwrap();
                let row = store.study("s").await.unwrap().unwrap();
                let free = store.claim_study(id, "elsewhere:1", 60.0).await.unwrap();
                store.release_study(id, "elsewhere:1").await.unwrap();
                store.close().await;
                (
                    row.status,
                    row.stop_reason.unwrap_or_default(),
                    free.is_none(),
                )
            })
        };
        let panicked = recorded(id, &owner, &opts, || panic!("a bug"));
        assert!(matches!(&panicked, Err(CalibrateError::Failed(m)) if m.contains("a bug")));
        let (status, reason, free) = read_back(&rt);
        assert_eq!(status, StudyStatus::Failed);
        assert!(reason.contains("internal error: a bug"), "{reason}");
        assert!(free, "the failed study is still claimed");
        rt.block_on(async {
            let store = Store::open(&opts.db).await.unwrap();
            store.claim_study(id, &owner, 60.0).await.unwrap();
            store.close().await;
        });
        let failed = recorded(id, &owner, &opts, || {
            Err(CalibrateError::Failed("disk full".into()))
        });
        assert!(failed.is_err());
        let (status, reason, free) = read_back(&rt);
        assert_eq!(
            (status, reason.as_str(), free),
            (StudyStatus::Failed, "disk full", true)
        );
    }
}
