//! Trials: claimed by the process that runs them, finished with their metrics, residuals
//! and curves or failed with their error, and read back.

use super::*;

impl Store {
    /// The trial of a study with exactly these parameters under this hash.
    pub async fn find_trial(
        &self,
        study_id: i64,
        config_hash: &str,
        params_key: &str,
    ) -> Result<Option<TrialRow>, StoreError> {
        statement!(self, optional TrialRow, "SELECT * FROM trials WHERE study_id = $1 AND config_hash = $2 AND params_key = $3", [study_id, config_hash, params_key], "looking up a trial")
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

    /// Insert or take over a trial, in one transaction that holds the study's row (so that
    /// two processes adding trials to one study number them without a gap or a clash).
    /// `worker`: run here now (status running); None: queue it (status pending).
    pub(super) async fn put_trial(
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

    /// Store a finished trial with its curves, in one transaction.
    pub async fn finish_trial(&self, id: i64, f: &Finished<'_>) -> Result<(), StoreError> {
        self.finish(id, f, None).await.map(|_| ())
    }

    pub(super) async fn finish(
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

    pub(super) async fn fail(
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

    /// The trials of a study in sequence order.
    pub async fn trials(&self, study_id: i64) -> Result<Vec<TrialRow>, StoreError> {
        statement!(self, all TrialRow, "SELECT * FROM trials WHERE study_id = $1 ORDER BY sequence", [study_id], "listing trials")
    }

    /// One trial.
    pub async fn trial(&self, id: i64) -> Result<Option<TrialRow>, StoreError> {
        statement!(self, optional TrialRow, "SELECT * FROM trials WHERE id = $1", [id], format!("reading trial {id}"))
    }

    /// The curves of a trial.
    pub async fn curves(&self, trial_id: i64) -> Result<Vec<CurveRow>, StoreError> {
        statement!(self, all CurveRow, "SELECT * FROM curves WHERE trial_id = $1 ORDER BY name", [trial_id], "reading curves")
    }
}
