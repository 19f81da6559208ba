//! The calibration service: bad input, recovery of known parameters from a synthetic target
//! by both optimisers, resume after SIGKILL, and history queries while a study runs.

use crate::util::demcal_in;
use demcal::calibration::target::Target;
use demcal::calibration::{calibrate, objective::Objective, study::Study, Options};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A small bar pulled to fracture: E identifies the micro-modulus, Rm the bond strain limit.
/// A bar that breaks outside its extensometer's marks has no A: the trial fails with that
/// reason, where it is, and not with a hint to pull further.
#[test]
fn a_trial_whose_bar_breaks_outside_the_gauge_says_so() {
    let target = Target::parse(
        r#"{"material":"synthetic","source":"simulated","density_kg_per_m3":7850,
            "tensile":{"youngs_modulus_pa":{"value":1e11},
                       "strain_at_break":{"value":0.003,"tolerance":0.2}}}"#,
        Path::new("synthetic.json"),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let study_path = dir.path().join("study.toml");
    // Marks 0.4 mm apart on a 2 mm bar whose parallel length is about 12 mm.
    let text = study_text("gauss-newton", 10, 0.1).replace(
        "max_strain = 0.03\n",
        "max_strain = 0.03\ngauge_length_mm = 0.4\n",
    );
    let study = Study::parse(&text, &study_path, &target).unwrap();
    let pool = two_threads();
    let obj = Objective::prepare(study, target, &study_path, &pool).unwrap();
    let error = obj
        .run(&[TRUE_MODULUS, TRUE_STRAIN], &pool)
        .expect_err("a bar broken outside its marks has no A");
    eprintln!("{error}");
    assert!(
        error.contains("strain_at_break")
            && error.contains("broke outside the extensometer's marks")
            && error.contains("mm from its centre"),
        "{error}"
    );
}

pub(crate) fn study_text(method: &str, max_trials: usize, stop_at: f64) -> String {
    format!(
        r#"
[optimiser]
method = "{method}"
max_trials = {max_trials}
stop_at = {stop_at}

[[parameter]]
name = "bond.micro_modulus_pa"
min = 1e10
max = 1e12
start = 1.0e11

[[parameter]]
name = "bond.max_strain"
min = 5e-4
max = 2e-2
start = 4e-3

[experiments.tensile]
experiment = "tensile"
[experiments.tensile.specimen]
particles = 1800
mean_radius_mm = 0.25
seed = 3
aspect = [1.0, 1.0, 6.5]
shape = "din50125-b"
dims = {{ d_mm = 2.0, h_mm = 2.0, r_mm = 1.5, b_mm = 3.0 }}
[experiments.tensile.bond]
search_radius = 1.2
micro_modulus_pa = 1.5e11
max_strain = 0.003
[experiments.tensile.tensile]
velocity_m_per_s = [0.0, 0.0, 0.5]
ramp_s = 2e-5
clamp_length_mm = 1.5
max_strain = 0.03
"#
    )
}

/// Two threads for trials run in-process (`Objective::prepare` and `Objective::run`).
fn two_threads() -> std::sync::Arc<rayon::ThreadPool> {
    std::sync::Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap(),
    )
}

/// True parameters of the synthetic target.
const TRUE_MODULUS: f64 = 1.5e11;
const TRUE_STRAIN: f64 = 0.003;

/// A target made by the simulator at the true parameters, written into `dir`.
pub(crate) fn synthetic_target(dir: &Path) -> PathBuf {
    let placeholder = Target::parse(
        r#"{"material":"synthetic","source":"simulated","density_kg_per_m3":7850,
            "tensile":{"youngs_modulus_pa":{"value":1e11},"tensile_strength_pa":{"value":1e8}}}"#,
        Path::new("synthetic.json"),
    )
    .unwrap();
    let study_path = dir.join("study.toml");
    let study = Study::parse(
        &study_text("gauss-newton", 40, 0.1),
        &study_path,
        &placeholder,
    )
    .unwrap();
    let pool = two_threads();
    let obj = Objective::prepare(study, placeholder, &study_path, &pool).unwrap();
    let t = obj.run(&[TRUE_MODULUS, TRUE_STRAIN], &pool).unwrap();
    let tensile = t.metrics.tensile.as_ref().unwrap();
    let e = tensile.youngs_modulus_pa.unwrap();
    let rm = tensile.tensile_strength_pa.unwrap();
    let path = dir.join("synthetic.json");
    std::fs::write(
        &path,
        format!(
            r#"{{"material":"synthetic","source":"demcal at E_b = 1.5e11 Pa, eps_max = 0.003",
                "density_kg_per_m3":7850,
                "tensile":{{"youngs_modulus_pa":{{"value":{e:e},"tolerance":0.01}},
                            "tensile_strength_pa":{{"value":{rm:e},"tolerance":0.01}}}}}}"#
        ),
    )
    .unwrap();
    path
}

fn options(dir: &Path) -> Options {
    Options {
        db: dir.join("demcal.sqlite").into(),
        workers: Some(2),
        threads_per_worker: Some(1),
        out: dir.join("runs"),
        report: None,
        allow_changed_config: false,
        observer: None,
    }
}

/// Calibrate the synthetic target with `method`; the folder holding its store is returned.
fn recovers(method: &str, max_trials: usize) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let target = synthetic_target(dir.path());
    let study = dir.path().join("study.toml");
    std::fs::write(&study, study_text(method, max_trials, 0.05)).unwrap();
    let report = calibrate(
        &target,
        Some(&study),
        Some("synthetic"),
        &options(dir.path()),
    )
    .unwrap();
    println!("{method}:\n{}", report.table());
    let got = |name: &str| {
        report
            .parameters
            .iter()
            .find(|p| p.name == name)
            .unwrap()
            .value
    };
    let (e, s) = (got("bond.micro_modulus_pa"), got("bond.max_strain"));
    assert!(
        ((e - TRUE_MODULUS) / TRUE_MODULUS).abs() < 0.01,
        "{method}: E_b {e}"
    );
    assert!(
        ((s - TRUE_STRAIN) / TRUE_STRAIN).abs() < 0.01,
        "{method}: eps_max {s}"
    );
    assert!(report.trials <= max_trials);
    assert!(report.unidentified.is_empty(), "{:?}", report.unidentified);
    check_report_agrees_with_itself(&report);
    dir
}

/// Both parameters identified, their intervals inside the bounds and the footer agreeing
/// with the table.
fn check_report_agrees_with_itself(report: &demcal::calibration::report::Report) {
    use demcal::calibration::report::ParameterStatus;
    let text = report.table();
    for p in &report.parameters {
        if let Some([lo, hi]) = p.ci95 {
            assert!(
                lo <= p.value && p.value <= hi,
                "{}: {lo} {} {hi}",
                p.name,
                p.value
            );
        }
        assert_eq!(p.ci95.is_some(), p.status == ParameterStatus::Identified);
    }
    let all = report.parameters.iter().all(|p| p.identified);
    assert_eq!(
        text.contains("every parameter is identified"),
        all,
        "{text}"
    );
}

#[test]
fn a_parameter_pinned_at_its_bound_is_reported_at_bound_without_an_interval() {
    use demcal::calibration::report::ParameterStatus;
    let dir = tempfile::tempdir().unwrap();
    let target = synthetic_target(dir.path());
    // The true micro-modulus (1.5e11) lies above this study's upper bound.
    let study = dir.path().join("study.toml");
    std::fs::write(
        &study,
        study_text("gauss-newton", 14, 0.05)
            .replace("max = 1e12\nstart = 1.0e11", "max = 1.0e11\nstart = 0.9e11"),
    )
    .unwrap();
    let report = calibrate(&target, Some(&study), Some("pinned"), &options(dir.path())).unwrap();
    let text = report.table();
    let modulus = &report.parameters[0];
    assert_eq!(modulus.status, ParameterStatus::AtBound, "{text}");
    assert!(modulus.ci95.is_none() && !modulus.identified, "{text}");
    assert!(modulus.value > 0.99e11, "{text}");
    assert!(
        text.contains("at bound") && text.contains("at a bound of the study"),
        "{text}"
    );
    assert!(!text.contains("every parameter is identified"), "{text}");
    // The report names what it missed, by its tolerance, and why the fit could not reach it:
    // only the pinned modulus moves E.
    let missed = report
        .missed
        .iter()
        .find(|m| m.name == "tensile.youngs_modulus_pa")
        .unwrap_or_else(|| panic!("E is outside its tolerance: {text}"));
    assert!(missed.tolerances_off > 1.0, "{missed:?}");
    assert_eq!(
        missed.reach,
        demcal::calibration::report::Reach::OnlyAtBound(vec!["bond.micro_modulus_pa".into()]),
        "{text}"
    );
    assert!(
        text.contains("outside its tolerance: tensile.youngs_modulus_pa")
            && text.contains("unreachable by this study"),
        "{text}"
    );
    assert!(!report.within_tolerance);
    check_report_agrees_with_itself(&report);
}

#[test]
fn a_study_made_with_another_configuration_is_refused_unless_asked() {
    use demcal::calibration::CalibrateError;
    let dir = tempfile::tempdir().unwrap();
    let target = synthetic_target(dir.path());
    let study = dir.path().join("study.toml");
    std::fs::write(&study, study_text("gauss-newton", 3, 0.05)).unwrap();
    let opts = options(dir.path());
    calibrate(&target, Some(&study), Some("s"), &opts).unwrap();
    // The same study name with another budget: refused as bad input, before any trial.
    std::fs::write(&study, study_text("gauss-newton", 4, 0.05)).unwrap();
    let refused = calibrate(&target, Some(&study), Some("s"), &opts).unwrap_err();
    assert!(
        matches!(&refused, CalibrateError::Input(e) if e.message.contains("another configuration")),
        "{refused}"
    );
    // Asked to, the same study takes the new configuration.
    let changed = Options {
        allow_changed_config: true,
        ..options(dir.path())
    };
    calibrate(&target, Some(&study), Some("s"), &changed).unwrap();
}

#[test]
fn gauss_newton_recovers_known_parameters_from_a_synthetic_target() {
    recovers("gauss-newton", 30);
}

#[test]
fn nelder_mead_recovers_known_parameters_from_a_synthetic_target() {
    let dir = recovers("nelder-mead", 90);
    // The report's own Jacobian (Nelder–Mead makes none) is labelled as the iteration after
    // the optimiser's last, never with an internal sentinel.
    let trials = stored_trials(&options(dir.path()).db, "synthetic");
    let last_simplex = trials
        .iter()
        .filter(|t| !matches!(t.role, demcal::store::TrialRole::Jacobian(_)))
        .map(|t| t.iteration)
        .max()
        .unwrap();
    let report_jacobian: Vec<i64> = trials
        .iter()
        .filter(|t| matches!(t.role, demcal::store::TrialRole::Jacobian(_)))
        .map(|t| t.iteration)
        .collect();
    assert!(!report_jacobian.is_empty());
    assert!(
        report_jacobian.iter().all(|i| *i == last_simplex + 1),
        "simplex up to iteration {last_simplex}, report's Jacobian at {report_jacobian:?}"
    );
}

/// Every stored trial of study `name`, in order.
fn stored_trials(db: &demcal::store::Location, name: &str) -> Vec<demcal::store::TrialRow> {
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let store = demcal::store::Store::open(db).await.unwrap();
        let study = store.study(name).await.unwrap().unwrap();
        let trials = store.trials(study.id).await.unwrap();
        store.close().await;
        trials
    })
}

#[test]
fn the_design_stage_then_levenberg_marquardt_recovers_known_parameters() {
    recovers("design-lm", 40);
}

/// A target with one tangential-restitution curve (`points` as JSON) at `speed` m/s.
fn oblique_target(points: &str, speed: &str) -> String {
    format!(
        r#"{{"material":"m","source":"s","density_kg_per_m3":4000,
            "oblique":{{"source":"s","speed_m_per_s":{speed},
            "tangential_restitution":{{"points":{points},"tolerance":0.05}}}}}}"#
    )
}

/// A target with a rebound curve of `[speed, restitution]` pairs (a JSON list).
fn rebound_curve_target(pairs: &str) -> String {
    let pairs: Vec<[f64; 2]> = serde_json::from_str(pairs).unwrap();
    let points: Vec<String> = pairs
        .iter()
        .map(|[v, e]| format!(r#"{{"impact_speed_m_per_s":{v},"restitution":{e}}}"#))
        .collect();
    format!(
        r#"{{"material":"m","source":"s","density_kg_per_m3":2500,
            "rebound":{{"source":"s","curve":[{}]}}}}"#,
        points.join(",")
    )
}

/// A target whose rebound data are `fields` (JSON members).
fn height_curve_target(fields: &str) -> String {
    format!(
        r#"{{"material":"m","source":"s","density_kg_per_m3":2500,
            "rebound":{{"source":"s",{fields}}}}}"#
    )
}

#[test]
fn bad_targets_and_studies_are_one_line_errors_and_create_no_study() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good_target = r#"{"material":"m","source":"s","density_kg_per_m3":7850,
        "tensile":{"youngs_modulus_pa":{"value":2e11}}}"#;
    std::fs::write(d.join("good.json"), good_target).unwrap();
    let cases: &[(&str, &str, &str)] = &[
        (
            "missing-e.json",
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,"tensile":{}}"#,
            "tensile.youngs_modulus_pa",
        ),
        (
            "negative.json",
            r#"{"material":"m","source":"s","density_kg_per_m3":-1,
               "tensile":{"youngs_modulus_pa":{"value":2e11}}}"#,
            "density_kg_per_m3",
        ),
        (
            "unknown.json",
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,"colour":"red",
               "tensile":{"youngs_modulus_pa":{"value":2e11}}}"#,
            "colour",
        ),
        ("not-json.json", "E = 210 GPa", "line 1"),
        // Oblique curves: an angle outside (0°, 90°), unsorted or repeated angles, an empty
        // curve, a speed of 0.
        (
            "grazing.json",
            &oblique_target("[[30, 0.7], [90, 0.9]]", "3.9"),
            "oblique.tangential_restitution.points[1]",
        ),
        (
            "unsorted.json",
            &oblique_target("[[40, 0.7], [30, 0.9]]", "3.9"),
            "oblique.tangential_restitution.points[1]",
        ),
        (
            "repeated.json",
            &oblique_target("[[30, 0.7], [30, 0.9]]", "3.9"),
            "oblique.tangential_restitution.points[1]",
        ),
        (
            "empty.json",
            &oblique_target("[]", "3.9"),
            "oblique.tangential_restitution.points",
        ),
        (
            "still.json",
            &oblique_target("[[30, 0.7]]", "0"),
            "oblique.speed_m_per_s",
        ),
        // Rebound curves (one drop per point): unsorted or repeated speeds, a speed of 0,
        // no points, a speed beyond a fall of 1 km.
        (
            "slower.json",
            &rebound_curve_target("[[1.0, 0.9], [0.5, 0.9]]"),
            "rebound.curve[1].impact_speed_m_per_s",
        ),
        (
            "same-speed.json",
            &rebound_curve_target("[[1.0, 0.9], [1.0, 0.8]]"),
            "rebound.curve[1].impact_speed_m_per_s",
        ),
        (
            "resting.json",
            &rebound_curve_target("[[0.0, 0.9]]"),
            "rebound.curve[0].impact_speed_m_per_s",
        ),
        (
            "no-points.json",
            &rebound_curve_target("[]"),
            "rebound.curve",
        ),
        (
            "meteor.json",
            &rebound_curve_target("[[1e4, 0.5]]"),
            "rebound.curve[0].impact_speed_m_per_s",
        ),
        // Height curves: times that go back, a height above the release, no drop height.
        (
            "backwards.json",
            &height_curve_target(
                r#""drop_height_m":0.02,"height_curve":[[0.01,0.01],[0.005,0.01]]"#,
            ),
            "rebound.height_curve[1]",
        ),
        (
            "rising.json",
            &height_curve_target(r#""drop_height_m":0.02,"height_curve":[[0.01,0.03]]"#),
            "rebound.height_curve[0]",
        ),
        (
            "no-release.json",
            &height_curve_target(r#""height_curve":[[0.01,0.01]]"#),
            "rebound.drop_height_m",
        ),
    ];
    // Measured specimens: a missing file, a column not in the file, a comparison strain
    // beyond a specimen's fracture, a number that is not one, a target value left out with
    // no specimens to take it from.
    let rows: String = (0..20)
        .map(|k| format!("{},{}\n", 0.01 * k as f64, 10.0 * k.min(12) as f64))
        .collect();
    std::fs::write(
        d.join("curve.csv"),
        format!("Strain,Load,d0,L0\n0,0,7,25\n{rows}"),
    )
    .unwrap();
    std::fs::write(
        d.join("nan.csv"),
        format!("Strain,Load,d0,L0\n0,0,7,25\n0.1,x,,\n{rows}"),
    )
    .unwrap();
    let specimen = |file: &str, strain_col: &str, strains: &str| {
        format!(
            r#"{{"material":"m","source":"s","density_kg_per_m3":7850,
            "tensile":{{"youngs_modulus_pa":{{}},"specimens":{{"source":"s","files":["{file}"],
            "columns":{{"strain":"{strain_col}","load":"Load","load_unit_n":1000,
            "diameter_mm":"d0","gauge_length_mm":"L0"}},"strains":{strains},"tolerance":0.03}}}}}}"#
        )
    };
    let missing_file = specimen("absent.csv", "Strain", "[0.05]");
    let missing_column = specimen("curve.csv", "Extension", "[0.05]");
    let beyond = specimen("curve.csv", "Strain", "[0.05, 0.5]");
    let not_a_number = specimen("nan.csv", "Strain", "[0.05]");
    let cases: Vec<(&str, &str, &str)> = cases
        .iter()
        .copied()
        .chain([
            (
                "absent.json",
                missing_file.as_str(),
                "tensile.specimens.files[0]",
            ),
            (
                "column.json",
                missing_column.as_str(),
                "no column 'Extension'",
            ),
            ("beyond.json", beyond.as_str(), "tensile.specimens.strains"),
            ("nan.json", not_a_number.as_str(), "row 3, column 'Load'"),
            (
                "no-value.json",
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                   "tensile":{"youngs_modulus_pa":{"tolerance":0.03}}}"#,
                "tensile.youngs_modulus_pa.value",
            ),
        ])
        .collect();
    for (name, text, field) in cases {
        std::fs::write(d.join(name), text).unwrap();
        let out = demcal_in(&["calibrate", "--target", name], d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
        assert!(err.contains(name) && err.contains(field), "{name}: {err}");
    }
    let inverted = study_text("gauss-newton", 10, 0.1)
        .replace("min = 1e10\nmax = 1e12", "min = 1e12\nmax = 1e10");
    std::fs::write(d.join("inverted.toml"), inverted).unwrap();
    let unknown = format!("colour = \"red\"\n{}", study_text("gauss-newton", 10, 0.1));
    std::fs::write(d.join("unknown.toml"), unknown).unwrap();
    for (name, field) in [
        ("inverted.toml", "parameter[0].max"),
        ("unknown.toml", "colour"),
    ] {
        let out = demcal_in(&["calibrate", "--target", "good.json", "--config", name], d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
        assert!(err.contains(name) && err.contains(field), "{name}: {err}");
    }
    // Bad names, thread counts and output places are refused before the study is written.
    std::fs::write(d.join("blocker"), "a file where a folder should be").unwrap();
    for (args, needle) in [
        (&["--study", ""][..], "study name"),
        (&["--study", "two\nlines"][..], "study name"),
        (&["--workers", "1000000000"][..], "workers"),
        (
            &["--threads-per-worker", "1000000000"][..],
            "threads-per-worker",
        ),
        (&["--out", "blocker/runs"][..], "cannot write here"),
        (&["--report", "blocker/r.json"][..], "cannot write here"),
    ] {
        let mut all = vec!["calibrate", "--target", "good.json"];
        all.extend_from_slice(args);
        let out = demcal_in(&all, d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    // Nothing was written: no database file at all.
    assert!(!d.join("demcal.sqlite").exists());
}

pub(crate) fn best_json(dir: &Path, db: &str) -> serde_json::Value {
    let out = demcal_in(
        &[
            "history",
            "synthetic",
            "--db",
            db,
            "--best",
            "--format",
            "json",
        ],
        dir,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()[0].clone()
}

#[test]
fn a_killed_study_resumes_without_rerunning_and_ends_bit_identical() {
    // A tight stop keeps the study going long enough to be killed in the middle.
    killed_study_resumes_bit_identical(study_text("gauss-newton", 24, 0.01));
}

/// The same with Broyden updates of the Jacobian, which a resumed study rebuilds from the
/// stored trials' residuals.
#[test]
fn a_killed_study_with_broyden_updates_resumes_and_ends_bit_identical() {
    let study = study_text("gauss-newton", 24, 0.01)
        .replace("[optimiser]\n", "[optimiser]\njacobian = \"broyden\"\n");
    assert!(study.contains("jacobian = \"broyden\""));
    killed_study_resumes_bit_identical(study);
}

fn killed_study_resumes_bit_identical(study: String) {
    assert!(study.contains("[optimiser]"));
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let target = synthetic_target(d);
    let target = target.to_str().unwrap();
    std::fs::write(d.join("study.toml"), study).unwrap();
    let args = |db: &str| -> Vec<String> {
        [
            "calibrate",
            "--target",
            target,
            "--config",
            "study.toml",
            "--study",
            "synthetic",
            "--db",
            db,
            "--workers",
            "2",
            "--threads-per-worker",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let whole = Command::new(env!("CARGO_BIN_EXE_demcal"))
        .args(args("whole.sqlite"))
        .current_dir(d)
        .output()
        .unwrap();
    assert!(
        whole.status.success(),
        "{}",
        String::from_utf8_lossy(&whole.stderr)
    );
    let reference = best_json(d, "whole.sqlite");

    let mut child = Command::new(env!("CARGO_BIN_EXE_demcal"))
        .args(args("killed.sqlite"))
        .current_dir(d)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Query the running study until a few trials are done; every query must answer.
    let start = Instant::now();
    let mut done_before: Vec<(i64, String)> = Vec::new();
    let mut queries = 0;
    while start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(100));
        if !d.join("killed.sqlite").exists() {
            continue;
        }
        let out = demcal_in(
            &[
                "history",
                "synthetic",
                "--db",
                "killed.sqlite",
                "--format",
                "json",
            ],
            d,
        );
        if !out.status.success() {
            // The study row may not exist yet in the first instants.
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                err.contains("no study named"),
                "history failed while running: {err}"
            );
            continue;
        }
        queries += 1;
        let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
        let done: Vec<(i64, String)> = rows
            .iter()
            .filter(|r| r["status"] == "done")
            .map(|r| (r["id"].as_i64().unwrap(), r["seconds"].to_string()))
            .collect();
        if done.len() >= 4 {
            done_before = done;
            break;
        }
    }
    // A second process on the running study refuses at once (it computed every trial a
    // second time before), and names the process that runs it.
    let second = demcal_in(
        &args("killed.sqlite")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
        d,
    );
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        child.try_wait().unwrap().is_none(),
        "the study ended: {err}"
    );
    assert_eq!(second.status.code(), Some(1), "{err}");
    assert!(
        err.contains("is being run by process") && err.contains(&format!(":{}", child.id())),
        "{err}"
    );
    child.kill().unwrap(); // SIGKILL
    let _ = child.wait();
    assert!(
        queries >= 1 && done_before.len() >= 4,
        "the study ended before it was killed"
    );
    // The killed process's claim is left in the store; resuming takes it over at once.

    let resumed = demcal_in(
        &[
            "resume",
            "synthetic",
            "--db",
            "killed.sqlite",
            "--workers",
            "2",
        ],
        d,
    );
    let out = String::from_utf8_lossy(&resumed.stdout);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    // Every trial finished before the kill was taken from the store, not run again.
    let stored = out.lines().filter(|l| l.contains("] stored:")).count();
    assert!(stored >= done_before.len(), "{out}");
    let after = demcal_in(
        &[
            "history",
            "synthetic",
            "--db",
            "killed.sqlite",
            "--format",
            "json",
        ],
        d,
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&after.stdout).unwrap();
    for (id, seconds) in &done_before {
        let row = rows
            .iter()
            .find(|r| r["id"].as_i64() == Some(*id))
            .expect("kept");
        assert_eq!(row["status"], "done");
        assert_eq!(
            &row["seconds"].to_string(),
            seconds,
            "trial {id} was run again"
        );
    }
    let best = best_json(d, "killed.sqlite");
    for key in ["bond.micro_modulus_pa", "bond.max_strain", "cost"] {
        let (a, b) = (
            best[key].as_f64().unwrap(),
            reference[key].as_f64().unwrap(),
        );
        assert_eq!(a.to_bits(), b.to_bits(), "{key}: {a} vs {b}");
    }
}

#[test]
fn the_default_study_fits_the_glass_target_within_its_tolerances() {
    // E of soda-lime glass and the 0.97 restitution of glass spheres (Foerster et al. 1994):
    // the main job on the shipped second target, end to end.
    let dir = tempfile::tempdir().unwrap();
    let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("targets/glass.json");
    let report = calibrate(&target, None, None, &options(dir.path())).unwrap();
    println!("{}", report.table());
    assert!(report.trials <= 40, "{} trials", report.trials);
    let e = report
        .quantities
        .iter()
        .find(|q| q.name == "tensile.youngs_modulus_pa")
        .unwrap();
    assert!(
        ((e.simulated - 72e9) / 72e9).abs() < 0.01,
        "E {}",
        e.simulated
    );
    let bounces: Vec<_> = report
        .quantities
        .iter()
        .filter(|q| q.name.starts_with("rebound."))
        .collect();
    assert!(bounces.len() >= 3);
    for q in bounces {
        assert!(
            (q.simulated - 0.97).abs() < 0.02,
            "{}: {}",
            q.name,
            q.simulated
        );
    }
    // The history's largest |residual| of the best trial is the report's.
    let out = demcal_in(
        &["history", "glass", "--best", "--format", "json"],
        dir.path(),
    );
    let best: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let largest = report
        .quantities
        .iter()
        .fold(0.0f64, |m, q| m.max(q.residual.abs()));
    assert_eq!(
        best[0]["largest_residual"].as_f64(),
        Some(largest),
        "{best}"
    );
}

/// A small bonded sphere dropped on a Hertzian floor with viscoelastic damping.
fn rebound_study(max_trials: usize) -> String {
    format!(
        r#"
[optimiser]
max_trials = {max_trials}
stop_at = 0.05

[[parameter]]
name = "contact.viscoelastic_time_s"
min = 1e-8
max = 1e-4
start = 3e-7

[experiments.drop]
experiment = "drop"
[experiments.drop.specimen]
particles = 400
mean_radius_mm = 0.3
seed = 2
shape = "sphere"
dims = {{ radius_mm = 1.6 }}
[experiments.drop.bond]
search_radius = 1.2
micro_modulus_pa = 2.0e11
damping_ratio = 0.5
max_strain = 0.01
[experiments.drop.contact]
law = "hertz"
modulus_pa = 1e9
viscoelastic_time_s = 1e-6
[experiments.drop.drop]
height_mm = 20.0
bounces = 3
"#
    )
}

#[test]
fn a_synthetic_rebound_curve_over_ten_times_in_speed_is_fitted_by_the_viscoelastic_floor() {
    const TRUE_TIME: f64 = 1e-6;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let placeholder = Target::parse(
        r#"{"material":"synthetic","source":"simulated","density_kg_per_m3":7850,
            "rebound":{"source":"simulated","curve":[
                {"impact_speed_m_per_s":0.3,"restitution":0.9},
                {"impact_speed_m_per_s":0.6,"restitution":0.9},
                {"impact_speed_m_per_s":1.2,"restitution":0.9},
                {"impact_speed_m_per_s":2.0,"restitution":0.9},
                {"impact_speed_m_per_s":3.0,"restitution":0.9}]}}"#,
        Path::new("synthetic.json"),
    )
    .unwrap();
    let study_path = d.join("study.toml");
    std::fs::write(&study_path, rebound_study(20)).unwrap();
    let study = Study::load(&study_path, &placeholder).unwrap();
    let pool = two_threads();
    let obj = Objective::prepare(study, placeholder, &study_path, &pool).unwrap();
    let t = obj.run(&[TRUE_TIME], &pool).unwrap();
    let drop = t.metrics.drop.as_ref().unwrap();
    // One drop per point: the curve spans 10× in impact speed, and the viscoelastic floor
    // loses more at speed (1 − e grows as v^(1/5)).
    let speeds = &drop.impact_speeds_m_per_s;
    assert_eq!(speeds.len(), 5, "{speeds:?}");
    assert!(speeds[4] / speeds[0] >= 9.99, "{speeds:?}");
    assert!(
        drop.restitution.windows(2).all(|w| w[1] < w[0]),
        "e(v) falls: {:?}",
        drop.restitution
    );
    println!("v {speeds:?}\ne {:?}", drop.restitution);
    let e: Vec<serde_json::Value> = drop.restitution.iter().map(|x| (*x).into()).collect();
    let v: Vec<serde_json::Value> = drop
        .impact_speeds_m_per_s
        .iter()
        .map(|x| (*x).into())
        .collect();
    let points: Vec<String> = v
        .iter()
        .zip(&e)
        .map(|(v, e)| format!(r#"{{"impact_speed_m_per_s":{v},"restitution":{e}}}"#))
        .collect();
    let target = d.join("rebound.json");
    std::fs::write(
        &target,
        format!(
            r#"{{"material":"synthetic","source":"demcal, A = 1e-6 s","density_kg_per_m3":7850,
                "rebound":{{"source":"simulated","tolerance":0.001,"curve":[{}]}}}}"#,
            points.join(",")
        ),
    )
    .unwrap();
    let report = calibrate(&target, Some(&study_path), Some("rebound"), &options(d)).unwrap();
    println!("{}", report.table());
    let a = report.parameters[0].value;
    assert!(((a - TRUE_TIME) / TRUE_TIME).abs() < 0.01, "A = {a}");
    assert!(report.quantities.len() == e.len() && report.within_tolerance);
}

#[test]
fn processes_opening_a_new_database_at_once_all_succeed() {
    // A study creates its database and migrates it while `history` queries may already open
    // the file; every opener must find it migrated exactly once. An empty file is the state
    // in the first instant.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for round in 0..8 {
        let db = format!("fresh{round}.sqlite");
        std::fs::write(d.join(&db), b"").unwrap();
        let children: Vec<_> = (0..8)
            .map(|_| {
                Command::new(env!("CARGO_BIN_EXE_demcal"))
                    .args(["history", "--db", &db, "--format", "json", "nobody"])
                    .current_dir(d)
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        for child in children {
            let out = child.wait_with_output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                err.contains("no study named"),
                "round {round}: a concurrent open failed: {err}"
            );
        }
    }
    // A database that a newer program has migrated further is refused, not used.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let url = format!("sqlite:{}", d.join("fresh0.sqlite").display());
        let pool = sqlx::SqlitePool::connect(&url).await.unwrap();
        sqlx::query(
            "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
             VALUES (9999, 'from the future', TRUE, x'00', 0)",
        )
        .execute(&pool)
        .await
        .unwrap();
        pool.close().await;
    });
    let out = demcal_in(
        &[
            "history",
            "--db",
            "fresh0.sqlite",
            "--format",
            "json",
            "nobody",
        ],
        d,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(matches!(out.status.code(), Some(1 | 2)), "{err}");
    assert!(
        err.contains("migrating fresh0.sqlite") && err.contains("9999") && err.lines().count() == 1,
        "{err}"
    );
}

/// A small random block sheared into its elastic range only: G identifies κ = k_s / k_t.
const SHEAR_STUDY: &str = r#"
[optimiser]
method = "gauss-newton"
max_trials = 12
stop_at = 0.1

[[parameter]]
name = "bond.shear_ratio"
min = 0.1
max = 2.0
start = 0.3
when = "shear_modulus_pa"

[experiments.shear]
experiment = "shear"
[experiments.shear.specimen]
particles = 1200
mean_radius_mm = 0.4
seed = 3
aspect = [2.0, 2.0, 1.0]
shape = "shear-block"
dims = { x_mm = 8.0, y_mm = 8.0, z_mm = 4.0 }
[experiments.shear.bond]
search_radius = 1.2
micro_modulus_pa = 2e11
max_strain = 0.01
[experiments.shear.contact]
friction = 0.3
[experiments.shear.shear]
velocity_m_per_s = [0.2, 0.0, 0.0]
ramp_s = 2e-5
clamp_length_mm = 1.0
max_strain = 0.0015
sample_every = 20
"#;

#[test]
fn a_shear_modulus_target_is_met_through_the_shear_ratio() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let study_path = d.join("shear.toml");
    std::fs::write(&study_path, SHEAR_STUDY).unwrap();
    // The modulus the block has at κ = 0.8 becomes the target; the study starts at 0.3.
    let placeholder = Target::parse(
        r#"{"material":"synthetic","source":"placeholder","density_kg_per_m3":7850,
            "shear":{"shear_modulus_pa":{"value":1e10}}}"#,
        Path::new("placeholder.json"),
    )
    .unwrap();
    let study = Study::load(&study_path, &placeholder).unwrap();
    let pool = two_threads();
    let obj = Objective::prepare(study, placeholder, &study_path, &pool).unwrap();
    let at = |kappa: f64| {
        let t = obj.run(&[kappa], &pool).unwrap();
        assert_eq!(t.residuals[0].name, "shear.shear_modulus_pa");
        t.metrics.shear.unwrap().shear_modulus_pa.unwrap()
    };
    let (g_low, g_true) = (at(0.3), at(0.8));
    // Stiffer shear springs give a stiffer block (G grows with κ, as G = κE/2 does for
    // the simple cubic lattice).
    assert!(
        g_true > 1.2 * g_low,
        "G(0.3) = {g_low:e}, G(0.8) = {g_true:e}"
    );
    let target = d.join("shear.json");
    std::fs::write(
        &target,
        format!(
            r#"{{"material":"synthetic","source":"demcal at kappa = 0.8","density_kg_per_m3":7850,
                "shear":{{"shear_modulus_pa":{{"value":{g_true:e},"tolerance":0.01}}}}}}"#
        ),
    )
    .unwrap();
    let opts = Options {
        db: d.join("shear.sqlite").into(),
        workers: Some(1),
        threads_per_worker: Some(2),
        out: d.join("runs"),
        report: None,
        allow_changed_config: false,
        observer: None,
    };
    let report = calibrate(&target, Some(&study_path), Some("shear"), &opts).unwrap();
    let kappa = report.parameters[0].value;
    assert!(
        (kappa - 0.8).abs() < 0.02,
        "κ = {kappa}\n{}",
        report.table()
    );
    assert!(report.trials <= 12, "{} trials", report.trials);
}

#[test]
fn an_unreachable_poisson_ratio_is_said_up_front_and_does_not_drag_e_off() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The review's aluminium case: pairwise bonds cannot give ν = 0.33.
    std::fs::write(
        d.join("aluminium.json"),
        r#"{"material":"aluminium","source":"test case of the review: E = 68.9 GPa, nu = 0.33",
            "density_kg_per_m3":2700,
            "tensile":{"youngs_modulus_pa":{"value":6.89e10},
                       "poisson_ratio":{"value":0.33,"tolerance":0.05}}}"#,
    )
    .unwrap();
    let out = demcal_in(
        &[
            "calibrate",
            "--target",
            "aluminium.json",
            "--report",
            "report.json",
        ],
        d,
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let note = text
        .lines()
        .find(|l| l.starts_with("note: tensile.poisson_ratio = 0.33 cannot be reached"));
    assert!(note.is_some(), "{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["unreachable"][0]["name"], "tensile.poisson_ratio");
    let names: Vec<&str> = report["quantities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, vec!["tensile.youngs_modulus_pa"], "ν is not fitted");
    assert_eq!(report["within_tolerance"], true, "E is met: {text}");
}

/// Friction and floor damping of one sphere against sliding-regime curves made by the
/// simulator at known values (no noise): recovered to 2 %. (With angles in the sticking
/// regime and the tangential stiffness ratio free as well, Gauss–Newton from the default
/// start stops in a local minimum: the sticking regime's cost is not convex in k_t/k_n.)
#[test]
fn oblique_impact_curves_made_at_known_contact_parameters_are_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let angles = [60.0, 70.0, 80.0];
    let sphere = |contact: &str, angles: &str| {
        format!(
            r#"experiment = "oblique"
[specimen]
particles = 1
shape = "sphere"
dims = {{ radius_mm = 2.5 }}
[material]
density_kg_per_m3 = 4000
[bond]
search_radius = 1.2
micro_modulus_pa = 2.0e11
max_strain = 0.01
[contact]
{contact}
[oblique]
speed_m_per_s = 3.9
angles_deg = {angles}
"#
        )
    };
    let truth = sphere(
        "damping_ratio = 0.03\nfriction = 0.15",
        &format!("{angles:?}"),
    );
    std::fs::write(d.join("truth.toml"), truth).unwrap();
    let out = demcal_in(&["run", "truth.toml", "--out", "runs"], d);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("runs/0001-oblique/summary.json")).unwrap(),
    )
    .unwrap();
    let curve = |key: &str| -> String {
        let values = summary[key].as_array().unwrap();
        let points: Vec<String> = angles
            .iter()
            .zip(values)
            .map(|(a, v)| format!("[{a}, {}]", v.as_f64().unwrap()))
            .collect();
        format!("[{}]", points.join(", "))
    };
    let target = format!(
        r#"{{"material":"synthetic","source":"demcal run truth.toml","density_kg_per_m3":4000,
            "oblique":{{"source":"demcal run truth.toml","speed_m_per_s":3.9,
            "tangential_restitution":{{"points":{},"tolerance":0.01}},
            "rebound_angle_deg":{{"points":{},"tolerance":0.5}}}}}}"#,
        curve("tangential_restitution"),
        curve("rebound_angle_deg")
    );
    std::fs::write(d.join("synthetic.json"), target).unwrap();
    let study = format!(
        r#"[optimiser]
method = "gauss-newton"
max_trials = 30
stop_at = 0.01
[[parameter]]
name = "contact.friction"
min = 0.0
max = 1.0
[[parameter]]
name = "contact.damping_ratio"
min = 0.0
max = 0.9
[experiments.oblique]
{}"#,
        sphere("damping_ratio = 0.1\nfriction = 0.1", "[30.0]")
            .replace("[specimen]", "[experiments.oblique.specimen]")
            .replace("[material]", "[experiments.oblique.material]")
            .replace("[bond]", "[experiments.oblique.bond]")
            .replace("[contact]", "[experiments.oblique.contact]")
            .replace("[oblique]", "[experiments.oblique.oblique]")
    );
    std::fs::write(d.join("study.toml"), study).unwrap();
    let out = demcal_in(
        &[
            "calibrate",
            "--target",
            "synthetic.json",
            "--config",
            "study.toml",
            "--report",
            "r.json",
        ],
        d,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    let text = report.to_string();
    for (name, truth) in [("contact.friction", 0.15), ("contact.damping_ratio", 0.03)] {
        let v = report["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{name} not in {text}"))["value"]
            .as_f64()
            .unwrap();
        assert!(
            (v - truth).abs() < 0.02 * truth,
            "{name}: {v} against {truth}"
        );
    }
    assert!(report["trials"].as_u64().unwrap() <= 30);
}

#[test]
fn the_alumina_on_glass_target_is_met_at_every_fitted_angle() {
    // Kharaz, Gorham & Salman 2001: one smooth sphere with a linear contact follows the
    // tangential restitution within 0.05, the rebound angle within 3° and the spin within
    // 15 % at every measured angle from 20°, and friction comes out near the paper's own
    // sliding fit (about 0.09).
    let dir = tempfile::tempdir().unwrap();
    let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("targets/alumina-on-glass.json");
    let out = demcal_in(
        &[
            "calibrate",
            "--target",
            target.to_str().unwrap(),
            "--report",
            "r.json",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("r.json")).unwrap()).unwrap();
    let text = report.to_string();
    for r in report["quantities"]
        .as_array()
        .unwrap_or_else(|| panic!("{text}"))
    {
        let name = r["name"].as_str().unwrap();
        let (target, simulated) = (
            r["target"].as_f64().unwrap(),
            r["simulated"].as_f64().unwrap(),
        );
        let angle: f64 = name
            .split('@')
            .nth(1)
            .unwrap()
            .trim_end_matches('°')
            .parse()
            .unwrap();
        let off = (simulated - target).abs();
        if name.contains("rebound_angle") {
            assert!(off < 3.0, "{name}: {simulated} against {target}");
        } else if name.contains("spin") {
            assert!(off < 0.15 * target, "{name}: {simulated} against {target}");
        } else {
            assert!(off < 0.05, "{name}: {simulated} against {target}");
        }
        assert!(angle >= 20.0, "{name} is fitted below 20°");
    }
    let friction = report["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "contact.friction")
        .unwrap_or_else(|| panic!("no friction in {text}"));
    let mu = friction["value"].as_f64().unwrap();
    assert!((0.08..0.11).contains(&mu), "μ = {mu}");
    assert_eq!(friction["status"], "identified", "{friction}");
    // With e_n near 1 the floor damping is barely constrained: its interval would cover
    // most of [0, 0.9], so it is reported not identified, without an interval.
    let damping = report["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "contact.damping_ratio")
        .unwrap();
    assert_eq!(damping["status"], "not-identified", "{damping}");
    assert!(damping["ci95"].is_null());
    // The target's own study runs only the impacts, within 30 trials.
    assert!(
        report["trials"].as_u64().unwrap() <= 30,
        "{}",
        report["trials"]
    );
}

/// The shipped steel target reads its three specimens and gets, by its ISO 6892-1 rules,
/// the ranges the data's own summary gives (the reference facts: E 190–220 GPa, upper
/// yield 450–524 MPa, Rm 737–776 MPa, strain at maximum force 0.098–0.124, elongation after
/// fracture 18.5–27.2 %); the target's values are the specimens' means.
#[test]
fn the_steel_target_reads_its_specimens_and_their_iso_properties() {
    let target = Target::load(Path::new("targets/steel.json")).unwrap();
    let t = target.tensile.as_ref().unwrap();
    let curves = t.specimens.as_ref().unwrap();
    assert_eq!(curves.specimens.len(), 3);
    for s in &curves.specimens {
        let p = &s.properties;
        eprintln!("{}: {p:?}", s.file);
        // E below yield: 10–40 % of ReL (Rp0.2 without a yield point); a steel's ~206 GPa,
        // each specimen within the ±20 % its few samples there (10 to 27) allow.
        assert!(
            (1.65e11..2.5e11).contains(&p.youngs_modulus_pa),
            "{}: E {}",
            s.file,
            p.youngs_modulus_pa
        );
        let fit = p.modulus_fit.as_ref().expect("E's window");
        let (a, b) = fit.samples;
        assert_eq!(Some(fit.reference_pa), p.lower_yield_pa, "{}", s.file);
        assert!(
            s.stress[a] >= 0.1 * fit.reference_pa && s.stress[b] <= 0.4 * fit.reference_pa,
            "{}: {fit:?}",
            s.file
        );
        assert!(
            (7.37e8..=7.77e8).contains(&p.tensile_strength_pa),
            "{}: Rm",
            s.file
        );
        let yield_strength = p.upper_yield_pa.or(p.lower_yield_pa).unwrap();
        assert!(
            (4.3e8..=5.25e8).contains(&yield_strength),
            "{}: yield {yield_strength}",
            s.file
        );
        let a = p.strain_at_break.unwrap();
        assert!((0.184..=0.273).contains(&a), "{}: A {a}", s.file);
        let at_peak = p.uniform_elongation + p.tensile_strength_pa / p.youngs_modulus_pa;
        assert!(
            (0.095..=0.125).contains(&at_peak),
            "{}: strain at Rm {at_peak}",
            s.file
        );
    }
    let mean_e = curves.mean(|p| Some(p.youngs_modulus_pa)).unwrap();
    assert!((2.0e11..2.15e11).contains(&mean_e), "mean E {mean_e}");
    let mean_rm = curves
        .specimens
        .iter()
        .map(|s| s.properties.tensile_strength_pa)
        .sum::<f64>()
        / 3.0;
    assert_eq!(t.tensile_strength_pa.as_ref().unwrap().value, mean_rm);
    // The band: every comparison strain has all three specimens, and the band is narrow
    // against the stress where the curves agree (the hardening range).
    for ((e, (mean, half)), _) in curves.strains.iter().zip(curves.band()).zip(0..) {
        assert!(
            mean > 0.0 && half >= 0.0 && half < 0.2 * mean,
            "ε {e}: {mean} ± {half}"
        );
    }
}

/// The five parameters of `calibration/five-parameters.toml` at which its synthetic target
/// is made: micro-modulus, search radius, break strain, contact damping ratio, friction.
const FIVE_TRUTH: [(&str, f64); 5] = [
    ("bond.micro_modulus_pa", 1.6e11),
    ("bond.search_radius", 1.3),
    ("bond.max_strain", 3e-3),
    ("contact.damping_ratio", 0.1),
    ("contact.friction", 0.2),
];

/// The five-parameter study's target made by the simulator at `FIVE_TRUTH`, each simulated
/// value multiplied by `1 + noise × z` with `z` a fixed list of standard normal deviates,
/// written into `dir`; and the study file's path. With noise, every tolerance is the noise
/// (relative): the report reads tolerances as standard deviations.
fn five_parameter_target(dir: &Path, noise: f64) -> (PathBuf, PathBuf) {
    let study_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/five-parameters.toml");
    let speeds = [0.3, 1.0, 3.0];
    let angles = [20.0, 30.0, 45.0, 60.0, 75.0];
    let points = |value: f64| -> String {
        let p: Vec<String> = angles.iter().map(|a| format!("[{a}, {value}]")).collect();
        format!("[{}]", p.join(","))
    };
    let rebound = |e: &[f64]| -> String {
        let p: Vec<String> = speeds
            .iter()
            .zip(e)
            .map(|(v, e)| format!(r#"{{"impact_speed_m_per_s":{v},"restitution":{e}}}"#))
            .collect();
        p.join(",")
    };
    // (relative tolerance, restitution's absolute one (e ≈ 0.75), oblique curves' own,
    // whether those are relative)
    let (relative, absolute, tangential, angle, oblique_relative) = if noise > 0.0 {
        (noise, noise * 0.75, noise, noise, true)
    } else {
        (0.01, 0.01, 0.01, 0.5, false)
    };
    let text =
        |e: f64, nu: f64, rm: f64, [ucs, bts]: [f64; 2], rest: &[f64], tr: &str, ra: &str| {
            format!(
                r#"{{"material":"synthetic","source":"demcal at the parameters of FIVE_TRUTH",
            "density_kg_per_m3":7850,
            "tensile":{{"youngs_modulus_pa":{{"value":{e:e},"tolerance":{relative}}},
                        "poisson_ratio":{{"value":{nu},"tolerance":{}}},
                        "tensile_strength_pa":{{"value":{rm:e},"tolerance":{relative}}}}},
            "compression":{{"strength_pa":{{"value":{ucs:e},"tolerance":{relative}}}}},
            "brazilian":{{"tensile_strength_pa":{{"value":{bts:e},"tolerance":{relative}}}}},
            "rebound":{{"source":"simulated","tolerance":{absolute},"curve":[{}]}},
            "oblique":{{"source":"simulated","speed_m_per_s":3.9,
                "tangential_restitution":{{"points":{tr},"tolerance":{tangential},
                    "relative":{oblique_relative}}},
                "rebound_angle_deg":{{"points":{ra},"tolerance":{angle},
                    "relative":{oblique_relative}}}}}}}"#,
                relative.max(0.02),
                rebound(rest)
            )
        };
    let placeholder = Target::parse(
        &text(
            2e11,
            0.15,
            3e8,
            [1e9, 1.5e8],
            &[0.8; 3],
            &points(0.5),
            &points(30.0),
        ),
        Path::new("placeholder.json"),
    )
    .unwrap();
    let study = Study::load(&study_path, &placeholder).unwrap();
    assert_eq!(
        study
            .parameters
            .iter()
            .map(|p| p.name.key())
            .collect::<Vec<_>>(),
        FIVE_TRUTH.map(|t| t.0).to_vec()
    );
    let pool = two_threads();
    let obj = Objective::prepare(study, placeholder, &study_path, &pool).unwrap();
    let t = obj.run(&FIVE_TRUTH.map(|t| t.1), &pool).unwrap();
    let m = &t.metrics;
    // Fixed deviates (Box–Muller of a fixed sequence), so that the noisy target is the same
    // in every run.
    let z = [
        0.53, -1.21, 0.87, 0.12, -0.44, 1.63, -0.95, 0.31, -0.07, 1.04, -1.48, 0.66, 0.25, -0.58,
        0.91, -0.19,
    ];
    let mut k = 0;
    let mut noisy = |v: f64| {
        k += 1;
        v * (1.0 + noise * z[(k - 1) % z.len()])
    };
    let tensile = m.tensile.as_ref().unwrap();
    let e = noisy(tensile.youngs_modulus_pa.unwrap());
    let nu = noisy(tensile.poisson_ratio.unwrap());
    let rm = noisy(tensile.tensile_strength_pa.unwrap());
    let ucs = noisy(m.compression.as_ref().unwrap().strength_pa.unwrap());
    let bts = noisy(m.brazilian.as_ref().unwrap().tensile_strength_pa.unwrap());
    let rest: Vec<f64> = m
        .drop
        .as_ref()
        .unwrap()
        .restitution
        .iter()
        .map(|e| noisy(*e))
        .collect();
    let oblique = m.oblique.as_ref().unwrap();
    let mut curve = |values: &[f64]| -> String {
        let p: Vec<String> = angles
            .iter()
            .zip(values)
            .map(|(a, v)| format!("[{a}, {}]", noisy(*v)))
            .collect();
        format!("[{}]", p.join(","))
    };
    let tr = curve(&oblique.tangential_restitution);
    let ra = curve(&oblique.rebound_angle_deg);
    let path = dir.join("five.json");
    std::fs::write(&path, text(e, nu, rm, [ucs, bts], &rest, &tr, &ra)).unwrap();
    println!(
        "target ({noise} noise): {}",
        std::fs::read_to_string(&path).unwrap()
    );
    (path, study_path)
}

/// Calibrate the five-parameter study against its synthetic target with `method` (and
/// `design_points`), in `dir`; the report.
fn five_parameter_fit(
    dir: &Path,
    target: &Path,
    study_path: &Path,
    method: &str,
    design_points: Option<usize>,
) -> demcal::calibration::report::Report {
    let text = std::fs::read_to_string(study_path).unwrap();
    let mut text = text.replace("method = \"design-lm\"", &format!("method = \"{method}\""));
    if method != "design-lm" {
        text = text.replace("design_points = 10\n", "");
    } else if let Some(n) = design_points {
        text = text.replace("design_points = 10", &format!("design_points = {n}"));
    }
    let name = format!("{method}-{}", design_points.unwrap_or(0));
    let study = dir.join(format!("{name}.toml"));
    std::fs::write(&study, text).unwrap();
    calibrate(target, Some(&study), Some(&name), &options(dir)).unwrap()
}

/// The five-parameter study as shipped against its target with `noise`, in a temp dir
/// (returned with the report, which is printed).
fn five_parameter_study(noise: f64) -> (tempfile::TempDir, demcal::calibration::report::Report) {
    let dir = tempfile::tempdir().unwrap();
    let (target, study) = five_parameter_target(dir.path(), noise);
    let report = five_parameter_fit(dir.path(), &target, &study, "design-lm", None);
    println!("{}", report.table());
    (dir, report)
}

/// The trial at which every quantity of the study first lay within its tolerance, from the
/// history (0: never).
fn first_within_tolerance(dir: &Path, study: &str) -> usize {
    let out = demcal_in(&["history", study, "--format", "json"], dir);
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    rows.iter()
        .find(|r| r["largest_residual"].as_f64().is_some_and(|x| x <= 1.0))
        .and_then(|r| r["sequence"].as_u64())
        .unwrap_or(0) as usize
}

/// The error of a recovered parameter: relative, or for the search radius a share of the
/// study's range (1.05 to 1.5).
fn five_parameter_error(key: &str, value: f64, truth: f64) -> f64 {
    if key == "bond.search_radius" {
        (value - truth) / (1.5 - 1.05)
    } else {
        (value - truth) / truth
    }
}

/// Synthetic recovery of all five micro-parameters by the study's own optimiser (long: about
/// 12 minutes on 2 cores; `cargo test --release -- --ignored five_parameters_are
/// --nocapture`). The compression and Brazilian tests give the search radius its own lever
/// (UCS over the Brazilian strength), so it no longer trades against the micro-modulus.
#[test]
#[ignore]
fn five_parameters_are_recovered_from_a_synthetic_target() {
    let (dir, report) = five_parameter_study(0.0);
    let d = dir.path();
    for (p, (name, truth)) in report.parameters.iter().zip(FIVE_TRUTH) {
        let error = five_parameter_error(name, p.value, truth);
        println!(
            "{name}: {} against {truth} ({:+.2} %)",
            p.value,
            100.0 * error
        );
    }
    println!(
        "{} trials; every quantity within tolerance first at trial {}",
        report.trials,
        first_within_tolerance(d, "design-lm-0")
    );
    assert!(report.trials <= 60);
    // Each parameter within 2 %, the radius within 1 % of its range.
    for (p, (name, truth)) in report.parameters.iter().zip(FIVE_TRUTH) {
        let error = five_parameter_error(name, p.value, truth).abs();
        let floor = if name == "bond.search_radius" {
            0.01
        } else {
            0.02
        };
        assert!(
            error <= floor,
            "{name}: {:.2} % off, floor {:.0} %\n{}",
            100.0 * error,
            100.0 * floor,
            report.table()
        );
    }
    assert!(report.within_tolerance, "{}", report.table());
}

/// The optimisers compared on the five-parameter problem: trials until every quantity is
/// within its tolerance, and the parameters' errors at the end (long: about 6 minutes on
/// 2 cores; `cargo test --release -- --ignored optimisers_compared --nocapture`).
#[test]
#[ignore]
fn optimisers_compared_on_the_five_parameter_problem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (target, study) = five_parameter_target(d, 0.0);
    let mut table = String::from("| method | trials | first within tolerance | largest error |\n");
    for (method, design) in [
        ("gauss-newton", None),
        ("nelder-mead", None),
        ("design-lm", Some(5)),
        ("design-lm", Some(10)),
        ("design-lm", Some(20)),
    ] {
        let report = five_parameter_fit(d, &target, &study, method, design);
        let name = format!("{method}-{}", design.unwrap_or(0));
        let worst = report
            .parameters
            .iter()
            .zip(FIVE_TRUTH)
            .map(|(p, (key, truth))| (five_parameter_error(key, p.value, truth).abs(), key))
            .fold((0.0, ""), |a, b| if b.0 > a.0 { b } else { a });
        table += &format!(
            "| {name} | {} | {} | {:.1} % ({}) |\n",
            report.trials,
            first_within_tolerance(d, &name),
            100.0 * worst.0,
            worst.1
        );
        println!("{name}:\n{}", report.table());
    }
    println!("{table}");
}

/// The five-parameter target with 5 % noise on every value: every interval the report gives
/// holds the true value, and a parameter without one is one the report calls not identified
/// (long: about 100 s on 2 cores;
/// `cargo test --release -- --ignored five_parameters_with_noise --nocapture`).
#[test]
#[ignore]
fn five_parameters_with_noise_land_within_their_intervals() {
    use demcal::calibration::report::ParameterStatus;
    let (_dir, report) = five_parameter_study(0.05);
    let mut outside = Vec::new();
    let mut without = Vec::new();
    for (p, (name, truth)) in report.parameters.iter().zip(FIVE_TRUTH) {
        println!(
            "{name}: {} against {truth}, interval {:?} ({:?})",
            p.value, p.ci95, p.status
        );
        match p.ci95 {
            Some([lo, hi]) if lo <= truth && truth <= hi => {}
            Some(_) => outside.push(name),
            None => {
                assert_eq!(p.status, ParameterStatus::NotIdentified, "{name}");
                without.push(name);
            }
        }
    }
    assert!(outside.is_empty(), "outside their intervals: {outside:?}");
    // Only the pair that E and Rm fix together may go without an interval.
    assert!(
        without
            .iter()
            .all(|n| ["bond.micro_modulus_pa", "bond.search_radius"].contains(n)),
        "not identified: {without:?}"
    );
}

/// One sphere on a linear floor: its height over time in one drop, sampled by the simulator
/// at a known damping ratio, gives that ratio back.
#[test]
fn a_height_over_time_curve_made_at_a_known_floor_damping_gives_it_back() {
    const TRUE_DAMPING: f64 = 0.2;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 40 samples, 4 ms apart: the fall from 20 mm (64 ms) and two rebounds.
    let times: Vec<f64> = (1..=40).map(|k| 0.004 * k as f64).collect();
    let target_text = |heights: &[f64]| {
        let samples: Vec<String> = times
            .iter()
            .zip(heights)
            .map(|(t, h)| format!("[{t}, {h}]"))
            .collect();
        format!(
            r#"{{"material":"synthetic","source":"simulated","density_kg_per_m3":7850,
            "rebound":{{"source":"demcal at a floor damping ratio of 0.2","tolerance":0.002,
                "drop_height_m":0.02,"height_curve":[{}]}}}}"#,
            samples.join(",")
        )
    };
    let study = r#"
[optimiser]
max_trials = 20
stop_at = 0.05

[[parameter]]
name = "contact.damping_ratio"
min = 0.0
max = 0.9
start = 0.05

[experiments.drop]
experiment = "drop"
[experiments.drop.specimen]
particles = 1
shape = "sphere"
dims = { radius_mm = 2.5 }
[experiments.drop.bond]
search_radius = 1.2
micro_modulus_pa = 2.0e11
max_strain = 0.01
[experiments.drop.contact]
modulus_pa = 2.0e11
damping_ratio = 0.05
[experiments.drop.drop]
height_mm = 20.0
"#;
    let study_path = d.join("study.toml");
    std::fs::write(&study_path, study).unwrap();
    // A placeholder target to prepare the study with: a touch of the floor and a bounce.
    let mut bounce = [0.01; 40];
    bounce[1] = 0.0;
    let placeholder = Target::parse(&target_text(&bounce), Path::new("p.json")).unwrap();
    let pool = two_threads();
    let s = Study::load(&study_path, &placeholder).unwrap();
    let obj = Objective::prepare(s, placeholder, &study_path, &pool).unwrap();
    let t = obj.run(&[TRUE_DAMPING], &pool).unwrap();
    let heights: Vec<f64> = t
        .residuals
        .iter()
        .filter(|r| r.name.starts_with("rebound.height@"))
        .map(|r| r.simulated)
        .collect();
    assert_eq!(heights.len(), 40);
    // The curve falls from 20 mm to the floor by 64 ms (free fall: √(2h/g)) and rises again.
    let fall = (2.0 * 0.02 / 9.81f64).sqrt();
    for (t, h) in times.iter().zip(&heights) {
        if *t < fall - 1e-3 {
            let free = 0.02 - 0.5 * 9.81 * t * t;
            // Read between samples of the flight's parabola: within 1e-4 of the drop.
            assert!((h - free).abs() < 2e-6, "at {t} s: {h} against {free}");
        }
    }
    let apex = heights.iter().skip(17).fold(0.0f64, |m, h| m.max(*h));
    assert!(apex > 0.002 && apex < 0.015, "first rebound's apex {apex}");
    let target = d.join("curve.json");
    std::fs::write(&target, target_text(&heights)).unwrap();
    let report = calibrate(&target, Some(&study_path), Some("curve"), &options(d)).unwrap();
    println!("{}", report.table());
    let z = report.parameters[0].value;
    assert!(((z - TRUE_DAMPING) / TRUE_DAMPING).abs() < 0.01, "ζ = {z}");
    assert!(report.within_tolerance);
}
