//! A four-lane `f32` vector for the hot loops (patch search): SSE on x86-64 (always
//! available there), plain arrays elsewhere. Lane operations are IEEE-exact in both, and
//! the one reduction sums the lanes in a fixed order, so every target gives the same
//! bits.

use std::ops::{Add, AddAssign, Mul, Sub};

#[cfg(target_arch = "x86_64")]
mod imp {
    use std::arch::x86_64::{
        __m128, _mm_add_ps, _mm_andnot_ps, _mm_div_ps, _mm_loadu_ps, _mm_max_ps, _mm_mul_ps,
        _mm_set1_ps, _mm_setzero_ps, _mm_storeu_ps, _mm_sub_ps,
    };

    /// Four `f32` lanes in an SSE register.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct F4(__m128);

    impl F4 {
        #[inline(always)]
        pub fn zero() -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_setzero_ps() })
        }

        #[inline(always)]
        pub fn splat(v: f32) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_set1_ps(v) })
        }

        #[inline(always)]
        pub fn load(s: &[f32], at: usize) -> Self {
            let lanes = &s[at..at + 4];
            // SAFETY: `lanes` holds exactly 4 initialised f32s; the load is unaligned.
            F4(unsafe { _mm_loadu_ps(lanes.as_ptr()) })
        }

        #[inline(always)]
        pub fn to_array(self) -> [f32; 4] {
            let mut out = [0f32; 4];
            // SAFETY: `out` has room for exactly 4 f32s; the store is unaligned.
            unsafe { _mm_storeu_ps(out.as_mut_ptr(), self.0) };
            out
        }

        #[inline(always)]
        pub fn add(self, o: Self) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_add_ps(self.0, o.0) })
        }

        #[inline(always)]
        pub fn sub(self, o: Self) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_sub_ps(self.0, o.0) })
        }

        #[inline(always)]
        pub fn mul(self, o: Self) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_mul_ps(self.0, o.0) })
        }

        #[inline(always)]
        pub fn store(self, s: &mut [f32], at: usize) {
            let lanes = &mut s[at..at + 4];
            // SAFETY: `lanes` has room for exactly 4 f32s; the store is unaligned.
            unsafe { _mm_storeu_ps(lanes.as_mut_ptr(), self.0) };
        }

        #[inline(always)]
        pub fn div(self, o: Self) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_div_ps(self.0, o.0) })
        }

        /// Lane-wise maximum; a NaN lane in `self` gives `o`'s lane (as `f32::max`).
        #[inline(always)]
        pub fn max(self, o: Self) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_max_ps(self.0, o.0) })
        }

        #[inline(always)]
        pub fn abs(self) -> Self {
            // SAFETY: SSE is part of the x86-64 baseline, so the instruction exists.
            F4(unsafe { _mm_andnot_ps(_mm_set1_ps(-0.0), self.0) })
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod imp {
    /// Four `f32` lanes.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct F4([f32; 4]);

    impl F4 {
        #[inline(always)]
        pub fn zero() -> Self {
            F4([0.0; 4])
        }

        #[inline(always)]
        pub fn splat(v: f32) -> Self {
            F4([v; 4])
        }

        #[inline(always)]
        pub fn load(s: &[f32], at: usize) -> Self {
            let mut v = [0f32; 4];
            v.copy_from_slice(&s[at..at + 4]);
            F4(v)
        }

        #[inline(always)]
        pub fn to_array(self) -> [f32; 4] {
            self.0
        }

        #[inline(always)]
        pub fn add(self, o: Self) -> Self {
            F4(std::array::from_fn(|i| self.0[i] + o.0[i]))
        }

        #[inline(always)]
        pub fn sub(self, o: Self) -> Self {
            F4(std::array::from_fn(|i| self.0[i] - o.0[i]))
        }

        #[inline(always)]
        pub fn mul(self, o: Self) -> Self {
            F4(std::array::from_fn(|i| self.0[i] * o.0[i]))
        }

        #[inline(always)]
        pub fn store(self, s: &mut [f32], at: usize) {
            s[at..at + 4].copy_from_slice(&self.0);
        }

        #[inline(always)]
        pub fn div(self, o: Self) -> Self {
            F4(std::array::from_fn(|i| self.0[i] / o.0[i]))
        }

        /// Lane-wise maximum; a NaN lane in `self` gives `o`'s lane (as `f32::max`).
        #[inline(always)]
        pub fn max(self, o: Self) -> Self {
            F4(std::array::from_fn(|i| {
                if self.0[i] > o.0[i] {
                    self.0[i]
                } else {
                    o.0[i]
                }
            }))
        }

        #[inline(always)]
        pub fn abs(self) -> Self {
            F4(std::array::from_fn(|i| self.0[i].abs()))
        }
    }
}

/// Four `f32` lanes.
pub(crate) use imp::F4;

impl F4 {
    /// Sum of the lanes in lane order, `((a + b) + c) + d`.
    #[inline(always)]
    pub fn sum(self) -> f32 {
        let [a, b, c, d] = self.to_array();
        ((a + b) + c) + d
    }
}

impl Add for F4 {
    type Output = F4;
    #[inline(always)]
    fn add(self, o: F4) -> F4 {
        F4::add(self, o)
    }
}

impl Sub for F4 {
    type Output = F4;
    #[inline(always)]
    fn sub(self, o: F4) -> F4 {
        F4::sub(self, o)
    }
}

impl Mul for F4 {
    type Output = F4;
    #[inline(always)]
    fn mul(self, o: F4) -> F4 {
        F4::mul(self, o)
    }
}

impl AddAssign for F4 {
    #[inline(always)]
    fn add_assign(&mut self, o: F4) {
        *self = F4::add(*self, o);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_compute_element_wise_and_sum_in_order() {
        // Proves the operators act per lane and the reduction is ((a + b) + c) + d.
        let a = F4::load(&[1.0, 2.0, 3.0, 4.0, 5.0], 1);
        assert_eq!(a.to_array(), [2.0, 3.0, 4.0, 5.0]);
        let b = F4::splat(2.0);
        assert_eq!((a * b - b + F4::zero()).to_array(), [2.0, 4.0, 6.0, 8.0]);
        let mut c = a;
        c += b;
        assert_eq!(c.sum(), 22.0);
        let tiny = F4::load(&[1e8, 1.0, -1e8, 1.0], 0);
        assert_eq!(tiny.sum(), 1.0);
        let m = F4::load(&[-3.0, 0.5, f32::NAN, 2.0], 0)
            .abs()
            .max(F4::splat(1.0));
        assert_eq!(m.to_array(), [3.0, 1.0, 1.0, 2.0]);
        let mut out = [0f32; 5];
        F4::splat(1.0)
            .div(F4::load(&[1.0, 2.0, 4.0, 8.0], 0))
            .store(&mut out, 1);
        assert_eq!(out, [0.0, 1.0, 0.5, 0.25, 0.125]);
    }
}
