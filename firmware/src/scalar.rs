//! The number types a tracer can run on.

use core::ops::{Add, Div, Mul, Neg, Sub};

/// Arithmetic the tracer needs. Every method is total: no input panics.
pub trait Scalar:
    Copy + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f32(v: f32) -> Self;
    fn from_i32(v: i32) -> Self;
    fn sqrt(self) -> Self;
    fn floor_i32(self) -> i32;
    fn abs(self) -> Self {
        if self < Self::ZERO {
            -self
        } else {
            self
        }
    }
    fn max(self, o: Self) -> Self {
        if self > o {
            self
        } else {
            o
        }
    }
    fn min(self, o: Self) -> Self {
        if self < o {
            self
        } else {
            o
        }
    }
    /// Colour channel in [0, 1] to 0..=255, rounding to nearest.
    fn to_u8(self) -> u8;
}

/// The IEEE types differ only in their libm functions.
macro_rules! ieee_scalar {
    ($t:ty, $sqrt:path, $floor:path) => {
        impl Scalar for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            fn from_f32(v: f32) -> Self {
                v as $t
            }
            fn from_i32(v: i32) -> Self {
                v as $t
            }
            fn sqrt(self) -> Self {
                $sqrt(self)
            }
            fn floor_i32(self) -> i32 {
                $floor(self) as i32
            }
            fn to_u8(self) -> u8 {
                // `as` saturates and maps NaN to 0 on every target.
                (self.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
            }
        }
    };
}

ieee_scalar!(f32, libm::sqrtf, libm::floorf);
ieee_scalar!(f64, libm::sqrt, libm::floor);
