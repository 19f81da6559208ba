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

/// One statement with its bound values on either backend, in one of three shapes:
/// `execute` (nothing back), `optional Row` (one row or none) and `all Row` (every row); an
/// error says what was being done (`$what`).
macro_rules! statement {
    ($store:expr, execute, $sql:expr, [$($v:expr),* $(,)?], $what:expr) => {
        on_pool!($store, |pool, d| sqlx::query($sql)
            $(.bind($v))*
            .execute(pool)
            .await
            .map(|_| ()))
        .map_err(ctx($what))
    };
    ($store:expr, optional $row:ty, $sql:expr, [$($v:expr),* $(,)?], $what:expr) => {
        on_pool!($store, |pool, d| sqlx::query_as::<_, $row>($sql)
            $(.bind($v))*
            .fetch_optional(pool)
            .await)
        .map_err(ctx($what))
    };
    ($store:expr, all $row:ty, $sql:expr, [$($v:expr),* $(,)?], $what:expr) => {
        on_pool!($store, |pool, d| sqlx::query_as::<_, $row>($sql)
            $(.bind($v))*
            .fetch_all(pool)
            .await)
        .map_err(ctx($what))
    };
}

/// The database of studies and trials.
#[derive(Clone, Debug)]
pub struct Store {
    pool: Pool,
    location: Location,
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

    /// Where this store lives.
    pub fn location(&self) -> &Location {
        &self.location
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

mod queue;
mod rows;
mod schema;
mod studies;
#[cfg(test)]
pub(crate) mod tests;
mod trials;

pub use rows::*;
