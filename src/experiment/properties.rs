//! Property extraction from stress–strain curves (ISO 6892-1 / ISO 527-1 style).

use serde::Serialize;

/// Least-squares slope and intercept of `y` against `x`.
pub fn linear_fit(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len();
    if n < 2 || n != y.len() {
        return None;
    }
    let mx = x.iter().sum::<f64>() / n as f64;
    let my = y.iter().sum::<f64>() / n as f64;
    let sxx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    Some((slope, my - slope * mx))
}

/// Index of the largest of `values` (the last of equal ones; 0 when empty): the peak of a
/// recorded curve.
pub fn peak_index(values: &[f64]) -> usize {
    (0..values.len())
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .unwrap_or(0)
}

/// Least-squares slope of `y` against `x` over the samples whose `stress` lies in
/// `[lo, hi]`; NaN when fewer than two do.
pub fn window_slope<S>(
    samples: &[S],
    stress: impl Fn(&S) -> f64,
    (lo, hi): (f64, f64),
    x: impl Fn(&S) -> f64,
    y: impl Fn(&S) -> f64,
) -> f64 {
    let window: Vec<&S> = samples
        .iter()
        .filter(|s| (lo..=hi).contains(&stress(s)))
        .collect();
    let xs: Vec<f64> = window.iter().map(|s| x(s)).collect();
    let ys: Vec<f64> = window.iter().map(|s| y(s)).collect();
    linear_fit(&xs, &ys).map_or(f64::NAN, |(slope, _)| slope)
}

/// Tensile properties of one curve.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TensileProperties {
    /// Young's modulus from the extensometer, Pa.
    pub youngs_modulus_pa: f64,
    /// Young's modulus from the clamp path, Pa (lower where heads and clamps are compliant).
    pub youngs_modulus_clamp_pa: f64,
    /// Poisson's ratio in the same window.
    pub poisson_ratio: f64,
    /// Tensile strength Rm = F_max / A0, Pa.
    pub tensile_strength_pa: f64,
    /// Extensometer strain at Rm.
    pub strain_at_peak: f64,
    /// Total extension at fracture A_t: the extensometer strain just before the sudden drop
    /// of force (None: no fracture, or one outside the extensometer's marks).
    pub total_strain_at_break: Option<f64>,
    /// Elongation after fracture A (ISO 6892-1): A_t less its elastic part, the stress at
    /// fracture over E (None as for A_t): the crack opening and plastic stretch between
    /// the marks.
    pub strain_at_break: Option<f64>,
    /// Reference height of the fracture from the specimen centre, m (None: no fracture).
    pub fracture_position_m: Option<f64>,
    /// Whether the fracture lies between the extensometer's marks (None: no fracture).
    pub fracture_in_gauge: Option<bool>,
    /// 0.2 % offset yield strength, Pa (None: the curve never left the offset line).
    pub rp02_pa: Option<f64>,
    /// Largest relative difference of the sensors from the gauge sensor at the peak.
    pub sensor_disagreement: f64,
    /// Sensors agreed within 2 % at the peak.
    pub quasi_static: bool,
}

/// 0.2 % offset yield (ISO 6892-1): the first point before the peak where the curve falls
/// below the line of slope `modulus` through (0.002, 0), interpolated.
pub fn rp02(strain: &[f64], stress: &[f64], modulus: f64, peak: usize) -> Option<f64> {
    let gap = |k: usize| stress[k] - modulus * (strain[k] - 0.002);
    for k in 1..=peak.min(strain.len().saturating_sub(1)) {
        let (g0, g1) = (gap(k - 1), gap(k));
        if g0 > 0.0 && g1 <= 0.0 {
            let t = g0 / (g0 - g1);
            return Some(stress[k - 1] + t * (stress[k] - stress[k - 1]));
        }
    }
    None
}
