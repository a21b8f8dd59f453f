//! The `oracle` stage's work: ground truth of a `troupe synth` scene in place of `preprocess`'s
//! estimates, for evaluation and experiments.
//!
//! For a frame whose image is a scene's `rgb.png` ([`troupe_schemas::Frame::name`] is its path; the
//! scene folder is its parent), [`Oracle::process`] gives:
//! - `People`: each person's body parameters in the camera frame (optionally disturbed by
//!   Gaussian noise, see [`OracleConfig`]), the box of the projected body, the 17 COCO keypoints
//!   projected from the posed body (Anny's first 17 keypoints, as `preprocess` fits them), masks
//!   from `instance.png`, part masks from `parts.png` and `instance.png`, keypoint heatmaps and
//!   crops made as `preprocess` makes them;
//! - `Meshes`: each person's 12k body labelled by region (`mesh = "body"`: the scene's
//!   `person<k>_body.ply` moved into the camera frame, or the disturbed parameters posed when there
//!   is noise) or the clothed ground-truth mesh (`mesh = "clothed"`), in the camera frame;
//! - `Contacts`: every pair of people with probability 1 (in contact) or 0, and the ground-truth
//!   segmentation and 75 x 75 signature (never disturbed).

use std::path::{Path, PathBuf};

use troupe_body::{BodyModel, BodyParams};
use troupe_geometry::TriMesh;
use troupe_nn::perception::{keypoint_heatmaps, rgb_crop, BoundingBox, RgbImage, SquareCrop};
use troupe_schemas::{
    person_color, ContactsBuf, MeshKind, MeshesBuf, PairRecord, PeopleBuf, PeopleInfo,
    PersonArrays, PersonRecord, PinholeCamera,
};
use troupe_synth::rng::Rng;
use troupe_synth::truth::{
    region_contacts, segmentation_of, signature_of, ContactTruth, SceneTruth,
};

/// Colour of the vertices of contact regions in the logged meshes.
pub const CONTACT_COLOR: [u8; 4] = [255, 230, 0, 255];

/// Which ground-truth mesh the stage sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MeshChoice {
    /// The posed parametric body (12,272 vertices, region labels), disturbed with the parameters.
    Body,
    /// The clothed ground-truth mesh (`person<k>_clothed.ply`).
    Clothed,
}

/// The stage's config.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OracleConfig {
    /// The body model that poses the parameters (the one `troupe synth` used).
    pub body_model: PathBuf,
    /// `"body"` or `"clothed"`.
    pub mesh: MeshChoice,
    /// Standard deviation (radians) of the Gaussian noise added to every component of the global
    /// rotation and of every body-pose axis-angle vector (the paper's pose-perturbation
    /// experiment); 0 sends the truth.
    pub pose_noise_rad: f64,
    /// Standard deviation (metres) of the Gaussian noise added to each root translation component.
    pub translation_noise_m: f64,
    /// Seed of the noise; the noise of a frame depends on the seed and the scene (category and
    /// index) alone.
    pub seed: u64,
    /// Side of each keypoint heatmap (as `preprocess`).
    pub heatmap_size: u32,
    /// Standard deviation of each heatmap's Gaussian, heatmap pixels.
    pub heatmap_sigma: f32,
    /// Side of each person's RGB crop.
    pub crop_size: u32,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            body_model: "models/body/anny_notoes.safetensors".into(),
            mesh: MeshChoice::Body,
            pose_noise_rad: 0.0,
            translation_noise_m: 0.0,
            seed: 0,
            heatmap_size: 64,
            heatmap_sigma: 2.0,
            crop_size: 256,
        }
    }
}

/// Why the stage cannot start or process a frame.
#[derive(Debug, thiserror::Error)]
pub enum OracleError {
    /// A config value is out of range.
    #[error("config: {0}")]
    Config(String),
    /// The body model could not be loaded.
    #[error("{path}: cannot load the body model: {why} (the file is made by `python3 tools/export_body_model.py`)")]
    Model {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The frame does not come from a synth scene folder, or the folder is damaged.
    #[error("frame {image}: not a `troupe synth` scene image ({why}); the oracle needs the `rgb.png` of a scene folder")]
    NotAScene {
        /// The frame's image path.
        image: String,
        /// What is missing.
        why: String,
    },
    /// A ground-truth file is unreadable or does not match the scene.
    #[error("{path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// Posing a body failed.
    #[error("{path}: person {person}: cannot pose the body: {why}")]
    Pose {
        /// The scene's `scene.json`.
        path: PathBuf,
        /// Which person.
        person: usize,
        /// Why.
        why: String,
    },
}

impl OracleConfig {
    /// Checks values that serde cannot.
    pub fn check(&self) -> Result<(), OracleError> {
        let bad = |m: String| Err(OracleError::Config(m));
        if !(self.pose_noise_rad >= 0.0 && self.pose_noise_rad.is_finite()) {
            return bad(format!(
                "`pose_noise_rad` = {} must be >= 0",
                self.pose_noise_rad
            ));
        }
        if !(self.translation_noise_m >= 0.0 && self.translation_noise_m.is_finite()) {
            return bad(format!(
                "`translation_noise_m` = {} must be >= 0",
                self.translation_noise_m
            ));
        }
        if self.mesh == MeshChoice::Clothed
            && (self.pose_noise_rad > 0.0 || self.translation_noise_m > 0.0)
        {
            return bad("noise disturbs the bodies, not the clothed meshes: use `mesh = \"body\"` with `pose_noise_rad` or `translation_noise_m`".into());
        }
        if self.heatmap_size == 0 || self.crop_size == 0 {
            return bad("`heatmap_size` and `crop_size` must be positive".into());
        }
        if self.heatmap_sigma.is_nan() || self.heatmap_sigma <= 0.0 {
            return bad("`heatmap_sigma` must be positive".into());
        }
        Ok(())
    }
}

/// One person of an oracle frame.
#[derive(Debug, Clone)]
pub struct OraclePerson {
    /// The (possibly disturbed) parameters sent, camera frame.
    pub params: BodyParams,
    /// The undisturbed camera-frame parameters.
    pub truth: BodyParams,
    /// Box of the projected body (pixels, clipped to the image): x0, y0, x1, y1.
    pub bbox: [f32; 4],
    /// 17 COCO keypoints projected from the posed body: pixels and 1 (0 outside the image or
    /// behind the camera).
    pub keypoints_2d: [[f32; 3]; 17],
    /// The mesh sent (camera frame): vertex labels are regions.
    pub mesh: TriMesh,
    /// Regions of this person in contact with anyone (ground truth, camera frame).
    pub contact_regions: Vec<u16>,
    /// Frame-sized mask (0 or 255) and part mask (region + 1).
    pub mask: Vec<u8>,
    pub part_mask: Vec<u8>,
    pub heatmaps: Vec<f32>,
    pub crop: Vec<u8>,
    pub height_m: f32,
}

/// Everything the stage sends and logs for one frame.
#[derive(Debug, Clone)]
pub struct OracleFrame {
    pub truth: SceneTruth,
    /// The ground-truth contacts in the camera frame ([`SceneTruth::camera_frame_contacts`]: the
    /// same definition and frame `troupe eval` scores with), never disturbed.
    pub contacts: Vec<ContactTruth>,
    pub camera: PinholeCamera,
    pub width: usize,
    pub height: usize,
    pub persons: Vec<OraclePerson>,
    pub heatmap_size: usize,
    pub crop_size: usize,
    /// Camera-space depth, millimetres (`depth.png`), when present.
    pub depth_mm: Option<Vec<u16>>,
    /// The body model's root joint from its translation parameter (what People records carry).
    pub root_from_translation: nalgebra::Matrix3<f64>,
}

/// The loaded body model and config.
pub struct Oracle {
    pub config: OracleConfig,
    pub model: BodyModel,
}

/// A standard normal draw (Box-Muller on the scene generator's deterministic generator).
fn gaussian(rng: &mut Rng) -> f64 {
    let u1 = rng.unit().max(1e-300);
    let u2 = rng.unit();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// FNV-1a of a name, the noise stream of a category.
fn stream_of(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

fn read_l8(path: &Path, w: usize, h: usize) -> Result<Vec<u8>, OracleError> {
    let fail = |why: String| OracleError::File {
        path: path.to_path_buf(),
        why,
    };
    let img = image::open(path)
        .map_err(|e| fail(format!("cannot read the image: {e}")))?
        .to_luma8();
    if (img.width() as usize, img.height() as usize) != (w, h) {
        return Err(fail(format!(
            "{}x{} but the frame is {w}x{h}",
            img.width(),
            img.height()
        )));
    }
    Ok(img.into_raw())
}

impl Oracle {
    /// Loads the body model (relative paths from `root`, the repository root).
    pub fn load(config: OracleConfig, root: &Path) -> Result<Self, OracleError> {
        config.check()?;
        let path = root.join(&config.body_model);
        let model = BodyModel::load(&path).map_err(|e| OracleError::Model {
            path: path.clone(),
            why: e.to_string(),
        })?;
        Ok(Self { config, model })
    }

    /// The noise-disturbed copy of `params` for scene (`category`, `index`).
    pub fn disturb(
        &self,
        params: &BodyParams,
        category: &str,
        index: u64,
        person: usize,
    ) -> BodyParams {
        let (sr, st) = (self.config.pose_noise_rad, self.config.translation_noise_m);
        if sr == 0.0 && st == 0.0 {
            return params.clone();
        }
        let mut rng = Rng::derive(
            self.config.seed,
            stream_of(category),
            index.wrapping_mul(64).wrapping_add(person as u64),
        );
        let mut p = params.clone();
        for v in p.global_rotation.iter_mut() {
            *v += sr * gaussian(&mut rng);
        }
        for r in p.body_pose.iter_mut() {
            for v in r.iter_mut() {
                *v += sr * gaussian(&mut rng);
            }
        }
        for v in p.translation.iter_mut() {
            *v += st * gaussian(&mut rng);
        }
        p
    }

    /// The ground truth of the frame named `image` (`width` x `height` RGB `pixels`).
    pub fn process(
        &self,
        image: &str,
        pixels: &[u8],
        width: usize,
        height: usize,
    ) -> Result<OracleFrame, OracleError> {
        let image_path = Path::new(image);
        let dir = image_path
            .parent()
            .filter(|d| d.join("scene.json").is_file())
            .ok_or_else(|| OracleError::NotAScene {
                image: image.to_string(),
                why: "no scene.json beside it".into(),
            })?;
        let truth = SceneTruth::load(dir).map_err(|e| OracleError::NotAScene {
            image: image.to_string(),
            why: e.to_string(),
        })?;
        let scene_json = dir.join("scene.json");
        let camera = truth.camera;
        if (camera.width as usize, camera.height as usize) != (width, height) {
            return Err(OracleError::File {
                path: scene_json,
                why: format!(
                    "the camera is {}x{} but the frame is {width}x{height} (was the image downscaled? raise the source's `max_side`)",
                    camera.width, camera.height
                ),
            });
        }
        let instance = read_l8(&dir.join("instance.png"), width, height)?;
        let parts = read_l8(&dir.join("parts.png"), width, height)?;
        let depth_path = dir.join("depth.png");
        let depth_mm = image::open(&depth_path)
            .ok()
            .map(|d| d.to_luma16())
            .filter(|d| (d.width() as usize, d.height() as usize) == (width, height))
            .map(|d| d.into_raw());
        let rgb = RgbImage::new(pixels, width, height).map_err(|e| OracleError::File {
            path: image_path.to_path_buf(),
            why: e.to_string(),
        })?;
        let hs = self.config.heatmap_size as usize;
        let cs = self.config.crop_size as usize;
        let mut persons = Vec::with_capacity(truth.people.len());
        for (k, person) in truth.people.iter().enumerate() {
            let pose_error = |why: String| OracleError::Pose {
                path: scene_json.clone(),
                person: k,
                why,
            };
            let params = self.disturb(&person.params_camera, &truth.category, truth.index, k);
            let posed = self
                .model
                .pose(&params)
                .map_err(|e| pose_error(e.to_string()))?;
            let noiseless =
                self.config.pose_noise_rad == 0.0 && self.config.translation_noise_m == 0.0;
            let mesh = match self.config.mesh {
                // Without noise, the written truth itself (re-posing it agrees to < 0.1 mm, but a
                // vertex that close to the 1.3 cm contact threshold could change sides).
                MeshChoice::Body if noiseless => truth
                    .body_mesh_camera(k, Some(&self.model))
                    .map_err(|e| OracleError::File {
                        path: person.body_ply.clone(),
                        why: e.to_string(),
                    })?,
                MeshChoice::Body => troupe_synth::truth::body_mesh(&self.model, &posed.vertices),
                MeshChoice::Clothed => {
                    truth
                        .clothed_mesh_camera(k)
                        .map_err(|e| OracleError::File {
                            path: person.clothed_ply.clone(),
                            why: e.to_string(),
                        })?
                }
            };
            let project = |p: [f64; 3]| -> Option<[f32; 2]> {
                (p[2] > 1e-6).then(|| camera.project(p.map(|x| x as f32)))
            };
            let keypoints_2d: [[f32; 3]; 17] =
                std::array::from_fn(|j| match project(posed.keypoints[j]) {
                    Some([u, v])
                        if u >= 0.0 && v >= 0.0 && u < width as f32 && v < height as f32 =>
                    {
                        [u, v, 1.0]
                    }
                    Some([u, v]) => [u, v, 0.0],
                    None => [0.0, 0.0, 0.0],
                });
            let mut bbox = [
                f32::INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NEG_INFINITY,
            ];
            for v in &posed.vertices {
                if let Some([u, w]) = project(*v) {
                    bbox = [
                        bbox[0].min(u),
                        bbox[1].min(w),
                        bbox[2].max(u),
                        bbox[3].max(w),
                    ];
                }
            }
            let bbox = if bbox[0].is_finite() {
                [
                    bbox[0].clamp(0.0, width as f32),
                    bbox[1].clamp(0.0, height as f32),
                    bbox[2].clamp(0.0, width as f32),
                    bbox[3].clamp(0.0, height as f32),
                ]
            } else {
                [0.0; 4]
            };
            let id = (k + 1) as u8;
            let mask: Vec<u8> = instance
                .iter()
                .map(|&i| if i == id { 255 } else { 0 })
                .collect();
            let part_mask: Vec<u8> = instance
                .iter()
                .zip(&parts)
                .map(|(&i, &p)| if i == id { p } else { 0 })
                .collect();
            let crop = SquareCrop::around(
                &BoundingBox {
                    x0: bbox[0],
                    y0: bbox[1],
                    x1: bbox[2],
                    y1: bbox[3],
                },
                0.25,
                cs,
            );
            let height_m = self
                .model
                .standing_height(&params.shape)
                .map_err(|e| pose_error(e.to_string()))? as f32;
            persons.push(OraclePerson {
                truth: person.params_camera.clone(),
                params,
                bbox,
                heatmaps: keypoint_heatmaps(
                    &keypoints_2d,
                    &crop,
                    hs,
                    self.config.heatmap_sigma,
                    0.5,
                ),
                crop: rgb_crop(rgb, &crop),
                keypoints_2d,
                mesh,
                contact_regions: Vec::new(),
                mask,
                part_mask,
                height_m,
            });
        }
        // Contacts of the undisturbed bodies in the camera frame.
        let noiseless = self.config.pose_noise_rad == 0.0 && self.config.translation_noise_m == 0.0;
        let contacts = if noiseless && self.config.mesh == MeshChoice::Body {
            let refs: Vec<&TriMesh> = persons.iter().map(|p| &p.mesh).collect();
            region_contacts(&refs, truth.contact_distance_m).map_err(|e| OracleError::File {
                path: scene_json.clone(),
                why: format!("contacts: {e}"),
            })?
        } else {
            truth
                .camera_frame_contacts(&self.model)
                .map_err(|e| OracleError::File {
                    path: scene_json.clone(),
                    why: format!("contacts: {e}"),
                })?
        };
        for (k, p) in persons.iter_mut().enumerate() {
            let mut regions: Vec<u16> = contacts
                .iter()
                .filter_map(|c| c.people.iter().position(|&x| x == k).map(|side| (c, side)))
                .flat_map(|(c, side)| c.regions.iter().map(move |r| r[side]))
                .collect();
            regions.sort_unstable();
            regions.dedup();
            p.contact_regions = regions;
        }
        Ok(OracleFrame {
            truth,
            contacts,
            camera,
            width,
            height,
            persons,
            heatmap_size: hs,
            crop_size: cs,
            depth_mm,
            root_from_translation: self.model.root_from_translation(),
        })
    }
}

impl OracleFrame {
    /// The `People` message's info and buffers (no 3D keypoints: `keypoint_3d_count` is 0).
    pub fn people(&self) -> PeopleBuf {
        let bone_count = self.persons.first().map_or(0, |p| p.params.body_pose.len());
        let info = PeopleInfo {
            person_count: self.persons.len() as u32,
            keypoint_2d_count: 17,
            keypoint_3d_count: 0,
            bone_count: bone_count as u32,
            mask_width: self.width as u32,
            mask_height: self.height as u32,
            heatmap_size: self.heatmap_size as u32,
            crop_size: self.crop_size as u32,
            camera: self.camera,
        };
        let mut b = PeopleBuf::new(info);
        for (i, p) in self.persons.iter().enumerate() {
            // the record carries the root joint
            let t = nalgebra::Vector3::from(p.params.translation);
            let t: [f64; 3] = (self.root_from_translation * t).into();
            let root = self.camera.project(t.map(|x| x as f32));
            let record = PersonRecord {
                person_id: i as u32,
                score: 1.0,
                bbox: p.bbox,
                // Weak perspective about the root: s = f / z, (tx, ty) = the projected root.
                weak_camera: [self.camera.fx / t[2] as f32, root[0], root[1]],
                translation: t.map(|x| x as f32),
                global_rotation: p.params.global_rotation.map(|x| x as f32),
                shape: std::array::from_fn(|j| p.params.shape[j] as f32),
                height_m: p.height_m,
                reserved: [0; 2],
            };
            b.push(
                record,
                PersonArrays {
                    keypoints_2d: &p.keypoints_2d,
                    keypoints_3d: &[],
                    bone_rotations: &p.params.body_pose,
                    mask: &p.mask,
                    part_mask: &p.part_mask,
                    heatmaps: &p.heatmaps,
                    crop: &p.crop,
                },
            );
        }
        b
    }

    /// The `Meshes` message: one mesh per person (kind Body or Clothed), labelled by region, with
    /// the clothed mesh's own vertex colours.
    pub fn meshes(&self, kind: MeshChoice) -> MeshesBuf {
        let mut m = MeshesBuf::default();
        let kind = match kind {
            MeshChoice::Body => MeshKind::Body,
            MeshChoice::Clothed => MeshKind::Clothed,
        };
        // Vertex colours are all-or-none across a message.
        let colours = self.persons.iter().all(|p| p.mesh.colors.is_some());
        let labelled = self.persons.iter().all(|p| p.mesh.labels.is_some());
        for (i, p) in self.persons.iter().enumerate() {
            m.push(
                i as u32,
                kind,
                person_color(i),
                &p.mesh.positions,
                &p.mesh.triangles,
                if labelled {
                    p.mesh.labels.as_deref()
                } else {
                    None
                },
                if colours {
                    p.mesh.colors.as_deref()
                } else {
                    None
                },
            );
        }
        m
    }

    /// The `Contacts` message: every pair a < b, probability 1 when in contact, else 0, with the
    /// ground-truth segmentations and signature.
    pub fn contacts(&self) -> ContactsBuf {
        let n = self.persons.len();
        let mut b = ContactsBuf::default();
        for i in 0..n {
            for j in i + 1..n {
                let s = signature_of(&self.contacts, i, j);
                let touching = s.iter().any(|&v| v > 0.0);
                let pair = PairRecord {
                    person_a: i as u32,
                    person_b: j as u32,
                    probability: if touching { 1.0 } else { 0.0 },
                    reserved: 0,
                };
                let [sa, sb] = segmentation_of(&self.contacts, i, j);
                b.push(pair, &sa, &sb, &s);
            }
        }
        b
    }

    /// Per-vertex colours of person `i`'s mesh for logging: the person's colour, contact regions
    /// in [`CONTACT_COLOR`].
    pub fn contact_colours(&self, i: usize) -> Vec<[u8; 4]> {
        let p = &self.persons[i];
        let mut in_contact = [false; 256];
        for &r in &p.contact_regions {
            in_contact[r as usize & 255] = true;
        }
        let base = person_color(i);
        match &p.mesh.labels {
            Some(labels) => labels
                .iter()
                .map(|&l| {
                    if in_contact[l as usize & 255] && l != u16::MAX {
                        CONTACT_COLOR
                    } else {
                        base
                    }
                })
                .collect(),
            None => vec![base; p.mesh.positions.len()],
        }
    }
}
