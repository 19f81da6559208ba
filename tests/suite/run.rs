//! `demcal run`: experiment files in, run folders out; bad files are one-line errors.

use crate::util::demcal;
use std::path::Path;

const TENSILE: &str = r#"
experiment = "tensile"
[specimen]
particles = 1500
mean_radius_mm = 0.3
aspect = [1.0, 1.0, 3.0]
shape = "shear-block"
dims = { x_mm = 4.0, y_mm = 4.0, z_mm = 12.0 }
[bond]
search_radius = 1.2
micro_modulus_pa = 2.1e11
max_strain = 0.002
[tensile]
velocity_m_per_s = [0.0, 0.0, 0.5]
ramp_s = 1e-5
clamp_length_mm = 1.5
max_strain = 0.02
"#;

/// A small oblique impact file: a bonded sphere at `speed` m/s and `angles` (a TOML list).
fn oblique(angles: &str, speed: &str) -> String {
    format!(
        r#"
experiment = "oblique"
[specimen]
particles = 600
mean_radius_mm = 0.25
seed = 3
shape = "sphere"
dims = {{ radius_mm = 1.5 }}
[bond]
search_radius = 1.2
micro_modulus_pa = 2.1e11
damping_ratio = 0.5
max_strain = 0.01
[contact]
friction = 0.1
modulus_pa = 2.1e9
[oblique]
speed_m_per_s = {speed}
angles_deg = {angles}
"#
    )
}

/// Write `text` as an experiment file, run it, and return the temp dir, the run folder and
/// its summary.
fn run_experiment(text: &str) -> (tempfile::TempDir, std::path::PathBuf, serde_json::Value) {
    run_experiment_with(text, &[])
}

/// As [`run_experiment`], with `extra` arguments to `demcal run`. The file is `t.toml` and
/// the run folders go to `runs`, both in the temp dir.
fn run_experiment_with(
    text: &str,
    extra: &[&str],
) -> (tempfile::TempDir, std::path::PathBuf, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("t.toml");
    std::fs::write(&file, text).unwrap();
    let (run, summary) = run_file(&file, &dir.path().join("runs"), extra);
    (dir, run, summary)
}

/// Run the experiment file `file` with `extra` arguments into the folder `runs` (empty
/// before), and return its run folder and summary.
fn run_file(file: &Path, runs: &Path, extra: &[&str]) -> (std::path::PathBuf, serde_json::Value) {
    let mut args = vec![
        "run",
        file.to_str().unwrap(),
        "--out",
        runs.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = demcal(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The one run folder, `0001-<experiment>`.
    let run = std::fs::read_dir(runs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("0001-")
        })
        .expect("a run folder");
    let summary =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    (run, summary)
}

#[test]
fn a_tensile_file_makes_a_run_folder_with_its_results() {
    let (dir, run, summary) = run_experiment_with(TENSILE, &["--threads", "2"]);
    let (file, runs) = (dir.path().join("t.toml"), dir.path().join("runs"));
    for f in [
        "experiment.toml",
        "summary.json",
        "curve.csv",
        "plot.svg",
        "log.txt",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    for key in [
        "experiment",
        "particles",
        "bonds",
        "steps",
        "time_step_s",
        "wall_seconds",
        "replicas",
        "youngs_modulus_pa",
        "youngs_modulus_clamp_pa",
        "poisson_ratio",
        "initial_modulus_pa",
        "initial_poisson_ratio",
        "tensile_strength_pa",
        "strain_at_peak",
        "strain_at_break",
        "rp02_pa",
        "sensor_disagreement",
        "quasi_static",
    ] {
        assert!(summary.get(key).is_some(), "summary lacks {key}");
    }
    assert_eq!(summary["fractured"], true);
    let e = summary["youngs_modulus_pa"].as_f64().unwrap();
    assert!(e > 0.5 * 2.1e11 && e < 1.5 * 2.1e11, "E = {e}");
    // Elastic–brittle bonds: the curve is straight up to the first break, so the slope below
    // 15 % of Rm is E's.
    let initial = summary["initial_modulus_pa"].as_f64().unwrap();
    assert!(
        (initial / e - 1.0).abs() < 0.05,
        "initial {initial} against E {e}"
    );
    // The clamp zones (1.5 mm each) reach past 5 % of the 12 mm block: every force plane
    // still lies in the free length, so none reads a clamp's rigid motion as 0 N (which
    // made the disagreement exactly 1).
    let free_half = 6e-3 - 1.5e-3;
    for z in summary["sensor_positions_m"].as_array().unwrap() {
        let z = z.as_f64().unwrap();
        assert!(
            z.abs() < free_half,
            "a force plane at z = {z} m is in a clamp"
        );
    }
    let disagreement = summary["sensor_disagreement"].as_f64().unwrap();
    assert!(disagreement < 0.2, "sensors disagree by {disagreement}");
    // Where it broke, and the elongation only if that is between the extensometer's marks.
    let at = summary["fracture_position_m"].as_f64().unwrap();
    assert!(at.abs() < free_half + 0.3e-3, "fracture at z = {at} m");
    let in_gauge = at.abs() <= 3e-3;
    assert_eq!(summary["fracture_in_gauge"], in_gauge);
    assert_eq!(summary["strain_at_break"].is_number(), in_gauge);
    if in_gauge {
        let (a_t, a) = (
            summary["total_strain_at_break"].as_f64().unwrap(),
            summary["strain_at_break"].as_f64().unwrap(),
        );
        // Fracture comes at or after the peak; what stays after the elastic part is taken
        // off is the opening of cracks between the marks, a part of A_t.
        let at_peak = summary["strain_at_peak"].as_f64().unwrap();
        assert!(a_t >= at_peak && a > 0.0 && a < a_t, "A_t = {a_t}, A = {a}");
    }
    // A second run gets the next number.
    let again = demcal(&[
        "run",
        file.to_str().unwrap(),
        "--out",
        runs.to_str().unwrap(),
    ]);
    assert!(again.status.success());
    assert!(Path::new(&runs.join("0002-tensile")).exists());
}

#[test]
fn bad_experiment_files_name_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            TENSILE.replace("max_strain = 0.002", "max_strain = 0.002\nmax_stran = 1"),
            "max_stran",
        ),
        (
            TENSILE.replace("micro_modulus_pa = 2.1e11", "micro_modulus_pa = -2.1e11"),
            "bond.micro_modulus_pa",
        ),
        (TENSILE.replace("[tensile]", "[tensile_]"), "tensile"),
        (
            TENSILE.replace("particles = 1500", "module = \"missing.dem\""),
            "specimen.module",
        ),
        (
            TENSILE.replace("x_mm = 4.0", "x_mm = 40.0"),
            "sticks out by",
        ),
        ("experiment = [".to_string(), "t.toml"),
        // Too few steps for a sample (a slice panic before), an aspect the periodic box
        // cannot hold (an index panic before), replicas that would size a huge allocation.
        (
            TENSILE.replace("max_strain = 0.02", "max_strain = 0.02\nmax_steps = 2"),
            "tensile.max_steps",
        ),
        (
            TENSILE.replace("aspect = [1.0, 1.0, 3.0]", "aspect = [1e308, 1.0, 1.0]"),
            "aspect",
        ),
        // Absurd physical values are refused, not run into "diverged in step 0".
        (
            format!("{TENSILE}\n[material]\ndensity_kg_per_m3 = 1e308\n"),
            "material.density_kg_per_m3",
        ),
        (
            TENSILE.replace("micro_modulus_pa = 2.1e11", "micro_modulus_pa = 1e-320"),
            "bond.micro_modulus_pa",
        ),
        (
            TENSILE.replace(
                "shape = \"shear-block\"",
                "replicas = 1000000000\nshape = \"shear-block\"",
            ),
            "specimen.replicas",
        ),
        // Elastic–plastic bonds: a falling linear law, a falling Voce law, a yield strain
        // at or above the break strain, a volumetric (ν) ratio out of range.
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\ntangent_ratio = -0.1",
            ),
            "bond.tangent_ratio: must be >= 0",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nsaturation_strain = -1e-3",
            ),
            "bond.saturation_strain: must be >= 0",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.003",
            ),
            "bond.yield_strain: must be below bond.max_strain",
        ),
        // Softening out of its range, or on elastic bonds.
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nsoftening_from = 0",
            ),
            "bond.softening_from",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nsoftening_from = 0.5",
            ),
            "bond.softening_from: softens elastic-plastic bonds only",
        ),
        // The particle yield rule without a yield strain, with softening, or misspelt.
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_rule = \"particle\"",
            ),
            "bond.yield_rule: the particle rule yields elastic-plastic bonds only",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nyield_rule = \"particle\"\nsoftening_from = 0.5",
            ),
            "bond.softening_from: softening is not yet built for the particle rule",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nyield_rule = \"particles\"",
            ),
            "bond.yield_rule: give \"bond\" or \"particle\", got \"particles\"",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nyield_rule = \"particle\"\nyield_stress = \"engineering\"",
            ),
            "bond.yield_stress: give \"nominal\" or \"true\", got \"engineering\"",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nyield_stress = \"true\"",
            ),
            "bond.yield_stress: a yield surface on the true stress is built for the particle rule only",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nfailure_plastic_strain = 0.1",
            ),
            "bond.failure_plastic_strain: breaks bonds of the particle yield rule only",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nyield_rule = \"particle\"\nfailure_plastic_strain = -1",
            ),
            "bond.failure_plastic_strain",
        ),
        (
            TENSILE.replace("max_strain = 0.002", "max_strain = 0.002\nplateau_strain = 0.01"),
            "bond.plateau_strain: a yield plateau needs elastic-plastic bonds",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nyield_strain = 0.001\nplateau_strain = 2",
            ),
            "bond.plateau_strain",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nvolumetric_ratio = 50",
            ),
            "bond.volumetric_ratio",
        ),
        (
            TENSILE.replace(
                "max_strain = 0.002",
                "max_strain = 0.002\nvolumetric_ratio = -1",
            ),
            "bond.volumetric_ratio",
        ),
        // Oblique impacts: angles outside (0°, 90°), unsorted or repeated, none, a speed
        // of 0, a specimen that is not a sphere.
        (oblique("[30.0, 90.0]", "3.9"), "oblique.angles_deg"),
        (oblique("[0.0, 30.0]", "3.9"), "oblique.angles_deg"),
        (oblique("[40.0, 30.0]", "3.9"), "oblique.angles_deg"),
        (oblique("[30.0, 30.0]", "3.9"), "oblique.angles_deg"),
        (oblique("[]", "3.9"), "oblique.angles_deg"),
        (oblique("[30.0]", "0.0"), "oblique.speed_m_per_s"),
        (
            oblique("[30.0]", "3.9").replace(
                "shape = \"sphere\"\ndims = { radius_mm = 1.5 }",
                "shape = \"shear-block\"\ndims = { x_mm = 2.0, y_mm = 2.0, z_mm = 2.0 }",
            ),
            "specimen.shape",
        ),
        // Drops: a height of 0 in a list, one height and a list, a fall of over 1 km, more
        // bounces than the limit.
        (
            single_sphere_drop("heights_mm = [10.0, 0.0]"),
            "drop.heights_mm",
        ),
        (
            single_sphere_drop("height_mm = 5.0\nheights_mm = [10.0]"),
            "drop.height_mm",
        ),
        (single_sphere_drop("height_mm = 2e6"), "drop.height_mm"),
        (
            single_sphere_drop("height_mm = 5.0\nbounces = 100000"),
            "drop.bounces",
        ),
        (
            single_sphere_drop("height_mm = 5.0\nuntil_s = 0.0"),
            "drop.until_s",
        ),
        // A drop from next to nothing sat on the floor for minutes towards the step cap.
        (single_sphere_drop("height_mm = 1e-300"), "drop.height_mm"),
        (
            single_sphere_drop("heights_mm = [10.0, 1e-300]"),
            "drop.heights_mm",
        ),
        // One particle makes a sphere, nothing else; a stiffness ratio out of range.
        (
            TENSILE.replace("particles = 1500\nmean_radius_mm = 0.3", "particles = 1"),
            "specimen.particles",
        ),
        (
            single_sphere_oblique("[30.0]", "tangential_ratio = 0.0"),
            "contact.tangential_ratio",
        ),
        // Clamp zones that meet, and extensometer marks that reach into a clamp.
        (
            TENSILE.replace("clamp_length_mm = 1.5", "clamp_length_mm = 6.0"),
            "tensile.clamp_length_mm",
        ),
        (
            TENSILE.replace(
                "clamp_length_mm = 1.5",
                "clamp_length_mm = 1.5\ngauge_length_mm = 11.0",
            ),
            "tensile.gauge_length_mm",
        ),
    ];
    for (text, needle) in cases {
        let file = dir.path().join("t.toml");
        std::fs::write(&file, &text).unwrap();
        let out = demcal(&[
            "run",
            file.to_str().unwrap(),
            "--out",
            dir.path().join("runs").to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{needle}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err:?}");
        assert!(
            err.contains("t.toml") && err.contains(needle),
            "'{needle}' not in {err:?}"
        );
    }
    assert!(
        !dir.path().join("runs").exists()
            || std::fs::read_dir(dir.path().join("runs")).unwrap().count() == 0,
        "no run folder for bad input"
    );
}

#[test]
fn special_and_oversized_files_are_refused_without_reading_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let fifo = d.join("pipe.toml");
    let has_fifo = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success());
    let big = d.join("big.toml");
    std::fs::write(&big, vec![b'#'; (17 << 20) as usize]).unwrap();
    let module_dir = d.join("module.dem");
    std::fs::create_dir(&module_dir).unwrap();
    let with_module = TENSILE.replace(
        "particles = 1500\nmean_radius_mm = 0.3",
        "module = \"module.dem\"",
    );
    std::fs::write(d.join("m.toml"), with_module).unwrap();
    let mut cases: Vec<(String, &str)> = vec![
        (big.display().to_string(), "larger than the 16 MiB"),
        (d.join("m.toml").display().to_string(), "specimen.module"),
    ];
    if has_fifo {
        // A FIFO blocked the read forever; /dev/zero read 6 GB before running out of memory.
        cases.push((fifo.display().to_string(), "not a regular file"));
    }
    if Path::new("/dev/zero").exists() {
        cases.push(("/dev/zero".into(), "not a regular file"));
    }
    for (file, needle) in cases {
        let out = demcal(&["run", &file, "--out", d.join("runs").to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{file}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err:?}");
        assert!(err.contains(needle), "'{needle}' not in {err:?}");
    }
}

#[test]
fn replicas_are_cut_at_different_places_and_averaged() {
    let (_dir, run, summary) = run_experiment(&TENSILE.replace(
        "shape = \"shear-block\"",
        "shape = \"shear-block\"\nreplicas = 3",
    ));
    let reps = summary["replicas"].as_array().unwrap();
    assert_eq!(reps.len(), 3);
    let e: Vec<f64> = reps
        .iter()
        .map(|r| r["youngs_modulus_pa"].as_f64().unwrap())
        .collect();
    assert!(
        e[0] != e[1] && e[1] != e[2],
        "different places give different specimens: {e:?}"
    );
    let mean = e.iter().sum::<f64>() / 3.0;
    assert!((summary["youngs_modulus_pa"].as_f64().unwrap() / mean - 1.0).abs() < 1e-12);
    assert!(summary["youngs_modulus_pa_std"].as_f64().unwrap() > 0.0);
    for f in ["curve.csv", "curve-2.csv", "curve-3.csv", "plot-3.svg"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
}

#[test]
fn vtk_frames_hold_the_spheres_and_intact_bonds() {
    let (_dir, run, summary) = run_experiment(&format!("{TENSILE}\n[output]\nvtk_every = 500\n"));
    let mut frames: Vec<_> = std::fs::read_dir(run.join("vtk"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    frames.sort();
    let steps = summary["steps"].as_u64().unwrap();
    assert_eq!(
        frames.len() as u64,
        steps / 500,
        "one frame every 500 steps"
    );
    let first = std::fs::read_to_string(&frames[0]).unwrap();
    let last = std::fs::read_to_string(frames.last().unwrap()).unwrap();
    let count = |text: &str, key: &str| -> usize {
        text.lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_whitespace().nth(1))
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(first.starts_with("# vtk DataFile Version 3.0"));
    assert_eq!(
        count(&first, "POINTS"),
        summary["particles"].as_u64().unwrap() as usize
    );
    assert_eq!(count(&first, "CELL_DATA"), count(&first, "LINES"));
    // The specimen breaks: fewer intact bonds in the last frame than in the first.
    assert!(count(&last, "LINES") < count(&first, "LINES"));
    assert!(count(&first, "LINES") <= summary["bonds"].as_u64().unwrap() as usize);
}

const SHEAR: &str = r#"
experiment = "shear"
[specimen]
particles = 2500
mean_radius_mm = 0.3
seed = 4
aspect = [2.4, 2.4, 1.0]
shape = "shear-block"
dims = { x_mm = 8.0, y_mm = 8.0, z_mm = 3.6 }
[bond]
search_radius = 1.2
micro_modulus_pa = 2.1e11
max_strain = 0.002
[shear]
velocity_m_per_s = [0.2, 0.0, 0.0]
ramp_s = 2e-5
clamp_length_mm = 0.8
max_strain = 0.004
"#;

#[test]
fn the_shear_test_is_quasi_static_and_linear_in_the_micro_modulus() {
    let (_d, dir, base) = run_experiment(SHEAR);
    assert!(dir.join("curve.csv").exists() && dir.join("plot.svg").exists());
    let g = base["shear_modulus_pa"].as_f64().unwrap();
    let tau = base["shear_strength_pa"].as_f64().unwrap();
    assert!(tau > 0.0 && base["shear_modulus_clamp_pa"].as_f64().unwrap() > 0.0);
    let (_d2, _, stiff) =
        run_experiment(&SHEAR.replace("micro_modulus_pa = 2.1e11", "micro_modulus_pa = 4.2e11"));
    let (_d3, _, slow) = run_experiment(&SHEAR.replace("[0.2, 0.0, 0.0]", "[0.1, 0.0, 0.0]"));
    let g2 = stiff["shear_modulus_pa"].as_f64().unwrap();
    let g_slow = slow["shear_modulus_pa"].as_f64().unwrap();
    eprintln!(
        "shear: G = {g:.4e} ({:.3} E_b), 2 E_b: ratio {:.5}, half speed: {:.2e}",
        g / 2.1e11,
        g2 / g,
        (g_slow - g) / g
    );
    // Linear elastic and quasi-static: G doubles with the micro-modulus, and does not change
    // when the clamp moves half as fast.
    assert!((g2 / g - 2.0).abs() < 0.01, "ratio {}", g2 / g);
    assert!(
        ((g_slow - g) / g).abs() < 0.02,
        "G {g} vs {g_slow} at half speed"
    );
}

/// Run a shipped example and return its summary.
fn shipped_example(name: &str) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("examples")
        .join(name);
    run_file(&file, &dir.path().join("runs"), &[]).1
}

#[test]
fn the_shipped_drop_example_takes_each_restitution_with_under_two_percent_ringing() {
    // Its floor contact is softer than its bonds: the ringing share stays below the bound and
    // the bounces agree (a linear floor law has no speed dependence).
    let s = shipped_example("drop-steel.toml");
    assert_eq!(s["ringing_below_limit"], true, "{s}");
    let e: Vec<f64> = s["restitution"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(e.len(), 3);
    for e_n in &e {
        assert!((e_n - e[0]).abs() < 0.005 * e[0], "e {e:?}");
    }
}

#[test]
#[ignore = "about a minute on 2 cores: cargo test --release -- --ignored shipped_tensile"]
fn the_shipped_tensile_example_is_quasi_static() {
    let s = shipped_example("tensile-steel.toml");
    assert_eq!(s["quasi_static"], true, "{s}");
    assert_eq!(s["fractured"], true);
}

#[test]
fn an_oblique_impact_file_measures_each_angle_and_slides_as_theory_says_at_large_angles() {
    let (_dir, run, s) = run_experiment(&oblique("[20.0, 60.0, 75.0]", "3.9"));
    assert!(run.join("curve.csv").exists() && run.join("plot.svg").exists());
    let column = |key: &str| -> Vec<f64> {
        s[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key} missing: {s}"))
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (e_n, e_t) = (
        column("normal_restitution"),
        column("tangential_restitution"),
    );
    assert_eq!(column("angles_deg"), vec![20.0, 60.0, 75.0]);
    // Sliding throughout at 60° and 75° (tan θ > 7 μ (1 + e_n) / 2 = 0.69): the centre's
    // tangential speed drops by μ (1 + e_n) v_n, whatever the bonded sphere's bumps do to
    // its spin.
    for (k, angle) in [(1, 60.0f64), (2, 75.0)] {
        let (sin, cos) = angle.to_radians().sin_cos();
        let dv_t = 3.9 * sin * (1.0 - e_t[k]);
        let sliding = 0.1 * (1.0 + e_n[k]) * 3.9 * cos;
        assert!(
            (dv_t - sliding).abs() < 0.02 * sliding,
            "θ = {angle}: Δv_t {dv_t} m/s, sliding theory {sliding}"
        );
    }
    // Sticking at 20° keeps more of the tangential speed than sliding would leave.
    let (sin, cos) = 20f64.to_radians().sin_cos();
    assert!(3.9 * sin * (1.0 - e_t[0]) < 0.1 * (1.0 + e_n[0]) * 3.9 * cos);
    for e in e_n {
        assert!(e > 0.0 && e < 1.0, "e_n {e}");
    }
}

/// A one-sphere (`particles = 1`) file of `experiment` with a sphere of `radius_mm`, these
/// `[contact]` lines and these lines of the experiment's own table.
fn one_sphere(experiment: &str, radius_mm: f64, contact: &str, settings: &str) -> String {
    format!(
        r#"
experiment = "{experiment}"
[specimen]
particles = 1
shape = "sphere"
dims = {{ radius_mm = {radius_mm} }}
[bond]
search_radius = 1.2
micro_modulus_pa = 2.1e11
max_strain = 0.01
[contact]
{contact}
[{experiment}]
{settings}
"#
    )
}

/// One Hertzian sphere dropped on the floor, with these `[drop]` settings.
fn single_sphere_drop(drop: &str) -> String {
    one_sphere(
        "drop",
        1.5,
        "law = \"hertz\"\nmodulus_pa = 7e10\nviscoelastic_time_s = 1e-7",
        drop,
    )
}

/// One sphere (`particles = 1`) of radius 2.5 mm at 3.9 m/s, friction 0.1, at `angles`.
fn single_sphere_oblique(angles: &str, extra_contact: &str) -> String {
    one_sphere(
        "oblique",
        2.5,
        &format!("friction = 0.1\n{extra_contact}"),
        &format!("speed_m_per_s = 3.9\nangles_deg = {angles}"),
    )
}

#[test]
fn one_sphere_specimens_impact_as_rigid_body_theory_says_and_take_their_stiffness_ratio() {
    let (_d, _run, s) = run_experiment(&single_sphere_oblique("[10.0, 60.0]", ""));
    assert_eq!(s["particles"], 1);
    let get = |s: &serde_json::Value, key: &str, k: usize| s[key][k].as_f64().unwrap();
    // Sliding at 60°: Δv_t = μ (1 + e_n) v_n and spin 5 μ (1 + e_n) v_n / (2 R).
    let e_n = get(&s, "normal_restitution", 1);
    let (sin, cos) = 60f64.to_radians().sin_cos();
    let dv_t = 3.9 * sin * (1.0 - get(&s, "tangential_restitution", 1));
    let sliding = 0.1 * (1.0 + e_n) * 3.9 * cos;
    assert!(
        (dv_t - sliding).abs() < 1e-3 * sliding,
        "{dv_t} against {sliding}"
    );
    let spin = 5.0 * sliding / (2.0 * 2.5e-3);
    assert!((get(&s, "spin_rad_per_s", 1) - spin).abs() < 1e-2 * spin);
    // Sticking at 10° is set by the tangential spring: a stiffer one changes it.
    let (_d2, _run2, stiff) = run_experiment(&single_sphere_oblique(
        "[10.0, 60.0]",
        "tangential_ratio = 1.0",
    ));
    let (soft_10, stiff_10) = (
        get(&s, "tangential_restitution", 0),
        get(&stiff, "tangential_restitution", 0),
    );
    assert!(
        (soft_10 - stiff_10).abs() > 0.02,
        "e_t at 10°: {soft_10} and {stiff_10}"
    );
}

#[test]
fn drops_from_several_heights_give_the_viscoelastic_fifth_root_law_on_any_thread_count() {
    // Heights 1, 10, 100 mm: impact speeds √10 apart, over 10× in all. A lone viscoelastic
    // Hertz sphere loses 1 − e ∝ v^{1/5} (Brilliantov et al. 1996), so each step in speed
    // raises the loss by 10^{1/10}; each drop is one fresh sphere, so the order of the
    // drops on the threads changes nothing.
    let text = single_sphere_drop("heights_mm = [1.0, 10.0, 100.0]\nbounces = 1");
    let (_d, _run, one) = run_experiment_with(&text, &["--threads", "1"]);
    let (_d2, _run2, two) = run_experiment_with(&text, &["--threads", "2"]);
    assert_eq!(one["replicas"], two["replicas"], "1 and 2 threads differ");
    let drop = &one;
    let series = |key: &str| -> Vec<f64> {
        drop[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key} in {drop}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (v, e) = (series("impact_speeds_m_per_s"), series("restitution"));
    println!("v {v:?}, e {e:?}");
    for (vi, h) in v.iter().zip([1e-3f64, 1e-2, 1e-1]) {
        let expect = (2.0 * 9.81 * h).sqrt();
        assert!((vi - expect).abs() < 1e-3 * expect, "{vi} vs {expect}");
    }
    for w in e.windows(2) {
        let ratio = (1.0 - w[1]) / (1.0 - w[0]);
        assert!(
            (ratio / 10f64.powf(0.1) - 1.0).abs() < 0.02,
            "loss ratio {ratio}, expected 10^(1/10) = {}",
            10f64.powf(0.1)
        );
    }
}
