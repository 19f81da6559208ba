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
         ramp_s = 1e-4\nplaten_friction = 0.0\nmax_strain = 0.003\nsample_every = 50\n"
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
    // Linear bonds (k_c = k_t) are as stiff in compression as in tension.
    let e_t = t.properties.youngs_modulus_pa;
    let off = (c.youngs_modulus_pa - e_t).abs() / e_t;
    assert!(
        off < 0.02,
        "E {:.4e} in compression, {e_t:.4e} in tension",
        c.youngs_modulus_pa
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
    // Before it cracks the disc carries the elastic solution's tension across the middle of
    // its loaded diameter (2P/(πDt), Hondros 1959); the platens' contact width lowers it by
    // a few per cent (measured 0.925 on this disc).
    assert!((p.centre_stress_ratio - 1.0).abs() < 0.1, "{p:?}");
    // σ_t = 2P/(πDt) at the peak load.
    let sigma = 2.0 * p.peak_load_n / (std::f64::consts::PI * 0.02 * 0.01);
    assert!(
        (p.tensile_strength_pa - sigma).abs() < 1e-9 * sigma,
        "{p:?}"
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
