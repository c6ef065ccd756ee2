//! Keeping the stage blocks of an exact Hessian convex.
//!
//! The Hessian of the Lagrangian is indefinite wherever the multipliers
//! weight curvature of the dynamics or of the constraints against the
//! cost's; the QP engines need each stage block `[Q S'; S R]` positive
//! semidefinite. A block that already is one stays as it is (so near a
//! solution where it is, the SQP keeps Newton's convergence). Any other is
//! *mirrored*: every eigenvalue `λ` becomes `max(|λ|, min_curvature)`,
//! acados' `MIRROR` regularisation, which keeps the magnitude of the
//! curvature in every direction instead of flattening it.
//!
//! nalgebra's `SymmetricEigen` allocates on runtime-sized matrices, and the
//! solve path must not; the blocks are small (`NX + NU` rows), so a cyclic
//! Jacobi eigenvalue iteration on preallocated buffers is written here.

use nalgebra::DMatrix;

/// Buffers for convexifying `n × n` blocks without allocation.
#[derive(Debug, Clone)]
pub struct Convexifier {
    work: DMatrix<f64>,
    vectors: DMatrix<f64>,
}

/// Jacobi sweeps at most; a symmetric matrix of the sizes met here
/// converges in well under ten.
const MAX_SWEEPS: usize = 60;

impl Convexifier {
    /// Buffers for blocks of size `n`.
    #[must_use]
    pub fn new(n: usize) -> Self {
        Self { work: DMatrix::zeros(n, n), vectors: DMatrix::zeros(n, n) }
    }

    /// Makes the symmetric `block` (the upper-left `n × n` of it, for the
    /// size this was made for) positive semidefinite. Returns whether it was
    /// changed. Non-finite entries are left for the caller's checks.
    ///
    /// # Panics
    /// If `block` is not `n × n`.
    pub fn convexify(&mut self, block: &mut DMatrix<f64>, min_curvature: f64) -> bool {
        let n = self.work.nrows();
        assert_eq!(block.shape(), (n, n), "block of another size than the buffers");
        // Symmetrise: the kernels' Hessians are, up to round-off.
        for i in 0..n {
            for j in 0..i {
                let mean = 0.5 * (block[(i, j)] + block[(j, i)]);
                block[(i, j)] = mean;
                block[(j, i)] = mean;
            }
        }
        let scale = block.amax().max(1.0);
        if !scale.is_finite() || self.is_positive_semidefinite(block, 1e-12 * scale) {
            return false;
        }
        self.work.copy_from(block);
        jacobi_eigen(&mut self.work, &mut self.vectors);
        // block = V diag(max(|λ|, min_curvature)) V'.
        for i in 0..n {
            for j in 0..=i {
                let value: f64 = (0..n)
                    .map(|k| self.vectors[(i, k)] * self.work[(k, k)].abs().max(min_curvature) * self.vectors[(j, k)])
                    .sum();
                block[(i, j)] = value;
                block[(j, i)] = value;
            }
        }
        true
    }

    /// Whether `a + tol I` has a Cholesky factorisation (into `work`).
    fn is_positive_semidefinite(&mut self, a: &DMatrix<f64>, tol: f64) -> bool {
        let n = a.nrows();
        let l = &mut self.work;
        for j in 0..n {
            let mut d = a[(j, j)] + tol;
            for k in 0..j {
                d -= l[(j, k)] * l[(j, k)];
            }
            if d.is_nan() || d <= 0.0 {
                return false;
            }
            let d = d.sqrt();
            l[(j, j)] = d;
            for i in j + 1..n {
                let mut s = a[(i, j)];
                for k in 0..j {
                    s -= l[(i, k)] * l[(j, k)];
                }
                l[(i, j)] = s / d;
            }
        }
        true
    }
}

/// Eigen-decomposes the symmetric `a` in place by cyclic Jacobi rotations:
/// on return its diagonal holds the eigenvalues and the columns of
/// `vectors` the eigenvectors (`a_in = V diag V'`).
fn jacobi_eigen(a: &mut DMatrix<f64>, vectors: &mut DMatrix<f64>) {
    let n = a.nrows();
    vectors.fill_with_identity();
    for _ in 0..MAX_SWEEPS {
        let (mut off, mut total) = (0.0, 0.0);
        for j in 0..n {
            for i in 0..n {
                let v = a[(i, j)] * a[(i, j)];
                total += v;
                if i != j {
                    off += v;
                }
            }
        }
        if off <= 1e-30 * total || off == 0.0 {
            return;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                // The rotation that zeroes a[p, q] (Numerical Recipes' form,
                // the smaller angle, stable for any ratio).
                let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[(k, p)], a[(k, q)]);
                    a[(k, p)] = c * akp - s * akq;
                    a[(k, q)] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[(p, k)], a[(q, k)]);
                    a[(p, k)] = c * apk - s * aqk;
                    a[(q, k)] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (vectors[(k, p)], vectors[(k, q)]);
                    vectors[(k, p)] = c * vkp - s * vkq;
                    vectors[(k, q)] = s * vkp + c * vkq;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded symmetric matrix with entries in [-1, 1].
    fn symmetric(n: usize, seed: u64) -> DMatrix<f64> {
        let mut state = seed;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let a = DMatrix::from_fn(n, n, |_, _| next());
        (&a + a.transpose()) * 0.5
    }

    #[test]
    fn jacobi_matches_nalgebra_eigenvalues() {
        for seed in 0..20 {
            let a = symmetric(17, seed);
            let (mut work, mut v) = (a.clone(), DMatrix::zeros(17, 17));
            jacobi_eigen(&mut work, &mut v);
            let mut ours: Vec<f64> = (0..17).map(|i| work[(i, i)]).collect();
            let mut theirs: Vec<f64> = a.clone().symmetric_eigenvalues().iter().copied().collect();
            ours.sort_by(f64::total_cmp);
            theirs.sort_by(f64::total_cmp);
            for (x, y) in ours.iter().zip(&theirs) {
                assert!((x - y).abs() < 1e-12, "seed {seed}: {x} vs {y}");
            }
            let rebuilt = &v * DMatrix::from_diagonal(&work.diagonal()) * v.transpose();
            assert!((rebuilt - &a).amax() < 1e-12, "seed {seed}");
        }
    }

    #[test]
    fn indefinite_blocks_are_mirrored_and_definite_ones_kept() {
        let mut convexifier = Convexifier::new(17);
        for seed in 0..20 {
            let a = symmetric(17, seed);
            let mut block = a.clone();
            assert!(convexifier.convexify(&mut block, 1e-6), "a random block is indefinite");
            let mut before: Vec<f64> = a.symmetric_eigenvalues().iter().map(|l| l.abs().max(1e-6)).collect();
            let mut after: Vec<f64> = block.clone().symmetric_eigenvalues().iter().copied().collect();
            before.sort_by(f64::total_cmp);
            after.sort_by(f64::total_cmp);
            for (x, y) in before.iter().zip(&after) {
                assert!((x - y).abs() < 1e-10, "seed {seed}: |λ| {x} vs {y}");
            }
            // Definite (and semidefinite) blocks are left exactly as they are.
            let mut definite = &block * block.transpose();
            let kept = definite.clone();
            assert!(!convexifier.convexify(&mut definite, 1e-6));
            assert_eq!(definite, kept);
        }
    }
}
