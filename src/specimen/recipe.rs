//! The specimen recipe shared by `demcal pack`/`cut` and the run layer: make a module (a
//! random packing or a lattice), rotate it about its centre, and cut a shape out of it.
//! Each step records itself in the module's history.

use super::lattice::{cells_for_box, lattice_positions, LatticeKind};
use super::module::Module;
use super::packing::{pack, PackError, PackSpec};
use glam::DVec3;
use serde_json::json;

/// A packed module: the random dense packing of `spec` (thesis, Aidi 2009, §3.2), its box
/// from the origin, and the packing statistics in its history.
pub fn packed_module(spec: &PackSpec) -> Result<Module, PackError> {
    let p = pack(spec)?;
    Ok(Module::new(
        p.positions,
        p.radii,
        [DVec3::ZERO, p.box_size],
        json!({"pack": spec, "fire_iterations": p.iterations, "stages": p.stages}),
    ))
}

/// A module of touching spheres of radius `radius` on a regular lattice with about
/// `particles` spheres in a box of side ratios `aspect` (for verification against analytic
/// moduli).
pub fn lattice_module(
    kind: LatticeKind,
    particles: usize,
    radius: f64,
    aspect: [f64; 3],
) -> Result<Module, String> {
    if aspect.iter().any(|a| !(*a > 0.0 && a.is_finite())) {
        return Err(format!("aspect: ratios must be positive, got {aspect:?}"));
    }
    let cells = cells_for_box(kind, particles, aspect);
    let per_cell = match kind {
        LatticeKind::Sc => 1,
        LatticeKind::Fcc => 4,
    };
    let count = cells
        .iter()
        .try_fold(per_cell as u64, |n, c| n.checked_mul(*c as u64))
        .unwrap_or(u64::MAX);
    crate::util::check_memory("spheres", count, crate::util::BYTES_PER_SPHERE)
        .map_err(|e| format!("particles: {e}"))?;
    let positions = lattice_positions(kind, cells, radius);
    let edge = match kind {
        LatticeKind::Sc => 2.0 * radius,
        LatticeKind::Fcc => 2.0 * std::f64::consts::SQRT_2 * radius,
    };
    let extent = DVec3::new(cells[0] as f64, cells[1] as f64, cells[2] as f64) * edge;
    let n = positions.len();
    Ok(Module::new(
        positions,
        vec![radius; n],
        [DVec3::ZERO, extent],
        json!({"lattice": kind, "cells": cells, "radius_m": radius}),
    ))
}

/// A rotation of a module about its centre, written `axis:degrees` (`x:30`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rotation {
    /// `x`, `y` or `z`.
    pub axis: char,
    /// Angle, degrees (right-handed).
    pub degrees: f64,
}

impl std::str::FromStr for Rotation {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (axis, deg) = s
            .split_once(':')
            .ok_or_else(|| format!("expected axis:degrees, got '{s}'"))?;
        let degrees: f64 = deg
            .trim()
            .parse()
            .ok()
            .filter(|d: &f64| d.is_finite())
            .ok_or_else(|| format!("'{deg}' is not a number of degrees"))?;
        let axis = match axis.trim() {
            "x" => 'x',
            "y" => 'y',
            "z" => 'z',
            other => return Err(format!("unknown axis '{other}' (expected x, y or z)")),
        };
        Ok(Self { axis, degrees })
    }
}

/// Rotate `module` by each rotation in turn.
pub fn rotate_all(module: &mut Module, rotations: &[Rotation]) -> Result<(), String> {
    for r in rotations {
        module.rotate(r.axis, r.degrees)?;
    }
    Ok(())
}

/// Shape dimensions written `key=value,key=value` (as `demcal cut --dims`).
pub fn parse_dims(text: &str) -> Result<Vec<(String, f64)>, String> {
    let mut dims = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (k, v) = item
            .split_once('=')
            .ok_or_else(|| format!("expected key=value, got '{item}'"))?;
        let v: f64 = v
            .trim()
            .parse()
            .map_err(|_| format!("'{k}' needs a number, got '{v}'"))?;
        dims.push((k.trim().to_string(), v));
    }
    Ok(dims)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_and_dims_parse_or_say_why_not() {
        assert_eq!(
            "y:-45".parse::<Rotation>(),
            Ok(Rotation {
                axis: 'y',
                degrees: -45.0
            })
        );
        assert!("w:10".parse::<Rotation>().unwrap_err().contains("axis"));
        assert!("x:ten".parse::<Rotation>().unwrap_err().contains("degrees"));
        assert!("x:inf".parse::<Rotation>().is_err());
        assert!("x30"
            .parse::<Rotation>()
            .unwrap_err()
            .contains("axis:degrees"));
        assert_eq!(
            parse_dims("d_mm=2.5, h_mm = 3").unwrap(),
            vec![("d_mm".to_string(), 2.5), ("h_mm".to_string(), 3.0)]
        );
        assert!(parse_dims("d_mm").is_err());
    }

    #[test]
    fn a_quarter_turn_about_z_maps_x_onto_y() {
        let mut m = lattice_module(LatticeKind::Sc, 8, 1.0, [1.0; 3]).unwrap();
        let c = m.centre();
        let before: Vec<DVec3> = m.positions.clone();
        rotate_all(
            &mut m,
            &[Rotation {
                axis: 'z',
                degrees: 90.0,
            }],
        )
        .unwrap();
        for (a, b) in before.iter().zip(&m.positions) {
            let d = *a - c;
            let expected = c + DVec3::new(-d.y, d.x, d.z);
            assert!((expected - *b).length() < 1e-12, "{expected} vs {b}");
        }
    }

    #[test]
    fn a_lattice_follows_the_aspect_and_refuses_what_memory_cannot_hold() {
        // 1 : 1 : 4 with about 256 cells: 4 × 4 × 16.
        let m = lattice_module(LatticeKind::Sc, 256, 1.0, [1.0, 1.0, 4.0]).unwrap();
        assert_eq!(m.len(), 256);
        let [lo, hi] = m.region();
        let size = hi - lo;
        assert!((size.z / size.x - 4.0).abs() < 1e-12, "{size}");
        let e = lattice_module(LatticeKind::Fcc, usize::MAX / 2, 1.0, [1.0; 3]).unwrap_err();
        assert!(e.starts_with("particles: ") && e.contains("GiB"), "{e}");
        assert!(lattice_module(LatticeKind::Sc, 8, 1.0, [0.0, 1.0, 1.0]).is_err());
    }
}
