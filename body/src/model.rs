//! The Anny body model exported by `tools/export_body_model.py`: its types and the model's
//! accessors; loading (`load`), shape (`shape`: phenotypes to rest vertices and joints) and posing
//! with Jacobians (`pose`) are in the submodules.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};

use crate::error::ParamsError;
use crate::linalg::Coef8;

mod load;
mod pose;
mod rig;
mod shape;
pub use rig::Rig;
/// The body model file format version this build reads.
pub const FORMAT_VERSION: u32 = 1;
/// Number of shape parameters (Anny phenotypes: gender, age, muscle, weight, height, proportions).
pub const SHAPE_COUNT: usize = 6;
/// Columns of a Jacobian per fitted bone (axis-angle).
const ROT: usize = 3;

/// One of the 75 contact regions.
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// For example `forearm.L.2`, `chest.1` (a midline region, its own mirror image).
    pub name: String,
    /// Index of the mirror-image region (itself for a midline region).
    pub mirror: usize,
    /// Faces of this region (each face belongs to exactly one region).
    pub faces: Vec<u32>,
    /// Vertices of this region (each vertex belongs to exactly one region).
    pub vertices: Vec<u32>,
}

/// Body parameters of the fitting parameterisation. All rotations are axis-angle vectors in
/// world-aligned axes at the bone's head (Anny's `local-ref` parameterisation): Z up, metres,
/// -Y the body's front, +X the body's left.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyParams {
    /// The 6 phenotypes in [0, 1] (values outside are clamped, with a zero derivative).
    pub shape: Vec<f64>,
    /// Rotation of the root bone (the whole body) about the root joint.
    pub global_rotation: [f64; 3],
    /// One rotation per bone of [`BodyModel::body_bones`], in that order; other bones stay at
    /// their reference orientation.
    pub body_pose: Vec<[f64; 3]>,
    /// Position of the root joint.
    pub translation: [f64; 3],
}

impl BodyParams {
    /// The parameters as one vector, in the order of the Jacobian columns: global rotation,
    /// body pose, shape, translation.
    pub fn to_vector(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(3 + 3 * self.body_pose.len() + self.shape.len() + 3);
        out.extend_from_slice(&self.global_rotation);
        for r in &self.body_pose {
            out.extend_from_slice(r);
        }
        out.extend_from_slice(&self.shape);
        out.extend_from_slice(&self.translation);
        out
    }

    /// The inverse of [`BodyParams::to_vector`], for `body_bones` fitted bones and `shape_count`
    /// shape parameters.
    pub fn from_vector(
        values: &[f64],
        body_bones: usize,
        shape_count: usize,
    ) -> Result<Self, ParamsError> {
        let expected = 3 + 3 * body_bones + shape_count + 3;
        if values.len() != expected {
            return Err(ParamsError::Count {
                what: "parameter vector",
                expected,
                found: values.len(),
            });
        }
        let r = |i: usize| [values[i], values[i + 1], values[i + 2]];
        let s = 3 + 3 * body_bones;
        Ok(Self {
            global_rotation: r(0),
            body_pose: (0..body_bones).map(|b| r(3 + 3 * b)).collect(),
            shape: values[s..s + shape_count].to_vec(),
            translation: r(s + shape_count),
        })
    }
}

/// A posed body.
#[derive(Debug, Clone, PartialEq)]
pub struct Posed {
    pub vertices: Vec<[f64; 3]>,
    /// Posed bone heads, one per bone of [`BodyModel::bone_names`].
    pub joints: Vec<[f64; 3]>,
    /// The 23 keypoints of [`BodyModel::keypoint_names`].
    pub keypoints: Vec<[f64; 3]>,
}

/// A dense Jacobian, row-major: 3 rows (x, y, z) per point, one column per parameter in the
/// order of [`BodyParams::to_vector`].
#[derive(Debug, Clone, PartialEq)]
pub struct Jacobian {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Jacobian {
    pub fn get(&self, row: usize, col: usize) -> f64 {
        self.data[row * self.cols + col]
    }
    /// The 3 x cols block of point `i`.
    pub fn point(&self, i: usize) -> &[f64] {
        &self.data[3 * i * self.cols..3 * (i + 1) * self.cols]
    }
}

/// Points (keypoints or vertices) with their Jacobian.
#[derive(Debug, Clone, PartialEq)]
pub struct PointsJacobian {
    pub points: Vec<[f64; 3]>,
    pub jacobian: Jacobian,
}

/// Rest state of one shape: rest vertices and joints (bone heads).
#[derive(Debug, Clone)]
pub struct RestBody {
    shape: ShapeState,
    vertices: Vec<Vector3<f64>>,
}

impl RestBody {
    pub fn phenotypes(&self) -> [f64; SHAPE_COUNT] {
        self.shape.phenotypes
    }
    pub fn vertices(&self) -> Vec<[f64; 3]> {
        self.vertices.iter().map(|v| [v.x, v.y, v.z]).collect()
    }
    pub fn joints(&self) -> Vec<[f64; 3]> {
        self.shape.joints.iter().map(|v| [v.x, v.y, v.z]).collect()
    }
}

#[derive(Debug, Clone)]
struct ShapeMapping {
    n_targets: usize,
    /// Per target and phenotype, the variation used (index within the phenotype's anchors).
    variation: Vec<[Option<u8>; SHAPE_COUNT]>,
    scale: Vec<f64>,
    anchors: [Vec<f64>; SHAPE_COUNT],
    /// `n_targets x n_basis`, row-major.
    projection: Vec<f64>,
}

/// Evaluated shape: basis coefficients, rest joints and orientations, optionally derivatives.
#[derive(Debug, Clone)]
struct ShapeState {
    phenotypes: [f64; SHAPE_COUNT],
    coefficients: Vec<f64>,
    joints: Vec<Vector3<f64>>,
    orientations: Vec<Matrix3<f64>>,
    derivatives: Option<ShapeDerivatives>,
}

#[derive(Debug, Clone)]
struct ShapeDerivatives {
    /// Per basis shape: the coefficient, then its derivatives along the 6 phenotypes.
    coef8: Vec<Coef8>,
    joints: Vec<[Vector3<f64>; SHAPE_COUNT]>,
    orientations: Vec<[Matrix3<f64>; SHAPE_COUNT]>,
}

/// Bone transforms of one pose. Skinning maps a rest point x of bone b to `g[b] x + t[b]`.
struct Kinematics {
    g: Vec<Matrix3<f64>>,
    t: Vec<Vector3<f64>>,
    /// Posed joints (bone heads).
    w: Vec<Vector3<f64>>,
    /// Per fitted bone, the world axes of its three rotation parameters (columns).
    axes: Vec<Matrix3<f64>>,
    /// Root frame: `dw_root / dtranslation`.
    translation_axes: Matrix3<f64>,
    derivatives: Option<KinematicDerivatives>,
}

struct KinematicDerivatives {
    g: Vec<[Matrix3<f64>; SHAPE_COUNT]>,
    t: Vec<[Vector3<f64>; SHAPE_COUNT]>,
}

/// A contribution `g[bone] x + m t[bone]` to a point (a keypoint or a vertex).
struct Pair {
    bone: usize,
    m: f64,
    x: Vector3<f64>,
    dx: [Vector3<f64>; SHAPE_COUNT],
}

/// The keypoint regressor folded through the skinning weights: keypoint k is
/// `sum over its pairs of g[bone] X + m t[bone]`, X linear in the shape coefficients.
#[derive(Debug, Clone)]
struct KeypointPairs {
    offsets: Vec<usize>,
    bone: Vec<usize>,
    m: Vec<f64>,
    x0: Vec<Vector3<f64>>,
    /// `pairs x 3 x n_basis`.
    basis: Vec<f64>,
}

/// The body model: Anny on one topology.
#[derive(Debug, Clone)]
pub struct BodyModel {
    path: PathBuf,
    topology: String,
    n_vertices: usize,
    n_basis: usize,
    template: Vec<f64>,
    /// Vertex-major shape basis: `V x 3 x n_basis`.
    basis: Vec<f32>,
    faces: Vec<[u32; 3]>,
    shape: ShapeMapping,
    joint_template: Vec<Vector3<f64>>,
    /// `B x 3 x n_basis`.
    joint_basis: Vec<f64>,
    orientation_template: Vec<Matrix3<f64>>,
    /// `B x 9 x n_basis` (row-major 3x3).
    orientation_basis: Vec<f64>,
    reference: Vec<Matrix3<f64>>,
    parents: Vec<Option<usize>>,
    skin_offsets: Vec<usize>,
    skin_bones: Vec<usize>,
    skin_weights: Vec<f64>,
    keypoints: KeypointPairs,
    bone_names: Vec<String>,
    keypoint_names: Vec<String>,
    phenotype_names: Vec<String>,
    /// Fitted bones, the root first.
    fitted: Vec<usize>,
    /// Per bone, the fitted bones among itself and its ancestors (indices into `fitted`).
    fitted_ancestors: Vec<Vec<usize>>,
    /// Bones that move some keypoint (skinning a keypoint vertex, or an ancestor of one).
    keypoint_bones: Vec<bool>,
    regions: Vec<Region>,
    vertex_regions: Vec<u8>,
    face_regions: Vec<u8>,
    vertex_mirror: Vec<u32>,
    licences: String,
    source: String,
}

fn vec3(data: &[f64], i: usize) -> Vector3<f64> {
    Vector3::new(data[3 * i], data[3 * i + 1], data[3 * i + 2])
}

fn mat3(data: &[f64], i: usize) -> Matrix3<f64> {
    Matrix3::from_row_slice(&data[9 * i..9 * i + 9])
}

fn check_finite(values: &[f64], what: &'static str) -> Result<(), ParamsError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ParamsError::NotFinite { what })
    }
}

impl BodyModel {
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// Anny topology name (`notoes`, `notoes_collapse10pc`).
    pub fn topology(&self) -> &str {
        &self.topology
    }
    pub fn vertex_count(&self) -> usize {
        self.n_vertices
    }
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }
    pub fn bone_names(&self) -> &[String] {
        &self.bone_names
    }
    /// Parent of each bone (`None` for the root); parents precede children.
    pub fn parents(&self) -> &[Option<usize>] {
        &self.parents
    }
    pub fn keypoint_names(&self) -> &[String] {
        &self.keypoint_names
    }
    pub fn phenotype_names(&self) -> &[String] {
        &self.phenotype_names
    }
    /// The fitted body bones (excluding the root, whose rotation is the global rotation), in the
    /// order of [`BodyParams::body_pose`], as bone indices.
    pub fn body_bones(&self) -> &[usize] {
        &self.fitted[1..]
    }
    /// Number of Jacobian columns: 3 x (1 + body bones) + 6 + 3.
    pub fn parameter_count(&self) -> usize {
        ROT * self.fitted.len() + SHAPE_COUNT + 3
    }
    /// First Jacobian column of the shape parameters.
    pub fn shape_column(&self) -> usize {
        ROT * self.fitted.len()
    }
    /// First Jacobian column of the translation.
    pub fn translation_column(&self) -> usize {
        ROT * self.fitted.len() + SHAPE_COUNT
    }
    /// The 75 contact regions.
    pub fn regions(&self) -> &[Region] {
        &self.regions
    }
    /// Region index of each vertex.
    pub fn vertex_regions(&self) -> &[u8] {
        &self.vertex_regions
    }
    /// Region index of each face.
    pub fn face_regions(&self) -> &[u8] {
        &self.face_regions
    }
    /// Mirror image (x -> -x in the rest pose) of each vertex.
    pub fn vertex_mirror(&self) -> &[u32] {
        &self.vertex_mirror
    }
    /// Licence statement of the exported data (JSON).
    pub fn licences(&self) -> &str {
        &self.licences
    }
    /// How the file was produced.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The root joint (bone 0's head) moves with the translation parameter `t` as `M t`, whatever
    /// the pose and shape; this is `M`, the root bone's reference orientation turned back (a
    /// rotation: its inverse is its transpose). `PersonRecord::translation` of the People message
    /// carries the root joint, so every stage turns it into the parameter and back through `M`.
    pub fn root_from_translation(&self) -> Matrix3<f64> {
        self.reference[0].transpose()
    }

    /// Default parameters: phenotypes 0.5, every bone at its reference orientation, root joint at
    /// the origin.
    pub fn neutral_params(&self) -> BodyParams {
        BodyParams {
            shape: vec![0.5; SHAPE_COUNT],
            global_rotation: [0.0; 3],
            body_pose: vec![[0.0; 3]; self.fitted.len() - 1],
            translation: [0.0; 3],
        }
    }

    /// Centre of each face of a mesh with this topology.
    pub fn face_centres(&self, vertices: &[[f64; 3]]) -> Vec<[f64; 3]> {
        self.faces
            .iter()
            .map(|f| {
                let mut c = [0.0; 3];
                for &i in f {
                    for d in 0..3 {
                        c[d] += vertices[i as usize][d] / 3.0;
                    }
                }
                c
            })
            .collect()
    }

    /// Centres of the faces of one region, in the order of `Region::faces`.
    pub fn region_face_centres(&self, vertices: &[[f64; 3]], region: usize) -> Vec<[f64; 3]> {
        self.regions[region]
            .faces
            .iter()
            .map(|&f| {
                let mut c = [0.0; 3];
                for &i in &self.faces[f as usize] {
                    for d in 0..3 {
                        c[d] += vertices[i as usize][d] / 3.0;
                    }
                }
                c
            })
            .collect()
    }
}
