//! Forward-mode second-order automatic differentiation on small functions.
//!
//! The rod's local energies are written once, generic over [`Scalar`]; evaluating them with
//! `f64` gives the energy, with [`D2`] the energy with its exact gradient and Hessian with
//! respect to the `N` variables of the stencil. No hand-derived derivative formulas, so no
//! derivative bugs: the finite-difference tests in `rod.rs` check the whole chain anyway.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// A number type the rod energies can be evaluated in.
pub(crate) trait Scalar:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
{
    fn cst(v: f64) -> Self;
    fn re(&self) -> f64;
    fn sqrt(self) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    fn atan2(self, x: Self) -> Self;
}

impl Scalar for f64 {
    fn cst(v: f64) -> Self {
        v
    }
    fn re(&self) -> f64 {
        *self
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
    fn atan2(self, x: Self) -> Self {
        f64::atan2(self, x)
    }
}

/// A value with its gradient and Hessian with respect to `N` variables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct D2<const N: usize> {
    pub v: f64,
    pub g: [f64; N],
    pub h: [[f64; N]; N],
}

impl<const N: usize> D2<N> {
    pub fn constant(v: f64) -> Self {
        D2 {
            v,
            g: [0.0; N],
            h: [[0.0; N]; N],
        }
    }

    /// The `i`-th independent variable with value `v`.
    pub fn var(v: f64, i: usize) -> Self {
        let mut d = D2::constant(v);
        d.g[i] = 1.0;
        d
    }

    /// `f(self)` given `f`, `f'` and `f''` at `self.v`.
    #[inline]
    fn chain(&self, f: f64, df: f64, d2f: f64) -> Self {
        let mut out = D2::constant(f);
        for i in 0..N {
            out.g[i] = df * self.g[i];
        }
        for i in 0..N {
            let gi = d2f * self.g[i];
            for j in 0..N {
                out.h[i][j] = df * self.h[i][j] + gi * self.g[j];
            }
        }
        out
    }

    /// The same function seen as one of `N >= M` variables: variable `k` of `self` becomes
    /// variable `map[k]`. Lets a stencil differentiate each part in as few variables as it
    /// depends on (an edge's frame in its 3 or 4 unknowns) and combine them at the end.
    #[inline]
    pub(crate) fn lift<const K: usize>(&self, map: [usize; N]) -> D2<K> {
        let mut out = D2::<K>::constant(self.v);
        for (i, &mi) in map.iter().enumerate() {
            out.g[mi] = self.g[i];
            for (j, &mj) in map.iter().enumerate() {
                out.h[mi][mj] = self.h[i][j];
            }
        }
        out
    }

    pub(crate) fn recip(self) -> Self {
        let r = 1.0 / self.v;
        self.chain(r, -r * r, 2.0 * r * r * r)
    }
}

impl<const N: usize> Add for D2<N> {
    type Output = Self;
    #[inline]
    fn add(mut self, o: Self) -> Self {
        self.v += o.v;
        for i in 0..N {
            self.g[i] += o.g[i];
            for j in 0..N {
                self.h[i][j] += o.h[i][j];
            }
        }
        self
    }
}

impl<const N: usize> Sub for D2<N> {
    type Output = Self;
    #[inline]
    fn sub(mut self, o: Self) -> Self {
        self.v -= o.v;
        for i in 0..N {
            self.g[i] -= o.g[i];
            for j in 0..N {
                self.h[i][j] -= o.h[i][j];
            }
        }
        self
    }
}

impl<const N: usize> Mul for D2<N> {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        let mut out = D2::constant(self.v * o.v);
        for i in 0..N {
            out.g[i] = self.g[i] * o.v + o.g[i] * self.v;
        }
        for i in 0..N {
            let (ai, bi) = (self.g[i], o.g[i]);
            for j in 0..N {
                out.h[i][j] =
                    self.h[i][j] * o.v + o.h[i][j] * self.v + ai * o.g[j] + bi * self.g[j];
            }
        }
        out
    }
}

impl<const N: usize> Div for D2<N> {
    type Output = Self;
    #[inline]
    #[allow(clippy::suspicious_arithmetic_impl)] // a / b = a * (1 / b), with the derivatives of 1 / b
    fn div(self, o: Self) -> Self {
        self * o.recip()
    }
}

impl<const N: usize> Neg for D2<N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        self * -1.0
    }
}

impl<const N: usize> Add<f64> for D2<N> {
    type Output = Self;
    #[inline]
    fn add(mut self, o: f64) -> Self {
        self.v += o;
        self
    }
}

impl<const N: usize> Sub<f64> for D2<N> {
    type Output = Self;
    #[inline]
    fn sub(mut self, o: f64) -> Self {
        self.v -= o;
        self
    }
}

impl<const N: usize> Mul<f64> for D2<N> {
    type Output = Self;
    #[inline]
    fn mul(mut self, o: f64) -> Self {
        self.v *= o;
        for i in 0..N {
            self.g[i] *= o;
            for j in 0..N {
                self.h[i][j] *= o;
            }
        }
        self
    }
}

impl<const N: usize> Div<f64> for D2<N> {
    type Output = Self;
    #[inline]
    fn div(self, o: f64) -> Self {
        self * (1.0 / o)
    }
}

impl<const N: usize> Scalar for D2<N> {
    fn cst(v: f64) -> Self {
        D2::constant(v)
    }
    fn re(&self) -> f64 {
        self.v
    }
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        self.chain(s, 0.5 / s, -0.25 / (s * self.v))
    }
    fn sin(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.chain(s, c, -s)
    }
    fn cos(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.chain(c, -s, -c)
    }
    fn atan2(self, x: Self) -> Self {
        // theta = atan2(y, x): d/dy = x / r^2, d/dx = -y / r^2,
        // d2/dy2 = -2xy / r^4, d2/dx2 = 2xy / r^4, d2/dxdy = (y^2 - x^2) / r^4.
        let (y0, x0) = (self.v, x.v);
        let r2 = x0 * x0 + y0 * y0;
        let r4 = r2 * r2;
        let (ty, tx) = (x0 / r2, -y0 / r2);
        let (tyy, txx, txy) = (
            -2.0 * x0 * y0 / r4,
            2.0 * x0 * y0 / r4,
            (y0 * y0 - x0 * x0) / r4,
        );
        let mut out = D2::constant(y0.atan2(x0));
        for i in 0..N {
            out.g[i] = ty * self.g[i] + tx * x.g[i];
        }
        for i in 0..N {
            for j in 0..N {
                out.h[i][j] = ty * self.h[i][j]
                    + tx * x.h[i][j]
                    + tyy * self.g[i] * self.g[j]
                    + txx * x.g[i] * x.g[j]
                    + txy * (x.g[i] * self.g[j] + self.g[i] * x.g[j]);
            }
        }
        out
    }
}

/// A 3-vector of scalars (the stencil's edges, tangents and frames).
#[derive(Debug, Clone, Copy)]
pub(crate) struct V3<S>(pub [S; 3]);

impl<S: Scalar> V3<S> {
    pub(crate) fn cst(v: &nalgebra::Vector3<f64>) -> Self {
        V3([S::cst(v.x), S::cst(v.y), S::cst(v.z)])
    }
    pub fn dot(&self, o: &Self) -> S {
        self.0[0] * o.0[0] + self.0[1] * o.0[1] + self.0[2] * o.0[2]
    }
    pub fn cross(&self, o: &Self) -> Self {
        let (a, b) = (&self.0, &o.0);
        V3([
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ])
    }
    pub fn norm(&self) -> S {
        self.dot(self).sqrt()
    }
    pub fn scale(&self, s: S) -> Self {
        V3([self.0[0] * s, self.0[1] * s, self.0[2] * s])
    }
    pub fn add(&self, o: &Self) -> Self {
        V3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
    pub fn sub(&self, o: &Self) -> Self {
        V3([self.0[0] - o.0[0], self.0[1] - o.0[1], self.0[2] - o.0[2]])
    }
    pub(crate) fn re(&self) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(self.0[0].re(), self.0[1].re(), self.0[2].re())
    }
}

impl<const N: usize> V3<D2<N>> {
    /// [`D2::lift`] of each component.
    pub(crate) fn lift<const K: usize>(&self, map: [usize; N]) -> V3<D2<K>> {
        V3([
            self.0[0].lift(map),
            self.0[1].lift(map),
            self.0[2].lift(map),
        ])
    }

    /// Independent variables `offset .. offset + 3` with the value `v`.
    pub fn vars(v: &nalgebra::Vector3<f64>, offset: usize) -> Self {
        V3([
            D2::var(v.x, offset),
            D2::var(v.y, offset + 1),
            D2::var(v.z, offset + 2),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f(x, y) = sin(x y) / sqrt(x^2 + y^2) + atan2(y, x^2): derivatives against central
    /// differences of the f64 evaluation.
    fn f<S: Scalar>(x: S, y: S) -> S {
        (x * y).sin() / (x * x + y * y).sqrt() + y.atan2(x * x) + (x * 3.0 - 1.0).cos() * 2.0
    }

    #[test]
    fn lifting_equals_differentiating_in_the_larger_space() {
        // g(a, b) = sin(a) * b^2 computed directly in 3 variables (a=0, b=2) and via lift.
        let (a0, b0) = (0.4, -1.7);
        let direct = D2::<3>::var(a0, 0).sin() * D2::<3>::var(b0, 2) * D2::<3>::var(b0, 2);
        let small = D2::<2>::var(a0, 0).sin() * D2::<2>::var(b0, 1) * D2::<2>::var(b0, 1);
        let lifted: D2<3> = small.lift([0, 2]);
        assert_eq!(direct, lifted);
    }

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let (x0, y0) = (0.7, -1.3);
        let d = f(D2::<2>::var(x0, 0), D2::<2>::var(y0, 1));
        assert!((d.v - f(x0, y0)).abs() < 1e-15);
        let h = 1e-5;
        let fx = (f(x0 + h, y0) - f(x0 - h, y0)) / (2.0 * h);
        let fy = (f(x0, y0 + h) - f(x0, y0 - h)) / (2.0 * h);
        assert!((d.g[0] - fx).abs() < 1e-8 && (d.g[1] - fy).abs() < 1e-8);
        let fxx = (f(x0 + h, y0) - 2.0 * f(x0, y0) + f(x0 - h, y0)) / (h * h);
        let fyy = (f(x0, y0 + h) - 2.0 * f(x0, y0) + f(x0, y0 - h)) / (h * h);
        let fxy = (f(x0 + h, y0 + h) - f(x0 + h, y0 - h) - f(x0 - h, y0 + h) + f(x0 - h, y0 - h))
            / (4.0 * h * h);
        assert!((d.h[0][0] - fxx).abs() < 1e-4, "{} {}", d.h[0][0], fxx);
        assert!((d.h[1][1] - fyy).abs() < 1e-4);
        assert!((d.h[0][1] - fxy).abs() < 1e-4 && (d.h[1][0] - fxy).abs() < 1e-4);
    }
}
