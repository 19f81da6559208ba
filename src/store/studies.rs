//! Studies: made once under a name, held by one live process at a time (a claim renewed
//! while it runs), their status and the list that `demcal history` shows.

use super::*;

impl Store {
    /// Find a study by name.
    pub async fn study(&self, name: &str) -> Result<Option<StudyRow>, StoreError> {
        statement!(self, optional StudyRow, "SELECT * FROM studies WHERE name = $1", [name], format!("reading study {name}"))
    }

    /// A study by id.
    pub async fn study_by_id(&self, id: i64) -> Result<Option<StudyRow>, StoreError> {
        statement!(self, optional StudyRow, "SELECT * FROM studies WHERE id = $1", [id], format!("reading study {id}"))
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
        statement!(
            self,
            execute,
            "UPDATE studies SET owner_seen_s = $1 WHERE id = $2 AND owner = $3",
            [unix_seconds(), id, owner],
            "renewing the study's claim"
        )
    }

    /// Give up `owner`'s claim on study `id` (nothing if another holds it).
    pub async fn release_study(&self, id: i64, owner: &str) -> Result<(), StoreError> {
        statement!(
            self,
            execute,
            "UPDATE studies SET owner = NULL, owner_seen_s = NULL WHERE id = $1 AND owner = $2",
            [id, owner],
            "releasing the study"
        )
    }

    /// Set a study's status.
    pub async fn set_status(
        &self,
        id: i64,
        status: StudyStatus,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        statement!(
            self,
            execute,
            "UPDATE studies SET status = $1, stop_reason = $2, updated_at = $3 WHERE id = $4",
            [status.as_str(), reason, now(), id],
            "updating the study status"
        )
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
}
