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
    let cam = raster::PinholeCamera {
        fx: camera.fx,
        fy: camera.fy,
        cx: camera.cx,
        cy: camera.cy,
        width: camera.width,
        height: camera.height,
    };
    let refs: Vec<&TriMesh> = meshes.iter().collect();
    let mut out = pixels.to_vec();
    if !refs.is_empty() {
        let r = raster::render(
            &cam,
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
