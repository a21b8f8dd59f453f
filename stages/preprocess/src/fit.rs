//! Body initialisation of one person: inverse kinematics on BlazePose's metric world landmarks, a
//! weak-perspective camera by linear least squares (paper eq. 1) that places the body in the camera
//! frame, then a Levenberg-Marquardt fit of the projected keypoints to MoveNet's 2D keypoints, weighted
//! by their scores and pulled towards the inverse kinematics' pose and shape.
//!
//! Everything happens in the camera frame (OpenCV axes: x right, y down, z forward): the body's global
//! rotation carries the rotation from the body's axes (Z up, -Y front) to the camera's.

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use troupe_body::prior::PosePrior;
use troupe_body::{BodyModel, BodyParams, ParamsError, BLAZEPOSE_FROM_ANNY, SHAPE_COUNT};
use troupe_geometry::raster::{render, RenderOptions};
use troupe_schemas::PinholeCamera;

use crate::silhouette::Silhouette;

/// Index of the phenotype `height` among Anny's 6.
const HEIGHT_PHENOTYPE: usize = 4;
/// Prior weights of the inverse kinematics (residuals in metres).
const IK_POSE_PRIOR: f64 = 0.01;
const IK_SHAPE_PRIOR: f64 = 0.05;
/// The height prior: the `height` phenotype is pulled towards 0.5 harder than the others.
const IK_HEIGHT_PRIOR: f64 = 0.3;
/// Index of the phenotype `gender` (0 male, 1 female), kept near 0.5 unless the evidence is strong.
const GENDER_PHENOTYPE: usize = 0;
const IK_GENDER_PRIOR: f64 = 0.2;
/// Index of the phenotype `age` (0.5: a young adult); kept near adult age, which sets the body's size.
const AGE_PHENOTYPE: usize = 1;
const IK_AGE_PRIOR: f64 = 0.3;
/// Target of the age prior: an adult (Anny's standing height stops growing at about 0.65).
const ADULT_AGE: f64 = 0.65;
/// Weight of the upright prior of the inverse kinematics: the body's up axis along the camera's -y
/// (people stand on the ground of a roughly level camera); residual in metres per unit of tilt.
const IK_UPRIGHT_PRIOR: f64 = 0.3;
/// The same in the 2D fit (residual units: 1 % of the box height per unit of tilt).
const FIT_UPRIGHT_PRIOR: f64 = 10.0;
/// Weight of the 2D fit's pull of the shape towards its prior (units: 1 % of the box height per unit
/// of phenotype): 2D keypoints cannot tell a taller person further away from a shorter one nearer,
/// so the size stays what the inverse kinematics or the scene gave.
const FIT_SHAPE_PRIOR: f64 = 100.0;
/// Up of a level camera, in its frame (OpenCV axes: y down).
const CAMERA_UP: Vector3<f64> = Vector3::new(0.0, -1.0, 0.0);
/// Weight of BlazePose's hips, whose convention differs from COCO's by a few centimetres.
const BLAZEPOSE_HIP_WEIGHT: f64 = 0.3;
/// Weight of a BlazePose 2D landmark in the 2D fit relative to a MoveNet keypoint of the same score.
const BLAZEPOSE_2D_WEIGHT: f64 = 0.5;
/// Every this many vertices of the fitted body are projected for the silhouette terms.
const SILHOUETTE_VERTEX_STRIDE: usize = 3;
/// An outline point farther than this share of the box height from the body is left out (a mask
/// error, or a part of someone not found).
const SILHOUETTE_OUTLINE_CAP: f64 = 0.15;
/// Weight of holding the stature while the silhouette changes the shape: residual per 1 % of it.
const SILHOUETTE_STATURE: f64 = 10.0;
/// The phenotypes the silhouette may change (the girth): gender, muscle, weight, proportions.
pub const GIRTH_PHENOTYPES: [usize; 4] = [0, 2, 3, 5];

/// How the fit runs.
#[derive(Debug, Clone, Copy)]
pub struct FitOptions {
    pub ik_iterations: usize,
    pub fit_iterations: usize,
    pub min_keypoint_score: f32,
    pub min_landmark_visibility: f32,
    /// Weight of the 2D fit's pull towards the inverse kinematics' pose and shape.
    pub prior_weight: f64,
    /// Target of the inverse kinematics' height prior (Anny's `height` phenotype, 0-1).
    pub prior_height: f64,
    /// Target of the inverse kinematics' age prior (Anny's `age` phenotype; 2/3 is a young adult).
    pub prior_age: f64,
    /// Weights of the pose prior (the Gaussian mixture of [`Fitter::with_pose_prior`]) in the
    /// inverse kinematics and in the 2D fit; 0 leaves it out.
    pub ik_pose_prior_weight: f64,
    pub fit_pose_prior_weight: f64,
    /// Weight of the silhouette terms in the fit in the scene ([`crate::silhouette`]; 1: as much as
    /// 17 keypoints); 0 leaves them out.
    pub silhouette_weight: f64,
    /// With the silhouette: the pull of the phenotypes that set the body's girth (gender, muscle,
    /// weight, proportions) towards the inverse kinematics' (units as [`FIT_SHAPE_PRIOR`]); the
    /// stature stays the scene's.
    pub silhouette_shape_prior: f64,
    /// Scale (% of the box height) of the Geman-McClure robust cost on the 2D keypoints of both 2D
    /// fits (as SMPLify's): a keypoint this far off counts half as much as in least squares, one much
    /// farther (another person's, in an overlap) hardly at all; 0: least squares.
    pub keypoint_robust_sigma: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            ik_iterations: 15,
            fit_iterations: 15,
            min_keypoint_score: 0.3,
            min_landmark_visibility: 0.8,
            prior_weight: 1.0,
            prior_height: 0.5,
            prior_age: ADULT_AGE,
            ik_pose_prior_weight: 0.0,
            fit_pose_prior_weight: 0.0,
            silhouette_weight: 0.0,
            silhouette_shape_prior: FIT_SHAPE_PRIOR,
            keypoint_robust_sigma: 0.0,
        }
    }
}

/// The evidence about one person.
#[derive(Debug, Clone)]
pub struct PersonObservation {
    /// MoveNet's 17 COCO keypoints: pixels and score.
    pub keypoints_2d: [[f32; 3]; 17],
    /// BlazePose's 33 world landmarks (metres, hip-centred, camera-aligned axes) and visibility.
    pub landmarks_3d: [[f32; 4]; 33],
    /// BlazePose's 33 landmarks in image pixels with visibility (0 outside the image): 2D evidence
    /// where MoveNet's keypoint is below the score threshold, and for the feet.
    pub landmarks_2d: [[f32; 3]; 33],
    /// Box height in pixels (the scale of the 2D residuals).
    pub box_height: f32,
}

/// The fitted body of one person.
#[derive(Debug, Clone)]
pub struct BodyFit {
    /// Final parameters, in the camera frame.
    pub params: BodyParams,
    /// Inverse kinematics' result (before the camera; hip-centred).
    pub ik_params: BodyParams,
    /// Weak-perspective camera (s, tx, ty): pixel = s (X - T)_xy + (tx, ty) for a keypoint X of the
    /// final body and its root joint T.
    pub weak_camera: [f32; 3],
    /// Root joint position T3D in the camera frame, metres.
    pub root: [f64; 3],
    /// Standing height of the fitted shape, metres.
    pub height_m: f64,
    /// Projected 17 COCO keypoints of the final body, pixels.
    pub projected: [[f64; 2]; 17],
    /// Median pixel distance between `projected` and the used 2D keypoints (NaN without any).
    pub median_error_px: f64,
    /// Number of 2D keypoints used.
    pub used_keypoints: usize,
    /// The inverse kinematics' own shape (the 6 phenotypes), before a track's shape replaced its
    /// girth ([`TrackPrior::girth`]): what this frame alone says of the person's shape.
    pub free_shape: Vec<f64>,
}

/// What a person's track knows before the fit (`crate::track`).
#[derive(Debug, Clone, Default)]
pub struct TrackPrior {
    /// The track's girth phenotypes (gender, muscle, weight, proportions: [`GIRTH_PHENOTYPES`]'
    /// order): the body's girth is this instead of the inverse kinematics'.
    pub girth: Option<[f64; 4]>,
    /// The inverse kinematics' result of the track's previous frame: the inverse kinematics starts
    /// from its body pose and shape (its global rotation still from this frame's torso).
    pub warm_start: Option<BodyParams>,
}

/// Constants of the body model the fit needs, measured once.
#[derive(Debug, Clone)]
pub struct Fitter {
    /// Rotation taking the neutral body's frame (left, back, up) to the model's world axes.
    neutral_frame: Matrix3<f64>,
    /// The root joint from the translation parameter ([`BodyModel::root_from_translation`]).
    root_from_translation: Matrix3<f64>,
    /// The pose prior over the body pose, when the fits use one.
    pose_prior: Option<PosePrior>,
    /// The vertices whose projections the silhouette terms compare with the mask.
    silhouette_vertices: Vec<u32>,
}

fn v3(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// (left, back, up) of a body from its hips and shoulders (columns), orthonormal, right-handed.
fn body_frame(
    l_hip: Vector3<f64>,
    r_hip: Vector3<f64>,
    l_sho: Vector3<f64>,
    r_sho: Vector3<f64>,
) -> Option<Matrix3<f64>> {
    let left = ((l_hip - r_hip) + (l_sho - r_sho)).try_normalize(1e-9)?;
    let up = (0.5 * (l_sho + r_sho) - 0.5 * (l_hip + r_hip)).try_normalize(1e-9)?;
    let up = (up - left * left.dot(&up)).try_normalize(1e-9)?;
    let back = up.cross(&left);
    Some(Matrix3::from_columns(&[left, back, up]))
}

fn rotation_vector(m: &Matrix3<f64>) -> [f64; 3] {
    let r = Rotation3::from_matrix(m).scaled_axis();
    [r.x, r.y, r.z]
}

/// A diagonal prior: cost `sum_i (w_i (x_i - t_i))^2`.
struct DiagonalPrior {
    weights: Vec<f64>,
    targets: Vec<f64>,
}

impl DiagonalPrior {
    fn cost(&self, x: &[f64]) -> f64 {
        x.iter()
            .zip(&self.weights)
            .zip(&self.targets)
            .map(|((x, w), t)| (w * (x - t)).powi(2))
            .sum()
    }
}

/// Solves `min |r(x)|^2 + prior(x)` by Levenberg-Marquardt; `eval` returns the residuals and their
/// Jacobian (row-major, `r.len() x x.len()`); `project` maps a step's result back into the feasible set.
fn levenberg_marquardt(
    mut x: Vec<f64>,
    iterations: usize,
    prior: &DiagonalPrior,
    mut eval: impl FnMut(&[f64]) -> Result<(Vec<f64>, Vec<f64>), ParamsError>,
    project: impl Fn(&mut [f64]),
) -> Result<Vec<f64>, ParamsError> {
    let n = x.len();
    let mut count = 0usize;
    let mut eval = |x: &[f64]| {
        count += 1;
        eval(x)
    };
    let (mut r, mut j) = eval(&x)?;
    let mut cost: f64 = r.iter().map(|v| v * v).sum::<f64>() + prior.cost(&x);
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        let jm = DMatrix::from_row_slice(r.len(), n, &j);
        let mut a = jm.tr_mul(&jm);
        let mut g = jm.tr_mul(&DVector::from_column_slice(&r));
        for i in 0..n {
            let w2 = prior.weights[i] * prior.weights[i];
            a[(i, i)] += w2;
            g[i] += w2 * (x[i] - prior.targets[i]);
        }
        let mut accepted = false;
        for _ in 0..6 {
            let mut m = a.clone();
            for i in 0..n {
                m[(i, i)] += lambda * (a[(i, i)] + 1e-6);
            }
            let Some(chol) = m.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = chol.solve(&(-&g));
            let mut trial: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            project(&mut trial);
            let (tr, tj) = eval(&trial)?;
            let tcost: f64 = tr.iter().map(|v| v * v).sum::<f64>() + prior.cost(&trial);
            if tcost < cost {
                x = trial;
                r = tr;
                j = tj;
                let gain = cost - tcost;
                cost = tcost;
                lambda = (lambda / 3.0).max(1e-7);
                accepted = true;
                if gain < 1e-6 * cost.max(1e-12) {
                    EVALUATIONS.fetch_add(count, std::sync::atomic::Ordering::Relaxed);
                    return Ok(x);
                }
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            break;
        }
    }
    EVALUATIONS.fetch_add(count, std::sync::atomic::Ordering::Relaxed);
    Ok(x)
}

/// Residual evaluations (each one keypoint Jacobian) of every fit so far, for benchmarks.
pub static EVALUATIONS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

fn clamp_shape(x: &mut [f64], shape_column: usize) {
    for v in &mut x[shape_column..shape_column + SHAPE_COUNT] {
        *v = v.clamp(0.0, 1.0);
    }
}

impl Fitter {
    /// Measures the neutral body's frame and how the translation moves the root joint.
    pub fn new(model: &BodyModel) -> Result<Self, ParamsError> {
        let neutral = model.neutral_params();
        let kp = model.keypoints(&neutral)?;
        let neutral_frame = body_frame(v3(kp[11]), v3(kp[12]), v3(kp[5]), v3(kp[6]))
            .unwrap_or_else(Matrix3::identity);
        let root_from_translation = model.root_from_translation();
        Ok(Self {
            neutral_frame,
            root_from_translation,
            pose_prior: None,
            silhouette_vertices: (0..model.vertex_count() as u32)
                .step_by(SILHOUETTE_VERTEX_STRIDE)
                .collect(),
        })
    }

    /// The fits with a pose prior (checked against the model's bones).
    pub fn with_pose_prior(mut self, prior: PosePrior) -> Self {
        self.pose_prior = Some(prior);
        self
    }

    /// Rows `w r` of the pose prior's residuals at the body pose `x[3..shape_column]`.
    fn push_pose_prior(
        &self,
        r: &mut Vec<f64>,
        j: &mut Vec<f64>,
        x: &[f64],
        cols: usize,
        sc: usize,
        w: f64,
    ) {
        let Some(prior) = self.pose_prior.as_ref().filter(|_| w > 0.0) else {
            return;
        };
        let (pr, pj) = prior.residuals(&x[3..sc]);
        let d = pr.len();
        for (i, v) in pr.iter().enumerate() {
            r.push(w * v);
            let start = j.len();
            j.resize(start + cols, 0.0);
            for c in 0..d {
                j[start + 3 + c] = w * pj[i * d + c];
            }
        }
    }

    /// Rows of the silhouette terms ([`crate::silhouette`]) at `bp`: the projected vertices that
    /// fall where the person cannot be seen, and the mask's outline points not covered by the body.
    /// Each term together weighs `options.silhouette_weight` times 17 keypoints' worth.
    #[allow(clippy::too_many_arguments)]
    fn push_silhouette(
        &self,
        r: &mut Vec<f64>,
        j: &mut Vec<f64>,
        model: &BodyModel,
        bp: &BodyParams,
        camera: &PinholeCamera,
        sil: &Silhouette,
        options: &FitOptions,
        scale: f64,
        obs: &PersonObservation,
    ) -> Result<(), ParamsError> {
        let vj = model.vertex_jacobian(bp, Some(&self.silhouette_vertices))?;
        let cols = model.parameter_count();
        let n = vj.points.len();
        // projections and their Jacobians (rows u, v per vertex)
        let mut duv = vec![0.0; 2 * n * cols];
        let uv: Vec<[f64; 2]> = vj
            .points
            .iter()
            .zip(duv.chunks_mut(2 * cols))
            .enumerate()
            .map(|(i, (p, rows))| project(camera, p, vj.jacobian.point(i), rows))
            .collect();
        let w = options.silhouette_weight / scale;
        let wa = w * (17.0 / n.max(1) as f64).sqrt();
        for (i, &[u, v]) in uv.iter().enumerate() {
            let (d, g) = sil.outside_distance(u, v);
            if d <= 0.0 {
                continue;
            }
            r.push(wa * d);
            let (ju, jv) = (
                &duv[2 * i * cols..(2 * i + 1) * cols],
                &duv[(2 * i + 1) * cols..(2 * i + 2) * cols],
            );
            j.extend((0..cols).map(|c| wa * (g[0] * ju[c] + g[1] * jv[c])));
        }
        // the outline points the body's projection leaves uncovered (one-sided: a point-to-vertex
        // distance would also pull at points already covered, and inflate the body)
        let posed = model.pose(bp)?.vertices;
        let mesh = crate::render::labelled_mesh(model, &posed);
        let covered: Vec<bool> = match render(
            &sil.grid_camera(camera),
            &nalgebra::Isometry3::identity(),
            &[&mesh],
            &RenderOptions::default(),
        ) {
            Ok(rendering) => rendering.instance.iter().map(|&i| i != 0).collect(),
            // a body the grid cannot show (behind the camera): every point uncovered
            Err(_) => Vec::new(),
        };
        let wb = w * (17.0 / sil.outline().len().max(1) as f64).sqrt();
        let cap = SILHOUETTE_OUTLINE_CAP * obs.box_height as f64;
        for b in sil.uncovered_outline(&covered) {
            let Some((i, d2)) = uv
                .iter()
                .map(|p| (p[0] - b[0]).powi(2) + (p[1] - b[1]).powi(2))
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
            else {
                continue;
            };
            if d2 > cap * cap {
                continue;
            }
            for row in 0..2 {
                r.push(wb * (uv[i][row] - b[row]));
                j.extend(
                    duv[(2 * i + row) * cols..(2 * i + row + 1) * cols]
                        .iter()
                        .map(|v| wb * v),
                );
            }
        }
        Ok(())
    }

    /// Root joint of `params` (bone 0's head) in the frame the parameters live in.
    pub fn root(&self, params: &BodyParams) -> [f64; 3] {
        let t = self.root_from_translation * v3(params.translation);
        [t.x, t.y, t.z]
    }

    /// Moves the body rigidly by `delta` (changes only the translation).
    fn shift(&self, params: &mut BodyParams, delta: Vector3<f64>) {
        // a rotation: its inverse is its transpose
        let dt = self.root_from_translation.transpose() * delta;
        for d in 0..3 {
            params.translation[d] += dt[d];
        }
    }

    /// Inverse kinematics: the pose and shape whose keypoints best match BlazePose's world landmarks.
    pub fn inverse_kinematics(
        &self,
        model: &BodyModel,
        obs: &PersonObservation,
        options: &FitOptions,
    ) -> Result<BodyParams, ParamsError> {
        self.inverse_kinematics_from(model, obs, options, None)
    }

    /// [`Self::inverse_kinematics`] started from `start`'s body pose and shape (a warm start)
    /// instead of the neutral body's.
    pub fn inverse_kinematics_from(
        &self,
        model: &BodyModel,
        obs: &PersonObservation,
        options: &FitOptions,
        start: Option<&BodyParams>,
    ) -> Result<BodyParams, ParamsError> {
        let lm = &obs.landmarks_3d;
        let p = |i: usize| Vector3::new(lm[i][0] as f64, lm[i][1] as f64, lm[i][2] as f64);
        let mut params = model.neutral_params();
        if let Some(start) = start {
            if start.body_pose.len() == params.body_pose.len()
                && start.shape.len() == params.shape.len()
            {
                params.body_pose.clone_from(&start.body_pose);
                params.shape.clone_from(&start.shape);
                params.global_rotation = start.global_rotation;
            }
        }
        if let Some(frame) = body_frame(p(23), p(24), p(11), p(12)) {
            params.global_rotation = rotation_vector(&(frame * self.neutral_frame.transpose()));
        } else if start.is_none() {
            // no usable torso: upright, facing the camera
            params.global_rotation = [std::f64::consts::FRAC_PI_2, 0.0, 0.0];
        }
        // hips of the landmarks at their origin
        let kp = model.keypoints(&params)?;
        let mid = 0.5 * (v3(kp[11]) + v3(kp[12]));
        self.shift(&mut params, 0.5 * (p(23) + p(24)) - mid);
        let pairs: Vec<(usize, Vector3<f64>, f64)> = BLAZEPOSE_FROM_ANNY
            .iter()
            .enumerate()
            .filter_map(|(l, a)| a.map(|a| (l, a)))
            .filter(|&(l, _)| lm[l][3] >= options.min_landmark_visibility)
            .map(|(l, a)| {
                let w = if l == 23 || l == 24 {
                    BLAZEPOSE_HIP_WEIGHT
                } else {
                    1.0
                };
                (a, p(l), w)
            })
            .collect();
        let nb = model.body_bones().len();
        let sc = model.shape_column();
        let cols = model.parameter_count();
        let eval = |x: &[f64]| -> Result<(Vec<f64>, Vec<f64>), ParamsError> {
            let bp = BodyParams::from_vector(x, nb, SHAPE_COUNT)?;
            let kj = model.keypoint_jacobian(&bp)?;
            let mut r = Vec::new();
            let mut j = Vec::new();
            for &(a, target, w) in &pairs {
                let sw = w.sqrt();
                let block = kj.jacobian.point(a);
                for d in 0..3 {
                    r.push(sw * (kj.points[a][d] - target[d]));
                    j.extend(block[d * cols..(d + 1) * cols].iter().map(|v| v * sw));
                }
            }
            push_upright(&mut r, &mut j, x, cols, IK_UPRIGHT_PRIOR, &CAMERA_UP);
            self.push_pose_prior(&mut r, &mut j, x, cols, sc, options.ik_pose_prior_weight);
            Ok((r, j))
        };
        let prior = diagonal_prior(cols, sc, None, options);
        let x = levenberg_marquardt(
            params.to_vector(),
            options.ik_iterations,
            &prior,
            eval,
            |x| clamp_shape(x, sc),
        )?;
        BodyParams::from_vector(&x, nb, SHAPE_COUNT)
    }

    /// The full fit of one person in the frame's camera, upright along the camera's up (-y).
    pub fn fit(
        &self,
        model: &BodyModel,
        camera: &PinholeCamera,
        obs: &PersonObservation,
        options: &FitOptions,
    ) -> Result<BodyFit, ParamsError> {
        self.fit_tracked(model, camera, obs, options, &TrackPrior::default())
    }

    /// [`Self::fit`] for a tracked person: the inverse kinematics warm-started from the track's
    /// previous frame, and the body's girth the track's (the 2D fit holds the shape).
    pub fn fit_tracked(
        &self,
        model: &BodyModel,
        camera: &PinholeCamera,
        obs: &PersonObservation,
        options: &FitOptions,
        track: &TrackPrior,
    ) -> Result<BodyFit, ParamsError> {
        let mut ik =
            self.inverse_kinematics_from(model, obs, options, track.warm_start.as_ref())?;
        let free_shape = ik.shape.clone();
        if let Some(girth) = track.girth {
            for (&q, &g) in GIRTH_PHENOTYPES.iter().zip(&girth) {
                ik.shape[q] = g.clamp(0.0, 1.0);
            }
        }
        let used: Vec<usize> = (0..17)
            .filter(|&k| obs.keypoints_2d[k][2] >= options.min_keypoint_score)
            .collect();
        let mut params = ik.clone();
        // camera: weak perspective from the inverse kinematics' keypoints
        let kp = model.keypoints(&params)?;
        if let Some((s, centre, tx, ty)) = weak_perspective(&kp, &obs.keypoints_2d, &used) {
            let f = 0.5 * (camera.fx + camera.fy) as f64;
            let z = f / s;
            let target = Vector3::new(
                (tx - camera.cx as f64) * z / camera.fx as f64,
                (ty - camera.cy as f64) * z / camera.fy as f64,
                z,
            );
            self.shift(&mut params, target - centre);
        } else {
            // nothing to place the body with: in front of the camera at a nominal 3 m
            let kp_mid = 0.5 * (v3(kp[11]) + v3(kp[12]));
            self.shift(&mut params, Vector3::new(0.0, 0.0, 3.0) - kp_mid);
        }
        let prior = ik.clone();
        let mut fit = self.fit_2d(
            model, camera, obs, options, params, &prior, ik, CAMERA_UP, None,
        )?;
        fit.free_shape = free_shape;
        Ok(fit)
    }

    /// The fit again, in the scene found for everyone ([`crate::scene`]): the body scaled by
    /// `scale` about the camera centre (its stature `scale` times the first fit's, its root `scale`
    /// times as far), then fitted to the 2D keypoints once more with the upright priors along `up`
    /// (camera frame) instead of the camera's -y.
    #[allow(clippy::too_many_arguments)]
    pub fn refit_in_scene(
        &self,
        model: &BodyModel,
        camera: &PinholeCamera,
        obs: &PersonObservation,
        options: &FitOptions,
        first: &BodyFit,
        scale: f64,
        up: Vector3<f64>,
        silhouette: Option<&Silhouette>,
    ) -> Result<BodyFit, ParamsError> {
        let shape = shape_with_stature(model, &first.params.shape, scale * first.height_m)?;
        let mut start = first.params.clone();
        start.shape = shape.clone();
        let root = v3(self.root(&start));
        self.shift(&mut start, scale * v3(first.root) - root);
        // the pull of the global rotation: the inverse kinematics' one, stood up along `up`
        let turn = Rotation3::rotation_between(&CAMERA_UP, &up).unwrap_or_else(Rotation3::identity);
        let mut prior = first.ik_params.clone();
        prior.shape = shape;
        prior.global_rotation =
            rotation_vector((turn * Rotation3::new(v3(prior.global_rotation))).matrix());
        let mut fit = self.fit_2d(
            model,
            camera,
            obs,
            options,
            start,
            &prior,
            first.ik_params.clone(),
            up,
            silhouette,
        )?;
        fit.free_shape.clone_from(&first.free_shape);
        Ok(fit)
    }

    /// Levenberg-Marquardt on the 2D keypoints from `params`, pulled towards `prior`'s pose and
    /// shape and upright along `up`.
    #[allow(clippy::too_many_arguments)]
    fn fit_2d(
        &self,
        model: &BodyModel,
        camera: &PinholeCamera,
        obs: &PersonObservation,
        options: &FitOptions,
        params: BodyParams,
        prior: &BodyParams,
        ik: BodyParams,
        up: Vector3<f64>,
        silhouette: Option<&Silhouette>,
    ) -> Result<BodyFit, ParamsError> {
        let used: Vec<usize> = (0..17)
            .filter(|&k| obs.keypoints_2d[k][2] >= options.min_keypoint_score)
            .collect();
        // 2D fit, regularised towards the inverse kinematics
        let nb = model.body_bones().len();
        let sc = model.shape_column();
        let cols = model.parameter_count();
        let scale = (0.01 * obs.box_height as f64).max(0.5);
        let prior_x = prior.to_vector();
        let w_prior = options.prior_weight;
        let silhouette = silhouette.filter(|_| options.silhouette_weight > 0.0);
        // the stature the silhouette's shape changes must keep: the one the fit starts from
        let stature = match silhouette {
            Some(_) => model.standing_height(&prior.shape)?,
            None => f64::NAN,
        };
        let (fx, fy, cx, cy) = (
            camera.fx as f64,
            camera.fy as f64,
            camera.cx as f64,
            camera.cy as f64,
        );
        // (Anny keypoint, pixel, weight): MoveNet's keypoints, then BlazePose's where MoveNet has none
        let mut targets: Vec<(usize, f32, f32, f64)> = used
            .iter()
            .map(|&k| {
                let [u, v, score] = obs.keypoints_2d[k];
                (k, u, v, (score as f64).sqrt())
            })
            .collect();
        for (l, a) in BLAZEPOSE_FROM_ANNY.iter().enumerate() {
            let Some(a) = *a else { continue };
            let [u, v, vis] = obs.landmarks_2d[l];
            if vis < options.min_landmark_visibility || (a < 17 && used.contains(&a)) {
                continue;
            }
            let hip = if l == 23 || l == 24 {
                BLAZEPOSE_HIP_WEIGHT
            } else {
                1.0
            };
            targets.push((a, u, v, BLAZEPOSE_2D_WEIGHT * hip * (vis as f64).sqrt()));
        }
        let eval = |x: &[f64]| -> Result<(Vec<f64>, Vec<f64>), ParamsError> {
            let bp = BodyParams::from_vector(x, nb, SHAPE_COUNT)?;
            let kj = model.keypoint_jacobian(&bp)?;
            let mut r = Vec::new();
            let mut j = Vec::new();
            let mut rows = vec![0.0; 2 * cols];
            for &(k, u, v, weight) in &targets {
                let w = weight / scale;
                let [pu, pv] = project(camera, &kj.points[k], kj.jacobian.point(k), &mut rows);
                let (eu, ev) = (pu - u as f64, pv - v as f64);
                let (wr, wj) = robust_factors(
                    (eu * eu + ev * ev) / (scale * scale),
                    options.keypoint_robust_sigma,
                );
                r.push(w * wr * eu);
                j.extend(rows[..cols].iter().map(|d| w * wj * d));
                r.push(w * wr * ev);
                j.extend(rows[cols..].iter().map(|d| w * wj * d));
            }
            // leaning towards or away from the camera barely shows in 2D: the upright prior decides
            push_upright(&mut r, &mut j, x, cols, FIT_UPRIGHT_PRIOR, &up);
            self.push_pose_prior(&mut r, &mut j, x, cols, sc, options.fit_pose_prior_weight);
            if let Some(sil) = silhouette {
                self.push_silhouette(&mut r, &mut j, model, &bp, camera, sil, options, scale, obs)?;
                push_stature(&mut r, &mut j, model, x, cols, sc, stature)?;
            }
            Ok((r, j))
        };
        let x = if targets.is_empty() {
            params.to_vector()
        } else {
            let mut prior = diagonal_prior(cols, sc, Some((&prior_x, w_prior)), options);
            if silhouette.is_some() {
                // the height phenotype too: the stature row holds the stature instead
                for q in GIRTH_PHENOTYPES.iter().copied().chain([HEIGHT_PHENOTYPE]) {
                    prior.weights[sc + q] = options.silhouette_shape_prior;
                }
            }
            levenberg_marquardt(
                params.to_vector(),
                options.fit_iterations,
                &prior,
                eval,
                |x| clamp_shape(x, sc),
            )?
        };
        let params = BodyParams::from_vector(&x, nb, SHAPE_COUNT)?;
        let kp = model.keypoints(&params)?;
        let root = self.root(&params);
        let projected: [[f64; 2]; 17] = std::array::from_fn(|k| {
            let p = kp[k];
            let z = p[2].max(0.05);
            [fx * p[0] / z + cx, fy * p[1] / z + cy]
        });
        let mut errors: Vec<f64> = used
            .iter()
            .map(|&k| {
                let [u, v, _] = obs.keypoints_2d[k];
                ((projected[k][0] - u as f64).powi(2) + (projected[k][1] - v as f64).powi(2)).sqrt()
            })
            .collect();
        errors.sort_by(f64::total_cmp);
        let median_error_px = if errors.is_empty() {
            f64::NAN
        } else {
            errors[errors.len() / 2]
        };
        let relative: Vec<[f64; 3]> = kp
            .iter()
            .map(|p| [p[0] - root[0], p[1] - root[1], p[2] - root[2]])
            .collect();
        let weak_camera = weak_perspective_about_origin(&relative, &obs.keypoints_2d, &used)
            .map(|(s, tx, ty)| [s as f32, tx as f32, ty as f32])
            .unwrap_or([
                fx as f32 / root[2] as f32,
                projected[11][0] as f32,
                projected[11][1] as f32,
            ]);
        Ok(BodyFit {
            height_m: model.standing_height(&params.shape)?,
            free_shape: ik.shape.clone(),
            ik_params: ik,
            params,
            weak_camera,
            root,
            projected,
            median_error_px,
            used_keypoints: used.len(),
        })
    }
}

/// The diagonal prior: pose (and global rotation for the 2D fit) and shape towards `prior` (or
/// towards zero pose / mean adult shape for the inverse kinematics, with the height prior).
fn diagonal_prior(
    cols: usize,
    shape_column: usize,
    prior: Option<(&[f64], f64)>,
    options: &FitOptions,
) -> DiagonalPrior {
    let mut weights = vec![0.0; cols];
    let mut targets = vec![0.0; cols];
    match prior {
        None => {
            for w in &mut weights[3..shape_column] {
                *w = IK_POSE_PRIOR;
            }
            for q in 0..SHAPE_COUNT {
                let (w, target) = match q {
                    HEIGHT_PHENOTYPE => (IK_HEIGHT_PRIOR, options.prior_height),
                    AGE_PHENOTYPE => (IK_AGE_PRIOR, options.prior_age),
                    GENDER_PHENOTYPE => (IK_GENDER_PRIOR, 0.5),
                    _ => (IK_SHAPE_PRIOR, 0.5),
                };
                weights[shape_column + q] = w;
                targets[shape_column + q] = target;
            }
        }
        Some((p, w)) => {
            targets[..shape_column + SHAPE_COUNT].copy_from_slice(&p[..shape_column + SHAPE_COUNT]);
            // global rotation weakly, body pose firmly (units: 1 % of the box height); 2D keypoints
            // cannot tell a taller person further away from a shorter one nearer: the shape stays
            // close to the inverse kinematics' (bone lengths and the height prior)
            weights[..3].fill(0.3);
            weights[3..shape_column].fill(w);
            weights[shape_column..shape_column + SHAPE_COUNT].fill(FIT_SHAPE_PRIOR);
        }
    }
    DiagonalPrior { weights, targets }
}

/// The pixel of the camera-frame point `p` and, in `rows`, its Jacobian (the u row, then the v row)
/// from the point's (`block`: the x, y and z rows).
fn project(camera: &PinholeCamera, p: &[f64; 3], block: &[f64], rows: &mut [f64]) -> [f64; 2] {
    let cols = block.len() / 3;
    let (fx, fy) = (camera.fx as f64, camera.fy as f64);
    let z = p[2].max(0.05);
    for c in 0..cols {
        let dz = block[2 * cols + c];
        rows[c] = fx * (block[c] / z - p[0] * dz / (z * z));
        rows[cols + c] = fy * (block[cols + c] / z - p[1] * dz / (z * z));
    }
    [
        fx * p[0] / z + camera.cx as f64,
        fy * p[1] / z + camera.cy as f64,
    ]
}

/// Geman-McClure's robust cost `rho(s) = s sigma^2 / (s + sigma^2)` of a squared error `s` as factors
/// of the residual (`sqrt(rho(s) / s)`, so that its square is the robust cost) and of its Jacobian
/// (`sqrt(rho'(s))`, the first-order rule, as Ceres without its curvature correction); `(1, 1)`
/// (plain least squares) when `sigma` is 0.
fn robust_factors(s: f64, sigma: f64) -> (f64, f64) {
    if sigma <= 0.0 {
        return (1.0, 1.0);
    }
    let s2 = sigma * sigma;
    ((s2 / (s + s2)).sqrt(), s2 / (s + s2))
}

/// One row holding the standing height of the shape `x[sc..sc + 6]` at `stature_m` (per 1 % of it,
/// weighted by [`SILHOUETTE_STATURE`]); derivatives by finite differences over the phenotypes.
fn push_stature(
    r: &mut Vec<f64>,
    j: &mut Vec<f64>,
    model: &BodyModel,
    x: &[f64],
    cols: usize,
    sc: usize,
    stature_m: f64,
) -> Result<(), ParamsError> {
    let w = SILHOUETTE_STATURE / (0.01 * stature_m);
    let shape = &x[sc..sc + SHAPE_COUNT];
    let h = model.standing_height(shape)?;
    r.push(w * (h - stature_m));
    let start = j.len();
    j.resize(start + cols, 0.0);
    for q in GIRTH_PHENOTYPES.iter().copied().chain([HEIGHT_PHENOTYPE]) {
        let mut t = shape.to_vec();
        let step = if t[q] > 0.5 { -1e-4 } else { 1e-4 };
        t[q] += step;
        j[start + sc + q] = w * (model.standing_height(&t)? - h) / step;
    }
    Ok(())
}

/// Rows `w (R(theta) z - target)`: the body's up axis (+Z) towards `target` (camera frame).
fn push_upright(
    r: &mut Vec<f64>,
    j: &mut Vec<f64>,
    x: &[f64],
    cols: usize,
    w: f64,
    target: &Vector3<f64>,
) {
    let theta = Vector3::new(x[0], x[1], x[2]);
    let up = troupe_body::rotation::exp(&theta) * Vector3::z();
    // d(R z) = (J_l d theta) x (R z) = -[R z]_x J_l d theta
    let d = -troupe_body::rotation::skew(&up) * troupe_body::rotation::left_jacobian(&theta);
    for row in 0..3 {
        r.push(w * (up[row] - target[row]));
        let start = j.len();
        j.resize(start + cols, 0.0);
        for c in 0..3 {
            j[start + c] = w * d[(row, c)];
        }
    }
}

/// Weighted linear least squares for (s, tx, ty) with pixel = s (X - c)_xy + (tx, ty), c the weighted
/// centroid of the used keypoints (paper eq. 1). Returns s, c, tx, ty.
fn weak_perspective(
    points: &[[f64; 3]],
    keypoints_2d: &[[f32; 3]; 17],
    used: &[usize],
) -> Option<(f64, Vector3<f64>, f64, f64)> {
    let wsum: f64 = used.iter().map(|&k| keypoints_2d[k][2] as f64).sum();
    if used.len() < 2 || wsum <= 0.0 {
        return None;
    }
    let mut c = Vector3::zeros();
    for &k in used {
        c += v3(points[k]) * keypoints_2d[k][2] as f64;
    }
    c /= wsum;
    let centred: Vec<[f64; 3]> = points
        .iter()
        .map(|p| [p[0] - c.x, p[1] - c.y, p[2] - c.z])
        .collect();
    let (s, tx, ty) = weak_perspective_about_origin(&centred, keypoints_2d, used)?;
    Some((s, c, tx, ty))
}

/// Weighted linear least squares for (s, tx, ty) with pixel = s X_xy + (tx, ty).
fn weak_perspective_about_origin(
    points: &[[f64; 3]],
    keypoints_2d: &[[f32; 3]; 17],
    used: &[usize],
) -> Option<(f64, f64, f64)> {
    if used.len() < 2 {
        return None;
    }
    // unknowns (s, tx, ty); normal equations
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for &k in used {
        let w = keypoints_2d[k][2] as f64;
        let [u, v, _] = keypoints_2d[k];
        let p = points[k];
        for (row, obs) in [
            (Vector3::new(p[0], 1.0, 0.0), u as f64),
            (Vector3::new(p[1], 0.0, 1.0), v as f64),
        ] {
            a += row * row.transpose() * w;
            b += row * obs * w;
        }
    }
    let x = a.try_inverse()? * b;
    (x[0] > 1e-6 && x[0].is_finite()).then_some((x[0], x[1], x[2]))
}

/// Where MoveNet puts the shoulders and hips against Anny's keypoints of the same body, along the
/// image torso axis (shoulder midpoint to hip midpoint), in torso lengths: both sit higher, the hips
/// by 8 % of the torso, the shoulders by 4 % (medians over 80 people of `troupe synth` seed 2026,
/// `examples/diagnose_synth.rs`). COCO's annotators mark the hips near the top of the pelvis, Anny's
/// hip keypoints are the joints' centres. Fitted unmoved, the body bends its spine to shorten the
/// torso and comes out nearer the camera.
const MOVENET_SHOULDER_OFFSET: f32 = -0.04;
const MOVENET_HIP_OFFSET: f32 = -0.08;

/// MoveNet's keypoints moved to Anny's convention ([`MOVENET_HIP_OFFSET`]): shoulders and hips shifted
/// along the torso axis, when both shoulders and both hips are confident (`min_score`).
pub fn to_body_convention(keypoints: &[[f32; 3]; 17], min_score: f32) -> [[f32; 3]; 17] {
    let mut out = *keypoints;
    let ok = |k: usize| keypoints[k][2] >= min_score;
    if !(ok(5) && ok(6) && ok(11) && ok(12)) {
        return out;
    }
    let mid = |a: usize, b: usize| {
        [
            0.5 * (keypoints[a][0] + keypoints[b][0]),
            0.5 * (keypoints[a][1] + keypoints[b][1]),
        ]
    };
    let (sh, hip) = (mid(5, 6), mid(11, 12));
    let axis = [hip[0] - sh[0], hip[1] - sh[1]];
    for (k, offset) in [
        (5, MOVENET_SHOULDER_OFFSET),
        (6, MOVENET_SHOULDER_OFFSET),
        (11, MOVENET_HIP_OFFSET),
        (12, MOVENET_HIP_OFFSET),
    ] {
        // MoveNet's point is offset * axis from Anny's: Anny's is that much the other way
        out[k][0] -= offset * axis[0];
        out[k][1] -= offset * axis[1];
    }
    out
}

/// `shape` with its height phenotype changed so that its standing height is `stature_m` (secant
/// steps; the phenotype stays within 0-1, so a stature beyond Anny's range is approached, not met).
pub fn shape_with_stature(
    model: &BodyModel,
    shape: &[f64],
    stature_m: f64,
) -> Result<Vec<f64>, ParamsError> {
    let mut s = shape.to_vec();
    let height_at = |s: &[f64], q: f64| {
        let mut t = s.to_vec();
        t[HEIGHT_PHENOTYPE] = q;
        model.standing_height(&t)
    };
    let (mut q0, mut h0) = (s[HEIGHT_PHENOTYPE], model.standing_height(&s)?);
    if (h0 - stature_m).abs() < 1e-3 {
        return Ok(s);
    }
    let mut q1 = (q0 + if stature_m > h0 { 0.1 } else { -0.1 }).clamp(0.0, 1.0);
    let mut h1 = height_at(&s, q1)?;
    for _ in 0..6 {
        if (h1 - stature_m).abs() < 1e-3 || (h1 - h0).abs() < 1e-9 {
            break;
        }
        let q2 = (q1 + (stature_m - h1) * (q1 - q0) / (h1 - h0)).clamp(0.0, 1.0);
        (q0, h0) = (q1, h1);
        q1 = q2;
        h1 = height_at(&s, q1)?;
    }
    s[HEIGHT_PHENOTYPE] = q1;
    Ok(s)
}

/// The body's up direction (+Z of the body) in the camera frame for a global rotation.
pub fn up_direction(global_rotation: [f64; 3]) -> Vector3<f64> {
    Rotation3::new(v3(global_rotation)) * Vector3::z()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit_body() -> BodyModel {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/body/anny_notoes_collapse10pc.safetensors");
        BodyModel::load(&path).expect("the fit body model (models/body)")
    }

    #[test]
    fn movenet_shoulders_and_hips_move_down_the_torso_only_when_all_four_are_seen() {
        let mut kp = [[0.0f32, 0.0, 0.9]; 17];
        // shoulders at y 100, hips at y 200: torso axis (0, 100)
        kp[5] = [90.0, 100.0, 0.9];
        kp[6] = [110.0, 100.0, 0.9];
        kp[11] = [95.0, 200.0, 0.9];
        kp[12] = [105.0, 200.0, 0.9];
        let moved = to_body_convention(&kp, 0.3);
        assert!((moved[5][1] - 104.0).abs() < 1e-4, "{:?}", moved[5]);
        assert!((moved[11][1] - 208.0).abs() < 1e-4, "{:?}", moved[11]);
        assert_eq!(moved[5][0], 90.0);
        assert_eq!(moved[0], kp[0], "other keypoints stay");
        // a hip not seen: nothing moves
        let mut partial = kp;
        partial[12][2] = 0.1;
        assert_eq!(to_body_convention(&partial, 0.3), partial);
    }

    /// The pixels where a body projects (`camera` frame parameters), as a 0/255 mask.
    fn silhouette_of(model: &BodyModel, camera: &PinholeCamera, params: &BodyParams) -> Vec<u8> {
        let posed = model.pose(params).expect("pose");
        let mesh = crate::render::labelled_mesh(model, &posed.vertices);
        let mut masks = crate::render::part_masks(camera, &[mesh]).expect("render");
        masks
            .pop()
            .expect("one mask")
            .iter()
            .map(|&v| (v != 0) as u8 * 255)
            .collect()
    }

    fn iou(a: &[u8], b: &[u8]) -> f64 {
        let inter = a
            .iter()
            .zip(b)
            .filter(|(x, y)| **x != 0 && **y != 0)
            .count();
        let union = a
            .iter()
            .zip(b)
            .filter(|(x, y)| **x != 0 || **y != 0)
            .count();
        inter as f64 / union.max(1) as f64
    }

    const TEST_CAMERA: PinholeCamera = PinholeCamera {
        fx: 500.0,
        fy: 500.0,
        cx: 160.0,
        cy: 240.0,
        width: 320,
        height: 480,
    };

    /// A person of `shape` standing 3 m in front of [`TEST_CAMERA`], facing it, and its exact 2D
    /// keypoints (score 0.9; no BlazePose evidence).
    fn facing_person(
        model: &BodyModel,
        fitter: &Fitter,
        shape: &[f64],
    ) -> (BodyParams, PersonObservation) {
        let mut truth = model.neutral_params();
        truth.global_rotation = [std::f64::consts::FRAC_PI_2, 0.0, 0.0];
        truth.shape = shape.to_vec();
        let root = v3(fitter.root(&truth));
        fitter.shift(&mut truth, Vector3::new(0.0, 0.1, 3.0) - root);
        let camera = TEST_CAMERA;
        let kp = model.keypoints(&truth).expect("keypoints");
        let keypoints_2d: [[f32; 3]; 17] = std::array::from_fn(|k| {
            let p = kp[k];
            [
                (camera.fx as f64 * p[0] / p[2] + camera.cx as f64) as f32,
                (camera.fy as f64 * p[1] / p[2] + camera.cy as f64) as f32,
                0.9,
            ]
        });
        let ys = keypoints_2d.iter().map(|k| k[1]);
        let box_height = ys.clone().fold(f32::MIN, f32::max) - ys.fold(f32::MAX, f32::min);
        let obs = PersonObservation {
            keypoints_2d,
            landmarks_3d: [[0.0; 4]; 33],
            landmarks_2d: [[0.0; 3]; 33],
            box_height,
        };
        (truth, obs)
    }

    /// A first fit that is `params` (as the scene step receives it).
    fn first_fit(model: &BodyModel, fitter: &Fitter, params: BodyParams) -> BodyFit {
        BodyFit {
            ik_params: params.clone(),
            weak_camera: [0.0; 3],
            root: fitter.root(&params),
            height_m: model.standing_height(&params.shape).expect("height"),
            projected: [[0.0; 2]; 17],
            median_error_px: 0.0,
            used_keypoints: 17,
            free_shape: params.shape.clone(),
            params,
        }
    }

    #[test]
    fn the_robust_cost_keeps_a_body_off_keypoints_of_someone_else() {
        let model = fit_body();
        let fitter = Fitter::new(&model).expect("fitter");
        let (truth, mut obs) = facing_person(&model, &fitter, &[0.5, 0.65, 0.5, 0.5, 0.5, 0.5]);
        // the left knee and ankle taken from a person standing beside: 30 % of the box height to
        // the side
        let shift = 0.3 * obs.box_height;
        obs.keypoints_2d[13][0] += shift;
        obs.keypoints_2d[15][0] += shift;
        let first = first_fit(&model, &fitter, truth.clone());
        let truth_kp = model.keypoints(&truth).expect("keypoints");
        let error = |sigma: f64| {
            // the stage's pull towards the first fit's pose
            let options = FitOptions {
                keypoint_robust_sigma: sigma,
                prior_weight: 5.0,
                ..FitOptions::default()
            };
            let up = Vector3::new(0.0, -1.0, 0.0);
            let fit = fitter
                .refit_in_scene(&model, &TEST_CAMERA, &obs, &options, &first, 1.0, up, None)
                .expect("fit");
            let kp = model.keypoints(&fit.params).expect("keypoints");
            // the joints the wrong keypoints do not name: did the rest of the body stay?
            let others: Vec<usize> = (0..17).filter(|k| ![13, 15].contains(k)).collect();
            others
                .iter()
                .map(|&k| v3(kp[k]).metric_distance(&v3(truth_kp[k])))
                .sum::<f64>()
                / others.len() as f64
        };
        let (least_squares, robust) = (error(0.0), error(5.0));
        assert!(
            robust < 0.6 * least_squares,
            "mean error of the other joints {robust} m robust, {least_squares} m least squares"
        );
    }

    #[test]
    fn the_silhouette_gives_a_heavier_person_a_heavier_body_at_the_same_stature() {
        let model = fit_body();
        let camera = TEST_CAMERA;
        let fitter = Fitter::new(&model).expect("fitter");
        // the person: muscular and heavy
        let (truth, obs) = facing_person(&model, &fitter, &[0.5, 0.65, 0.9, 0.9, 0.5, 0.5]);
        let stature = model.standing_height(&truth.shape).expect("height");
        let mask = silhouette_of(&model, &camera, &truth);
        // what the keypoints gave: the mean girth, at the right stature and place
        let mut first_params = truth.clone();
        first_params.shape =
            shape_with_stature(&model, &[0.5, 0.65, 0.5, 0.5, 0.5, 0.5], stature).expect("stature");
        let first = first_fit(&model, &fitter, first_params);
        let bbox = {
            let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
            for (i, _) in mask.iter().enumerate().filter(|(_, v)| **v != 0) {
                let (x, y) = ((i % 320) as f32, (i / 320) as f32);
                lo = [lo[0].min(x), lo[1].min(y)];
                hi = [hi[0].max(x), hi[1].max(y)];
            }
            [lo[0], lo[1], hi[0], hi[1]]
        };
        let sil = Silhouette::new(std::slice::from_ref(&mask), 0, 320, 480, bbox).expect("mask");
        let refit = |weight: f64| {
            let options = FitOptions {
                silhouette_weight: weight,
                silhouette_shape_prior: 1.0,
                ..FitOptions::default()
            };
            let up = Vector3::new(0.0, -1.0, 0.0);
            fitter
                .refit_in_scene(&model, &camera, &obs, &options, &first, 1.0, up, Some(&sil))
                .expect("fit")
        };
        let (keypoints_only, with_silhouette) = (refit(0.0), refit(1.0));
        // the surface: closer to the person's, vertex by vertex (pose and shape together)
        let truth_vertices = model.pose(&truth).expect("pose").vertices;
        let vertex_error = |p: &BodyParams| {
            let v = model.pose(p).expect("pose").vertices;
            let sum: f64 = v
                .iter()
                .zip(&truth_vertices)
                .map(|(a, b)| v3(*a).metric_distance(&v3(*b)))
                .sum();
            sum / v.len() as f64
        };
        let (e_with, e_without) = (
            vertex_error(&with_silhouette.params),
            vertex_error(&keypoints_only.params),
        );
        assert!(
            e_with < 0.85 * e_without,
            "mean vertex error {e_with} m with the silhouette, {e_without} m without"
        );
        // a heavier body: the weight phenotype up (muscle and weight trade off in a frontal view)
        assert!(
            with_silhouette.params.shape[3] > keypoints_only.params.shape[3] + 0.1,
            "weight phenotype {} with the silhouette, {} without (truth 0.9)",
            with_silhouette.params.shape[3],
            keypoints_only.params.shape[3]
        );
        let (a, b) = (
            iou(
                &silhouette_of(&model, &camera, &with_silhouette.params),
                &mask,
            ),
            iou(
                &silhouette_of(&model, &camera, &keypoints_only.params),
                &mask,
            ),
        );
        assert!(a > b + 0.01, "silhouette IoU {a} with, {b} without");
        assert!(
            (with_silhouette.height_m - stature).abs() < 0.01,
            "stature {} m, asked {stature} m",
            with_silhouette.height_m
        );
    }

    #[test]
    fn the_stature_asked_for_is_met_through_the_height_phenotype() {
        let model = fit_body();
        let shape = model.neutral_params().shape;
        let h0 = model.standing_height(&shape).expect("height");
        for target in [h0 * 0.95, h0 * 1.05] {
            let s = shape_with_stature(&model, &shape, target).expect("solve");
            let h = model.standing_height(&s).expect("height");
            assert!((h - target).abs() < 2e-3, "asked {target}, got {h}");
            for q in 0..SHAPE_COUNT {
                if q != HEIGHT_PHENOTYPE {
                    assert_eq!(s[q], shape[q], "phenotype {q} changed");
                }
            }
        }
    }

    /// [`facing_person`] with BlazePose's world landmarks: the true body's keypoints, hip-centred.
    fn facing_person_with_landmarks(
        model: &BodyModel,
        fitter: &Fitter,
        shape: &[f64],
    ) -> (BodyParams, PersonObservation) {
        let (truth, mut obs) = facing_person(model, fitter, shape);
        let kp = model.keypoints(&truth).expect("keypoints");
        let hips = 0.5 * (v3(kp[11]) + v3(kp[12]));
        for (l, a) in BLAZEPOSE_FROM_ANNY.iter().enumerate() {
            if let Some(a) = *a {
                let p = v3(kp[a]) - hips;
                obs.landmarks_3d[l] = [p.x as f32, p.y as f32, p.z as f32, 1.0];
            }
        }
        (truth, obs)
    }

    #[test]
    fn a_track_s_girth_is_the_body_s_and_a_warm_start_fits_as_well_with_fewer_iterations() {
        let model = fit_body();
        let fitter = Fitter::new(&model).expect("fitter");
        let (_, obs) =
            facing_person_with_landmarks(&model, &fitter, &[0.3, 0.65, 0.6, 0.6, 0.5, 0.4]);
        let options = FitOptions::default();
        let cold = fitter
            .fit(&model, &TEST_CAMERA, &obs, &options)
            .expect("fit");
        assert!(cold.median_error_px < 2.0, "{}", cold.median_error_px);
        // the track's girth replaces the frame's own; what the frame said is kept beside it
        let girth = [0.8, 0.2, 0.3, 0.7];
        let tracked = fitter
            .fit_tracked(
                &model,
                &TEST_CAMERA,
                &obs,
                &options,
                &TrackPrior {
                    girth: Some(girth),
                    warm_start: None,
                },
            )
            .expect("fit");
        for (&q, &g) in GIRTH_PHENOTYPES.iter().zip(&girth) {
            assert!(
                (tracked.params.shape[q] - g).abs() < 0.01,
                "phenotype {q}: {} for {g}",
                tracked.params.shape[q]
            );
            assert!((tracked.free_shape[q] - cold.free_shape[q]).abs() < 1e-9);
        }
        // started from the last frame's inverse kinematics, 4 and 5 iterations fit as well as 15
        let warm_options = FitOptions {
            ik_iterations: 4,
            fit_iterations: 5,
            ..options
        };
        let warm = fitter
            .fit_tracked(
                &model,
                &TEST_CAMERA,
                &obs,
                &warm_options,
                &TrackPrior {
                    girth: None,
                    warm_start: Some(cold.ik_params.clone()),
                },
            )
            .expect("fit");
        assert!(
            warm.median_error_px < cold.median_error_px + 0.5,
            "warm {} px, cold {} px",
            warm.median_error_px,
            cold.median_error_px
        );
        let root_gap = (v3(warm.root) - v3(cold.root)).norm();
        assert!(root_gap < 0.02, "roots {root_gap} m apart");
    }
}
