//! The model's skinning as a joint hierarchy, for animation formats (glTF skins): each bone a
//! joint frame at its head, its rotation relative to its parent's the bone's own rotation, and an
//! inverse bind matrix per bone that turns the rest mesh into the joint's frame. Posing the
//! hierarchy and blending with the skinning weights gives exactly [`BodyModel::pose`]'s vertices.
//!
//! Why it is exact: bone b maps a rest point x to `g_b x + t_b` with `g_b = Omega_b B_b`, where
//! `Omega_b` (a rotation) is the parent's `Omega` times the bone's own rotation, and `B_b` depends
//! on the shape only. With the joint frame `J_b = [Omega_b | w_b]` (`w_b` the posed head),
//! `J_b^-1 [g_b | t_b] = [B_b | -B_b h_b]` (`h_b` the rest head) does not depend on the pose: it is
//! the inverse bind matrix, and `J_p^-1 J_b` is the bone's rotation with a constant offset.

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::{BodyModel, BodyParams, RestBody};
use crate::error::ParamsError;
use crate::rotation;

/// The joint hierarchy of one shape (see the module's documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Parent of each bone ([`BodyModel::parents`]).
    pub parents: Vec<Option<usize>>,
    /// Per bone, the joint's offset from its parent's joint in the parent's joint frame (the
    /// root's: zero; the root joint is placed by the pose).
    pub offsets: Vec<Vector3<f64>>,
    /// Per bone, the matrix that maps a rest vertex into the joint's frame (affine, close to
    /// rigid).
    pub inverse_bind: Vec<Matrix4<f64>>,
}

impl BodyModel {
    /// The joint hierarchy of the shape of `rest`.
    pub fn rig(&self, rest: &RestBody) -> Rig {
        let state = &rest.shape;
        let h = &state.joints;
        let b_mats: Vec<Matrix3<f64>> = (0..self.bone_names.len())
            .map(|b| self.reference[b] * state.orientations[b].transpose())
            .collect();
        let offsets = (0..self.bone_names.len())
            .map(|b| match self.parents[b] {
                None => Vector3::zeros(),
                // the root's children hang off its rotated frame without its B
                Some(0) => h[b] - h[0],
                Some(p) => b_mats[p] * (h[b] - h[p]),
            })
            .collect();
        let inverse_bind = (0..self.bone_names.len())
            .map(|b| {
                let mut m = Matrix4::identity();
                m.fixed_view_mut::<3, 3>(0, 0).copy_from(&b_mats[b]);
                m.fixed_view_mut::<3, 1>(0, 3)
                    .copy_from(&(-(b_mats[b] * h[b])));
                m
            })
            .collect();
        Rig {
            parents: self.parents.clone(),
            offsets,
            inverse_bind,
        }
    }

    /// Per bone, its joint's rotation relative to its parent's joint for `params` (the root's:
    /// relative to the parameters' frame); with [`Rig::offsets`] and the root joint
    /// ([`BodyModel::root_from_translation`] times the translation), it poses the hierarchy.
    pub fn joint_rotations(&self, params: &BodyParams) -> Result<Vec<Matrix3<f64>>, ParamsError> {
        let rotations = self.bone_rotations(params)?;
        Ok(rotations
            .iter()
            .enumerate()
            .map(|(b, r)| {
                let d = rotation::exp(r);
                if b == 0 {
                    self.root_from_translation() * d
                } else {
                    d
                }
            })
            .collect())
    }

    /// Skinning weights of vertex `v`: (bone, weight) pairs, the weights summing to one.
    pub fn vertex_skin(&self, v: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        (self.skin_offsets[v]..self.skin_offsets[v + 1])
            .map(|s| (self.skin_bones[s], self.skin_weights[s]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_rig_skins_the_rest_mesh_into_the_posed_mesh() {
        let model = BodyModel::load(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/body/anny_notoes.safetensors"),
        )
        .expect("model");
        let mut params = model.neutral_params();
        params.shape = vec![0.2, 0.7, 0.4, 0.6, 0.3, 0.55];
        params.global_rotation = [0.3, -2.8, 0.2];
        params.translation = [0.1, -0.2, 3.0];
        for (i, r) in params.body_pose.iter_mut().enumerate() {
            *r = [0.05 * i as f64 - 0.3, 0.2, -0.1 * (i % 3) as f64];
        }
        let rest = model.rest(&params.shape).expect("rest");
        let rig = model.rig(&rest);
        let rotations = model.joint_rotations(&params).expect("rotations");
        let root = model.root_from_translation() * Vector3::from(params.translation);
        let mut joints: Vec<Matrix4<f64>> = Vec::new();
        for (b, (rotation, parent)) in rotations.iter().zip(&rig.parents).enumerate() {
            let mut local = Matrix4::identity();
            local.fixed_view_mut::<3, 3>(0, 0).copy_from(rotation);
            let t = if b == 0 { root } else { rig.offsets[b] };
            local.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
            let world = match *parent {
                None => local,
                Some(p) => joints[p] * local,
            };
            joints.push(world);
        }
        let posed = model.pose(&params).expect("pose");
        let rest_vertices = rest.vertices();
        let mut worst: f64 = 0.0;
        for (v, want) in posed.vertices.iter().enumerate() {
            let x = Vector3::from(rest_vertices[v]).push(1.0);
            let got: nalgebra::Vector4<f64> = model
                .vertex_skin(v)
                .map(|(b, w)| joints[b] * rig.inverse_bind[b] * x * w)
                .sum();
            worst = worst.max((got.xyz() - Vector3::from(*want)).norm());
        }
        assert!(worst < 1e-9, "{worst}");
        for (b, j) in joints.iter().enumerate() {
            let w = Vector3::from(posed.joints[b]);
            assert!((j.fixed_view::<3, 1>(0, 3) - w).norm() < 1e-9);
        }
    }
}
