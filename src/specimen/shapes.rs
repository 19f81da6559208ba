//! Standard specimen shapes as inside-tests, and cutting them out of a module.
//!
//! Every shape is centred at the origin of its own frame with its long axis along z. A
//! sphere belongs to the specimen when its centre is inside the contour (thesis ch. 3).
//! Dimensions are metres; the `_mm` keys of [`Shape::from_name`] take millimetres.

use super::module::Module;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Notch of a Charpy bar, cut into the +x face at z = 0, running through y.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Notch {
    /// V-notch: depth, included angle (degrees), root radius (m).
    V {
        /// Depth, m.
        depth: f64,
        /// Included angle, degrees.
        angle_deg: f64,
        /// Root radius, m.
        root_radius: f64,
    },
    /// U-notch: depth and root radius (m); the flanks are parallel.
    U {
        /// Depth, m.
        depth: f64,
        /// Root radius, m.
        root_radius: f64,
    },
}

/// A specimen contour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "kebab-case")]
pub enum Shape {
    /// DIN 50125 form B round bar (thesis §3.1): diameter `d`, head height `h`, fillet radius
    /// `r`, head diameter `b`, parallel length `lc` (default 6 d, the thesis's [mp−3d, mp+3d]).
    Din50125B {
        /// Gauge diameter d, m.
        d: f64,
        /// Head height h, m.
        h: f64,
        /// Fillet radius r, m.
        r: f64,
        /// Head diameter b, m.
        b: f64,
        /// Parallel length, m.
        lc: f64,
    },
    /// ISO 527 dog-bone in the y–z plane, thickness along x: overall length `l3`, narrow
    /// parallel length `l1`, narrow width `b1`, end width `b2`, fillet radius `r1` at the
    /// narrow part and, if given, a second radius `r2` meeting it tangentially (type 5,
    /// thesis eq. 3.3–3.7); thickness `a`.
    Dogbone {
        /// Overall length, m.
        l3: f64,
        /// Narrow parallel length, m.
        l1: f64,
        /// Narrow width, m.
        b1: f64,
        /// End width, m.
        b2: f64,
        /// Fillet radius next to the narrow part, m.
        r1: f64,
        /// Second fillet radius next to the end, m (0 = single radius).
        r2: f64,
        /// Thickness, m.
        a: f64,
    },
    /// Sphere of radius `radius` (drop test).
    Sphere {
        /// Radius, m.
        radius: f64,
    },
    /// Rectangular block `x × y × z` (shear block; long side z).
    Block {
        /// Edge along x, m.
        x: f64,
        /// Edge along y, m.
        y: f64,
        /// Edge along z, m.
        z: f64,
    },
    /// Rock cylinder for the uniaxial compression test: diameter `diameter`, length `length`
    /// along z (ISRM: length 2.5–3 diameters; ASTM D7012: 2–2.5).
    Cylinder {
        /// Diameter, m.
        diameter: f64,
        /// Length, m.
        length: f64,
    },
    /// Disc for the Brazilian test: diameter `diameter` in the y–z plane, thickness
    /// `thickness` along x (ISRM: thickness about half the diameter); loaded along z.
    Disc {
        /// Diameter, m.
        diameter: f64,
        /// Thickness, m.
        thickness: f64,
    },
    /// Charpy bar: length along z, height along x, width along y, notch in the +x face.
    Charpy {
        /// Length, m.
        length: f64,
        /// Height (in the notch direction), m.
        height: f64,
        /// Width, m.
        width: f64,
        /// The notch.
        notch: Notch,
    },
}

/// Shape names accepted by `demcal cut`.
pub const SHAPE_NAMES: &[&str] = &[
    "din50125-b",
    "iso527-1a",
    "iso527-5",
    "dogbone",
    "sphere",
    "shear-block",
    "rock-cylinder",
    "rock-disc",
    "charpy",
    "charpy-u",
];

fn parse_dims(
    shape: &str,
    dims: &[(String, f64)],
    allowed: &[(&str, f64)],
) -> Result<Vec<f64>, String> {
    let mut vals: Vec<f64> = allowed.iter().map(|a| a.1).collect();
    for (key, v) in dims {
        let (base, factor) = match key.strip_suffix("_mm") {
            Some(b) => (b, 1e-3),
            None => (key.as_str(), 1.0),
        };
        let Some(k) = allowed.iter().position(|a| a.0 == base) else {
            let names: Vec<&str> = allowed.iter().map(|a| a.0).collect();
            return Err(format!(
                "dims: unknown key '{key}' for shape {shape} (known: {}; add _mm for millimetres)",
                names.join(", ")
            ));
        };
        let value = v * factor;
        if !(value >= 0.0 && value.is_finite()) {
            return Err(format!(
                "dims: '{key}' must be a non-negative number, got {v}"
            ));
        }
        vals[k] = value;
    }
    Ok(vals)
}

impl Shape {
    /// Build a named shape with standard dimensions, overridden by `dims` (metres, or
    /// millimetres for keys ending in `_mm`).
    pub fn from_name(name: &str, dims: &[(String, f64)]) -> Result<Self, String> {
        const MM: f64 = 1e-3;
        let shape = match name {
            "din50125-b" => {
                // Thesis §3.1 (eq. 3.2) and the dimensions of its test-bench file, app. C.
                let v = parse_dims(
                    name,
                    dims,
                    &[
                        ("d", 14.0 * MM),
                        ("h", 17.0 * MM),
                        ("r", 10.0 * MM),
                        ("b", 20.0 * MM),
                        ("lc", 0.0),
                    ],
                )?;
                let lc = if v[4] > 0.0 { v[4] } else { 6.0 * v[0] };
                Shape::Din50125B {
                    d: v[0],
                    h: v[1],
                    r: v[2],
                    b: v[3],
                    lc,
                }
            }
            "iso527-1a" => {
                // ISO 527-2 type 1A: l3 170, l1 80, r 24, b2 20, b1 10, thickness 4 (mm).
                let v = parse_dims(
                    name,
                    dims,
                    &[
                        ("l3", 170.0 * MM),
                        ("l1", 80.0 * MM),
                        ("b1", 10.0 * MM),
                        ("b2", 20.0 * MM),
                        ("r1", 24.0 * MM),
                        ("r2", 0.0),
                        ("a", 4.0 * MM),
                    ],
                )?;
                Shape::Dogbone {
                    l3: v[0],
                    l1: v[1],
                    b1: v[2],
                    b2: v[3],
                    r1: v[4],
                    r2: v[5],
                    a: v[6],
                }
            }
            "iso527-5" | "dogbone" => {
                // The thesis's type 5 (§3.2): l 115, ls 33, b 6, bk 25, r1 14, r2 25, a 5 (mm).
                let v = parse_dims(
                    name,
                    dims,
                    &[
                        ("l3", 115.0 * MM),
                        ("l1", 33.0 * MM),
                        ("b1", 6.0 * MM),
                        ("b2", 25.0 * MM),
                        ("r1", 14.0 * MM),
                        ("r2", 25.0 * MM),
                        ("a", 5.0 * MM),
                    ],
                )?;
                Shape::Dogbone {
                    l3: v[0],
                    l1: v[1],
                    b1: v[2],
                    b2: v[3],
                    r1: v[4],
                    r2: v[5],
                    a: v[6],
                }
            }
            "sphere" => {
                let v = parse_dims(name, dims, &[("radius", 40.0 * MM)])?;
                Shape::Sphere { radius: v[0] }
            }
            "shear-block" => {
                // Thesis ch. 3 and app. C: 70 × 30 × 10 mm, long side along z.
                let v = parse_dims(
                    name,
                    dims,
                    &[("x", 30.0 * MM), ("y", 10.0 * MM), ("z", 70.0 * MM)],
                )?;
                Shape::Block {
                    x: v[0],
                    y: v[1],
                    z: v[2],
                }
            }
            "rock-cylinder" | "rock-disc" | "charpy" | "charpy-u" => rock_or_charpy(name, dims)?,
            other => {
                return Err(format!(
                    "shape: unknown shape '{other}' (known: {})",
                    SHAPE_NAMES.join(", ")
                ))
            }
        };
        shape.validate()?;
        Ok(shape)
    }

    /// Check that the dimensions describe a real contour.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            Shape::Din50125B { d, h, r, b, lc } => {
                if d <= 0.0 || h <= 0.0 || lc <= 0.0 || b <= d || r < 0.5 * (b - d) {
                    return Err(format!("dims: DIN 50125 B needs d, h, lc > 0, b > d and r ≥ (b − d)/2 (got d={d}, h={h}, r={r}, b={b}, lc={lc})"));
                }
            }
            Shape::Dogbone {
                l3,
                l1,
                b1,
                b2,
                r1,
                r2,
                a,
            } => {
                if b1 <= 0.0 || b2 <= b1 || a <= 0.0 || l1 <= 0.0 || r1 <= 0.0 {
                    return Err("dims: a dog-bone needs b2 > b1 > 0, a > 0, l1 > 0, r1 > 0".into());
                }
                if r2 == 0.0 && r1 < 0.5 * (b2 - b1) {
                    return Err("dims: a single fillet needs r1 ≥ (b2 − b1)/2".into());
                }
                if 2.0 * self.dogbone_transition_end() > l3 {
                    return Err(format!(
                        "dims: l3 = {l3} m is shorter than the narrow part plus both fillets"
                    ));
                }
            }
            Shape::Sphere { radius } => {
                if radius <= 0.0 {
                    return Err("dims: radius must be positive".into());
                }
            }
            Shape::Block { x, y, z } => {
                if x <= 0.0 || y <= 0.0 || z <= 0.0 {
                    return Err("dims: block edges must be positive".into());
                }
            }
            Shape::Cylinder { diameter, length }
            | Shape::Disc {
                diameter,
                thickness: length,
            } => {
                if !(diameter > 0.0 && length > 0.0) {
                    return Err(format!(
                        "dims: {} needs a positive diameter and length or thickness (got {diameter} and {length})",
                        self.name()
                    ));
                }
            }
            Shape::Charpy {
                length,
                height,
                width,
                ref notch,
            } => {
                let depth = match notch {
                    Notch::V { depth, .. } | Notch::U { depth, .. } => *depth,
                };
                if length <= 0.0 || height <= 0.0 || width <= 0.0 || depth >= height {
                    return Err("dims: Charpy bar edges must be positive and the notch shallower than the height".into());
                }
            }
        }
        Ok(())
    }

    /// Half extents of the bounding box, m.
    pub fn half_extents(&self) -> DVec3 {
        match *self {
            Shape::Din50125B { d, h, r, b, lc } => {
                DVec3::new(0.5 * b, 0.5 * b, 0.5 * lc + din_fillet_length(d, r, b) + h)
            }
            Shape::Dogbone { l3, b2, a, .. } => DVec3::new(0.5 * a, 0.5 * b2, 0.5 * l3),
            Shape::Sphere { radius } => DVec3::splat(radius),
            Shape::Block { x, y, z } => DVec3::new(0.5 * x, 0.5 * y, 0.5 * z),
            Shape::Cylinder { diameter, length } => {
                DVec3::new(0.5 * diameter, 0.5 * diameter, 0.5 * length)
            }
            Shape::Disc {
                diameter,
                thickness,
            } => DVec3::new(0.5 * thickness, 0.5 * diameter, 0.5 * diameter),
            Shape::Charpy {
                length,
                height,
                width,
                ..
            } => DVec3::new(0.5 * height, 0.5 * width, 0.5 * length),
        }
    }

    /// Radius of a round bar at axial position `z`, m (None outside it).
    pub fn din_radius(&self, z: f64) -> Option<f64> {
        let Shape::Din50125B { d, h, r, b, lc } = *self else {
            return None;
        };
        let z = z.abs();
        let z_par = 0.5 * lc;
        let fillet = din_fillet_length(d, r, b);
        if z <= z_par {
            Some(0.5 * d)
        } else if z <= z_par + fillet {
            // Fillet circle tangent to the parallel section, centre at (d/2 + r, z_par).
            let dz = z - z_par;
            Some(0.5 * d + r - (r * r - dz * dz).sqrt())
        } else if z <= z_par + fillet + h {
            Some(0.5 * b)
        } else {
            None
        }
    }

    fn dogbone_transition_end(&self) -> f64 {
        let Shape::Dogbone {
            l1, b1, b2, r1, r2, ..
        } = *self
        else {
            return 0.0;
        };
        if r2 > 0.0 {
            let c1y = 0.5 * b1 + r1;
            let c2y = 0.5 * b2 - r2;
            0.5 * l1 + ((r1 + r2).powi(2) - (c1y - c2y).powi(2)).max(0.0).sqrt()
        } else {
            let rise = 0.5 * (b2 - b1);
            0.5 * l1 + (r1 * r1 - (r1 - rise).powi(2)).sqrt()
        }
    }

    /// Half width of a dog-bone at axial position `z`, m (None outside it).
    pub fn dogbone_half_width(&self, z: f64) -> Option<f64> {
        let Shape::Dogbone {
            l3,
            l1,
            b1,
            b2,
            r1,
            r2,
            ..
        } = *self
        else {
            return None;
        };
        let z = z.abs();
        let z1 = 0.5 * l1;
        if z > 0.5 * l3 {
            return None;
        }
        if z <= z1 {
            return Some(0.5 * b1);
        }
        let c1 = (0.5 * b1 + r1, z1);
        if r2 > 0.0 {
            // Two circles meeting tangentially on the line between their centres
            // (thesis eq. 3.3–3.7): concave r1 next to the narrow part, convex r2 next to
            // the end.
            let z2 = self.dogbone_transition_end();
            let c2 = (0.5 * b2 - r2, z2);
            let t = r1 / (r1 + r2);
            let z_touch = c1.1 + t * (c2.1 - c1.1);
            if z <= z_touch {
                Some(c1.0 - (r1 * r1 - (z - c1.1).powi(2)).max(0.0).sqrt())
            } else if z <= z2 {
                Some(c2.0 + (r2 * r2 - (z - c2.1).powi(2)).max(0.0).sqrt())
            } else {
                Some(0.5 * b2)
            }
        } else {
            let z2 = self.dogbone_transition_end();
            if z <= z2 {
                Some(c1.0 - (r1 * r1 - (z - c1.1).powi(2)).max(0.0).sqrt())
            } else {
                Some(0.5 * b2)
            }
        }
    }

    /// Whether the point `p` (shape frame, m) is inside the contour.
    pub fn contains(&self, p: DVec3) -> bool {
        let he = self.half_extents();
        if p.abs().cmpgt(he).any() {
            return false;
        }
        match *self {
            Shape::Din50125B { .. } => {
                let q = (p.x * p.x + p.y * p.y).sqrt();
                self.din_radius(p.z).is_some_and(|rad| q <= rad)
            }
            Shape::Dogbone { .. } => self.dogbone_half_width(p.z).is_some_and(|w| p.y.abs() <= w),
            Shape::Sphere { radius } => p.length_squared() <= radius * radius,
            Shape::Block { .. } => true,
            Shape::Cylinder { diameter, .. } => p.x * p.x + p.y * p.y <= 0.25 * diameter * diameter,
            Shape::Disc { diameter, .. } => p.y * p.y + p.z * p.z <= 0.25 * diameter * diameter,
            Shape::Charpy {
                height, ref notch, ..
            } => !in_notch(p, 0.5 * height, notch),
        }
    }

    /// For bar shapes: gauge cross-section S0 (m²), default extensometer length (m: 5 d for
    /// round bars, 0.75 of the narrow part for dog-bones, half the length of a block) and
    /// the half length of the parallel part (m).
    pub fn gauge(&self) -> Option<(f64, f64, f64)> {
        match *self {
            Shape::Din50125B { d, lc, .. } => {
                Some((std::f64::consts::PI * d * d / 4.0, 5.0 * d, 0.5 * lc))
            }
            Shape::Dogbone { l1, b1, a, .. } => Some((b1 * a, 0.75 * l1, 0.5 * l1)),
            Shape::Block { x, y, z } => Some((x * y, 0.5 * z, 0.5 * z)),
            Shape::Cylinder { diameter, length } => Some((
                std::f64::consts::PI * diameter * diameter / 4.0,
                0.5 * length,
                0.5 * length,
            )),
            Shape::Sphere { .. } | Shape::Disc { .. } | Shape::Charpy { .. } => None,
        }
    }

    /// Short name.
    pub fn name(&self) -> &'static str {
        match self {
            Shape::Din50125B { .. } => "din50125-b",
            Shape::Dogbone { .. } => "dogbone",
            Shape::Sphere { .. } => "sphere",
            Shape::Block { .. } => "shear-block",
            Shape::Cylinder { .. } => "rock-cylinder",
            Shape::Disc { .. } => "rock-disc",
            Shape::Charpy { .. } => "charpy",
        }
    }
}

/// The rock shapes (ISRM's cylinder and disc) and the Charpy bars (ISO 148-1), with their
/// standard dimensions overridden by `dims`.
fn rock_or_charpy(name: &str, dims: &[(String, f64)]) -> Result<Shape, String> {
    const MM: f64 = 1e-3;
    Ok(match name {
        "rock-cylinder" => {
            // ISRM suggested method: length 2.5 diameters.
            let v = parse_dims(
                name,
                dims,
                &[("diameter", 20.0 * MM), ("length", 50.0 * MM)],
            )?;
            Shape::Cylinder {
                diameter: v[0],
                length: v[1],
            }
        }
        "rock-disc" => {
            // ISRM suggested method: thickness half the diameter.
            let v = parse_dims(
                name,
                dims,
                &[("diameter", 40.0 * MM), ("thickness", 20.0 * MM)],
            )?;
            Shape::Disc {
                diameter: v[0],
                thickness: v[1],
            }
        }
        "charpy" => {
            // ISO 148-1: 55 × 10 × 10 mm, V-notch 2 mm deep, 45°, root radius 0.25 mm.
            let v = parse_dims(
                name,
                dims,
                &[
                    ("length", 55.0 * MM),
                    ("height", 10.0 * MM),
                    ("width", 10.0 * MM),
                    ("depth", 2.0 * MM),
                    ("angle", 45.0),
                    ("root_radius", 0.25 * MM),
                ],
            )?;
            Shape::Charpy {
                length: v[0],
                height: v[1],
                width: v[2],
                notch: Notch::V {
                    depth: v[3],
                    angle_deg: v[4],
                    root_radius: v[5],
                },
            }
        }
        "charpy-u" => {
            // ISO 148-1 U-notch: 5 mm deep, root radius 1 mm.
            let v = parse_dims(
                name,
                dims,
                &[
                    ("length", 55.0 * MM),
                    ("height", 10.0 * MM),
                    ("width", 10.0 * MM),
                    ("depth", 5.0 * MM),
                    ("root_radius", 1.0 * MM),
                ],
            )?;
            Shape::Charpy {
                length: v[0],
                height: v[1],
                width: v[2],
                notch: Notch::U {
                    depth: v[3],
                    root_radius: v[4],
                },
            }
        }
        other => return Err(format!("shape: unknown shape '{other}'")),
    })
}

/// Axial length of the DIN 50125 B fillet from diameter d to b with radius r, m.
fn din_fillet_length(d: f64, r: f64, b: f64) -> f64 {
    let rise = 0.5 * (b - d);
    (r * r - (r - rise).powi(2)).max(0.0).sqrt()
}

/// Whether `p` lies in the notch cut into the face x = top, centred at z = 0.
fn in_notch(p: DVec3, top: f64, notch: &Notch) -> bool {
    let (u, z) = (p.z.abs(), p.x);
    match *notch {
        Notch::V {
            depth,
            angle_deg,
            root_radius: rho,
        } => {
            let alpha = 0.5 * angle_deg.to_radians();
            let zc = top - depth + rho;
            if u * u + (z - zc).powi(2) < rho * rho {
                return true;
            }
            // Flanks tangent to the root circle at angle α to the x axis.
            z >= zc - rho * alpha.sin() && u < rho / alpha.cos() + (z - zc) * alpha.tan()
        }
        Notch::U {
            depth,
            root_radius: rho,
        } => {
            let zc = top - depth + rho;
            (u * u + (z - zc).powi(2) < rho * rho) || (z >= zc && u < rho)
        }
    }
}

/// Cut `shape`, centred at the world point `at`, out of `module`. The specimen's spheres are
/// returned in the shape frame (centre at the origin, long axis z), sorted spatially. A shape
/// that does not fit inside the module's filled region is an error that says by how much.
pub fn cut(module: &Module, shape: &Shape, at: DVec3) -> Result<Module, String> {
    let he = shape.half_extents();
    let [lo, hi] = module.region();
    let mut excess: f64 = 0.0;
    let mut worst_axis = String::new();
    for k in 0..8 {
        let corner = at
            + DVec3::new(
                if k & 1 == 0 { -he.x } else { he.x },
                if k & 2 == 0 { -he.y } else { he.y },
                if k & 4 == 0 { -he.z } else { he.z },
            );
        let m = module.to_material(corner);
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            let below = lo[a] - m[a];
            let above = m[a] - hi[a];
            if below > excess {
                excess = below;
                worst_axis = format!("-{name}");
            }
            if above > excess {
                excess = above;
                worst_axis = format!("+{name}");
            }
        }
    }
    if excess > 1e-12 {
        return Err(format!(
            "{} does not fit in the module: it sticks out by {:.3} mm beyond the module's {} face",
            shape.name(),
            excess * 1e3,
            worst_axis
        ));
    }
    let mut positions = Vec::new();
    let mut radii = Vec::new();
    for (p, r) in module.positions.iter().zip(&module.radii) {
        let local = *p - at;
        if shape.contains(local) {
            positions.push(local);
            radii.push(*r);
        }
    }
    if positions.is_empty() {
        return Err(format!("{}: the cut holds no spheres", shape.name()));
    }
    let generator = serde_json::json!({
        "cut": serde_json::to_value(shape).expect("shape serialises"),
        "at_m": at.to_array(),
        "from": module.header.generator,
    });
    let mut specimen = Module::new(positions, radii, [-he, he], generator);
    specimen.header.history = module.header.history.clone();
    specimen
        .header
        .history
        .push(format!("cut {} at {:?} m", shape.name(), at.to_array()));
    specimen.sort_spatially();
    Ok(specimen)
}
