//! Every kind of virtual test has all its parts: an example file, a target section, metrics
//! that survive the store, and a place in stored studies. A kind added to
//! `ExperimentKind::ALL` without one of them fails here (or, for the `match` below, does not
//! compile), instead of silently dropping out of stored and resumed studies.

use demcal::calibration::objective::TrialMetrics;
use demcal::calibration::study::Study;
use demcal::calibration::target::Target;
use demcal::experiment::fit::{Metrics, SizeMetrics, TrialRun};
use demcal::run::{ExperimentFile, ExperimentKind};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The example experiment file of a kind (`examples/<kind>-<material>.toml`).
fn example(kind: ExperimentKind) -> ExperimentFile {
    let prefix = format!("{kind}-");
    let mut names: Vec<String> = std::fs::read_dir(root().join("examples"))
        .expect("examples/")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with(&prefix) && n.ends_with(".toml"))
        .collect();
    names.sort();
    let name = names
        .first()
        .unwrap_or_else(|| panic!("{kind}: no examples/{kind}-*.toml"));
    ExperimentFile::load(&root().join("examples").join(name))
        .unwrap_or_else(|e| panic!("{kind}: {name}: {e}"))
}

/// A small target with data for this kind only.
fn target_for(kind: ExperimentKind) -> Target {
    let section = match kind {
        ExperimentKind::Tensile => r#""tensile":{"youngs_modulus_pa":{"value":2.1e11}}"#,
        ExperimentKind::Drop => r#""rebound":{"source":"s","restitution":0.9}"#,
        ExperimentKind::Shear => r#""shear":{"shear_modulus_pa":{"value":8e10}}"#,
        ExperimentKind::Oblique => {
            r#""oblique":{"source":"s","speed_m_per_s":3.9,
                "tangential_restitution":{"points":[[20,0.9],[40,0.6]],"tolerance":0.05}}"#
        }
        ExperimentKind::Compression => r#""compression":{"strength_pa":{"value":2e8}}"#,
        ExperimentKind::Brazilian => r#""brazilian":{"tensile_strength_pa":{"value":9.3e6}}"#,
    };
    let json = format!(r#"{{"material":"m","source":"s","density_kg_per_m3":7850,{section}}}"#);
    Target::parse(&json, Path::new("t.json")).unwrap_or_else(|e| panic!("{kind}: {e}"))
}

#[test]
fn every_kind_has_a_file_a_target_section_metrics_and_a_stored_study_slot() {
    for kind in ExperimentKind::ALL {
        let file = example(kind);
        assert_eq!(file.kind(), kind);

        // The target: its section is found by kind, fitted, and kept by the stored form.
        let target = target_for(kind);
        let section = target.section(kind).expect("a section");
        assert_eq!(section.kind(), kind);
        assert!(target.needs(kind), "{kind}: the section is not fitted");
        let stored: Target = serde_json::from_str(&serde_json::to_string(&target).unwrap())
            .unwrap_or_else(|e| panic!("{kind}: stored target: {e}"));
        assert_eq!(stored, target, "{kind}: the stored target lost its section");
        for other in ExperimentKind::ALL.into_iter().filter(|k| *k != kind) {
            assert!(
                target.section(other).is_none(),
                "{kind} fills {other}'s section"
            );
        }

        // The metrics: one slot per kind that survives the store's JSON.
        let replicas = [];
        let run = TrialRun {
            experiment: &file.experiment,
            replicas: &replicas,
            first_curve: None,
            sizes: SizeMetrics::default(),
        };
        let metrics = Metrics::of(&run);
        assert_eq!(metrics.kind(), kind);
        let mut trial = TrialMetrics::default();
        trial.insert(metrics.clone());
        let json = serde_json::to_string(&trial).unwrap();
        let back: TrialMetrics = serde_json::from_str(&json).unwrap();
        assert_eq!(
            back.get(kind),
            Some(metrics),
            "{kind}: metrics lost in {json}"
        );

        // The stored study: the experiment comes back under its kind.
        let study = Study {
            name: Some("s".into()),
            optimiser: Default::default(),
            parameters: vec![],
            experiments: BTreeMap::from([(kind, file.clone())]),
        };
        let json = serde_json::to_string(&study).unwrap();
        let back: Study = serde_json::from_str(&json).unwrap();
        assert_eq!(
            back.experiments.get(&kind),
            Some(&file),
            "{kind}: lost in {json}"
        );
        assert_eq!(back, study);
    }
}
