//! The trial store: studies, trials and curves in SQLite through sqlx (runtime queries, so
//! it builds without a database). WAL and a busy timeout let `history` read while a study
//! writes; every state change is one `BEGIN IMMEDIATE` transaction. The claim/finish
//! protocol lives here, not in the orchestrator, so that workers elsewhere could share one
//! database later.

use serde::{Deserialize, Serialize};
use sqlx::sqlite::{SqliteConnectOptions, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{FromRow, Row, SqlitePool};
use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, Instant};

static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// How long a connection waits for another one's lock before giving up.
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// SQLITE_BUSY in any of its extended forms (recovery, snapshot, timeout).
fn is_busy(e: &sqlx::Error) -> bool {
    e.as_database_error()
        .and_then(|d| d.code())
        .and_then(|code| code.parse::<i32>().ok())
        .is_some_and(|code| code & 0xff == 5)
}

/// A store error, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {source}")]
pub struct StoreError {
    what: String,
    #[source]
    source: sqlx::Error,
}

fn ctx(what: impl Into<String>) -> impl FnOnce(sqlx::Error) -> StoreError {
    let what = what.into();
    move |source| StoreError { what, source }
}

/// The database of studies and trials.
#[derive(Clone, Debug)]
pub struct Store {
    pool: SqlitePool,
}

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
    pub status: StudyStatus,
    /// Why it ended.
    pub stop_reason: Option<String>,
    /// Creation time (UTC, RFC 3339).
    pub created_at: String,
    /// Last change (UTC, RFC 3339).
    pub updated_at: String,
}

/// Where a study stands (the `studies.status` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase")]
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

/// Where a trial stands (the `trials.status` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase")]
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

/// This process as a study owner: `host:pid`.
pub fn this_process() -> String {
    format!("{}:{}", host_name(), std::process::id())
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

/// Whether the holder `host:pid` still runs: on this host, whether its process exists (a
/// killed study is taken over at once); elsewhere, whether it renewed its claim within
/// `stale_after_s` seconds.
fn holder_alive(owner: &str, seen_s_ago: f64, stale_after_s: f64) -> bool {
    let recent = seen_s_ago < stale_after_s;
    match owner.rsplit_once(':') {
        Some((host, pid)) if host == host_name() && Path::new("/proc/self").exists() => pid
            .parse::<u32>()
            .is_ok_and(|p| Path::new(&format!("/proc/{p}")).exists()),
        _ => recent,
    }
}

fn unix_seconds() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The current time, UTC, RFC 3339 with seconds.
pub fn now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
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

impl Store {
    /// Open (creating if needed) the database file and apply the migrations.
    pub async fn open(path: &Path) -> Result<Self, StoreError> {
        let opts = SqliteConnectOptions::from_str("sqlite:")
            .map_err(ctx("database options"))?
            .filename(path)
            .create_if_missing(true)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(BUSY_TIMEOUT)
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(opts)
            .await
            .map_err(ctx(format!("opening {}", path.display())))?;
        Self::use_wal(&pool)
            .await
            .map_err(ctx(format!("setting WAL mode on {}", path.display())))?;
        Self::migrate(&pool)
            .await
            .map_err(ctx(format!("migrating {}", path.display())))?;
        Ok(Self { pool })
    }

    /// Put the database in WAL mode, so that readers never wait for the study's writes. The
    /// mode is stored in the file, so this changes something only for a new file; the switch
    /// needs an exclusive lock that SQLite's busy timeout does not wait for, so a switch
    /// that finds another process in the file is retried here until the busy timeout.
    async fn use_wal(pool: &SqlitePool) -> Result<(), sqlx::Error> {
        let deadline = Instant::now() + BUSY_TIMEOUT;
        loop {
            match sqlx::query_scalar::<_, String>("PRAGMA journal_mode = WAL")
                .fetch_one(pool)
                .await
            {
                Ok(mode) if mode.eq_ignore_ascii_case("wal") => return Ok(()),
                Ok(mode) => {
                    return Err(sqlx::Error::Configuration(
                        format!("the journal mode stays {mode}").into(),
                    ))
                }
                Err(e) if is_busy(&e) && Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(20)).await
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Apply the pending migrations under one write lock. The SQLite migrator takes no lock
    /// of its own, so two processes opening a new database at once (a study and a `history`
    /// query) would both find migration 1 missing and the second would fail on the existing
    /// tables; `BEGIN IMMEDIATE` makes the check and the apply one step. Migrations run as
    /// savepoints inside that transaction.
    async fn migrate(pool: &SqlitePool) -> Result<(), sqlx::Error> {
        if Self::is_migrated(pool).await? {
            return Ok(());
        }
        let mut tx = pool.begin_with("BEGIN IMMEDIATE").await?;
        MIGRATOR.run(&mut *tx).await?;
        tx.commit().await
    }

    /// True when exactly this program's migrations are applied, checksums included: then
    /// opening takes no write lock (a `history` query does not queue behind the study's
    /// writes). Anything else, a newer database included, goes to the migrator, which applies
    /// or reports.
    async fn is_migrated(pool: &SqlitePool) -> Result<bool, sqlx::Error> {
        let has_table: i64 = sqlx::query_scalar(
            "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = '_sqlx_migrations'",
        )
        .fetch_one(pool)
        .await?;
        if has_table == 0 {
            return Ok(false);
        }
        let applied: Vec<(i64, Vec<u8>)> = sqlx::query_as(
            "SELECT version, checksum FROM _sqlx_migrations WHERE success = TRUE ORDER BY version",
        )
        .fetch_all(pool)
        .await?;
        Ok(applied.len() == MIGRATOR.iter().count()
            && MIGRATOR
                .iter()
                .zip(&applied)
                .all(|(m, (version, checksum))| m.version == *version && *m.checksum == **checksum))
    }

    /// Open an existing database for reading; a missing file is an error, not a new database.
    pub async fn open_existing(path: &Path) -> Result<Self, StoreError> {
        if !path.exists() {
            return Err(StoreError {
                what: format!("{}", path.display()),
                source: sqlx::Error::Configuration("no such database file".into()),
            });
        }
        Self::open(path).await
    }

    /// Find a study by name.
    pub async fn study(&self, name: &str) -> Result<Option<StudyRow>, StoreError> {
        sqlx::query_as::<_, StudyRow>("SELECT * FROM studies WHERE name = ?")
            .bind(name)
            .fetch_optional(&self.pool)
            .await
            .map_err(ctx(format!("reading study {name}")))
    }

    /// Create a study.
    pub async fn create_study(&self, s: &NewStudy<'_>) -> Result<StudyRow, StoreError> {
        let t = now();
        sqlx::query(
            "INSERT INTO studies (name, target_path, target_json, config_json, config_hash, \
             program_version, optimiser, status, created_at, updated_at) \
             VALUES (?, ?, ?, ?, ?, ?, ?, 'running', ?, ?)",
        )
        .bind(s.name)
        .bind(s.target_path)
        .bind(s.target_json)
        .bind(s.config_json)
        .bind(s.config_hash)
        .bind(env!("CARGO_PKG_VERSION"))
        .bind(s.optimiser)
        .bind(&t)
        .bind(&t)
        .execute(&self.pool)
        .await
        .map_err(ctx(format!("creating study {}", s.name)))?;
        Ok(self.study(s.name).await?.expect("just inserted"))
    }

    /// Replace a study's configuration (resuming with a changed config on request).
    pub async fn replace_config(
        &self,
        id: i64,
        config_json: &str,
        config_hash: &str,
        target_json: &str,
    ) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE studies SET config_json = ?, config_hash = ?, target_json = ?, \
             updated_at = ? WHERE id = ?",
        )
        .bind(config_json)
        .bind(config_hash)
        .bind(target_json)
        .bind(now())
        .bind(id)
        .execute(&self.pool)
        .await
        .map_err(ctx("updating the study config"))?;
        Ok(())
    }

    /// Claim study `id` for `owner` (`host:pid`, see [`this_process`]): None when it is
    /// now `owner`'s, else the process that holds it. A holder on this host holds it while
    /// its process lives; one on another host while it has said so within
    /// `stale_after_s` seconds ([`Store::keep_claim`]).
    pub async fn claim_study(
        &self,
        id: i64,
        owner: &str,
        stale_after_s: f64,
    ) -> Result<Option<Holder>, StoreError> {
        let (held_by, seen): (Option<String>, Option<f64>) =
            sqlx::query_as("SELECT owner, owner_seen_s FROM studies WHERE id = ?")
                .bind(id)
                .fetch_one(&self.pool)
                .await
                .map_err(ctx("reading the study's owner"))?;
        let now = unix_seconds();
        if let Some(other) = &held_by {
            let seen_s_ago = now - seen.unwrap_or(f64::NEG_INFINITY);
            if other != owner && holder_alive(other, seen_s_ago, stale_after_s) {
                return Ok(Some(Holder {
                    owner: other.clone(),
                    seen_s_ago,
                }));
            }
        }
        // Compare and set: of two processes taking the same free claim, one wins.
        let taken = sqlx::query(
            "UPDATE studies SET owner = ?, owner_seen_s = ? WHERE id = ? AND owner IS ?",
        )
        .bind(owner)
        .bind(now)
        .bind(id)
        .bind(&held_by)
        .execute(&self.pool)
        .await
        .map_err(ctx("claiming the study"))?;
        if taken.rows_affected() == 1 {
            return Ok(None);
        }
        Box::pin(self.claim_study(id, owner, stale_after_s)).await
    }

    /// Say that `owner` still runs study `id`.
    pub async fn keep_claim(&self, id: i64, owner: &str) -> Result<(), StoreError> {
        sqlx::query("UPDATE studies SET owner_seen_s = ? WHERE id = ? AND owner = ?")
            .bind(unix_seconds())
            .bind(id)
            .bind(owner)
            .execute(&self.pool)
            .await
            .map_err(ctx("renewing the study's claim"))?;
        Ok(())
    }

    /// Give up `owner`'s claim on study `id` (nothing if another holds it).
    pub async fn release_study(&self, id: i64, owner: &str) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE studies SET owner = NULL, owner_seen_s = NULL WHERE id = ? AND owner = ?",
        )
        .bind(id)
        .bind(owner)
        .execute(&self.pool)
        .await
        .map_err(ctx("releasing the study"))?;
        Ok(())
    }

    /// Set a study's status.
    pub async fn set_status(
        &self,
        id: i64,
        status: StudyStatus,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        sqlx::query("UPDATE studies SET status = ?, stop_reason = ?, updated_at = ? WHERE id = ?")
            .bind(status)
            .bind(reason)
            .bind(now())
            .bind(id)
            .execute(&self.pool)
            .await
            .map_err(ctx("updating the study status"))?;
        Ok(())
    }

    /// The trial of a study with exactly these parameters under this hash.
    pub async fn find_trial(
        &self,
        study_id: i64,
        config_hash: &str,
        params_key: &str,
    ) -> Result<Option<TrialRow>, StoreError> {
        sqlx::query_as::<_, TrialRow>(
            "SELECT * FROM trials WHERE study_id = ? AND config_hash = ? AND params_key = ?",
        )
        .bind(study_id)
        .bind(config_hash)
        .bind(params_key)
        .fetch_optional(&self.pool)
        .await
        .map_err(ctx("looking up a trial"))
    }

    #[allow(clippy::too_many_arguments)]
    /// Claim a trial for running: insert it as running, or mark a pending/running one left
    /// by an interrupted process as running again. Returns its id and sequence number.
    pub async fn claim_trial(
        &self,
        study_id: i64,
        config_hash: &str,
        params_key: &str,
        params_json: &str,
        iteration: i64,
        role: TrialRole,
        worker: i64,
    ) -> Result<(i64, i64), StoreError> {
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(ctx("claiming a trial"))?;
        let existing = sqlx::query(
            "SELECT id, sequence FROM trials WHERE study_id = ? AND config_hash = ? \
             AND params_key = ?",
        )
        .bind(study_id)
        .bind(config_hash)
        .bind(params_key)
        .fetch_optional(&mut *tx)
        .await
        .map_err(ctx("claiming a trial"))?;
        let t = now();
        let (id, sequence) = match existing {
            Some(row) => {
                let id: i64 = row.get(0);
                sqlx::query(
                    "UPDATE trials SET status = 'running', worker = ?, started_at = ?, \
                     error = NULL WHERE id = ?",
                )
                .bind(worker)
                .bind(&t)
                .bind(id)
                .execute(&mut *tx)
                .await
                .map_err(ctx("claiming a trial"))?;
                (id, row.get(1))
            }
            None => {
                let sequence: i64 = sqlx::query_scalar(
                    "SELECT COALESCE(MAX(sequence), 0) + 1 FROM trials WHERE study_id = ?",
                )
                .bind(study_id)
                .fetch_one(&mut *tx)
                .await
                .map_err(ctx("claiming a trial"))?;
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO trials (study_id, sequence, iteration, role, params_json, \
                     params_key, config_hash, status, worker, started_at) \
                     VALUES (?, ?, ?, ?, ?, ?, ?, 'running', ?, ?) RETURNING id",
                )
                .bind(study_id)
                .bind(sequence)
                .bind(iteration)
                .bind(role.to_string())
                .bind(params_json)
                .bind(params_key)
                .bind(config_hash)
                .bind(worker)
                .bind(&t)
                .fetch_one(&mut *tx)
                .await
                .map_err(ctx("claiming a trial"))?;
                (id, sequence)
            }
        };
        tx.commit().await.map_err(ctx("claiming a trial"))?;
        Ok((id, sequence))
    }

    /// Store a finished trial with its curves, in one transaction.
    pub async fn finish_trial(&self, id: i64, f: &Finished<'_>) -> Result<(), StoreError> {
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(ctx("storing a trial"))?;
        sqlx::query(
            "UPDATE trials SET status = 'done', metrics_json = ?, residuals_json = ?, cost = ?, \
             finished_at = ?, seconds = ?, error = NULL WHERE id = ?",
        )
        .bind(f.metrics_json)
        .bind(f.residuals_json)
        .bind(f.cost)
        .bind(now())
        .bind(f.seconds)
        .bind(id)
        .execute(&mut *tx)
        .await
        .map_err(ctx("storing a trial"))?;
        for (name, columns, rows) in &f.curves {
            sqlx::query(
                "INSERT OR REPLACE INTO curves (trial_id, name, columns, rows_json) \
                 VALUES (?, ?, ?, ?)",
            )
            .bind(id)
            .bind(name)
            .bind(columns)
            .bind(rows)
            .execute(&mut *tx)
            .await
            .map_err(ctx("storing a curve"))?;
        }
        tx.commit().await.map_err(ctx("storing a trial"))
    }

    /// Store a failed trial with the reason.
    pub async fn fail_trial(&self, id: i64, error: &str, seconds: f64) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE trials SET status = 'failed', error = ?, finished_at = ?, seconds = ? \
             WHERE id = ?",
        )
        .bind(error)
        .bind(now())
        .bind(seconds)
        .bind(id)
        .execute(&self.pool)
        .await
        .map_err(ctx("storing a failed trial"))?;
        Ok(())
    }

    /// Every study with its trial count and best cost, newest first.
    pub async fn studies(&self) -> Result<Vec<StudySummary>, StoreError> {
        sqlx::query_as::<_, StudySummary>(
            "SELECT s.name, s.status, s.target_path, COUNT(t.id) AS trials, \
             MIN(CASE WHEN t.status = 'done' THEN t.cost END) AS best_cost, s.created_at \
             FROM studies s LEFT JOIN trials t ON t.study_id = s.id \
             GROUP BY s.id ORDER BY s.id DESC",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(ctx("listing studies"))
    }

    /// The trials of a study in sequence order.
    pub async fn trials(&self, study_id: i64) -> Result<Vec<TrialRow>, StoreError> {
        sqlx::query_as::<_, TrialRow>("SELECT * FROM trials WHERE study_id = ? ORDER BY sequence")
            .bind(study_id)
            .fetch_all(&self.pool)
            .await
            .map_err(ctx("listing trials"))
    }

    /// One trial.
    pub async fn trial(&self, id: i64) -> Result<Option<TrialRow>, StoreError> {
        sqlx::query_as::<_, TrialRow>("SELECT * FROM trials WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await
            .map_err(ctx(format!("reading trial {id}")))
    }

    /// The curves of a trial.
    pub async fn curves(&self, trial_id: i64) -> Result<Vec<CurveRow>, StoreError> {
        sqlx::query_as::<_, CurveRow>("SELECT * FROM curves WHERE trial_id = ? ORDER BY name")
            .bind(trial_id)
            .fetch_all(&self.pool)
            .await
            .map_err(ctx("reading curves"))
    }

    /// Close the pool (checkpoints the WAL).
    pub async fn close(self) {
        self.pool.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trial_roles_round_trip_through_their_stored_text() {
        for role in [
            TrialRole::Start,
            TrialRole::Step,
            TrialRole::Jacobian(3),
            TrialRole::SimplexVertex(0),
            TrialRole::Simplex,
        ] {
            assert_eq!(role.to_string().parse::<TrialRole>(), Ok(role));
        }
        assert_eq!(TrialRole::Jacobian(2).to_string(), "jacobian:2");
        assert!("jacobian:x".parse::<TrialRole>().is_err());
        assert!("restart".parse::<TrialRole>().is_err());
    }

    #[test]
    fn statuses_are_stored_in_lower_case() {
        assert_eq!(serde_json::to_value(TrialStatus::Done).unwrap(), "done");
        assert_eq!(serde_json::to_value(StudyStatus::Failed).unwrap(), "failed");
        assert!(TrialStatus::Failed.is_finished() && !TrialStatus::Running.is_finished());
    }

    #[tokio::test]
    async fn a_trial_is_claimed_finished_and_read_back_with_typed_status_and_role() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("t.sqlite")).await.unwrap();
        let study = store.create_study(&NewStudy::EXAMPLE).await.unwrap();
        assert_eq!(study.status, StudyStatus::Running);
        let (id, sequence) = store
            .claim_trial(study.id, "h", "k", "{}", 2, TrialRole::Jacobian(1), 1)
            .await
            .unwrap();
        assert_eq!(sequence, 1);
        let running = store.find_trial(study.id, "h", "k").await.unwrap().unwrap();
        assert_eq!(
            (running.status, running.role),
            (TrialStatus::Running, TrialRole::Jacobian(1))
        );
        store.fail_trial(id, "diverged", 0.5).await.unwrap();
        let failed = store.find_trial(study.id, "h", "k").await.unwrap().unwrap();
        assert_eq!(failed.status, TrialStatus::Failed);
        assert_eq!(failed.error.as_deref(), Some("diverged"));
        store
            .set_status(study.id, StudyStatus::Done, Some("trial budget spent"))
            .await
            .unwrap();
        let row = store.study("s").await.unwrap().unwrap();
        assert_eq!(row.status, StudyStatus::Done);
        store.close().await;
    }

    #[tokio::test]
    async fn a_study_is_held_by_one_live_process_at_a_time() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("t.sqlite")).await.unwrap();
        let study = store.create_study(&NewStudy::EXAMPLE).await.unwrap();
        let me = this_process();
        assert_eq!(store.claim_study(study.id, &me, 60.0).await.unwrap(), None);
        // A second process on another host is refused while the claim is fresh...
        let held = store
            .claim_study(study.id, "elsewhere:7", 60.0)
            .await
            .unwrap();
        assert_eq!(held.map(|h| h.owner), Some(me.clone()));
        // ...and so is one on this host while this process lives, however old the claim.
        let here = format!("{}:1", host_name());
        assert!(store
            .claim_study(study.id, &here, 0.0)
            .await
            .unwrap()
            .is_some());
        // Claiming again is renewing; releasing frees it.
        assert_eq!(store.claim_study(study.id, &me, 60.0).await.unwrap(), None);
        store.release_study(study.id, &me).await.unwrap();
        assert_eq!(
            store
                .claim_study(study.id, "elsewhere:7", 60.0)
                .await
                .unwrap(),
            None
        );
        // A holder elsewhere that stopped renewing is taken over; so is a dead one here.
        assert_eq!(store.claim_study(study.id, &me, 0.0).await.unwrap(), None);
        let dead = format!("{}:{}", host_name(), u32::MAX);
        store.release_study(study.id, &me).await.unwrap();
        assert_eq!(
            store.claim_study(study.id, &dead, 60.0).await.unwrap(),
            None
        );
        assert_eq!(store.claim_study(study.id, &me, 60.0).await.unwrap(), None);
    }
}
