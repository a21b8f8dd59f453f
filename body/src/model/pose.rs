//! Posing: bone transforms (kinematics), posed vertices and keypoints, and their analytic
//! Jacobians with respect to every parameter.

use nalgebra::{Matrix3, Vector3};

use super::{
    check_finite, BodyModel, BodyParams, Jacobian, KinematicDerivatives, Kinematics, Pair,
    PointsJacobian, Posed, RestBody, ShapeState, ROT, SHAPE_COUNT,
};
use crate::error::ParamsError;
use crate::linalg::{dot, dot8};
use crate::rotation;

impl BodyModel {
    /// Per-bone rotations (axis-angle) of the fitted parameterisation.
    pub(super) fn bone_rotations(
        &self,
        params: &BodyParams,
    ) -> Result<Vec<Vector3<f64>>, ParamsError> {
        if params.body_pose.len() != self.fitted.len() - 1 {
            return Err(ParamsError::Count {
                what: "body_pose",
                expected: self.fitted.len() - 1,
                found: params.body_pose.len(),
            });
        }
        check_finite(&params.global_rotation, "global_rotation")?;
        check_finite(&params.translation, "translation")?;
        check_finite(params.body_pose.as_flattened(), "body_pose")?;
        let mut rotations = vec![Vector3::zeros(); self.bone_names.len()];
        rotations[0] = Vector3::from(params.global_rotation);
        for (&b, r) in self.fitted[1..].iter().zip(&params.body_pose) {
            rotations[b] = Vector3::from(*r);
        }
        Ok(rotations)
    }

    fn kinematics(
        &self,
        state: &ShapeState,
        rotations: &[Vector3<f64>],
        translation: &Vector3<f64>,
    ) -> Kinematics {
        let n = self.bone_names.len();
        let h = &state.joints;
        let mut omega = Vec::with_capacity(n);
        let mut g = Vec::with_capacity(n);
        let mut hrot = Vec::with_capacity(n);
        let mut w: Vec<Vector3<f64>> = Vec::with_capacity(n);
        let mut b_mats = Vec::with_capacity(n);
        let u0t = self.reference[0].transpose();
        for b in 0..n {
            let d = rotation::exp(&rotations[b]);
            let (om, wb) = match self.parents[b] {
                None => (u0t * d, u0t * translation),
                Some(p) => (omega[p] * d, w[p] + hrot[p] * (h[b] - h[p])),
            };
            let bm = self.reference[b] * state.orientations[b].transpose();
            let gb = om * bm;
            omega.push(om);
            g.push(gb);
            hrot.push(if b == 0 { om } else { gb });
            w.push(wb);
            b_mats.push(bm);
        }
        let t = (0..n).map(|b| w[b] - g[b] * h[b]).collect();
        let axes = self
            .fitted
            .iter()
            .map(|&b| {
                let parent = self.parents[b].map_or(u0t, |p| omega[p]);
                parent * rotation::left_jacobian(&rotations[b])
            })
            .collect();
        let derivatives = state.derivatives.as_ref().map(|der| {
            let mut dg = vec![[Matrix3::zeros(); SHAPE_COUNT]; n];
            let mut dw = vec![[Vector3::zeros(); SHAPE_COUNT]; n];
            let mut dt = vec![[Vector3::zeros(); SHAPE_COUNT]; n];
            for b in 0..n {
                for q in 0..SHAPE_COUNT {
                    dg[b][q] = omega[b] * self.reference[b] * der.orientations[b][q].transpose();
                    if let Some(p) = self.parents[b] {
                        let dh_p = if p == 0 { Matrix3::zeros() } else { dg[p][q] };
                        dw[b][q] = dw[p][q]
                            + dh_p * (h[b] - h[p])
                            + hrot[p] * (der.joints[b][q] - der.joints[p][q]);
                    }
                    dt[b][q] = dw[b][q] - dg[b][q] * h[b] - g[b] * der.joints[b][q];
                }
            }
            KinematicDerivatives { g: dg, t: dt }
        });
        Kinematics {
            g,
            t,
            w,
            axes,
            translation_axes: u0t,
            derivatives,
        }
    }

    fn posed_vertex(&self, kin: &Kinematics, v: usize, x: &Vector3<f64>) -> Vector3<f64> {
        let mut out = Vector3::zeros();
        for s in self.skin_offsets[v]..self.skin_offsets[v + 1] {
            let b = self.skin_bones[s];
            out += (kin.g[b] * x + kin.t[b]) * self.skin_weights[s];
        }
        out
    }

    fn keypoint_pairs(&self, k: usize, state: &ShapeState, out: &mut Vec<Pair>) {
        out.clear();
        let na = self.n_basis;
        let kp = &self.keypoints;
        for e in kp.offsets[k]..kp.offsets[k + 1] {
            let mut x = kp.x0[e];
            let mut dx = [Vector3::zeros(); SHAPE_COUNT];
            for d in 0..3 {
                let row = &kp.basis[(e * 3 + d) * na..(e * 3 + d + 1) * na];
                match &state.derivatives {
                    Some(der) => {
                        let acc = dot8(row, &der.coef8);
                        x[d] += acc[0];
                        for q in 0..SHAPE_COUNT {
                            dx[q][d] = acc[q + 1];
                        }
                    }
                    None => x[d] += dot(row, &state.coefficients),
                }
            }
            out.push(Pair {
                bone: kp.bone[e],
                m: kp.m[e],
                x,
                dx,
            });
        }
    }

    fn vertex_pairs(&self, v: usize, state: &ShapeState, out: &mut Vec<Pair>) {
        out.clear();
        let (x, dx) = self.rest_vertex_with_derivatives(v, state);
        for s in self.skin_offsets[v]..self.skin_offsets[v + 1] {
            let m = self.skin_weights[s];
            out.push(Pair {
                bone: self.skin_bones[s],
                m,
                x: x * m,
                dx: dx.map(|d| d * m),
            });
        }
    }

    fn posed_pairs(kin: &Kinematics, pairs: &[Pair]) -> Vector3<f64> {
        pairs
            .iter()
            .map(|p| kin.g[p.bone] * p.x + kin.t[p.bone] * p.m)
            .sum()
    }

    /// The 3 x cols Jacobian block of a point given as pairs, written into `out`.
    fn pairs_jacobian(&self, kin: &Kinematics, pairs: &[Pair], out: &mut [f64]) {
        let cols = self.parameter_count();
        out.fill(0.0);
        let nf = self.fitted.len();
        let mut sums = [Vector3::zeros(); 64];
        let mut weights = [0.0; 64];
        let (sums, weights) = (&mut sums[..nf.min(64)], &mut weights[..nf.min(64)]);
        let mut total_m = 0.0;
        let sc = self.shape_column();
        for p in pairs {
            let posed = kin.g[p.bone] * p.x + kin.t[p.bone] * p.m;
            total_m += p.m;
            for &f in &self.fitted_ancestors[p.bone] {
                sums[f] += posed;
                weights[f] += p.m;
            }
            if let Some(der) = &kin.derivatives {
                for q in 0..SHAPE_COUNT {
                    let d =
                        der.g[p.bone][q] * p.x + kin.g[p.bone] * p.dx[q] + der.t[p.bone][q] * p.m;
                    for r in 0..3 {
                        out[r * cols + sc + q] += d[r];
                    }
                }
            }
        }
        for f in 0..nf {
            if weights[f] == 0.0 {
                continue;
            }
            // d point / d theta_i = a_i x (sum - m w_c) = -[s]_x a_i.
            let s = sums[f] - kin.w[self.fitted[f]] * weights[f];
            let block = -rotation::skew(&s) * kin.axes[f];
            for r in 0..3 {
                for i in 0..3 {
                    out[r * cols + ROT * f + i] = block[(r, i)];
                }
            }
        }
        let tc = self.translation_column();
        for r in 0..3 {
            for i in 0..3 {
                out[r * cols + tc + i] = kin.translation_axes[(r, i)] * total_m;
            }
        }
    }

    fn check_pose_input(
        &self,
        params: &BodyParams,
    ) -> Result<([f64; SHAPE_COUNT], Vec<Vector3<f64>>), ParamsError> {
        Ok((
            self.phenotypes(&params.shape)?,
            self.bone_rotations(params)?,
        ))
    }

    /// Poses every bone: `rotations` has one axis-angle vector per bone of
    /// [`BodyModel::bone_names`] (the root's is the global rotation), `translation` places the
    /// root joint.
    pub fn pose_all_bones(
        &self,
        shape: &[f64],
        rotations: &[[f64; 3]],
        translation: [f64; 3],
    ) -> Result<Posed, ParamsError> {
        let phenotypes = self.phenotypes(shape)?;
        if rotations.len() != self.bone_names.len() {
            return Err(ParamsError::Count {
                what: "rotations",
                expected: self.bone_names.len(),
                found: rotations.len(),
            });
        }
        check_finite(rotations.as_flattened(), "rotations")?;
        check_finite(&translation, "translation")?;
        let rotations: Vec<Vector3<f64>> = rotations.iter().map(|r| Vector3::from(*r)).collect();
        let state = self.shape_state(phenotypes, None);
        Ok(self.pose_state(&state, None, &rotations, &Vector3::from(translation)))
    }

    fn pose_state(
        &self,
        state: &ShapeState,
        rest: Option<&[Vector3<f64>]>,
        rotations: &[Vector3<f64>],
        translation: &Vector3<f64>,
    ) -> Posed {
        let kin = self.kinematics(state, rotations, translation);
        let vertices = (0..self.n_vertices)
            .map(|v| {
                let x = match rest {
                    Some(r) => r[v],
                    None => self.rest_vertex(v, &state.coefficients),
                };
                let p = self.posed_vertex(&kin, v, &x);
                [p.x, p.y, p.z]
            })
            .collect();
        let mut pairs = Vec::new();
        let keypoints = (0..self.keypoint_names.len())
            .map(|k| {
                self.keypoint_pairs(k, state, &mut pairs);
                let p = Self::posed_pairs(&kin, &pairs);
                [p.x, p.y, p.z]
            })
            .collect();
        Posed {
            vertices,
            joints: kin.w.iter().map(|w| [w.x, w.y, w.z]).collect(),
            keypoints,
        }
    }

    /// Posed vertices, joints and keypoints.
    pub fn pose(&self, params: &BodyParams) -> Result<Posed, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        let state = self.shape_state(phenotypes, None);
        Ok(self.pose_state(&state, None, &rotations, &Vector3::from(params.translation)))
    }

    /// Like [`BodyModel::pose`] with the rest vertices of `rest` (which must have been made for
    /// `params.shape`), skipping the shape evaluation of every vertex.
    pub fn pose_rest(&self, rest: &RestBody, params: &BodyParams) -> Result<Posed, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        if phenotypes != rest.shape.phenotypes {
            return Err(ParamsError::ShapeMismatch);
        }
        Ok(self.pose_state(
            &rest.shape,
            Some(&rest.vertices),
            &rotations,
            &Vector3::from(params.translation),
        ))
    }

    /// Posed keypoints only (cheap: no vertex is evaluated).
    pub fn keypoints(&self, params: &BodyParams) -> Result<Vec<[f64; 3]>, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        let state = self.shape_state(phenotypes, None);
        let kin = self.kinematics(&state, &rotations, &Vector3::from(params.translation));
        let mut pairs = Vec::new();
        Ok((0..self.keypoint_names.len())
            .map(|k| {
                self.keypoint_pairs(k, &state, &mut pairs);
                let p = Self::posed_pairs(&kin, &pairs);
                [p.x, p.y, p.z]
            })
            .collect())
    }

    /// Posed keypoints and their Jacobian with respect to every parameter (columns in the order
    /// of [`BodyParams::to_vector`]).
    pub fn keypoint_jacobian(&self, params: &BodyParams) -> Result<PointsJacobian, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        let state = self.shape_state(phenotypes, Some(&self.keypoint_bones));
        let kin = self.kinematics(&state, &rotations, &Vector3::from(params.translation));
        let n = self.keypoint_names.len();
        let cols = self.parameter_count();
        let mut data = vec![0.0; 3 * n * cols];
        let mut points = Vec::with_capacity(n);
        let mut pairs = Vec::new();
        for k in 0..n {
            self.keypoint_pairs(k, &state, &mut pairs);
            let p = Self::posed_pairs(&kin, &pairs);
            points.push([p.x, p.y, p.z]);
            self.pairs_jacobian(&kin, &pairs, &mut data[3 * k * cols..3 * (k + 1) * cols]);
        }
        Ok(PointsJacobian {
            points,
            jacobian: Jacobian {
                rows: 3 * n,
                cols,
                data,
            },
        })
    }

    /// Posed vertices and their Jacobian: all vertices (`None`) or the chosen ones, in the
    /// given order.
    pub fn vertex_jacobian(
        &self,
        params: &BodyParams,
        vertices: Option<&[u32]>,
    ) -> Result<PointsJacobian, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        if let Some(list) = vertices {
            if let Some(&index) = list.iter().find(|&&v| v as usize >= self.n_vertices) {
                return Err(ParamsError::VertexIndex {
                    index,
                    count: self.n_vertices,
                });
            }
        }
        let all_bones = vec![true; self.bone_names.len()];
        let state = self.shape_state(phenotypes, Some(&all_bones));
        let kin = self.kinematics(&state, &rotations, &Vector3::from(params.translation));
        let all: Vec<u32>;
        let list = match vertices {
            Some(l) => l,
            None => {
                all = (0..self.n_vertices as u32).collect();
                &all
            }
        };
        let cols = self.parameter_count();
        let mut data = vec![0.0; 3 * list.len() * cols];
        let mut points = Vec::with_capacity(list.len());
        let mut pairs = Vec::new();
        for (i, &v) in list.iter().enumerate() {
            self.vertex_pairs(v as usize, &state, &mut pairs);
            let p = Self::posed_pairs(&kin, &pairs);
            points.push([p.x, p.y, p.z]);
            self.pairs_jacobian(&kin, &pairs, &mut data[3 * i * cols..3 * (i + 1) * cols]);
        }
        Ok(PointsJacobian {
            points,
            jacobian: Jacobian {
                rows: 3 * list.len(),
                cols,
                data,
            },
        })
    }
}
