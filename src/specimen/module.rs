//! Modules: blocks of spheres generated once per seed and reused by every trial, their
//! versioned file format, statistics, and rotation.
//!
//! File layout (little endian): magic `DEMCALMD`, format version (u32), header length (u32),
//! a JSON header ([`ModuleHeader`]: how the module was made, its box and orientation), the
//! spheres as `x y z r` f64 records in metres, and an FNV-1a 64 checksum of everything
//! before it. Loading checks all of them, so a truncated or corrupt file is an error, never
//! garbage.

use crate::util::morton_order;
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The largest coordinate or radius a module holds, m: specimens are laboratory-sized, and
/// beyond this their extent could overflow.
pub const MAX_COORDINATE: f64 = 1e6;

/// Current module file format version.
pub const FORMAT_VERSION: u32 = 1;
const MAGIC: &[u8; 8] = b"DEMCALMD";

/// How a module was made and where its spheres lie.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModuleHeader {
    /// Program and version that wrote the file.
    pub program: String,
    /// What made it: `pack`, `lattice`, or `cut`, with its parameters.
    pub generator: serde_json::Value,
    /// Operations applied afterwards, in order (rotations, cuts), human readable.
    pub history: Vec<String>,
    /// The region the spheres fill, in the module's own (material) frame, m:
    /// `[[xmin, ymin, zmin], [xmax, ymax, zmax]]`.
    pub region: [[f64; 3]; 2],
    /// Rotation O from the material frame to the world frame (row-major 3×3):
    /// `world = O · material + translation`.
    pub orientation: [[f64; 3]; 3],
    /// Translation of that map, m.
    pub translation: [f64; 3],
    /// Number of spheres (checked against the data).
    pub particles: usize,
}

/// A block of spheres.
#[derive(Clone, Debug, PartialEq)]
pub struct Module {
    /// Metadata.
    pub header: ModuleHeader,
    /// Centres, m (world frame).
    pub positions: Vec<DVec3>,
    /// Radii, m.
    pub radii: Vec<f64>,
}

/// Problems reading a module file; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum ModuleFileError {
    /// I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// Not a module file, wrong version, truncated or corrupt.
    #[error("{path}: {reason}")]
    Format {
        /// File.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn mat_to_rows(m: DMat3) -> [[f64; 3]; 3] {
    let t = m.transpose();
    [
        t.x_axis.to_array(),
        t.y_axis.to_array(),
        t.z_axis.to_array(),
    ]
}

fn rows_to_mat(r: [[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols(DVec3::from(r[0]), DVec3::from(r[1]), DVec3::from(r[2])).transpose()
}

/// Statistics reported by `demcal info`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ModuleStats {
    /// Number of spheres.
    pub particles: usize,
    /// Mean radius r̄, m.
    pub mean_radius: f64,
    /// Smallest radius, m.
    pub min_radius: f64,
    /// Largest radius, m.
    pub max_radius: f64,
    /// Solid fraction of the interior (the filled box shrunk by 2 r̄ on every face), with
    /// spheres clipped at its faces.
    pub solid_fraction: f64,
    /// Largest overlap `r_i + r_j − d` divided by r̄.
    pub max_overlap_ratio: f64,
    /// Mean number of contacts per sphere (pairs with a gap below 1 % of r̄).
    pub coordination: f64,
    /// World axis-aligned bounds of the filled region, m.
    pub bounds: [[f64; 3]; 2],
    /// How the module was made.
    pub generator: serde_json::Value,
    /// Operations applied since.
    pub history: Vec<String>,
}

impl Module {
    /// A module of spheres filling the axis-aligned `region`, not rotated.
    pub fn new(
        positions: Vec<DVec3>,
        radii: Vec<f64>,
        region: [DVec3; 2],
        generator: serde_json::Value,
    ) -> Self {
        let header = ModuleHeader {
            program: format!("demcal {}", env!("CARGO_PKG_VERSION")),
            generator,
            history: Vec::new(),
            region: [region[0].to_array(), region[1].to_array()],
            orientation: mat_to_rows(DMat3::IDENTITY),
            translation: [0.0; 3],
            particles: positions.len(),
        };
        Self {
            header,
            positions,
            radii,
        }
    }

    /// Number of spheres.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when the module holds no spheres.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Rotation material → world.
    pub fn orientation(&self) -> DMat3 {
        rows_to_mat(self.header.orientation)
    }

    /// The filled region in the material frame, m.
    pub fn region(&self) -> [DVec3; 2] {
        [
            DVec3::from(self.header.region[0]),
            DVec3::from(self.header.region[1]),
        ]
    }

    /// Translation of the material → world map, m.
    pub fn translation(&self) -> DVec3 {
        DVec3::from(self.header.translation)
    }

    /// Material frame → world point.
    pub fn to_world(&self, m: DVec3) -> DVec3 {
        self.orientation() * m + self.translation()
    }

    /// World point → material frame.
    pub fn to_material(&self, p: DVec3) -> DVec3 {
        self.orientation().transpose() * (p - self.translation())
    }

    /// Centre of the filled region (world frame), m.
    pub fn centre(&self) -> DVec3 {
        let [lo, hi] = self.region();
        self.to_world(0.5 * (lo + hi))
    }

    /// World axis-aligned bounds of the filled region, m.
    pub fn world_bounds(&self) -> [DVec3; 2] {
        let [lo, hi] = self.region();
        let (mut a, mut b) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for k in 0..8 {
            let c = DVec3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let w = self.to_world(c);
            a = a.min(w);
            b = b.max(w);
        }
        [a, b]
    }

    /// Rotate the module about the world `axis` (x, y or z) through its centre by `degrees`.
    pub fn rotate(&mut self, axis: char, degrees: f64) -> Result<(), String> {
        let angle = degrees.to_radians();
        let rot = match axis {
            'x' => DMat3::from_rotation_x(angle),
            'y' => DMat3::from_rotation_y(angle),
            'z' => DMat3::from_rotation_z(angle),
            other => {
                return Err(format!(
                    "rotate: unknown axis '{other}' (expected x, y or z)"
                ))
            }
        };
        let c = self.centre();
        for p in self.positions.iter_mut() {
            *p = c + rot * (*p - c);
        }
        // world = O m + t  →  world' = R O m + R (t − c) + c.
        self.header.orientation = mat_to_rows(rot * self.orientation());
        self.header.translation = (rot * (self.translation() - c) + c).to_array();
        self.header.history.push(format!("rotate {axis}:{degrees}"));
        Ok(())
    }

    /// Sort spheres along a Z-order curve (locality for the engine).
    pub fn sort_spatially(&mut self) {
        let r = self.mean_radius();
        let order = morton_order(&self.positions, 2.0 * r.max(1e-300));
        self.positions = order.iter().map(|&i| self.positions[i]).collect();
        self.radii = order.iter().map(|&i| self.radii[i]).collect();
    }

    /// Write the module file.
    pub fn save(&self, path: &Path) -> Result<(), ModuleFileError> {
        let io = |source| ModuleFileError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut header = self.header.clone();
        header.particles = self.len();
        let json = serde_json::to_vec(&header).expect("header serialises");
        let mut buf = Vec::with_capacity(24 + json.len() + 32 * self.len());
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        buf.extend_from_slice(&(json.len() as u32).to_le_bytes());
        buf.extend_from_slice(&json);
        for (p, r) in self.positions.iter().zip(&self.radii) {
            for v in [p.x, p.y, p.z, *r] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        let sum = fnv1a(&buf);
        buf.extend_from_slice(&sum.to_le_bytes());
        // Write to a temporary name first so a crash never leaves a half-written module.
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, &buf).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Read a module file.
    pub fn load(path: &Path) -> Result<Self, ModuleFileError> {
        let fail = |reason: String| ModuleFileError::Format {
            path: path.to_path_buf(),
            reason,
        };
        // 32 bytes a sphere: refuse a file whose spheres would not fit in memory before
        // reading it, and never read past the size it had when it was checked.
        let size = std::fs::metadata(path)
            .map_err(|source| ModuleFileError::Io {
                path: path.to_path_buf(),
                source,
            })?
            .len();
        crate::util::check_memory("spheres", size / 32, crate::util::BYTES_PER_SPHERE)
            .map_err(fail)?;
        let bytes = crate::util::read_input_file(path, size).map_err(fail)?;
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(fail("not a demcal module file (bad magic)".into()));
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        if version != FORMAT_VERSION {
            return Err(fail(format!("module format version {version} is not supported (this program reads version {FORMAT_VERSION})")));
        }
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        if bytes.len() < 16 + hlen + 8 {
            return Err(fail("file is truncated (header)".into()));
        }
        let body_end = bytes.len() - 8;
        let stored = u64::from_le_bytes(bytes[body_end..].try_into().unwrap());
        if fnv1a(&bytes[..body_end]) != stored {
            return Err(fail(
                "checksum mismatch: the file is corrupt or truncated".into(),
            ));
        }
        let header: ModuleHeader = serde_json::from_slice(&bytes[16..16 + hlen])
            .map_err(|e| fail(format!("header: {e}")))?;
        let data = &bytes[16 + hlen..body_end];
        // Checked multiplication: a header's count must not wrap round to the data's size.
        if header.particles.checked_mul(32) != Some(data.len()) {
            return Err(fail(format!(
                "header says {} spheres but the file holds {} bytes of sphere data",
                header.particles,
                data.len()
            )));
        }
        let mut positions = Vec::with_capacity(header.particles);
        let mut radii = Vec::with_capacity(header.particles);
        for rec in data.chunks_exact(32) {
            let v: Vec<f64> = rec
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                .collect();
            if v.iter().any(|x| !x.is_finite()) || v[3] <= 0.0 {
                return Err(fail(
                    "sphere data holds a non-finite value or a non-positive radius".into(),
                ));
            }
            if v.iter().any(|x| x.abs() > MAX_COORDINATE) {
                return Err(fail(format!(
                    "sphere data holds a coordinate or radius beyond ±{MAX_COORDINATE:e} m"
                )));
            }
            positions.push(DVec3::new(v[0], v[1], v[2]));
            radii.push(v[3]);
        }
        Ok(Self {
            header,
            positions,
            radii,
        })
    }

    /// Mean sphere radius, m (0 for an empty module).
    pub fn mean_radius(&self) -> f64 {
        self.radii.iter().sum::<f64>() / self.len().max(1) as f64
    }

    /// Statistics of the module (see [`ModuleStats`]).
    pub fn stats(&self) -> ModuleStats {
        let n = self.len();
        let mean = self.mean_radius();
        let min = self.radii.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = self.radii.iter().cloned().fold(0.0, f64::max);
        let tol = 0.01 * mean;
        let pairs = crate::dem::neighbours::pairs_within_radii(&self.positions, &self.radii, tol);
        let mut worst: f64 = 0.0;
        for &(i, j) in &pairs {
            let d = (self.positions[i] - self.positions[j]).length();
            worst = worst.max(self.radii[i] + self.radii[j] - d);
        }
        let bounds = self.world_bounds();
        ModuleStats {
            particles: n,
            mean_radius: mean,
            min_radius: min,
            max_radius: max,
            solid_fraction: self.interior_fraction(2.0 * mean),
            max_overlap_ratio: worst / mean,
            coordination: 2.0 * pairs.len() as f64 / n.max(1) as f64,
            bounds: [bounds[0].to_array(), bounds[1].to_array()],
            generator: self.header.generator.clone(),
            history: self.header.history.clone(),
        }
    }

    /// Solid fraction of the filled region shrunk by `margin` on every face (material frame),
    /// with each sphere clipped by the faces it crosses (spherical caps; a sphere crossing
    /// an edge is clipped twice there, an error of order r³ per edge sphere).
    pub fn interior_fraction(&self, margin: f64) -> f64 {
        let [lo, hi] = self.region();
        let (lo, hi) = (lo + DVec3::splat(margin), hi - DVec3::splat(margin));
        let size = hi - lo;
        if size.min_element() <= 0.0 {
            return 0.0;
        }
        let cap = |r: f64, h: f64| -> f64 {
            // Volume of a cap of height h (0 ≤ h ≤ 2r).
            let h = h.clamp(0.0, 2.0 * r);
            std::f64::consts::PI * h * h * (3.0 * r - h) / 3.0
        };
        let mut solid = 0.0;
        for (p, &r) in self.positions.iter().zip(&self.radii) {
            let m = self.to_material(*p);
            if (m - DVec3::splat(r)).cmpge(hi).any() || (m + DVec3::splat(r)).cmple(lo).any() {
                continue;
            }
            let mut v = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
            for a in 0..3 {
                v -= cap(r, lo[a] - (m[a] - r));
                v -= cap(r, (m[a] + r) - hi[a]);
            }
            solid += v.max(0.0);
        }
        solid / (size.x * size.y * size.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A module file written byte by byte as `save` does, with any header and sphere data.
    fn write_raw(path: &Path, header: &ModuleHeader, spheres: &[[f64; 4]]) {
        let json = serde_json::to_vec(header).unwrap();
        let mut buf = Vec::new();
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        buf.extend_from_slice(&(json.len() as u32).to_le_bytes());
        buf.extend_from_slice(&json);
        for s in spheres {
            for v in s {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        let sum = fnv1a(&buf);
        buf.extend_from_slice(&sum.to_le_bytes());
        std::fs::write(path, buf).unwrap();
    }

    fn header() -> ModuleHeader {
        Module::new(
            vec![DVec3::ZERO],
            vec![1.0],
            [DVec3::splat(-1.0), DVec3::ONE],
            serde_json::json!({}),
        )
        .header
    }

    #[test]
    fn a_huge_count_without_sphere_data_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.dem");
        let mut h = header();
        h.particles = 1 << 59; // × 32 bytes wraps to 0 in 64 bits
        write_raw(&path, &h, &[]);
        let e = Module::load(&path).unwrap_err().to_string();
        assert!(e.contains("header says"), "{e}");
    }

    #[test]
    fn spheres_at_the_ends_of_the_number_range_are_refused_and_searched_quickly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.dem");
        let mut h = header();
        h.particles = 2;
        write_raw(
            &path,
            &h,
            &[[-1e308, 0.0, 0.0, 1.0], [1e308, 0.0, 0.0, 1.0]],
        );
        let e = Module::load(&path).unwrap_err().to_string();
        assert!(e.contains("beyond"), "{e}");
        // The neighbour search itself terminates on them (it spun before).
        let far = [DVec3::new(-1e308, 0.0, 0.0), DVec3::new(1e308, 0.0, 0.0)];
        let pairs = crate::dem::neighbours::pairs_within_radii(&far, &[1.0, 1.0], 0.01);
        assert!(pairs.is_empty());
    }
}
