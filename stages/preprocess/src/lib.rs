//! The `preprocess` stage's algorithm (paper: "Pre-processing"), per frame:
//!
//! 1. [`detect`]: MoveNet MultiPose finds people (box, 17 COCO keypoints with scores); tiny people are
//!    skipped with a reason, at most `max_people` are kept (the most confident).
//! 2. BlazePose on a padded square crop of each person: 33 landmarks, metric world landmarks and the
//!    person's mask; [`masks`] resolves overlaps and bounds the masks by the selfie segmentation.
//! 3. [`fit`]: inverse kinematics on the world landmarks (pose, shape from bone lengths with a height
//!    prior), weak-perspective camera by linear least squares, scene translation from the scale and the
//!    focal length, then Levenberg-Marquardt on the 2D keypoints regularised towards the IK result.
//! 4. [`render`]: the 75-region part masks from the posed bodies (z-buffered, people occlude each
//!    other); [`heatmaps`]: keypoint heatmaps and the RGB person crop.
//!
//! [`Preprocessor::process`] runs it all on one image and returns a [`FrameResult`], which becomes the
//! stage's `People` ([`FrameResult::people`]) and `Meshes` ([`FrameResult::meshes`]) messages.

pub mod config;
pub mod fit;
pub mod hidden;
pub mod log;
pub mod masks;
pub mod render;
pub mod scene;
pub mod silhouette;
pub mod track;

use std::path::{Path, PathBuf};
use std::time::Instant;

use troupe_body::prior::PosePrior;
use troupe_body::BodyModel;
use troupe_nn::perception::{
    keypoint_heatmaps, rgb_crop, BlazePose, BoundingBox, Landmark, MoveNet, MoveNetOptions,
    MoveNetSize, Person, RgbImage, SelfieSegmentation, SquareCrop, CROP_SIZE, MOVENET_MAX_PEOPLE,
};
use troupe_nn::SessionOptions;
use troupe_schemas::{
    MeshKind, MeshesBuf, PeopleBuf, PeopleInfo, PersonArrays, PersonRecord, PinholeCamera,
};

pub use config::PreprocessConfig;
use fit::{BodyFit, FitOptions, Fitter, PersonObservation};
pub use track::{StreamPosition, Tracker, TrackingOptions};

/// The command that makes the body model files (from the repository root).
pub const BODY_MODEL_COMMAND: &str = "python3 tools/export_body_model.py";

/// Why the stage cannot start or process a frame.
#[derive(Debug, thiserror::Error)]
pub enum PreprocessError {
    #[error("preprocess config: {0}")]
    Config(String),
    #[error(transparent)]
    Model(#[from] troupe_nn::LoadError),
    #[error("body model file {} not found. Fix: make it with `{BODY_MODEL_COMMAND}` (from the repository root)", path.display())]
    BodyModelMissing { path: PathBuf },
    #[error(transparent)]
    BodyModel(#[from] troupe_body::LoadError),
    #[error(transparent)]
    Inference(#[from] troupe_nn::RunError),
    #[error("frame: {0}")]
    Image(#[from] troupe_nn::perception::ImageError),
    #[error("body fitting: {0}")]
    Params(#[from] troupe_body::ParamsError),
    #[error("a worker thread of the {0} failed")]
    Thread(&'static str),
    #[error("part masks: {0}")]
    Render(#[from] troupe_geometry::raster::RenderError),
}

/// Milliseconds spent in each part of [`Preprocessor::process`].
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    pub movenet_ms: f64,
    /// All people together (see `blazepose_per_person_ms`).
    pub blazepose_ms: f64,
    pub blazepose_per_person_ms: f64,
    /// Selfie segmentation and mask resolution.
    pub masks_ms: f64,
    /// The search for people MoveNet missed behind others (BlazePose on unexplained regions).
    pub hidden_ms: f64,
    /// Inverse kinematics, camera and 2D fit of all people.
    pub fitting_ms: f64,
    /// Posing the bodies (fit and output topology) and rendering the part masks.
    pub rendering_ms: f64,
    /// Heatmaps and crops.
    pub heatmaps_ms: f64,
    pub total_ms: f64,
    /// The people were followed from the frame before without MoveNet (`tracking.detect_every`).
    pub followed: bool,
}

/// One person of a frame, with everything the stage computed.
#[derive(Debug, Clone)]
pub struct PersonResult {
    pub person_id: u32,
    pub score: f32,
    pub bbox: BoundingBox,
    /// MoveNet's keypoints (pixels, score).
    pub keypoints_2d: [[f32; 3]; 17],
    /// BlazePose's crop and its 33 landmarks in image pixels.
    pub blazepose_crop: SquareCrop,
    pub landmarks: [Landmark; 33],
    /// BlazePose's world landmarks (metres, hip-centred) with visibility.
    pub landmarks_3d: [[f32; 4]; 33],
    pub fit: BodyFit,
    /// Frame-sized mask, 0 or 255.
    pub mask: Vec<u8>,
    /// Frame-sized part mask, region + 1.
    pub part_mask: Vec<u8>,
    /// `17 x heatmap_size x heatmap_size`.
    pub heatmaps: Vec<f32>,
    /// `crop_size x crop_size x 3`.
    pub crop: Vec<u8>,
    /// The output body mesh's vertices (camera frame, metres).
    pub mesh_vertices: Vec<[f32; 3]>,
    /// The fit topology's posed vertices (camera frame), for the ground check and logging.
    pub fit_vertices: Vec<[f32; 3]>,
}

/// Everything found in one frame.
#[derive(Debug, Clone)]
pub struct FrameResult {
    pub camera: PinholeCamera,
    pub width: usize,
    pub height: usize,
    pub persons: Vec<PersonResult>,
    /// Warnings about this frame (no people, too many, skipped people with the reason).
    pub warnings: Vec<String>,
    pub heatmap_size: usize,
    pub crop_size: usize,
    /// The scene everyone was placed in (`None` with `scene` off or nobody found).
    pub scene: Option<scene::Scene>,
    pub timings: Timings,
}

pub use troupe_schemas::person_color;

impl FrameResult {
    /// The `People` message.
    pub fn people(&self, bone_count: usize) -> PeopleBuf {
        let n = self.persons.len();
        let info = PeopleInfo {
            person_count: n as u32,
            keypoint_2d_count: 17,
            keypoint_3d_count: 33,
            bone_count: bone_count as u32,
            mask_width: self.width as u32,
            mask_height: self.height as u32,
            heatmap_size: self.heatmap_size as u32,
            crop_size: self.crop_size as u32,
            camera: self.camera,
        };
        let mut b = PeopleBuf::new(info);
        for p in &self.persons {
            let f = &p.fit;
            let shape: [f32; 6] = std::array::from_fn(|i| f.params.shape[i] as f32);
            let record = PersonRecord {
                person_id: p.person_id,
                score: p.score,
                bbox: [p.bbox.x0, p.bbox.y0, p.bbox.x1, p.bbox.y1],
                weak_camera: f.weak_camera,
                translation: f.root.map(|v| v as f32),
                global_rotation: f.params.global_rotation.map(|v| v as f32),
                shape,
                height_m: f.height_m as f32,
                reserved: [0; 2],
            };
            b.push(
                record,
                PersonArrays {
                    keypoints_2d: &p.keypoints_2d,
                    keypoints_3d: &p.landmarks_3d,
                    bone_rotations: &f.params.body_pose,
                    mask: &p.mask,
                    part_mask: &p.part_mask,
                    heatmaps: &p.heatmaps,
                    crop: &p.crop,
                },
            );
        }
        b
    }

    /// The `Meshes` message: one Body mesh per person (the output topology), labelled by region.
    pub fn meshes(&self, mesh_body: &BodyModel) -> MeshesBuf {
        let mut m = MeshesBuf::default();
        let labels: Vec<u16> = mesh_body
            .vertex_regions()
            .iter()
            .map(|&r| r as u16)
            .collect();
        for p in &self.persons {
            // by id: a tracked person keeps their colour across frames
            m.push(
                p.person_id,
                MeshKind::Body,
                person_color(p.person_id as usize),
                &p.mesh_vertices,
                mesh_body.faces(),
                Some(&labels),
                None,
            );
        }
        m
    }

    /// Ground-plane check: with `up` the people's mean up direction (camera frame), each person's
    /// lowest body point's height along `up`; returns the largest difference between two people (metres),
    /// or `None` for fewer than two people.
    pub fn ground_spread(&self) -> Option<f64> {
        if self.persons.len() < 2 {
            return None;
        }
        let mut up = nalgebra::Vector3::zeros();
        for p in &self.persons {
            up += fit::up_direction(p.fit.params.global_rotation);
        }
        let up = up.try_normalize(1e-9)?;
        let lows: Vec<f64> = self
            .persons
            .iter()
            .map(|p| {
                p.fit_vertices
                    .iter()
                    .map(|v| {
                        up.dot(&nalgebra::Vector3::new(
                            v[0] as f64,
                            v[1] as f64,
                            v[2] as f64,
                        ))
                    })
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let lo = lows.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = lows.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some(hi - lo)
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn load_body(path: &Path) -> Result<BodyModel, PreprocessError> {
    if !path.is_file() {
        return Err(PreprocessError::BodyModelMissing {
            path: path.to_path_buf(),
        });
    }
    Ok(BodyModel::load(path)?)
}

/// The loaded models and the fit's constants; one per stage, reused for every frame.
pub struct Preprocessor {
    pub config: PreprocessConfig,
    movenet: MoveNet,
    /// MoveNet at the other input size, for [`PreprocessConfig::second_pass`].
    movenet_second: Option<MoveNet>,
    blazepose: BlazePose,
    selfie: SelfieSegmentation,
    pub fit_body: BodyModel,
    pub mesh_body: BodyModel,
    fitter: Fitter,
    /// With `tracking`: the tracks of each stream.
    trackers: std::collections::HashMap<u32, Tracker>,
}

impl Preprocessor {
    /// Loads every model named by `config` (paths relative to `root`, usually the repository root).
    pub fn load(config: PreprocessConfig, root: &Path) -> Result<Self, PreprocessError> {
        config.check()?;
        let session = SessionOptions::with_threads(config.threads);
        let size = if config.movenet_size == 512 {
            MoveNetSize::S512
        } else {
            MoveNetSize::S256
        };
        let movenet = MoveNet::with_options(
            root.join(&config.movenet),
            movenet_options(&config, size),
            &session,
        )?;
        let movenet_second = if config.second_pass {
            let other = if size == MoveNetSize::S512 {
                MoveNetSize::S256
            } else {
                MoveNetSize::S512
            };
            Some(MoveNet::with_options(
                root.join(&config.movenet),
                movenet_options(&config, other),
                &session,
            )?)
        } else {
            None
        };
        let blazepose = BlazePose::load(root.join(&config.blazepose), &session)?;
        let selfie = SelfieSegmentation::load(root.join(&config.selfie), &session)?;
        let fit_body = load_body(&root.join(&config.fit_body))?;
        let mesh_body = if config.mesh_body == config.fit_body {
            fit_body.clone()
        } else {
            load_body(&root.join(&config.mesh_body))?
        };
        let mut fitter = Fitter::new(&fit_body)?;
        if config.ik_pose_prior_weight > 0.0 || config.fit_pose_prior_weight > 0.0 {
            let prior = PosePrior::load(root.join(&config.pose_prior))
                .map_err(|e| PreprocessError::Config(format!("pose_prior: {e}")))?;
            prior
                .check_bones(&fit_body)
                .map_err(|e| PreprocessError::Config(format!("pose_prior: {e}")))?;
            fitter = fitter.with_pose_prior(prior);
        }
        Ok(Self {
            config,
            movenet,
            movenet_second,
            blazepose,
            selfie,
            fit_body,
            mesh_body,
            fitter,
            trackers: Default::default(),
        })
    }

    fn fit_options(&self) -> FitOptions {
        FitOptions {
            ik_iterations: self.config.ik_iterations,
            fit_iterations: self.config.fit_iterations,
            min_keypoint_score: self.config.min_keypoint_score,
            min_landmark_visibility: self.config.min_landmark_visibility,
            prior_weight: self.config.fit_prior_weight,
            prior_height: self.config.prior_height,
            prior_age: self.config.prior_age,
            ik_pose_prior_weight: self.config.ik_pose_prior_weight,
            fit_pose_prior_weight: self.config.fit_pose_prior_weight,
            silhouette_weight: self.config.silhouette_weight,
            silhouette_shape_prior: self.config.silhouette_shape_prior,
            keypoint_robust_sigma: self.config.keypoint_robust_sigma,
        }
    }

    /// Runs the whole pre-processing on one RGB image seen by `camera`.
    pub fn process(
        &mut self,
        pixels: &[u8],
        width: usize,
        height: usize,
        camera: PinholeCamera,
    ) -> Result<FrameResult, PreprocessError> {
        self.process_in_stream(None, pixels, width, height, camera)
    }

    /// [`Self::process`] for a frame of a stream: with `tracking`, people get the ids of the
    /// stream's tracks, their tracks' statures and smoothed translations.
    pub fn process_in_stream(
        &mut self,
        position: Option<StreamPosition>,
        pixels: &[u8],
        width: usize,
        height: usize,
        camera: PinholeCamera,
    ) -> Result<FrameResult, PreprocessError> {
        let start = Instant::now();
        let image = RgbImage::new(pixels, width, height)?;
        let mut timings = Timings::default();
        let mut warnings = Vec::new();

        // the stream's tracks, and whom to follow without MoveNet in this frame
        let position = position.filter(|_| self.config.tracking);
        let mut tracker = position.map(|at| {
            self.trackers.remove(&at.stream_id).unwrap_or_else(|| {
                Tracker::new(self.config.track.clone(), self.config.min_keypoint_score)
            })
        });
        let follow = match (&tracker, position) {
            (Some(t), Some(at)) => t.follow(at.frame_index),
            _ => None,
        };
        let min_presence = self.config.track.min_presence;

        // 1. people (MoveNet, or the tracks followed), then 2. BlazePose per person; the selfie
        // segmentation, which needs neither, runs beside both on a second thread
        let (movenet, movenet_second) = (&mut self.movenet, &mut self.movenet_second);
        let blazepose = &mut self.blazepose;
        let selfie_model = &mut self.selfie;
        let config = &self.config;
        let (detected, poses, selfie, followed) = std::thread::scope(|scope| {
            let selfie = scope.spawn(move || {
                let t = Instant::now();
                (selfie_model.segment(image), ms(t))
            });
            if let Some(follow) = follow {
                // BlazePose in a box around each person's last landmarks; their keypoints and box
                // become this frame's landmarks
                let t = Instant::now();
                let mut kept = (Vec::new(), Vec::new(), Vec::new());
                let mut lost = false;
                for (id, p) in follow {
                    let bbox = clamp_box(&p.bbox, width, height);
                    let (crop, pose) = match blazepose.estimate_in_image(image, &bbox) {
                        Ok(x) => x,
                        Err(e) => {
                            return (Err(e.into()), Ok(Vec::new()), selfie_join(selfie), None)
                        }
                    };
                    let landmarks = pose.to_image(&crop).map(|l| [l.x, l.y, l.visibility]);
                    match track::landmark_person(&landmarks, p.score) {
                        Some(mut now) if pose.presence >= min_presence => {
                            now.bbox = clamp_box(&now.bbox, width, height);
                            kept.0.push(id);
                            kept.1.push(now);
                            kept.2.push((crop, pose));
                        }
                        _ => lost = true,
                    }
                }
                timings.blazepose_ms = ms(t);
                let (ids, people, poses) = kept;
                return (
                    Ok(people),
                    Ok(poses),
                    selfie_join(selfie),
                    Some((ids, lost)),
                );
            }
            let t = Instant::now();
            let people = (|| {
                let mut detected = drop_weak_duplicates(movenet.detect(image)?, config);
                if let Some(second) = movenet_second.as_mut() {
                    let extra = merge_second_pass(&detected, second.detect(image)?, config);
                    detected.extend(extra);
                    detected.sort_by(|a, b| b.score.total_cmp(&a.score));
                }
                Ok::<_, PreprocessError>(detected)
            })();
            timings.movenet_ms = ms(t);
            let (people, poses) = match people {
                Ok(detected) => {
                    let people = select_people(detected, config, &mut warnings);
                    let t = Instant::now();
                    let poses: Result<Vec<_>, _> = people
                        .iter()
                        .map(|p| blazepose.estimate_in_image(image, &p.bbox))
                        .collect();
                    timings.blazepose_ms = ms(t);
                    (Ok(people), poses)
                }
                Err(e) => (Err(e), Ok(Vec::new())),
            };
            (people, poses, selfie_join(selfie), None)
        });
        let mut people = detected?;
        let selfie = (!people.is_empty()).then_some(selfie);
        let mut poses = poses?;
        timings.blazepose_per_person_ms = timings.blazepose_ms / people.len().max(1) as f64;
        let t = Instant::now();
        // the selfie mask and each person's BlazePose mask, kept for the search for hidden people
        let mut segmentation = None;
        let mut masks = match selfie {
            None => Vec::new(),
            Some(joined) => {
                let (selfie, selfie_ms) = joined?;
                let selfie = selfie?;
                let probabilities: Vec<_> = poses
                    .iter()
                    .map(|(crop, pose)| crop.mask_to_image(&pose.mask, width, height))
                    .collect();
                let m = masks::resolve_masks(
                    &probabilities,
                    &selfie,
                    self.config.mask_threshold,
                    self.config.selfie_threshold,
                );
                for (i, a) in m.selfie_agreement.iter().enumerate() {
                    if let (true, Some(a)) = (m.from_blazepose[i], a) {
                        warnings.push(format!(
                            "person {i}: the selfie segmentation sees {:.0} % of their BlazePose \
                             mask as person: their mask is BlazePose's alone",
                            100.0 * a
                        ));
                    }
                }
                timings.masks_ms = selfie_ms;
                segmentation = Some((selfie, probabilities));
                m.masks
            }
        };
        timings.masks_ms += ms(t);

        // 2b. track ids (from the boxes and keypoints, before fitting: the fit uses the track)
        let followed_frame = followed.is_some();
        let mut ids: Vec<u32> = match (&mut tracker, position, followed) {
            (Some(t), Some(at), Some((ids, lost))) => {
                t.followed(at.frame_index, &ids, &people, lost);
                ids
            }
            (Some(t), Some(at), None) => {
                let min_score = self.config.min_keypoint_score;
                let seen =
                    track::appearances(image.data(), width, height, &masks, &people, min_score);
                t.assign_seen(at.frame_index, &people, &seen)
            }
            _ => (0..people.len() as u32).collect(),
        };
        timings.followed = followed_frame;

        // 3. bodies, people in parallel
        let t = Instant::now();
        let options = self.fit_options();
        let mut observations: Vec<PersonObservation> = people
            .iter()
            .zip(&poses)
            .map(|(p, (crop, pose))| observe(p, crop, pose, width, height, &self.config))
            .collect();
        let (fitter, fit_body, mesh_body) = (&self.fitter, &self.fit_body, &self.mesh_body);
        let same_body = self.config.mesh_body == self.config.fit_body;
        // what each person's track knows: its girth, and its last fit to start from (with fewer
        // iterations)
        let frame_index = position.map(|at| at.frame_index);
        let mut track_priors: Vec<(fit::TrackPrior, FitOptions)> = ids
            .iter()
            .map(|&id| {
                let (Some(t), Some(frame)) = (&tracker, frame_index) else {
                    return (fit::TrackPrior::default(), options);
                };
                let prior = fit::TrackPrior {
                    girth: t.shape_prior(id),
                    warm_start: t.warm_start(id, frame).cloned(),
                };
                let mut o = options;
                if prior.warm_start.is_some() {
                    o.ik_iterations = self.config.track.warm_ik_iterations;
                    o.fit_iterations = self.config.track.warm_fit_iterations;
                }
                (prior, o)
            })
            .collect();
        let items: Vec<usize> = (0..observations.len()).collect();
        let mut fits = par_map(&items, self.config.workers, |&i| {
            let (prior, o) = &track_priors[i];
            Ok::<_, PreprocessError>(fitter.fit_tracked(
                fit_body,
                &camera,
                &observations[i],
                o,
                prior,
            )?)
        })?;
        // 3a. people MoveNet missed behind those fitted (`find_hidden`; not while tracking)
        if let (true, None, Some((selfie, probabilities))) =
            (self.config.find_hidden, &tracker, segmentation.as_mut())
        {
            let t_hidden = Instant::now();
            let posed = par_map(&fits, self.config.workers, |f| {
                Ok::<_, PreprocessError>(render::labelled_mesh(
                    fit_body,
                    &fit_body.pose(&f.params)?.vertices,
                ))
            })?;
            let bodies = render::part_masks(&camera, &posed)?;
            let before = people.len();
            find_hidden(
                &mut self.movenet,
                &mut self.blazepose,
                image,
                selfie,
                &bodies,
                (&mut people, &mut poses, probabilities),
                &self.config,
            )?;
            for i in before..people.len() {
                let (crop, pose) = &poses[i];
                observations.push(observe(&people[i], crop, pose, width, height, &self.config));
                ids.push(i as u32);
                track_priors.push((fit::TrackPrior::default(), options));
                fits.push(fitter.fit_tracked(
                    fit_body,
                    &camera,
                    &observations[i],
                    &options,
                    &fit::TrackPrior::default(),
                )?);
            }
            if people.len() > before {
                masks = masks::resolve_masks(
                    probabilities,
                    selfie,
                    self.config.mask_threshold,
                    self.config.selfie_threshold,
                )
                .masks;
            }
            timings.hidden_ms = ms(t_hidden);
        }
        // 3b. one scene for everyone: common ground, stature priors, then each body fitted again in it
        let mut scene = None;
        if self.config.scene && !fits.is_empty() {
            let posed = par_map(&fits, self.config.workers, |f| {
                Ok::<_, PreprocessError>(fit_body.pose(&f.params)?.vertices)
            })?;
            let occlusions =
                if self.config.occlusion_order && fits.len() > 1 && masks.len() == fits.len() {
                    let silhouettes = par_map(&posed, self.config.workers, |v| {
                        let mesh = render::labelled_mesh(fit_body, v);
                        let mut one = render::part_masks(&camera, std::slice::from_ref(&mesh))?;
                        Ok::<_, PreprocessError>(one.pop().unwrap_or_default())
                    })?;
                    scene::occlusions(&silhouettes, &masks)
                } else {
                    Vec::new()
                };
            let min_score = self.config.min_keypoint_score;
            let in_scene: Vec<scene::PersonInScene> = fits
                .iter()
                .zip(posed)
                .zip(&observations)
                .zip(&people)
                .zip(&ids)
                .map(|((((f, vertices), obs), p), id)| {
                    // feet seen: an ankle found, and the person not cut by the bottom border
                    let feet = (obs.keypoints_2d[15][2] >= min_score
                        || obs.keypoints_2d[16][2] >= min_score)
                        && p.bbox.y1 < height as f32 - 2.0;
                    scene::PersonInScene {
                        stature_m: f.height_m,
                        depth_m: f.root[2],
                        body_on_ground: feet.then_some(vertices),
                        track_stature: tracker.as_ref().and_then(|t| t.stature_prior(*id)),
                    }
                })
                .collect();
            let solved = scene::solve(&in_scene, &occlusions, &self.config.scene_options());
            let items: Vec<usize> = (0..fits.len()).collect();
            let first = &fits;
            let silhouettes = if options.silhouette_weight > 0.0 && masks.len() == fits.len() {
                par_map(&items, self.config.workers, |&i| {
                    let b = &people[i].bbox;
                    let bbox = [b.x0, b.y0, b.x1, b.y1];
                    Ok::<_, PreprocessError>(silhouette::Silhouette::new(
                        &masks, i, width, height, bbox,
                    ))
                })?
            } else {
                vec![None; fits.len()]
            };
            fits = par_map(&items, self.config.workers, |&i| {
                Ok::<_, PreprocessError>(fitter.refit_in_scene(
                    fit_body,
                    &camera,
                    &observations[i],
                    &track_priors[i].1,
                    &first[i],
                    solved.scales[i],
                    solved.up,
                    silhouettes[i].as_ref(),
                )?)
            })?;
            scene = Some(solved);
        }
        // 3c. the tracks learn their people's statures; translations are smoothed over time
        if let (Some(t), Some(at)) = (&mut tracker, position) {
            for (f, &id) in fits.iter_mut().zip(&ids) {
                if self.config.scene {
                    t.observe_stature(id, f.height_m);
                }
                t.observe_shape(id, fit::GIRTH_PHENOTYPES.map(|q| f.free_shape[q]));
                t.observe_fit(id, at.frame_index, &f.ik_params);
                t.smooth_pose(id, at.time_s, &mut f.params);
                let smoothed = t.smooth_translation(id, at.time_s, f.root);
                for (a, s) in smoothed.iter().enumerate() {
                    let delta = s - f.root[a];
                    f.root[a] += delta;
                    f.params.translation[a] += delta;
                }
            }
        }
        let fits: Vec<_> = observations
            .iter()
            .map(|o| o.landmarks_3d)
            .zip(fits)
            .collect();
        timings.fitting_ms = ms(t);

        // 4. meshes and part masks
        let t = Instant::now();
        let posed = par_map(&fits, self.config.workers, |(_, f)| {
            let posed = fit_body.pose(&f.params)?;
            let mesh = render::labelled_mesh(fit_body, &posed.vertices);
            let out = if same_body {
                posed.vertices
            } else {
                mesh_body.pose(&f.params)?.vertices
            };
            let out: Vec<[f32; 3]> = out
                .iter()
                .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
                .collect();
            Ok::<_, PreprocessError>((mesh, out))
        })?;
        let (fit_meshes, output_vertices): (Vec<_>, Vec<_>) = posed.into_iter().unzip();
        let part_masks = render::part_masks(&camera, &fit_meshes)?;
        timings.rendering_ms = ms(t);

        // 5. heatmaps and crops
        let t = Instant::now();
        let hs = self.config.heatmap_size as usize;
        let cs = self.config.crop_size as usize;
        let mut persons = Vec::with_capacity(people.len());
        let parts = people
            .into_iter()
            .zip(poses)
            .zip(fits)
            .zip(masks)
            .zip(part_masks)
            .zip(output_vertices)
            .zip(fit_meshes);
        for (i, ((((((p, (bcrop, pose)), (l3, fit)), mask), part), verts), fm)) in parts.enumerate()
        {
            let crop = SquareCrop::around(&p.bbox, 0.25, cs);
            let kp: [[f32; 3]; 17] =
                std::array::from_fn(|k| [p.keypoints[k].x, p.keypoints[k].y, p.keypoints[k].score]);
            persons.push(PersonResult {
                person_id: ids[i],
                score: p.score,
                bbox: p.bbox,
                heatmaps: keypoint_heatmaps(
                    &kp,
                    &crop,
                    hs,
                    self.config.heatmap_sigma,
                    self.config.min_keypoint_score,
                ),
                crop: rgb_crop(image, &crop),
                keypoints_2d: kp,
                landmarks: pose.to_image(&bcrop),
                blazepose_crop: bcrop,
                landmarks_3d: l3,
                fit,
                mask,
                part_mask: part,
                mesh_vertices: verts,
                fit_vertices: fm.positions,
            });
        }
        timings.heatmaps_ms = ms(t);
        if let (Some(mut t), Some(at)) = (tracker, position) {
            for p in &persons {
                let landmarks = p.landmarks.map(|l| [l.x, l.y, l.visibility]);
                t.observe_pose(p.person_id, landmarks, p.score);
            }
            self.trackers.insert(at.stream_id, t);
        }
        timings.total_ms = ms(start);
        if persons.is_empty() {
            warnings.push("no person found in the frame: People and Meshes are empty".into());
        }
        debug_assert_eq!(CROP_SIZE, 256);
        Ok(FrameResult {
            camera,
            width,
            height,
            persons,
            warnings,
            heatmap_size: hs,
            crop_size: cs,
            scene,
            timings,
        })
    }
}

/// `f` over `items` on up to `workers` threads (interleaved), results in order; the first error wins.
fn par_map<T: Sync, R: Send, E: Send + From<PreprocessError>>(
    items: &[T],
    workers: usize,
    f: impl Fn(&T) -> Result<R, E> + Sync,
) -> Result<Vec<R>, E> {
    let workers = workers.clamp(1, items.len().max(1));
    if workers == 1 {
        return items.iter().map(&f).collect();
    }
    let f = &f;
    let parts: Vec<Vec<(usize, Result<R, E>)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                scope.spawn(move || {
                    (w..items.len())
                        .step_by(workers)
                        .map(|i| (i, f(&items[i])))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect()
    });
    let mut out: Vec<Option<Result<R, E>>> = (0..items.len()).map(|_| None).collect();
    for (i, r) in parts.into_iter().flatten() {
        out[i] = Some(r);
    }
    out.into_iter()
        .map(|r| r.unwrap_or_else(|| Err(PreprocessError::Thread("body fitting").into())))
        .collect()
}

/// `b` within the image.
fn clamp_box(b: &BoundingBox, width: usize, height: usize) -> BoundingBox {
    let (w, h) = (width as f32, height as f32);
    BoundingBox {
        x0: b.x0.clamp(0.0, w),
        y0: b.y0.clamp(0.0, h),
        x1: b.x1.clamp(0.0, w),
        y1: b.y1.clamp(0.0, h),
    }
}

type SelfieResult = (
    Result<troupe_nn::perception::Mask, troupe_nn::RunError>,
    f64,
);

fn selfie_join(
    h: std::thread::ScopedJoinHandle<'_, SelfieResult>,
) -> Result<SelfieResult, PreprocessError> {
    h.join()
        .map_err(|_| PreprocessError::Thread("selfie segmentation"))
}

/// Share of the unexplained pixels in a hidden person's box that their mask must explain.
const HIDDEN_MIN_SHARE: f32 = 0.3;

/// Adds the people MoveNet missed behind others ([`hidden`]). The pixels that the selfie
/// segmentation sees as a person and no fitted body covers (`bodies`, grown by a rim for clothes)
/// are evidence of someone not found; when enough of them form a region, the fitted bodies are
/// painted out of the image and MoveNet runs on it again: the person behind is no longer out-scored
/// by the one in front. A new person is kept when enough unexplained pixels lie in their box,
/// BlazePose (on the real image, in that box) is confident (`hidden_min_presence`) and does not
/// lock onto someone found, and its mask explains at least [`HIDDEN_MIN_SHARE`] of those pixels;
/// within `max_people`. Their keypoints are BlazePose's: MoveNet's on the painted image place
/// the parts painted over badly.
fn find_hidden(
    movenet: &mut MoveNet,
    blazepose: &mut BlazePose,
    image: RgbImage<'_>,
    selfie: &troupe_nn::perception::Mask,
    bodies: &[Vec<u8>],
    (people, poses, probabilities): (
        &mut Vec<Person>,
        &mut Vec<(SquareCrop, troupe_nn::perception::PoseLandmarks)>,
        &mut Vec<troupe_nn::perception::Mask>,
    ),
    config: &PreprocessConfig,
) -> Result<(), PreprocessError> {
    if people.is_empty() || people.len() >= config.max_people {
        return Ok(());
    }
    let (w, h) = (image.width(), image.height());
    let mut heights: Vec<f32> = people.iter().map(|p| p.bbox.height()).collect();
    heights.sort_by(f32::total_cmp);
    let person_height = heights[heights.len() / 2];
    // a person's silhouette covers about a quarter of its height squared: regions of at least a
    // tenth of that
    let min_area = ((0.025 * person_height * person_height) as usize).max(64);
    let rim = (HIDDEN_RIM * person_height).round() as usize;
    let covered = hidden::dilate(
        &(0..w * h)
            .map(|i| bodies.iter().any(|b| b[i] > 0))
            .collect::<Vec<bool>>(),
        w,
        h,
        rim,
    );
    let explained = [troupe_nn::perception::Mask {
        width: w,
        height: h,
        data: covered.iter().map(|&c| c as u8 as f32).collect(),
    }];
    let regions =
        hidden::unexplained_regions(selfie, &explained, config.selfie_threshold, 0.5, min_area);
    if regions.is_empty() {
        return Ok(());
    }
    let painted = hidden::paint_out(image.data(), w, h, &covered);
    let painted = RgbImage::new(&painted, w, h)?;
    let found = people.len();
    for c in drop_weak_duplicates(movenet.detect(painted)?, config) {
        if people.len() >= config.max_people {
            break;
        }
        if c.bbox.height() < config.min_person_height_px
            || people
                .iter()
                .any(|q| keypoints_coincide(&c, q, 0.15, config.min_keypoint_score))
        {
            continue;
        }
        let support =
            hidden::unexplained_count(&c.bbox, selfie, &explained, config.selfie_threshold, 0.5);
        if support < min_area {
            continue;
        }
        // on the painted image: on the real one BlazePose locks onto the person in front
        let (crop, pose) = blazepose.estimate_in_image(painted, &c.bbox)?;
        if pose.presence < config.hidden_min_presence {
            continue;
        }
        let Some(person) = hidden::person_from_landmarks(
            &pose.to_image(&crop),
            pose.presence,
            config.min_landmark_visibility,
            w,
            h,
        ) else {
            continue;
        };
        // it may still have found the person in front again
        if person.bbox.height() < config.min_person_height_px
            || people[..found]
                .iter()
                .any(|q| keypoints_coincide(&person, q, 0.05, config.min_keypoint_score))
        {
            continue;
        }
        let mask = crop.mask_to_image(&pose.mask, w, h);
        let share = hidden::explained_share(
            &mask,
            &c.bbox,
            selfie,
            &explained,
            config.selfie_threshold,
            0.5,
        );
        if share < HIDDEN_MIN_SHARE {
            continue;
        }
        people.push(person);
        poses.push((crop, pose));
        probabilities.push(mask);
    }
    Ok(())
}

/// The rim around the fitted bodies, in person heights, that counts as theirs in the search for
/// hidden people (clothes and hair stand out of the body).
const HIDDEN_RIM: f32 = 0.03;

/// What the fits see of a person: MoveNet's keypoints (in the body's convention), BlazePose's
/// landmarks (those outside the image, guesses, get visibility 0), the box height.
fn observe(
    p: &Person,
    crop: &SquareCrop,
    pose: &troupe_nn::perception::PoseLandmarks,
    width: usize,
    height: usize,
    config: &PreprocessConfig,
) -> PersonObservation {
    // landmarks outside the image (a person cut by the border) are guesses: not used by
    // the IK
    let in_image_px = pose.to_image(crop);
    let in_image =
        in_image_px.map(|l| l.x >= 0.0 && l.y >= 0.0 && l.x < width as f32 && l.y < height as f32);
    PersonObservation {
        keypoints_2d: fit::to_body_convention(
            &usable_keypoints(p, width, height),
            config.min_keypoint_score,
        ),
        landmarks_3d: std::array::from_fn(|i| {
            let w = pose.world[i];
            let v = if in_image[i] {
                pose.landmarks[i].visibility
            } else {
                0.0
            };
            [w[0], w[1], w[2], v]
        }),
        landmarks_2d: std::array::from_fn(|i| {
            let l = in_image_px[i];
            [l.x, l.y, if in_image[i] { l.visibility } else { 0.0 }]
        }),
        box_height: p.bbox.height(),
    }
}

/// Keeps the people the stage fits: not tiny, at most `max_people`, best first.
pub fn select_people(
    detected: Vec<Person>,
    config: &PreprocessConfig,
    warnings: &mut Vec<String>,
) -> Vec<Person> {
    if detected.len() >= MOVENET_MAX_PEOPLE {
        warnings.push(format!(
            "MoveNet found {MOVENET_MAX_PEOPLE} people, the most it can: the image may hold more; \
             only the {MOVENET_MAX_PEOPLE} most confident are considered"
        ));
    }
    let mut kept = Vec::new();
    for p in detected {
        if p.bbox.height() < config.min_person_height_px {
            warnings.push(format!(
                "skipped a person (score {:.2}) at x {:.0}..{:.0}, y {:.0}..{:.0}: {:.0} px tall, under \
                 min_person_height_px = {}",
                p.score,
                p.bbox.x0,
                p.bbox.x1,
                p.bbox.y0,
                p.bbox.y1,
                p.bbox.height(),
                config.min_person_height_px
            ));
            continue;
        }
        if kept.len() == config.max_people {
            warnings.push(format!(
                "more than max_people = {} people: kept the {} most confident, dropped one of score {:.2}",
                config.max_people, config.max_people, p.score
            ));
            continue;
        }
        kept.push(p);
    }
    kept
}

/// Whether `a` and `b` are the same person: boxes overlapping by more than `max_overlap`, or the
/// median distance of their keypoints confident in both under 15 % of the taller box.
pub fn same_person(a: &Person, b: &Person, max_overlap: f32, min_keypoint_score: f32) -> bool {
    a.bbox.iou(&b.bbox) > max_overlap || keypoints_coincide(a, b, 0.15, min_keypoint_score)
}

/// Whether the median distance of the keypoints confident in both (at least 3) is under `share` of
/// the taller box.
fn keypoints_coincide(a: &Person, b: &Person, share: f32, min_keypoint_score: f32) -> bool {
    let mut d: Vec<f32> = a
        .keypoints
        .iter()
        .zip(&b.keypoints)
        .filter(|(p, q)| p.score >= min_keypoint_score && q.score >= min_keypoint_score)
        .map(|(p, q)| (p.x - q.x).hypot(p.y - q.y))
        .collect();
    if d.len() < 3 {
        return false;
    }
    d.sort_by(f32::total_cmp);
    d[d.len() / 2] < share * a.bbox.height().max(b.bbox.height())
}

/// MoveNet's options at input `size` from the stage's config (both passes).
fn movenet_options(config: &PreprocessConfig, size: MoveNetSize) -> MoveNetOptions {
    MoveNetOptions {
        size,
        min_person_score: config.min_person_score,
        weak_person_score: config.weak_person_score,
        weak_person_keypoints: config.weak_person_keypoints,
        weak_keypoint_score: config.min_keypoint_score,
        max_overlap: config.max_overlap,
    }
}

/// MoveNet's people without the weakly scored ones ([`PreprocessConfig::weak_person_keypoints`])
/// that are another row of someone kept ([`same_person`]: MoveNet also returns a person a second
/// time, scored low, with the same keypoints and a box leaning over a neighbour). `people` is
/// sorted best first, as MoveNet returns it.
pub fn drop_weak_duplicates(people: Vec<Person>, config: &PreprocessConfig) -> Vec<Person> {
    let mut kept: Vec<Person> = Vec::with_capacity(people.len());
    for p in people {
        let weak = p.score < config.min_person_score;
        if weak
            && kept
                .iter()
                .any(|q| same_person(&p, q, config.max_overlap, config.min_keypoint_score))
        {
            continue;
        }
        kept.push(p);
    }
    kept
}

/// The people of MoveNet's second pass ([`PreprocessConfig::second_pass`]) that the first did not
/// find ([`same_person`]) and that score at least `second_pass_min_score`.
pub fn merge_second_pass(
    first: &[Person],
    second: Vec<Person>,
    config: &PreprocessConfig,
) -> Vec<Person> {
    let mut extra: Vec<Person> = Vec::new();
    for p in second {
        let known = first
            .iter()
            .chain(&extra)
            .any(|q| same_person(&p, q, config.max_overlap, config.min_keypoint_score));
        if !known && p.score >= config.second_pass_min_score {
            extra.push(p);
        }
    }
    extra
}

/// MoveNet's keypoints for fitting: keypoints outside the image (a person cut by the border) get score
/// 0, so that only keypoints seen in the image count.
fn usable_keypoints(p: &Person, width: usize, height: usize) -> [[f32; 3]; 17] {
    std::array::from_fn(|k| {
        let kp = p.keypoints[k];
        let inside = kp.x >= 0.0 && kp.y >= 0.0 && kp.x < width as f32 && kp.y < height as f32;
        [kp.x, kp.y, if inside { kp.score } else { 0.0 }]
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use troupe_nn::perception::Keypoint;

    fn person(score: f32, height: f32) -> Person {
        Person {
            bbox: BoundingBox {
                x0: 10.0,
                y0: 10.0,
                x1: 10.0 + height / 3.0,
                y1: 10.0 + height,
            },
            keypoints: [Keypoint {
                x: 0.0,
                y: 0.0,
                score: 0.5,
            }; 17],
            score,
        }
    }

    fn standing(x: f32, score: f32) -> Person {
        // a 300 px tall person whose keypoints run down a vertical line at x
        let mut p = person(score, 300.0);
        p.bbox.x0 = x - 50.0;
        p.bbox.x1 = x + 50.0;
        for (k, kp) in p.keypoints.iter_mut().enumerate() {
            *kp = Keypoint {
                x,
                y: 10.0 + 17.0 * k as f32,
                score: 0.8,
            };
        }
        p
    }

    #[test]
    fn the_second_pass_adds_only_people_not_found_and_confident_enough() {
        let config = PreprocessConfig::default();
        let first = vec![standing(100.0, 0.9)];
        // the same person again with a wider box (IoU under 0.5) but the same keypoints
        let mut again = standing(100.0, 0.6);
        again.bbox.x0 -= 120.0;
        again.bbox.x1 += 120.0;
        assert!(again.bbox.iou(&first[0].bbox) < config.max_overlap);
        // someone else, overlapping the first's box a little; and a weak detection
        let other = standing(170.0, 0.4);
        let weak = standing(400.0, 0.1);
        let extra = merge_second_pass(&first, vec![again, other.clone(), weak], &config);
        assert_eq!(extra.len(), 1);
        assert_eq!(extra[0].bbox, other.bbox);
    }

    #[test]
    fn a_weak_row_repeating_someone_kept_is_dropped() {
        let config = PreprocessConfig::default();
        // a person, a low-scored second row of them (the same keypoints, a box leaning aside),
        // and a low-scored person elsewhere
        let first = standing(100.0, 0.6);
        let mut again = standing(100.0, 0.12);
        again.bbox.x0 -= 120.0;
        assert!(again.bbox.iou(&first.bbox) < config.max_overlap);
        let elsewhere = standing(400.0, 0.12);
        let kept = drop_weak_duplicates(vec![first.clone(), again, elsewhere.clone()], &config);
        let boxes: Vec<BoundingBox> = kept.iter().map(|p| p.bbox).collect();
        assert_eq!(boxes, vec![first.bbox, elsewhere.bbox]);
        // a well-scored row is never dropped by it (MoveNet's own suppression is by box)
        let strong_again = standing(100.0, 0.5);
        assert_eq!(
            drop_weak_duplicates(vec![first, strong_again], &config).len(),
            2
        );
    }

    #[test]
    fn tiny_people_are_skipped_and_at_most_max_people_kept() {
        let config = PreprocessConfig {
            max_people: 3,
            ..PreprocessConfig::default()
        };
        let detected = vec![
            person(0.9, 200.0),
            person(0.8, 20.0),
            person(0.7, 100.0),
            person(0.6, 40.0),
            person(0.5, 33.0),
            person(0.4, 300.0),
        ];
        let mut warnings = Vec::new();
        let kept = select_people(detected, &config, &mut warnings);
        let scores: Vec<f32> = kept.iter().map(|p| p.score).collect();
        assert_eq!(scores, vec![0.9, 0.7, 0.6]);
        assert!(warnings
            .iter()
            .any(|w| w.contains("MoveNet found 6 people")));
        assert!(warnings
            .iter()
            .any(|w| w.contains("20 px tall, under min_person_height_px = 32")));
        assert_eq!(
            warnings
                .iter()
                .filter(|w| w.contains("more than max_people"))
                .count(),
            2
        );
    }

    #[test]
    fn keypoints_outside_the_image_are_not_used() {
        let mut p = person(0.9, 100.0);
        p.keypoints[15] = Keypoint {
            x: 50.0,
            y: 500.0,
            score: 0.9,
        };
        p.keypoints[3] = Keypoint {
            x: 50.0,
            y: 50.0,
            score: 0.9,
        };
        let k = usable_keypoints(&p, 640, 480);
        assert_eq!(k[15][2], 0.0);
        assert_eq!(k[3][2], 0.9);
    }
}
