//! Export to LAMMPS (docs/lammps.md): the exported test, run in LAMMPS's BPM package, gives
//! the properties of demcal's own run of the same experiment; settings without a LAMMPS
//! counterpart are refused by name.
//!
//! The LAMMPS half runs where `DEMCAL_LAMMPS` names an `lmp` executable with the BPM package
//! (CI installs the `lammps` Python package into a virtual environment); elsewhere it is
//! skipped with a message, and with `DEMCAL_REQUIRE_LAMMPS=1` a missing LAMMPS is a failure.

use crate::util::demcal;
use std::path::{Path, PathBuf};
use std::process::Command;

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/tensile-brittle.toml");

/// The `lmp` executable named by `DEMCAL_LAMMPS`, or None (skip).
fn lammps() -> Option<PathBuf> {
    match std::env::var_os("DEMCAL_LAMMPS") {
        Some(path) => Some(PathBuf::from(path)),
        None => {
            assert!(
                std::env::var("DEMCAL_REQUIRE_LAMMPS").as_deref() != Ok("1"),
                "DEMCAL_REQUIRE_LAMMPS=1 but DEMCAL_LAMMPS is not set"
            );
            eprintln!("no DEMCAL_LAMMPS: the LAMMPS half of this test is skipped");
            None
        }
    }
}

/// The example experiment with `shear_ratio` set, written into `dir`.
fn experiment(dir: &Path, shear_ratio: f64) -> PathBuf {
    let text = std::fs::read_to_string(EXAMPLE).unwrap().replace(
        "shear_ratio = 0.5",
        &format!("shear_ratio = {shear_ratio:?}"),
    );
    let path = dir.join(format!("tensile-{shear_ratio}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn ok(out: &std::process::Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// demcal's own run of `file` into `runs`: its `summary.json`.
fn run_summary(file: &str, runs: &Path, kind: &str) -> serde_json::Value {
    ok(
        &demcal(&["run", file, "--out", runs.to_str().unwrap()]),
        "demcal run",
    );
    let path = runs.join(format!("0001-{kind}/summary.json"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn number(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"))
}

#[test]
fn an_exported_elastic_brittle_tensile_test_gives_demcals_modulus_and_strength_in_lammps() {
    let Some(lmp) = lammps() else { return };
    let dir = tempfile::tempdir().unwrap();
    // With a shear spring (bpm/rotational) and without one (bpm/spring).
    for shear_ratio in [0.5, 0.0] {
        let file = experiment(dir.path(), shear_ratio);
        let runs = dir.path().join(format!("runs-{shear_ratio}"));
        let summary = run_summary(file.to_str().unwrap(), &runs, "tensile");
        let export = dir.path().join(format!("lammps-{shear_ratio}"));
        let written = ok(
            &demcal(&[
                "export",
                file.to_str().unwrap(),
                "--format",
                "lammps",
                "--out",
                export.to_str().unwrap(),
            ]),
            "demcal export",
        );
        let style = if shear_ratio > 0.0 {
            "bpm/rotational"
        } else {
            "bpm/spring"
        };
        assert!(written.contains(style), "{written}");
        let run = Command::new(&lmp)
            .args(["-in", "in.lammps", "-log", "log.lammps", "-screen", "none"])
            .current_dir(&export)
            .output()
            .expect("lmp runs");
        ok(&run, "lmp");
        let read: serde_json::Value = serde_json::from_str(&ok(
            &demcal(&["export", "--read", export.to_str().unwrap()]),
            "demcal export --read",
        ))
        .unwrap();
        for (key, tolerance) in [("youngs_modulus_pa", 0.02), ("tensile_strength_pa", 0.05)] {
            let (ours, theirs) = (number(&summary, key), number(&read, key));
            let off = theirs / ours - 1.0;
            eprintln!("{style}: {key} demcal {ours:.6e}, LAMMPS {theirs:.6e} ({off:+.4})");
            assert!(off.abs() < tolerance, "{style}: {key} {off:+.4}");
        }
        // The bar broke in LAMMPS as in demcal: the run stopped on the fall of the load.
        let curve = std::fs::read_to_string(export.join("lammps-curve.txt")).unwrap();
        let loads: Vec<f64> = curve
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().nth(2).unwrap().parse().unwrap())
            .collect();
        let peak = loads.iter().cloned().fold(0.0, f64::max);
        let last = *loads.last().unwrap();
        assert!(
            last < 0.3 * peak,
            "{style}: the load at the end of the LAMMPS run, {last} N, has not fallen from {peak} N"
        );
    }
}

#[test]
fn an_exported_oblique_impact_gives_demcals_tangential_restitution_in_lammps() {
    let Some(lmp) = lammps() else { return };
    let dir = tempfile::tempdir().unwrap();
    let example = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/oblique-sphere.toml");
    let summary = run_summary(example, &dir.path().join("runs"), "oblique");
    let export = dir.path().join("lammps");
    ok(
        &demcal(&["export", example, "--out", export.to_str().unwrap()]),
        "demcal export",
    );
    ok(
        &Command::new(&lmp)
            .args(["-in", "in.lammps", "-log", "log.lammps", "-screen", "none"])
            .current_dir(&export)
            .output()
            .expect("lmp runs"),
        "lmp",
    );
    let read: serde_json::Value = serde_json::from_str(&ok(
        &demcal(&["export", "--read", export.to_str().unwrap()]),
        "demcal export --read",
    ))
    .unwrap();
    let ours = summary["tangential_restitution"].as_array().unwrap();
    let theirs = read.as_array().unwrap();
    // Three angles: sticking at the end of the contact (10°), the transition (30°) and
    // sliding throughout (60°).
    assert_eq!(ours.len(), 3);
    assert_eq!(theirs.len(), 3);
    for (k, (o, t)) in ours.iter().zip(theirs).enumerate() {
        let (o, t) = (o.as_f64().unwrap(), number(t, "tangential_restitution"));
        let angle = number(&theirs[k], "angle_deg");
        eprintln!("{angle}°: tangential restitution demcal {o:.6}, LAMMPS {t:.6}");
        assert!((o - t).abs() < 0.02, "{angle}°: {o} against {t}");
    }
}

/// Exit code 2, one line on stderr that contains `needle`, and no files in `out`.
fn refused(args: &[&str], out: &Path, needle: &str) {
    let run = demcal(args);
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err:?}");
    assert!(err.contains(needle), "'{needle}' not in {err:?}");
    assert!(!out.exists(), "nothing written for a refused export");
}

#[test]
fn settings_without_a_lammps_counterpart_are_refused_by_their_key_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(EXAMPLE).unwrap();
    let out = dir.path().join("out");
    for (from, to, key) in [
        (
            "max_strain = 0.002",
            "max_strain = 0.02\nyield_strain = 0.001",
            "bond.yield_strain",
        ),
        (
            "max_strain = 0.002",
            "max_strain = 0.002\nvolumetric_ratio = 0.5",
            "bond.volumetric_ratio",
        ),
        (
            "max_strain = 0.002",
            "max_strain = 0.002\ncohesion_pa = 5e7",
            "bond.cohesion_pa",
        ),
        (
            "shear_ratio = 0.5",
            "shear_ratio = 0.5\ncompression_ratio = 2.0",
            "bond.compression_ratio",
        ),
        (
            "density_kg_per_m3 = 7850.0",
            "density_kg_per_m3 = 7850.0\n[engine]\nlocal_damping = 0.7",
            "engine.local_damping",
        ),
    ] {
        let file = dir.path().join("e.toml");
        std::fs::write(&file, base.replace(from, to)).unwrap();
        refused(
            &[
                "export",
                file.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &out,
            key,
        );
    }
    // A test whose export is not built names the experiment; an oblique impact of a bonded
    // body, or with the Hertz law, names the key.
    let drop = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/drop-steel.toml");
    refused(
        &["export", drop, "--out", out.to_str().unwrap()],
        &out,
        "experiment",
    );
    let bonded = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/oblique-steel.toml");
    refused(
        &["export", bonded, "--out", out.to_str().unwrap()],
        &out,
        "specimen.particles",
    );
    let sphere = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/oblique-sphere.toml"
    ))
    .unwrap();
    let file = dir.path().join("hertz.toml");
    std::fs::write(
        &file,
        sphere.replace("[contact]", "[contact]\nlaw = \"hertz\""),
    )
    .unwrap();
    refused(
        &[
            "export",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &out,
        "contact.law",
    );
    refused(
        &[
            "export",
            EXAMPLE,
            "--format",
            "yade",
            "--out",
            out.to_str().unwrap(),
        ],
        &out,
        "--format",
    );
}

#[test]
fn the_specimen_alone_exports_every_sphere_with_its_mass() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("spheres");
    ok(
        &demcal(&[
            "export",
            EXAMPLE,
            "--specimen-only",
            "--out",
            out.to_str().unwrap(),
        ]),
        "export --specimen-only",
    );
    let text = std::fs::read_to_string(out.join("data.lammps")).unwrap();
    let atoms: usize = text
        .lines()
        .find_map(|l| l.strip_suffix(" atoms"))
        .expect("an atom count")
        .parse()
        .unwrap();
    // The example's bar: demcal's run of it holds as many spheres.
    let summary = run_summary(EXAMPLE, &dir.path().join("runs"), "tensile");
    assert_eq!(atoms as f64, number(&summary, "particles"));
    let rows: Vec<Vec<f64>> = text
        .split("Atoms # bpm/sphere")
        .nth(1)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), atoms);
    for row in &rows {
        // id, molecule, type, diameter, density, x, y, z: steel's density and radii of
        // 0.25 mm ± 5 %.
        assert_eq!(row.len(), 8);
        assert!((row[4] / 7850.0 - 1.0).abs() < 1e-12, "{row:?}");
        assert!((row[3] / 5e-4 - 1.0).abs() <= 0.05 + 1e-9, "{row:?}");
    }
}

#[test]
fn a_studys_best_point_exports_with_its_calibrated_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("s.sqlite");
    let db = db.to_str().unwrap();
    let target = concat!(env!("CARGO_MANIFEST_DIR"), "/targets/alumina-on-glass.json");
    let runs = dir.path().join("runs");
    ok(
        &demcal(&[
            "calibrate",
            "--target",
            target,
            "--db",
            db,
            "--out",
            runs.to_str().unwrap(),
            "--quiet",
        ]),
        "demcal calibrate",
    );
    let best: serde_json::Value = serde_json::from_str(&ok(
        &demcal(&[
            "history",
            "alumina-on-glass",
            "--best",
            "--db",
            db,
            "--format",
            "json",
        ]),
        "demcal history",
    ))
    .unwrap();
    let best = &best[0];
    let out = dir.path().join("export");
    ok(
        &demcal(&[
            "export",
            "--best",
            "alumina-on-glass",
            "--db",
            db,
            "--out",
            out.to_str().unwrap(),
        ]),
        "demcal export --best",
    );
    // The floor's law in the script carries the best trial's friction and stiffness ratio:
    // `hooke k_n η damping mass_velocity tangential linear_history k_t √ratio μ`.
    let script = std::fs::read_to_string(out.join("oblique/in.lammps")).unwrap();
    let line = script
        .lines()
        .find(|l| l.contains("wall/gran"))
        .expect("the floor");
    let words: Vec<&str> = line.split_whitespace().collect();
    let after = |w: &str, k: usize| -> f64 {
        let at = words.iter().position(|x| *x == w).unwrap();
        words[at + k].parse().unwrap()
    };
    let (k_n, k_t) = (after("hooke", 1), after("linear_history", 1));
    let ratio = number(best, "contact.tangential_ratio");
    assert!((k_t / k_n / ratio - 1.0).abs() < 1e-12, "{line}");
    assert!((after("linear_history", 2) / ratio.sqrt() - 1.0).abs() < 1e-12);
    assert_eq!(after("linear_history", 3), number(best, "contact.friction"));
    // A trial that does not exist is refused in one line.
    refused(
        &[
            "export",
            "--trial",
            "100000",
            "--db",
            db,
            "--out",
            dir.path().join("none").to_str().unwrap(),
        ],
        &dir.path().join("none"),
        "no trial 100000",
    );
}
