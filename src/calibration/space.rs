//! The optimiser's parameter space: each physical parameter `x ∈ (min, max)` maps to an
//! unbounded `u = logit(s)`, where `s ∈ (0, 1)` is the position of `x` (or `ln x` for
//! log-scaled parameters) between the bounds. Every `u` gives a valid parameter, so the
//! optimiser needs no constraints.

use super::param::Scale;
use super::study::Parameter;

/// The transform of every varied parameter.
#[derive(Clone, Debug)]
pub struct Space {
    /// Parameters in order.
    pub parameters: Vec<Parameter>,
}

fn sigmoid(u: f64) -> f64 {
    1.0 / (1.0 + (-u).exp())
}

/// Positions this close to a bound are clamped (keeps `u` finite).
const EDGE: f64 = 1e-9;

impl Space {
    /// The space of these parameters.
    pub fn new(parameters: Vec<Parameter>) -> Self {
        Self { parameters }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.parameters.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.parameters.is_empty()
    }

    fn inner(p: &Parameter, x: f64) -> f64 {
        match p.scale.unwrap_or(Scale::Linear) {
            Scale::Log => x.ln(),
            Scale::Linear => x,
        }
    }

    fn range(p: &Parameter) -> (f64, f64) {
        (Self::inner(p, p.min), Self::inner(p, p.max))
    }

    /// Physical value of parameter `k` at `u`.
    pub fn physical(&self, k: usize, u: f64) -> f64 {
        let p = &self.parameters[k];
        let (lo, hi) = Self::range(p);
        let g = lo + sigmoid(u) * (hi - lo);
        let x = match p.scale.unwrap_or(Scale::Linear) {
            Scale::Log => g.exp(),
            Scale::Linear => g,
        };
        x.clamp(p.min, p.max)
    }

    /// All physical values at `u`.
    pub fn to_physical(&self, u: &[f64]) -> Vec<f64> {
        u.iter()
            .enumerate()
            .map(|(k, &u)| self.physical(k, u))
            .collect()
    }

    /// `u` of physical value `x` of parameter `k` (clamped inside the bounds).
    pub fn unbounded(&self, k: usize, x: f64) -> f64 {
        let p = &self.parameters[k];
        let (lo, hi) = Self::range(p);
        let s = ((Self::inner(p, x) - lo) / (hi - lo)).clamp(EDGE, 1.0 - EDGE);
        (s / (1.0 - s)).ln()
    }

    /// d x / d u of parameter `k` at `u`.
    pub fn derivative(&self, k: usize, u: f64) -> f64 {
        let p = &self.parameters[k];
        let (lo, hi) = Self::range(p);
        let s = sigmoid(u);
        let dg = (hi - lo) * s * (1.0 - s);
        match p.scale.unwrap_or(Scale::Linear) {
            Scale::Log => dg * self.physical(k, u),
            Scale::Linear => dg,
        }
    }

    /// Finite-difference step in `u` for parameter `k` at `u` that changes `x` by `step`
    /// relatively (log scale) or by `step` of the range (linear scale); the parameter's own
    /// `step`, where it has one, replaces `step`.
    pub fn fd_step(&self, k: usize, u: f64, step: f64) -> f64 {
        let p = &self.parameters[k];
        let step = p.step.unwrap_or(step);
        let (lo, hi) = Self::range(p);
        let s = sigmoid(u);
        let ds = s * (1.0 - s);
        let du = match p.scale.unwrap_or(Scale::Linear) {
            Scale::Log => step / ((hi - lo) * ds),
            Scale::Linear => step / ds,
        };
        // Near a bound the logit flattens: a step beyond 1 in u is no longer small.
        let du = du.min(1.0);
        // Step towards the middle, so that the point stays well inside the bounds.
        if u > 0.0 {
            -du
        } else {
            du
        }
    }

    /// The exact bit pattern of a physical parameter vector: the key of a trial.
    pub fn key(x: &[f64]) -> String {
        x.iter()
            .map(|v| format!("{:016x}", v.to_bits()))
            .collect::<Vec<_>>()
            .join("-")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(name: &str, min: f64, max: f64, scale: Scale) -> Parameter {
        let name = crate::calibration::param::Param::from_key(name).unwrap();
        Parameter::bounded(name, min, max, scale)
    }

    #[test]
    fn round_trip_and_derivative() {
        let s = Space::new(vec![
            p("bond.micro_modulus_pa", 1e9, 1e13, Scale::Log),
            p("contact.damping_ratio", 0.0, 0.9, Scale::Linear),
        ]);
        for (k, x) in [(0, 2.1e11), (1, 0.3)] {
            let u = s.unbounded(k, x);
            assert!((s.physical(k, u) - x).abs() <= 1e-12 * x);
            let h = 1e-6;
            let fd = (s.physical(k, u + h) - s.physical(k, u - h)) / (2.0 * h);
            assert!((fd - s.derivative(k, u)).abs() <= 1e-6 * fd.abs());
            let du = s.fd_step(k, u, 0.03);
            let dx = s.physical(k, u + du) - x;
            let expect = if k == 0 { 0.03 * x } else { 0.03 * 0.9 };
            assert!((dx.abs() - expect).abs() < 0.1 * expect, "{dx} vs {expect}");
        }
    }
}
