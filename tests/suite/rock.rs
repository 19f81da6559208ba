//! The rock tests: uniaxial compression of a cylinder between platens and the Brazilian test
//! of a disc, against the tensile test of the same packing and the elastic solution of a
//! disc under line loads.

use demcal::experiment::brazilian::DiscFailure;
use demcal::experiment::Measured;
use demcal::run::{evaluate, prepare, ExperimentFile, RunError};
use std::path::Path;
use std::sync::Arc;

/// A cylinder of 8 mm by 24 mm (three diameters) cut from one packing, elastic bonds.
const CYLINDER: &str = r#"
[specimen]
particles = 3600
mean_radius_mm = 0.5
seed = 3
aspect = [1.0, 1.0, 3.2]
shape = "rock-cylinder"
dims = { diameter_mm = 8.0, length_mm = 24.0 }
[material]
density_kg_per_m3 = 2650.0
[bond]
search_radius = 1.2
micro_modulus_pa = 7e10
max_strain = 1.0
[contact]
friction = 0.5
"#;

fn measured(text: &str) -> Result<Measured, RunError> {
    let file = Path::new("rock.toml");
    let cfg = ExperimentFile::parse(text, file)?;
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap(),
    );
    let prep = prepare(cfg, file, &pool)?;
    let eval = evaluate(&prep, &pool, None);
    assert!(eval.failure.is_none(), "{:?}", eval.failure);
    Ok(eval.replicas[0].measured.clone())
}

#[test]
fn a_lubricated_cylinder_carries_one_stress_and_the_tensile_modulus() {
    let compression = measured(&format!(
        "experiment = \"compression\"\n{CYLINDER}\n[compression]\nspeed_m_per_s = 0.05\n\
         ramp_s = 1e-4\nplaten_friction = 0.0\nmax_strain = 0.005\nsample_every = 50\n"
    ))
    .unwrap();
    let tensile = measured(&format!(
        "experiment = \"tensile\"\n{CYLINDER}\n[tensile]\nvelocity_m_per_s = [0.0, 0.0, 0.05]\n\
         ramp_s = 1e-4\nclamp_length_mm = 2.0\ngauge_length_mm = 8.0\nstop_fraction = 0.0\n\
         max_strain = 0.0015\nsample_every = 50\n"
    ))
    .unwrap();
    let (Measured::Compression(c), Measured::Tensile(t)) = (compression, tensile) else {
        panic!("not a compression and a tensile test");
    };
    let c = c.properties;
    // Frictionless platens load the cylinder uniformly: the three force planes agree.
    assert!(c.plane_disagreement < 0.02, "{}", c.plane_disagreement);
    // Linear bonds (k_c = k_t) are as stiff in compression as in tension, and the body
    // widens under the one as it narrows under the other. Measured: E -0.4 %, ν 0.1242
    // against 0.1280. The platens run to a strain of 0.005 so that the window at 50 % of the
    // last stress lies past their seating on the rough end faces; the strains come from the
    // middle half's affine fit, which the cylinder's tilt between frictionless platens does
    // not enter (read by layers and a radial fit, the tilt had made ν 0.056).
    let e_t = t.properties.youngs_modulus_pa;
    let off = (c.youngs_modulus_pa - e_t).abs() / e_t;
    assert!(
        off < 0.02,
        "E {:.4e} in compression, {e_t:.4e} in tension",
        c.youngs_modulus_pa
    );
    let nu_t = t.properties.poisson_ratio;
    assert!(
        (c.poisson_ratio - nu_t).abs() < 0.01,
        "ν {} in compression, {nu_t} in tension",
        c.poisson_ratio
    );
}

#[test]
fn a_bonded_disc_splits_along_its_loaded_diameter() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/brazilian-granite.toml"),
    )
    .unwrap();
    let Measured::Brazilian(b) = measured(&text).unwrap() else {
        panic!("not a Brazilian test");
    };
    let p = b.properties;
    assert_eq!(p.failure, DiscFailure::Split, "{p:?}");
    assert!(p.split_share > 0.5, "{p:?}");
    // Before it cracks the disc carries about the elastic solution's tension across the
    // middle of its loaded diameter, 2P/(πDt): measured 0.925 on this disc, whose packing
    // at 17 spheres across scatters it (elastic, seeds 1-3: 0.920, 0.957, 1.045). The
    // resolved disc is `an_elastic_disc_carries_the_line_load_tension_across_its_centre`.
    assert!((p.centre_stress_ratio - 1.0).abs() < 0.1, "{p:?}");
    // σ_t = 2P/(πDt) at the peak load.
    let sigma = 2.0 * p.peak_load_n / (std::f64::consts::PI * 0.02 * 0.01);
    assert!(
        (p.tensile_strength_pa - sigma).abs() < 1e-9 * sigma,
        "{p:?}"
    );
}

/// An elastic disc (bonds that never break) of 20 mm by 10 mm at r̄ = 0.42 mm, 24 spheres
/// across, loaded along a diameter between flat platens.
const ELASTIC_DISC: &str = r#"
experiment = "brazilian"
[specimen]
particles = 10000
mean_radius_mm = 0.42
seed = 1
aspect = [0.55, 1.1, 1.1]
shape = "rock-disc"
dims = { diameter_mm = 20.0, thickness_mm = 10.0 }
[material]
density_kg_per_m3 = 2650.0
[bond]
search_radius = 1.2
micro_modulus_pa = 7e10
max_strain = 1.0
[contact]
friction = 0.5
[brazilian]
speed_m_per_s = 0.05
ramp_s = 1e-4
max_strain = 0.0004
sample_every = 100
"#;

/// The elastic solution of a disc under two opposed line loads P (Hondros 1959; Timoshenko &
/// Goodier): across the loaded diameter the stress normal to it is a uniform tension
/// `2P/(πDt)`, away from the loads. The force plane across the middle half of that diameter
/// must read it within 5 % from the bonds that cross it. This disc gives 1.002; discs of
/// 0.42 and 0.3 mm spheres cut from larger modules give 1.009 and 1.012 (flat platens
/// spread the load over a contact width, which changes it by less than that), where at
/// 0.6 mm it scatters 0.92-1.05 from packing to packing.
#[test]
fn an_elastic_disc_carries_the_line_load_tension_across_its_centre() {
    let Measured::Brazilian(b) = measured(ELASTIC_DISC).unwrap() else {
        panic!("not a Brazilian test");
    };
    let p = b.properties;
    assert_eq!(p.failure, DiscFailure::Intact, "{p:?}");
    assert!(p.peak_load_n > 0.0, "{p:?}");
    assert!(
        (p.centre_stress_ratio - 1.0).abs() < 0.05,
        "centre stress over 2P/(πDt): {}",
        p.centre_stress_ratio
    );
}

#[test]
fn a_squat_cylinder_and_a_thick_disc_are_refused_naming_their_field() {
    let squat = format!(
        "experiment = \"compression\"\n{}\n[compression]\nspeed_m_per_s = 0.05\n",
        CYLINDER.replace("length_mm = 24.0", "length_mm = 6.0")
    );
    let e = measured(&squat).unwrap_err().to_string();
    assert!(e.starts_with("rock.toml: specimen.dims: "), "{e}");
    assert!(e.contains("diameters"), "{e}");
    let thick = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/brazilian-granite.toml"),
    )
    .unwrap()
    .replace("thickness_mm = 10.0", "thickness_mm = 25.0");
    let e = measured(&thick).unwrap_err().to_string();
    assert!(e.starts_with("rock.toml: specimen.dims: "), "{e}");
    let e = measured(&format!(
        "experiment = \"compression\"\n{CYLINDER}\n[compression]\nspeed_m_per_s = -1.0\n"
    ))
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("rock.toml: compression.speed_m_per_s: "),
        "{e}"
    );
}

/// The shipped granite study with one bad value: `demcal calibrate` refuses it in one line
/// naming the study file and the field, exits 2 and writes no database.
#[test]
fn bad_rock_studies_are_one_line_errors_and_create_no_study() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let study =
        std::fs::read_to_string(root.join("calibration/granite-lac-du-bonnet.toml")).unwrap();
    let target = std::fs::read_to_string(root.join("targets/granite-lac-du-bonnet.json")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("granite.json"), target).unwrap();
    let cases = [
        (
            "thick-disc.toml",
            study.replace("thickness_mm = 10.0", "thickness_mm = 25.0"),
            "experiments.brazilian.specimen.dims",
        ),
        (
            "squat-cylinder.toml",
            study.replace("length_mm = 25.0", "length_mm = 6.0"),
            "experiments.compression.specimen.dims",
        ),
        (
            "negative-strength.toml",
            study.replacen(
                "tensile_strength_pa = 1.5e6",
                "tensile_strength_pa = -1e6",
                2,
            ),
            "experiments.brazilian.bond.tensile_strength_pa",
        ),
        (
            "negative-cohesion.toml",
            study.replace("\"bond.cohesion_pa\" = 6e7", "\"bond.cohesion_pa\" = -5e7"),
            "bond.cohesion_pa",
        ),
        (
            "steep-envelope.toml",
            study.replace(
                "\"bond.friction_angle_deg\" = 30.0",
                "\"bond.friction_angle_deg\" = 95.0",
            ),
            "bond.friction_angle_deg",
        ),
    ];
    for (name, text, field) in cases {
        assert_ne!(text, study, "{name}: the case changes the study");
        std::fs::write(d.join(name), text).unwrap();
        let out = crate::util::demcal_in(
            &["calibrate", "--target", "granite.json", "--config", name],
            d,
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
        assert!(err.contains(name) && err.contains(field), "{name}: {err}");
    }
    assert!(!d.join("demcal.sqlite").exists(), "no database was written");
}
