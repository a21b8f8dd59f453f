//! The scene generator: people (shape, pose, outfit), placement without interpenetration,
//! camera, rendering and ground truth (contacts), and the folder writer.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use troupe_body::{BodyModel, BodyParams, RestBody};
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions, NO_LABEL};
use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;

use crate::garment::{Dresser, Garment, GarmentKind, Wardrobe};
use crate::loose::{self, Design, DrapeSettings, LooseKind, LooseRecord, Split};
use crate::rng::Rng;
use crate::SynthError;

/// Contact threshold: a region pair is in contact when its closest distance is under this
/// (metres), after Fieraru et al.
pub const CONTACT_DISTANCE: f32 = 0.013;
/// Largest interpenetration depth accepted after pushing people apart (metres).
pub const MAX_PENETRATION: f32 = 0.003;

mod procedural;
pub mod video;

pub use procedural::{
    ContactKind, Interaction, InteractionPair, PoseSampler, COMPOSE_TRIES, MAX_ENERGY,
    MAX_HYPEREXTENSION, NEGATIVE_GAP_M, NEGATIVE_SHARE, TEMPERATURE, THREE_SHARE,
};

/// The scene categories: the paper's five ([`Category::ALL`]) and the procedural contact set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Category {
    /// One person.
    Single,
    /// One person behind an occluding box, pillar or table.
    Occluded,
    /// Two people near each other, naturally interacting, few contacts.
    Interacting,
    /// Two people in close interaction (hug, handshake, ...).
    Close,
    /// Three people.
    Three,
    /// Two (sometimes three) people with poses drawn from the pose prior, brought into contact
    /// procedurally (hand on shoulder, back, waist or arm, hand in hand, pushing, back to back,
    /// side by side, ...), or, in about 28 % of scenes, close but not touching (hard negatives).
    /// Not one of the paper's five: not in [`Category::ALL`] (`--category all`).
    Contact,
    /// A frame of a synthetic video (`troupe synth --video`, [`video`]): not made by
    /// [`Generator::generate`] and not parsed from `--category`.
    Video,
}

impl Category {
    /// The paper's five categories, in order (`--category all`).
    pub const ALL: [Category; 5] = [
        Category::Single,
        Category::Occluded,
        Category::Interacting,
        Category::Close,
        Category::Three,
    ];
    /// The name used on the command line and in folder names.
    pub fn name(self) -> &'static str {
        match self {
            Category::Single => "single",
            Category::Occluded => "occluded",
            Category::Interacting => "interacting",
            Category::Close => "close",
            Category::Three => "three",
            Category::Contact => "contact",
            Category::Video => "video",
        }
    }
    /// Parses a name (the five of [`Category::ALL`] and `contact`).
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .chain([Category::Contact])
            .find(|c| c.name() == s)
    }
    fn people(self) -> usize {
        match self {
            Category::Single | Category::Occluded => 1,
            Category::Interacting | Category::Close | Category::Contact => 2,
            Category::Video => 0,
            Category::Three => 3,
        }
    }
}

/// Settings of the generator.
#[derive(Debug, Clone, Copy)]
pub struct SynthOptions {
    /// Image width and height in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            width: 512,
            height: 512,
        }
    }
}

/// The loaded body model and wardrobe.
pub struct Generator {
    /// The `notoes` body model.
    pub model: BodyModel,
    /// Garments bound to it.
    pub wardrobe: Wardrobe,
    faces: Vec<[u32; 3]>,
    bone_index: std::collections::HashMap<String, usize>,
    /// Poses of the `contact` category ([`Generator::load_pose_prior`]).
    sampler: Option<PoseSampler>,
    /// Which loose garment designs still scenes draw ([`Generator::set_garment_split`]).
    garment_split: Split,
    /// The cloth solver's settings.
    pub drape: DrapeSettings,
}

/// Share of the people of still scenes who wear a loose garment (skirt, dress, coat, wide
/// trousers or hoodie) over their suit.
pub const LOOSE_SHARE: f64 = 0.7;

/// Points and their outward unit normals (a collision surface for the drape).
type Surface = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// Bodies whose boxes are farther apart than this (metres) are not draped against.
const REACH_M: f32 = 0.45;

/// One generated person.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Person {
    /// Body parameters (see `docs/body.md`).
    #[serde(serialize_with = "serialize_params")]
    pub params: BodyParams,
    /// Worn garments (names) in drawing order.
    pub garments: Vec<String>,
    /// Skin colour and garment colours (sRGB).
    pub colours: Vec<[u8; 3]>,
    /// Posed body vertices (metres, world).
    #[serde(skip)]
    pub body: Vec<[f32; 3]>,
    /// The clothed mesh: garments plus the body minus the vertices they hide; labels are regions.
    #[serde(skip)]
    pub clothed: TriMesh,
    /// The actor of a video frame: the same id in every frame of its sequence (None in still
    /// scenes, whose files do not have the field).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actor: Option<usize>,
    /// The loose procedural garments worn (still scenes: a list, maybe empty; video frames have
    /// none and no field).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loose: Option<Vec<LooseRecord>>,
    /// Loose designs drawn but not yet draped (ease, flare, colour).
    #[serde(skip)]
    pending: Vec<(Design, f32, f32, [u8; 3])>,
    /// Per MakeHuman garment vertex of `clothed` (after the body's), the body vertex carrying it.
    #[serde(skip)]
    carriers: Vec<u32>,
}

fn serialize_params<S: serde::Serializer>(p: &BodyParams, s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeStruct;
    let mut st = s.serialize_struct("BodyParams", 4)?;
    st.serialize_field("shape", &p.shape)?;
    st.serialize_field("global_rotation", &p.global_rotation)?;
    st.serialize_field("body_pose", &p.body_pose)?;
    st.serialize_field("translation", &p.translation)?;
    st.end()
}

/// An occluding object.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Occluder {
    /// "box", "pillar" or "table".
    pub kind: &'static str,
    /// Its mesh (world).
    #[serde(skip)]
    pub mesh: TriMesh,
}

/// Contacts between two people.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ContactPair {
    /// The two people (indices, a < b).
    pub people: [usize; 2],
    /// Region pairs `[region of a, region of b]` in contact (the non-zero entries of the 75 x 75
    /// signature), sorted.
    pub regions: Vec<[u16; 2]>,
}

/// A generated scene.
pub struct Scene {
    /// Its category.
    pub category: Category,
    /// The interaction template used, if any.
    pub template: &'static str,
    /// The people.
    pub people: Vec<Person>,
    /// The occluder, if any.
    pub occluder: Option<Occluder>,
    /// Intrinsics.
    pub camera: PinholeCamera,
    /// Extrinsics (OpenCV camera frame).
    pub camera_from_world: Isometry3<f32>,
    /// Contacts per pair of people.
    pub contacts: Vec<ContactPair>,
    /// Per person, the regions in contact with anyone (75 flags).
    pub contact_regions: Vec<Vec<bool>>,
    /// Per person, body vertices within the contact distance of another body.
    pub contact_vertices: Vec<Vec<u32>>,
    /// Deepest remaining interpenetration between bodies (metres).
    pub max_penetration: f32,
    /// Rendered images.
    pub rgb: Vec<[u8; 3]>,
    /// Instance image: 0 background or occluder, person k gives k + 1.
    pub instance: Vec<u8>,
    /// Camera-space depth in metres (0 background).
    pub depth: Vec<f32>,
    /// Camera-space normals.
    pub normal: Vec<[f32; 3]>,
    /// Region + 1 of the visible person surface (0 elsewhere).
    pub parts: Vec<u8>,
    /// How a `contact` scene was composed (None for the other categories).
    pub interaction: Option<Interaction>,
    /// A video frame's place in its sequence (`scene.json` `video`; None for still scenes).
    pub video: Option<serde_json::Value>,
}

/// A pose: rotations of named bones (axis-angle, world-aligned at the reference pose).
type PoseSpec = Vec<(&'static str, [f64; 3])>;

/// Which side of the body.
#[derive(Clone, Copy, PartialEq)]
enum Side {
    Left,
    Right,
}

/// Mirrors a left-side rotation vector to the right side (reflection x -> -x of an axial vector).
fn mirror(side: Side, r: [f64; 3]) -> [f64; 3] {
    match side {
        Side::Left => r,
        Side::Right => [r[0], -r[1], -r[2]],
    }
}

/// Rotation vector of `second ∘ first`.
fn compose(first: [f64; 3], second: [f64; 3]) -> [f64; 3] {
    let r = Rotation3::from_scaled_axis(Vector3::from(second))
        * Rotation3::from_scaled_axis(Vector3::from(first));
    let v = r.scaled_axis();
    [v.x, v.y, v.z]
}

fn set(pose: &mut PoseSpec, bone: &'static str, r: [f64; 3]) {
    if let Some(e) = pose.iter_mut().find(|e| e.0 == bone) {
        e.1 = r;
    } else {
        pose.push((bone, r));
    }
}

/// Sets an arm. The reference pose is an A-pose (arms 45 degrees down, in the body's plane).
/// `raise`: elevation above the A-pose (0.785 is horizontal, negative lowers towards the side);
/// `forward`: swing towards the front about the vertical (1.57 points straight ahead);
/// `elbow`: forward bend of the forearm.
fn arm(pose: &mut PoseSpec, side: Side, raise: f64, forward: f64, elbow: f64) {
    let upper = compose([0.0, -raise, 0.0], [0.0, 0.0, -forward]);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let lower = [-elbow * h, 0.0, -elbow * h];
    let (u, l) = match side {
        Side::Left => ("upperarm01.L", "lowerarm01.L"),
        Side::Right => ("upperarm01.R", "lowerarm01.R"),
    };
    set(pose, u, mirror(side, upper));
    set(pose, l, mirror(side, lower));
}

/// Sets a leg: hip flexion (forward, radians) and knee bend.
fn leg(pose: &mut PoseSpec, side: Side, hip: f64, knee: f64) {
    let (u, l) = match side {
        Side::Left => ("upperleg01.L", "lowerleg01.L"),
        Side::Right => ("upperleg01.R", "lowerleg01.R"),
    };
    set(pose, u, [-hip, 0.0, 0.0]);
    set(pose, l, [knee, 0.0, 0.0]);
}

/// A random everyday pose (standing, walking, gesturing).
fn casual_pose(rng: &mut Rng) -> PoseSpec {
    let mut p = PoseSpec::new();
    for side in [Side::Left, Side::Right] {
        arm(
            &mut p,
            side,
            rng.range(-0.75, -0.35),
            rng.range(-0.2, 0.5),
            rng.range(0.0, 1.0),
        );
    }
    match rng.below(4) {
        0 => {
            // Hands on the hips.
            for side in [Side::Left, Side::Right] {
                arm(
                    &mut p,
                    side,
                    rng.range(-0.2, 0.0),
                    rng.range(-0.6, -0.3),
                    rng.range(1.4, 1.7),
                );
            }
        }
        1 => {
            // One arm gesturing forward.
            let side = if rng.chance(0.5) {
                Side::Left
            } else {
                Side::Right
            };
            arm(
                &mut p,
                side,
                rng.range(-0.3, 0.6),
                rng.range(0.9, 1.5),
                rng.range(0.2, 1.3),
            );
        }
        _ => {}
    }
    let stride = rng.normal(0.2);
    leg(&mut p, Side::Left, stride, rng.range(0.0, 0.3));
    leg(&mut p, Side::Right, -stride, rng.range(0.0, 0.3));
    set(
        &mut p,
        "spine03",
        [rng.normal(0.05), rng.normal(0.04), rng.normal(0.1)],
    );
    set(
        &mut p,
        "head",
        [rng.normal(0.1), rng.normal(0.05), rng.normal(0.2)],
    );
    p
}

/// An interaction template: poses of A and B and B's placement relative to A (A at the
/// origin facing -Y): B's heading (radians about Z, 0 = same as A) and the direction along
/// which B approaches A until they touch; `align` names a keypoint of A and one of B that are
/// lined up across that direction (e.g. the two right wrists of a handshake).
struct Template {
    name: &'static str,
    a: PoseSpec,
    b: PoseSpec,
    /// B's yaw relative to A.
    yaw: f64,
    /// Unit horizontal direction from A to B (in A's frame).
    direction: [f64; 2],
    /// Keypoints (Anny's 23) to line up, or `None` for the roots.
    align: Option<(usize, usize)>,
    /// Extra lateral offset of B (metres).
    lateral: f64,
}

const NOSE: usize = 0;
const L_SHOULDER: usize = 5;
const L_WRIST: usize = 9;
const R_WRIST: usize = 10;

fn close_template(rng: &mut Rng) -> Template {
    use std::f64::consts::PI;
    let j = |rng: &mut Rng, s: f64| rng.normal(s);
    match rng.below(7) {
        0 => {
            // Hug: facing, both arms around the other (B's arms a little lower).
            let mut a = casual_pose(rng);
            let mut b = casual_pose(rng);
            for side in [Side::Left, Side::Right] {
                arm(&mut a, side, 0.65 + j(rng, 0.05), 1.35, 1.3 + j(rng, 0.1));
                arm(&mut b, side, 0.35 + j(rng, 0.05), 1.35, 1.3 + j(rng, 0.1));
            }
            Template {
                name: "hug",
                a,
                b,
                yaw: PI + j(rng, 0.1),
                direction: [0.0, -1.0],
                align: Some((NOSE, NOSE)),
                lateral: j(rng, 0.02),
            }
        }
        1 => {
            // Handshake: right hands forward.
            let mut a = casual_pose(rng);
            let mut b = casual_pose(rng);
            arm(
                &mut a,
                Side::Right,
                0.25 + j(rng, 0.05),
                1.25,
                0.5 + j(rng, 0.1),
            );
            arm(
                &mut b,
                Side::Right,
                0.25 + j(rng, 0.05),
                1.25,
                0.5 + j(rng, 0.1),
            );
            Template {
                name: "handshake",
                a,
                b,
                yaw: PI + j(rng, 0.1),
                direction: [0.0, -1.0],
                align: Some((R_WRIST, R_WRIST)),
                lateral: j(rng, 0.02),
            }
        }
        2 => {
            // Arm over the shoulder: side by side, B on A's right, A's right arm over B's shoulders.
            let mut a = casual_pose(rng);
            arm(&mut a, Side::Right, 1.05 + j(rng, 0.05), 0.35, 0.4);
            let b = casual_pose(rng);
            Template {
                name: "arm_over_shoulder",
                a,
                b,
                yaw: j(rng, 0.1),
                direction: [-1.0, 0.0],
                align: None,
                lateral: j(rng, 0.03),
            }
        }
        3 => {
            // Holding hands: side by side, A's right hand and B's left hand.
            let mut a = casual_pose(rng);
            let mut b = casual_pose(rng);
            arm(&mut a, Side::Right, -0.4, 0.15, 0.2);
            arm(&mut b, Side::Left, -0.4, 0.15, 0.2);
            Template {
                name: "holding_hands",
                a,
                b,
                yaw: j(rng, 0.1),
                direction: [-1.0, 0.0],
                align: Some((R_WRIST, L_WRIST)),
                lateral: 0.0,
            }
        }
        4 => {
            // Back to back.
            let mut a = casual_pose(rng);
            let mut b = casual_pose(rng);
            for side in [Side::Left, Side::Right] {
                arm(&mut a, side, -0.6, 0.3, 1.0 + j(rng, 0.3));
                arm(&mut b, side, -0.6, 0.3, 1.0 + j(rng, 0.3));
            }
            Template {
                name: "back_to_back",
                a,
                b,
                yaw: PI + j(rng, 0.1),
                direction: [0.0, 1.0],
                align: None,
                lateral: j(rng, 0.04),
            }
        }
        5 => {
            // High five: right hands up.
            let mut a = casual_pose(rng);
            let mut b = casual_pose(rng);
            arm(&mut a, Side::Right, 1.5 + j(rng, 0.1), 1.1, 0.3);
            arm(&mut b, Side::Right, 1.5 + j(rng, 0.1), 1.1, 0.3);
            Template {
                name: "high_five",
                a,
                b,
                yaw: PI + j(rng, 0.1),
                direction: [0.0, -1.0],
                align: Some((R_WRIST, R_WRIST)),
                lateral: 0.0,
            }
        }
        _ => {
            // Leaning on the other: A's right hand on B's left shoulder, A leaning towards B.
            let mut a = casual_pose(rng);
            arm(&mut a, Side::Right, 0.7 + j(rng, 0.05), 0.25, 0.3);
            set(&mut a, "spine03", [0.0, -0.12, 0.0]);
            set(&mut a, "spine05", [0.0, -0.08, 0.0]);
            let b = casual_pose(rng);
            Template {
                name: "leaning",
                a,
                b,
                yaw: j(rng, 0.2),
                direction: [-1.0, 0.0],
                align: Some((R_WRIST, L_SHOULDER)),
                lateral: 0.0,
            }
        }
    }
}

fn rot_z(yaw: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn random_colour(rng: &mut Rng) -> [u8; 3] {
    // Muted random colours (HSV with moderate saturation).
    let h = rng.unit() * 6.0;
    let s = rng.range(0.2, 0.8);
    let v = rng.range(0.25, 0.95);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r, g, b].map(|t| ((t + m) * 255.0).round() as u8)
}

fn skin_colour(rng: &mut Rng) -> [u8; 3] {
    let t = rng.unit();
    let light = [236.0, 200.0, 175.0];
    let dark = [95.0, 62.0, 45.0];
    [0, 1, 2].map(|k| (light[k] * (1.0 - t) + dark[k] * t) as u8)
}

fn hair_colour(rng: &mut Rng) -> [u8; 3] {
    let palette = [
        [30, 22, 18],
        [70, 45, 25],
        [120, 80, 40],
        [200, 170, 110],
        [90, 90, 90],
        [140, 50, 25],
    ];
    palette[rng.below(palette.len())]
}

/// A body being placed: rest state, pose and its posed vertices at the origin.
#[derive(Clone)]
struct Placed {
    params: BodyParams,
    rest: RestBody,
    /// Posed vertices before the horizontal offset.
    local: Vec<[f32; 3]>,
    /// Posed keypoints before the horizontal offset.
    keypoints: Vec<[f64; 3]>,
    offset: [f32; 3],
}

impl Placed {
    fn vertices(&self) -> Vec<[f32; 3]> {
        let o = self.offset;
        self.local
            .iter()
            .map(|v| [v[0] + o[0], v[1] + o[1], v[2] + o[2]])
            .collect()
    }
}

impl Generator {
    /// Loads the body model (`models/body/anny_notoes.safetensors`) and the wardrobe
    /// (`assets/makehuman`).
    pub fn load(model: &Path, assets: &Path) -> Result<Self, SynthError> {
        let model = BodyModel::load(model).map_err(|e| SynthError::Body(e.to_string()))?;
        if model.topology() != "notoes" {
            return Err(SynthError::Usage(format!(
                "{}: garments are bound to the 'notoes' topology, this file has '{}'",
                model.path().display(),
                model.topology()
            )));
        }
        let faces = model.faces().to_vec();
        // Inside tests need a closed body mesh (built lazily later, so check once here).
        let rest = model
            .rest(&model.neutral_params().shape)
            .map_err(|e| SynthError::Body(e.to_string()))?;
        let positions = rest
            .vertices()
            .iter()
            .map(|v| v.map(|x| x as f32))
            .collect();
        MeshSdf::new(&TriMesh::new(positions, faces.clone())).map_err(|e| {
            SynthError::Body(format!(
                "{}: the body mesh is not closed ({e}); use the notoes topology",
                model.path().display()
            ))
        })?;
        let wardrobe = Wardrobe::load(assets, model.vertex_count(), faces.len())?;
        let bone_index = model
            .body_bones()
            .iter()
            .enumerate()
            .map(|(i, &b)| (model.bone_names()[b].clone(), i))
            .collect();
        Ok(Self {
            model,
            wardrobe,
            faces,
            bone_index,
            sampler: None,
            garment_split: Split::Train,
            drape: DrapeSettings::default(),
        })
    }

    /// Which family of loose garments still scenes draw: the training designs (the default) or
    /// the held-out test family (`troupe synth --split test`).
    pub fn set_garment_split(&mut self, split: Split) {
        self.garment_split = split;
    }

    /// The family of loose garments still scenes draw.
    pub fn garment_split(&self) -> Split {
        self.garment_split
    }

    /// Loads the pose prior (`models/prior/pose_gmm.safetensors`) that the `contact` category
    /// draws its poses from. The other categories do not need it.
    pub fn load_pose_prior(&mut self, path: &Path) -> Result<(), SynthError> {
        self.sampler = Some(PoseSampler::load(path, &self.model)?);
        Ok(())
    }

    fn params(&self, rng: &mut Rng, pose: &PoseSpec, yaw: f64) -> Result<BodyParams, SynthError> {
        let mut p = self.model.neutral_params();
        p.shape = self.random_shape(rng)?;
        for (bone, r) in pose {
            if let Some(&i) = self.bone_index.get(*bone) {
                p.body_pose[i] = [
                    r[0] + rng.normal(0.04),
                    r[1] + rng.normal(0.04),
                    r[2] + rng.normal(0.04),
                ];
            }
        }
        p.global_rotation = [0.0, 0.0, yaw];
        Ok(p)
    }

    /// A random adult shape (the 6 phenotypes), its height phenotype solved for a drawn stature.
    fn random_shape(&self, rng: &mut Rng) -> Result<Vec<f64>, SynthError> {
        let mut shape;
        // Adult phenotypes: gender (Anny: 0 male, 1 female), age (Anny anchors: 1/3 child, 2/3
        // young adult, 1 old), muscle, weight, height, proportions. The height phenotype is then
        // set so that the standing body has a stature drawn from adult statures.
        shape = vec![
            rng.unit(),
            rng.range(0.67, 0.95),
            rng.range(0.2, 0.8),
            rng.range(0.2, 0.8),
            0.5,
            rng.range(0.3, 0.7),
        ];
        let target = adult_stature_m(shape[0], rng);
        shape[4] = self.height_phenotype_for(&shape, target)?;
        Ok(shape)
    }

    /// Standing height (rest pose, top of the head to the soles) of a shape.
    fn stature_m(&self, shape: &[f64]) -> Result<f64, SynthError> {
        self.model
            .standing_height(shape)
            .map_err(|e| SynthError::Body(e.to_string()))
    }

    /// The height phenotype (in [0, 1]) that gives `shape` a stature of `target_m`: stature is
    /// close to linear in it (about 1.1 m per unit), so two secant steps land within a millimetre.
    fn height_phenotype_for(&self, shape: &[f64], target_m: f64) -> Result<f64, SynthError> {
        let mut s = shape.to_vec();
        let (mut h0, mut h1) = (0.25, 0.5);
        s[4] = h0;
        let mut f0 = self.stature_m(&s)? - target_m;
        for _ in 0..3 {
            s[4] = h1;
            let f1 = self.stature_m(&s)? - target_m;
            if f1.abs() < 5e-4 || (f1 - f0).abs() < 1e-9 {
                break;
            }
            let h2 = (h1 - f1 * (h1 - h0) / (f1 - f0)).clamp(0.0, 1.0);
            (h0, f0, h1) = (h1, f1, h2);
        }
        Ok(h1)
    }

    fn pose(&self, params: BodyParams) -> Result<Placed, SynthError> {
        let rest = self
            .model
            .rest(&params.shape)
            .map_err(|e| SynthError::Body(e.to_string()))?;
        self.pose_with_rest(rest, params)
    }

    /// Poses `params` on `rest` (made for `params.shape`), feet on the floor, at the origin.
    fn pose_with_rest(&self, rest: RestBody, mut params: BodyParams) -> Result<Placed, SynthError> {
        params.translation = [0.0; 3];
        let posed = self
            .model
            .pose_rest(&rest, &params)
            .map_err(|e| SynthError::Body(e.to_string()))?;
        let min_z = posed
            .vertices
            .iter()
            .map(|v| v[2])
            .fold(f64::INFINITY, f64::min);
        // Feet on the floor (z = 0).
        params.translation = [0.0, 0.0, -min_z];
        let local = posed
            .vertices
            .iter()
            .map(|v| [v[0] as f32, v[1] as f32, (v[2] - min_z) as f32])
            .collect();
        let keypoints = posed
            .keypoints
            .iter()
            .map(|k| [k[0], k[1], k[2] - min_z])
            .collect();
        Ok(Placed {
            params,
            rest,
            local,
            keypoints,
            offset: [0.0; 3],
        })
    }

    /// Deepest penetration of `a`'s vertices into `b` and of `b`'s into `a`.
    fn penetration(
        &self,
        a: &[[f32; 3]],
        sa: &Solid,
        b: &[[f32; 3]],
        sb: &Solid,
        shift: [f32; 3],
        stride: usize,
    ) -> f32 {
        // b is at its local position + shift; both solids were built at their local positions.
        let d1 = sb.max_depth(
            a.iter()
                .step_by(stride)
                .map(|v| [v[0] - shift[0], v[1] - shift[1], v[2] - shift[2]]),
        );
        let d2 = sa.max_depth(
            b.iter()
                .step_by(stride)
                .map(|v| [v[0] + shift[0], v[1] + shift[1], v[2] + shift[2]]),
        );
        d1.max(d2)
    }

    /// Moves `movers[k]` along `dirs[k]` (horizontal unit vectors) until no pair interpenetrates
    /// by more than [`MAX_PENETRATION`]; with `approach`, each mover first starts close (`start`
    /// along its direction) and the smallest non-penetrating distance is searched, so that the
    /// people touch.
    fn place_people(
        &self,
        placed: &mut [Placed],
        sdfs: &[Solid],
        dirs: &[[f32; 2]],
        approach: bool,
    ) -> f32 {
        /// Vertex stride of the coarse checks during the search (the final check uses all).
        const COARSE: usize = 16;
        let mut worst = 0f32;
        for k in 1..placed.len() {
            let d = dirs[k];
            if d == [0.0, 0.0] {
                // Placed already (a procedural hug): stays where it is.
                continue;
            }
            let new_offset = {
                let others = &placed[..k];
                let me = &placed[k];
                // Penetration of person k at offset `off` against the earlier (fixed) people.
                let check_with = |off: [f32; 3], stride: usize| {
                    let mut worst = 0f32;
                    for (j, o) in others.iter().enumerate() {
                        let shift = [
                            off[0] - o.offset[0],
                            off[1] - o.offset[1],
                            off[2] - o.offset[2],
                        ];
                        worst =
                            worst.max(self.penetration(
                                &o.local, &sdfs[j], &me.local, &sdfs[k], shift, stride,
                            ));
                    }
                    worst
                };
                let check = |off: [f32; 3]| check_with(off, COARSE);
                let along =
                    |base: [f32; 3], t: f32| [base[0] + d[0] * t, base[1] + d[1] * t, base[2]];
                let mut base = me.offset;
                let mut t = 0.0f32;
                let mut search = check(base) > MAX_PENETRATION;
                if !search && approach {
                    // Not touching yet: move in (against the direction) until they overlap,
                    // then search back out.
                    while t > -1.5 && check(along(base, t)) <= MAX_PENETRATION {
                        t -= 0.05;
                    }
                    if check(along(base, t)) > MAX_PENETRATION {
                        base = along(base, t);
                        search = true;
                    }
                    t = 0.0;
                }
                if search {
                    let mut hi = 0.05f32;
                    while check(along(base, hi)) > MAX_PENETRATION && hi < 4.0 {
                        hi *= 2.0;
                    }
                    if approach {
                        let mut lo = 0.0f32;
                        // Coarse bisection, then a finer vertex sample.
                        for it in 0..9 {
                            let mid = 0.5 * (lo + hi);
                            let stride = if it < 5 { COARSE } else { 4 };
                            if check_with(along(base, mid), stride) > MAX_PENETRATION {
                                lo = mid;
                            } else {
                                hi = mid;
                            }
                        }
                    }
                    t = hi;
                }
                // Step out on every other vertex: exponentially (2, 4, 8 mm ...), then bisect
                // back to 1 mm; the exact check on all vertices follows.
                let mut steps = 0;
                if search && check_with(along(base, t), 2) > MAX_PENETRATION {
                    let mut step = 0.002f32;
                    let mut lo = t;
                    while check_with(along(base, t + step), 2) > MAX_PENETRATION && step < 1.0 {
                        lo = t + step;
                        step *= 2.0;
                        steps += 1;
                    }
                    let mut hi = t + step;
                    while hi - lo > 0.001 {
                        let mid = 0.5 * (lo + hi);
                        if check_with(along(base, mid), 2) > MAX_PENETRATION {
                            lo = mid;
                        } else {
                            hi = mid;
                        }
                        steps += 1;
                    }
                    t = hi;
                }
                let mut depth = check_with(along(base, t), 1);
                while depth > MAX_PENETRATION && steps < 1000 {
                    t += 0.002;
                    steps += 1;
                    depth = check_with(along(base, t), 1);
                }
                if std::env::var_os("TROUPE_SYNTH_PROFILE").is_some() {
                    eprintln!("  person {k}: {steps} steps out, search {search}, t {t:.3}");
                }
                (along(base, t), depth)
            };
            placed[k].offset = new_offset.0;
            // Against every earlier person, at their final places (they do not move again).
            worst = worst.max(new_offset.1);
        }
        worst
    }

    /// Generates scene `index` of `category` under `seed`. A close-interaction draw whose people
    /// end up not touching (the push-out search can miss a small overlap, e.g. a leaning hand) is
    /// drawn again from the next random stream, so every close scene has contacts.
    pub fn generate(
        &self,
        category: Category,
        seed: u64,
        index: u64,
        options: &SynthOptions,
    ) -> Result<Scene, SynthError> {
        const CLOSE_ATTEMPTS: u64 = 8;
        let mut attempt = 0;
        loop {
            let scene = self.generate_attempt(category, seed, index, attempt, options)?;
            attempt += 1;
            if category != Category::Close
                || !scene.contacts.is_empty()
                || attempt == CLOSE_ATTEMPTS
            {
                return Ok(scene);
            }
        }
    }

    fn generate_attempt(
        &self,
        category: Category,
        seed: u64,
        index: u64,
        attempt: u64,
        options: &SynthOptions,
    ) -> Result<Scene, SynthError> {
        // Attempt 0 keeps the stream scenes always had; later attempts take streams no category uses.
        let mut rng = Rng::derive(seed, category as u64 + 1 + 64 * attempt, index);
        let mut n = category.people();
        let mut template_name = "";
        let mut composed = None;
        let mut placed = Vec::with_capacity(n);
        let mut dirs = vec![[0f32; 2]; n];
        match category {
            Category::Single | Category::Occluded => {
                let pose = casual_pose(&mut rng);
                let yaw = rng.range(-0.6, 0.6);
                let p = self.params(&mut rng, &pose, yaw)?;
                placed.push(self.pose(p)?);
            }
            Category::Interacting | Category::Three => {
                let yaw0 = rng.range(-0.5, 0.5);
                for k in 0..n {
                    let mut pose = casual_pose(&mut rng);
                    if rng.chance(0.4) {
                        // Waving.
                        let side = if rng.chance(0.5) {
                            Side::Left
                        } else {
                            Side::Right
                        };
                        arm(
                            &mut pose,
                            side,
                            rng.range(1.2, 1.6),
                            rng.range(0.2, 0.6),
                            rng.range(1.2, 1.8),
                        );
                    }
                    let (pos, yaw) = if k == 0 {
                        ([0.0, 0.0], yaw0)
                    } else {
                        let spacing = rng.range(0.55, 1.1) * k as f64;
                        let side = if rng.chance(0.5) {
                            [spacing, rng.normal(0.3)]
                        } else {
                            [rng.normal(0.3) + 0.2 * k as f64, -spacing]
                        };
                        let pos = rot_z(yaw0, side);
                        // Turned towards the first person, more or less.
                        let towards = (-pos[1]).atan2(-pos[0]) + std::f64::consts::FRAC_PI_2;
                        (pos, towards + rng.normal(0.5))
                    };
                    let p = self.params(&mut rng, &pose, yaw)?;
                    let mut pl = self.pose(p)?;
                    pl.offset = [pos[0] as f32, pos[1] as f32, 0.0];
                    let len = (pos[0] * pos[0] + pos[1] * pos[1]).sqrt().max(1e-6);
                    dirs[k] = [(pos[0] / len) as f32, (pos[1] / len) as f32];
                    placed.push(pl);
                }
            }
            Category::Close => {
                let t = close_template(&mut rng);
                template_name = t.name;
                let yaw0 = rng.range(-0.4, 0.4);
                let a = self.params(&mut rng, &t.a, yaw0)?;
                let b = self.params(&mut rng, &t.b, yaw0 + t.yaw)?;
                placed.push(self.pose(a)?);
                let mut pb = self.pose(b)?;
                let d = rot_z(yaw0, t.direction);
                let perp = [-d[1], d[0]];
                // Start with B overlapping A (only the lateral offset), then push it out along d.
                let along_perp = match t.align {
                    Some((ka, kb)) => {
                        let pa = placed[0].keypoints[ka];
                        let qb = pb.keypoints[kb];
                        (pa[0] - qb[0]) * perp[0] + (pa[1] - qb[1]) * perp[1]
                    }
                    None => 0.0,
                } + t.lateral;
                pb.offset = [
                    (perp[0] * along_perp) as f32,
                    (perp[1] * along_perp) as f32,
                    0.0,
                ];
                dirs[1] = [d[0] as f32, d[1] as f32];
                placed.push(pb);
            }
            Category::Contact => {
                let c = self.compose_contact(&mut rng)?;
                n = c.placed.len();
                composed = Some(c);
            }
            Category::Video => {
                return Err(SynthError::Usage(
                    "video frames are made by Generator::video_frame (troupe synth --video)".into(),
                ))
            }
        }
        let prof = std::env::var_os("TROUPE_SYNTH_PROFILE").is_some();
        let mut clock = std::time::Instant::now();
        let mut lap = |what: &str| {
            if prof {
                eprintln!("  {what}: {:.1} ms", clock.elapsed().as_secs_f64() * 1e3);
                clock = std::time::Instant::now();
            }
        };
        lap("pose");
        let (sdfs, max_penetration, interaction) = if let Some(c) = composed {
            // Posed and placed already (procedural contact).
            placed = c.placed;
            (c.sdfs, c.max_penetration, Some(c.interaction))
        } else {
            // Signed distances of each body at its local position (people are only translated).
            let sdfs: Vec<Solid> = if n > 1 {
                placed
                    .iter()
                    .map(|p| {
                        Ok::<_, SynthError>(Solid::new(TriMesh::new(
                            p.local.clone(),
                            self.faces.clone(),
                        )))
                    })
                    .collect::<Result<_, _>>()?
            } else {
                Vec::new()
            };
            let max_penetration =
                self.place_people(&mut placed, &sdfs, &dirs, category == Category::Close);
            (sdfs, max_penetration, None)
        };
        // Centre the group at the origin (horizontally).
        let all: Vec<[f32; 3]> = placed.iter().flat_map(|p| p.vertices()).collect();
        let (lo, hi) = bounds(&all);
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        for p in &mut placed {
            p.offset[0] -= centre[0];
            p.offset[1] -= centre[1];
        }

        lap("place");
        // Dress.
        let mut people = Vec::with_capacity(n);
        for p in &placed {
            people.push(self.dress(&mut rng, p, Some(self.garment_split))?);
        }
        lap("dress suits");
        self.drape_loose(&mut people, &placed, &sdfs)?;
        let occluder =
            (category == Category::Occluded).then(|| make_occluder(&mut rng, &people[0].body));

        lap("dress");
        // Contacts on the bodies.
        let bodies: Vec<&[[f32; 3]]> = people.iter().map(|p| p.body.as_slice()).collect();
        let offsets: Vec<[f32; 3]> = placed.iter().map(|p| p.offset).collect();
        let (contacts, contact_regions, contact_vertices) = self.contacts(&bodies, &sdfs, &offsets);

        lap("contacts");
        // Camera.
        let (camera, camera_from_world) = make_camera(&mut rng, &people, options);
        let mut meshes: Vec<&TriMesh> = people.iter().map(|p| &p.clothed).collect();
        if let Some(o) = &occluder {
            meshes.push(&o.mesh);
        }
        let light = [
            rng.range(-0.6, 0.6) as f32,
            rng.range(-1.0, -0.2) as f32,
            -1.0,
        ];
        let r = render(
            &camera,
            &camera_from_world,
            &meshes,
            &RenderOptions {
                light_in_camera: light,
                ambient: rng.range(0.25, 0.45) as f32,
                ..RenderOptions::default()
            },
        )
        .map_err(|e| SynthError::Render(e.to_string()))?;
        lap("render");
        let background = make_background(&mut rng, camera.width, camera.height);
        let mut rgb = r.rgb;
        let mut instance = vec![0u8; r.instance.len()];
        let mut parts = vec![0u8; r.instance.len()];
        for i in 0..rgb.len() {
            let id = r.instance[i] as usize;
            if id == 0 {
                rgb[i] = background[i];
            } else if id <= n {
                instance[i] = id as u8;
                if r.label[i] != NO_LABEL {
                    parts[i] = (r.label[i] + 1) as u8;
                }
            }
        }
        lap("composite");
        Ok(Scene {
            category,
            template: template_name,
            people,
            occluder,
            camera,
            camera_from_world,
            contacts,
            contact_regions,
            contact_vertices,
            max_penetration,
            rgb,
            instance,
            depth: r.depth,
            normal: r.normal,
            parts,
            interaction,
            video: None,
        })
    }

    fn dress(
        &self,
        rng: &mut Rng,
        p: &Placed,
        loose_split: Option<Split>,
    ) -> Result<Person, SynthError> {
        let w = &self.wardrobe;
        let mut params = p.params.clone();
        params.translation = [
            params.translation[0] + p.offset[0] as f64,
            params.translation[1] + p.offset[1] as f64,
            params.translation[2] + p.offset[2] as f64,
        ];
        let body = p.vertices();
        let rest: Vec<[f32; 3]> = p
            .rest
            .vertices()
            .iter()
            .map(|v| v.map(|x| x as f32))
            .collect();
        // Anny's gender phenotype: 0 male, 1 female.
        let female = params.shape[0] >= 0.5;
        let suits: Vec<&Garment> = w
            .suits
            .iter()
            .filter(|g| g.name.starts_with("female") == female)
            .collect();
        let suits = if suits.is_empty() {
            w.suits.iter().collect()
        } else {
            suits
        };
        let mut worn: Vec<&Garment> = vec![
            suits[rng.below(suits.len())],
            &w.shoes[rng.below(w.shoes.len())],
        ];
        let designs = match loose_split {
            Some(split) => loose::draw(rng, female, split, LOOSE_SHARE),
            None => Vec::new(),
        };
        let long_hair = designs.iter().any(|d| d.0.kind == LooseKind::LongHair);
        if !w.hair.is_empty() && rng.chance(0.8) && !long_hair {
            worn.push(&w.hair[rng.below(w.hair.len())]);
        }
        let skin = skin_colour(rng);
        let mut colours = vec![skin];
        for g in &worn {
            colours.push(match g.kind {
                GarmentKind::Hair => hair_colour(rng),
                GarmentKind::Shoes => random_colour(rng).map(|c| c / 2),
                GarmentKind::Suit => random_colour(rng),
            });
        }
        let dresser = Dresser {
            base: &w.base,
            faces: &self.faces,
        };
        let regions = self.model.vertex_regions();
        // Body minus hidden vertices.
        let hidden = w.hidden_vertices(&worn);
        let mut positions = body.clone();
        let mut labels: Vec<u16> = regions.iter().map(|&r| r as u16).collect();
        let mut cols = vec![[skin[0], skin[1], skin[2], 255]; body.len()];
        let mut triangles: Vec<[u32; 3]> = self
            .faces
            .iter()
            .filter(|t| !t.iter().any(|&v| hidden[v as usize]))
            .copied()
            .collect();
        let mut carriers: Vec<u32> = Vec::new();
        for (g, c) in worn.iter().zip(&colours[1..]) {
            let v = dresser.place(g, &rest, &p.local, Path::new(&g.name))?;
            let first = positions.len() as u32;
            let o = p.offset;
            positions.extend(v.iter().map(|x| [x[0] + o[0], x[1] + o[1], x[2] + o[2]]));
            // Regions from the carrier body vertex of each garment vertex's first base vertex.
            let first_carrier = carriers.len();
            carriers.extend(g.base_of_vertices().map(|b| w.base.carrier(b, &self.faces)));
            labels.extend(
                carriers[first_carrier..]
                    .iter()
                    .map(|&c| regions[c as usize] as u16),
            );
            // A little shading variation per garment vertex keeps folds visible.
            cols.extend((0..v.len()).map(|_| [c[0], c[1], c[2], 255]));
            triangles.extend(g.triangles.iter().map(|t| t.map(|i| i + first)));
        }
        let clothed = TriMesh::new(positions, triangles)
            .with_colors(cols)
            .with_labels(labels);
        let mut garments: Vec<String> = worn.iter().map(|g| g.name.clone()).collect();
        let mut pending = Vec::new();
        for (d, ease, flare) in designs {
            let c = if d.kind == LooseKind::LongHair {
                hair_colour(rng)
            } else {
                random_colour(rng)
            };
            garments.push(d.name.to_string());
            colours.push(c);
            pending.push((d, ease, flare, c));
        }
        Ok(Person {
            params,
            garments,
            colours,
            body,
            clothed,
            actor: None,
            loose: loose_split.map(|_| Vec::new()),
            pending,
            carriers,
        })
    }

    /// Drapes every person's pending loose garments, in person order: against all bodies of the
    /// scene within reach and the loose garments draped before; then each person's clothed mesh
    /// loses the faces its loose garments cover and gains the garments' closed shells.
    fn drape_loose(
        &self,
        people: &mut [Person],
        placed: &[Placed],
        solids: &[Solid],
    ) -> Result<(), SynthError> {
        if people.iter().all(|p| p.pending.is_empty()) {
            return Ok(());
        }
        let faces = &self.faces;
        let normals: Vec<Vec<[f32; 3]>> = people
            .iter()
            .map(|p| {
                crate::garment::vertex_normals(&p.body, faces)
                    .into_iter()
                    .map(|n| {
                        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
                        [n[0] / l, n[1] / l, n[2] / l]
                    })
                    .collect()
            })
            .collect();
        let boxes: Vec<([f32; 3], [f32; 3])> = people.iter().map(|p| bounds(&p.body)).collect();
        let mut owned: Vec<Option<MeshSdf>> = (0..people.len()).map(|_| None).collect();
        let mut suits: Vec<Surface> = vec![(Vec::new(), Vec::new()); people.len()];
        let mut draped: Vec<Surface> = Vec::new();
        let vreg = self.model.vertex_regions();
        let freg = self.model.face_regions();
        let names: Vec<String> = self
            .model
            .regions()
            .iter()
            .map(|r| r.name.clone())
            .collect();
        for k in 0..people.len() {
            if people[k].pending.is_empty() {
                continue;
            }
            // Bodies within reach (boxes at most REACH_M apart: the widest hem, a long dress, reaches
            // about 0.45 m out of its body's box), this person's first.
            let near = |j: usize| {
                let (la, ha) = boxes[k];
                let (lb, hb) = boxes[j];
                (0..3).all(|a| la[a] <= hb[a] + REACH_M && lb[a] <= ha[a] + REACH_M)
            };
            let order: Vec<usize> = std::iter::once(k)
                .chain((0..people.len()).filter(|&j| j != k && near(j)))
                .collect();
            let ts = std::time::Instant::now();
            for &j in &order {
                if suits[j].0.is_empty() && owned[j].is_none() {
                    // The placement's signed distance of the body (local frame) when there is
                    // one, else a new one in the world frame.
                    if solids.len() != people.len() {
                        owned[j] = Some(
                            MeshSdf::new(&TriMesh::new(people[j].body.clone(), faces.clone()))
                                .map_err(|e| SynthError::Body(e.to_string()))?,
                        );
                    }
                    let carriers = &people[j].carriers;
                    // The person's MakeHuman garments (the clothed mesh past the body's
                    // vertices, those still drawn), with the normal of the body under them.
                    let c = &people[j].clothed;
                    let nb = people[j].body.len();
                    let mut used = vec![false; c.positions.len()];
                    for t in &c.triangles {
                        for &v in t {
                            used[v as usize] = true;
                        }
                    }
                    let keep: Vec<usize> = (nb..nb + carriers.len()).filter(|&v| used[v]).collect();
                    let pts: Vec<[f32; 3]> = keep.iter().map(|&v| c.positions[v]).collect();
                    let ns: Vec<[f32; 3]> = keep
                        .iter()
                        .map(|&v| normals[j][carriers[v - nb] as usize])
                        .collect();
                    suits[j] = (pts, ns);
                }
            }
            if std::env::var_os("TROUPE_SYNTH_PROFILE").is_some() {
                eprintln!(
                    "    bodies and suits: {:.1} ms",
                    ts.elapsed().as_secs_f64() * 1e3
                );
            }
            let sdf_of = |j: usize| -> (&MeshSdf, [f32; 3]) {
                match &owned[j] {
                    Some(s) => (s, [0.0; 3]),
                    None => (solids[j].sdf(), placed[j].offset),
                }
            };
            let o = placed[k].offset;
            let keypoints: Vec<[f32; 3]> = placed[k]
                .keypoints
                .iter()
                .map(|q| [q[0] as f32 + o[0], q[1] as f32 + o[1], q[2] as f32 + o[2]])
                .collect();
            let body = loose::Body {
                vertices: &people[k].body,
                normals: &normals[k],
                faces,
                vertex_regions: vreg,
                face_regions: freg,
                region_names: &names,
                keypoints: &keypoints,
            };
            let mut built = Vec::new();
            for (d, ease, flare, colour) in people[k].pending.clone() {
                let obstacles = loose::Obstacles {
                    bodies: order
                        .iter()
                        .map(|&j| (people[j].body.as_slice(), normals[j].as_slice()))
                        .collect(),
                    sdfs: order.iter().map(|&j| sdf_of(j)).collect(),
                    garments: draped.clone(),
                    suits: order
                        .iter()
                        .map(|&j| (suits[j].0.as_slice(), suits[j].1.as_slice()))
                        .collect(),
                };
                let g = loose::make(&d, ease, flare, &body, &obstacles, &self.drape);
                let outer: Vec<[f32; 3]> = g
                    .outer
                    .iter()
                    .map(|(i, _)| g.mesh.positions[*i as usize])
                    .collect();
                let on: Vec<[f32; 3]> = g.outer.iter().map(|(_, n)| *n).collect();
                draped.push((outer, on));
                built.push((g, colour));
            }
            // The garments' shells merged, and what they cover.
            let mut sp = Vec::new();
            let mut st = Vec::new();
            let mut inner = Vec::new();
            for (g, _) in &built {
                let b = sp.len() as u32;
                sp.extend_from_slice(&g.mesh.positions);
                st.extend(g.mesh.triangles.iter().map(|t| t.map(|i| i + b)));
                inner.extend_from_slice(&g.reach);
            }
            let shell = TriMesh::new(sp, st);
            let shell_sdf = MeshSdf::new(&shell).map_err(|e| SynthError::Render(e.to_string()))?;
            let person = &mut people[k];
            let tc = std::time::Instant::now();
            // Only the vertices still drawn can be covered (the body under a suit is not).
            let n_clothed = person.clothed.positions.len();
            let mut drawn = vec![false; n_clothed];
            for t in &person.clothed.triangles {
                for &v in t {
                    drawn[v as usize] = true;
                }
            }
            let idx: Vec<usize> = (0..n_clothed).filter(|&v| drawn[v]).collect();
            let pts: Vec<[f32; 3]> = idx.iter().map(|&v| person.clothed.positions[v]).collect();
            let mut cov = vec![false; n_clothed];
            for (&v, c) in idx
                .iter()
                .zip(loose::covered(&shell_sdf, &shell, &inner, &pts))
            {
                cov[v] = c;
            }
            if std::env::var_os("TROUPE_SYNTH_PROFILE").is_some() {
                eprintln!("    covered: {:.1} ms", tc.elapsed().as_secs_f64() * 1e3);
            }
            let c = &person.clothed;
            let mut positions = c.positions.clone();
            let mut triangles: Vec<[u32; 3]> = c
                .triangles
                .iter()
                .filter(|t| !t.iter().any(|&v| cov[v as usize]))
                .copied()
                .collect();
            let mut labels = c.labels.clone().unwrap_or_default();
            let mut cols = c.colors.clone().unwrap_or_default();
            let (own, own_offset) = sdf_of(k);
            let mut records = Vec::new();
            for (g, colour) in built {
                let b = positions.len() as u32;
                let local: Vec<[f32; 3]> = g
                    .mesh
                    .positions
                    .iter()
                    .map(|p| {
                        [
                            p[0] - own_offset[0],
                            p[1] - own_offset[1],
                            p[2] - own_offset[2],
                        ]
                    })
                    .collect();
                labels.extend(
                    own.closest_points(&local)
                        .iter()
                        .map(|cp| freg[cp.triangle as usize] as u16),
                );
                cols.extend(
                    (0..g.mesh.positions.len()).map(|_| [colour[0], colour[1], colour[2], 255]),
                );
                positions.extend_from_slice(&g.mesh.positions);
                triangles.extend(g.mesh.triangles.iter().map(|t| t.map(|i| i + b)));
                records.push(g.record);
            }
            person.clothed = TriMesh::new(positions, triangles)
                .with_colors(cols)
                .with_labels(labels);
            person.loose = Some(records);
            person.pending.clear();
        }
        Ok(())
    }

    /// Contact signatures per pair, regions and vertices in contact per person.
    #[allow(clippy::type_complexity)]
    fn contacts(
        &self,
        bodies: &[&[[f32; 3]]],
        sdfs: &[Solid],
        offsets: &[[f32; 3]],
    ) -> (Vec<ContactPair>, Vec<Vec<bool>>, Vec<Vec<u32>>) {
        let n = bodies.len();
        let vreg = self.model.vertex_regions();
        let freg = self.model.face_regions();
        let regions = self.model.regions().len();
        let mut seg = vec![vec![false; regions]; n];
        let mut verts = vec![std::collections::BTreeSet::new(); n];
        let mut pairs = Vec::new();
        if n < 2 {
            return (Vec::new(), seg, vec![Vec::new(); n]);
        }
        // Conservative prefilter: a vertex within CONTACT_DISTANCE of a triangle lies in the
        // triangle's bounding box grown by CONTACT_DISTANCE, so only vertices in grid cells
        // touched by such a box are queried exactly.
        const CELL: f32 = 0.03;
        let cell = |p: [f32; 3]| p.map(|x| (x / CELL).floor() as i32);
        let boxes: Vec<([f32; 3], [f32; 3])> = bodies.iter().map(|b| bounds(b)).collect();
        let mut grids: Vec<Option<std::collections::HashSet<[i32; 3]>>> = vec![None; n];
        let grid_of = |b: &[[f32; 3]]| {
            let mut g = std::collections::HashSet::new();
            for t in &self.faces {
                let (lo, hi) = bounds(&t.map(|i| b[i as usize]));
                let lo = cell(lo.map(|x| x - CONTACT_DISTANCE));
                let hi = cell(hi.map(|x| x + CONTACT_DISTANCE));
                for i in lo[0]..=hi[0] {
                    for j in lo[1]..=hi[1] {
                        for k in lo[2]..=hi[2] {
                            g.insert([i, j, k]);
                        }
                    }
                }
            }
            g
        };
        for a in 0..n {
            for b in a + 1..n {
                let mut set = std::collections::BTreeSet::new();
                let (la, ha) = boxes[a];
                let (lb, hb) = boxes[b];
                if (0..3)
                    .any(|k| la[k] > hb[k] + CONTACT_DISTANCE || lb[k] > ha[k] + CONTACT_DISTANCE)
                {
                    continue;
                }
                for (x, y, flip) in [(a, b, false), (b, a, true)] {
                    if grids[y].is_none() {
                        grids[y] = Some(grid_of(bodies[y]));
                    }
                    let grid = grids[y].as_ref().expect("just built");
                    let near: Vec<usize> = (0..bodies[x].len())
                        .filter(|&v| grid.contains(&cell(bodies[x][v])))
                        .collect();
                    let o = offsets[y];
                    let pts: Vec<[f32; 3]> = near
                        .iter()
                        .map(|&v| {
                            let p = bodies[x][v];
                            [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
                        })
                        .collect();
                    for (&v, c) in near.iter().zip(sdfs[y].sdf().closest_points(&pts)) {
                        if c.signed_distance < CONTACT_DISTANCE {
                            let rx = vreg[v] as u16;
                            let ry = freg[c.triangle as usize] as u16;
                            set.insert(if flip { [ry, rx] } else { [rx, ry] });
                            seg[x][rx as usize] = true;
                            seg[y][ry as usize] = true;
                            verts[x].insert(v as u32);
                        }
                    }
                }
                if !set.is_empty() {
                    pairs.push(ContactPair {
                        people: [a, b],
                        regions: set.into_iter().collect(),
                    });
                }
            }
        }
        (
            pairs,
            seg,
            verts.into_iter().map(|s| s.into_iter().collect()).collect(),
        )
    }
}

impl Garment {
    /// The first base vertex of each garment vertex's binding.
    pub fn base_of_vertices(&self) -> impl Iterator<Item = u32> + '_ {
        self.first_bases()
    }
}

/// A closed body for inside tests, with a lazily filled grid of cells known to lie wholly
/// outside it (the signed distance at the cell centre exceeds the half-diagonal), so that most
/// points away from the body cost no distance query. People are only translated, so a body's
/// grid stays valid in its local frame.
struct Solid {
    mesh: TriMesh,
    sdf: std::cell::OnceCell<MeshSdf>,
    lo: [f32; 3],
    hi: [f32; 3],
    outside: std::cell::RefCell<std::collections::HashMap<[i32; 3], bool>>,
}

const SOLID_CELL: f32 = 0.04;

impl Solid {
    /// The body's mesh must be closed (checked once by [`Generator::load`]); its signed
    /// distance structure is built on first use only (people far apart need none).
    fn new(mesh: TriMesh) -> Self {
        let (lo, hi) = bounds(&mesh.positions);
        Self {
            mesh,
            sdf: Default::default(),
            lo,
            hi,
            outside: Default::default(),
        }
    }

    fn sdf(&self) -> &MeshSdf {
        self.sdf.get_or_init(|| {
            MeshSdf::new(&self.mesh).expect("body meshes are closed: checked in Generator::load")
        })
    }

    /// Deepest point inside the body (metres, 0 when none).
    fn max_depth(&self, points: impl Iterator<Item = [f32; 3]>) -> f32 {
        let half_diagonal = SOLID_CELL * 0.5 * 3f32.sqrt();
        let mut cache = self.outside.borrow_mut();
        let candidates: Vec<[f32; 3]> = points
            .filter(|p| {
                if (0..3).any(|k| p[k] < self.lo[k] || p[k] > self.hi[k]) {
                    return false;
                }
                let c = p.map(|x| (x / SOLID_CELL).floor() as i32);
                let outside = *cache.entry(c).or_insert_with(|| {
                    let centre = c.map(|i| (i as f32 + 0.5) * SOLID_CELL);
                    self.sdf().signed_distance(centre) > half_diagonal
                });
                !outside
            })
            .collect();
        if candidates.is_empty() {
            return 0.0;
        }
        self.sdf()
            .points_inside(&candidates)
            .into_iter()
            .map(|x| x.1)
            .fold(0.0, f32::max)
    }
}

/// Axis-aligned bounds of points.
/// An adult stature in metres for Anny's gender phenotype (0 male, 1 female, mixed between):
/// normal, mean 1.76 m for men and 1.63 m for women, standard deviation 7 cm, kept within 2.5
/// standard deviations (roughly the adult statures of national surveys).
fn adult_stature_m(gender: f64, rng: &mut Rng) -> f64 {
    let mean = 1.76 - 0.13 * gender;
    mean + rng.normal(0.07).clamp(-0.175, 0.175)
}

pub fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

fn make_occluder(rng: &mut Rng, body: &[[f32; 3]]) -> Occluder {
    let (lo, hi) = bounds(body);
    let cx = 0.5 * (lo[0] + hi[0]);
    // In front of the person (towards -Y, where the camera is placed), a little to one side.
    let front = lo[1] - rng.range(0.3, 0.8) as f32;
    let side = cx + rng.range(-0.35, 0.35) as f32;
    let kind = ["box", "pillar", "table"][rng.below(3)];
    let colour = random_colour(rng);
    let mesh = match kind {
        "box" => {
            let s = rng.range(0.5, 0.9) as f32;
            TriMesh::cuboid(
                [side - s / 2.0, front - s / 2.0, 0.0],
                [
                    side + s / 2.0,
                    front + s / 2.0,
                    s * rng.range(0.8, 1.4) as f32,
                ],
            )
        }
        "pillar" => {
            let w = rng.range(0.2, 0.4) as f32;
            let side = cx + rng.range(-0.25, 0.25) as f32;
            TriMesh::cuboid(
                [side - w / 2.0, front - w / 2.0, 0.0],
                [side + w / 2.0, front + w / 2.0, 2.6],
            )
        }
        _ => {
            let (w, d, h) = (
                rng.range(1.0, 1.6) as f32,
                rng.range(0.6, 0.9) as f32,
                rng.range(0.7, 0.8) as f32,
            );
            let mut parts = vec![TriMesh::cuboid(
                [side - w / 2.0, front - d / 2.0, h - 0.04],
                [side + w / 2.0, front + d / 2.0, h],
            )];
            for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                let x = side + sx * (w / 2.0 - 0.05);
                let y = front + sy * (d / 2.0 - 0.05);
                parts.push(TriMesh::cuboid(
                    [x - 0.03, y - 0.03, 0.0],
                    [x + 0.03, y + 0.03, h - 0.04],
                ));
            }
            merge(&parts)
        }
    };
    let n = mesh.positions.len();
    Occluder {
        kind,
        mesh: mesh.with_colors(vec![[colour[0], colour[1], colour[2], 255]; n]),
    }
}

fn merge(parts: &[TriMesh]) -> TriMesh {
    let mut p = Vec::new();
    let mut t = Vec::new();
    for m in parts {
        let o = p.len() as u32;
        p.extend_from_slice(&m.positions);
        t.extend(m.triangles.iter().map(|x| x.map(|i| i + o)));
    }
    TriMesh::new(p, t)
}

fn make_camera(
    rng: &mut Rng,
    people: &[Person],
    options: &SynthOptions,
) -> (PinholeCamera, Isometry3<f32>) {
    let all: Vec<[f32; 3]> = people
        .iter()
        .flat_map(|p| p.clothed.positions.iter().copied())
        .collect();
    let (lo, hi) = bounds(&all);
    let c = Vector3::new(
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    );
    let radius = 0.5 * Vector3::new(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]).norm();
    let fov = rng.range(40f64, 70.0).to_radians() as f32;
    let (w, h) = (options.width, options.height);
    let f = 0.5 * w.min(h) as f32 / (0.5 * fov).tan();
    // Mostly full view; sometimes closer (people partly out of view).
    let fill = if rng.chance(0.2) {
        rng.range(0.65, 0.9)
    } else {
        rng.range(0.95, 1.3)
    } as f32;
    let dist = radius / (0.5 * fov).sin() * fill;
    // Camera in front of the group (-Y side), within +-60 degrees, a little above or below.
    let az = rng.range(-1.05, 1.05) as f32 - std::f32::consts::FRAC_PI_2;
    let el = rng.range(-0.1, 0.35) as f32;
    let eye = c + dist * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let target = c + Vector3::new(
        rng.normal(0.05) as f32,
        rng.normal(0.05) as f32,
        rng.normal(0.08) as f32,
    );
    // the eye is `dist` from the group, at an elevation of -0.1 to 0.35 rad: never straight above
    let z = (target - eye).try_normalize(0.0).unwrap_or(Vector3::x());
    let x = z
        .cross(&Vector3::z())
        .try_normalize(0.0)
        .unwrap_or(Vector3::y());
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = -(rot * Point3::from(eye)).coords;
    let camera = PinholeCamera {
        fx: f,
        fy: f,
        cx: 0.5 * w as f32,
        cy: 0.5 * h as f32,
        width: w,
        height: h,
    };
    (camera, Isometry3::from_parts(Translation3::from(t), rot))
}

fn make_background(rng: &mut Rng, w: u32, h: u32) -> Vec<[u8; 3]> {
    let top = random_colour(rng);
    let bottom = random_colour(rng);
    let stripes = rng.chance(0.5);
    let period = rng.range(12.0, 60.0) as f32;
    let angle = rng.range(0.0, std::f64::consts::PI) as f32;
    let (s, c) = angle.sin_cos();
    let mut noise = rng.next_u64();
    let mut out = Vec::with_capacity((w * h) as usize);
    for v in 0..h {
        let t = v as f32 / h.max(1) as f32;
        for u in 0..w {
            noise ^= noise << 13;
            noise ^= noise >> 7;
            noise ^= noise << 17;
            let n = ((noise & 15) as f32 - 7.5) * 1.2;
            let mut k = 1.0;
            if stripes && ((u as f32 * c + v as f32 * s) / period).rem_euclid(2.0) < 1.0 {
                k = 0.85;
            }
            out.push([0, 1, 2].map(|i| {
                ((top[i] as f32 * (1.0 - t) + bottom[i] as f32 * t) * k + n).clamp(0.0, 255.0) as u8
            }));
        }
    }
    out
}
