//! Export to LAMMPS's BPM package (bonded-particle models; Clemmer et al. 2024, Soft Matter
//! 20:1702): a data file of the bonded specimen, an input script that runs the same virtual
//! test, and the reading of the curve that script writes (docs/lammps.md).
//!
//! Mapping of demcal's bond (docs/model.md, "Bonds"):
//!
//! | demcal | LAMMPS | match |
//! | --- | --- | --- |
//! | normal spring `k_t = E_b π r̄²/L0` per bond | `K_r` (bpm/rotational) or `k` (bpm/spring) per bond type, one type a bond | exact |
//! | normal dashpot `γ = 2ζ√(k_t m*)` per bond | `γ_n` / `γ` | exact |
//! | break on `(d − L0)/L0 > ε_max`, or on `σ > σ_t` | `F_r,c = k_t ε_c L0` (bpm/rotational), `ε_c` (bpm/spring), smoothing off | exact in tension; bpm/spring also breaks a bond compressed past `ε_c` |
//! | incremental shear spring `κ k_t` at the contact points (lever `r_i`) | `K_s` of bpm/rotational, from the rotation of the bond in each particle's frame (lever `r/2`) | first order, where `r_i = L0/2`; differs in rotations otherwise |
//! | shear dashpot `√κ γ` | `γ_s` (sliding damping of the objective velocity) | approximate, as the spring |
//! | no bending or twisting spring | `K_b = K_t = 0`, `γ_r = γ_t = 0` | exact |
//! | contacts of unbonded pairs | `pair_style granular` at the mean radius | approximate (they act after fracture only: before it every touching pair is bonded) |
//!
//! Refused, by the key that sets them: the elastic–plastic bond and the particle yield rule,
//! the volumetric term, re-bonding, a compression spring stiffer or softer than the tension
//! spring, the Mohr–Coulomb shear strength, Cundall's local damping, viscoelastic contact
//! damping and a tensile pace switch.

use crate::dem::{ContactLaw, Simulation};
use crate::experiment::clamps::{self, layer_pair, BOTTOM, TOP};
use crate::experiment::properties::TensileProperties;
use crate::experiment::tensile::{self, TensileSample, TensileSpec};
use crate::experiment::Experiment;
use crate::run::file::ContactLawName;
use crate::run::{self, ExperimentFile, RunError};
use crate::util::check::{ConfigError, FieldError};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The data file the export writes.
pub const DATA_FILE: &str = "data.lammps";
/// The input script the export writes.
pub const INPUT_FILE: &str = "in.lammps";
/// The bonds' coefficients, one `bond_coeff` a bond type, which the script includes (a
/// data file's coefficients need the bond style before the box, which BPM styles refuse).
pub const BOND_COEFF_FILE: &str = "bond-coeffs.lammps";
/// What a reading of the run's results needs (the test and its geometry), written beside them.
pub const META_FILE: &str = "export.json";
/// The curve the input script writes.
pub const CURVE_FILE: &str = "lammps-curve.txt";

/// A force or moment limit that never acts (bpm/rotational divides by its limits).
const NEVER: f64 = 1e300;

/// What an export wrote, for reading the run's results back ([`META_FILE`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Exported {
    /// A tensile test.
    Tensile(TensileExport),
    /// Oblique impacts of one sphere.
    Oblique(ObliqueExport),
}

fn to_json(e: &Exported) -> String {
    serde_json::to_string_pretty(e).expect("serialises")
}

/// An exported oblique impact: what its results are read against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObliqueExport {
    /// The experiment file exported.
    pub source: PathBuf,
    /// Impact speed, m/s.
    pub speed_m_per_s: f64,
    /// Impact angles from the normal, degrees.
    pub angles_deg: Vec<f64>,
    /// Time step, s (the engine's own, refined for a lone sphere's contact).
    pub time_step_s: f64,
}

/// LAMMPS bond style of an export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BondStyle {
    /// `bpm/spring`: central springs and dashpots only (a bond without a shear spring).
    Spring,
    /// `bpm/rotational`: normal and shear springs and dashpots, bending and twisting off.
    Rotational,
}

impl BondStyle {
    /// The style's LAMMPS name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Spring => "bpm/spring",
            Self::Rotational => "bpm/rotational",
        }
    }
}

/// What a reading of the exported run's curve needs, m and m² (written as [`META_FILE`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensileExport {
    /// The experiment file exported.
    pub source: PathBuf,
    /// Bond style of the script.
    pub bond_style: BondStyle,
    /// Spheres and bonds exported.
    pub particles: usize,
    /// Bonds exported (all intact).
    pub bonds: usize,
    /// Time step, s (the engine's own).
    pub time_step_s: f64,
    /// Steps between the curve's samples.
    pub sample_every: u64,
    /// Initial cross-section S0 of the gauge section, m².
    pub area_m2: f64,
    /// Extensometer gauge length, m.
    pub gauge_length_m: f64,
    /// Distance between the extensometer layers' mean reference heights, m.
    pub gauge_span_m: f64,
    /// Mean reference heights of the lower and upper extensometer layers, m.
    pub layer_heights_m: [f64; 2],
    /// Length of each clamp zone, m.
    pub clamp_length_m: f64,
    /// Free length between the clamp zones, m.
    pub free_length_m: f64,
}

/// Which bond style the experiment's laws map to, or the first setting without a LAMMPS
/// counterpart (its field and why).
pub fn bond_style(cfg: &ExperimentFile) -> Result<BondStyle, FieldError> {
    let b = &cfg.bond;
    let refuse = |field: &str, why: &str| Err(FieldError::new(field, why));
    if b.yield_strain.is_some() {
        return refuse(
            "bond.yield_strain",
            "the elastic–plastic bond has no counterpart in LAMMPS's BPM bonds, which are \
             elastic to breakage; only elastic–brittle experiments are exported",
        );
    }
    if b.volumetric_ratio != 0.0 {
        return refuse(
            "bond.volumetric_ratio",
            "the many-body volumetric term has no counterpart among LAMMPS's pairwise BPM bonds",
        );
    }
    if b.rebond_overlap.is_some() {
        return refuse(
            "bond.rebond_overlap",
            "re-bonding during a run has no counterpart in the exported script",
        );
    }
    if b.compression_ratio != 1.0 {
        return refuse(
            "bond.compression_ratio",
            "LAMMPS's BPM bonds have one normal stiffness in tension and compression (set 1)",
        );
    }
    if b.cohesion_pa.is_some() {
        return refuse(
            "bond.cohesion_pa",
            "bpm/rotational breaks on a sum of force ratios, not on a Mohr–Coulomb line: the \
             bond's shear strength has no counterpart",
        );
    }
    if cfg.engine.local_damping != 0.0 {
        return refuse(
            "engine.local_damping",
            "Cundall's local damping has no counterpart in LAMMPS",
        );
    }
    if cfg.contact.viscoelastic_time_s.is_some() {
        return refuse(
            "contact.viscoelastic_time_s",
            "viscoelastic contact damping is not exported",
        );
    }
    Ok(if b.shear_ratio > 0.0 {
        BondStyle::Rotational
    } else {
        BondStyle::Spring
    })
}

/// The test of an experiment that is exported, or why it is not.
fn check_test(cfg: &ExperimentFile) -> Result<(), FieldError> {
    match &cfg.experiment {
        Experiment::Tensile(t) if t.fast_velocity_m_per_s.is_some() => Err(FieldError::new(
            "tensile.fast_velocity_m_per_s",
            "a pace switch is not exported; export the test at one pace",
        )),
        Experiment::Tensile(_) => Ok(()),
        Experiment::Oblique(_) if cfg.specimen.particles != Some(1) => Err(FieldError::new(
            "specimen.particles",
            "the oblique impact is exported for one sphere (specimen.particles = 1); \
             --specimen-only exports a bonded body's spheres",
        )),
        Experiment::Oblique(_) if cfg.contact.law != ContactLawName::Linear => {
            Err(FieldError::new(
                "contact.law",
                "the Hertz law's dashpot 2ζ√(k(δ) m) has no counterpart among LAMMPS's \
                 granular damping models; the linear law maps exactly",
            ))
        }
        Experiment::Oblique(_) => Ok(()),
        other => Err(FieldError::new(
            "experiment",
            format!(
                "the export of a {} test is not built (tensile and oblique only); \
                 --specimen-only exports any specimen's spheres",
                other.kind()
            ),
        )),
    }
}

/// What `demcal export --format lammps` wrote.
#[derive(Debug)]
pub struct Written {
    /// The files, in the order written.
    pub files: Vec<PathBuf>,
    /// One line for the user.
    pub summary: String,
}

fn config(file: &Path) -> impl Fn(FieldError) -> RunError + '_ {
    move |e| RunError::Config(e.in_file(file, ""))
}

/// Export the experiment in `file` into the folder `out`: the bonded specimen (first
/// replica) as a LAMMPS data file and its test as an input script, or with
/// `specimen_only` the spheres alone (positions, radii, masses; no bonds, no script).
pub fn export_file(
    file: &Path,
    out: &Path,
    specimen_only: bool,
    threads: Option<usize>,
) -> Result<Written, RunError> {
    export_experiment(
        ExperimentFile::load(file)?,
        file,
        out,
        specimen_only,
        threads,
    )
}

/// [`export_file`] of an experiment already read (a stored trial's); `file` names it in
/// messages and in the files' comments, and relative module paths are taken from its folder.
pub fn export_experiment(
    cfg: ExperimentFile,
    file: &Path,
    out: &Path,
    specimen_only: bool,
    threads: Option<usize>,
) -> Result<Written, RunError> {
    // Refuse before any packing: a setting without counterpart is bad input.
    let style = if specimen_only {
        None
    } else {
        check_test(&cfg).map_err(config(file))?;
        Some(bond_style(&cfg).map_err(config(file))?)
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .map_err(|e| RunError::Failed(e.to_string()))?;
    let prep = run::prepare(cfg, file, &pool)?;
    let body = &prep.bodies[0];
    let io = |e: std::io::Error| RunError::Failed(format!("{}: {e}", out.display()));
    std::fs::create_dir_all(out).map_err(io)?;
    let mut sim = run::simulation(&prep.cfg, body, &pool);
    let write = |files: Vec<(&str, String)>| -> Result<Vec<PathBuf>, RunError> {
        files
            .into_iter()
            .map(|(name, text)| {
                let path = out.join(name);
                std::fs::write(&path, text).map_err(io)?;
                Ok(path)
            })
            .collect()
    };
    let t = match (style, &prep.cfg.experiment) {
        (Some(style), Experiment::Tensile(t)) => (style, t),
        (Some(_), Experiment::Oblique(o)) => {
            return oblique(&mut sim, o, &prep.cfg, file).and_then(|(meta, script)| {
                Ok(Written {
                    summary: format!(
                        "oblique impact of one sphere at {} angles, time step {:.4e} s",
                        meta.angles_deg.len(),
                        meta.time_step_s
                    ),
                    files: write(vec![
                        (INPUT_FILE, script),
                        (META_FILE, to_json(&Exported::Oblique(meta))),
                    ])?,
                })
            });
        }
        _ => {
            return Ok(Written {
                summary: format!("{} spheres", sim.particles.len()),
                files: write(vec![(DATA_FILE, spheres_data(&sim, file))])?,
            })
        }
    };
    let (style, t) = t;
    let (area, gauge_default, _) = prep.shape.gauge().expect("a tensile test's shape");
    let gauge_length = t.gauge_length_mm.map_or(gauge_default, |g| g * 1e-3);
    let clamp_length = t.clamp_length_mm * 1e-3;
    let (z, free_length) = clamps::clamp_ends(&mut sim, clamp_length);
    let (lower, upper, span) = layer_pair(&sim, &z, 0.5 * gauge_length);
    let mean_z = |ids: &[usize]| ids.iter().map(|&i| z[i]).sum::<f64>() / ids.len().max(1) as f64;
    let mut layer = vec![0u8; sim.particles.len()];
    for &i in &lower.particles {
        layer[i] = 1;
    }
    for &i in &upper.particles {
        layer[i] = 2;
    }
    let meta = TensileExport {
        source: file.to_path_buf(),
        bond_style: style,
        particles: sim.particles.len(),
        bonds: sim.bonds.len(),
        time_step_s: sim.dt(),
        sample_every: t.sample_every,
        area_m2: area,
        gauge_length_m: gauge_length,
        gauge_span_m: span,
        layer_heights_m: [mean_z(&lower.particles), mean_z(&upper.particles)],
        clamp_length_m: clamp_length,
        free_length_m: free_length,
    };
    let data = bonded_data(&sim, &layer, style, file, false);
    let coefficients = bond_coeff_commands(&sim, style, &BondConstants::of(&prep.cfg));
    let script = tensile_script(&sim, t, &prep.cfg, &meta);
    let files = write(vec![
        (DATA_FILE, data),
        (BOND_COEFF_FILE, coefficients),
        (INPUT_FILE, script),
        (META_FILE, to_json(&Exported::Tensile(meta.clone()))),
    ])?;
    Ok(Written {
        summary: format!(
            "tensile test: {} spheres, {} bonds ({}), time step {:.4e} s",
            meta.particles,
            meta.bonds,
            style.name(),
            meta.time_step_s
        ),
        files,
    })
}

/// The box of a data file: the engine's escape box where the test sets one (a sphere
/// outside it is lost to LAMMPS as it fails a demcal run), else the spheres' box widened by
/// its largest extent.
fn data_box(sim: &Simulation) -> (DVec3, DVec3) {
    sim.params().domain.unwrap_or_else(|| {
        let (lo, hi) = crate::util::bounding_box(&sim.particles.position);
        let margin = (hi - lo).max_element() + 2.0 * sim.particles.mean_radius();
        (lo - DVec3::splat(margin), hi + DVec3::splat(margin))
    })
}

/// Density that gives sphere `i` the engine's mass (mass scale included), kg/m³.
fn density_of(sim: &Simulation, i: usize) -> f64 {
    let r = sim.particles.radius[i];
    sim.particles.mass[i] / (4.0 / 3.0 * std::f64::consts::PI * r * r * r)
}

/// Header lines and the Atoms section (`atom_style bpm/sphere`: id, molecule, type,
/// diameter, density, x, y, z) of `sim`'s spheres, types and molecules given.
fn atoms(
    out: &mut String,
    sim: &Simulation,
    kind: impl Fn(usize) -> (u8, u8),
    bonds: usize,
    bond_types: usize,
) {
    let n = sim.particles.len();
    let (lo, hi) = data_box(sim);
    let _ = writeln!(out, "{n} atoms\n3 atom types");
    if bonds > 0 {
        let _ = writeln!(out, "{bonds} bonds\n{bond_types} bond types");
        // Room for the special lists that bonds build.
        let most = (0..n)
            .map(|i| sim.bonds.of_particle(i).count())
            .max()
            .unwrap_or(0);
        let _ = writeln!(out, "{most} extra bond per atom");
    }
    let _ = writeln!(out);
    for (axis, (a, b)) in ["x", "y", "z"]
        .iter()
        .zip([(lo.x, hi.x), (lo.y, hi.y), (lo.z, hi.z)])
    {
        let _ = writeln!(out, "{a:.17e} {b:.17e} {axis}lo {axis}hi");
    }
    let _ = writeln!(out, "\nAtoms # bpm/sphere\n");
    let p = &sim.particles;
    for i in 0..n {
        let (t, m) = kind(i);
        let x = p.position[i];
        let _ = writeln!(
            out,
            "{} {m} {t} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}",
            i + 1,
            2.0 * p.radius[i],
            density_of(sim, i),
            x.x,
            x.y,
            x.z
        );
    }
}

/// A data file of the spheres alone (type 1, molecule 0): for users who bring their own
/// model.
fn spheres_data(sim: &Simulation, source: &Path) -> String {
    let mut out = format!(
        "LAMMPS data file: the spheres of {} (demcal {}), SI units, atom_style bpm/sphere\n\n",
        source.display(),
        env!("CARGO_PKG_VERSION")
    );
    atoms(&mut out, sim, |_| (1, 0), 0, 0);
    out
}

/// The strain at which an elastic bond breaks in tension: the strain limit, or the tensile
/// strength's strain where it is lower (σ = E_b ε).
fn break_strain(cfg: &ExperimentFile) -> f64 {
    let strength_strain = cfg
        .bond
        .tensile_strength_pa
        .map_or(f64::INFINITY, |s| s / cfg.bond.micro_modulus_pa);
    cfg.bond.max_strain.min(strength_strain)
}

/// The constants every exported bond shares: with each bond's rest length, radii and
/// dashpot (the engine's own) they give its coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BondConstants {
    /// Bond micro-modulus `E_b`, Pa.
    pub micro_modulus_pa: f64,
    /// Shear ratio κ = k_s/k_t.
    pub shear_ratio: f64,
    /// Tensile strain at which a bond breaks (infinite: never).
    pub break_strain: f64,
}

impl BondConstants {
    /// The constants of an experiment's bonds.
    fn of(cfg: &ExperimentFile) -> Self {
        Self {
            micro_modulus_pa: cfg.bond.micro_modulus_pa,
            shear_ratio: cfg.bond.shear_ratio,
            break_strain: break_strain(cfg),
        }
    }
}

/// The coefficients of bond `b` under `style`, in the order of its `bond_coeff`.
fn bond_coefficients(sim: &Simulation, b: usize, style: BondStyle, c: &BondConstants) -> String {
    let [i, j] = sim.bonds.pair(b);
    let p = &sim.particles;
    let l0 = sim.bonds.rest_length[b];
    let k = c.micro_modulus_pa * crate::dem::bonds::bond_area(p.radius[i], p.radius[j]) / l0;
    let gamma = sim.bonds.damping[b];
    let finite = |x: f64| if x.is_finite() { x.min(NEVER) } else { NEVER };
    match style {
        BondStyle::Spring => format!("{k:.17e} {:.17e} {gamma:.17e}", finite(c.break_strain)),
        BondStyle::Rotational => {
            let kappa = c.shear_ratio;
            format!(
                "{k:.17e} {:.17e} 0 0 {:.17e} {NEVER:e} {NEVER:e} {NEVER:e} {gamma:.17e} {:.17e} 0 0",
                kappa * k,
                finite(k * c.break_strain * l0),
                kappa.sqrt() * gamma,
            )
        }
    }
}

/// The data file of a bonded specimen: types 1 (free), 2 (bottom clamp), 3 (top clamp);
/// molecules 1 and 2 the lower and upper extensometer layers; one bond type a bond (the
/// coefficients are in [`BOND_COEFF_FILE`]).
/// `one_type`: every bond of type 1 instead (for timing; see [`bench_files`]).
fn bonded_data(
    sim: &Simulation,
    layer: &[u8],
    style: BondStyle,
    source: &Path,
    one_type: bool,
) -> String {
    let nb = sim.bonds.len();
    let mut out = format!(
        "LAMMPS data file: the bonded specimen of {} (demcal {}), SI units, atom_style \
         bpm/sphere, bond_style {}\n\n",
        source.display(),
        env!("CARGO_PKG_VERSION"),
        style.name()
    );
    let group = &sim.particles.group;
    let kind = |i: usize| {
        let t = match group[i] {
            BOTTOM => 2,
            TOP => 3,
            _ => 1,
        };
        (t, layer[i])
    };
    atoms(&mut out, sim, kind, nb, if one_type { 1 } else { nb });
    let _ = writeln!(out, "\nBonds\n");
    for b in 0..nb {
        let [i, j] = sim.bonds.pair(b);
        let t = if one_type { 1 } else { b + 1 };
        let _ = writeln!(out, "{} {t} {} {}", b + 1, i + 1, j + 1);
    }
    out
}

/// The `bond_coeff` commands of every bond type (one a bond).
fn bond_coeff_commands(sim: &Simulation, style: BondStyle, constants: &BondConstants) -> String {
    let mut out = format!("# bond_style {}: one bond type a bond\n", style.name());
    for b in 0..sim.bonds.len() {
        let _ = writeln!(
            out,
            "bond_coeff {} {}",
            b + 1,
            bond_coefficients(sim, b, style, constants)
        );
    }
    out
}

/// `pair_style granular` coefficients for the engine's contact law at the mean radius and
/// mass, and a note on them for the script's comments.
fn contact_coefficients(sim: &Simulation) -> (String, String) {
    let r = sim.particles.mean_radius();
    let n = sim.particles.len().max(1) as f64;
    let m = sim.particles.mass.iter().sum::<f64>() / n;
    let m_eff = 0.5 * m;
    let c = sim.params().contact.clone().unwrap_or_default();
    let zeta = c.damping_ratio;
    let friction = c.static_friction;
    match c.law {
        ContactLaw::Hertz {
            youngs_modulus: modulus,
            poisson_ratio,
        } => {
            // Two spheres of one material (docs/model.md): the reference stiffness for the
            // dashpot is the Hertz stiffness at an overlap of 2 % of R*.
            let k = modulus * r;
            let eta = 2.0 * zeta * (k * m_eff).sqrt();
            (
                format!(
                    "hertz/material {modulus:.6e} {eta:.6e} {poisson_ratio} tangential mindlin \
                     NULL 0.0 {friction} damping velocity",
                ),
                format!("Hertz, E {modulus:.4e} Pa, ν {poisson_ratio}; dashpot at the mean radius"),
            )
        }
        ContactLaw::Linear {
            modulus,
            tangential_ratio,
        } => {
            let k = crate::dem::contacts::linear_pair_stiffness(modulus, r, r);
            let eta = 2.0 * zeta * (k * m_eff).sqrt();
            let kt = tangential_ratio * k;
            (
                format!(
                    "hooke {k:.6e} {eta:.6e} tangential linear_history {kt:.6e} 0.0 {friction} \
                     damping velocity",
                ),
                format!("linear, k_n {k:.4e} N/m at the mean radius {r:.4e} m"),
            )
        }
    }
}

/// The commands every exported bonded run starts with: SI units, the BPM atom style and
/// special-bond weights, the data file and bond coefficients, `pair_style granular` with
/// `pair` for unbonded contacts, the engine's skin, and the groups of free spheres (type 1)
/// and of the bottom and top clamp zones (types 2 and 3).
fn bpm_setup(sim: &Simulation, style: BondStyle, pair: &str) -> String {
    let longest = sim.bonds.rest_length.iter().cloned().fold(0.0, f64::max);
    let r_max = sim.particles.radius.iter().cloned().fold(0.0, f64::max);
    let skin = sim.params().skin_ratio * sim.particles.mean_radius();
    format!(
        "units           si\n\
         dimension       3\n\
         boundary        f f f\n\
         atom_style      bpm/sphere\n\
         special_bonds   lj 0.0 1.0 1.0 coul 1.0 1.0 1.0\n\
         newton          on off\n\
         comm_modify     vel yes cutoff {:.6e}\n\
         read_data       {DATA_FILE}\n\
         bond_style      {} smooth no\n\
         include         {BOND_COEFF_FILE}\n\
         pair_style      granular\n\
         pair_coeff      * * {pair}\n\
         neighbor        {skin:.6e} bin\n\
         neigh_modify    every 1 delay 0 check yes\n\
         \n\
         group           free type 1\n\
         group           bottom type 2\n\
         group           top type 3\n",
        // Ghost atoms must reach every bond partner, stretched to its break.
        2.0 * (longest + 2.0 * r_max),
        style.name(),
    )
}

/// The input script of the tensile test: the clamps as moving groups with the engine's
/// half-cosine ramp, the engine's time step, and a curve of clamp displacement, clamp
/// forces, extensometer layers and intact bonds every `sample_every` steps.
fn tensile_script(
    sim: &Simulation,
    t: &tensile::TensileConfig,
    cfg: &ExperimentFile,
    meta: &TensileExport,
) -> String {
    let v = DVec3::from(t.velocity_m_per_s);
    let ramp = t.ramp_s;
    let (pair, contact_note) = contact_coefficients(sim);
    let style = meta.bond_style;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# demcal {}: the tensile test of {}, for LAMMPS's BPM package.",
        env!("CARGO_PKG_VERSION"),
        meta.source.display()
    );
    let _ = writeln!(
        s,
        "# Units SI (m, kg, s, N). Run: lmp -in {INPUT_FILE}; it writes {CURVE_FILE}, which\n\
         # `demcal export --read <this folder>` turns into demcal's tensile properties.\n\
         #\n\
         # Mapping (docs/lammps.md):\n\
         # - one bond type a bond: normal spring k_t = E_b pi rbar^2 / L0 and dashpot exact;\n\
         #   break at the tensile strain {} (smoothing off) exact in tension{};\n\
         # - shear spring kappa = {}: {};\n\
         # - contacts of unbonded pairs ({contact_note}): approximate;\n\
         # - clamps: types 2 (bottom, held) and 3 (top, pulled at ({}, {}, {}) m/s after a\n\
         #   half-cosine ramp of {ramp:e} s); spheres of type 1 are free;\n\
         # - extensometer: molecules 1 and 2, the layers {:.6e} m apart at the start;\n\
         # - masses: each sphere's density gives the engine's mass (mass scale {}).",
        break_strain(cfg),
        match style {
            BondStyle::Spring => "; bpm/spring also breaks a bond compressed past it",
            BondStyle::Rotational => "",
        },
        cfg.bond.shear_ratio,
        match style {
            BondStyle::Spring => "none (bpm/spring, central forces only)",
            BondStyle::Rotational =>
                "bpm/rotational's K_s, first-order equal (lever r/2 against the sphere radius)",
        },
        v.x,
        v.y,
        v.z,
        meta.gauge_span_m,
        cfg.engine.mass_scale,
    );
    let _ = writeln!(
        s,
        "\n{}\
         group           lower molecule 1\n\
         group           upper molecule 2\n\
         \n\
         timestep        {:.17e}\n\
         reset_timestep  0\n\
         variable        t equal step*dt\n\
         variable        T equal {ramp:.17e}\n",
        bpm_setup(sim, style, &pair),
        meta.time_step_s,
    );
    // The clamp path: the ramp's velocity and its integral, per axis.
    for (axis, c) in ["x", "y", "z"].iter().zip([v.x, v.y, v.z]) {
        let _ = writeln!(
            s,
            "variable        v{axis} equal \"(v_t<v_T)*{c:.17e}*0.5*(1-cos(PI*v_t/v_T))+(v_t>=v_T)*{c:.17e}\"\n\
             variable        d{axis} equal \"(v_t<v_T)*{c:.17e}*0.5*(v_t-v_T/PI*sin(PI*v_t/v_T))+(v_t>=v_T)*{c:.17e}*(v_t-0.5*v_T)\""
        );
    }
    let every = t.sample_every;
    let _ = writeln!(
        s,
        "\nfix             integrate free nve/bpm/sphere\n\
         fix             hold bottom move linear 0.0 0.0 0.0\n\
         fix             pull top move variable v_dx v_dy v_dz v_vx v_vy v_vz\n\
         \n\
         # The load: the specimen's pull on each clamp (its forces are ignored by fix move).\n\
         variable        ftop equal -fcm(top,z)\n\
         variable        fbottom equal fcm(bottom,z)\n\
         compute         zlower lower reduce ave z\n\
         compute         zupper upper reduce ave z\n\
         compute         nbond all nbond/atom\n\
         compute         bondsum all reduce sum c_nbond\n\
         variable        zl equal c_zlower\n\
         variable        zu equal c_zupper\n\
         variable        bonds equal c_bondsum/2\n\
         fix             curve all print {every} \"${{t}} ${{dz}} ${{ftop}} ${{fbottom}} ${{zl}} ${{zu}} ${{bonds}}\" file {CURVE_FILE} screen no title \"# time_s clamp_displacement_m force_top_n force_bottom_n z_lower_m z_upper_m intact_bonds\"\n\
         \n\
         # demcal's stop rules: after the peak, a load below {} of it; a clamp strain of {}.\n\
         fix             history all vector {every} v_ftop\n\
         variable        peak equal max(f_history)\n\
         variable        stop equal \"(v_peak>0)*(v_ftop<{}*v_peak)+(v_dz>{:.17e})\"\n\
         fix             halt all halt {every} v_stop > 0.5 error continue\n\
         thermo          {}\n\
         thermo_style    custom step time v_ftop v_bonds\n\
         thermo_modify   lost ignore lost/bond ignore\n\
         run             {}",
        t.stop_fraction,
        t.max_strain,
        t.stop_fraction,
        t.max_strain * meta.free_length_m,
        every * 20,
        t.max_steps,
    );
    s
}

/// The input files of `demcal bench`'s workload for LAMMPS: the bar's spheres and bonds
/// (types 2 and 3 the held and the pulled end, as the bench's groups 1 and 2), and a script
/// that runs the same steps: the same time step, the pulled end at `pull_speed` m/s along z
/// from the first step, a setup run of no steps, then `repeat` runs of `steps` steps, each
/// of which LAMMPS times on its own (its "MPI task timing breakdown", whose Bond row is the
/// bond pass). The bonds are one type a bond with the engine's constants, or with
/// `one_type` all of one type whose coefficients are the first bond's: other physics (one
/// stiffness for all), but LAMMPS's fastest setting, which reads no coefficients per bond.
pub fn bench_files(
    sim: &Simulation,
    style: BondStyle,
    constants: &BondConstants,
    pull_speed: f64,
    steps: u64,
    repeat: usize,
    one_type: bool,
) -> Vec<(&'static str, String)> {
    let layer = vec![0u8; sim.particles.len()];
    let data = bonded_data(sim, &layer, style, Path::new("demcal bench"), one_type);
    let coefficients = if one_type {
        format!(
            "# bond_style {}: one bond type, the first bond's coefficients\nbond_coeff 1 {}\n",
            style.name(),
            bond_coefficients(sim, 0, style, constants)
        )
    } else {
        bond_coeff_commands(sim, style, constants)
    };
    let (pair, contact_note) = contact_coefficients(sim);
    let mut s = format!(
        "# demcal {}: the workload of `demcal bench` ({} spheres, {} bonds, {}), for timing\n\
         # against the engine on the same bar. Run: lmp -in {INPUT_FILE} (one process, one\n\
         # thread: OMP_NUM_THREADS=1). Contacts: {contact_note}.\n\n\
         {}\
         timestep        {:.17e}\n\
         fix             integrate free nve/bpm/sphere\n\
         fix             hold bottom move linear 0.0 0.0 0.0\n\
         fix             pull top move linear 0.0 0.0 {pull_speed:.17e}\n\
         compute         nbond all nbond/atom\n\
         compute         bondsum all reduce sum c_nbond\n\
         variable        bonds equal c_bondsum/2\n\
         thermo_style    custom step time v_bonds\n\
         thermo          {steps}\n\
         run             0\n",
        env!("CARGO_PKG_VERSION"),
        sim.particles.len(),
        sim.bonds.len(),
        style.name(),
        bpm_setup(sim, style, &pair),
        sim.dt(),
    );
    for _ in 0..repeat.max(1) {
        let _ = writeln!(s, "run             {steps}");
    }
    vec![
        (DATA_FILE, data),
        (BOND_COEFF_FILE, coefficients),
        (INPUT_FILE, s),
    ]
}

/// The results file of an exported oblique impact.
pub const OBLIQUE_FILE: &str = "lammps-oblique.txt";

/// The input script of oblique impacts of one sphere on a rigid floor (z = 0), one run an
/// angle: launched as demcal launches it (its lowest point a tenth of its radius above the
/// floor, no spin, no gravity), stopped once it has left the floor and is above its launch
/// height, its velocities and spin then appended to [`OBLIQUE_FILE`]. The linear contact
/// law maps exactly onto `fix wall/gran granular hooke` with `mass_velocity` damping.
fn oblique(
    sim: &mut Simulation,
    o: &crate::experiment::oblique::ObliqueConfig,
    cfg: &ExperimentFile,
    source: &Path,
) -> Result<(ObliqueExport, String), RunError> {
    crate::experiment::floor::resolve_lone_contact(sim);
    let dt = sim.dt();
    let p = &sim.particles;
    let (r, m) = (p.radius[0], p.mass[0]);
    let c = &cfg.contact;
    let modulus = c.modulus_pa.unwrap_or(cfg.bond.micro_modulus_pa);
    // demcal's linear law on a wall: k_n = E_c π r² / r, k_t = ratio k_n, dashpots
    // 2ζ√(k m) of the sphere's mass (docs/model.md).
    let k_n = modulus * std::f64::consts::PI * r;
    let k_t = c.tangential_ratio * k_n;
    let eta = 2.0 * c.damping_ratio * (k_n / m).sqrt();
    // The launch gap of demcal's oblique test.
    let gap = crate::experiment::oblique::ObliqueSpec::new(o.speed_m_per_s, 45.0).start_gap
        * sim.particles.mean_radius();
    let density = density_of(sim, 0);
    let reach = 100.0 * r;
    let angles: Vec<String> = o.angles_deg.iter().map(|a| format!("{a:?}")).collect();
    let meta = ObliqueExport {
        source: source.to_path_buf(),
        speed_m_per_s: o.speed_m_per_s,
        angles_deg: o.angles_deg.clone(),
        time_step_s: dt,
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# demcal {}: oblique impacts of one sphere of {}, for LAMMPS.\n\
         # Units SI (m, kg, s, N). Run: lmp -in {INPUT_FILE}; it appends a line an angle to\n\
         # {OBLIQUE_FILE} (angle_deg vx_m_per_s vz_m_per_s spin_y_rad_per_s), which\n\
         # `demcal export --read <this folder>` turns into demcal's restitutions.\n\
         #\n\
         # Mapping (docs/lammps.md), exact: demcal's linear law on the floor, k_n = E_c pi r\n\
         # = {k_n:.6e} N/m, k_t = {} k_n, dashpots 2 zeta sqrt(k m) (zeta {}), Coulomb mu {},\n\
         # no attraction (limit_damping); the sphere's radius {r:.6e} m and mass {m:.6e} kg;\n\
         # the engine's time step.",
        env!("CARGO_PKG_VERSION"),
        source.display(),
        c.tangential_ratio,
        c.damping_ratio,
        c.friction,
    );
    let _ = writeln!(
        s,
        "\nshell           rm -f {OBLIQUE_FILE}\n\
         variable        angle index {}\n\
         label           impact\n\
         clear\n\
         units           si\n\
         dimension       3\n\
         boundary        f f f\n\
         atom_style      sphere\n\
         atom_modify     map array\n\
         region          room block {:.6e} {reach:.6e} {:.6e} {reach:.6e} {:.6e} {reach:.6e}\n\
         create_box      1 room\n\
         create_atoms    1 single 0.0 0.0 {:.17e}\n\
         set             atom 1 diameter {:.17e} density {density:.17e}\n\
         pair_style      zero {:.6e}\n\
         pair_coeff      * *\n\
         timestep        {dt:.17e}\n\
         fix             floor all wall/gran granular hooke {k_n:.17e} {eta:.17e} damping \
         mass_velocity tangential linear_history {k_t:.17e} {:.17e} {} limit_damping zplane 0.0 NULL\n\
         fix             move all nve/sphere\n\
         variable        th equal v_angle*PI/180\n\
         velocity        all set $({speed:.17e}*sin(v_th)) 0.0 $(-{speed:.17e}*cos(v_th))\n\
         compute         spin all property/atom omegay\n\
         compute         spinsum all reduce sum c_spin\n\
         variable        vx equal vx[1]\n\
         variable        vz equal vz[1]\n\
         variable        wy equal c_spinsum\n\
         variable        stop equal \"(z[1]-{r:.17e}>{gap:.17e})*(vz[1]>0)\"\n\
         fix             halt all halt 1 v_stop > 0.5 error continue\n\
         thermo          0\n\
         run             {}\n\
         print           \"${{angle}} ${{vx}} ${{vz}} ${{wy}}\" append {OBLIQUE_FILE} screen no\n\
         next            angle\n\
         jump            SELF impact",
        angles.join(" "),
        -reach,
        -reach,
        -r,
        r + gap,
        2.0 * r,
        2.0 * r,
        c.tangential_ratio.sqrt(),
        c.friction,
        o.max_steps,
        speed = o.speed_m_per_s,
    );
    Ok((meta, s))
}

/// One angle's results of an exported oblique impact, as demcal reports them.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObliqueReading {
    /// Impact angle from the normal, degrees.
    pub angle_deg: f64,
    /// Normal restitution `v_n'/v_n`.
    pub normal_restitution: f64,
    /// Tangential restitution `v_t'/v_t`.
    pub tangential_restitution: f64,
    /// Rebound angle from the normal, degrees.
    pub rebound_angle_deg: f64,
    /// Spin about y after the impact, rad/s (positive: rolling forward).
    pub spin_rad_per_s: f64,
}

/// The results an exported run wrote into `dir`, as JSON: a tensile test's properties
/// ([`read_tensile`]) or an oblique impact's restitutions per angle.
pub fn read(dir: &Path) -> Result<serde_json::Value, RunError> {
    let meta_path = dir.join(META_FILE);
    let bad = |field: &str, e: String| RunError::Config(ConfigError::new(&meta_path, field, e));
    let text = crate::util::read_text_file(&meta_path).map_err(|e| bad("file", e))?;
    let exported: Exported = serde_json::from_str(&text).map_err(|e| bad("file", e.to_string()))?;
    match exported {
        Exported::Tensile(meta) => {
            Ok(serde_json::to_value(read_tensile(dir, &meta)?).expect("serialises"))
        }
        Exported::Oblique(meta) => {
            Ok(serde_json::to_value(read_oblique(dir, &meta)?).expect("serialises"))
        }
    }
}

/// Finite numbers of one whitespace-separated line of a results file (`line N` and why).
fn numbers(line: &str, k: usize, count: usize) -> Result<Vec<f64>, (String, String)> {
    let at = || format!("line {}", k + 1);
    let values: Vec<f64> = line
        .split_whitespace()
        .map(|v| v.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| (at(), e.to_string()))?;
    if values.len() != count {
        return Err((
            at(),
            format!("expected {count} numbers, found {}", values.len()),
        ));
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err((at(), "a number is not finite: the LAMMPS run failed".into()));
    }
    Ok(values)
}

fn read_oblique(dir: &Path, meta: &ObliqueExport) -> Result<Vec<ObliqueReading>, RunError> {
    let path = dir.join(OBLIQUE_FILE);
    let text = crate::util::read_text_file(&path)
        .map_err(|e| RunError::Config(ConfigError::new(&path, "file", e)))?;
    let bad = |(line, e): (String, String)| RunError::Config(ConfigError::new(&path, line, e));
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v = numbers(line, k, 4).map_err(bad)?;
        let (sin, cos) = v[0].to_radians().sin_cos();
        out.push(ObliqueReading {
            angle_deg: v[0],
            normal_restitution: v[2] / (meta.speed_m_per_s * cos),
            tangential_restitution: v[1] / (meta.speed_m_per_s * sin),
            rebound_angle_deg: v[1].atan2(v[2]).to_degrees(),
            spin_rad_per_s: v[3],
        });
    }
    if out.len() != meta.angles_deg.len() {
        return Err(bad((
            "file".into(),
            format!(
                "{} impacts for {} angles: the LAMMPS run did not finish",
                out.len(),
                meta.angles_deg.len()
            ),
        )));
    }
    Ok(out)
}

/// The tensile properties of the curve an exported run wrote into `dir`, extracted as
/// demcal extracts its own (the stress from the mean of the two clamps' loads over S0; the
/// strain from the extensometer layers; no lateral strain, so no ν).
pub fn read_tensile(dir: &Path, meta: &TensileExport) -> Result<TensileProperties, RunError> {
    let curve_path = dir.join(CURVE_FILE);
    let text = crate::util::read_text_file(&curve_path)
        .map_err(|e| RunError::Config(ConfigError::new(&curve_path, "file", e)))?;
    let curve = parse_curve(&text, meta)
        .map_err(|(line, e)| RunError::Config(ConfigError::new(&curve_path, line, e)))?;
    let spec = TensileSpec {
        clamp_length: meta.clamp_length_m,
        gauge_length: meta.gauge_length_m,
        area: meta.area_m2,
        sensors: vec![0.0],
        modulus_window: None,
        loading: clamps::Loading {
            velocity: DVec3::ZERO,
            ramp_time: 0.0,
            sample_every: meta.sample_every,
            max_steps: 0,
            stop_fraction: 0.0,
            max_strain: 0.0,
            frames: None,
            later: None,
        },
    };
    Ok(tensile::extract(&curve, &spec, None))
}

/// The samples of an exported run's curve (`line N` and why, for a bad line).
fn parse_curve(text: &str, meta: &TensileExport) -> Result<Vec<TensileSample>, (String, String)> {
    let [z_lower0, z_upper0] = meta.layer_heights_m;
    let mut curve = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let values = numbers(line, k, 7)?;
        let [time, clamp, f_top, f_bottom, z_lower, z_upper, intact] = values[..] else {
            unreachable!("seven numbers")
        };
        let force = 0.5 * (f_top + f_bottom);
        let strain = ((z_upper - z_upper0) - (z_lower - z_lower0)) / meta.gauge_span_m;
        curve.push(TensileSample {
            time_s: time,
            clamp_displacement_m: clamp,
            clamp_strain: clamp / meta.free_length_m,
            strain,
            lateral_strain: 0.0,
            forces_n: vec![force],
            stress_pa: force / meta.area_m2,
            broken_bonds: meta.bonds.saturating_sub(intact.max(0.0) as usize),
            neck_area_ratio: 1.0,
        });
    }
    if curve.len() < 3 {
        return Err(("file".into(), "fewer than three samples".into()));
    }
    Ok(curve)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(extra: &str) -> ExperimentFile {
        let text = format!(
            "experiment = \"tensile\"\n\
             [specimen]\nparticles = 800\nmean_radius_mm = 0.5\nseed = 1\naspect = [1.0, 1.0, 4.0]\n\
             shape = \"din50125-b\"\ndims = {{ d_mm = 3.0, h_mm = 3.0, r_mm = 2.0, b_mm = 4.0 }}\n\
             [bond]\nsearch_radius = 1.2\nmicro_modulus_pa = 1e10\nmax_strain = 0.002\n{extra}\n\
             [tensile]\nvelocity_m_per_s = [0.0, 0.0, 0.1]\nclamp_length_mm = 2.0\n"
        );
        ExperimentFile::parse(&text, Path::new("t.toml")).expect("a valid file")
    }

    #[test]
    fn each_setting_without_a_counterpart_is_refused_by_its_key() {
        assert_eq!(bond_style(&file("")), Ok(BondStyle::Rotational));
        assert_eq!(
            bond_style(&file("shear_ratio = 0.0")),
            Ok(BondStyle::Spring)
        );
        for (extra, key) in [
            ("yield_strain = 0.001", "bond.yield_strain"),
            ("volumetric_ratio = 0.5", "bond.volumetric_ratio"),
            ("compression_ratio = 2.0", "bond.compression_ratio"),
            ("cohesion_pa = 1e7", "bond.cohesion_pa"),
            ("rebond_overlap = 0.1", "bond.rebond_overlap"),
        ] {
            let e = bond_style(&file(extra)).expect_err(extra);
            assert_eq!(e.field, key, "{extra}");
        }
        // The tensile strength alone is a strain limit: it maps.
        assert!(bond_style(&file("tensile_strength_pa = 2e7")).is_ok());
    }
}
