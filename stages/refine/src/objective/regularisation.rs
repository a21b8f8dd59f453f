//! L_reg: each person's distance from its initial pose, shape and translation.

use troupe_body::{BodyParams, SHAPE_COUNT};

use super::{BodyState, Objective};

/// Pose values (global rotation then body pose) and shape of `p`, the variables of L_reg.
fn reg_values(p: &BodyParams) -> Vec<f64> {
    let mut v = Vec::with_capacity(3 + 3 * p.body_pose.len() + SHAPE_COUNT);
    v.extend_from_slice(&p.global_rotation);
    for r in &p.body_pose {
        v.extend_from_slice(r);
    }
    v.extend_from_slice(&p.shape);
    v
}

impl Objective<'_> {
    /// L_reg summed over the people (the shape part weighted `shape_regularisation`, the
    /// translation part `translation_regularisation`).
    pub(super) fn regularisation_value(&self, states: &[BodyState]) -> f64 {
        states
            .iter()
            .zip(&self.initial)
            .map(|(s, p0)| {
                let a = reg_values(&s.params);
                let b = reg_values(p0);
                let shape = self.model.shape_column();
                a.iter()
                    .zip(&b)
                    .enumerate()
                    .map(|(k, (x, y))| {
                        // The shape part weighted as in the gradient.
                        let f = if k >= shape {
                            self.weights.shape_regularisation
                        } else {
                            1.0
                        };
                        f * (x - y) * (x - y)
                    })
                    .sum::<f64>()
                    + self.weights.translation_regularisation
                        * (0..3)
                            .map(|d| (s.params.translation[d] - p0.translation[d]).powi(2))
                            .sum::<f64>()
            })
            .sum()
    }

    /// Adds lambda_r L_reg's gradient and (diagonal) Hessian at person `p`'s `params` to its `g`
    /// and `h` over `columns` (the pose, shape and translation columns act).
    pub(super) fn add_regularisation_derivatives(
        &self,
        p: usize,
        params: &BodyParams,
        columns: &[usize],
        g: &mut [f64],
        h: &mut [f64],
    ) {
        let w = &self.weights;
        let m = columns.len();
        let values = reg_values(params);
        let initial = reg_values(&self.initial[p]);
        let shape_end = self.model.shape_column() + SHAPE_COUNT;
        let tc = self.model.translation_column();
        for (k, &c) in columns.iter().enumerate() {
            if c < shape_end {
                let f = if c >= self.model.shape_column() {
                    w.shape_regularisation
                } else {
                    1.0
                };
                g[k] += w.regularisation * f * 2.0 * (values[c] - initial[c]);
                h[k * m + k] += w.regularisation * f * 2.0;
            }
            if w.translation_regularisation > 0.0 && (tc..tc + 3).contains(&c) {
                let d = c - tc;
                let f = w.regularisation * w.translation_regularisation;
                g[k] += f * 2.0 * (params.translation[d] - self.initial[p].translation[d]);
                h[k * m + k] += f * 2.0;
            }
        }
    }
}
