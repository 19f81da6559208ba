//! Two-lane f64 arithmetic for the bond kernel. Two bonds are evaluated side by side in the
//! lanes of one SSE2 register (part of every x86-64 CPU), halving the arithmetic of the
//! engine's hottest loop without any CPU-specific build flags; on other targets the same code
//! compiles to scalar pairs.

use std::ops::{Add, Mul, Neg, Sub};

/// Two f64 lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(16))]
pub(crate) struct F2(pub [f64; 2]);

impl F2 {
    #[inline(always)]
    pub fn new(a: f64, b: f64) -> Self {
        F2([a, b])
    }
    #[inline(always)]
    pub fn splat(a: f64) -> Self {
        F2([a, a])
    }
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        F2([self.0[0].sqrt(), self.0[1].sqrt()])
    }
    #[inline(always)]
    pub fn recip(self) -> Self {
        F2([1.0 / self.0[0], 1.0 / self.0[1]])
    }
    /// `a` where `self < 0`, else `b`, per lane.
    #[inline(always)]
    pub fn select_negative(self, a: F2, b: F2) -> F2 {
        F2([
            if self.0[0] < 0.0 { a.0[0] } else { b.0[0] },
            if self.0[1] < 0.0 { a.0[1] } else { b.0[1] },
        ])
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F2 {
            type Output = F2;
            #[inline(always)]
            fn $f(self, o: F2) -> F2 {
                F2([self.0[0] $op o.0[0], self.0[1] $op o.0[1]])
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);

impl Neg for F2 {
    type Output = F2;
    #[inline(always)]
    fn neg(self) -> F2 {
        F2([-self.0[0], -self.0[1]])
    }
}

/// A 3-vector of lane pairs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct V2 {
    pub x: F2,
    pub y: F2,
    pub z: F2,
}

impl V2 {
    #[inline(always)]
    pub fn gather(a: glam::DVec3, b: glam::DVec3) -> Self {
        V2 {
            x: F2::new(a.x, b.x),
            y: F2::new(a.y, b.y),
            z: F2::new(a.z, b.z),
        }
    }
    #[inline(always)]
    pub fn lane(&self, k: usize) -> glam::DVec3 {
        glam::DVec3::new(self.x.0[k], self.y.0[k], self.z.0[k])
    }
    #[inline(always)]
    pub fn dot(self, o: V2) -> F2 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    pub fn cross(self, o: V2) -> V2 {
        V2 {
            x: self.y * o.z - self.z * o.y,
            y: self.z * o.x - self.x * o.z,
            z: self.x * o.y - self.y * o.x,
        }
    }
    #[inline(always)]
    pub fn scale(self, s: F2) -> V2 {
        V2 {
            x: self.x * s,
            y: self.y * s,
            z: self.z * s,
        }
    }
}

impl Add for V2 {
    type Output = V2;
    #[inline(always)]
    fn add(self, o: V2) -> V2 {
        V2 {
            x: self.x + o.x,
            y: self.y + o.y,
            z: self.z + o.z,
        }
    }
}

impl Sub for V2 {
    type Output = V2;
    #[inline(always)]
    fn sub(self, o: V2) -> V2 {
        V2 {
            x: self.x - o.x,
            y: self.y - o.y,
            z: self.z - o.z,
        }
    }
}

impl Neg for V2 {
    type Output = V2;
    #[inline(always)]
    fn neg(self) -> V2 {
        V2 {
            x: -self.x,
            y: -self.y,
            z: -self.z,
        }
    }
}
