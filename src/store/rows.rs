//! The rows the store keeps and returns: studies, trials, curves, and their typed status
//! and role columns.

use super::*;

/// A study row.
#[derive(Clone, Debug, FromRow, Serialize)]
pub struct StudyRow {
    /// Row id.
    pub id: i64,
    /// Unique name.
    pub name: String,
    /// Path of the target file when the study was made.
    pub target_path: String,
    /// The target as JSON.
    pub target_json: String,
    /// The resolved study (parameters, optimiser, experiments) as JSON.
    pub config_json: String,
    /// Hash of the resolved study and target; trials are reused only under the same hash.
    pub config_hash: String,
    /// Program version that made the study.
    pub program_version: String,
    /// `gauss-newton` or `nelder-mead`.
    pub optimiser: String,
    /// Where it stands.
    #[sqlx(try_from = "String")]
    pub status: StudyStatus,
    /// Why it ended.
    pub stop_reason: Option<String>,
    /// Creation time (UTC, RFC 3339).
    pub created_at: String,
    /// Last change (UTC, RFC 3339).
    pub updated_at: String,
}

/// Where a study stands (the `studies.status` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StudyStatus {
    /// Being run (or interrupted: a study killed mid-run still reads running).
    Running,
    /// Ended by its optimiser.
    Done,
    /// Stopped on request.
    Stopped,
    /// Ended by an error; `stop_reason` says which.
    Failed,
}

impl StudyStatus {
    /// The stored text.
    pub fn as_str(self) -> &'static str {
        match self {
            StudyStatus::Running => "running",
            StudyStatus::Done => "done",
            StudyStatus::Stopped => "stopped",
            StudyStatus::Failed => "failed",
        }
    }
}

impl TryFrom<String> for StudyStatus {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        match s.as_str() {
            "running" => Ok(StudyStatus::Running),
            "done" => Ok(StudyStatus::Done),
            "stopped" => Ok(StudyStatus::Stopped),
            "failed" => Ok(StudyStatus::Failed),
            _ => Err(format!("unknown status '{s}'")),
        }
    }
}

/// Where a trial stands (the `trials.status` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrialStatus {
    /// Queued, not claimed.
    Pending,
    /// Claimed by a worker.
    Running,
    /// Finished with results.
    Done,
    /// Finished without results; `error` says why.
    Failed,
}

impl TrialStatus {
    /// The stored text.
    pub fn as_str(self) -> &'static str {
        match self {
            TrialStatus::Pending => "pending",
            TrialStatus::Running => "running",
            TrialStatus::Done => "done",
            TrialStatus::Failed => "failed",
        }
    }
}

impl TryFrom<String> for TrialStatus {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        match s.as_str() {
            "pending" => Ok(TrialStatus::Pending),
            "running" => Ok(TrialStatus::Running),
            "done" => Ok(TrialStatus::Done),
            "failed" => Ok(TrialStatus::Failed),
            _ => Err(format!("unknown status '{s}'")),
        }
    }
}

impl TrialStatus {
    /// Whether the trial has ended (a stored result, good or bad, that a resumed study
    /// reuses).
    pub fn is_finished(self) -> bool {
        matches!(self, TrialStatus::Done | TrialStatus::Failed)
    }
}

/// Why the optimiser asked for a trial (the `trials.role` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TrialRole {
    /// The start point.
    Start,
    /// A proposed step.
    Step,
    /// A finite-difference point along parameter `k` (from 1).
    Jacobian(usize),
    /// Vertex `k` (from 0) of the initial simplex.
    SimplexVertex(usize),
    /// A point proposed by a simplex iteration.
    Simplex,
    /// Point `k` (from 1) of the space-filling first stage.
    Design(usize),
}

impl std::fmt::Display for TrialRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrialRole::Start => f.write_str("start"),
            TrialRole::Step => f.write_str("step"),
            TrialRole::Jacobian(k) => write!(f, "jacobian:{k}"),
            TrialRole::SimplexVertex(k) => write!(f, "simplex:{k}"),
            TrialRole::Simplex => f.write_str("simplex"),
            TrialRole::Design(k) => write!(f, "design:{k}"),
        }
    }
}

impl std::str::FromStr for TrialRole {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let number = |k: &str| {
            k.parse::<usize>()
                .map_err(|_| format!("unknown trial role '{s}'"))
        };
        match s.split_once(':') {
            None if s == "start" => Ok(TrialRole::Start),
            None if s == "step" => Ok(TrialRole::Step),
            None if s == "simplex" => Ok(TrialRole::Simplex),
            Some(("jacobian", k)) => number(k).map(TrialRole::Jacobian),
            Some(("simplex", k)) => number(k).map(TrialRole::SimplexVertex),
            Some(("design", k)) => number(k).map(TrialRole::Design),
            _ => Err(format!("unknown trial role '{s}'")),
        }
    }
}

impl TryFrom<String> for TrialRole {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl Serialize for TrialRole {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// A trial row.
#[derive(Clone, Debug, FromRow, Serialize)]
pub struct TrialRow {
    /// Row id (the trial id of `demcal show`).
    pub id: i64,
    /// Study.
    pub study_id: i64,
    /// Order of first request within the study (1, 2, …).
    pub sequence: i64,
    /// Optimiser iteration that first asked for it.
    pub iteration: i64,
    /// Why it was run.
    #[sqlx(try_from = "String")]
    pub role: TrialRole,
    /// Parameters in physical units, JSON object name → value.
    pub params_json: String,
    /// Bit pattern of the parameter vector (hex), the lookup key.
    pub params_key: String,
    /// Study hash it was run under.
    pub config_hash: String,
    /// Where it stands.
    #[sqlx(try_from = "String")]
    pub status: TrialStatus,
    /// Measured quantities (JSON).
    pub metrics_json: Option<String>,
    /// Residuals, JSON object name → value.
    pub residuals_json: Option<String>,
    /// Sum of squared residuals.
    pub cost: Option<f64>,
    /// Worker that ran it.
    pub worker: Option<i64>,
    /// Start (UTC).
    pub started_at: Option<String>,
    /// End (UTC).
    pub finished_at: Option<String>,
    /// Wall time, s.
    pub seconds: Option<f64>,
    /// Why it failed.
    pub error: Option<String>,
    /// The worker process that holds (or last held) it from the queue, `host:pid`.
    pub claimed_by: Option<String>,
    /// When its holder's lease runs out, Unix seconds on the database's clock.
    pub lease_until_s: Option<f64>,
    /// How many times a worker took it from the queue.
    pub attempts: i64,
    /// Its trial format ([`TRIAL_FORMAT`] when this program queued it).
    pub format: i64,
}

/// A stored curve of a trial.
#[derive(Clone, Debug, FromRow, Serialize)]
pub struct CurveRow {
    /// Trial.
    pub trial_id: i64,
    /// Curve name (experiment).
    pub name: String,
    /// Column names, JSON array.
    pub columns: String,
    /// Rows, JSON array of arrays.
    pub rows_json: String,
}

/// A study in the list of `demcal history`.
#[derive(Clone, Debug, FromRow, Serialize)]
pub struct StudySummary {
    /// Name.
    pub name: String,
    /// Status.
    #[sqlx(try_from = "String")]
    pub status: StudyStatus,
    /// Target path.
    pub target_path: String,
    /// Trials stored.
    pub trials: i64,
    /// Lowest cost of a finished trial.
    pub best_cost: Option<f64>,
    /// Creation time.
    pub created_at: String,
}

/// The process that holds a study.
#[derive(Clone, Debug, PartialEq)]
pub struct Holder {
    /// `host:pid`.
    pub owner: String,
    /// Seconds since it last renewed its claim.
    pub seen_s_ago: f64,
}

/// What a finished trial stores.
#[derive(Clone, Debug)]
pub struct Finished<'a> {
    /// Metrics JSON.
    pub metrics_json: &'a str,
    /// Residuals JSON.
    pub residuals_json: &'a str,
    /// Cost.
    pub cost: f64,
    /// Wall time, s.
    pub seconds: f64,
    /// Curves: name, columns JSON, rows JSON.
    pub curves: Vec<(String, String, String)>,
}

/// A new study.
#[derive(Clone, Debug)]
pub struct NewStudy<'a> {
    /// Name.
    pub name: &'a str,
    /// Target path.
    pub target_path: &'a str,
    /// Target JSON.
    pub target_json: &'a str,
    /// Resolved study JSON.
    pub config_json: &'a str,
    /// Hash.
    pub config_hash: &'a str,
    /// Optimiser name.
    pub optimiser: &'a str,
}

#[cfg(test)]
impl NewStudy<'static> {
    /// A study row for tests of the store and of what runs on it.
    pub(crate) const EXAMPLE: NewStudy<'static> = NewStudy {
        name: "s",
        target_path: "t.json",
        target_json: "{}",
        config_json: "{}",
        config_hash: "h",
        optimiser: "gauss-newton",
    };
}

/// A trial a worker took from the queue.
#[derive(Clone, Debug, FromRow)]
pub struct QueuedTrial {
    /// Trial id.
    pub id: i64,
    /// Its study.
    pub study_id: i64,
    /// Order within the study.
    pub sequence: i64,
    /// Study hash it was queued under.
    pub config_hash: String,
    /// Parameters in physical units, JSON object name → value.
    pub params_json: String,
    /// Bit pattern of the parameter vector (hex).
    pub params_key: String,
    /// Its trial format.
    pub format: i64,
    /// How many times it was taken, this time included.
    pub attempts: i64,
}
