//! The interface shared by the shipped Anny model and a user's own SMPL file.

use crate::error::ParamsError;
use crate::model::{BodyModel, BodyParams, PointsJacobian, Posed};

/// A parametric body: a fixed topology posed by [`BodyParams`] (global rotation, per-bone
/// rotations, shape, translation). Jacobian columns follow [`BodyParams::to_vector`].
pub trait ParametricBody {
    fn vertex_count(&self) -> usize;
    fn faces(&self) -> &[[u32; 3]];
    /// Number of shape parameters (6 for Anny, 10 or more for SMPL).
    fn shape_count(&self) -> usize;
    /// Number of entries of `BodyParams::body_pose`.
    fn body_bone_count(&self) -> usize;
    /// Names of the posed joints of [`Posed::joints`].
    fn joint_names(&self) -> &[String];
    /// Names of [`Posed::keypoints`] (empty when the model has no keypoint regressor).
    fn keypoint_names(&self) -> &[String];
    fn neutral_params(&self) -> BodyParams;
    fn pose(&self, params: &BodyParams) -> Result<Posed, ParamsError>;
    /// Posed vertices (all, or the chosen ones in order) and their Jacobian.
    fn vertex_jacobian(
        &self,
        params: &BodyParams,
        vertices: Option<&[u32]>,
    ) -> Result<PointsJacobian, ParamsError>;
}

impl ParametricBody for BodyModel {
    fn vertex_count(&self) -> usize {
        BodyModel::vertex_count(self)
    }
    fn faces(&self) -> &[[u32; 3]] {
        BodyModel::faces(self)
    }
    fn shape_count(&self) -> usize {
        crate::SHAPE_COUNT
    }
    fn body_bone_count(&self) -> usize {
        self.body_bones().len()
    }
    fn joint_names(&self) -> &[String] {
        self.bone_names()
    }
    fn keypoint_names(&self) -> &[String] {
        BodyModel::keypoint_names(self)
    }
    fn neutral_params(&self) -> BodyParams {
        BodyModel::neutral_params(self)
    }
    fn pose(&self, params: &BodyParams) -> Result<Posed, ParamsError> {
        BodyModel::pose(self, params)
    }
    fn vertex_jacobian(
        &self,
        params: &BodyParams,
        vertices: Option<&[u32]>,
    ) -> Result<PointsJacobian, ParamsError> {
        BodyModel::vertex_jacobian(self, params, vertices)
    }
}
