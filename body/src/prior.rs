//! The pose prior: a Gaussian mixture over the 69 body-pose numbers (the paper's L_gmm, SMPLify's
//! mixture), fitted on retargeted CMU motion capture by `tools/fit_pose_prior.py` and shipped as
//! `models/prior/pose_gmm.safetensors`. See `docs/prior.md`.
//!
//! The pose vector `x` is `BodyParams::body_pose` flattened: 3 axis-angle numbers (radians) per
//! bone of [`BodyModel::body_bones`], in that order; the global rotation is not part of it.
//! The energy is SMPLify's max-mixture negative log-likelihood with a constant offset:
//!
//! ```text
//! E(x) = min_k  0.5 |U_k^T (x - mu_k)|^2 + c_k
//! c_k  = -log w_k - 0.5 log det P_k  -  min_j (-log w_j - 0.5 log det P_j)
//! ```
//! with `P_k = U_k U_k^T` the precision of component k, `w_k` its weight: `E(x) = -log(w_k
//! N(x; mu_k, P_k^-1)) - 0.5 d log(2 pi)` minus the smallest such constant, so that `E >= 0` and
//! the mean of the best component scores exactly 0.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use troupe_body::{prior::PosePrior, BodyModel};
//! let model = BodyModel::load("models/body/anny_notoes_collapse10pc.safetensors")?;
//! let prior = PosePrior::load("models/prior/pose_gmm.safetensors")?;
//! prior.check_bones(&model)?;
//! let pose = vec![0.0; prior.dim()];
//! let (energy, gradient) = prior.energy(&pose);
//! let (r, jacobian) = prior.residuals(&pose); // 0.5 |r|^2 = energy - c_k
//! # let _ = (energy, gradient, r, jacobian);
//! # Ok(())
//! # }
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::DMatrix;
use safetensors::{Dtype, SafeTensors};

use crate::error::ParamsError;
use crate::BodyModel;

/// The `format` metadata entry of a pose prior file.
pub const PRIOR_FORMAT: &str = "troupe-pose-gmm";
/// The file format version this build reads.
pub const PRIOR_FORMAT_VERSION: u32 = 1;

/// The fix for a damaged or outdated prior file.
pub const REFIT_HINT: &str =
    "restore models/prior/pose_gmm.safetensors from the repository or re-fit it (docs/prior.md)";

/// Loading a pose prior file failed, or the prior does not fit a body model.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read (missing, unreadable).
    #[error("cannot read pose prior file {path}: {source}; the shipped prior is models/prior/pose_gmm.safetensors")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid safetensors file (for example truncated).
    #[error("pose prior file {path} is corrupt or truncated ({reason}); {REFIT_HINT}")]
    Corrupt { path: PathBuf, reason: String },
    /// The file is a safetensors file of another kind.
    #[error(
        "{path} is not a Troupe pose prior file (format {found:?}, expected \"{PRIOR_FORMAT}\")"
    )]
    WrongFormat {
        path: PathBuf,
        found: Option<String>,
    },
    /// The file was written for another format version.
    #[error("pose prior file {path} has format version {found}, this build reads version {expected}; {REFIT_HINT}")]
    WrongVersion {
        path: PathBuf,
        found: String,
        expected: u32,
    },
    /// A tensor or metadata entry is missing, of the wrong type or shape, or not usable.
    #[error("pose prior file {path}: {what}; {REFIT_HINT}")]
    Invalid { path: PathBuf, what: String },
    /// The prior's bones are not the body model's fitted bones.
    #[error("pose prior file {path} was fitted for other bones than body model {model}: {what}; use the prior fitted for this rig (docs/prior.md)")]
    BoneMismatch {
        path: PathBuf,
        model: PathBuf,
        what: String,
    },
}

/// The Gaussian-mixture pose prior.
#[derive(Debug, Clone)]
pub struct PosePrior {
    path: PathBuf,
    bones: Vec<String>,
    dim: usize,
    weights: Vec<f64>,
    /// `K x dim`.
    means: Vec<f64>,
    /// `K x dim x dim`, row-major `U_k` with `P_k = U_k U_k^T`.
    chol: Vec<f64>,
    /// `c_k` of the energy.
    offsets: Vec<f64>,
    metadata: HashMap<String, String>,
}

fn read_f32(
    path: &Path,
    tensors: &SafeTensors<'_>,
    name: &str,
    shape: &[usize],
) -> Result<Vec<f64>, LoadError> {
    let invalid = |what: String| LoadError::Invalid {
        path: path.to_path_buf(),
        what,
    };
    let view = tensors
        .tensor(name)
        .map_err(|_| invalid(format!("tensor {name:?} is missing")))?;
    if view.dtype() != Dtype::F32 {
        return Err(invalid(format!(
            "tensor {name:?} has type {:?}, expected F32",
            view.dtype()
        )));
    }
    if view.shape() != shape {
        return Err(invalid(format!(
            "tensor {name:?} has shape {:?}, expected {shape:?}",
            view.shape()
        )));
    }
    let values: Vec<f64> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
        .collect();
    if values.iter().any(|v| !v.is_finite()) {
        return Err(invalid(format!(
            "tensor {name:?} contains a non-finite value"
        )));
    }
    Ok(values)
}

impl PosePrior {
    /// Loads a pose prior file (`models/prior/pose_gmm.safetensors`). Errors name the file and
    /// the problem (missing, truncated, wrong format or version, bad tensors).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let buffer = std::fs::read(path).map_err(|source| LoadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, &buffer)
    }

    /// Reads a prior from the bytes of a file; `path` names it in errors.
    pub fn from_bytes(path: &Path, buffer: &[u8]) -> Result<Self, LoadError> {
        let corrupt = |e: safetensors::SafeTensorError| LoadError::Corrupt {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let invalid = |what: String| LoadError::Invalid {
            path: path.to_path_buf(),
            what,
        };
        let (_, header) = SafeTensors::read_metadata(buffer).map_err(corrupt)?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let tensors = SafeTensors::deserialize(buffer).map_err(corrupt)?;
        let format = metadata.get("format").cloned();
        if format.as_deref() != Some(PRIOR_FORMAT) {
            return Err(LoadError::WrongFormat {
                path: path.to_path_buf(),
                found: format,
            });
        }
        let version = metadata
            .get("format_version")
            .cloned()
            .unwrap_or_else(|| "(none)".into());
        if version != PRIOR_FORMAT_VERSION.to_string() {
            return Err(LoadError::WrongVersion {
                path: path.to_path_buf(),
                found: version,
                expected: PRIOR_FORMAT_VERSION,
            });
        }
        let bones: Vec<String> = metadata
            .get("bones")
            .ok_or_else(|| invalid("metadata entry \"bones\" is missing".into()))
            .and_then(|b| {
                serde_json::from_str(b).map_err(|e| {
                    invalid(format!(
                        "metadata entry \"bones\" is not a list of names: {e}"
                    ))
                })
            })?;
        if bones.is_empty() {
            return Err(invalid("metadata entry \"bones\" is empty".into()));
        }
        let dim = 3 * bones.len();
        let k = tensors
            .tensor("weights")
            .map_err(|_| invalid("tensor \"weights\" is missing".into()))?
            .shape()
            .first()
            .copied()
            .unwrap_or(0);
        if k == 0 {
            return Err(invalid("tensor \"weights\" has no component".into()));
        }
        let weights = read_f32(path, &tensors, "weights", &[k])?;
        let means = read_f32(path, &tensors, "means", &[k, dim])?;
        let chol = read_f32(path, &tensors, "precision_cholesky", &[k, dim, dim])?;
        if weights.iter().any(|&w| w <= 0.0) {
            return Err(invalid("a component weight is not positive".into()));
        }
        let total: f64 = weights.iter().sum();
        if (total - 1.0).abs() > 1e-3 {
            return Err(invalid(format!("the weights sum to {total}, not 1")));
        }
        // c_k = -log w_k - 0.5 log det P_k, log det P_k = 2 log |det U_k|.
        let mut raw = Vec::with_capacity(k);
        for c in 0..k {
            let u = DMatrix::from_row_slice(dim, dim, &chol[c * dim * dim..(c + 1) * dim * dim]);
            let lu = u.lu();
            let upper = lu.u();
            let log_det_u: f64 = (0..dim).map(|i| upper[(i, i)].abs().ln()).sum();
            if !log_det_u.is_finite() {
                return Err(invalid(format!(
                    "the precision of component {c} is singular"
                )));
            }
            raw.push(-weights[c].ln() - log_det_u);
        }
        let best = raw.iter().cloned().fold(f64::INFINITY, f64::min);
        let offsets = raw.iter().map(|r| r - best).collect();
        Ok(Self {
            path: path.to_path_buf(),
            bones,
            dim,
            weights,
            means,
            chol,
            offsets,
            metadata,
        })
    }

    /// Checks that the prior's bones are the body model's fitted bones, in the same order.
    pub fn check_bones(&self, model: &BodyModel) -> Result<(), LoadError> {
        let names: Vec<&str> = model
            .body_bones()
            .iter()
            .map(|&b| model.bone_names()[b].as_str())
            .collect();
        let mismatch = |what: String| LoadError::BoneMismatch {
            path: self.path.clone(),
            model: model.path().to_path_buf(),
            what,
        };
        if names.len() != self.bones.len() {
            return Err(mismatch(format!(
                "the prior has {} bones, the model fits {}",
                self.bones.len(),
                names.len()
            )));
        }
        for (i, (a, b)) in self.bones.iter().zip(&names).enumerate() {
            if a != b {
                return Err(mismatch(format!(
                    "bone {i} is {a:?} in the prior and {b:?} in the model"
                )));
            }
        }
        Ok(())
    }

    /// The bones of the pose vector, in order (`BodyModel::body_bones` names).
    pub fn bone_names(&self) -> &[String] {
        &self.bones
    }

    /// Length of the pose vector: 3 x bones (69), the `body_pose` part of `BodyParams` flattened.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of mixture components.
    pub fn components(&self) -> usize {
        self.weights.len()
    }

    /// The file the prior was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A metadata entry of the file (`fitted_on`, `fit`, `report`, `command`,
    /// `acknowledgement`, `terms`, ...).
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata.get(key).map(String::as_str)
    }

    /// Component weights `w_k`.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Mean of component k (`dim` values), or None when k is out of range.
    pub fn mean(&self, k: usize) -> Option<&[f64]> {
        self.means.get(k * self.dim..(k + 1) * self.dim)
    }

    /// `y = U_k^T (x - mu_k)` and `0.5 |y|^2 + c_k`.
    fn whitened(&self, k: usize, pose: &[f64]) -> (Vec<f64>, f64) {
        let d = self.dim;
        let mu = &self.means[k * d..(k + 1) * d];
        let u = &self.chol[k * d * d..(k + 1) * d * d];
        let mut y = vec![0.0; d];
        for j in 0..d {
            let dx = pose[j] - mu[j];
            let row = &u[j * d..(j + 1) * d];
            for (yi, &uji) in y.iter_mut().zip(row) {
                *yi += uji * dx;
            }
        }
        let e = 0.5 * y.iter().map(|v| v * v).sum::<f64>() + self.offsets[k];
        (y, e)
    }

    fn check(&self, pose: &[f64]) -> Result<(), ParamsError> {
        if pose.len() != self.dim {
            return Err(ParamsError::Count {
                what: "pose prior input",
                expected: self.dim,
                found: pose.len(),
            });
        }
        if pose.iter().any(|v| !v.is_finite()) {
            return Err(ParamsError::NotFinite {
                what: "pose prior input",
            });
        }
        Ok(())
    }

    /// The component that minimises the energy at `pose`, with its `y` and energy.
    fn best(&self, pose: &[f64]) -> (usize, Vec<f64>, f64) {
        let mut best = (0, Vec::new(), f64::INFINITY);
        for k in 0..self.weights.len() {
            let (y, e) = self.whitened(k, pose);
            if e < best.2 {
                best = (k, y, e);
            }
        }
        best
    }

    /// The component that minimises the energy at `pose`.
    pub fn best_component(&self, pose: &[f64]) -> Result<usize, ParamsError> {
        self.check(pose)?;
        Ok(self.best(pose).0)
    }

    /// Like [`PosePrior::energy`], with an error for a pose of the wrong length or with a
    /// non-finite value.
    pub fn try_energy(&self, pose: &[f64]) -> Result<(f64, Vec<f64>), ParamsError> {
        self.check(pose)?;
        let (k, y, e) = self.best(pose);
        // dE/dx = U_k y = P_k (x - mu_k).
        let d = self.dim;
        let u = &self.chol[k * d * d..(k + 1) * d * d];
        let gradient = (0..d)
            .map(|j| {
                u[j * d..(j + 1) * d]
                    .iter()
                    .zip(&y)
                    .map(|(a, b)| a * b)
                    .sum()
            })
            .collect();
        Ok((e, gradient))
    }

    /// SMPLify-style energy `E(x) = min_k 0.5 (x - mu_k)^T P_k (x - mu_k) + c_k` (module
    /// documentation: `c_k = -log w_k - 0.5 log det P_k` less its smallest value, so `E >= 0`
    /// and the best component's mean scores 0) and its gradient `P_k (x - mu_k)` for the
    /// minimising k. `pose` is `BodyParams::body_pose` flattened (radians; rotation vectors are
    /// expected with norm at most pi, as the mocap was). A pose of the wrong length or with a
    /// non-finite value gives a NaN energy and gradient ([`PosePrior::try_energy`] says why).
    pub fn energy(&self, pose: &[f64]) -> (f64, Vec<f64>) {
        self.try_energy(pose)
            .unwrap_or_else(|_| (f64::NAN, vec![f64::NAN; self.dim]))
    }

    /// Like [`PosePrior::residuals`], with an error for a pose of the wrong length or with a
    /// non-finite value.
    pub fn try_residuals(&self, pose: &[f64]) -> Result<(Vec<f64>, Vec<f64>), ParamsError> {
        self.check(pose)?;
        let (k, y, _) = self.best(pose);
        let d = self.dim;
        let u = &self.chol[k * d * d..(k + 1) * d * d];
        // r = U_k^T (x - mu_k): dr_i/dx_j = U_k[j][i].
        let mut jacobian = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                jacobian[i * d + j] = u[j * d + i];
            }
        }
        Ok((y, jacobian))
    }

    /// Residual form for Gauss-Newton: `r = U_k^T (x - mu_k)` (dim values) and its Jacobian
    /// `dr/dx = U_k^T` (dim x dim, row-major) for the component k that minimises the energy at
    /// `pose`, so that `0.5 |r|^2 = energy(pose) - c_k`. Bad input gives NaN values
    /// ([`PosePrior::try_residuals`] says why).
    pub fn residuals(&self, pose: &[f64]) -> (Vec<f64>, Vec<f64>) {
        self.try_residuals(pose).unwrap_or_else(|_| {
            (
                vec![f64::NAN; self.dim],
                vec![f64::NAN; self.dim * self.dim],
            )
        })
    }

    /// The constant `c_k` of component k in the energy (0 for the best component).
    pub fn offset(&self, k: usize) -> Option<f64> {
        self.offsets.get(k).copied()
    }
}

/// A knee or elbow as a hinge: the mixture is symmetric about its means, so it scores a knee or
/// elbow bent backwards only moderately worse than the same pose (`docs/prior.md`); SMPLify adds
/// a separate term for that (E_alpha). [`Hinge::hyperextension`] gives one in residual form.
#[derive(Debug, Clone, PartialEq)]
pub struct Hinge {
    /// The bone (`lowerleg01.L`, ...).
    pub bone: String,
    /// First of its 3 numbers in the pose vector.
    pub index: usize,
    /// Flexion axis (unit, in the bone's rotation axes: world-aligned at the reference pose).
    pub axis: [f64; 3],
    /// Flexion (radians about `axis`) at which the limb is straight: minus the limb's bend at the
    /// reference pose.
    pub straight: f64,
}

impl Hinge {
    /// The knees and elbows of a body model, from its reference pose at the neutral shape: knees
    /// flex about +X; elbows about the upper arm's direction crossed with the front (-Y).
    pub fn of_model(model: &BodyModel) -> Result<Vec<Hinge>, ParamsError> {
        let posed = model.pose(&model.neutral_params())?;
        let names = model.bone_names();
        let find = |n: &str| names.iter().position(|b| b == n);
        let mut out = Vec::new();
        for (slot, &b) in model.body_bones().iter().enumerate() {
            let name = &names[b];
            let side = &name[name.len().saturating_sub(2)..];
            let (upper, lower, end) = if name.starts_with("lowerleg01") {
                ("upperleg01", "lowerleg01", "foot")
            } else if name.starts_with("lowerarm01") {
                ("upperarm01", "lowerarm01", "wrist")
            } else {
                continue;
            };
            let (Some(a), Some(m), Some(e)) = (
                find(&format!("{upper}{side}")),
                find(&format!("{lower}{side}")),
                find(&format!("{end}{side}")),
            ) else {
                continue;
            };
            let p = |i: usize| nalgebra::Vector3::from(posed.joints[i]);
            let u = p(m) - p(a);
            let v = p(e) - p(m);
            let axis = if upper == "upperleg01" {
                Some(nalgebra::Vector3::x())
            } else {
                u.try_normalize(0.0)
                    .and_then(|u| u.cross(&-nalgebra::Vector3::y()).try_normalize(0.0))
            };
            // a limb of zero length, or along the hinge axis, has no bend to measure
            let Some(axis) = axis else { continue };
            let (Some(uu), Some(vv)) = (
                (u - axis * axis.dot(&u)).try_normalize(0.0),
                (v - axis * axis.dot(&v)).try_normalize(0.0),
            ) else {
                continue;
            };
            let bend = axis.dot(&uu.cross(&vv)).atan2(uu.dot(&vv));
            out.push(Hinge {
                bone: name.clone(),
                index: 3 * slot,
                axis: [axis.x, axis.y, axis.z],
                straight: -bend,
            });
        }
        Ok(out)
    }

    /// How far (radians) the hinge is bent backwards beyond straight at `pose`, 0 when not, and
    /// the derivative of that with respect to the hinge's 3 pose numbers (`index..index + 3`):
    /// a residual for Gauss-Newton (`0.5 r^2` is SMPLify's E_alpha made quadratic). A pose too
    /// short for the hinge gives 0.
    pub fn hyperextension(&self, pose: &[f64]) -> (f64, [f64; 3]) {
        let Some(t) = pose.get(self.index..self.index + 3) else {
            return (0.0, [0.0; 3]);
        };
        let flexion: f64 = (0..3).map(|k| self.axis[k] * t[k]).sum();
        let r = self.straight - flexion;
        if r > 0.0 {
            (r, [-self.axis[0], -self.axis[1], -self.axis[2]])
        } else {
            (0.0, [0.0; 3])
        }
    }
}
