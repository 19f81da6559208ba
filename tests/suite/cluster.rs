//! Studies whose trials are run by `demcal worker` processes through the shared store: the
//! same trials bit for bit as in-process, workers killed mid-trial losing only that trial,
//! a worker stopped by SIGTERM giving its trial back at once, an orchestrator killed and
//! started again going on by replay, `history` answering while
//! workers write, and unusable databases refused in one line. On
//! SQLite always; on PostgreSQL when the test server is named (`DEMCAL_TEST_POSTGRES_URL`,
//! set by CI).

use crate::calibration::{best_json, study_text, synthetic_target};
use crate::util::{demcal_in, fresh_postgres_database, postgres_sql};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn calibrate(dir: &Path, db: &str, workers: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_demcal"));
    c.args([
        "calibrate",
        "--target",
        "synthetic.json",
        "--config",
        "study.toml",
        "--study",
        "synthetic",
        "--db",
        db,
        "--workers",
        workers,
        "--threads-per-worker",
        "1",
    ])
    .current_dir(dir)
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

fn worker(dir: &Path, db: &str, lease: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_demcal"))
        .args([
            "worker",
            "--db",
            db,
            "--threads",
            "1",
            "--lease",
            lease,
            "--idle-exit",
            "120",
            "--quiet",
        ])
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// The study's trials from `history`, or None while the study is not there yet (no file, a
/// fresh PostgreSQL database the orchestrator has not migrated yet, or no study row).
fn trials(dir: &Path, db: &str) -> Option<Vec<Value>> {
    let out = demcal_in(
        &["history", "synthetic", "--db", db, "--format", "json"],
        dir,
    );
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("no study named")
                || err.contains("no such database")
                || err.contains("no demcal tables"),
            "history failed while workers write: {err}"
        );
        return None;
    }
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// Each trial by its parameters' bits: its role, iteration, status and the bits of its cost
/// and modulus. The sequence numbers are left out: they follow the order in which trials of
/// one batch were queued or claimed, which is not part of the result.
fn by_parameters(rows: &[Value]) -> BTreeMap<String, String> {
    rows.iter()
        .map(|r| {
            let bits = |k: &str| {
                r[k].as_f64()
                    .map_or("-".to_string(), |v| format!("{:016x}", v.to_bits()))
            };
            (
                format!(
                    "{}-{}",
                    bits("bond.micro_modulus_pa"),
                    bits("bond.max_strain")
                ),
                format!(
                    "{} {} {} cost {} E {}",
                    r["role"],
                    r["iteration"],
                    r["status"],
                    bits("cost"),
                    bits("youngs_modulus_pa")
                ),
            )
        })
        .collect()
}

fn same_best(dir: &Path, db: &str, reference: &Value) {
    let best = best_json(dir, db);
    for key in ["bond.micro_modulus_pa", "bond.max_strain", "cost"] {
        let (a, b) = (
            best[key].as_f64().unwrap(),
            reference[key].as_f64().unwrap(),
        );
        assert_eq!(a.to_bits(), b.to_bits(), "{db}: {key}: {a} vs {b}");
    }
}

fn wait_for(mut child: Child, what: &str, limit: Duration) {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            if let Some(mut e) = child.stderr.take() {
                use std::io::Read as _;
                let _ = e.read_to_string(&mut err);
            }
            assert!(status.success(), "{what}: {err}");
            return;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("{what} did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The in-process reference: the study on SQLite with two local workers.
fn reference(dir: &Path) -> (BTreeMap<String, String>, Value) {
    let run = calibrate(dir, "reference.sqlite", "2").spawn().unwrap();
    wait_for(run, "the in-process study", Duration::from_secs(300));
    let rows = trials(dir, "reference.sqlite").unwrap();
    (by_parameters(&rows), best_json(dir, "reference.sqlite"))
}

fn setup() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    synthetic_target(dir.path());
    // A tight stop: the study runs its budget of 16 trials (less a Jacobian's reserve).
    std::fs::write(
        dir.path().join("study.toml"),
        study_text("gauss-newton", 16, 1e-4),
    )
    .unwrap();
    dir
}

fn databases(dir: &Path, tag: &str) -> Vec<String> {
    let _ = dir;
    let mut dbs = vec![format!("{tag}.sqlite")];
    dbs.extend(fresh_postgres_database(tag));
    dbs
}

#[test]
fn three_worker_processes_give_the_in_process_trials_bit_for_bit() {
    let dir = setup();
    let d = dir.path();
    let (expected, best) = reference(d);
    // The budget of 16, less what Levenberg–Marquardt keeps for the last point's Jacobian.
    assert!((14..=16).contains(&expected.len()), "{}", expected.len());
    for db in databases(d, "three") {
        // On PostgreSQL the study also runs a worker of its own (`--workers 1` queues there
        // too); on SQLite `--workers 0` is what queues.
        let own = if db.starts_with("postgres") { "1" } else { "0" };
        let study = calibrate(d, &db, own).spawn().unwrap();
        let workers: Vec<Child> = (0..3).map(|_| worker(d, &db, "30")).collect();
        wait_for(study, "the queued study", Duration::from_secs(300));
        let rows = trials(d, &db).unwrap();
        for mut w in workers {
            let _ = w.kill();
            let _ = w.wait();
        }
        assert_eq!(by_parameters(&rows), expected, "{db}");
        same_best(d, &db, &best);
        // Every trial ran from the queue, once, in more than one worker.
        let ran_by: std::collections::BTreeSet<&str> = rows
            .iter()
            .map(|r| r["claimed_by"].as_str().expect("run from the queue"))
            .collect();
        assert!(ran_by.len() >= 2, "{db}: only {ran_by:?} ran trials");
        assert!(rows.iter().all(|r| r["attempts"] == 1), "{db}");
    }
}

/// Pid of a `host:pid` worker name.
fn pid_of(claimed_by: &str) -> Option<u32> {
    claimed_by.rsplit_once(':')?.1.parse().ok()
}

#[test]
fn workers_killed_mid_trial_lose_only_that_trial_and_a_killed_orchestrator_goes_on() {
    let dir = setup();
    let d = dir.path();
    let (expected, best) = reference(d);
    for db in databases(d, "killed") {
        let mut study = calibrate(d, &db, "0").spawn().unwrap();
        let mut orchestrator_killed = false;
        // Short leases, so that a killed worker's trial is taken again within seconds.
        let mut workers: Vec<Child> = (0..2).map(|_| worker(d, &db, "1.5")).collect();
        let mut killed: Vec<i64> = Vec::new();
        let mut finished_before: BTreeMap<i64, String> = BTreeMap::new();
        let mut queries = 0;
        // A fixed pseudo-random sequence of delays (0–150 ms) after a trial is seen running.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let start = Instant::now();
        // One worker is stopped with SIGTERM instead (preemption): it gives its trial back.
        let mut termed: Option<i64> = None;
        while (killed.len() < 5 || termed.is_none()) && start.elapsed() < Duration::from_secs(240) {
            std::thread::sleep(Duration::from_millis(30));
            let Some(rows) = trials(d, &db) else { continue };
            queries += 1;
            for r in &rows {
                if r["status"] == "done" {
                    finished_before
                        .entry(r["id"].as_i64().unwrap())
                        .or_insert_with(|| r["seconds"].to_string());
                }
            }
            let running = rows.iter().find(|r| {
                let id = r["id"].as_i64().unwrap();
                r["status"] == "running" && !killed.contains(&id) && termed != Some(id)
            });
            let Some(r) = running else { continue };
            let Some(pid) = r["claimed_by"].as_str().and_then(pid_of) else {
                continue;
            };
            let Some(i) = workers.iter().position(|w| w.id() == pid) else {
                continue;
            };
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            std::thread::sleep(Duration::from_millis(seed % 150));
            let mut victim = workers.swap_remove(i);
            let id = r["id"].as_i64().unwrap();
            if killed.len() == 2 && termed.is_none() {
                let term = Command::new("kill")
                    .args(["-TERM", &pid.to_string()])
                    .status()
                    .unwrap();
                assert!(term.success());
                assert!(victim.wait().unwrap().success(), "{db}: SIGTERM exit");
                // At once, not after a lease: the trial is queued again or taken by another.
                let after = trials(d, &db).unwrap();
                let row = after.iter().find(|t| t["id"] == id).unwrap();
                let held_by_victim = row["claimed_by"].as_str().and_then(pid_of) == Some(pid);
                if row["status"] != "done" || !held_by_victim {
                    assert!(
                        row["status"] == "pending" || !held_by_victim,
                        "{db}: trial {id} still held after SIGTERM: {row}"
                    );
                    termed = Some(id);
                }
            } else {
                victim.kill().unwrap(); // SIGKILL
                victim.wait().unwrap();
                // Count it only if the kill came before the trial was stored.
                let after = trials(d, &db).unwrap();
                let row = after.iter().find(|t| t["id"] == id).unwrap();
                if row["status"] == "running" {
                    killed.push(id);
                }
            }
            workers.push(worker(d, &db, "1.5"));
            // Once, the orchestrator too: started again, it continues by replay.
            if killed.len() == 3 && !orchestrator_killed {
                study.kill().unwrap();
                study.wait().unwrap();
                study = calibrate(d, &db, "0").spawn().unwrap();
                orchestrator_killed = true;
            }
        }
        wait_for(
            study,
            "the study with killed workers",
            Duration::from_secs(300),
        );
        let rows = trials(d, &db).unwrap();
        for mut w in workers {
            let _ = w.kill();
            let _ = w.wait();
        }
        assert_eq!(killed.len(), 5, "{db}: fewer than five kills mid-trial");
        assert!(termed.is_some(), "{db}: no SIGTERM mid-trial");
        assert!(orchestrator_killed, "{db}");
        assert!(queries > 10, "{db}");
        // The final result is the uninterrupted one, trial for trial.
        assert_eq!(by_parameters(&rows), expected, "{db}");
        same_best(d, &db, &best);
        for r in &rows {
            let id = r["id"].as_i64().unwrap();
            let want = if killed.contains(&id) || termed == Some(id) {
                2
            } else {
                1
            };
            assert_eq!(r["attempts"], want, "{db}: trial {id}");
            // No finished trial was lost or run again.
            if let Some(seconds) = finished_before.get(&id) {
                assert_eq!(&r["seconds"].to_string(), seconds, "{db}: trial {id}");
            }
        }
    }
}

#[test]
fn an_unusable_database_is_one_line_naming_it_without_the_password() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    synthetic_target(d);
    std::fs::write(d.join("study.toml"), study_text("gauss-newton", 4, 0.1)).unwrap();
    let expect_refused = |args: &[&str], shown: &str, why: &str| {
        let out = demcal_in(args, d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(shown), "{args:?}: {err}");
        assert!(err.contains(why), "{args:?}: {err}");
        assert!(!err.contains("s3cret"), "{args:?}: {err}");
    };
    let commands = |db: &str| -> Vec<Vec<String>> {
        [
            vec![
                "calibrate",
                "--target",
                "synthetic.json",
                "--config",
                "study.toml",
                "--db",
                db,
            ],
            vec!["history", "--db", db],
            vec!["show", "1", "--db", db],
            vec!["worker", "--db", db, "--idle-exit", "0"],
            vec!["resume", "synthetic", "--db", db],
        ]
        .into_iter()
        .map(|c| c.into_iter().map(String::from).collect())
        .collect()
    };
    let run_all = |db: &str, shown: &str, why: &str| {
        for c in commands(db) {
            let args: Vec<&str> = c.iter().map(String::as_str).collect();
            expect_refused(&args, shown, why);
        }
    };
    // Nothing listens on port 1.
    run_all(
        "postgres://demcal:s3cret@127.0.0.1:1/studies",
        "postgres://demcal@127.0.0.1:1/studies",
        "connecting to",
    );
    // The same through the environment.
    let out = Command::new(env!("CARGO_BIN_EXE_demcal"))
        .args(["history"])
        .env(
            "DEMCAL_DATABASE_URL",
            "postgres://demcal:s3cret@127.0.0.1:1/studies",
        )
        .current_dir(d)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("postgres://demcal@127.0.0.1:1/studies") && !err.contains("s3cret"),
        "{err}"
    );
    // An SQLite file of another program is refused and left as it was.
    let foreign = d.join("other.sqlite");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let url = format!("sqlite:{}?mode=rwc", foreign.display());
        let pool = sqlx::SqlitePool::connect(&url).await.unwrap();
        sqlx::query("CREATE TABLE orders (id INTEGER)")
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
    });
    let before = std::fs::read(&foreign).unwrap();
    run_all("other.sqlite", "other.sqlite", "another program");
    assert!(
        std::fs::read(&foreign).unwrap() == before,
        "the other program's file was changed"
    );

    let Some(url) = fresh_postgres_database("unusable") else {
        return;
    };
    // A wrong password (the test server's role `demcal_pw` logs in with a password only).
    let mut wrong = url::Url::parse(&url).unwrap();
    wrong.set_username("demcal_pw").unwrap();
    wrong.set_password(Some("s3cret")).unwrap();
    let mut shown = wrong.clone();
    shown.set_password(None).unwrap();
    run_all(
        wrong.as_str(),
        shown.as_str(),
        "password authentication failed",
    );
    // A database of another program: refused, and still only its own table.
    postgres_sql(&url, "CREATE TABLE orders (id BIGINT)");
    run_all(&url, &url, "another program");
    let tables = postgres_sql(
        &url,
        "SELECT table_name::text FROM information_schema.tables \
         WHERE table_schema = current_schema()",
    );
    assert_eq!(tables.len(), 1, "something was created");
}
