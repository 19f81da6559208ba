//! The trial queue: trials enqueued by a study and taken by workers under a lease, renewed
//! while they run, released or expired for the next worker.

use super::*;

impl Store {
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
}
