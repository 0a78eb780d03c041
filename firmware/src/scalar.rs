//! The number types a tracer can run on.

use core::ops::{Add, Div, Mul, Neg, Sub};

/// Arithmetic the tracer needs. Every method is total: no input panics.
pub trait Scalar:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f32(v: f32) -> Self;
    fn from_i32(v: i32) -> Self;
    fn sqrt(self) -> Self;
    /// 1/√x for x > 0, used to normalise vectors.
    fn rsqrt(self) -> Self {
        Self::ONE / self.sqrt()
    }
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

/// Q16.16 fixed point: 16 integer bits (±32768) and a resolution of
/// 2^-16, in an `i32`. Every operation saturates instead of wrapping, so an
/// overflow gives a bounded wrong value, never garbage; the host fits the
/// scene so that overflow does not happen (see the fitting in host-tool).
///
/// Hand-written rather than the `fixed` crate's I16F16: measured under QEMU
/// on thumbv6m, the crate's saturating 64-bit multiply, divide and square
/// root made Q16.16 cost as much as soft-float f32 (91 506 against 89 056
/// instructions a pixel on whitted.toml); these 32-bit forms do not.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Q16(pub i32);

impl Q16 {
    pub const RESOLUTION: f64 = 1.0 / 65536.0;
    pub const MAX: Q16 = Q16(i32::MAX);
    pub const MIN: Q16 = Q16(-i32::MAX);

    pub fn to_f64(self) -> f64 {
        self.0 as f64 * Self::RESOLUTION
    }

    fn saturate(v: i64) -> Q16 {
        Q16(v.clamp(-(i32::MAX as i64), i32::MAX as i64) as i32)
    }
}

impl core::ops::Add for Q16 {
    type Output = Q16;
    fn add(self, o: Q16) -> Q16 {
        Q16(self.0.saturating_add(o.0).max(-i32::MAX))
    }
}

impl core::ops::Sub for Q16 {
    type Output = Q16;
    fn sub(self, o: Q16) -> Q16 {
        Q16(self.0.saturating_sub(o.0).max(-i32::MAX))
    }
}

impl core::ops::Mul for Q16 {
    type Output = Q16;
    /// (a·b) >> 16 from 16-bit halves in 32-bit arithmetic: a v6-M core has
    /// a 32-bit multiply but no 32×32→64 one.
    fn mul(self, o: Q16) -> Q16 {
        let neg = (self.0 < 0) != (o.0 < 0);
        let (a, b) = (self.0.unsigned_abs(), o.0.unsigned_abs());
        let (ah, al, bh, bl) = (a >> 16, a & 0xFFFF, b >> 16, b & 0xFFFF);
        if ah | bh == 0 {
            // Both below 1 (unit vectors, colours): one multiply. The sum
            // stays below 2^32: 65535² + 2^15 < 2^32.
            let m = ((al * bl + (1 << 15)) >> 16) as i32;
            return Q16(if neg { -m } else { m });
        }
        if ah == 0 || bh == 0 {
            // One below 1 (a direction times a position): two multiplies.
            let (small, big_h) = if ah == 0 { (al, bh) } else { (bl, ah) };
            let low = (al * bl + (1 << 15)) >> 16;
            return match (small * big_h).checked_add(low).filter(|&m| m <= i32::MAX as u32) {
                Some(m) => Q16(if neg { -(m as i32) } else { m as i32 }),
                None if neg => Q16::MIN,
                None => Q16::MAX,
            };
        }
        let hh = ah * bh;
        // Round to nearest: half a unit in the last place on the low product.
        let sum = (ah * bl)
            .checked_add(al * bh)
            .and_then(|m| m.checked_add((al * bl).saturating_add(1 << 15) >> 16))
            .and_then(|m| m.checked_add(hh << 16))
            .filter(|&m| hh < 1 << 15 && m <= i32::MAX as u32);
        match sum {
            Some(m) => Q16(if neg { -(m as i32) } else { m as i32 }),
            None => {
                if neg {
                    Q16::MIN
                } else {
                    Q16::MAX
                }
            }
        }
    }
}

impl core::ops::Div for Q16 {
    type Output = Q16;
    /// (a << 16) / b by shift-and-subtract on 32-bit words, saturating.
    fn div(self, o: Q16) -> Q16 {
        let neg = (self.0 < 0) != (o.0 < 0);
        let (a, b) = (self.0.unsigned_abs(), o.0.unsigned_abs());
        if b == 0 {
            return if self.0 < 0 { Q16::MIN } else { Q16::MAX };
        }
        // Integer part (often 0, sparing v6-M a library divide), then 16
        // fraction bits one at a time.
        let q_int = if a < b { 0 } else { a / b };
        if q_int >= 1 << 15 {
            return if neg { Q16::MIN } else { Q16::MAX };
        }
        let mut rem = a - q_int * b;
        let mut q = q_int << 16;
        for bit in (0..16).rev() {
            // rem < b ≤ 2^31, so doubling it still fits 32 bits.
            rem <<= 1;
            if rem >= b {
                rem -= b;
                q |= 1 << bit;
            }
        }
        // Round to nearest.
        if rem >= b - rem {
            q += 1;
        }
        let q = q.min(i32::MAX as u32) as i32;
        Q16(if neg { -q } else { q })
    }
}

impl core::ops::Neg for Q16 {
    type Output = Q16;
    fn neg(self) -> Q16 {
        Q16(-self.0.max(-i32::MAX))
    }
}

impl Scalar for Q16 {
    const ZERO: Self = Q16(0);
    const ONE: Self = Q16(1 << 16);
    fn from_f32(v: f32) -> Self {
        // `as` saturates and maps NaN to 0 on every target.
        Q16((((v as f64) * 65536.0) as i32).max(-i32::MAX))
    }
    fn from_i32(v: i32) -> Self {
        Self::saturate((v as i64) << 16)
    }
    /// Integer square root of the value's bits shifted up 16, digit by
    /// digit: exact to the last bit, no multiply.
    fn sqrt(self) -> Self {
        if self.0 <= 0 {
            return Self::ZERO;
        }
        let x = self.0 as u32;
        // sqrt(v)·2^16 = sqrt(x·2^16): the root of x's bit pairs, then of
        // eight more pairs of zeros for the fraction. The remainder stays
        // below 2^27, so 32-bit words suffice.
        let (mut rem, mut root) = (0u32, 0u32);
        let first = x.leading_zeros() / 2;
        for i in first..24 {
            let pair = if i < 16 { (x >> (30 - 2 * i)) & 3 } else { 0 };
            rem = (rem << 2) | pair;
            root <<= 1;
            let trial = (root << 1) | 1;
            if rem >= trial {
                rem -= trial;
                root |= 1;
            }
        }
        Q16(root as i32)
    }
    /// Table and two Newton steps on 32-bit multiplies, instead of a
    /// bit-serial root and a bit-serial divide: about a sixth of the cost on
    /// v6-M, within a few units in the last place.
    fn rsqrt(self) -> Self {
        if self.0 <= 0 {
            return Self::MAX;
        }
        let x = self.0 as u32;
        let lz = x.leading_zeros();
        let m = x << lz; // mantissa in [2^31, 2^32): f = m / 2^32 in [0.5, 1)
                         // x = f · 2^p with p = 16 − lz; make p even, moving a factor 2 into f.
        let p = 16 - lz as i32;
        let (f, p) = if p & 1 != 0 { (m >> 16, p - 1) } else { (m >> 17, p) }; // Q1.15, [0.5, 2)
        let mut g = RSQRT_TABLE[(f >> 11) as usize];
        for _ in 0..2 {
            // g ← g · (3 − f·g²) / 2, every product inside 32 bits.
            let g2 = (g * g) >> 15;
            let h = (3u32 << 15).saturating_sub((f * g2) >> 15);
            g = (g * (h >> 1)) >> 15;
        }
        // 1/√x = g · 2^(−p/2), with g in Q1.15 and the result in Q16.16.
        let shift = 1 - p / 2;
        let y = if shift >= 0 {
            (g as u64) << shift
        } else {
            (g >> -shift) as u64
        };
        Q16(y.min(i32::MAX as u64) as i32)
    }
    fn floor_i32(self) -> i32 {
        self.0 >> 16
    }
    fn to_u8(self) -> u8 {
        let c = self.0.clamp(0, 1 << 16) as u32;
        // Round to nearest, on integers: exact and the same on every target.
        ((c * 255 + (1 << 15)) >> 16) as u8
    }
}

/// 1/√f in Q1.15 at the centres of sixteenths of [0.5, 2): the Newton start.
const RSQRT_TABLE: [u32; 32] = [
    0, 0, 0, 0, 0, 0, 0, 0, 44957, 42525, 40450, 38651, 37073, 35673, 34421, 33292, 32268, 31332, 30474, 29682, 28949,
    28268, 27632, 27038, 26481, 25956, 25462, 24994, 24552, 24132, 23733, 23354,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn q16_rsqrt_is_close_to_exact() {
        for v in [
            1.0 / 65536.0,
            0.001f64,
            0.3,
            0.5,
            0.999,
            1.0,
            1.5,
            2.0,
            3.0,
            17.25,
            100.0,
            4096.0,
            30000.0,
        ] {
            let x = Q16::from_f32(v as f32);
            let exact = 1.0 / x.to_f64().sqrt();
            let got = x.rsqrt().to_f64();
            let tol = exact * 2e-4 + 2.0 * Q16::RESOLUTION;
            assert!((got - exact).abs() <= tol, "rsqrt {v}: {got} vs {exact}");
        }
        assert_eq!(Q16::ZERO.rsqrt(), Q16::MAX);
    }

    #[test]
    fn q16_saturates_instead_of_wrapping() {
        let big = Q16::from_i32(30000);
        assert!(big + big > big, "sum wrapped");
        assert_eq!(big * big, Q16::MAX);
        assert_eq!(-big * big, Q16::MIN);
        assert_eq!(Q16::ONE / Q16::ZERO, Q16::MAX);
        assert_eq!(Q16::from_i32(20000) / Q16::from_f32(0.1), Q16::MAX);
        assert_eq!(Q16::from_f32(1e9), Q16::MAX);
        assert_eq!(Q16::from_f32(-1e9), Q16::MIN);
        assert_eq!(Q16::from_f32(f32::NAN), Q16::ZERO);
        assert_eq!(-Q16::MIN, Q16::MAX);
    }

    #[test]
    fn q16_mul_and_div_round_to_nearest() {
        let vals = [
            0.0f64,
            1.0,
            -1.0,
            0.5,
            3.25,
            -7.125,
            181.0,
            -0.001,
            12345.678,
            1.0 / 65536.0,
        ];
        for &a in &vals {
            for &b in &vals {
                let (qa, qb) = (Q16::from_f32(a as f32), Q16::from_f32(b as f32));
                let sign = if (qa.0 < 0) != (qb.0 < 0) { -1 } else { 1 };
                let want_mag = (((qa.0 as i64).abs() * (qb.0 as i64).abs()) + (1 << 15)) >> 16;
                assert_eq!((qa * qb).0 as i64, sign * want_mag.min(i32::MAX as i64), "{a} * {b}");
                if qb.0 != 0 {
                    let (n, d) = ((qa.0 as i64).abs() << 16, (qb.0 as i64).abs());
                    let q = (2 * n + d) / (2 * d);
                    let q = q.min(i32::MAX as i64) * if (qa.0 < 0) != (qb.0 < 0) { -1 } else { 1 };
                    assert_eq!((qa / qb).0 as i64, q, "{a} / {b}");
                }
            }
        }
    }

    #[test]
    fn q16_sqrt_and_colour_match_f64_within_resolution() {
        for v in [0.0f32, 1e-4, 0.25, 2.0, 100.0, 30000.0] {
            let x = Q16::from_f32(v);
            let q = x.sqrt().to_f64();
            assert!((q - x.to_f64().sqrt()).abs() <= Q16::RESOLUTION, "sqrt {v}: {q}");
        }
        assert_eq!(Q16::from_f32(-3.0).sqrt(), Q16::ZERO);
        for v in [0.0f32, 0.5, 0.999, 1.0, 1.7, -0.2] {
            assert_eq!(Q16::from_f32(v).to_u8(), (v as f64).to_u8(), "{v}");
        }
    }
}
