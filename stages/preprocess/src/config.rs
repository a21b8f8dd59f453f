//! The stage's configuration (the `config` table of the stage in a graph file).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Everything the preprocess stage can be told. Paths are relative to the folder the run starts in
/// (the repository root).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessConfig {
    /// MoveNet MultiPose ONNX file.
    pub movenet: PathBuf,
    /// BlazePose GHUM 3D full ONNX file.
    pub blazepose: PathBuf,
    /// Selfie segmentation ONNX file.
    pub selfie: PathBuf,
    /// Body model used for fitting and for the part masks (the 1,229-vertex topology is enough).
    pub fit_body: PathBuf,
    /// Body model of the emitted meshes (`Meshes`, kind Body).
    pub mesh_body: PathBuf,
    /// MoveNet's input size: 256 or 512.
    pub movenet_size: u32,
    /// People MoveNet scores below this are not detected, unless the next two keep them.
    pub min_person_score: f32,
    /// A person MoveNet scores below `min_person_score` but at least this is kept when at least
    /// `weak_person_keypoints` of its 17 keypoints score `min_keypoint_score` or more and it is not
    /// another row of someone kept (0: never): people seen from behind or cut by the border
    /// (README, "Weakly scored people").
    pub weak_person_score: f32,
    pub weak_person_keypoints: usize,
    /// Of two MoveNet people whose boxes overlap by more than this IoU, the less confident is
    /// dropped as a duplicate.
    pub max_overlap: f32,
    /// MoveNet runs a second time at the other input size (512 when `movenet_size` is 256) and adds
    /// the people it finds that the first pass did not (neither overlapping boxes nor the same
    /// keypoints).
    pub second_pass: bool,
    /// People of the second pass need at least this score.
    pub second_pass_min_score: f32,
    /// Search for people MoveNet missed behind others: where the selfie segmentation sees a person
    /// that no fitted body covers, MoveNet runs again on the image with the fitted bodies painted
    /// out (`hidden.rs`; `README.md`, "People hidden behind others, second version"). Not while
    /// tracking.
    pub find_hidden: bool,
    /// BlazePose's presence score a person found that way needs.
    pub hidden_min_presence: f32,
    /// At most this many people (the most confident; MoveNet finds at most 6).
    pub max_people: usize,
    /// People whose box is less tall than this (pixels) are skipped, with a reason.
    pub min_person_height_px: f32,
    /// 2D keypoints with a lower score are ignored by the fit and the camera.
    pub min_keypoint_score: f32,
    /// BlazePose landmarks with a lower visibility are ignored by inverse kinematics.
    pub min_landmark_visibility: f32,
    /// Iterations of the 3D inverse kinematics (Levenberg-Marquardt on BlazePose's world landmarks).
    pub ik_iterations: usize,
    /// Iterations of the 2D keypoint fit (Levenberg-Marquardt, perspective camera).
    pub fit_iterations: usize,
    /// Weight of the pull of the 2D fit's pose and shape towards the inverse kinematics' result.
    pub fit_prior_weight: f64,
    /// Target of the height prior of the inverse kinematics: Anny's `height` phenotype (0-1; 0.5 with
    /// `prior_age` 0.65 is a standing height of about 1.65-1.7 m).
    pub prior_height: f64,
    /// Target of the age prior of the inverse kinematics: Anny's `age` phenotype (2/3 = young adult).
    pub prior_age: f64,
    /// The pose prior (a Gaussian mixture over body poses fitted on CMU motion capture,
    /// `docs/prior.md`) and its weights in the inverse kinematics and the 2D fit (0: not used).
    pub pose_prior: PathBuf,
    pub ik_pose_prior_weight: f64,
    pub fit_pose_prior_weight: f64,
    /// Weight of the silhouette terms in the fit in the scene (`silhouette.rs`: the body within the
    /// person's mask, the mask's outline covered; 1 weighs as much as 17 keypoints; 0: keypoints only).
    pub silhouette_weight: f64,
    /// With the silhouette: the pull of the girth phenotypes (gender, muscle, weight, proportions)
    /// towards the inverse kinematics' (100 holds them; the stature stays the scene's either way).
    pub silhouette_shape_prior: f64,
    /// Scale of the robust (Geman-McClure) cost on the 2D keypoints in the fits, % of the person's
    /// box height; 0: least squares.
    pub keypoint_robust_sigma: f64,
    /// A mask pixel belongs to a person when BlazePose's probability is above this.
    pub mask_threshold: f32,
    /// ... and the selfie segmentation's probability is above this.
    pub selfie_threshold: f32,
    /// Side of each keypoint heatmap, pixels.
    pub heatmap_size: u32,
    /// Standard deviation of each heatmap's Gaussian, heatmap pixels.
    pub heatmap_sigma: f32,
    /// Side of each person's RGB crop.
    pub crop_size: u32,
    /// Threads of each ONNX Runtime session. 1 is fastest on 2 cores: the selfie segmentation runs
    /// beside BlazePose on a second thread, and ONNX Runtime's spinning pool threads would otherwise
    /// compete with the fitting that follows.
    pub threads: usize,
    /// Threads fitting and posing people in parallel.
    pub workers: usize,
    /// Everyone placed in one scene (`scene.rs`): a common ground plane, stature priors and depth
    /// order from occlusion scale each person about the camera, and each body is fitted again,
    /// upright along the ground's up direction. Off: each person's own fit, upright in the camera's
    /// frame.
    pub scene: bool,
    /// Mean adult stature of the scene's stature prior, metres.
    pub stature_m: f64,
    /// Its spread, as a share of it (one standard deviation).
    pub stature_sd: f64,
    /// How far the scene may scale a person away from its own fit's size (a share, one standard
    /// deviation): small trusts each person's own size, large the stature prior and the ground.
    pub fit_scale_sd: f64,
    /// How far the scene may scale one person away from the group's mean scale (a share, one
    /// standard deviation): small keeps the people's relative sizes as fitted, large lets the
    /// ground plane and each stature prior place them (`README.md`, "Relative sizes in the scene").
    pub relative_scale_sd: f64,
    /// The prior of a level camera in the scene: standard deviation of its pitch, radians (a camera
    /// looking down steeply, as from a balcony, needs more).
    pub pitch_sd: f64,
    /// Depth order from occlusion in the scene (whoever's mask covers another's body is nearer).
    /// Off: on the tuning scenes it ordered no more pairs right and moved close pairs apart
    /// (`README.md`, "One scene").
    pub occlusion_order: bool,
    /// People tracked across the frames of each stream (`track.rs`): `person_id` becomes a track id,
    /// stable across frames and kept through short occlusions; a track's stature becomes its stature
    /// prior and its girth the body's; its last fit warm-starts the next; its root translation (and,
    /// when asked, its pose) is smoothed. For video and image sequences; off for unrelated
    /// images (a data set of scenes), where it would tie strangers together.
    pub tracking: bool,
    pub track: crate::track::TrackingOptions,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            movenet: "models/perception/movenet_multipose.onnx".into(),
            blazepose: "models/perception/blazepose_full.onnx".into(),
            selfie: "models/perception/selfie_segmentation.onnx".into(),
            fit_body: "models/body/anny_notoes_collapse10pc.safetensors".into(),
            mesh_body: "models/body/anny_notoes.safetensors".into(),
            movenet_size: 256,
            min_person_score: 0.15,
            weak_person_score: 0.05,
            weak_person_keypoints: 8,
            max_overlap: 0.5,
            second_pass: false,
            second_pass_min_score: 0.15,
            find_hidden: false,
            hidden_min_presence: 0.5,
            max_people: 6,
            min_person_height_px: 32.0,
            min_keypoint_score: 0.3,
            min_landmark_visibility: 0.8,
            ik_iterations: 15,
            fit_iterations: 15,
            fit_prior_weight: 5.0,
            prior_height: 0.5,
            prior_age: 0.65,
            pose_prior: "models/prior/pose_gmm.safetensors".into(),
            ik_pose_prior_weight: 0.03,
            fit_pose_prior_weight: 1.0,
            silhouette_weight: 0.0,
            silhouette_shape_prior: 100.0,
            keypoint_robust_sigma: 5.0,
            mask_threshold: 0.5,
            selfie_threshold: 0.3,
            heatmap_size: 64,
            heatmap_sigma: 2.0,
            crop_size: 256,
            threads: 1,
            workers: 2,
            scene: true,
            stature_m: 1.70,
            stature_sd: 0.045,
            fit_scale_sd: 0.15,
            relative_scale_sd: 0.1,
            pitch_sd: 0.1,
            occlusion_order: false,
            tracking: false,
            track: crate::track::TrackingOptions::default(),
        }
    }
}

impl PreprocessConfig {
    /// The scene solve's settings.
    pub fn scene_options(&self) -> crate::scene::SceneOptions {
        crate::scene::SceneOptions {
            stature_m: self.stature_m,
            stature_sd: self.stature_sd,
            fit_scale_sd: self.fit_scale_sd,
            relative_scale_sd: self.relative_scale_sd,
            pitch_sd: self.pitch_sd,
            ..crate::scene::SceneOptions::default()
        }
    }

    /// Checks values that serde cannot.
    pub fn check(&self) -> Result<(), crate::PreprocessError> {
        let bad = |m: String| Err(crate::PreprocessError::Config(m));
        if self.movenet_size != 256 && self.movenet_size != 512 {
            return bad(format!(
                "movenet_size = {} must be 256 or 512",
                self.movenet_size
            ));
        }
        if self.max_people == 0 || self.max_people > 6 {
            return bad(format!(
                "max_people = {} must be between 1 and 6 (MoveNet MultiPose finds at most 6)",
                self.max_people
            ));
        }
        self.track.check().map_err(crate::PreprocessError::Config)?;
        if self.heatmap_size == 0 || self.crop_size == 0 || self.threads == 0 || self.workers == 0 {
            return bad("heatmap_size, crop_size, threads and workers must be at least 1".into());
        }
        for (name, v) in [
            ("prior_height", self.prior_height),
            ("prior_age", self.prior_age),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!(
                    "{name} = {v} must be between 0 and 1 (an Anny phenotype)"
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.weak_person_score) || self.weak_person_keypoints > 17 {
            return bad(format!(
                "weak_person_score = {} must be between 0 and 1 and weak_person_keypoints = {} at most 17 (0: off)",
                self.weak_person_score, self.weak_person_keypoints
            ));
        }
        if !(0.0..=1.0).contains(&self.max_overlap) {
            return bad(format!(
                "max_overlap = {} must be between 0 and 1 (an IoU)",
                self.max_overlap
            ));
        }
        // NaN is refused too
        let between_0_and_1 = |x: f64| x > 0.0 && x < 1.0;
        if !(1.0..=2.5).contains(&self.stature_m)
            || !between_0_and_1(self.stature_sd)
            || !between_0_and_1(self.fit_scale_sd)
            || !between_0_and_1(self.relative_scale_sd)
            || !(1e-6..=1.5).contains(&self.pitch_sd)
        {
            return bad(format!(
                "stature_m = {} must be between 1 and 2.5 (metres), stature_sd = {}, fit_scale_sd = {} and \
                 relative_scale_sd = {} between 0 and 1 (shares), pitch_sd = {} between 0 and 1.5 (radians)",
                self.stature_m, self.stature_sd, self.fit_scale_sd, self.relative_scale_sd, self.pitch_sd
            ));
        }
        for (name, v) in [
            ("ik_pose_prior_weight", self.ik_pose_prior_weight),
            ("fit_pose_prior_weight", self.fit_pose_prior_weight),
            ("silhouette_weight", self.silhouette_weight),
            ("silhouette_shape_prior", self.silhouette_shape_prior),
            ("keypoint_robust_sigma", self.keypoint_robust_sigma),
        ] {
            // NaN is refused too
            if !(v >= 0.0 && v.is_finite()) {
                return bad(format!(
                    "{name} = {v} must be 0 (left out) or a positive weight"
                ));
            }
        }
        if self.heatmap_sigma.is_nan() || self.heatmap_sigma <= 0.0 {
            return bad(format!(
                "heatmap_sigma = {} must be positive",
                self.heatmap_sigma
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priors_and_overlap_outside_0_1_are_refused_by_name() {
        assert!(PreprocessConfig::default().check().is_ok());
        for (c, name) in [
            (
                PreprocessConfig {
                    prior_height: 1.5,
                    ..PreprocessConfig::default()
                },
                "prior_height",
            ),
            (
                PreprocessConfig {
                    prior_age: -0.1,
                    ..PreprocessConfig::default()
                },
                "prior_age",
            ),
            (
                PreprocessConfig {
                    fit_pose_prior_weight: -1.0,
                    ..PreprocessConfig::default()
                },
                "fit_pose_prior_weight",
            ),
            (
                PreprocessConfig {
                    max_overlap: 2.0,
                    ..PreprocessConfig::default()
                },
                "max_overlap",
            ),
            (
                PreprocessConfig {
                    silhouette_weight: -1.0,
                    ..PreprocessConfig::default()
                },
                "silhouette_weight",
            ),
            (
                PreprocessConfig {
                    pitch_sd: 2.0,
                    ..PreprocessConfig::default()
                },
                "pitch_sd",
            ),
        ] {
            let e = c.check().expect_err(name).to_string();
            assert!(e.contains(name), "{e}");
        }
    }
}
