//! Regular lattices of equal spheres for verification against analytic results.

use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Lattice type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LatticeKind {
    /// Simple cubic, spacing 2r (6 touching neighbours).
    Sc,
    /// Face-centred cubic, cube edge 2√2 r (12 touching neighbours).
    Fcc,
}

/// Centres of a lattice of touching spheres of radius `r` with `cells` unit cells along x, y,
/// z, starting at `r` from the origin so that all spheres lie in the positive octant.
pub fn lattice_positions(kind: LatticeKind, cells: [usize; 3], r: f64) -> Vec<DVec3> {
    let mut out = Vec::new();
    match kind {
        LatticeKind::Sc => {
            let a = 2.0 * r;
            for z in 0..cells[2] {
                for y in 0..cells[1] {
                    for x in 0..cells[0] {
                        out.push(DVec3::new(
                            r + a * x as f64,
                            r + a * y as f64,
                            r + a * z as f64,
                        ));
                    }
                }
            }
        }
        LatticeKind::Fcc => {
            let a = 2.0 * std::f64::consts::SQRT_2 * r;
            let basis = [
                DVec3::ZERO,
                DVec3::new(0.5, 0.5, 0.0),
                DVec3::new(0.5, 0.0, 0.5),
                DVec3::new(0.0, 0.5, 0.5),
            ];
            for z in 0..cells[2] {
                for y in 0..cells[1] {
                    for x in 0..cells[0] {
                        for b in basis {
                            let p = (DVec3::new(x as f64, y as f64, z as f64) + b) * a;
                            out.push(p + DVec3::splat(r));
                        }
                    }
                }
            }
        }
    }
    out
}

/// Cells per axis of a roughly cubic lattice holding about `n` spheres.
pub fn cells_for(kind: LatticeKind, n: usize) -> [usize; 3] {
    cells_for_box(kind, n, [1.0, 1.0, 1.0])
}

/// Unit cells along x, y, z for about `n` spheres in a box with side ratios `aspect`
/// (positive; at least one cell along each axis).
pub fn cells_for_box(kind: LatticeKind, n: usize, aspect: [f64; 3]) -> [usize; 3] {
    let per_cell = match kind {
        LatticeKind::Sc => 1.0,
        LatticeKind::Fcc => 4.0,
    };
    let mean = (aspect[0] * aspect[1] * aspect[2]).cbrt();
    let c = (n as f64 / per_cell).cbrt();
    aspect.map(|a| ((c * a / mean).round() as usize).max(1))
}
