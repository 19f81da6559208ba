//! Tests of the store on SQLite, and on PostgreSQL where one is reachable.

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
