//! A small fixed-size extended Kalman filter: constant-acceleration joint dynamics,
//! Joseph-form update, Cholesky solves, innovation gating (algorithm.md §4.2, §4.5, §10).
//!
//! The state is joint-major: `(q₁, q̇₁, q̈₁, q₂, q̇₂, q̈₂, …)` in rad, rad/s, rad/s²,
//! optionally followed by random-walk states (constant but for a white-noise rate, e.g. an
//! accelerometer bias in m/s²), [`Ekf::with_walks`]. Everything is stack-allocated
//! (`nalgebra` fixed sizes); a step allocates nothing.

use nalgebra::{SMatrix, SVector};

/// Fixed estimator time step, s (200 Hz).
pub const DT: f64 = 0.005;

/// χ² quantiles at 0.999 for 1..=8 degrees of freedom: the innovation gate.
pub const CHI2_999: [f64; 9] = [
    0.0, 10.828, 13.816, 16.266, 18.467, 20.515, 22.458, 24.322, 26.124,
];

/// Largest state handled by [`Ekf::update`]'s padded work array.
const PAD: usize = 12;

/// A filter over [`Ekf::joints`] joints (states `0..3·joints`) followed by random-walk
/// states.
#[derive(Clone, Copy, Debug)]
pub struct Ekf<const NX: usize> {
    /// State estimate, joint-major (rad, rad/s, rad/s²).
    pub x: SVector<f64, NX>,
    /// State covariance, in the squared units of `x`.
    pub p: SMatrix<f64, NX, NX>,
    f: SMatrix<f64, NX, NX>,
    q: SMatrix<f64, NX, NX>,
    /// Number of joints (the states after theirs are random walks).
    joints: usize,
    /// Consecutive updates skipped by the gate.
    pub rejected_in_row: u32,
}

/// What an update did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// The measurement was used.
    Applied,
    /// The innovation failed the χ² gate; the prediction was kept.
    Gated,
    /// The innovation covariance was not positive definite (numerically); skipped.
    Singular,
}

/// Discrete transition of one joint under constant acceleration over `dt` seconds.
pub fn joint_transition(dt: f64) -> [[f64; 3]; 3] {
    [[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]]
}

/// Process noise of one joint for the white-noise-jerk model with spectral density
/// `sigma²` ((rad/s³)²·s), over `dt` seconds (algorithm.md §4.2).
pub fn joint_process_noise(sigma: f64, dt: f64) -> [[f64; 3]; 3] {
    let s2 = sigma * sigma;
    let (d2, d3, d4, d5) = (dt * dt, dt * dt * dt, dt.powi(4), dt.powi(5));
    [
        [s2 * d5 / 20.0, s2 * d4 / 8.0, s2 * d3 / 6.0],
        [s2 * d4 / 8.0, s2 * d3 / 3.0, s2 * d2 / 2.0],
        [s2 * d3 / 6.0, s2 * d2 / 2.0, s2 * dt],
    ]
}

impl<const NX: usize> Ekf<NX> {
    /// A filter of joints only (`NX / 3` of them) at `x0` with covariance diag per joint of
    /// `(σ_q², σ_q̇², σ_q̈²)` = `p0_diag`, joint process-noise densities `sigma_jerk`
    /// (rad/s^2.5, one per joint) and step `dt` (s).
    pub fn new(x0: SVector<f64, NX>, p0_diag: [f64; 3], sigma_jerk: &[f64], dt: f64) -> Self {
        Self::with_walks(x0, p0_diag, sigma_jerk, &[], dt)
    }

    /// As [`Ekf::new`], with one random-walk state after the joints per entry of `walks`:
    /// (initial standard deviation, rate density in units of the state per √s). The walk
    /// states are constant in the prediction and gain `density²·dt` of variance per step.
    pub fn with_walks(
        x0: SVector<f64, NX>,
        p0_diag: [f64; 3],
        sigma_jerk: &[f64],
        walks: &[(f64, f64)],
        dt: f64,
    ) -> Self {
        assert_eq!(3 * sigma_jerk.len() + walks.len(), NX);
        let joints = sigma_jerk.len();
        let mut f = SMatrix::<f64, NX, NX>::zeros();
        let mut q = SMatrix::<f64, NX, NX>::zeros();
        let mut p = SMatrix::<f64, NX, NX>::zeros();
        let fj = joint_transition(dt);
        for (j, &sigma) in sigma_jerk.iter().enumerate() {
            let qj = joint_process_noise(sigma, dt);
            for r in 0..3 {
                p[(3 * j + r, 3 * j + r)] = p0_diag[r];
                for c in 0..3 {
                    f[(3 * j + r, 3 * j + c)] = fj[r][c];
                    q[(3 * j + r, 3 * j + c)] = qj[r][c];
                }
            }
        }
        for (k, &(sd, density)) in walks.iter().enumerate() {
            let i = 3 * joints + k;
            f[(i, i)] = 1.0;
            p[(i, i)] = sd * sd;
            q[(i, i)] = density * density * dt;
        }
        Ekf {
            x: x0,
            p,
            f,
            q,
            joints,
            rejected_in_row: 0,
        }
    }

    /// This filter with the random-walk states of `other` (values, variances and their
    /// covariances among themselves) in place of its own; no correlation with the joints.
    pub fn keeping_walks_of(mut self, other: &Self) -> Self {
        let w = 3 * self.joints;
        for r in w..NX {
            self.x[r] = other.x[r];
            for c in 0..NX {
                let v = if c >= w { other.p[(r, c)] } else { 0.0 };
                self.p[(r, c)] = v;
                self.p[(c, r)] = v;
            }
        }
        self
    }

    /// Number of joints; the states after `3·joints` are random walks.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// Time update: `x ← F x`, `P ← F P Fᵀ + Q`.
    ///
    /// `F` is block-diagonal with one upper-triangular 3×3 block per joint (and the identity
    /// for the random walks), so `F P Fᵀ` is done as row and column operations in O(NX²)
    /// instead of two dense products.
    #[inline]
    pub fn predict(&mut self) {
        let (dt, half) = (self.f[(0, 1)], self.f[(0, 2)]);
        // column-major arrays: p[c][r] = P(r, c)
        let p = &mut self.p.data.0;
        let q = &self.q.data.0;
        let joints = self.joints;
        for j in 0..joints {
            let b = 3 * j;
            self.x[b] += dt * self.x[b + 1] + half * self.x[b + 2];
            self.x[b + 1] += dt * self.x[b + 2];
            // rows: P ← F P
            for col in p.iter_mut() {
                let (p1, p2) = (col[b + 1], col[b + 2]);
                col[b] += dt * p1 + half * p2;
                col[b + 1] += dt * p2;
            }
            // columns: P ← P Fᵀ
            let [c0, c1, c2] = p.get_disjoint_mut([b, b + 1, b + 2]).unwrap();
            for r in 0..NX {
                let (p1, p2) = (c1[r], c2[r]);
                c0[r] += dt * p1 + half * p2;
                c1[r] += dt * p2;
            }
        }
        // Q is block-diagonal (diagonal for the walks)
        for j in 0..joints {
            for c in 3 * j..3 * j + 3 {
                for r in 3 * j..3 * j + 3 {
                    p[c][r] += q[c][r];
                }
            }
        }
        for c in 3 * joints..NX {
            p[c][c] += q[c][c];
        }
    }

    /// Measurement update with innovation `nu = z − h(x⁻)`, Jacobian `h` and diagonal
    /// measurement noise variances `r_diag`. The update is skipped when `νᵀS⁻¹ν > gate`,
    /// unless `max_rejects` consecutive updates were skipped already (then it is applied to
    /// re-acquire a measurement stream the prediction has lost).
    ///
    /// With `R` diagonal the rows are processed one after the other (scalar updates with
    /// the same linearisation, each row's innovation corrected by the state change so far):
    /// exactly the batch update (same `x`, same `P`), and `νᵀS⁻¹ν` is the sum of the scalar
    /// normalised innovations (the innovation decomposition), at O(NZ·NX²) without a
    /// matrix factorisation. It runs on a copy and is committed only if the gate passes.
    #[inline]
    pub fn update<const NZ: usize>(
        &mut self,
        nu: &SVector<f64, NZ>,
        h: &SMatrix<f64, NZ, NX>,
        r_diag: &SVector<f64, NZ>,
        gate: f64,
        max_rejects: u32,
    ) -> UpdateOutcome {
        // Work on a copy whose columns are padded to an even length (`p[c][r]` = P(r, c),
        // rows NX.. zero): fixed-length loops over whole columns in aligned pairs.
        const { assert!(NX <= PAD) };
        let n = NX + (NX & 1);
        let mut p = [[0.0; PAD]; PAD];
        for (dst, src) in p.iter_mut().zip(self.p.column_iter()) {
            dst[..NX].copy_from_slice(src.as_slice());
        }
        let mut dx = [0.0; PAD];
        let mut d2 = 0.0;
        for i in 0..NZ {
            let mut hi = [0.0; PAD];
            for (c, v) in hi[..NX].iter_mut().enumerate() {
                *v = h[(i, c)];
            }
            let mut ph = [0.0; PAD];
            for (col, &hc) in p[..NX].iter().zip(&hi) {
                for (a, &pc) in ph[..n].iter_mut().zip(&col[..n]) {
                    *a += pc * hc;
                }
            }
            let mut s = r_diag[i];
            let mut hdx = 0.0;
            for c in 0..NX {
                s += hi[c] * ph[c];
                hdx += hi[c] * dx[c];
            }
            let v = nu[i] - hdx;
            if !s.is_finite() || s <= 0.0 || !v.is_finite() {
                return UpdateOutcome::Singular;
            }
            d2 += v * v / s;
            // P ← P − k (P h)ᵀ = P − (P h)(P h)ᵀ / s (made exactly symmetric on commit).
            for (c, col) in p[..NX].iter_mut().enumerate() {
                let kc = ph[c] / s;
                dx[c] += kc * v;
                for (a, &b) in col[..n].iter_mut().zip(&ph[..n]) {
                    *a -= b * kc;
                }
            }
        }
        if !d2.is_finite() {
            return UpdateOutcome::Singular;
        }
        if d2 > gate && self.rejected_in_row < max_rejects {
            self.rejected_in_row += 1;
            return UpdateOutcome::Gated;
        }
        self.rejected_in_row = 0;
        for (x, d) in self.x.iter_mut().zip(dx) {
            *x += d;
        }
        // the upper triangle (rows ≤ c of column c) is kept and mirrored to the lower
        for (c, col) in p[..NX].iter().enumerate() {
            let d = col[c];
            self.p[(c, c)] = if d < 1e-12 { 1e-12 } else { d };
            for (r, &v) in col[..c].iter().enumerate() {
                self.p[(r, c)] = v;
                self.p[(c, r)] = v;
            }
        }
        UpdateOutcome::Applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn process_noise_is_positive_definite_and_scales_with_sigma() {
        let q1 = joint_process_noise(1.0, DT);
        let q2 = joint_process_noise(2.0, DT);
        let m = nalgebra::Matrix3::from_fn(|r, c| q1[r][c]);
        assert!(m.cholesky().is_some());
        assert!((q2[2][2] / q1[2][2] - 4.0).abs() < 1e-12);
    }

    #[test]
    fn linear_filter_tracks_a_ramp_and_shrinks_covariance() {
        // One joint, position measured directly.
        let mut f = Ekf::<3>::new(SVector::zeros(), [1.0, 1.0, 1.0], &[1.0], DT);
        let h = SMatrix::<f64, 1, 3>::new(1.0, 0.0, 0.0);
        let r = SVector::<f64, 1>::new(1e-4);
        let p0 = f.p[(0, 0)];
        for k in 1..=2000 {
            f.predict();
            let z = 0.3 * k as f64 * DT;
            let nu = SVector::<f64, 1>::new(z - f.x[0]);
            assert_ne!(f.update(&nu, &h, &r, 1e9, 0), UpdateOutcome::Singular);
        }
        assert!((f.x[1] - 0.3).abs() < 0.01, "rate {}", f.x[1]);
        assert!(f.p[(0, 0)] < p0 * 1e-2);
        assert!((f.p - f.p.transpose()).amax() == 0.0);
    }

    /// `f` with a dense symmetric covariance, predicted both ways: the structured
    /// `predict` against `F P Fᵀ + Q`; returns the predicted filter.
    fn predict_against_the_dense_product<const NX: usize>(mut f: Ekf<NX>) -> Ekf<NX> {
        for i in 0..NX {
            for j in 0..NX {
                f.p[(i, j)] += 0.01 * ((i * 7 + j * 3) % 5) as f64 * if i == j { 1.0 } else { 0.1 };
            }
        }
        f.p = (f.p + f.p.transpose()) * 0.5;
        let (x, p) = (f.f * f.x, f.f * f.p * f.f.transpose() + f.q);
        f.predict();
        assert!((f.x - x).amax() < 1e-14);
        assert!((f.p - p).amax() < 1e-14);
        f
    }

    #[test]
    fn structured_predict_equals_the_dense_product() {
        predict_against_the_dense_product(Ekf::<9>::new(
            SVector::from_fn(|i, _| i as f64 * 0.1),
            [0.3, 0.7, 1.1],
            &[2.0, 3.0, 5.0],
            DT,
        ));
    }

    #[test]
    fn structured_predict_with_walks_equals_the_dense_product() {
        let f = Ekf::<11>::with_walks(
            SVector::from_fn(|i, _| i as f64 * 0.1),
            [0.3, 0.7, 1.1],
            &[2.0, 3.0, 5.0],
            &[(0.2, 0.01), (0.3, 0.02)],
            DT,
        );
        assert_eq!(f.joints(), 3);
        assert_eq!(f.p[(10, 10)], 0.09);
        let f = predict_against_the_dense_product(f);
        // the walks keep their value and gain density²·dt
        assert_eq!(f.x[9], 0.9);
        assert!((f.q[(10, 10)] - 0.02f64.powi(2) * DT).abs() < 1e-18);
    }

    #[test]
    fn a_walk_state_learns_a_constant_offset_of_the_measurement() {
        // One joint held at 0 by a prior, measured with an unknown offset 0.3 on a second row.
        let mut f = Ekf::<4>::with_walks(SVector::zeros(), [1e-6; 3], &[0.01], &[(1.0, 0.0)], DT);
        let mut h = SMatrix::<f64, 2, 4>::zeros();
        h[(0, 0)] = 1.0;
        h[(1, 0)] = 1.0;
        h[(1, 3)] = 1.0;
        let r = SVector::<f64, 2>::new(1e-6, 1e-2);
        for _ in 0..2000 {
            f.predict();
            let nu = SVector::<f64, 2>::new(-f.x[0], 0.3 - f.x[0] - f.x[3]);
            assert_eq!(f.update(&nu, &h, &r, 1e9, 0), UpdateOutcome::Applied);
        }
        assert!((f.x[3] - 0.3).abs() < 0.01, "offset {}", f.x[3]);
    }

    #[test]
    fn keeping_walks_takes_their_block_and_nothing_else() {
        let mk = |s: f64| {
            let mut f = Ekf::<5>::with_walks(
                SVector::from_fn(|i, _| s * (i + 1) as f64),
                [1.0; 3],
                &[1.0],
                &[(0.5, 0.0), (0.7, 0.0)],
                DT,
            );
            f.p = SMatrix::from_fn(|r, c| {
                s * (1.0 + (r + c) as f64) + if r == c { 10.0 } else { 0.0 }
            });
            f
        };
        let (a, b) = (mk(1.0), mk(2.0));
        let k = a.keeping_walks_of(&b);
        for r in 0..5 {
            assert_eq!(k.x[r], if r >= 3 { b.x[r] } else { a.x[r] });
            for c in 0..5 {
                let want = match (r >= 3, c >= 3) {
                    (true, true) => b.p[(r, c)],
                    (false, false) => a.p[(r, c)],
                    _ => 0.0,
                };
                assert_eq!(k.p[(r, c)], want, "({r}, {c})");
            }
        }
    }

    #[test]
    fn gate_rejects_outliers_then_reacquires() {
        let mut f = Ekf::<3>::new(SVector::zeros(), [1e-4, 1e-4, 1e-4], &[0.1], DT);
        let h = SMatrix::<f64, 1, 3>::new(1.0, 0.0, 0.0);
        let r = SVector::<f64, 1>::new(1e-6);
        f.predict();
        let nu = SVector::<f64, 1>::new(10.0);
        assert_eq!(f.update(&nu, &h, &r, CHI2_999[1], 3), UpdateOutcome::Gated);
        assert_eq!(f.x[0], 0.0);
        for _ in 0..2 {
            assert_eq!(f.update(&nu, &h, &r, CHI2_999[1], 3), UpdateOutcome::Gated);
        }
        assert_eq!(
            f.update(&nu, &h, &r, CHI2_999[1], 3),
            UpdateOutcome::Applied
        );
        assert!(f.x[0] > 1.0);
    }

    #[test]
    fn sequential_update_matches_the_batch_joseph_form() {
        let mut f = Ekf::<9>::new(SVector::zeros(), [0.3, 0.7, 1.1], &[2.0, 3.0, 5.0], DT);
        f.predict();
        let h = SMatrix::<f64, 4, 9>::from_fn(|r, c| ((r * 5 + c * 3) % 7) as f64 * 0.1 - 0.2);
        let r = SVector::<f64, 4>::from_fn(|i, _| 0.01 * (i + 1) as f64);
        let nu = SVector::<f64, 4>::new(0.1, -0.2, 0.05, 0.0);
        let p0 = f.p;
        let s = h * p0 * h.transpose() + SMatrix::<f64, 4, 4>::from_diagonal(&r);
        let k = p0 * h.transpose() * s.try_inverse().unwrap();
        let a = SMatrix::<f64, 9, 9>::identity() - k * h;
        let joseph =
            a * p0 * a.transpose() + k * SMatrix::<f64, 4, 4>::from_diagonal(&r) * k.transpose();
        assert_eq!(f.update(&nu, &h, &r, 1e9, 0), UpdateOutcome::Applied);
        assert!((f.p - joseph).amax() < 1e-12, "{}", (f.p - joseph).amax());
        let x = k * nu;
        assert!((f.x - x).amax() < 1e-12, "{}", (f.x - x).amax());
        assert!(f.p.cholesky().is_some());
    }

    #[test]
    fn nan_innovation_is_refused() {
        let mut f = Ekf::<3>::new(SVector::zeros(), [1.0; 3], &[1.0], DT);
        let h = SMatrix::<f64, 1, 3>::new(1.0, 0.0, 0.0);
        let r = SVector::<f64, 1>::new(1e-2);
        let nu = SVector::<f64, 1>::new(f64::NAN);
        assert_eq!(f.update(&nu, &h, &r, 1e9, 0), UpdateOutcome::Singular);
        assert!(f.x.iter().all(|v| v.is_finite()));
    }
}
