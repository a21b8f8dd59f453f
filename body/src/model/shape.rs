//! Shape: the 6 phenotypes to basis coefficients (Anny's hat-function interpolation), rest
//! joints and orientations, rest vertices, with derivatives along the phenotypes where asked.

use nalgebra::{Matrix3, Vector3};

use super::{check_finite, vec3, BodyModel, RestBody, ShapeDerivatives, ShapeState, SHAPE_COUNT};
use crate::error::ParamsError;
use crate::linalg::{dot, dot8, dot8_f32, dot_f32, Coef8};
use crate::rotation;

impl BodyModel {
    pub(super) fn phenotypes(&self, shape: &[f64]) -> Result<[f64; SHAPE_COUNT], ParamsError> {
        if shape.len() != SHAPE_COUNT {
            return Err(ParamsError::Count {
                what: "shape",
                expected: SHAPE_COUNT,
                found: shape.len(),
            });
        }
        check_finite(shape, "shape")?;
        let mut p = [0.0; SHAPE_COUNT];
        p.copy_from_slice(shape);
        Ok(p)
    }

    /// Hat-function interpolation weights of phenotype `q` (Anny's
    /// `linear_interpolation_coefficients`, clamped) and their derivatives.
    fn hat(&self, q: usize, value: f64) -> (Vec<f64>, Vec<f64>) {
        let a = &self.shape.anchors[q];
        let n = a.len();
        let (lo, hi) = (a[0], a[n - 1]);
        let inside = (lo..=hi).contains(&value);
        let v = value.clamp(lo, hi);
        let idx = a
            .iter()
            .position(|&x| x >= v)
            .unwrap_or(n - 1)
            .clamp(1, n - 1);
        let span = a[idx] - a[idx - 1];
        let alpha = (v - a[idx - 1]) / span;
        let mut w = vec![0.0; n];
        let mut dw = vec![0.0; n];
        w[idx - 1] = 1.0 - alpha;
        w[idx] = alpha;
        if inside {
            dw[idx - 1] = -1.0 / span;
            dw[idx] = 1.0 / span;
        }
        (w, dw)
    }

    /// `derivatives`: none, or the bones whose rest joint and orientation need them.
    pub(super) fn shape_state(
        &self,
        phenotypes: [f64; SHAPE_COUNT],
        derivative_bones: Option<&[bool]>,
    ) -> ShapeState {
        let derivatives = derivative_bones.is_some();
        let na = self.n_basis;
        let hats: Vec<(Vec<f64>, Vec<f64>)> = (0..SHAPE_COUNT)
            .map(|q| self.hat(q, phenotypes[q]))
            .collect();
        let mut coefficients = vec![0.0; na];
        let mut dcoef: [Vec<f64>; SHAPE_COUNT] = Default::default();
        if derivatives {
            for d in dcoef.iter_mut() {
                *d = vec![0.0; na];
            }
        }
        for k in 0..self.shape.n_targets {
            let var = &self.shape.variation[k];
            let factors: [f64; SHAPE_COUNT] =
                std::array::from_fn(|q| var[q].map_or(1.0, |j| hats[q].0[j as usize]));
            let weight = self.shape.scale[k] * factors.iter().product::<f64>();
            let row = &self.shape.projection[k * na..(k + 1) * na];
            if weight != 0.0 {
                for (c, &p) in coefficients.iter_mut().zip(row) {
                    *c += weight * p;
                }
            }
            if derivatives {
                for q in 0..SHAPE_COUNT {
                    let Some(j) = var[q] else { continue };
                    let dfq = hats[q].1[j as usize];
                    if dfq == 0.0 {
                        continue;
                    }
                    let others: f64 = (0..SHAPE_COUNT)
                        .filter(|&o| o != q)
                        .map(|o| factors[o])
                        .product();
                    let dweight = self.shape.scale[k] * others * dfq;
                    if dweight != 0.0 {
                        for (c, &p) in dcoef[q].iter_mut().zip(row) {
                            *c += dweight * p;
                        }
                    }
                }
            }
        }
        let n_bones = self.bone_names.len();
        let mut joints = Vec::with_capacity(n_bones);
        let mut orientations = Vec::with_capacity(n_bones);
        let coef8: Vec<Coef8> = if derivatives {
            (0..na)
                .map(|a| {
                    let mut c = [0.0; 8];
                    c[0] = coefficients[a];
                    for q in 0..SHAPE_COUNT {
                        c[q + 1] = dcoef[q][a];
                    }
                    c
                })
                .collect()
        } else {
            Vec::new()
        };
        let n_der = if derivatives { n_bones } else { 0 };
        let mut dj = vec![[Vector3::zeros(); SHAPE_COUNT]; n_der];
        let mut dr = vec![[Matrix3::zeros(); SHAPE_COUNT]; n_der];
        for b in 0..n_bones {
            let jrow = |d: usize| &self.joint_basis[(b * 3 + d) * na..(b * 3 + d + 1) * na];
            let orow = |e: usize| &self.orientation_basis[(b * 9 + e) * na..(b * 9 + e + 1) * na];
            let mut h = self.joint_template[b];
            let mut m = self.orientation_template[b];
            let mut dm = [Matrix3::zeros(); SHAPE_COUNT];
            let bone_derivatives = derivative_bones.is_some_and(|mask| mask[b]);
            if bone_derivatives {
                for d in 0..3 {
                    let v = dot8(jrow(d), &coef8);
                    h[d] += v[0];
                    for q in 0..SHAPE_COUNT {
                        dj[b][q][d] = v[q + 1];
                    }
                }
                for e in 0..9 {
                    let v = dot8(orow(e), &coef8);
                    m[(e / 3, e % 3)] += v[0];
                    for q in 0..SHAPE_COUNT {
                        dm[q][(e / 3, e % 3)] = v[q + 1];
                    }
                }
            } else {
                for d in 0..3 {
                    h[d] += dot(jrow(d), &coefficients);
                }
                for e in 0..9 {
                    m[(e / 3, e % 3)] += dot(orow(e), &coefficients);
                }
            }
            let (r, s) = rotation::special_procrustes(&m);
            if bone_derivatives {
                for q in 0..SHAPE_COUNT {
                    dr[b][q] = rotation::special_procrustes_derivative(&r, &s, &dm[q]);
                }
            }
            joints.push(h);
            orientations.push(r);
        }
        let derivatives = derivatives.then_some(ShapeDerivatives {
            coef8,
            joints: dj,
            orientations: dr,
        });
        ShapeState {
            phenotypes,
            coefficients,
            joints,
            orientations,
            derivatives,
        }
    }

    /// Rest vertex `v` for coefficients `c`.
    #[inline]
    pub(super) fn rest_vertex(&self, v: usize, c: &[f64]) -> Vector3<f64> {
        let na = self.n_basis;
        let mut out = vec3(&self.template, v);
        for d in 0..3 {
            out[d] += dot_f32(&self.basis[(v * 3 + d) * na..(v * 3 + d + 1) * na], c);
        }
        out
    }

    /// Rest vertex `v` and its derivatives along the 6 phenotypes.
    pub(super) fn rest_vertex_with_derivatives(
        &self,
        v: usize,
        state: &ShapeState,
    ) -> (Vector3<f64>, [Vector3<f64>; SHAPE_COUNT]) {
        let na = self.n_basis;
        let mut x = vec3(&self.template, v);
        let mut dx = [Vector3::zeros(); SHAPE_COUNT];
        let Some(der) = &state.derivatives else {
            return (self.rest_vertex(v, &state.coefficients), dx);
        };
        for d in 0..3 {
            let acc = dot8_f32(
                &self.basis[(v * 3 + d) * na..(v * 3 + d + 1) * na],
                &der.coef8,
            );
            x[d] += acc[0];
            for q in 0..SHAPE_COUNT {
                dx[q][d] = acc[q + 1];
            }
        }
        (x, dx)
    }

    /// Rest vertices and joints of one shape (the 6 phenotypes).
    pub fn rest(&self, shape: &[f64]) -> Result<RestBody, ParamsError> {
        let state = self.shape_state(self.phenotypes(shape)?, None);
        let vertices = (0..self.n_vertices)
            .map(|v| self.rest_vertex(v, &state.coefficients))
            .collect();
        Ok(RestBody {
            shape: state,
            vertices,
        })
    }

    /// Standing height (metres) of a shape: the extent of its rest body along the body's up axis
    /// (Z), top of the head to the soles.
    pub fn standing_height(&self, shape: &[f64]) -> Result<f64, ParamsError> {
        let rest = self.rest(shape)?;
        let (lo, hi) = rest
            .vertices()
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v[2]), hi.max(v[2]))
            });
        Ok(hi - lo)
    }
}
