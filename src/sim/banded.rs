//! Symmetric banded matrices and their Cholesky factorisation: O(n b^2) Newton steps for the
//! rod, whose stencils couple only neighbouring unknowns.

/// A symmetric matrix stored as its lower band: entry `(i, j)` with `i - b <= j <= i`.
#[derive(Debug, Clone)]
pub(crate) struct BandMatrix {
    n: usize,
    b: usize,
    data: Vec<f64>,
}

impl BandMatrix {
    pub fn zeros(n: usize, b: usize) -> Self {
        BandMatrix {
            n,
            b,
            data: vec![0.0; n * (b + 1)],
        }
    }

    #[inline]
    fn idx(&self, i: usize, j: usize) -> usize {
        debug_assert!(
            j <= i && i - j <= self.b,
            "({i}, {j}) outside the band {}",
            self.b
        );
        i * (self.b + 1) + (i - j)
    }

    /// Entry `(i, j)` of the symmetric matrix (zero outside the band).
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        if i - j > self.b {
            0.0
        } else {
            self.data[self.idx(i, j)]
        }
    }

    /// Adds `v` to entry `(i, j)` (and by symmetry `(j, i)`); `i == j` adds once.
    #[inline]
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        let k = self.idx(i, j);
        self.data[k] += v;
    }

    /// Makes row and column `i` those of the identity (a fixed unknown).
    pub(crate) fn fix(&mut self, i: usize) {
        for j in i.saturating_sub(self.b)..i {
            let k = self.idx(i, j);
            self.data[k] = 0.0;
        }
        for r in (i + 1)..(i + 1 + self.b).min(self.n) {
            let k = self.idx(r, i);
            self.data[k] = 0.0;
        }
        let k = self.idx(i, i);
        self.data[k] = 1.0;
    }

    pub(crate) fn diagonal(&self) -> Vec<f64> {
        (0..self.n).map(|i| self.data[self.idx(i, i)]).collect()
    }

    /// `y = A x`.
    #[cfg(test)]
    pub fn mul_vec(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.n];
        for i in 0..self.n {
            for j in i.saturating_sub(self.b)..=i {
                let a = self.data[self.idx(i, j)];
                y[i] += a * x[j];
                if i != j {
                    y[j] += a * x[i];
                }
            }
        }
        y
    }

    /// Cholesky factor `L` (lower, same band) of `A + diag(shift)`, or `None` if that is not
    /// positive definite.
    pub(crate) fn cholesky_shifted(&self, shift: &[f64]) -> Option<BandCholesky> {
        let (n, b) = (self.n, self.b);
        let mut l = self.data.clone();
        let w = b + 1;
        for i in 0..n {
            l[i * w] += shift[i];
        }
        for i in 0..n {
            let j0 = i.saturating_sub(b);
            for j in j0..=i {
                let k0 = j0.max(j.saturating_sub(b));
                let mut sum = l[i * w + (i - j)];
                for k in k0..j {
                    sum -= l[i * w + (i - k)] * l[j * w + (j - k)];
                }
                if i == j {
                    if !(sum > 0.0) || !sum.is_finite() {
                        return None;
                    }
                    l[i * w] = sum.sqrt();
                } else {
                    l[i * w + (i - j)] = sum / l[j * w];
                }
            }
        }
        Some(BandCholesky { n, b, l })
    }
}

/// The factor of [`BandMatrix::cholesky_shifted`].
#[derive(Debug, Clone)]
pub(crate) struct BandCholesky {
    n: usize,
    b: usize,
    l: Vec<f64>,
}

impl BandCholesky {
    /// Solves `(L L^T) x = rhs`.
    pub fn solve(&self, rhs: &[f64]) -> Vec<f64> {
        let (n, b, w) = (self.n, self.b, self.b + 1);
        let mut y = rhs.to_vec();
        for i in 0..n {
            let mut s = y[i];
            for k in i.saturating_sub(b)..i {
                s -= self.l[i * w + (i - k)] * y[k];
            }
            y[i] = s / self.l[i * w];
        }
        for i in (0..n).rev() {
            let mut s = y[i];
            for r in (i + 1)..(i + 1 + b).min(n) {
                s -= self.l[r * w + (r - i)] * y[r];
            }
            y[i] = s / self.l[i * w];
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn solves_like_a_dense_cholesky() {
        let (n, b) = (23, 4);
        let mut a = BandMatrix::zeros(n, b);
        for i in 0..n {
            a.add(i, i, 10.0 + i as f64);
            for j in i.saturating_sub(b)..i {
                a.add(i, j, ((i * 7 + j * 3) % 5) as f64 * 0.3 - 0.6);
            }
        }
        let dense = DMatrix::from_fn(n, n, |i, j| a.get(i, j));
        let rhs: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let x = a.cholesky_shifted(&vec![0.0; n]).expect("pd").solve(&rhs);
        let want = dense
            .clone()
            .cholesky()
            .expect("pd")
            .solve(&DVector::from_vec(rhs.clone()));
        for i in 0..n {
            assert!((x[i] - want[i]).abs() < 1e-12);
        }
        let ax = a.mul_vec(&x);
        for i in 0..n {
            assert!((ax[i] - rhs[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn indefinite_fails_and_shift_fixes_it() {
        let mut a = BandMatrix::zeros(3, 1);
        a.add(0, 0, 1.0);
        a.add(1, 1, -1.0);
        a.add(2, 2, 1.0);
        assert!(a.cholesky_shifted(&[0.0; 3]).is_none());
        assert!(a.cholesky_shifted(&[2.0; 3]).is_some());
    }
}
