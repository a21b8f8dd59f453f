//! Reading a body model file ([`BodyModel::load`]): the safetensors header, then each group of
//! arrays (mesh and shape basis, shape mapping, rig, skinning, keypoint regressor, fitted bones,
//! regions), each checked as it is read, in that order.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use super::{
    mat3, vec3, BodyModel, KeypointPairs, Region, ShapeMapping, FORMAT_VERSION, SHAPE_COUNT,
};
use crate::error::LoadError;
use crate::file::Reader;

/// Any length, in the tensor shapes that [`Reader`] checks.
const ANY: usize = usize::MAX;

impl BodyModel {
    /// Loads a body model file (`models/body/anny_notoes.safetensors` or
    /// `models/body/anny_notoes_collapse10pc.safetensors`).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let buffer = crate::file::read_file(path)?;
        let r = Reader::new(path, &buffer)?;
        check_format(&r, path)?;
        let names = Names::read(&r)?;
        let mesh = Mesh::read(&r)?;
        let shape = ShapeMapping::read(&r, &names.phenotypes, mesh.n_basis)?;
        let rig = Rig::read(&r, &names.bones, mesh.n_basis)?;
        let n_bones = rig.parents.len();
        let skin = Skinning::read(&r, mesh.n_vertices, n_bones)?;
        let keypoints = read_keypoints(&r, names.keypoints.len(), &mesh, &skin, n_bones)?;
        let keypoint_bones = keypoint_bones(&keypoints, &rig.parents);
        let fitted = read_fitted(&r, &names.fitted, &names.bones)?;
        let fitted_ancestors = fitted_ancestors(&fitted, &rig.parents);
        let regions = Regions::read(&r, &names.regions, mesh.n_vertices, mesh.faces.len())?;
        Ok(Self {
            path: path.to_path_buf(),
            topology: names.topology,
            n_vertices: mesh.n_vertices,
            n_basis: mesh.n_basis,
            template: mesh.template,
            basis: mesh.basis,
            faces: mesh.faces,
            shape,
            joint_template: rig.joint_template,
            joint_basis: rig.joint_basis,
            orientation_template: rig.orientation_template,
            orientation_basis: rig.orientation_basis,
            reference: rig.reference,
            parents: rig.parents,
            skin_offsets: skin.offsets,
            skin_bones: skin.bones,
            skin_weights: skin.weights,
            keypoints,
            bone_names: names.bones,
            keypoint_names: names.keypoints,
            phenotype_names: names.phenotypes,
            fitted,
            fitted_ancestors,
            keypoint_bones,
            regions: regions.regions,
            vertex_regions: regions.vertex_regions,
            face_regions: regions.face_regions,
            vertex_mirror: regions.vertex_mirror,
            licences: r.meta("licences")?.to_string(),
            source: r.meta("source")?.to_string(),
        })
    }
}

/// The file must say it is a body model file of the version this build reads.
fn check_format(r: &Reader<'_>, path: &Path) -> Result<(), LoadError> {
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
    Ok(())
}

/// The names in the file's metadata.
struct Names {
    bones: Vec<String>,
    keypoints: Vec<String>,
    phenotypes: Vec<String>,
    regions: Vec<String>,
    /// The fitted bones, by name.
    fitted: Vec<String>,
    topology: String,
}

impl Names {
    fn read(r: &Reader<'_>) -> Result<Self, LoadError> {
        Ok(Self {
            bones: r.meta_json("bone_names")?,
            keypoints: r.meta_json("keypoint_names")?,
            phenotypes: r.meta_json("phenotype_names")?,
            regions: r.meta_json("region_names")?,
            fitted: r.meta_json("fitted_bones")?,
            topology: r.meta("topology")?.to_string(),
        })
    }
}

/// A basis stored as `n_basis x n x width` (the file's order) laid out as `n x width x n_basis`,
/// each value's coefficients side by side.
fn basis_last<T: Copy + Default>(raw: &[T], n_basis: usize, n: usize, width: usize) -> Vec<T> {
    let mut out = vec![T::default(); raw.len()];
    for a in 0..n_basis {
        for i in 0..n {
            for e in 0..width {
                out[(i * width + e) * n_basis + a] = raw[(a * n + i) * width + e];
            }
        }
    }
    out
}

/// The template mesh and its shape basis.
struct Mesh {
    template: Vec<f64>,
    n_vertices: usize,
    n_basis: usize,
    /// Vertex-major: `V x 3 x n_basis`.
    basis: Vec<f32>,
    faces: Vec<[u32; 3]>,
}

impl Mesh {
    fn read(r: &Reader<'_>) -> Result<Self, LoadError> {
        let template = r.f32_as_f64("template_vertices", &[ANY, 3])?;
        let n_vertices = template.len() / 3;
        let basis_shape = r.shape("shape_basis")?;
        let n_basis = basis_shape.first().copied().unwrap_or(0);
        let basis_raw = r.f32("shape_basis", &[n_basis, n_vertices, 3])?;
        let basis = basis_last(&basis_raw, n_basis, n_vertices, 3);
        let faces_flat = r.u32("faces", &[ANY, 3])?;
        if faces_flat.iter().any(|&i| i as usize >= n_vertices) {
            return Err(r.fail("tensor \"faces\" indexes a vertex out of range".into()));
        }
        let faces: Vec<[u32; 3]> = faces_flat
            .chunks_exact(3)
            .map(|f| [f[0], f[1], f[2]])
            .collect();
        Ok(Self {
            template,
            n_vertices,
            n_basis,
            basis,
            faces,
        })
    }
}

impl ShapeMapping {
    /// From the phenotypes to the shape basis coefficients: the targets' projection and scale,
    /// each phenotype's anchors, and which variation of each phenotype each target uses.
    fn read(r: &Reader<'_>, phenotype_names: &[String], n_basis: usize) -> Result<Self, LoadError> {
        if phenotype_names.len() != SHAPE_COUNT {
            return Err(r.fail(format!(
                "expected {SHAPE_COUNT} phenotypes, found {}",
                phenotype_names.len()
            )));
        }
        let projection = r.f32_as_f64("shape_projection", &[ANY, n_basis])?;
        let n_targets = projection.len() / n_basis.max(1);
        let scale = r.f64("shape_target_scale", &[n_targets])?;
        let mut anchors: [Vec<f64>; SHAPE_COUNT] = Default::default();
        for (q, name) in phenotype_names.iter().enumerate() {
            anchors[q] = r.f64(&format!("shape_anchors_{name}"), &[ANY])?;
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
        Ok(Self {
            n_targets,
            variation,
            scale,
            anchors,
            projection,
        })
    }
}

/// The skeleton: parents, rest joints and orientations with their shape bases, and the
/// reference orientations of the pose parameters.
struct Rig {
    parents: Vec<Option<usize>>,
    joint_template: Vec<Vector3<f64>>,
    /// `B x 3 x n_basis`.
    joint_basis: Vec<f64>,
    orientation_template: Vec<Matrix3<f64>>,
    /// `B x 9 x n_basis` (row-major 3x3).
    orientation_basis: Vec<f64>,
    reference: Vec<Matrix3<f64>>,
}

impl Rig {
    fn read(r: &Reader<'_>, bone_names: &[String], n_basis: usize) -> Result<Self, LoadError> {
        let parents = read_parents(r)?;
        let n_bones = parents.len();
        if bone_names.len() != n_bones {
            return Err(r.fail("bone_names does not match the rig".into()));
        }
        let joint_template: Vec<Vector3<f64>> = {
            let d = r.f32_as_f64("joint_template", &[n_bones, 3])?;
            (0..n_bones).map(|b| vec3(&d, b)).collect()
        };
        let jb = r.f32_as_f64("joint_basis", &[n_basis, n_bones, 3])?;
        let joint_basis = basis_last(&jb, n_basis, n_bones, 3);
        let orientation_template: Vec<Matrix3<f64>> = {
            let d = r.f32_as_f64("orientation_template", &[n_bones, 3, 3])?;
            (0..n_bones).map(|b| mat3(&d, b)).collect()
        };
        let ob = r.f32_as_f64("orientation_basis", &[n_basis, n_bones, 3, 3])?;
        let orientation_basis = basis_last(&ob, n_basis, n_bones, 9);
        let reference: Vec<Matrix3<f64>> = {
            let d = r.f32_as_f64("reference_orientations", &[n_bones, 3, 3])?;
            (0..n_bones).map(|b| mat3(&d, b)).collect()
        };
        Ok(Self {
            parents,
            joint_template,
            joint_basis,
            orientation_template,
            orientation_basis,
            reference,
        })
    }
}

/// Each bone's parent: the root first, parents before children.
fn read_parents(r: &Reader<'_>) -> Result<Vec<Option<usize>>, LoadError> {
    let parents_raw = r.i32("parents", &[ANY])?;
    let mut parents = Vec::with_capacity(parents_raw.len());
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
    Ok(parents)
}

/// Skinning weights: vertex v's bones and weights are entries `offsets[v]..offsets[v + 1]`.
struct Skinning {
    offsets: Vec<usize>,
    bones: Vec<usize>,
    weights: Vec<f64>,
}

impl Skinning {
    fn read(r: &Reader<'_>, n_vertices: usize, n_bones: usize) -> Result<Self, LoadError> {
        let offsets: Vec<usize> = r
            .u32("skin_offsets", &[n_vertices + 1])?
            .into_iter()
            .map(|o| o as usize)
            .collect();
        let bones: Vec<usize> = r
            .u16("skin_bones", &[ANY])?
            .into_iter()
            .map(usize::from)
            .collect();
        let weights = r.f32_as_f64("skin_weights", &[bones.len()])?;
        let monotone = offsets.windows(2).all(|w| w[0] <= w[1]);
        if !monotone
            || offsets.first() != Some(&0)
            || offsets.last() != Some(&bones.len())
            || bones.iter().any(|&b| b >= n_bones)
        {
            return Err(
                r.fail("skinning weights (skin_offsets, skin_bones) are inconsistent".into())
            );
        }
        Ok(Self {
            offsets,
            bones,
            weights,
        })
    }
}

/// The keypoint regressor (per keypoint, weighted template vertices), folded through the
/// skinning into (keypoint, bone) pairs.
fn read_keypoints(
    r: &Reader<'_>,
    n_keypoints: usize,
    mesh: &Mesh,
    skin: &Skinning,
    n_bones: usize,
) -> Result<KeypointPairs, LoadError> {
    let kp_offsets = r.u32("keypoint_offsets", &[n_keypoints + 1])?;
    let kp_vertices = r.u32("keypoint_vertices", &[ANY])?;
    let kp_weights = r.f32_as_f64("keypoint_weights", &[kp_vertices.len()])?;
    if kp_offsets.last().map(|&o| o as usize) != Some(kp_vertices.len())
        || kp_offsets.windows(2).any(|w| w[0] > w[1])
        || kp_vertices.iter().any(|&v| v as usize >= mesh.n_vertices)
    {
        return Err(r.fail("keypoint regressor tensors are inconsistent".into()));
    }
    Ok(fold_keypoints(
        &kp_offsets,
        &kp_vertices,
        &kp_weights,
        mesh,
        skin,
        n_bones,
    ))
}

/// Keypoint k, `sum over e in offsets[k]..offsets[k + 1] of weights[e] x posed vertex
/// vertices[e]`, as one pair per bone that skins any of its vertices.
fn fold_keypoints(
    kp_offsets: &[u32],
    kp_vertices: &[u32],
    kp_weights: &[f64],
    mesh: &Mesh,
    skin: &Skinning,
    n_bones: usize,
) -> KeypointPairs {
    let n_basis = mesh.n_basis;
    let mut keypoints = KeypointPairs {
        offsets: vec![0],
        bone: vec![],
        m: vec![],
        x0: vec![],
        basis: vec![],
    };
    for k in 0..kp_offsets.len() - 1 {
        let mut m = vec![0.0; n_bones];
        let mut x0 = vec![Vector3::zeros(); n_bones];
        let mut xb = vec![0.0; n_bones * 3 * n_basis];
        for e in kp_offsets[k] as usize..kp_offsets[k + 1] as usize {
            let v = kp_vertices[e] as usize;
            for s in skin.offsets[v]..skin.offsets[v + 1] {
                let b = skin.bones[s];
                let c = kp_weights[e] * skin.weights[s];
                m[b] += c;
                x0[b] += vec3(&mesh.template, v) * c;
                for d in 0..3 {
                    let src = &mesh.basis[(v * 3 + d) * n_basis..(v * 3 + d + 1) * n_basis];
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
    keypoints
}

/// The bones that move some keypoint: those of its pairs and their ancestors.
fn keypoint_bones(keypoints: &KeypointPairs, parents: &[Option<usize>]) -> Vec<bool> {
    let mut keypoint_bones = vec![false; parents.len()];
    for &b in &keypoints.bone {
        let mut cur = Some(b);
        while let Some(c) = cur {
            keypoint_bones[c] = true;
            cur = parents[c];
        }
    }
    keypoint_bones
}

/// The fitted bones as bone indices: at most 64, the root first.
fn read_fitted(
    r: &Reader<'_>,
    fitted_names: &[String],
    bone_names: &[String],
) -> Result<Vec<usize>, LoadError> {
    let mut fitted = Vec::with_capacity(fitted_names.len());
    for name in fitted_names {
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
    Ok(fitted)
}

/// Per bone, the fitted bones among itself and its ancestors (indices into `fitted`), itself
/// first.
fn fitted_ancestors(fitted: &[usize], parents: &[Option<usize>]) -> Vec<Vec<usize>> {
    (0..parents.len())
        .map(|b| {
            let mut chain = vec![];
            let mut cur = Some(b);
            while let Some(c) = cur {
                if let Some(f) = fitted.iter().position(|&x| x == c) {
                    chain.push(f);
                }
                cur = parents[c];
            }
            chain
        })
        .collect()
}

/// The contact regions: each vertex's and face's region, each region's mirror image, and each
/// vertex's mirror image.
struct Regions {
    regions: Vec<Region>,
    vertex_regions: Vec<u8>,
    face_regions: Vec<u8>,
    vertex_mirror: Vec<u32>,
}

impl Regions {
    fn read(
        r: &Reader<'_>,
        region_names: &[String],
        n_vertices: usize,
        n_faces: usize,
    ) -> Result<Self, LoadError> {
        let vertex_regions = r.u8("vertex_regions", &[n_vertices])?;
        let face_regions = r.u8("face_regions", &[n_faces])?;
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
            regions,
            vertex_regions,
            face_regions,
            vertex_mirror,
        })
    }
}
