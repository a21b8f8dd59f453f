//! Ground truth of a `troupe synth` scene folder, in the camera frame every stage works in
//! (OpenCV axes: x right, y down, z forward; metres), and the geometric contact definition of
//! the generator for evaluating predictions.
//!
//! ```no_run
//! # fn main() -> Result<(), troupe_synth::SynthError> {
//! use troupe_synth::truth::SceneTruth;
//! let truth = SceneTruth::load(std::path::Path::new("data/close_00000"))?;
//! let sig = truth.signature(0, 1); // 75 x 75, row = region of person 0
//! # Ok(()) }
//! ```

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use troupe_body::{BodyModel, BodyParams};
use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;
use troupe_schemas::REGION_COUNT;

use crate::SynthError;

/// One scene folder's ground truth.
#[derive(Debug, Clone)]
pub struct SceneTruth {
    /// The scene folder.
    pub dir: PathBuf,
    /// `single`, `occluded`, `interacting`, `close` or `three`.
    pub category: String,
    /// Scene index within its category.
    pub index: u64,
    /// Intrinsics (and image size).
    pub camera: troupe_schemas::PinholeCamera,
    /// World (Z up, floor z = 0) to OpenCV camera frame.
    pub camera_from_world: Isometry3<f64>,
    /// The people, in the order of `person<k>_*.ply`.
    pub people: Vec<PersonTruth>,
    /// Pairs in contact (a < b) with their region pairs (region of a, region of b), 0-based regions.
    pub contacts: Vec<ContactTruth>,
    /// Per person, the regions in contact with anyone (0-based).
    pub contact_regions: Vec<Vec<u16>>,
    /// The 75 region names.
    pub region_names: Vec<String>,
    /// Contact threshold the generator used (metres).
    pub contact_distance_m: f32,
}

/// One person's ground truth.
#[derive(Debug, Clone)]
pub struct PersonTruth {
    /// Body parameters in the world frame, as in `scene.json`.
    pub params_world: BodyParams,
    /// The same body in the camera frame (OpenCV axes): global rotation R_cw * R, root
    /// R_cw * t + t_cw.
    pub params_camera: BodyParams,
    /// Posed body mesh (world frame, vertex `label` = region).
    pub body_ply: PathBuf,
    /// Clothed mesh (world frame).
    pub clothed_ply: PathBuf,
    /// Whether the person wears a loose garment (`scene.json` `people[k].loose` not empty).
    pub loose: bool,
}

/// Region pairs in contact between two people.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ContactTruth {
    /// The two people, a < b.
    pub people: [usize; 2],
    /// `[region of a, region of b]`, sorted, no duplicates.
    pub regions: Vec<[u16; 2]>,
}

#[derive(serde::Deserialize)]
struct JsonScene {
    format: String,
    category: String,
    index: u64,
    camera: JsonCamera,
    people: Vec<JsonPerson>,
    #[serde(default)]
    contacts: Vec<ContactTruth>,
    #[serde(default)]
    contact_regions: Vec<Vec<u16>>,
    #[serde(default)]
    region_names: Vec<String>,
    contact_distance_m: Option<f32>,
}

#[derive(serde::Deserialize)]
struct JsonCamera {
    width: u32,
    height: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    camera_from_world: [[f64; 4]; 4],
}

#[derive(serde::Deserialize)]
struct JsonPerson {
    params: JsonParams,
    /// The loose garments worn (absent in scenes made before they existed, and in video frames).
    #[serde(default)]
    loose: Vec<serde_json::Value>,
}

#[derive(serde::Deserialize)]
struct JsonParams {
    shape: Vec<f64>,
    global_rotation: [f64; 3],
    body_pose: Vec<[f64; 3]>,
    translation: [f64; 3],
}

/// Axis-angle vector of a rotation matrix.
fn log(r: &Matrix3<f64>) -> [f64; 3] {
    let v = Rotation3::from_matrix_unchecked(*r).scaled_axis();
    [v.x, v.y, v.z]
}

/// `params` (world frame) moved into the frame `b_from_a` maps to: only the global rotation and
/// the root translation change (Anny's rotations are about the root joint and the body pose is
/// relative to the root's orientation).
pub fn transform_params(params: &BodyParams, b_from_a: &Isometry3<f64>) -> BodyParams {
    let r = b_from_a.rotation.to_rotation_matrix();
    let g = Rotation3::new(Vector3::from(params.global_rotation));
    let t = b_from_a * nalgebra::Point3::from(params.translation);
    BodyParams {
        shape: params.shape.clone(),
        global_rotation: log((r * g).matrix()),
        body_pose: params.body_pose.clone(),
        translation: [t.x, t.y, t.z],
    }
}

/// The scene folders of a `troupe synth` data set (those holding a `scene.json`), sorted by name.
pub fn scene_dirs(dataset: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(dataset)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("scene.json").is_file())
        .collect();
    dirs.sort();
    Ok(dirs)
}

impl SceneTruth {
    /// Reads `dir/scene.json` (format `troupe-synth-scene`) and checks that the person meshes
    /// exist. Errors name the file and the problem.
    pub fn load(dir: &Path) -> Result<Self, SynthError> {
        let file = dir.join("scene.json");
        let fail = |what: String| SynthError::Asset {
            path: file.clone(),
            what,
        };
        let text = std::fs::read_to_string(&file).map_err(|e| SynthError::Io {
            path: file.clone(),
            message: format!("{e} (is this a `troupe synth` scene folder?)"),
        })?;
        let json: JsonScene = serde_json::from_str(&text)
            .map_err(|e| fail(format!("not a troupe-synth scene description: {e}")))?;
        if json.format != "troupe-synth-scene" {
            return Err(fail(format!(
                "format is {:?}, expected \"troupe-synth-scene\"",
                json.format
            )));
        }
        let c = &json.camera;
        if !(c.fx > 0.0 && c.fy > 0.0 && c.width > 0 && c.height > 0) {
            return Err(fail(
                "camera: fx, fy, width and height must be positive".into(),
            ));
        }
        let m = &c.camera_from_world;
        if (0..3).any(|k| m[3][k] != 0.0) || m[3][3] != 1.0 {
            return Err(fail(
                "camera.camera_from_world: the last row must be 0 0 0 1".into(),
            ));
        }
        let rot = Matrix3::from_fn(|r, k| m[r][k]);
        if (rot.transpose() * rot - Matrix3::identity()).amax() > 1e-4 || rot.determinant() < 0.0 {
            return Err(fail(
                "camera.camera_from_world: the upper 3 x 3 block is not a rotation".into(),
            ));
        }
        // The file stores float32 values: re-orthonormalise the rotation.
        let rotation = UnitQuaternion::from_matrix(&rot);
        let camera_from_world =
            Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rotation);
        let mut people = Vec::with_capacity(json.people.len());
        for (k, p) in json.people.iter().enumerate() {
            let params_world = BodyParams {
                shape: p.params.shape.clone(),
                global_rotation: p.params.global_rotation,
                body_pose: p.params.body_pose.clone(),
                translation: p.params.translation,
            };
            let params_camera = transform_params(&params_world, &camera_from_world);
            let body_ply = dir.join(format!("person{k}_body.ply"));
            let clothed_ply = dir.join(format!("person{k}_clothed.ply"));
            for f in [&body_ply, &clothed_ply] {
                if !f.is_file() {
                    return Err(SynthError::Io {
                        path: f.clone(),
                        message: format!("missing (scene.json lists {} people)", json.people.len()),
                    });
                }
            }
            people.push(PersonTruth {
                params_world,
                params_camera,
                body_ply,
                clothed_ply,
                loose: !p.loose.is_empty(),
            });
        }
        let n = people.len();
        for c in &json.contacts {
            let [a, b] = c.people;
            if a >= b || b >= n {
                return Err(fail(format!(
                    "contacts: pair {:?} is not two people a < b of {n}",
                    c.people
                )));
            }
            if c.regions
                .iter()
                .flatten()
                .any(|&r| r as usize >= REGION_COUNT)
            {
                return Err(fail(format!(
                    "contacts: pair {:?} has a region outside 0..{REGION_COUNT}",
                    c.people
                )));
            }
        }
        let mut contact_regions = json.contact_regions;
        contact_regions.resize(n, Vec::new());
        Ok(Self {
            dir: dir.to_path_buf(),
            category: json.category,
            index: json.index,
            camera: troupe_schemas::PinholeCamera {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                width: c.width,
                height: c.height,
            },
            camera_from_world,
            people,
            contacts: json.contacts,
            contact_regions,
            region_names: json.region_names,
            contact_distance_m: json
                .contact_distance_m
                .unwrap_or(crate::scene::CONTACT_DISTANCE),
        })
    }

    /// The 75 x 75 contact signature of people `a` and `b` (row = region of `a`, column = region
    /// of `b`), 1 where in contact, else 0. All zeros for a pair without contact or `a == b`.
    pub fn signature(&self, a: usize, b: usize) -> Vec<f32> {
        signature_of(&self.contacts, a, b)
    }

    /// Per-region contact segmentation of people `a` and `b` with each other: `[regions of a
    /// touching b, regions of b touching a]`, 75 flags each (0/1).
    pub fn segmentation(&self, a: usize, b: usize) -> [Vec<f32>; 2] {
        segmentation_of(&self.contacts, a, b)
    }

    /// Reads person `k`'s body mesh moved into the camera frame, with the body model's face
    /// regions as face labels when `model` has its topology (as [`body_mesh`]).
    pub fn body_mesh_camera(
        &self,
        k: usize,
        model: Option<&BodyModel>,
    ) -> Result<TriMesh, SynthError> {
        let mut mesh = self.read_camera(&self.people[k].body_ply)?;
        if let Some(m) = model {
            if m.vertex_count() == mesh.positions.len() && m.faces() == mesh.triangles.as_slice() {
                mesh.face_labels = Some(m.face_regions().iter().map(|&r| r as u16).collect());
            }
        }
        Ok(mesh)
    }

    /// The contacts recomputed by [`region_contacts`] on the bodies moved into the camera frame
    /// (face regions from `model`), the frame every prediction is scored in. They equal
    /// [`SceneTruth::contacts`] (computed in the world frame) except where a vertex's closest
    /// point lies on an edge or corner shared by triangles of two regions: which of them the
    /// distance query reports depends on float rounding, so the region there can differ.
    pub fn camera_frame_contacts(
        &self,
        model: &BodyModel,
    ) -> Result<Vec<ContactTruth>, SynthError> {
        let meshes = (0..self.people.len())
            .map(|k| self.body_mesh_camera(k, Some(model)))
            .collect::<Result<Vec<_>, _>>()?;
        let refs: Vec<&TriMesh> = meshes.iter().collect();
        region_contacts(&refs, self.contact_distance_m).map_err(|e| SynthError::Asset {
            path: self.dir.clone(),
            what: e.to_string(),
        })
    }

    /// Reads person `k`'s clothed mesh moved into the camera frame.
    pub fn clothed_mesh_camera(&self, k: usize) -> Result<TriMesh, SynthError> {
        self.read_camera(&self.people[k].clothed_ply)
    }

    fn read_camera(&self, path: &Path) -> Result<TriMesh, SynthError> {
        let mesh = troupe_geometry::io::read_ply(path).map_err(|e| SynthError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(mesh.transformed(&self.camera_from_world.cast::<f32>()))
    }
}

/// The signature of pair (`a`, `b`) from a contact list (see [`SceneTruth::signature`]).
pub fn signature_of(contacts: &[ContactTruth], a: usize, b: usize) -> Vec<f32> {
    let mut sig = vec![0.0; REGION_COUNT * REGION_COUNT];
    for c in contacts {
        for &[ra, rb] in &c.regions {
            let (ra, rb) = (ra as usize, rb as usize);
            if c.people == [a, b] {
                sig[ra * REGION_COUNT + rb] = 1.0;
            } else if c.people == [b, a] {
                sig[rb * REGION_COUNT + ra] = 1.0;
            }
        }
    }
    sig
}

/// The segmentation of pair (`a`, `b`) from a contact list (see [`SceneTruth::segmentation`]).
pub fn segmentation_of(contacts: &[ContactTruth], a: usize, b: usize) -> [Vec<f32>; 2] {
    let sig = signature_of(contacts, a, b);
    let mut sa = vec![0.0; REGION_COUNT];
    let mut sb = vec![0.0; REGION_COUNT];
    for ra in 0..REGION_COUNT {
        for rb in 0..REGION_COUNT {
            if sig[ra * REGION_COUNT + rb] > 0.0 {
                sa[ra] = 1.0;
                sb[rb] = 1.0;
            }
        }
    }
    [sa, sb]
}

/// A posed body as a mesh labelled like `person<k>_body.ply`: vertex labels = vertex regions,
/// face labels = the model's face regions (which [`region_contacts`] uses).
pub fn body_mesh(model: &BodyModel, vertices: &[[f64; 3]]) -> TriMesh {
    TriMesh::new(
        vertices.iter().map(|v| v.map(|x| x as f32)).collect(),
        model.faces().to_vec(),
    )
    .with_labels(model.vertex_regions().iter().map(|&r| r as u16).collect())
    .with_face_labels(model.face_regions().iter().map(|&r| r as u16).collect())
}

/// Why [`region_contacts`] could not compare two meshes.
#[derive(Debug, thiserror::Error)]
pub enum ContactError {
    /// A mesh has no vertex labels (regions).
    #[error("mesh {0} has no region labels")]
    Unlabelled(usize),
    /// A mesh could not be prepared for distance queries.
    #[error("mesh {index}: {message}")]
    Mesh {
        /// Which mesh.
        index: usize,
        /// What is wrong.
        message: String,
    },
}

/// Region-pair contacts between posed, region-labelled meshes (the generator's definition and,
/// with `distance_m` = 0.013, its threshold): region pair (r_a, r_b) of people a < b is in
/// contact when a vertex of region r_a of a lies within `distance_m` of (or inside) the surface
/// of b at a triangle of region r_b (exact closest points), or the other way round. Vertex
/// regions are the meshes' labels, triangle regions their [`TriMesh::triangle_labels`] (set face
/// labels with [`body_mesh`] to match the generator exactly). Pairs without contact are left out.
pub fn region_contacts(
    meshes: &[&TriMesh],
    distance_m: f32,
) -> Result<Vec<ContactTruth>, ContactError> {
    let n = meshes.len();
    let mut labels = Vec::with_capacity(n);
    let mut tri_labels = Vec::with_capacity(n);
    for (i, m) in meshes.iter().enumerate() {
        labels.push(m.labels.clone().ok_or(ContactError::Unlabelled(i))?);
        tri_labels.push(m.triangle_labels().ok_or(ContactError::Unlabelled(i))?);
    }
    let boxes: Vec<Option<([f32; 3], [f32; 3])>> = meshes.iter().map(|m| m.bounds()).collect();
    let mut sdfs: Vec<Option<MeshSdf>> = (0..n).map(|_| None).collect();
    let mut out = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let (Some((la, ha)), Some((lb, hb))) = (boxes[a], boxes[b]) else {
                continue;
            };
            if (0..3).any(|k| la[k] > hb[k] + distance_m || lb[k] > ha[k] + distance_m) {
                continue;
            }
            let mut set = std::collections::BTreeSet::new();
            for (x, y, flip) in [(a, b, false), (b, a, true)] {
                let (ly, hy) = boxes[y].expect("checked above");
                // A point farther than distance_m outside y's bounding box is not in contact.
                let near: Vec<usize> = (0..meshes[x].positions.len())
                    .filter(|&v| {
                        let p = meshes[x].positions[v];
                        (0..3).all(|k| p[k] >= ly[k] - distance_m && p[k] <= hy[k] + distance_m)
                    })
                    .collect();
                if near.is_empty() {
                    continue;
                }
                if sdfs[y].is_none() {
                    sdfs[y] = Some(MeshSdf::new(meshes[y]).map_err(|e| ContactError::Mesh {
                        index: y,
                        message: e.to_string(),
                    })?);
                }
                let sdf = sdfs[y].as_ref().expect("just built");
                let pts: Vec<[f32; 3]> = near.iter().map(|&v| meshes[x].positions[v]).collect();
                for (&v, c) in near.iter().zip(sdf.closest_points(&pts)) {
                    if c.signed_distance < distance_m {
                        let rx = labels[x][v];
                        let ry = tri_labels[y][c.triangle as usize];
                        set.insert(if flip { [ry, rx] } else { [rx, ry] });
                    }
                }
            }
            if !set.is_empty() {
                out.push(ContactTruth {
                    people: [a, b],
                    regions: set.into_iter().collect(),
                });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transform_params_composes_rotations() {
        let p = BodyParams {
            shape: vec![0.5; 6],
            global_rotation: [0.1, -0.3, 0.2],
            body_pose: vec![[0.0; 3]; 2],
            translation: [1.0, 2.0, 3.0],
        };
        let iso = Isometry3::from_parts(
            Translation3::new(0.5, -1.0, 4.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(1.2, 0.3, -0.4)),
        );
        let q = transform_params(&p, &iso);
        let want =
            iso.rotation.to_rotation_matrix() * Rotation3::new(Vector3::from(p.global_rotation));
        let got = Rotation3::new(Vector3::from(q.global_rotation));
        assert!((want.matrix() - got.matrix()).amax() < 1e-12);
        let t = iso * nalgebra::Point3::from(p.translation);
        assert!((Vector3::from(q.translation) - t.coords).amax() < 1e-12);
    }

    #[test]
    fn signature_and_segmentation_follow_the_pair_order() {
        let contacts = vec![ContactTruth {
            people: [0, 2],
            regions: vec![[3, 5], [3, 7]],
        }];
        let s = signature_of(&contacts, 0, 2);
        assert_eq!(s.iter().sum::<f32>(), 2.0);
        assert_eq!(s[3 * REGION_COUNT + 5], 1.0);
        let t = signature_of(&contacts, 2, 0);
        assert_eq!(t[5 * REGION_COUNT + 3], 1.0);
        assert_eq!(t[7 * REGION_COUNT + 3], 1.0);
        assert_eq!(signature_of(&contacts, 0, 1).iter().sum::<f32>(), 0.0);
        let [sa, sb] = segmentation_of(&contacts, 2, 0);
        assert_eq!(sa.iter().sum::<f32>(), 2.0);
        assert_eq!((sa[5], sa[7], sb[3]), (1.0, 1.0, 1.0));
    }

    #[test]
    fn region_contacts_of_touching_spheres() {
        let a = TriMesh::icosphere(0.5, 4);
        let na = a.positions.len();
        let a = a.with_labels((0..na).map(|i| (i % 2) as u16).collect());
        // 1 cm apart: in contact at 1.3 cm, not at 0.5 cm.
        let b = TriMesh::icosphere(0.5, 4).translated([1.01, 0.0, 0.0]);
        let nb = b.positions.len();
        let b = b.with_labels(vec![4; nb]);
        let c = region_contacts(&[&a, &b], 0.013).unwrap();
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].people, [0, 1]);
        assert!(c[0].regions.iter().all(|r| r[1] == 4));
        assert!(region_contacts(&[&a, &b], 0.005).unwrap().is_empty());
        let plain = TriMesh::icosphere(0.5, 1);
        assert!(matches!(
            region_contacts(&[&a, &plain], 0.013),
            Err(ContactError::Unlabelled(1))
        ));
    }
}
