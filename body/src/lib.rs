//! The parametric body model of Troupe: Anny (Apache-2.0 code, CC0 MakeHuman assets), exported
//! by `tools/export_body_model.py` to `models/body/*.safetensors`.
//!
//! * [`BodyModel::load`] reads a model file, with errors naming the file and the problem.
//! * [`BodyModel::rest`] evaluates a shape (6 phenotypes) to rest vertices and joints.
//! * [`BodyModel::pose`] gives posed vertices, joints and the 23 keypoints for [`BodyParams`]
//!   (global rotation, 23 body bones, shape, translation).
//! * [`BodyModel::keypoint_jacobian`] and [`BodyModel::vertex_jacobian`] give analytic
//!   Jacobians with respect to all parameters, in the order of [`BodyParams::to_vector`].
//! * [`BodyModel::regions`] gives the 75 contact regions (names, faces, vertices, mirror).
//! * [`prior::PosePrior`] is the Gaussian-mixture pose prior (`models/prior/`).
//! * [`smpl::SmplModel`] loads a user's own SMPL `.npz` behind the same [`ParametricBody`]
//!   trait.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use troupe_body::BodyModel;
//! let model = BodyModel::load("models/body/anny_notoes.safetensors")?;
//! let mut params = model.neutral_params();
//! params.body_pose[0] = [0.0, 0.3, 0.0];
//! let posed = model.pose(&params)?;
//! let fit = model.keypoint_jacobian(&params)?;
//! assert_eq!(fit.jacobian.cols, model.parameter_count());
//! # let _ = posed;
//! # Ok(())
//! # }
//! ```
//! See `docs/body.md` for the parameterisation and the keypoint correspondences.

mod error;
mod file;
mod keypoints;
mod linalg;
mod model;
pub mod prior;
pub mod rotation;
pub mod smpl;
mod traits;

pub use error::{LoadError, ParamsError};
pub use keypoints::{BLAZEPOSE_FROM_ANNY, COCO17_FROM_ANNY};
pub use model::{
    BodyModel, BodyParams, Jacobian, PointsJacobian, Posed, Region, RestBody, Rig, FORMAT_VERSION,
    SHAPE_COUNT,
};
pub use prior::PosePrior;
pub use traits::ParametricBody;
