//! The export stage's work: one folder per frame with every person's mesh as OBJ, PLY and GLB, the
//! whole scene as one GLB, and `scene.json` describing the frame, the camera, the people and files.
//!
//! All mesh files share one frame: the camera frame turned to glTF's axes (x right, y up, z towards
//! the viewer), metres, so that they open upright in any viewer and line up with each other.

use std::path::{Path, PathBuf};

use troupe_geometry::io::{
    gltf_from_opencv, write_bytes_atomically, write_glb, write_obj, write_ply, WriteError,
};
use troupe_geometry::TriMesh;
use troupe_schemas::{FrameKey, MeshKind, MeshView, PersonRecord, PinholeCamera};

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
}

impl Default for ExportConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("scenes"),
            obj: true,
            ply: true,
            glb: true,
            overlay: true,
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

fn mesh_kind_name(kind: u32) -> &'static str {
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

#[derive(Debug, serde::Serialize)]
pub struct PersonEntry {
    pub person_id: u32,
    pub mesh_kind: &'static str,
    pub vertices: usize,
    pub triangles: usize,
    /// From the People message, when the graph connects one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub body: Option<BodyEntry>,
    pub files: Vec<String>,
}

#[derive(Debug, serde::Serialize)]
pub struct BodyEntry {
    pub score: f32,
    pub bbox_xyxy: [f32; 4],
    pub translation_m: [f32; 3],
    pub global_rotation_axis_angle: [f32; 3],
    pub shape: [f32; 6],
    pub height_m: f32,
    pub bone_rotations_axis_angle: Vec<[f32; 3]>,
}

impl BodyEntry {
    pub fn new(p: &PersonRecord, bones: &[[f32; 3]]) -> Self {
        Self {
            score: p.score,
            bbox_xyxy: p.bbox,
            translation_m: p.translation,
            global_rotation_axis_angle: p.global_rotation,
            shape: p.shape,
            height_m: p.height_m,
            bone_rotations_axis_angle: bones.to_vec(),
        }
    }
}

#[derive(Debug, serde::Serialize)]
pub struct SceneJson {
    pub format: &'static str,
    pub stream_id: u32,
    pub frame_index: u64,
    pub source: String,
    pub camera: PinholeCamera,
    pub coordinate_frame: &'static str,
    pub people: Vec<PersonEntry>,
    pub scene_file: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub overlay_file: Option<String>,
    /// From the Contacts message, when the graph connects one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contacts: Option<Vec<ContactEntry>>,
}

/// One pair of people of a Contacts message in `scene.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContactEntry {
    /// `[person_a, person_b]` (person ids).
    pub people: [u32; 2],
    /// Probability that the two touch.
    pub probability: f32,
    /// Per person (a, then b), the regions (0-based) whose segmentation exceeds 0.5.
    pub regions: [Vec<u16>; 2],
    /// Region pairs whose signature entry exceeds 0.5, with that probability.
    pub region_pairs: Vec<RegionPair>,
}

/// A region pair of a [`ContactEntry`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegionPair {
    /// `[region of a, region of b]`.
    pub regions: [u16; 2],
    pub probability: f32,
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

pub const COORDINATE_FRAME: &str = "metres; camera frame turned to glTF axes: x right, y up, z towards the viewer (a half turn about x of OpenCV's x right, y down, z forward)";

/// Writes one frame's files into `dir` (created if needed); `scene.json` is written last, so a
/// folder with `scene.json` is complete.
pub fn write_frame(
    dir: &Path,
    config: &ExportConfig,
    mut scene: SceneJson,
    meshes: &[(u32, u32, TriMesh)],
) -> Result<SceneJson, WriteError> {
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
    use troupe_schemas::{Contacts, PairRecord, REGION_COUNT as R};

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
