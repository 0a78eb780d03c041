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
    /// Whether `self * o` takes this type's slow path: what a cost model
    /// needs to price a multiply (never, where every multiply costs the same).
    fn mul_is_wide(self, _o: Self) -> bool {
        false
    }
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

ieee_scalar!(f32, sqrtf, libm::floorf);

/// An f32 square root: the FPU's one instruction where there is an FPU (a
/// hard-float Cortex-M: libm knows no Arm FPU and roots in software), the
/// C symbol `sqrtf` where the board's HAL defines it better (`board-sqrtf`;
/// rp2040-hal's is the boot ROM's: whitted-aa 5.9% fewer cycles a pixel on
/// a Pico), else libm's. Each is correctly rounded, as IEEE 754 asks of a
/// root, so the pictures do not change.
#[cfg(not(any(feature = "board-sqrtf", all(target_arch = "arm", target_abi = "eabihf"))))]
use libm::sqrtf;

#[cfg(all(feature = "board-sqrtf", not(all(target_arch = "arm", target_abi = "eabihf"))))]
#[allow(unsafe_code)]
fn sqrtf(x: f32) -> f32 {
    extern "C" {
        fn sqrtf(x: f32) -> f32;
    }
    // SAFETY: a pure function of its argument, which the board links in.
    unsafe { sqrtf(x) }
}

#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
#[allow(unsafe_code)]
fn sqrtf(x: f32) -> f32 {
    let root: u32;
    // s0 is saved and restored around it: asm! names FPU registers only on
    // targets with double precision (`vfp2`), and these have single only.
    // SAFETY: touches s0, restored, and its own stack slot, nothing else.
    unsafe {
        core::arch::asm!(
            "vpush {{s0}}",
            "vmov s0, {x}",
            "vsqrt.f32 s0, s0",
            "vmov {root}, s0",
            "vpop {{s0}}",
            x = in(reg) x.to_bits(),
            root = lateout(reg) root,
            options(pure, nomem),
        );
    }
    f32::from_bits(root)
}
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
    /// (a·b) >> 16, rounded half away from zero. Where both factors are
    /// below 128 in size, as the fitted scene keeps most of them, from
    /// signed 16-bit halves in 32-bit words with no branch: a v6-M core has a
    /// one-cycle 32-bit multiply but no 32×32→64 one (on the emulated RP2040
    /// a third of Q16.16's cycles went on multiplying through magnitudes).
    #[inline]
    fn mul(self, o: Q16) -> Q16 {
        if self.mul_is_wide(o) {
            return Q16::mul_wide(self, o);
        }
        // a = ah·2^16 + al with ah signed and al in [0, 2^16).
        let (ah, al) = (self.0 >> 16, self.0 & 0xFFFF);
        let (bh, bl) = (o.0 >> 16, o.0 & 0xFFFF);
        // |ah|, |bh| ≤ 128: the sum below stays under 2^31 in size.
        let low = al as u32 * bl as u32;
        // Half away from zero: +2^15 on a positive product, +2^15 − 1 on a
        // negative one (the shift, a floor, then rounds its magnitude half up).
        let half = ((1 << 15) + ((self.0 ^ o.0) >> 31)) as u32;
        let rounded = (low >> 16) + (((low & 0xFFFF) + half) >> 16);
        Q16(((ah * bh) << 16) + ah * bl + al * bh + rounded as i32)
    }
}

impl Q16 {
    /// The product of any two words, as `mul` rounds it, saturated.
    #[inline(never)]
    #[cold]
    fn mul_wide(self, o: Q16) -> Q16 {
        let p = self.0 as i64 * o.0 as i64;
        let half = if p < 0 { (1 << 15) - 1 } else { 1 << 15 };
        Self::saturate((p + half) >> 16)
    }
}

impl core::ops::Div for Q16 {
    type Output = Q16;
    /// (a << 16) / b by long division on 32-bit words, as many bits a step
    /// as the remainder has room for, saturating. Each step is one 32-bit
    /// divide, which an RP2040 does in its SIO divider (rp2040-hal routes
    /// `/` there): one step where |b| < 1, two or three for most others,
    /// against sixteen subtract-and-shift rounds.
    fn div(self, o: Q16) -> Q16 {
        let neg = (self.0 < 0) != (o.0 < 0);
        let (a, b) = (self.0.unsigned_abs(), o.0.unsigned_abs());
        if b == 0 {
            return if self.0 < 0 { Q16::MIN } else { Q16::MAX };
        }
        let q_int = if a < b { 0 } else { a / b };
        if q_int >= 1 << 15 {
            return if neg { Q16::MIN } else { Q16::MAX };
        }
        let mut rem = a - q_int * b;
        let mut q = q_int;
        let mut bits = 16;
        while bits > 0 {
            // rem < b ≤ 2^31: at least one bit of room, and rem << s over b
            // is below 2^s.
            let s = rem.leading_zeros().min(bits);
            let n = rem << s;
            let d = n / b;
            rem = n - d * b;
            q = (q << s) | d;
            bits -= s;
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
    /// A factor of 128 or more in size: the 64-bit product.
    #[inline]
    fn mul_is_wide(self, o: Q16) -> bool {
        (((self.0 >> 16) + 128) | ((o.0 >> 16) + 128)) as u32 >= 256
    }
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

    /// Every word, edges and a deterministic spread, against exact
    /// arithmetic on i64: products and quotients rounded half away from
    /// zero, magnitudes saturated at i32::MAX.
    #[test]
    fn q16_mul_and_div_are_exact_over_many_words() {
        let mut x = 0x2545_f491_u32;
        let mut words = [0i32; 3010];
        let edges = [
            0,
            1,
            -1,
            1 << 15,
            -(1 << 15),
            1 << 16,
            -(1 << 16),
            i32::MAX,
            -i32::MAX,
            i32::MIN,
        ];
        words[..edges.len()].copy_from_slice(&edges);
        for (i, w) in words[edges.len()..].iter_mut().enumerate() {
            // xorshift, at every magnitude: shifted right by 0 to 31.
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            *w = (x as i32) >> (i % 32);
        }
        for &a in &words {
            for &b in words.iter().step_by(7) {
                let neg = (a < 0) != (b < 0);
                let sign = if neg { -1 } else { 1 };
                let (ma, mb) = ((a as i64).abs(), (b as i64).abs());
                let want = (((ma * mb) + (1 << 15)) >> 16).min(i32::MAX as i64) * sign;
                assert_eq!((Q16(a) * Q16(b)).0 as i64, want, "{a} * {b}");
                let want = if b == 0 {
                    if a < 0 {
                        -(i32::MAX as i64)
                    } else {
                        i32::MAX as i64
                    }
                } else {
                    ((2 * (ma << 16) + mb) / (2 * mb)).min(i32::MAX as i64) * sign
                };
                assert_eq!((Q16(a) / Q16(b)).0 as i64, want, "{a} / {b}");
            }
        }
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
