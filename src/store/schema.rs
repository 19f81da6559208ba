//! The schema: embedded migrations for each backend, SQLite's write-ahead log, and the
//! refusal of a database that another program or a newer demcal made.

use super::*;

impl Store {
    /// Refuse another program's database, put an SQLite file in WAL mode and apply the
    /// pending migrations.
    pub(super) async fn prepare(&self) -> Result<(), StoreError> {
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
}
