//! The export stage's work: one folder per frame with every person's mesh as OBJ, PLY and GLB, the
//! whole scene as one GLB, and `scene.json` describing the frame, the camera, the people and files.
//!
//! All mesh files share one frame: the camera frame turned to glTF's axes (x right, y up, z towards
//! the viewer), metres, so that they open upright in any viewer and line up with each other. The
//! bodies in `scene.json` (parameters and their 17 COCO keypoints) stay in the messages' frame,
//! OpenCV's axes; `troupe_schemas::scene_file` states both.

use std::path::{Path, PathBuf};

pub mod stream;

use troupe_body::{BodyModel, BodyParams, ParamsError, COCO17_FROM_ANNY};
use troupe_geometry::io::{
    gltf_from_opencv, write_bytes_atomically, write_glb, write_obj, write_ply, WriteError,
};
use troupe_geometry::TriMesh;
use troupe_schemas::scene_file::{ContactEntry, RegionPair};
use troupe_schemas::{FrameKey, MeshKind, MeshView, PersonRecord, PinholeCamera, SceneFile};

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExportConfig {
    /// Folder for the frames, relative to the run's output folder (or absolute).
    pub dir: PathBuf,
    /// Which files to write per person.
    pub obj: bool,
    pub ply: bool,
    pub glb: bool,
    /// Also write `overlay.png`: the meshes rendered over the input image with the frame's camera.
    pub overlay: bool,
    /// When the inputs end (or the run is stopped), write per stream `tracks.json` beside the
    /// frames' folders (`stream<N>_tracks.json` for stream N > 0): every track's parameters frame
    /// by frame ([`troupe_schemas::TracksFile`]). Only when the graph connects People. Off by
    /// default: over unrelated photos `person_id` is a per-frame index, not a track, and these
    /// files would tie strangers together; the video graphs, whose preprocess tracks, turn it on.
    pub tracks: bool,
    /// Likewise, one animated glTF per stream (`animation.glb`, `stream<N>_animation.glb`): a
    /// skinned body per track at its median shape, keyed at every frame, hidden while out of view
    /// ([`stream`]). Only when the graph connects People.
    pub animation: bool,
    /// Body model that turns each person's parameters into the 17 COCO keypoints of `scene.json`
    /// (relative to the working folder, the repository root). `troupe eval` sets it to its own
    /// `--model`, so that ground truth fed back scores MPJPE 0: the two shipped topologies'
    /// keypoint regressors differ (1.3 mm apart on average on synthetic people).
    pub body_model: PathBuf,
}

impl Default for ExportConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("scenes"),
            obj: true,
            ply: true,
            glb: true,
            overlay: true,
            tracks: false,
            animation: false,
            body_model: PathBuf::from("models/body/anny_notoes.safetensors"),
        }
    }
}

/// Folder name of one frame: `frame_000007`, or `stream2_frame_000007` for other streams.
pub fn frame_dir_name(key: FrameKey) -> String {
    if key.stream_id == 0 {
        format!("frame_{:06}", key.frame_index)
    } else {
        format!("stream{}_frame_{:06}", key.stream_id, key.frame_index)
    }
}

/// Name of a mesh kind in file names and `scene.json`.
pub fn mesh_kind_name(kind: u32) -> &'static str {
    match kind {
        k if k == MeshKind::Body as u32 => "body",
        k if k == MeshKind::Clothed as u32 => "clothed",
        _ => "other",
    }
}

/// A mesh of the message as a `TriMesh` in the files' frame (glTF axes).
pub fn to_file_mesh(m: &MeshView<'_>) -> TriMesh {
    let t = gltf_from_opencv();
    let positions = m
        .positions
        .iter()
        .map(|p| {
            let q = t * nalgebra::Point3::new(p[0], p[1], p[2]);
            [q.x, q.y, q.z]
        })
        .collect();
    let mut mesh = TriMesh::new(positions, m.triangles.to_vec());
    let colors = match m.vertex_colors {
        Some(c) => c.to_vec(),
        None => vec![m.record.color; m.positions.len()],
    };
    mesh = mesh.with_colors(colors);
    if let Some(l) = m.vertex_labels {
        mesh = mesh.with_labels(l.to_vec());
    }
    mesh
}

/// The pairs of a Contacts message as `scene.json` entries.
pub fn contact_entries(c: &troupe_schemas::Contacts<'_>) -> Vec<ContactEntry> {
    use troupe_schemas::REGION_COUNT as R;
    c.pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let seg = &c.segmentation[i * 2 * R..(i + 1) * 2 * R];
            let above = |s: &[f32]| -> Vec<u16> {
                (0..R).filter(|&r| s[r] > 0.5).map(|r| r as u16).collect()
            };
            let sig = c.signature_of(i);
            let region_pairs = (0..R * R)
                .filter(|&k| sig[k] > 0.5)
                .map(|k| RegionPair {
                    regions: [(k / R) as u16, (k % R) as u16],
                    probability: sig[k],
                })
                .collect();
            ContactEntry {
                people: [p.person_a, p.person_b],
                probability: p.probability,
                regions: [above(&seg[..R]), above(&seg[R..])],
                region_pairs,
            }
        })
        .collect()
}

/// The body model that gives each exported person's keypoints.
pub struct Keypointer {
    model: BodyModel,
}

impl Keypointer {
    /// Loads `path` and checks that it has the COCO-17 keypoints.
    pub fn load(path: &Path) -> Result<Self, String> {
        let model = BodyModel::load(path).map_err(|e| {
            format!("export.body_model: {e}; set it to a file of models/body/ (the default is models/body/anny_notoes.safetensors)")
        })?;
        if COCO17_FROM_ANNY
            .iter()
            .any(|&k| k >= model.keypoint_names().len())
        {
            return Err(format!(
                "body model {}: {} keypoints, fewer than the COCO-17 ones; use a model of models/body/",
                path.display(),
                model.keypoint_names().len()
            ));
        }
        Ok(Self { model })
    }

    /// The body model.
    pub fn model(&self) -> &BodyModel {
        &self.model
    }

    /// The body parameters of a People record (whose translation is the root joint) and its bone
    /// rotations.
    pub fn params(&self, record: &PersonRecord, bones: &[[f32; 3]]) -> BodyParams {
        let root = nalgebra::Vector3::from(record.translation.map(f64::from));
        // a rotation: its inverse is its transpose
        let t = self.model.root_from_translation().transpose() * root;
        BodyParams {
            shape: record.shape.iter().map(|&s| s as f64).collect(),
            global_rotation: record.global_rotation.map(f64::from),
            body_pose: bones.iter().map(|r| r.map(f64::from)).collect(),
            translation: t.into(),
        }
    }

    /// The 17 COCO keypoints of `params`, in the parameters' frame.
    pub fn keypoints(&self, params: &BodyParams) -> Result<Vec<[f32; 3]>, ParamsError> {
        let all = self.model.keypoints(params)?;
        Ok(COCO17_FROM_ANNY
            .iter()
            .map(|&k| all[k].map(|v| v as f32))
            .collect())
    }

    /// Names of [`Keypointer::keypoints`], in order.
    pub fn keypoint_names(&self) -> Vec<String> {
        let names = self.model.keypoint_names();
        COCO17_FROM_ANNY.iter().map(|&k| names[k].clone()).collect()
    }

    /// The 17 COCO keypoints (camera frame) of People record `record` with bone rotations
    /// `bones`; an error that names the person when the parameters do not fit the model.
    pub fn keypoints_of(
        &self,
        record: &PersonRecord,
        bones: &[[f32; 3]],
    ) -> Result<Vec<[f32; 3]>, String> {
        self.keypoints(&self.params(record, bones)).map_err(|e| {
            format!(
                "person {}: the body model cannot pose the People message's parameters ({e}; it has {} fitted bones, the message {}), so scene.json gives no keypoints for them; set export.body_model to the model the people were fitted with",
                record.person_id,
                self.model.body_bones().len(),
                bones.len()
            )
        })
    }
}

/// Writes one frame's files into `dir` (created if needed); `scene.json` is written last, so a
/// folder with `scene.json` is complete.
pub fn write_frame(
    dir: &Path,
    config: &ExportConfig,
    mut scene: SceneFile,
    meshes: &[(u32, u32, TriMesh)],
) -> Result<SceneFile, WriteError> {
    std::fs::create_dir_all(dir).map_err(|source| WriteError::Io {
        path: dir.into(),
        source,
    })?;
    let mut named = Vec::new();
    for (person_id, kind, mesh) in meshes {
        let stem = format!("person_{person_id}_{}", mesh_kind_name(*kind));
        let mut files = Vec::new();
        if config.obj {
            write_obj(dir.join(format!("{stem}.obj")), mesh)?;
            files.push(format!("{stem}.obj"));
        }
        if config.ply {
            write_ply(dir.join(format!("{stem}.ply")), mesh)?;
            files.push(format!("{stem}.ply"));
        }
        if config.glb {
            write_glb(dir.join(format!("{stem}.glb")), mesh)?;
            files.push(format!("{stem}.glb"));
        }
        if let Some(entry) = scene.people.iter_mut().find(|p| p.person_id == *person_id) {
            entry.files.extend(files);
        }
        named.push((stem, mesh));
    }
    let refs: Vec<(&str, &TriMesh)> = named.iter().map(|(n, m)| (n.as_str(), *m)).collect();
    troupe_geometry::io::write_scene_glb(dir.join("scene.glb"), &refs)?;
    scene.scene_file = Some("scene.glb".into());
    let json = serde_json::to_vec_pretty(&scene).map_err(|e| WriteError::Encode {
        path: dir.join("scene.json"),
        message: e.to_string(),
    })?;
    write_bytes_atomically(dir.join("scene.json"), &json)?;
    Ok(scene)
}

/// The meshes (in the camera frame, OpenCV axes) rendered with the frame's camera and blended over
/// the frame's pixels, as PNG bytes.
pub fn render_overlay(
    camera: &PinholeCamera,
    pixels: &[u8],
    meshes: &[TriMesh],
) -> Result<Vec<u8>, String> {
    use troupe_geometry::raster::{self, RenderOptions};
    let refs: Vec<&TriMesh> = meshes.iter().collect();
    let mut out = pixels.to_vec();
    if !refs.is_empty() {
        let r = raster::render(
            camera,
            &nalgebra::Isometry3::identity(),
            &refs,
            &RenderOptions::default(),
        )
        .map_err(|e| e.to_string())?;
        for (i, (&inst, rgb)) in r.instance.iter().zip(&r.rgb).enumerate() {
            if inst > 0 {
                for c in 0..3 {
                    let o = &mut out[i * 3 + c];
                    *o = ((*o as u16 * 2 + rgb[c] as u16 * 3) / 5) as u8;
                }
            }
        }
    }
    let img = image::RgbImage::from_raw(camera.width, camera.height, out)
        .ok_or("the frame's pixels do not match its size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;
    use troupe_schemas::scene_file::BodyEntry;
    use troupe_schemas::{Contacts, PairRecord, REGION_COUNT as R};

    fn keypointer() -> Keypointer {
        Keypointer::load(Path::new("../../models/body/anny_notoes.safetensors")).expect("model")
    }

    fn record(translation: [f32; 3]) -> PersonRecord {
        PersonRecord {
            person_id: 4,
            score: 0.9,
            bbox: [10.0, 20.0, 200.0, 400.0],
            weak_camera: [1.0, 0.0, 0.0],
            translation,
            global_rotation: [0.1, 2.9, -0.2],
            shape: [0.3, 0.6, 0.5, 0.4, 0.7, 0.5],
            height_m: 1.7,
            reserved: [0; 2],
        }
    }

    #[test]
    fn body_entries_hold_the_models_coco_keypoints_and_their_projections() {
        let k = keypointer();
        let bones: Vec<[f32; 3]> = (0..23).map(|i| [0.02 * i as f32, -0.1, 0.05]).collect();
        let camera = PinholeCamera::from_fov(640, 480, 60.0);
        let entry = |r: &PersonRecord| {
            BodyEntry::new(
                r,
                &bones,
                k.keypoints_of(r, &bones).expect("keypoints"),
                &camera,
            )
        };
        let r = record([0.2, -0.1, 3.0]);
        let e = entry(&r);
        let expected = k.keypoints(&k.params(&r, &bones)).unwrap();
        assert_eq!(e.keypoints_3d_opencv_m, expected);
        assert_eq!(e.keypoints_3d_opencv_m.len(), 17);
        assert_eq!(k.keypoint_names()[11], "left_hip");
        for (k3, k2) in e.keypoints_3d_opencv_m.iter().zip(&e.keypoints_2d_px) {
            assert_eq!(k2.expect("in front of the camera"), camera.project(*k3));
        }
        // The record's translation is the root joint, which sits between the hips.
        let hips: Vec<f32> = (0..3)
            .map(|d| 0.5 * (expected[11][d] + expected[12][d]))
            .collect();
        let off = (0..3)
            .map(|d| (hips[d] - r.translation[d]).powi(2))
            .sum::<f32>();
        assert!(off.sqrt() < 0.15, "hips {hips:?}, root {:?}", r.translation);
        // Moving the record moves every keypoint by as much.
        let moved = entry(&record([0.7, -0.1, 4.0]));
        for (a, b) in moved.keypoints_3d_opencv_m.iter().zip(&expected) {
            assert!((a[0] - b[0] - 0.5).abs() < 1e-4 && (a[2] - b[2] - 1.0).abs() < 1e-4);
        }
        // A keypoint behind the camera has no projection.
        let behind = entry(&record([0.0, 0.0, -3.0]));
        assert!(behind.keypoints_2d_px.iter().all(Option::is_none));
    }

    #[test]
    fn a_people_message_of_another_body_model_is_named() {
        let e = keypointer()
            .keypoints_of(&record([0.0, 0.0, 3.0]), &[[0.0; 3]; 5])
            .unwrap_err();
        assert!(
            e.contains("person 4") && e.contains("23 fitted bones, the message 5"),
            "{e}"
        );
    }

    #[test]
    fn contact_entries_keep_what_exceeds_one_half() {
        let pairs = [
            PairRecord {
                person_a: 0,
                person_b: 2,
                probability: 0.9,
                reserved: 0,
            },
            PairRecord {
                person_a: 1,
                person_b: 2,
                probability: 0.1,
                reserved: 0,
            },
        ];
        let mut segmentation = vec![0.0; 2 * 2 * R];
        segmentation[3] = 0.8; // pair 0, person a, region 3
        segmentation[R + 7] = 0.6; // pair 0, person b, region 7
        segmentation[R + 8] = 0.5; // not above one half
        let mut signature = vec![0.0; 2 * R * R];
        signature[3 * R + 7] = 0.75;
        signature[3 * R + 8] = 0.2;
        let c = Contacts {
            pairs: &pairs,
            segmentation: &segmentation,
            signature: &signature,
        };
        let e = contact_entries(&c);
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].people, [0, 2]);
        assert_eq!(e[0].probability, 0.9);
        assert_eq!(e[0].regions, [vec![3], vec![7]]);
        assert_eq!(
            e[0].region_pairs,
            vec![RegionPair {
                regions: [3, 7],
                probability: 0.75
            }]
        );
        assert!(e[1].regions[0].is_empty() && e[1].region_pairs.is_empty());
    }
}
