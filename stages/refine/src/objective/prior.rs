//! L_gmm: the pose prior's energy of each person's body pose.

use troupe_body::BodyParams;

use super::{BodyState, Objective};

/// A pose prior over the 69 body-pose values (23 bones x 3, `BodyParams::body_pose` flattened).
/// Implemented for `troupe_body::prior::PosePrior`; tests may bring their own.
pub trait PoseEnergy: Send + Sync {
    /// Number of pose values (69).
    fn dim(&self) -> usize;
    /// Energy and gradient.
    fn energy(&self, pose: &[f64]) -> (f64, Vec<f64>);
    /// Residuals r and their Jacobian (dim x dim, row-major) with 0.5 |r|^2 = energy + const,
    /// for a Gauss-Newton Hessian; `None` when the prior has no residual form.
    fn residuals(&self, pose: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
        let _ = pose;
        None
    }
}

/// Body pose flattened (the prior's input).
pub(crate) fn pose_values(p: &BodyParams) -> Vec<f64> {
    p.body_pose.iter().flatten().copied().collect()
}

impl Objective<'_> {
    /// L_gmm summed over the people; None without a prior.
    pub(super) fn prior_value(&self, states: &[BodyState]) -> Option<f64> {
        self.prior.map(|prior| {
            states
                .iter()
                .map(|s| prior.energy(&pose_values(&s.params)).0)
                .sum()
        })
    }

    /// Adds lambda_g L_gmm's gradient and Gauss-Newton Hessian (where the prior has a residual
    /// form) at `params` to one person's `g` and `h` over `columns` (the body pose's columns act).
    pub(super) fn add_prior_derivatives(
        &self,
        params: &BodyParams,
        columns: &[usize],
        g: &mut [f64],
        h: &mut [f64],
    ) {
        let Some(prior) = self.prior else {
            return;
        };
        let w = &self.weights;
        let m = columns.len();
        let pose = pose_values(params);
        let (grad, residuals) = (prior.energy(&pose).1, prior.residuals(&pose));
        for (k, &c) in columns.iter().enumerate() {
            if (3..3 + grad.len()).contains(&c) {
                g[k] += w.prior * grad[c - 3];
                if let Some((r, jr)) = &residuals {
                    let dim = r.len();
                    for (k2, &c2) in columns.iter().enumerate() {
                        if (3..3 + dim).contains(&c2) {
                            let (i1, i2) = (c - 3, c2 - 3);
                            let mut s = 0.0;
                            for row in 0..dim {
                                s += jr[row * dim + i1] * jr[row * dim + i2];
                            }
                            h[k * m + k2] += w.prior * s;
                        }
                    }
                }
            }
        }
    }
}
