//! `demcal history` and `demcal show`: read-only queries of the store, safe while a study
//! runs (WAL: readers do not block the writer).

use super::objective::TrialMetrics;
use super::study::Study;
use crate::experiment::ExperimentKind;
use crate::run::ExperimentFile;
use crate::store::{Location, Store, TrialRow, TrialStatus};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::Path;

/// The finished trial of lowest cost among `rows` (the earliest on a tie; one without a
/// cost counts as infinite).
fn best_trial(rows: Vec<TrialRow>) -> Option<TrialRow> {
    rows.into_iter()
        .filter(|t| t.status == TrialStatus::Done)
        .min_by(|a, b| {
            a.cost
                .unwrap_or(f64::INFINITY)
                .total_cmp(&b.cost.unwrap_or(f64::INFINITY))
                .then(a.sequence.cmp(&b.sequence))
        })
}

/// Which stored trial to read the experiments of.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TrialChoice {
    /// The trial with this id (`demcal history STUDY`'s `id` column).
    Id(i64),
    /// The finished trial of lowest cost in the study of this name (the first on a tie).
    BestOf(String),
}

/// The experiments of a stored trial: each experiment of its study as the study ran it
/// (fixed values, the target's density), with the trial's parameters set where they
/// apply. Returns the trial's id and the experiments by kind.
pub fn trial_experiments(
    db: &Location,
    choice: &TrialChoice,
) -> Result<(i64, Vec<(ExperimentKind, ExperimentFile)>), String> {
    let rt = rt()?;
    rt.block_on(async {
        let store = Store::open_existing(db).await.map_err(|e| e.to_string())?;
        let trial = match choice {
            TrialChoice::Id(id) => store
                .trial(*id)
                .await
                .map_err(|e| e.to_string())?
                .ok_or_else(|| format!("{db}: no trial {id}"))?,
            TrialChoice::BestOf(name) => {
                let s = store
                    .study(name)
                    .await
                    .map_err(|e| e.to_string())?
                    .ok_or_else(|| format!("{db}: no study named '{}'", name.escape_debug()))?;
                let rows = store.trials(s.id).await.map_err(|e| e.to_string())?;
                best_trial(rows).ok_or_else(|| {
                    format!(
                        "{db}: study '{}' has no finished trial",
                        name.escape_debug()
                    )
                })?
            }
        };
        let study = store
            .study_by_id(trial.study_id)
            .await
            .map_err(|e| e.to_string())?
            .ok_or_else(|| format!("{db}: trial {} has no study", trial.id))?;
        store.close().await;
        let study: Study = serde_json::from_str(&study.config_json).map_err(|e| {
            format!(
                "{db}: study '{}' was stored by another version: {e}",
                study.name
            )
        })?;
        let values: serde_json::Map<String, Value> = serde_json::from_str(&trial.params_json)
            .map_err(|e| format!("{db}: trial {}: parameters: {e}", trial.id))?;
        let mut experiments: Vec<(ExperimentKind, ExperimentFile)> =
            study.experiments.into_iter().collect();
        for p in &study.parameters {
            let value = values
                .get(p.name.key())
                .and_then(Value::as_f64)
                .ok_or_else(|| format!("{db}: trial {} has no {}", trial.id, p.name.key()))?;
            for (kind, cfg) in &mut experiments {
                if p.applies_to(*kind) {
                    p.name.apply(cfg, value);
                }
            }
        }
        Ok((trial.id, experiments))
    })
}

/// Output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Aligned text.
    Table,
    /// JSON array.
    Json,
    /// CSV with a header.
    Csv,
}

fn rt() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| e.to_string())
}

fn render(rows: &[Value], columns: &[&str], format: Format) -> String {
    match format {
        Format::Json => serde_json::to_string_pretty(rows).expect("serialises"),
        Format::Csv | Format::Table => {
            let cell = |v: &Value| match v {
                Value::Null => String::new(),
                Value::String(s) => s.clone(),
                Value::Number(n) => match n.as_f64() {
                    Some(f) if n.is_f64() => format!("{f:.6e}"),
                    _ => n.to_string(),
                },
                other => other.to_string(),
            };
            let cells: Vec<Vec<String>> = rows
                .iter()
                .map(|r| columns.iter().map(|c| cell(&r[*c])).collect())
                .collect();
            let mut out = String::new();
            if format == Format::Csv {
                let quote = |s: &str| {
                    if s.contains([',', '"', '\n']) {
                        format!("\"{}\"", s.replace('"', "\"\""))
                    } else {
                        s.to_string()
                    }
                };
                let _ = writeln!(out, "{}", columns.join(","));
                for r in &cells {
                    let q: Vec<String> = r.iter().map(|s| quote(s)).collect();
                    let _ = writeln!(out, "{}", q.join(","));
                }
            } else {
                let widths: Vec<usize> = (0..columns.len())
                    .map(|i| {
                        cells
                            .iter()
                            .map(|r| r[i].chars().count())
                            .chain(std::iter::once(columns[i].len()))
                            .max()
                            .unwrap_or(0)
                    })
                    .collect();
                let line = |vals: Vec<&str>| {
                    vals.iter()
                        .zip(&widths)
                        .map(|(v, w)| format!("{v:<w$}"))
                        .collect::<Vec<_>>()
                        .join("  ")
                        .trim_end()
                        .to_string()
                };
                let _ = writeln!(out, "{}", line(columns.to_vec()));
                for r in &cells {
                    let _ = writeln!(out, "{}", line(r.iter().map(String::as_str).collect()));
                }
            }
            out
        }
    }
}

/// The list of studies.
pub fn studies(db: &Location, format: Format) -> Result<String, String> {
    let rt = rt()?;
    rt.block_on(async {
        let store = Store::open_existing(db).await.map_err(|e| e.to_string())?;
        let rows = store.studies().await.map_err(|e| e.to_string())?;
        store.close().await;
        let rows: Vec<Value> = rows.iter().map(|r| json!(r)).collect();
        Ok(render(
            &rows,
            &[
                "name",
                "status",
                "target_path",
                "trials",
                "best_cost",
                "created_at",
            ],
            format,
        ))
    })
}

fn trial_value(t: &TrialRow) -> Value {
    let params: Value = serde_json::from_str(&t.params_json).unwrap_or(Value::Null);
    let metrics: TrialMetrics = t
        .metrics_json
        .as_deref()
        .and_then(|m| serde_json::from_str(m).ok())
        .unwrap_or_default();
    let tensile = metrics.tensile.as_ref();
    let mut v = json!({
        "id": t.id,
        "sequence": t.sequence,
        "iteration": t.iteration,
        "role": t.role,
        "status": t.status,
        "cost": t.cost,
        "seconds": t.seconds,
        "worker": t.worker,
        "claimed_by": t.claimed_by,
        "attempts": t.attempts,
        "error": t.error,
        "youngs_modulus_pa": tensile.and_then(|m| m.youngs_modulus_pa),
        "tensile_strength_pa": tensile.and_then(|m| m.tensile_strength_pa),
        "largest_residual": t
            .residuals_json
            .as_deref()
            .and_then(super::orchestrator::StoredResiduals::parse)
            .map(|r| r.values.iter().fold(0.0f64, |m, v| m.max(v.abs()))),
        "restitution": metrics.drop.as_ref().map(|d| {
            d.restitution.iter().map(|e| format!("{e:.4}")).collect::<Vec<_>>().join(" ")
        }),
    });
    if let Value::Object(p) = params {
        for (k, x) in p {
            v[k] = x;
        }
    }
    v
}

/// The trials of a study (only the best with `best`).
pub fn trials(db: &Location, study: &str, best: bool, format: Format) -> Result<String, String> {
    let rt = rt()?;
    rt.block_on(async {
        let store = Store::open_existing(db).await.map_err(|e| e.to_string())?;
        let s = store
            .study(study)
            .await
            .map_err(|e| e.to_string())?
            .ok_or_else(|| format!("{}: no study named '{}'", db, study.escape_debug()))?;
        let mut rows = store.trials(s.id).await.map_err(|e| e.to_string())?;
        store.close().await;
        if best {
            rows = best_trial(rows).into_iter().collect();
        }
        let values: Vec<Value> = rows.iter().map(trial_value).collect();
        let param_names: Vec<String> = rows
            .first()
            .and_then(|t| {
                serde_json::from_str::<serde_json::Map<String, Value>>(&t.params_json).ok()
            })
            .map(|m| m.keys().cloned().collect())
            .unwrap_or_default();
        let mut columns: Vec<&str> = vec!["id", "sequence", "iteration", "role", "status"];
        columns.extend(param_names.iter().map(String::as_str));
        columns.extend([
            "youngs_modulus_pa",
            "restitution",
            "cost",
            "largest_residual",
            "seconds",
            "error",
        ]);
        Ok(render(&values, &columns, format))
    })
}

/// One trial in full (JSON); with `curves_dir`, its curves are written there as CSV.
pub fn show(db: &Location, id: i64, curves_dir: Option<&Path>) -> Result<String, String> {
    let rt = rt()?;
    rt.block_on(async {
        let store = Store::open_existing(db).await.map_err(|e| e.to_string())?;
        let t = store
            .trial(id)
            .await
            .map_err(|e| e.to_string())?
            .ok_or_else(|| format!("{}: no trial {id}", db))?;
        let curves = store.curves(id).await.map_err(|e| e.to_string())?;
        let study = store
            .study_by_id(t.study_id)
            .await
            .map_err(|e| e.to_string())?;
        store.close().await;
        // What the study's target took from each measured specimen, and the specimens that
        // lie far from the others (a study of an older target may not read: then none).
        let specimens = study
            .and_then(|s| serde_json::from_str::<super::target::Target>(&s.target_json).ok())
            .and_then(|t| t.tensile.and_then(|t| t.specimens))
            .map(|c| json!({"taken": c.taken(), "warnings": c.outliers()}))
            .unwrap_or(Value::Null);
        let parse = |s: &Option<String>| -> Value {
            s.as_deref()
                .and_then(|m| serde_json::from_str(m).ok())
                .unwrap_or(Value::Null)
        };
        let mut written = Vec::new();
        if let Some(dir) = curves_dir {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            for c in &curves {
                let columns: Vec<String> = serde_json::from_str(&c.columns).unwrap_or_default();
                let rows: Vec<Vec<f64>> = serde_json::from_str(&c.rows_json).unwrap_or_default();
                let header: Vec<&str> = columns.iter().map(String::as_str).collect();
                let path = dir.join(format!("trial-{id}-{}.csv", c.name));
                crate::output::write_csv(&path, &header, &rows)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
                written.push(path.display().to_string());
            }
        }
        let v = json!({
            "id": t.id,
            "study_id": t.study_id,
            "sequence": t.sequence,
            "iteration": t.iteration,
            "role": t.role,
            "status": t.status,
            "parameters": parse(&Some(t.params_json.clone())),
            "params_key": t.params_key,
            "config_hash": t.config_hash,
            "metrics": parse(&t.metrics_json),
            "residuals": parse(&t.residuals_json),
            "cost": t.cost,
            "worker": t.worker,
            "claimed_by": t.claimed_by,
            "attempts": t.attempts,
            "started_at": t.started_at,
            "finished_at": t.finished_at,
            "seconds": t.seconds,
            "error": t.error,
            "curves": curves.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
            "curves_written": written,
            "specimens": specimens,
        });
        Ok(serde_json::to_string_pretty(&v).expect("serialises"))
    })
}
