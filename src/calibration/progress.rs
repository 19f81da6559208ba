//! How a running study tells the outside what it does: an [`Observer`] gets one event when
//! the study starts and one per trial. The command line draws a progress bar or prints lines
//! from them; the library itself prints nothing and logs the same events through `tracing`.

use crate::store::TrialRole;

/// The study about to run.
#[derive(Clone, Debug)]
pub struct StudyStart {
    /// Study name.
    pub name: String,
    /// Optimiser (`gauss-newton`, `nelder-mead`).
    pub method: &'static str,
    /// Varied parameters.
    pub parameters: usize,
    /// Worker tasks.
    pub workers: usize,
    /// Threads per worker.
    pub threads: usize,
    /// Trial budget.
    pub max_trials: usize,
    /// Things the user must know before the trials (target quantities left out of the fit).
    pub notes: Vec<String>,
}

/// A trial that finished, or was found finished in the store.
#[derive(Clone, Debug)]
pub struct TrialDone {
    /// Order of first request in the study (1, 2, …).
    pub sequence: i64,
    /// Optimiser iteration.
    pub iteration: u64,
    /// Why it ran.
    pub role: TrialRole,
    /// `key=value` of each parameter.
    pub parameters: String,
    /// Its cost, or why it failed.
    pub cost: Result<f64, String>,
    /// Wall time, s (0 for a stored trial).
    pub seconds: f64,
    /// The worker of this process that ran it (None: taken from the store, or run from the
    /// queue).
    pub worker: Option<usize>,
    /// The queue worker (`host:pid`) that ran it, when the study queued it.
    pub queued_by: Option<String>,
}

impl TrialDone {
    /// The trial as one line, e.g.
    /// `trial   3 [iter 1 step] bond.micro_modulus_pa=2.1e11 → cost 1.2e-1 (1.3 s, worker 1)`.
    pub fn line(&self) -> String {
        let cost = match &self.cost {
            Ok(c) => format!("{c:.4e}"),
            Err(why) => format!("failed ({why})"),
        };
        let head = format!(
            "trial {:>3} [iter {} {}]",
            self.sequence, self.iteration, self.role
        );
        match (self.worker, &self.queued_by) {
            (None, Some(by)) => format!(
                "{head} {} → cost {cost} ({:.1} s, queued, run by {by})",
                self.parameters, self.seconds
            ),
            (None, None) => format!("{head} stored: cost {cost}"),
            (Some(w), _) => format!(
                "{head} {} → cost {cost} ({:.1} s, worker {w})",
                self.parameters, self.seconds
            ),
        }
    }
}

/// Receives a study's progress. Called from the orchestrator's tasks: keep it quick.
pub trait Observer: Send + Sync {
    /// The study starts (or resumes).
    fn study_started(&self, _study: &StudyStart) {}
    /// A trial finished.
    fn trial_done(&self, _trial: &TrialDone) {}
    /// The optimiser stopped (trials for the report may still follow).
    fn study_finished(&self) {}
}

/// The observer used when none is given: `tracing` events at info level.
#[derive(Debug, Default)]
pub struct Log;

impl Observer for Log {
    fn study_started(&self, s: &StudyStart) {
        tracing::info!(
            study = %s.name,
            method = s.method,
            parameters = s.parameters,
            workers = s.workers,
            threads = s.threads,
            max_trials = s.max_trials,
            "study started"
        );
        for note in &s.notes {
            tracing::warn!("{note}");
        }
    }

    fn trial_done(&self, t: &TrialDone) {
        tracing::info!("{}", t.line());
    }
}
