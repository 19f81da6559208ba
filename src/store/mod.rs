//! The trial store: studies, trials and curves, in an SQLite file (one machine) or a
//! PostgreSQL database (several), through sqlx with runtime queries, so that it builds
//! without a database. Every query is written once, with `$N` placeholders that both
//! drivers take; what differs between the two (how a transaction takes its lock, the
//! database's clock, row locks) is a `Dialect`.
//!
//! On SQLite, WAL and a busy timeout let `history` read while a study writes, and every
//! state change is one `BEGIN IMMEDIATE` transaction. On PostgreSQL a trial insert locks its
//! study's row, and workers take queued trials with `FOR UPDATE SKIP LOCKED`. The claim,
//! lease and finish protocol lives here, not in the orchestrator or the workers.

mod location;

pub use location::{Location, DATABASE_URL_VAR, DEFAULT_FILE};
use serde::{Deserialize, Serialize};
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{FromRow, PgPool, Row, SqlitePool};
use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, Instant};

static SQLITE_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");
static POSTGRES_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// The trial format this program writes and understands: a worker refuses (marks failed)
/// a queued trial of a newer one instead of misreading it.
pub const TRIAL_FORMAT: i64 = 1;

/// How long opening a server database waits for a connection.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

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
    unusable: bool,
}

impl StoreError {
    /// Whether the database itself cannot be used as given (unreachable, refused the
    /// login, of another program, migrated by a newer demcal): bad input, not a failure of
    /// the run.
    pub fn is_unusable(&self) -> bool {
        self.unusable
    }
}

fn ctx(what: impl Into<String>) -> impl FnOnce(sqlx::Error) -> StoreError {
    let what = what.into();
    move |source| StoreError {
        what,
        source,
        unusable: false,
    }
}

fn unusable(what: impl Into<String>) -> impl FnOnce(sqlx::Error) -> StoreError {
    let what = what.into();
    move |source| StoreError {
        what,
        source,
        unusable: true,
    }
}

/// What the SQL of the two backends does differently.
struct Dialect {
    /// The statement that opens a writing transaction.
    begin: &'static str,
    /// The database's clock, Unix seconds (leases are compared on one clock, not on each
    /// worker's).
    now_s: &'static str,
    /// Appended to a `SELECT` of a study row inside a transaction: lock it until commit.
    lock_row: &'static str,
    /// Appended to the queue's `SELECT`: lock the trial row taken, skip those others hold.
    skip_locked: &'static str,
    /// Counts the tables of the current schema, `_sqlx_migrations` excluded.
    count_tables: &'static str,
    /// Counts `_sqlx_migrations` tables (0 or 1).
    has_migrations: &'static str,
}

const SQLITE: Dialect = Dialect {
    // Takes the write lock at once: a read-then-write transaction cannot deadlock.
    begin: "BEGIN IMMEDIATE",
    now_s: "((julianday('now') - 2440587.5) * 86400.0)",
    lock_row: "",
    skip_locked: "",
    count_tables: "SELECT count(*) FROM sqlite_master WHERE type = 'table' \
                   AND name NOT LIKE 'sqlite_%' AND name <> '_sqlx_migrations'",
    has_migrations: "SELECT count(*) FROM sqlite_master WHERE type = 'table' \
                     AND name = '_sqlx_migrations'",
};

const POSTGRES: Dialect = Dialect {
    begin: "BEGIN",
    now_s: "(extract(epoch FROM clock_timestamp())::double precision)",
    lock_row: " FOR UPDATE",
    skip_locked: " FOR UPDATE OF t SKIP LOCKED",
    count_tables: "SELECT count(*) FROM information_schema.tables \
                   WHERE table_schema = current_schema() AND table_name <> '_sqlx_migrations'",
    has_migrations: "SELECT count(*) FROM information_schema.tables \
                     WHERE table_schema = current_schema() AND table_name = '_sqlx_migrations'",
};

#[derive(Clone, Debug)]
enum Pool {
    Sqlite(SqlitePool),
    Postgres(PgPool),
}

/// Run `$body` with `$pool` the backend's pool and `$d` its [`Dialect`]: the same query
/// text, compiled once per driver.
macro_rules! on_pool {
    ($store:expr, |$pool:ident, $d:ident| $body:expr) => {
        match &$store.pool {
            Pool::Sqlite($pool) => {
                let $d = &SQLITE;
                let _ = $d;
                $body
            }
            Pool::Postgres($pool) => {
                let $d = &POSTGRES;
                let _ = $d;
                $body
            }
        }
    };
}

/// The database of studies and trials.
#[derive(Clone, Debug)]
pub struct Store {
    pool: Pool,
    location: Location,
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

impl Store {
    /// Open (creating if needed) the database and apply the migrations: an SQLite file is
    /// created if missing; a server database must exist, empty or made by demcal.
    pub async fn open(location: &Location) -> Result<Self, StoreError> {
        Self::open_with(location, 4).await
    }

    /// [`Store::open`] with at most `connections` connections to a server database (a
    /// worker needs two: its queue and its lease renewals; a server's own limit, 100 by
    /// default on PostgreSQL, bounds the sum over all processes).
    pub async fn open_with(location: &Location, connections: u32) -> Result<Self, StoreError> {
        let store = Self::connect(location, connections).await?;
        store.prepare().await?;
        Ok(store)
    }

    /// Connect, checking nothing and creating nothing but a missing SQLite file.
    async fn connect(location: &Location, connections: u32) -> Result<Self, StoreError> {
        let shown = location.to_string();
        let pool = match location {
            Location::File(path) => {
                let opts = SqliteConnectOptions::from_str("sqlite:")
                    .map_err(unusable("database options"))?
                    .filename(path)
                    .create_if_missing(true)
                    .synchronous(SqliteSynchronous::Normal)
                    .busy_timeout(BUSY_TIMEOUT)
                    .foreign_keys(true);
                let pool = SqlitePoolOptions::new()
                    .max_connections(4)
                    .connect_with(opts)
                    .await
                    .map_err(unusable(format!("opening {shown}")))?;
                Pool::Sqlite(pool)
            }
            Location::Postgres { url, .. } => {
                Pool::Postgres(pg_pool(url, location, connections.max(1)).await?)
            }
        };
        Ok(Self {
            pool,
            location: location.clone(),
        })
    }

    /// Refuse another program's database, put an SQLite file in WAL mode and apply the
    /// pending migrations.
    async fn prepare(&self) -> Result<(), StoreError> {
        let shown = self.location.to_string();
        // Before WAL mode is set: switching it writes to the file.
        self.refuse_foreign()
            .await
            .map_err(unusable(format!("migrating {shown}")))?;
        if let Pool::Sqlite(pool) = &self.pool {
            Self::use_wal(pool)
                .await
                .map_err(unusable(format!("setting WAL mode on {shown}")))?;
        }
        self.migrate()
            .await
            .map_err(unusable(format!("migrating {shown}")))
    }

    /// Where this store lives.
    pub fn location(&self) -> &Location {
        &self.location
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

    /// Apply the pending migrations under one lock. The SQLite migrator takes no lock of its
    /// own, so two processes opening a new database at once (a study and a `history` query)
    /// would both find migration 1 missing and the second would fail on the existing
    /// tables; `BEGIN IMMEDIATE` makes the check and the apply one step, the migrations
    /// running as savepoints inside it. The PostgreSQL migrator holds an advisory lock.
    /// A database with tables but no migration record belongs to another program: refused,
    /// not written to.
    async fn migrate(&self) -> Result<(), sqlx::Error> {
        if self.is_migrated().await? {
            return Ok(());
        }
        match &self.pool {
            Pool::Sqlite(pool) => {
                let mut tx = pool.begin_with(SQLITE.begin).await?;
                SQLITE_MIGRATOR.run(&mut *tx).await?;
                tx.commit().await
            }
            Pool::Postgres(pool) => POSTGRES_MIGRATOR.run(pool).await.map_err(Into::into),
        }
    }

    /// Refuse a database with tables but no migration record: another program's.
    async fn refuse_foreign(&self) -> Result<(), sqlx::Error> {
        // One statement, one snapshot: read apart, a migration committed in between would
        // show tables without their migration record.
        let (has, tables): (i64, i64) = on_pool!(self, |pool, d| {
            let both = format!("SELECT ({}), ({})", d.has_migrations, d.count_tables);
            sqlx::query_as(&both).fetch_one(pool).await?
        });
        if has == 0 && tables > 0 {
            return Err(sqlx::Error::Configuration(
                format!(
                    "the database holds {tables} table(s) of another program and no demcal \
                     tables; name an empty database or a demcal one"
                )
                .into(),
            ));
        }
        Ok(())
    }

    fn migrator(&self) -> &'static sqlx::migrate::Migrator {
        match self.pool {
            Pool::Sqlite(_) => &SQLITE_MIGRATOR,
            Pool::Postgres(_) => &POSTGRES_MIGRATOR,
        }
    }

    /// True when exactly this program's migrations are applied, checksums included: then
    /// opening takes no write lock (a `history` query does not queue behind the study's
    /// writes). Anything else, a newer database included, goes to the migrator, which applies
    /// or reports.
    async fn is_migrated(&self) -> Result<bool, sqlx::Error> {
        let migrator = self.migrator();
        let applied: Option<Vec<(i64, Vec<u8>)>> = on_pool!(self, |pool, d| {
            let has: i64 = sqlx::query_scalar(d.has_migrations).fetch_one(pool).await?;
            if has == 0 {
                None
            } else {
                Some(
                    sqlx::query_as(
                        "SELECT version, checksum FROM _sqlx_migrations WHERE success = TRUE \
                         ORDER BY version",
                    )
                    .fetch_all(pool)
                    .await?,
                )
            }
        });
        let Some(applied) = applied else {
            return Ok(false);
        };
        Ok(applied.len() == migrator.iter().count()
            && migrator
                .iter()
                .zip(&applied)
                .all(|(m, (version, checksum))| m.version == *version && *m.checksum == **checksum))
    }

    /// Open an existing database for reading: a missing file, or a server database without
    /// demcal's tables, is an error, not a new database.
    pub async fn open_existing(location: &Location) -> Result<Self, StoreError> {
        let missing = |why: &str| StoreError {
            what: location.to_string(),
            source: sqlx::Error::Configuration(why.to_string().into()),
            unusable: true,
        };
        match location {
            Location::File(path) if !path.exists() => Err(missing("no such database file")),
            Location::File(_) => Self::open(location).await,
            Location::Postgres { .. } => {
                // Reading must not create tables: only a database demcal made is opened.
                let store = Self::connect(location, 4).await?;
                let has: i64 = on_pool!(store, |pool, d| sqlx::query_scalar(d.has_migrations)
                    .fetch_one(pool)
                    .await
                    .map_err(unusable(format!("reading {location}")))?);
                if has == 0 {
                    // Another program's tables are named as such; an empty database is not
                    // demcal's either.
                    let foreign = store.refuse_foreign().await;
                    store.close().await;
                    foreign.map_err(unusable(format!("reading {location}")))?;
                    return Err(missing("no demcal tables in this database"));
                }
                store.prepare().await?;
                Ok(store)
            }
        }
    }

    /// Find a study by name.
    pub async fn study(&self, name: &str) -> Result<Option<StudyRow>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, StudyRow>(
            "SELECT * FROM studies WHERE name = $1"
        )
        .bind(name)
        .fetch_optional(pool)
        .await)
        .map_err(ctx(format!("reading study {name}")))
    }

    /// A study by id.
    pub async fn study_by_id(&self, id: i64) -> Result<Option<StudyRow>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, StudyRow>(
            "SELECT * FROM studies WHERE id = $1"
        )
        .bind(id)
        .fetch_optional(pool)
        .await)
        .map_err(ctx(format!("reading study {id}")))
    }

    /// Create a study claimed by `owner` (`host:pid`), or, when a study of that name exists
    /// already (another process made it a moment ago), return that one unchanged: the caller
    /// then claims it like any stored study, so of several processes starting one study at
    /// once one runs it and the others are told which process does.
    pub async fn create_study(
        &self,
        s: &NewStudy<'_>,
        owner: &str,
    ) -> Result<StudyRow, StoreError> {
        let t = now();
        on_pool!(self, |pool, d| sqlx::query(
            "INSERT INTO studies (name, target_path, target_json, config_json, config_hash, \
             program_version, optimiser, status, created_at, updated_at, owner, owner_seen_s) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, 'running', $8, $9, $10, $11) \
             ON CONFLICT (name) DO NOTHING",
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
        .bind(owner)
        .bind(unix_seconds())
        .execute(pool)
        .await
        .map(|_| ()))
        .map_err(ctx(format!("creating study {}", s.name)))?;
        // Studies are never deleted, so the row is there now, whoever made it.
        self.study(s.name)
            .await?
            .ok_or_else(|| ctx(format!("reading study {}", s.name))(sqlx::Error::RowNotFound))
    }

    /// Replace a study's configuration (resuming with a changed config on request).
    pub async fn replace_config(
        &self,
        id: i64,
        config_json: &str,
        config_hash: &str,
        target_json: &str,
    ) -> Result<(), StoreError> {
        on_pool!(self, |pool, d| sqlx::query(
            "UPDATE studies SET config_json = $1, config_hash = $2, target_json = $3, \
             updated_at = $4 WHERE id = $5",
        )
        .bind(config_json)
        .bind(config_hash)
        .bind(target_json)
        .bind(now())
        .bind(id)
        .execute(pool)
        .await
        .map(|_| ()))
        .map_err(ctx("updating the study config"))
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
        let (held_by, seen): (Option<String>, Option<f64>) = on_pool!(self, |pool, d| {
            sqlx::query_as("SELECT owner, owner_seen_s FROM studies WHERE id = $1")
                .bind(id)
                .fetch_one(pool)
                .await
        })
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
        let taken = on_pool!(self, |pool, d| sqlx::query(
            "UPDATE studies SET owner = $1, owner_seen_s = $2 WHERE id = $3 \
             AND owner IS NOT DISTINCT FROM $4",
        )
        .bind(owner)
        .bind(now)
        .bind(id)
        .bind(&held_by)
        .execute(pool)
        .await
        .map(|r| r.rows_affected()))
        .map_err(ctx("claiming the study"))?;
        if taken == 1 {
            return Ok(None);
        }
        Box::pin(self.claim_study(id, owner, stale_after_s)).await
    }

    /// Say that `owner` still runs study `id`.
    pub async fn keep_claim(&self, id: i64, owner: &str) -> Result<(), StoreError> {
        on_pool!(self, |pool, d| sqlx::query(
            "UPDATE studies SET owner_seen_s = $1 WHERE id = $2 AND owner = $3"
        )
        .bind(unix_seconds())
        .bind(id)
        .bind(owner)
        .execute(pool)
        .await
        .map(|_| ()))
        .map_err(ctx("renewing the study's claim"))
    }

    /// Give up `owner`'s claim on study `id` (nothing if another holds it).
    pub async fn release_study(&self, id: i64, owner: &str) -> Result<(), StoreError> {
        on_pool!(self, |pool, d| sqlx::query(
            "UPDATE studies SET owner = NULL, owner_seen_s = NULL WHERE id = $1 AND owner = $2",
        )
        .bind(id)
        .bind(owner)
        .execute(pool)
        .await
        .map(|_| ()))
        .map_err(ctx("releasing the study"))
    }

    /// Set a study's status.
    pub async fn set_status(
        &self,
        id: i64,
        status: StudyStatus,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        on_pool!(self, |pool, d| sqlx::query(
            "UPDATE studies SET status = $1, stop_reason = $2, updated_at = $3 WHERE id = $4"
        )
        .bind(status.as_str())
        .bind(reason)
        .bind(now())
        .bind(id)
        .execute(pool)
        .await
        .map(|_| ()))
        .map_err(ctx("updating the study status"))
    }

    /// The trial of a study with exactly these parameters under this hash.
    pub async fn find_trial(
        &self,
        study_id: i64,
        config_hash: &str,
        params_key: &str,
    ) -> Result<Option<TrialRow>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, TrialRow>(
            "SELECT * FROM trials WHERE study_id = $1 AND config_hash = $2 AND params_key = $3",
        )
        .bind(study_id)
        .bind(config_hash)
        .bind(params_key)
        .fetch_optional(pool)
        .await)
        .map_err(ctx("looking up a trial"))
    }

    #[allow(clippy::too_many_arguments)]
    /// Claim a trial for running in this process: insert it as running, or mark a
    /// pending/running one left by an interrupted process as running again. Returns its id
    /// and sequence number.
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
        let new = NewTrial {
            study_id,
            config_hash,
            params_key,
            params_json,
            iteration,
            role,
        };
        self.put_trial(&new, Some(worker))
            .await
            .map(|(id, sequence, _)| (id, sequence))
            .map_err(ctx("claiming a trial"))
    }

    #[allow(clippy::too_many_arguments)]
    /// Queue a trial for the workers of the queue (`demcal worker`, or this process's own):
    /// insert it as pending, or leave an existing one as it is, except that one left
    /// running by an interrupted in-process study (no lease) goes back to pending. Returns
    /// its id, sequence number and status.
    pub async fn enqueue_trial(
        &self,
        study_id: i64,
        config_hash: &str,
        params_key: &str,
        params_json: &str,
        iteration: i64,
        role: TrialRole,
    ) -> Result<(i64, i64, TrialStatus), StoreError> {
        let new = NewTrial {
            study_id,
            config_hash,
            params_key,
            params_json,
            iteration,
            role,
        };
        self.put_trial(&new, None)
            .await
            .map_err(ctx("queueing a trial"))
    }

    /// Insert or take over a trial, in one transaction that holds the study's row (so that
    /// two processes adding trials to one study number them without a gap or a clash).
    /// `worker`: run here now (status running); None: queue it (status pending).
    async fn put_trial(
        &self,
        t: &NewTrial<'_>,
        worker: Option<i64>,
    ) -> Result<(i64, i64, TrialStatus), sqlx::Error> {
        on_pool!(self, |pool, d| {
            let mut tx = pool.begin_with(d.begin).await?;
            let lock = format!("SELECT id FROM studies WHERE id = $1{}", d.lock_row);
            sqlx::query(&lock)
                .bind(t.study_id)
                .fetch_one(&mut *tx)
                .await?;
            let existing = sqlx::query(
                "SELECT id, sequence, status, lease_until_s FROM trials WHERE study_id = $1 \
                 AND config_hash = $2 AND params_key = $3",
            )
            .bind(t.study_id)
            .bind(t.config_hash)
            .bind(t.params_key)
            .fetch_optional(&mut *tx)
            .await?;
            let stamp = now();
            let out = match (existing, worker) {
                (Some(row), Some(worker)) => {
                    let id: i64 = row.get(0);
                    sqlx::query(
                        "UPDATE trials SET status = 'running', worker = $1, started_at = $2, \
                         error = NULL, claimed_by = NULL, lease_until_s = NULL WHERE id = $3",
                    )
                    .bind(worker)
                    .bind(&stamp)
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                    (id, row.get(1), TrialStatus::Running)
                }
                (Some(row), None) => {
                    let id: i64 = row.get(0);
                    let status: String = row.get(2);
                    let lease: Option<f64> = row.get(3);
                    let mut status =
                        TrialStatus::try_from(status).map_err(|e| sqlx::Error::Decode(e.into()))?;
                    if status == TrialStatus::Running && lease.is_none() {
                        sqlx::query("UPDATE trials SET status = 'pending' WHERE id = $1")
                            .bind(id)
                            .execute(&mut *tx)
                            .await?;
                        status = TrialStatus::Pending;
                    }
                    (id, row.get(1), status)
                }
                (None, _) => {
                    let sequence: i64 = sqlx::query_scalar(
                        "SELECT COALESCE(MAX(sequence), 0) + 1 FROM trials WHERE study_id = $1",
                    )
                    .bind(t.study_id)
                    .fetch_one(&mut *tx)
                    .await?;
                    let status = if worker.is_some() {
                        TrialStatus::Running
                    } else {
                        TrialStatus::Pending
                    };
                    let id: i64 = sqlx::query_scalar(
                        "INSERT INTO trials (study_id, sequence, iteration, role, params_json, \
                         params_key, config_hash, status, worker, started_at, format) \
                         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11) RETURNING id",
                    )
                    .bind(t.study_id)
                    .bind(sequence)
                    .bind(t.iteration)
                    .bind(t.role.to_string())
                    .bind(t.params_json)
                    .bind(t.params_key)
                    .bind(t.config_hash)
                    .bind(status.as_str())
                    .bind(worker)
                    .bind(worker.map(|_| stamp.clone()))
                    .bind(TRIAL_FORMAT)
                    .fetch_one(&mut *tx)
                    .await?;
                    (id, sequence, status)
                }
            };
            tx.commit().await?;
            Ok(out)
        })
    }

    /// Take the oldest queued trial of a running study (of study `only` if given), or one
    /// whose holder's lease ran out, for `worker` (`host:pid`), leased for `lease_s`
    /// seconds. None when there is nothing to run.
    pub async fn take_queued(
        &self,
        worker: &str,
        lease_s: f64,
        only: Option<i64>,
    ) -> Result<Option<QueuedTrial>, StoreError> {
        let filter = if only.is_some() {
            " AND t.study_id = $4"
        } else {
            ""
        };
        on_pool!(self, |pool, d| {
            let sql = format!(
                "UPDATE trials SET status = 'running', claimed_by = $1, \
                 lease_until_s = {now} + $2, attempts = attempts + 1, started_at = $3, \
                 error = NULL, worker = NULL \
                 WHERE id = (SELECT t.id FROM trials t JOIN studies s ON s.id = t.study_id \
                 WHERE s.status = 'running' AND (t.status = 'pending' OR (t.status = 'running' \
                 AND t.lease_until_s IS NOT NULL AND t.lease_until_s < {now})){filter} \
                 ORDER BY t.id LIMIT 1{skip}) \
                 RETURNING id, study_id, sequence, config_hash, params_json, params_key, format, \
                 attempts",
                now = d.now_s,
                skip = d.skip_locked,
            );
            let mut q = sqlx::query_as::<_, QueuedTrial>(&sql)
                .bind(worker)
                .bind(lease_s)
                .bind(now());
            if let Some(study) = only {
                q = q.bind(study);
            }
            q.fetch_optional(pool).await
        })
        .map_err(ctx("taking a queued trial"))
    }

    /// The running studies whose process renewed its claim within `alive_s` seconds (id,
    /// configuration hash), oldest first: what a worker will soon be asked to run. A study
    /// left `running` by a killed process is not among them.
    pub async fn live_studies(&self, alive_s: f64) -> Result<Vec<(i64, String)>, StoreError> {
        on_pool!(self, |pool, d| {
            let sql = format!(
                "SELECT id, config_hash FROM studies WHERE status = 'running' \
                 AND owner IS NOT NULL AND owner_seen_s > {} - $1 ORDER BY id",
                d.now_s
            );
            sqlx::query_as(&sql).bind(alive_s).fetch_all(pool).await
        })
        .map_err(ctx("listing running studies"))
    }

    /// Renew `worker`'s lease on trial `id` for `lease_s` seconds; false when it no longer
    /// holds it (its lease ran out and another worker took it, or it ended).
    pub async fn renew_lease(
        &self,
        id: i64,
        worker: &str,
        lease_s: f64,
    ) -> Result<bool, StoreError> {
        on_pool!(self, |pool, d| {
            let sql = format!(
                "UPDATE trials SET lease_until_s = {} + $1 WHERE id = $2 AND claimed_by = $3 \
                 AND status = 'running'",
                d.now_s
            );
            sqlx::query(&sql)
                .bind(lease_s)
                .bind(id)
                .bind(worker)
                .execute(pool)
                .await
                .map(|r| r.rows_affected() == 1)
        })
        .map_err(ctx("renewing a trial's lease"))
    }

    /// Give trial `id`, held by `worker`, back to the queue unfinished (the worker is asked
    /// to stop); false when it no longer holds it.
    pub async fn release_queued(&self, id: i64, worker: &str) -> Result<bool, StoreError> {
        on_pool!(self, |pool, d| sqlx::query(
            "UPDATE trials SET status = 'pending', claimed_by = NULL, lease_until_s = NULL, \
             started_at = NULL WHERE id = $1 AND claimed_by = $2 AND status = 'running'"
        )
        .bind(id)
        .bind(worker)
        .execute(pool)
        .await
        .map(|r| r.rows_affected() == 1))
        .map_err(ctx("giving a trial back to the queue"))
    }

    /// Store a finished trial with its curves, in one transaction.
    pub async fn finish_trial(&self, id: i64, f: &Finished<'_>) -> Result<(), StoreError> {
        self.finish(id, f, None).await.map(|_| ())
    }

    /// Store a finished trial that `worker` took from the queue; false (nothing stored)
    /// when it no longer holds it.
    pub async fn finish_queued(
        &self,
        id: i64,
        worker: &str,
        f: &Finished<'_>,
    ) -> Result<bool, StoreError> {
        self.finish(id, f, Some(worker)).await
    }

    async fn finish(
        &self,
        id: i64,
        f: &Finished<'_>,
        holder: Option<&str>,
    ) -> Result<bool, StoreError> {
        let held = if holder.is_some() {
            " AND status = 'running' AND claimed_by = $7"
        } else {
            ""
        };
        let sql = format!(
            "UPDATE trials SET status = 'done', metrics_json = $1, residuals_json = $2, \
             cost = $3, finished_at = $4, seconds = $5, error = NULL, lease_until_s = NULL \
             WHERE id = $6{held}"
        );
        let stored: Result<bool, sqlx::Error> = on_pool!(self, |pool, d| async {
            let mut tx = pool.begin_with(d.begin).await?;
            let mut q = sqlx::query(&sql)
                .bind(f.metrics_json)
                .bind(f.residuals_json)
                .bind(f.cost)
                .bind(now())
                .bind(f.seconds)
                .bind(id);
            if let Some(h) = holder {
                q = q.bind(h);
            }
            if q.execute(&mut *tx).await?.rows_affected() != 1 {
                tx.rollback().await?;
                return Ok(false);
            }
            for (name, columns, rows) in &f.curves {
                sqlx::query(
                    "INSERT INTO curves (trial_id, name, columns, rows_json) \
                     VALUES ($1, $2, $3, $4) ON CONFLICT (trial_id, name) DO UPDATE SET \
                     columns = excluded.columns, rows_json = excluded.rows_json",
                )
                .bind(id)
                .bind(name)
                .bind(columns)
                .bind(rows)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
            Ok(true)
        }
        .await);
        stored.map_err(ctx("storing a trial"))
    }

    /// Store a failed trial with the reason.
    pub async fn fail_trial(&self, id: i64, error: &str, seconds: f64) -> Result<(), StoreError> {
        self.fail(id, error, seconds, None).await.map(|_| ())
    }

    /// Store a failed trial that `worker` took from the queue; false when it no longer
    /// holds it.
    pub async fn fail_queued(
        &self,
        id: i64,
        worker: &str,
        error: &str,
        seconds: f64,
    ) -> Result<bool, StoreError> {
        self.fail(id, error, seconds, Some(worker)).await
    }

    async fn fail(
        &self,
        id: i64,
        error: &str,
        seconds: f64,
        holder: Option<&str>,
    ) -> Result<bool, StoreError> {
        let held = if holder.is_some() {
            " AND status = 'running' AND claimed_by = $5"
        } else {
            ""
        };
        let sql = format!(
            "UPDATE trials SET status = 'failed', error = $1, finished_at = $2, seconds = $3, \
             lease_until_s = NULL WHERE id = $4{held}"
        );
        on_pool!(self, |pool, d| {
            let mut q = sqlx::query(&sql)
                .bind(error)
                .bind(now())
                .bind(seconds)
                .bind(id);
            if let Some(h) = holder {
                q = q.bind(h);
            }
            q.execute(pool).await.map(|r| r.rows_affected() == 1)
        })
        .map_err(ctx("storing a failed trial"))
    }

    /// Every study with its trial count and best cost, newest first.
    pub async fn studies(&self) -> Result<Vec<StudySummary>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, StudySummary>(
            "SELECT s.name, s.status, s.target_path, COUNT(t.id) AS trials, \
             MIN(CASE WHEN t.status = 'done' THEN t.cost END) AS best_cost, s.created_at \
             FROM studies s LEFT JOIN trials t ON t.study_id = s.id \
             GROUP BY s.id ORDER BY s.id DESC",
        )
        .fetch_all(pool)
        .await)
        .map_err(ctx("listing studies"))
    }

    /// The trials of a study in sequence order.
    pub async fn trials(&self, study_id: i64) -> Result<Vec<TrialRow>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, TrialRow>(
            "SELECT * FROM trials WHERE study_id = $1 ORDER BY sequence"
        )
        .bind(study_id)
        .fetch_all(pool)
        .await)
        .map_err(ctx("listing trials"))
    }

    /// One trial.
    pub async fn trial(&self, id: i64) -> Result<Option<TrialRow>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, TrialRow>(
            "SELECT * FROM trials WHERE id = $1"
        )
        .bind(id)
        .fetch_optional(pool)
        .await)
        .map_err(ctx(format!("reading trial {id}")))
    }

    /// The curves of a trial.
    pub async fn curves(&self, trial_id: i64) -> Result<Vec<CurveRow>, StoreError> {
        on_pool!(self, |pool, d| sqlx::query_as::<_, CurveRow>(
            "SELECT * FROM curves WHERE trial_id = $1 ORDER BY name"
        )
        .bind(trial_id)
        .fetch_all(pool)
        .await)
        .map_err(ctx("reading curves"))
    }

    /// Mark a trial as written in trial format `format` (as a newer demcal would).
    #[cfg(test)]
    pub(crate) async fn set_trial_format(&self, id: i64, format: i64) {
        on_pool!(self, |pool, d| sqlx::query(
            "UPDATE trials SET format = $1 WHERE id = $2"
        )
        .bind(format)
        .bind(id)
        .execute(pool)
        .await
        .map(|_| ()))
        .expect("updates");
    }

    /// Close the pool (checkpoints an SQLite WAL).
    pub async fn close(self) {
        match self.pool {
            Pool::Sqlite(p) => p.close().await,
            Pool::Postgres(p) => p.close().await,
        }
    }
}

/// A trial to insert.
struct NewTrial<'a> {
    study_id: i64,
    config_hash: &'a str,
    params_key: &'a str,
    params_json: &'a str,
    iteration: i64,
    role: TrialRole,
}

/// A pool of at most `max` connections to the server database at `url`. One connection is
/// made first, on its own: the pool retries a refused connection until its timeout and then
/// reports only that it timed out, where the first attempt says why (refused, no such
/// database, wrong password).
async fn pg_pool(url: &str, location: &Location, max: u32) -> Result<PgPool, StoreError> {
    use sqlx::{ConnectOptions as _, Connection as _};
    let connecting = format!("connecting to {location}");
    let opts = PgConnectOptions::from_str(url)
        .map_err(|e| StoreError {
            what: connecting.clone(),
            // The parser's message may quote the URL, password and all.
            source: sqlx::Error::Configuration(redact(&e.to_string(), location).into()),
            unusable: true,
        })?
        .application_name("demcal");
    match tokio::time::timeout(CONNECT_TIMEOUT, opts.connect()).await {
        Err(_) => {
            return Err(StoreError {
                what: connecting,
                source: sqlx::Error::Configuration(
                    format!("no answer within {} s", CONNECT_TIMEOUT.as_secs()).into(),
                ),
                unusable: true,
            })
        }
        Ok(Err(e)) => return Err(unusable(connecting)(e)),
        Ok(Ok(first)) => {
            let _ = first.close().await;
        }
    }
    PgPoolOptions::new()
        .max_connections(max)
        .acquire_timeout(CONNECT_TIMEOUT)
        .connect_with(opts)
        .await
        .map_err(unusable(connecting))
}

/// `text` with the location's password, if any, replaced.
fn redact(text: &str, location: &Location) -> String {
    match location {
        Location::Postgres { url, shown } => {
            let password = url::Url::parse(url)
                .ok()
                .and_then(|u| u.password().map(str::to_string));
            let text = text.replace(url.as_str(), shown);
            match password {
                Some(p) if !p.is_empty() => text.replace(&p, "***"),
                _ => text,
            }
        }
        Location::File(_) => text.to_string(),
    }
}

#[cfg(test)]
pub(crate) mod tests {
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

    /// The stores to test: a new SQLite file always, and a new PostgreSQL database when
    /// `DEMCAL_TEST_POSTGRES_URL` names a server whose role may create databases (required
    /// when `DEMCAL_REQUIRE_POSTGRES=1`, as in CI).
    pub(crate) async fn test_locations(dir: &Path) -> Vec<Location> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let mut out = vec![Location::File(
            dir.join(format!("t{}.sqlite", NEXT.fetch_add(1, Ordering::Relaxed))),
        )];
        let Ok(admin) = std::env::var("DEMCAL_TEST_POSTGRES_URL") else {
            assert!(
                std::env::var("DEMCAL_REQUIRE_POSTGRES").as_deref() != Ok("1"),
                "DEMCAL_REQUIRE_POSTGRES=1 but DEMCAL_TEST_POSTGRES_URL is not set"
            );
            eprintln!("no DEMCAL_TEST_POSTGRES_URL: PostgreSQL not tested");
            return out;
        };
        let name = format!(
            "demcal_unit_{}_{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        );
        let pool = PgPool::connect(&admin)
            .await
            .expect("the test server answers");
        sqlx::query(&format!("CREATE DATABASE {name}"))
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
        let mut url = url::Url::parse(&admin).unwrap();
        url.set_path(&name);
        out.push(Location::parse(url.as_str()).unwrap());
        out
    }

    #[tokio::test]
    async fn a_trial_is_claimed_finished_and_read_back_with_typed_status_and_role() {
        let dir = tempfile::tempdir().unwrap();
        for location in test_locations(dir.path()).await {
            claimed_finished_and_read_back(&location).await;
        }
    }

    async fn claimed_finished_and_read_back(location: &Location) {
        let store = Store::open(location).await.unwrap();
        let study = store
            .create_study(&NewStudy::EXAMPLE, &crate::store::this_process())
            .await
            .unwrap();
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
        // A second trial gets the next sequence number; its curves are stored with it.
        let (id2, sequence2) = store
            .claim_trial(study.id, "h", "k2", "{}", 2, TrialRole::Step, 1)
            .await
            .unwrap();
        assert_eq!(sequence2, 2);
        let finished = Finished {
            metrics_json: "{}",
            residuals_json: "{}",
            cost: 0.25,
            seconds: 1.5,
            curves: vec![("tensile".into(), "[\"a\"]".into(), "[[1.0]]".into())],
        };
        store.finish_trial(id2, &finished).await.unwrap();
        store.finish_trial(id2, &finished).await.unwrap();
        assert_eq!(store.curves(id2).await.unwrap().len(), 1);
        let listed = store.studies().await.unwrap();
        assert_eq!((listed[0].trials, listed[0].best_cost), (2, Some(0.25)));
        store.close().await;
    }

    #[test]
    fn a_study_made_by_several_processes_at_once_is_one_study_held_by_its_maker() {
        let rt = || {
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap()
        };
        let dir = tempfile::tempdir().unwrap();
        for location in rt().block_on(test_locations(dir.path())) {
            // Five threads with a store and a runtime each, as five processes would have,
            // all making the study at once: none may fail (it was the raw UNIQUE
            // violation), and all get the same row.
            let start = std::sync::Arc::new(std::sync::Barrier::new(5));
            let makers: Vec<_> = (0..5)
                .map(|k| {
                    let (location, start) = (location.clone(), start.clone());
                    std::thread::spawn(move || {
                        rt().block_on(async {
                            let store = Store::open(&location).await.unwrap();
                            start.wait();
                            let owner = format!("maker:{k}");
                            let made = store.create_study(&NewStudy::EXAMPLE, &owner).await;
                            store.close().await;
                            made.map(|row| row.id).map_err(|e| e.to_string())
                        })
                    })
                })
                .collect();
            let ids: Vec<i64> = makers
                .into_iter()
                .map(|m| {
                    m.join()
                        .unwrap()
                        .expect("no process fails to make the study")
                })
                .collect();
            assert!(ids.iter().all(|id| *id == ids[0]), "{ids:?}");
            // The study is held by the one process that made it: the others are refused
            // with its name.
            rt().block_on(async {
                let store = Store::open(&location).await.unwrap();
                let holder = store
                    .claim_study(ids[0], "elsewhere:9", 60.0)
                    .await
                    .unwrap()
                    .expect("held by its maker");
                assert!(holder.owner.starts_with("maker:"), "{}", holder.owner);
                store.close().await;
            });
        }
    }

    #[tokio::test]
    async fn a_study_is_held_by_one_live_process_at_a_time() {
        let dir = tempfile::tempdir().unwrap();
        for location in test_locations(dir.path()).await {
            held_by_one_process(&location).await;
        }
    }

    async fn held_by_one_process(location: &Location) {
        let store = Store::open(location).await.unwrap();
        let study = store
            .create_study(&NewStudy::EXAMPLE, &crate::store::this_process())
            .await
            .unwrap();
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

    #[tokio::test]
    async fn queued_trials_go_to_one_worker_each_and_an_expired_lease_to_the_next() {
        let dir = tempfile::tempdir().unwrap();
        for location in test_locations(dir.path()).await {
            queue_and_leases(&location).await;
        }
    }

    async fn queue_and_leases(location: &Location) {
        let store = Store::open(location).await.unwrap();
        let study = store
            .create_study(&NewStudy::EXAMPLE, &crate::store::this_process())
            .await
            .unwrap();
        let (a, seq_a, status) = store
            .enqueue_trial(study.id, "h", "ka", "{}", 0, TrialRole::Start)
            .await
            .unwrap();
        assert_eq!((seq_a, status), (1, TrialStatus::Pending));
        // Queueing the same parameters again is the same trial, untouched.
        let again = store
            .enqueue_trial(study.id, "h", "ka", "{}", 0, TrialRole::Start)
            .await
            .unwrap();
        assert_eq!(again, (a, 1, TrialStatus::Pending));
        let (b, ..) = store
            .enqueue_trial(study.id, "h", "kb", "{}", 1, TrialRole::Jacobian(1))
            .await
            .unwrap();
        // Two workers get one trial each, oldest first; then the queue is empty.
        let first = store.take_queued("w1", 1.0, None).await.unwrap().unwrap();
        let second = store.take_queued("w2", 60.0, None).await.unwrap().unwrap();
        assert_eq!((first.id, second.id), (a, b));
        assert_eq!((first.attempts, first.format), (1, TRIAL_FORMAT));
        assert!(store.take_queued("w3", 60.0, None).await.unwrap().is_none());
        assert!(store.renew_lease(a, "w1", 1.0).await.unwrap());
        assert!(!store.renew_lease(a, "w2", 1.0).await.unwrap());
        // w1 stops renewing: after its lease runs out (on the database's clock) w3 takes
        // the trial, and w1's late result is not stored over w3's claim.
        tokio::time::sleep(Duration::from_millis(1300)).await;
        let retaken = store.take_queued("w3", 60.0, None).await.unwrap().unwrap();
        assert_eq!((retaken.id, retaken.attempts), (a, 2));
        let late = Finished {
            metrics_json: "{}",
            residuals_json: "{}",
            cost: 1.0,
            seconds: 1.0,
            curves: vec![],
        };
        assert!(!store.finish_queued(a, "w1", &late).await.unwrap());
        assert!(store.finish_queued(a, "w3", &late).await.unwrap());
        // A worker asked to stop gives its trial back; the next one takes it.
        assert!(store.release_queued(b, "w2").await.unwrap());
        assert!(!store.release_queued(b, "w2").await.unwrap());
        let again = store.take_queued("w2", 60.0, None).await.unwrap().unwrap();
        assert_eq!((again.id, again.attempts), (b, 2));
        assert!(store.fail_queued(b, "w2", "diverged", 0.1).await.unwrap());
        let rows = store.trials(study.id).await.unwrap();
        assert_eq!(
            rows.iter()
                .map(|t| (t.status, t.attempts, t.claimed_by.as_deref()))
                .collect::<Vec<_>>(),
            [
                (TrialStatus::Done, 2, Some("w3")),
                (TrialStatus::Failed, 2, Some("w2"))
            ]
        );
        // A study that has ended is not served, and a trial left running by an interrupted
        // in-process run (no lease) goes back to the queue when queued again.
        let (c, ..) = store
            .claim_trial(study.id, "h", "kc", "{}", 2, TrialRole::Step, 1)
            .await
            .unwrap();
        assert!(store.take_queued("w4", 60.0, None).await.unwrap().is_none());
        let requeued = store
            .enqueue_trial(study.id, "h", "kc", "{}", 2, TrialRole::Step)
            .await
            .unwrap();
        assert_eq!((requeued.0, requeued.2), (c, TrialStatus::Pending));
        store
            .set_status(study.id, StudyStatus::Done, None)
            .await
            .unwrap();
        assert!(store.take_queued("w4", 60.0, None).await.unwrap().is_none());
        store.close().await;
    }

    #[tokio::test]
    async fn a_database_of_another_program_or_a_newer_demcal_is_refused_untouched() {
        let dir = tempfile::tempdir().unwrap();
        for location in test_locations(dir.path()).await {
            // Another program's table, no migration record.
            {
                let store = Store::open(&location).await.unwrap();
                on_pool!(store, |pool, d| sqlx::raw_sql(
                    "DROP TABLE curves; DROP TABLE trials; DROP TABLE studies; \
                     DROP TABLE _sqlx_migrations; CREATE TABLE orders (id BIGINT)"
                )
                .execute(pool)
                .await
                .map(|_| ())
                .unwrap());
                store.close().await;
            }
            let e = Store::open(&location).await.unwrap_err();
            assert!(e.is_unusable(), "{e}");
            let text = e.to_string();
            assert!(text.contains("another program"), "{text}");
            assert!(text.starts_with(&format!("migrating {location}")), "{text}");
            // Still one table: nothing was created.
            let probe = match &location {
                Location::File(_) => None,
                Location::Postgres { .. } => Some(Store::connect(&location, 1).await.unwrap()),
            };
            if let Some(probe) = probe {
                let n: i64 = on_pool!(probe, |pool, d| sqlx::query_scalar(d.count_tables)
                    .fetch_one(pool)
                    .await
                    .unwrap());
                assert_eq!(n, 1);
                // A database without demcal's tables is not one to read from.
                let e = Store::open_existing(&location).await.unwrap_err();
                assert!(e.to_string().contains("no demcal tables"), "{e}");
                // A newer demcal's migration is refused.
                on_pool!(probe, |pool, d| sqlx::query("DROP TABLE orders")
                    .execute(pool)
                    .await
                    .map(|_| ())
                    .unwrap());
                let store = Store::open(&location).await.unwrap();
                on_pool!(store, |pool, d| sqlx::query(
                    "INSERT INTO _sqlx_migrations (version, description, success, checksum, \
                     execution_time) VALUES (9999, 'from the future', TRUE, '\\x00', 0)"
                )
                .execute(pool)
                .await
                .map(|_| ())
                .unwrap());
                store.close().await;
                let e = Store::open(&location).await.unwrap_err();
                assert!(e.is_unusable() && e.to_string().contains("9999"), "{e}");
            }
        }
    }
}
