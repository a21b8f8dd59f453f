//! The Anny body model exported by `tools/export_body_model.py`: loading, shape, posing.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};

use crate::error::{LoadError, ParamsError};
use crate::file::Reader;
use crate::linalg::{dot, dot8, dot8_f32, dot_f32, Coef8};
use crate::rotation;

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
    /// Loads a body model file (`models/body/anny_notoes.safetensors` or
    /// `models/body/anny_notoes_collapse10pc.safetensors`).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let buffer = std::fs::read(path).map_err(|source| LoadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let r = Reader::new(path, &buffer)?;
        let format = r.metadata.get("format").cloned();
        if format.as_deref() != Some("troupe-body-model") {
            return Err(LoadError::WrongFormat {
                path: path.to_path_buf(),
                found: format,
            });
        }
        let version = r.meta("format_version")?;
        if version != FORMAT_VERSION.to_string() {
            return Err(LoadError::WrongVersion {
                path: path.to_path_buf(),
                found: version.to_string(),
                expected: FORMAT_VERSION,
            });
        }
        let bone_names: Vec<String> = r.meta_json("bone_names")?;
        let keypoint_names: Vec<String> = r.meta_json("keypoint_names")?;
        let phenotype_names: Vec<String> = r.meta_json("phenotype_names")?;
        let region_names: Vec<String> = r.meta_json("region_names")?;
        let fitted_names: Vec<String> = r.meta_json("fitted_bones")?;
        let topology = r.meta("topology")?.to_string();
        let any = usize::MAX;

        let template = r.f32_as_f64("template_vertices", &[any, 3])?;
        let n_vertices = template.len() / 3;
        let basis_shape = r.shape("shape_basis")?;
        let n_basis = basis_shape.first().copied().unwrap_or(0);
        let basis_raw = r.f32("shape_basis", &[n_basis, n_vertices, 3])?;
        let mut basis = vec![0f32; basis_raw.len()];
        for a in 0..n_basis {
            for v in 0..n_vertices {
                for d in 0..3 {
                    basis[(v * 3 + d) * n_basis + a] = basis_raw[(a * n_vertices + v) * 3 + d];
                }
            }
        }
        let faces_flat = r.u32("faces", &[any, 3])?;
        if faces_flat.iter().any(|&i| i as usize >= n_vertices) {
            return Err(r.fail("tensor \"faces\" indexes a vertex out of range".into()));
        }
        let faces: Vec<[u32; 3]> = faces_flat
            .chunks_exact(3)
            .map(|f| [f[0], f[1], f[2]])
            .collect();

        // Shape mapping.
        if phenotype_names.len() != SHAPE_COUNT {
            return Err(r.fail(format!(
                "expected {SHAPE_COUNT} phenotypes, found {}",
                phenotype_names.len()
            )));
        }
        let projection = r.f32_as_f64("shape_projection", &[any, n_basis])?;
        let n_targets = projection.len() / n_basis.max(1);
        let scale = r.f64("shape_target_scale", &[n_targets])?;
        let mut anchors: [Vec<f64>; SHAPE_COUNT] = Default::default();
        for (q, name) in phenotype_names.iter().enumerate() {
            anchors[q] = r.f64(&format!("shape_anchors_{name}"), &[any])?;
            if anchors[q].len() < 2 {
                return Err(r.fail(format!("shape_anchors_{name} needs at least 2 anchors")));
            }
        }
        let n_variations: usize = anchors.iter().map(Vec::len).sum();
        let mask = r.u8("shape_variation_mask", &[n_targets, n_variations])?;
        let mut variation = vec![[None; SHAPE_COUNT]; n_targets];
        for (k, var) in variation.iter_mut().enumerate() {
            let mut offset = 0;
            for q in 0..SHAPE_COUNT {
                for j in 0..anchors[q].len() {
                    if mask[k * n_variations + offset + j] != 0 {
                        if var[q].is_some() {
                            return Err(r.fail(format!(
                                "shape target {k} uses two variations of {}",
                                phenotype_names[q]
                            )));
                        }
                        var[q] = Some(j as u8);
                    }
                }
                offset += anchors[q].len();
            }
        }

        // Rig.
        let parents_raw = r.i32("parents", &[any])?;
        let n_bones = parents_raw.len();
        let mut parents = Vec::with_capacity(n_bones);
        for (b, &p) in parents_raw.iter().enumerate() {
            let parent = match (b, p) {
                (0, p) if p < 0 => None,
                (b, p) if p >= 0 && (p as usize) < b => Some(p as usize),
                _ => {
                    return Err(r.fail(format!(
                    "bone {b} has parent {p}; the root must come first and parents before children"
                )))
                }
            };
            parents.push(parent);
        }
        if bone_names.len() != n_bones {
            return Err(r.fail("bone_names does not match the rig".into()));
        }
        let joint_template: Vec<Vector3<f64>> = {
            let d = r.f32_as_f64("joint_template", &[n_bones, 3])?;
            (0..n_bones).map(|b| vec3(&d, b)).collect()
        };
        let jb = r.f32_as_f64("joint_basis", &[n_basis, n_bones, 3])?;
        let mut joint_basis = vec![0.0; jb.len()];
        for a in 0..n_basis {
            for b in 0..n_bones {
                for d in 0..3 {
                    joint_basis[(b * 3 + d) * n_basis + a] = jb[(a * n_bones + b) * 3 + d];
                }
            }
        }
        let orientation_template: Vec<Matrix3<f64>> = {
            let d = r.f32_as_f64("orientation_template", &[n_bones, 3, 3])?;
            (0..n_bones).map(|b| mat3(&d, b)).collect()
        };
        let ob = r.f32_as_f64("orientation_basis", &[n_basis, n_bones, 3, 3])?;
        let mut orientation_basis = vec![0.0; ob.len()];
        for a in 0..n_basis {
            for b in 0..n_bones {
                for e in 0..9 {
                    orientation_basis[(b * 9 + e) * n_basis + a] = ob[(a * n_bones + b) * 9 + e];
                }
            }
        }
        let reference: Vec<Matrix3<f64>> = {
            let d = r.f32_as_f64("reference_orientations", &[n_bones, 3, 3])?;
            (0..n_bones).map(|b| mat3(&d, b)).collect()
        };

        // Skinning.
        let skin_offsets: Vec<usize> = r
            .u32("skin_offsets", &[n_vertices + 1])?
            .into_iter()
            .map(|o| o as usize)
            .collect();
        let skin_bones: Vec<usize> = r
            .u16("skin_bones", &[any])?
            .into_iter()
            .map(usize::from)
            .collect();
        let skin_weights = r.f32_as_f64("skin_weights", &[skin_bones.len()])?;
        let monotone = skin_offsets.windows(2).all(|w| w[0] <= w[1]);
        if !monotone
            || skin_offsets.first() != Some(&0)
            || skin_offsets.last() != Some(&skin_bones.len())
            || skin_bones.iter().any(|&b| b >= n_bones)
        {
            return Err(
                r.fail("skinning weights (skin_offsets, skin_bones) are inconsistent".into())
            );
        }

        // Keypoints, folded through skinning into (keypoint, bone) pairs.
        let n_keypoints = keypoint_names.len();
        let kp_offsets = r.u32("keypoint_offsets", &[n_keypoints + 1])?;
        let kp_vertices = r.u32("keypoint_vertices", &[any])?;
        let kp_weights = r.f32_as_f64("keypoint_weights", &[kp_vertices.len()])?;
        if kp_offsets.last().map(|&o| o as usize) != Some(kp_vertices.len())
            || kp_offsets.windows(2).any(|w| w[0] > w[1])
            || kp_vertices.iter().any(|&v| v as usize >= n_vertices)
        {
            return Err(r.fail("keypoint regressor tensors are inconsistent".into()));
        }
        let mut keypoints = KeypointPairs {
            offsets: vec![0],
            bone: vec![],
            m: vec![],
            x0: vec![],
            basis: vec![],
        };
        for k in 0..n_keypoints {
            let mut m = vec![0.0; n_bones];
            let mut x0 = vec![Vector3::zeros(); n_bones];
            let mut xb = vec![0.0; n_bones * 3 * n_basis];
            for e in kp_offsets[k] as usize..kp_offsets[k + 1] as usize {
                let v = kp_vertices[e] as usize;
                for s in skin_offsets[v]..skin_offsets[v + 1] {
                    let b = skin_bones[s];
                    let c = kp_weights[e] * skin_weights[s];
                    m[b] += c;
                    x0[b] += vec3(&template, v) * c;
                    for d in 0..3 {
                        let src = &basis[(v * 3 + d) * n_basis..(v * 3 + d + 1) * n_basis];
                        let dst = &mut xb[(b * 3 + d) * n_basis..(b * 3 + d + 1) * n_basis];
                        for (o, &i) in dst.iter_mut().zip(src) {
                            *o += c * f64::from(i);
                        }
                    }
                }
            }
            for b in 0..n_bones {
                if m[b] != 0.0 {
                    keypoints.bone.push(b);
                    keypoints.m.push(m[b]);
                    keypoints.x0.push(x0[b]);
                    keypoints
                        .basis
                        .extend_from_slice(&xb[b * 3 * n_basis..(b + 1) * 3 * n_basis]);
                }
            }
            keypoints.offsets.push(keypoints.bone.len());
        }

        let mut keypoint_bones = vec![false; n_bones];
        for &b in &keypoints.bone {
            let mut cur = Some(b);
            while let Some(c) = cur {
                keypoint_bones[c] = true;
                cur = parents[c];
            }
        }

        // Fitted bones.
        let mut fitted = Vec::with_capacity(fitted_names.len());
        for name in &fitted_names {
            match bone_names.iter().position(|b| b == name) {
                Some(b) => fitted.push(b),
                None => return Err(r.fail(format!("fitted bone {name:?} is not in the rig"))),
            }
        }
        if fitted.len() > 64 {
            return Err(r.fail(format!(
                "{} fitted bones, at most 64 are supported",
                fitted.len()
            )));
        }
        if fitted.first() != Some(&0) {
            return Err(r.fail("the first fitted bone must be the root".into()));
        }
        let mut fitted_ancestors = vec![Vec::new(); n_bones];
        for b in 0..n_bones {
            let mut chain = vec![];
            let mut cur = Some(b);
            while let Some(c) = cur {
                if let Some(f) = fitted.iter().position(|&x| x == c) {
                    chain.push(f);
                }
                cur = parents[c];
            }
            fitted_ancestors[b] = chain;
        }

        // Regions.
        let vertex_regions = r.u8("vertex_regions", &[n_vertices])?;
        let face_regions = r.u8("face_regions", &[faces.len()])?;
        let region_mirror = r.u8("region_mirror", &[region_names.len()])?;
        let vertex_mirror = r.u32("vertex_mirror", &[n_vertices])?;
        let n_regions = region_names.len();
        if vertex_regions
            .iter()
            .chain(&face_regions)
            .chain(&region_mirror)
            .any(|&x| x as usize >= n_regions)
            || vertex_mirror.iter().any(|&v| v as usize >= n_vertices)
        {
            return Err(r.fail("region tensors index out of range".into()));
        }
        let mut regions: Vec<Region> = region_names
            .iter()
            .zip(&region_mirror)
            .map(|(name, &mirror)| Region {
                name: name.clone(),
                mirror: mirror as usize,
                faces: vec![],
                vertices: vec![],
            })
            .collect();
        for (f, &reg) in face_regions.iter().enumerate() {
            regions[reg as usize].faces.push(f as u32);
        }
        for (v, &reg) in vertex_regions.iter().enumerate() {
            regions[reg as usize].vertices.push(v as u32);
        }

        Ok(Self {
            path: path.to_path_buf(),
            topology,
            n_vertices,
            n_basis,
            template,
            basis,
            faces,
            shape: ShapeMapping {
                n_targets,
                variation,
                scale,
                anchors,
                projection,
            },
            joint_template,
            joint_basis,
            orientation_template,
            orientation_basis,
            reference,
            parents,
            skin_offsets,
            skin_bones,
            skin_weights,
            keypoints,
            bone_names,
            keypoint_names,
            phenotype_names,
            fitted,
            fitted_ancestors,
            keypoint_bones,
            regions,
            vertex_regions,
            face_regions,
            vertex_mirror,
            licences: r.meta("licences")?.to_string(),
            source: r.meta("source")?.to_string(),
        })
    }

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

    // ------------------------------------------------------------------------------------------
    // Shape
    // ------------------------------------------------------------------------------------------

    fn phenotypes(&self, shape: &[f64]) -> Result<[f64; SHAPE_COUNT], ParamsError> {
        if shape.len() != SHAPE_COUNT {
            return Err(ParamsError::Count {
                what: "shape",
                expected: SHAPE_COUNT,
                found: shape.len(),
            });
        }
        check_finite(shape, "shape")?;
        let mut p = [0.0; SHAPE_COUNT];
        p.copy_from_slice(shape);
        Ok(p)
    }

    /// Hat-function interpolation weights of phenotype `q` (Anny's
    /// `linear_interpolation_coefficients`, clamped) and their derivatives.
    fn hat(&self, q: usize, value: f64) -> (Vec<f64>, Vec<f64>) {
        let a = &self.shape.anchors[q];
        let n = a.len();
        let (lo, hi) = (a[0], a[n - 1]);
        let inside = (lo..=hi).contains(&value);
        let v = value.clamp(lo, hi);
        let idx = a
            .iter()
            .position(|&x| x >= v)
            .unwrap_or(n - 1)
            .clamp(1, n - 1);
        let span = a[idx] - a[idx - 1];
        let alpha = (v - a[idx - 1]) / span;
        let mut w = vec![0.0; n];
        let mut dw = vec![0.0; n];
        w[idx - 1] = 1.0 - alpha;
        w[idx] = alpha;
        if inside {
            dw[idx - 1] = -1.0 / span;
            dw[idx] = 1.0 / span;
        }
        (w, dw)
    }

    /// `derivatives`: none, or the bones whose rest joint and orientation need them.
    fn shape_state(
        &self,
        phenotypes: [f64; SHAPE_COUNT],
        derivative_bones: Option<&[bool]>,
    ) -> ShapeState {
        let derivatives = derivative_bones.is_some();
        let na = self.n_basis;
        let hats: Vec<(Vec<f64>, Vec<f64>)> = (0..SHAPE_COUNT)
            .map(|q| self.hat(q, phenotypes[q]))
            .collect();
        let mut coefficients = vec![0.0; na];
        let mut dcoef: [Vec<f64>; SHAPE_COUNT] = Default::default();
        if derivatives {
            for d in dcoef.iter_mut() {
                *d = vec![0.0; na];
            }
        }
        for k in 0..self.shape.n_targets {
            let var = &self.shape.variation[k];
            let factors: [f64; SHAPE_COUNT] =
                std::array::from_fn(|q| var[q].map_or(1.0, |j| hats[q].0[j as usize]));
            let weight = self.shape.scale[k] * factors.iter().product::<f64>();
            let row = &self.shape.projection[k * na..(k + 1) * na];
            if weight != 0.0 {
                for (c, &p) in coefficients.iter_mut().zip(row) {
                    *c += weight * p;
                }
            }
            if derivatives {
                for q in 0..SHAPE_COUNT {
                    let Some(j) = var[q] else { continue };
                    let dfq = hats[q].1[j as usize];
                    if dfq == 0.0 {
                        continue;
                    }
                    let others: f64 = (0..SHAPE_COUNT)
                        .filter(|&o| o != q)
                        .map(|o| factors[o])
                        .product();
                    let dweight = self.shape.scale[k] * others * dfq;
                    if dweight != 0.0 {
                        for (c, &p) in dcoef[q].iter_mut().zip(row) {
                            *c += dweight * p;
                        }
                    }
                }
            }
        }
        let n_bones = self.bone_names.len();
        let mut joints = Vec::with_capacity(n_bones);
        let mut orientations = Vec::with_capacity(n_bones);
        let coef8: Vec<Coef8> = if derivatives {
            (0..na)
                .map(|a| {
                    let mut c = [0.0; 8];
                    c[0] = coefficients[a];
                    for q in 0..SHAPE_COUNT {
                        c[q + 1] = dcoef[q][a];
                    }
                    c
                })
                .collect()
        } else {
            Vec::new()
        };
        let n_der = if derivatives { n_bones } else { 0 };
        let mut dj = vec![[Vector3::zeros(); SHAPE_COUNT]; n_der];
        let mut dr = vec![[Matrix3::zeros(); SHAPE_COUNT]; n_der];
        for b in 0..n_bones {
            let jrow = |d: usize| &self.joint_basis[(b * 3 + d) * na..(b * 3 + d + 1) * na];
            let orow = |e: usize| &self.orientation_basis[(b * 9 + e) * na..(b * 9 + e + 1) * na];
            let mut h = self.joint_template[b];
            let mut m = self.orientation_template[b];
            let mut dm = [Matrix3::zeros(); SHAPE_COUNT];
            let bone_derivatives = derivative_bones.is_some_and(|mask| mask[b]);
            if bone_derivatives {
                for d in 0..3 {
                    let v = dot8(jrow(d), &coef8);
                    h[d] += v[0];
                    for q in 0..SHAPE_COUNT {
                        dj[b][q][d] = v[q + 1];
                    }
                }
                for e in 0..9 {
                    let v = dot8(orow(e), &coef8);
                    m[(e / 3, e % 3)] += v[0];
                    for q in 0..SHAPE_COUNT {
                        dm[q][(e / 3, e % 3)] = v[q + 1];
                    }
                }
            } else {
                for d in 0..3 {
                    h[d] += dot(jrow(d), &coefficients);
                }
                for e in 0..9 {
                    m[(e / 3, e % 3)] += dot(orow(e), &coefficients);
                }
            }
            let (r, s) = rotation::special_procrustes(&m);
            if bone_derivatives {
                for q in 0..SHAPE_COUNT {
                    dr[b][q] = rotation::special_procrustes_derivative(&r, &s, &dm[q]);
                }
            }
            joints.push(h);
            orientations.push(r);
        }
        let derivatives = derivatives.then_some(ShapeDerivatives {
            coef8,
            joints: dj,
            orientations: dr,
        });
        ShapeState {
            phenotypes,
            coefficients,
            joints,
            orientations,
            derivatives,
        }
    }

    /// Rest vertex `v` for coefficients `c`.
    #[inline]
    fn rest_vertex(&self, v: usize, c: &[f64]) -> Vector3<f64> {
        let na = self.n_basis;
        let mut out = vec3(&self.template, v);
        for d in 0..3 {
            out[d] += dot_f32(&self.basis[(v * 3 + d) * na..(v * 3 + d + 1) * na], c);
        }
        out
    }

    /// Rest vertex `v` and its derivatives along the 6 phenotypes.
    fn rest_vertex_with_derivatives(
        &self,
        v: usize,
        state: &ShapeState,
    ) -> (Vector3<f64>, [Vector3<f64>; SHAPE_COUNT]) {
        let na = self.n_basis;
        let mut x = vec3(&self.template, v);
        let mut dx = [Vector3::zeros(); SHAPE_COUNT];
        let Some(der) = &state.derivatives else {
            return (self.rest_vertex(v, &state.coefficients), dx);
        };
        for d in 0..3 {
            let acc = dot8_f32(
                &self.basis[(v * 3 + d) * na..(v * 3 + d + 1) * na],
                &der.coef8,
            );
            x[d] += acc[0];
            for q in 0..SHAPE_COUNT {
                dx[q][d] = acc[q + 1];
            }
        }
        (x, dx)
    }

    /// Rest vertices and joints of one shape (the 6 phenotypes).
    pub fn rest(&self, shape: &[f64]) -> Result<RestBody, ParamsError> {
        let state = self.shape_state(self.phenotypes(shape)?, None);
        let vertices = (0..self.n_vertices)
            .map(|v| self.rest_vertex(v, &state.coefficients))
            .collect();
        Ok(RestBody {
            shape: state,
            vertices,
        })
    }

    /// Standing height (metres) of a shape: the extent of its rest body along the body's up axis
    /// (Z), top of the head to the soles.
    pub fn standing_height(&self, shape: &[f64]) -> Result<f64, ParamsError> {
        let rest = self.rest(shape)?;
        let (lo, hi) = rest
            .vertices()
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v[2]), hi.max(v[2]))
            });
        Ok(hi - lo)
    }

    // ------------------------------------------------------------------------------------------
    // Pose
    // ------------------------------------------------------------------------------------------

    /// Per-bone rotations (axis-angle) of the fitted parameterisation.
    fn bone_rotations(&self, params: &BodyParams) -> Result<Vec<Vector3<f64>>, ParamsError> {
        if params.body_pose.len() != self.fitted.len() - 1 {
            return Err(ParamsError::Count {
                what: "body_pose",
                expected: self.fitted.len() - 1,
                found: params.body_pose.len(),
            });
        }
        check_finite(&params.global_rotation, "global_rotation")?;
        check_finite(&params.translation, "translation")?;
        check_finite(params.body_pose.as_flattened(), "body_pose")?;
        let mut rotations = vec![Vector3::zeros(); self.bone_names.len()];
        rotations[0] = Vector3::from(params.global_rotation);
        for (&b, r) in self.fitted[1..].iter().zip(&params.body_pose) {
            rotations[b] = Vector3::from(*r);
        }
        Ok(rotations)
    }

    fn kinematics(
        &self,
        state: &ShapeState,
        rotations: &[Vector3<f64>],
        translation: &Vector3<f64>,
    ) -> Kinematics {
        let n = self.bone_names.len();
        let h = &state.joints;
        let mut omega = Vec::with_capacity(n);
        let mut g = Vec::with_capacity(n);
        let mut hrot = Vec::with_capacity(n);
        let mut w: Vec<Vector3<f64>> = Vec::with_capacity(n);
        let mut b_mats = Vec::with_capacity(n);
        let u0t = self.reference[0].transpose();
        for b in 0..n {
            let d = rotation::exp(&rotations[b]);
            let (om, wb) = match self.parents[b] {
                None => (u0t * d, u0t * translation),
                Some(p) => (omega[p] * d, w[p] + hrot[p] * (h[b] - h[p])),
            };
            let bm = self.reference[b] * state.orientations[b].transpose();
            let gb = om * bm;
            omega.push(om);
            g.push(gb);
            hrot.push(if b == 0 { om } else { gb });
            w.push(wb);
            b_mats.push(bm);
        }
        let t = (0..n).map(|b| w[b] - g[b] * h[b]).collect();
        let axes = self
            .fitted
            .iter()
            .map(|&b| {
                let parent = self.parents[b].map_or(u0t, |p| omega[p]);
                parent * rotation::left_jacobian(&rotations[b])
            })
            .collect();
        let derivatives = state.derivatives.as_ref().map(|der| {
            let mut dg = vec![[Matrix3::zeros(); SHAPE_COUNT]; n];
            let mut dw = vec![[Vector3::zeros(); SHAPE_COUNT]; n];
            let mut dt = vec![[Vector3::zeros(); SHAPE_COUNT]; n];
            for b in 0..n {
                for q in 0..SHAPE_COUNT {
                    dg[b][q] = omega[b] * self.reference[b] * der.orientations[b][q].transpose();
                    if let Some(p) = self.parents[b] {
                        let dh_p = if p == 0 { Matrix3::zeros() } else { dg[p][q] };
                        dw[b][q] = dw[p][q]
                            + dh_p * (h[b] - h[p])
                            + hrot[p] * (der.joints[b][q] - der.joints[p][q]);
                    }
                    dt[b][q] = dw[b][q] - dg[b][q] * h[b] - g[b] * der.joints[b][q];
                }
            }
            KinematicDerivatives { g: dg, t: dt }
        });
        Kinematics {
            g,
            t,
            w,
            axes,
            translation_axes: u0t,
            derivatives,
        }
    }

    fn posed_vertex(&self, kin: &Kinematics, v: usize, x: &Vector3<f64>) -> Vector3<f64> {
        let mut out = Vector3::zeros();
        for s in self.skin_offsets[v]..self.skin_offsets[v + 1] {
            let b = self.skin_bones[s];
            out += (kin.g[b] * x + kin.t[b]) * self.skin_weights[s];
        }
        out
    }

    fn keypoint_pairs(&self, k: usize, state: &ShapeState, out: &mut Vec<Pair>) {
        out.clear();
        let na = self.n_basis;
        let kp = &self.keypoints;
        for e in kp.offsets[k]..kp.offsets[k + 1] {
            let mut x = kp.x0[e];
            let mut dx = [Vector3::zeros(); SHAPE_COUNT];
            for d in 0..3 {
                let row = &kp.basis[(e * 3 + d) * na..(e * 3 + d + 1) * na];
                match &state.derivatives {
                    Some(der) => {
                        let acc = dot8(row, &der.coef8);
                        x[d] += acc[0];
                        for q in 0..SHAPE_COUNT {
                            dx[q][d] = acc[q + 1];
                        }
                    }
                    None => x[d] += dot(row, &state.coefficients),
                }
            }
            out.push(Pair {
                bone: kp.bone[e],
                m: kp.m[e],
                x,
                dx,
            });
        }
    }

    fn vertex_pairs(&self, v: usize, state: &ShapeState, out: &mut Vec<Pair>) {
        out.clear();
        let (x, dx) = self.rest_vertex_with_derivatives(v, state);
        for s in self.skin_offsets[v]..self.skin_offsets[v + 1] {
            let m = self.skin_weights[s];
            out.push(Pair {
                bone: self.skin_bones[s],
                m,
                x: x * m,
                dx: dx.map(|d| d * m),
            });
        }
    }

    fn posed_pairs(kin: &Kinematics, pairs: &[Pair]) -> Vector3<f64> {
        pairs
            .iter()
            .map(|p| kin.g[p.bone] * p.x + kin.t[p.bone] * p.m)
            .sum()
    }

    /// The 3 x cols Jacobian block of a point given as pairs, written into `out`.
    fn pairs_jacobian(&self, kin: &Kinematics, pairs: &[Pair], out: &mut [f64]) {
        let cols = self.parameter_count();
        out.fill(0.0);
        let nf = self.fitted.len();
        let mut sums = [Vector3::zeros(); 64];
        let mut weights = [0.0; 64];
        let (sums, weights) = (&mut sums[..nf.min(64)], &mut weights[..nf.min(64)]);
        let mut total_m = 0.0;
        let sc = self.shape_column();
        for p in pairs {
            let posed = kin.g[p.bone] * p.x + kin.t[p.bone] * p.m;
            total_m += p.m;
            for &f in &self.fitted_ancestors[p.bone] {
                sums[f] += posed;
                weights[f] += p.m;
            }
            if let Some(der) = &kin.derivatives {
                for q in 0..SHAPE_COUNT {
                    let d =
                        der.g[p.bone][q] * p.x + kin.g[p.bone] * p.dx[q] + der.t[p.bone][q] * p.m;
                    for r in 0..3 {
                        out[r * cols + sc + q] += d[r];
                    }
                }
            }
        }
        for f in 0..nf {
            if weights[f] == 0.0 {
                continue;
            }
            // d point / d theta_i = a_i x (sum - m w_c) = -[s]_x a_i.
            let s = sums[f] - kin.w[self.fitted[f]] * weights[f];
            let block = -rotation::skew(&s) * kin.axes[f];
            for r in 0..3 {
                for i in 0..3 {
                    out[r * cols + ROT * f + i] = block[(r, i)];
                }
            }
        }
        let tc = self.translation_column();
        for r in 0..3 {
            for i in 0..3 {
                out[r * cols + tc + i] = kin.translation_axes[(r, i)] * total_m;
            }
        }
    }

    fn check_pose_input(
        &self,
        params: &BodyParams,
    ) -> Result<([f64; SHAPE_COUNT], Vec<Vector3<f64>>), ParamsError> {
        Ok((
            self.phenotypes(&params.shape)?,
            self.bone_rotations(params)?,
        ))
    }

    /// Poses every bone: `rotations` has one axis-angle vector per bone of
    /// [`BodyModel::bone_names`] (the root's is the global rotation), `translation` places the
    /// root joint.
    pub fn pose_all_bones(
        &self,
        shape: &[f64],
        rotations: &[[f64; 3]],
        translation: [f64; 3],
    ) -> Result<Posed, ParamsError> {
        let phenotypes = self.phenotypes(shape)?;
        if rotations.len() != self.bone_names.len() {
            return Err(ParamsError::Count {
                what: "rotations",
                expected: self.bone_names.len(),
                found: rotations.len(),
            });
        }
        check_finite(rotations.as_flattened(), "rotations")?;
        check_finite(&translation, "translation")?;
        let rotations: Vec<Vector3<f64>> = rotations.iter().map(|r| Vector3::from(*r)).collect();
        let state = self.shape_state(phenotypes, None);
        Ok(self.pose_state(&state, None, &rotations, &Vector3::from(translation)))
    }

    fn pose_state(
        &self,
        state: &ShapeState,
        rest: Option<&[Vector3<f64>]>,
        rotations: &[Vector3<f64>],
        translation: &Vector3<f64>,
    ) -> Posed {
        let kin = self.kinematics(state, rotations, translation);
        let vertices = (0..self.n_vertices)
            .map(|v| {
                let x = match rest {
                    Some(r) => r[v],
                    None => self.rest_vertex(v, &state.coefficients),
                };
                let p = self.posed_vertex(&kin, v, &x);
                [p.x, p.y, p.z]
            })
            .collect();
        let mut pairs = Vec::new();
        let keypoints = (0..self.keypoint_names.len())
            .map(|k| {
                self.keypoint_pairs(k, state, &mut pairs);
                let p = Self::posed_pairs(&kin, &pairs);
                [p.x, p.y, p.z]
            })
            .collect();
        Posed {
            vertices,
            joints: kin.w.iter().map(|w| [w.x, w.y, w.z]).collect(),
            keypoints,
        }
    }

    /// Posed vertices, joints and keypoints.
    pub fn pose(&self, params: &BodyParams) -> Result<Posed, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        let state = self.shape_state(phenotypes, None);
        Ok(self.pose_state(&state, None, &rotations, &Vector3::from(params.translation)))
    }

    /// Like [`BodyModel::pose`] with the rest vertices of `rest` (which must have been made for
    /// `params.shape`), skipping the shape evaluation of every vertex.
    pub fn pose_rest(&self, rest: &RestBody, params: &BodyParams) -> Result<Posed, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        if phenotypes != rest.shape.phenotypes {
            return Err(ParamsError::ShapeMismatch);
        }
        Ok(self.pose_state(
            &rest.shape,
            Some(&rest.vertices),
            &rotations,
            &Vector3::from(params.translation),
        ))
    }

    /// Posed keypoints only (cheap: no vertex is evaluated).
    pub fn keypoints(&self, params: &BodyParams) -> Result<Vec<[f64; 3]>, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        let state = self.shape_state(phenotypes, None);
        let kin = self.kinematics(&state, &rotations, &Vector3::from(params.translation));
        let mut pairs = Vec::new();
        Ok((0..self.keypoint_names.len())
            .map(|k| {
                self.keypoint_pairs(k, &state, &mut pairs);
                let p = Self::posed_pairs(&kin, &pairs);
                [p.x, p.y, p.z]
            })
            .collect())
    }

    /// Posed keypoints and their Jacobian with respect to every parameter (columns in the order
    /// of [`BodyParams::to_vector`]).
    pub fn keypoint_jacobian(&self, params: &BodyParams) -> Result<PointsJacobian, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        let state = self.shape_state(phenotypes, Some(&self.keypoint_bones));
        let kin = self.kinematics(&state, &rotations, &Vector3::from(params.translation));
        let n = self.keypoint_names.len();
        let cols = self.parameter_count();
        let mut data = vec![0.0; 3 * n * cols];
        let mut points = Vec::with_capacity(n);
        let mut pairs = Vec::new();
        for k in 0..n {
            self.keypoint_pairs(k, &state, &mut pairs);
            let p = Self::posed_pairs(&kin, &pairs);
            points.push([p.x, p.y, p.z]);
            self.pairs_jacobian(&kin, &pairs, &mut data[3 * k * cols..3 * (k + 1) * cols]);
        }
        Ok(PointsJacobian {
            points,
            jacobian: Jacobian {
                rows: 3 * n,
                cols,
                data,
            },
        })
    }

    /// Posed vertices and their Jacobian: all vertices (`None`) or the chosen ones, in the
    /// given order.
    pub fn vertex_jacobian(
        &self,
        params: &BodyParams,
        vertices: Option<&[u32]>,
    ) -> Result<PointsJacobian, ParamsError> {
        let (phenotypes, rotations) = self.check_pose_input(params)?;
        if let Some(list) = vertices {
            if let Some(&index) = list.iter().find(|&&v| v as usize >= self.n_vertices) {
                return Err(ParamsError::VertexIndex {
                    index,
                    count: self.n_vertices,
                });
            }
        }
        let all_bones = vec![true; self.bone_names.len()];
        let state = self.shape_state(phenotypes, Some(&all_bones));
        let kin = self.kinematics(&state, &rotations, &Vector3::from(params.translation));
        let all: Vec<u32>;
        let list = match vertices {
            Some(l) => l,
            None => {
                all = (0..self.n_vertices as u32).collect();
                &all
            }
        };
        let cols = self.parameter_count();
        let mut data = vec![0.0; 3 * list.len() * cols];
        let mut points = Vec::with_capacity(list.len());
        let mut pairs = Vec::new();
        for (i, &v) in list.iter().enumerate() {
            self.vertex_pairs(v as usize, &state, &mut pairs);
            let p = Self::posed_pairs(&kin, &pairs);
            points.push([p.x, p.y, p.z]);
            self.pairs_jacobian(&kin, &pairs, &mut data[3 * i * cols..3 * (i + 1) * cols]);
        }
        Ok(PointsJacobian {
            points,
            jacobian: Jacobian {
                rows: 3 * list.len(),
                cols,
                data,
            },
        })
    }
}
