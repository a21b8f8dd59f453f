//! An export stage's frames read back into the camera frame ([`read_export`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use troupe_geometry::TriMesh;
use troupe_schemas::scene_file::{ContactEntry, SCENE_FILE_FORMAT};
use troupe_schemas::SceneFile;

use crate::error::file_error;
use crate::EvalError;

/// One person of an export stage's frame, read back into the camera frame.
#[derive(Debug, Clone)]
pub struct PredictedPerson {
    pub person_id: u32,
    /// `"body"` or `"clothed"`.
    pub kind: String,
    /// Camera frame (OpenCV axes), metres.
    pub mesh: TriMesh,
    /// Root joint (camera frame) from the People message, when exported.
    pub root: Option<[f32; 3]>,
    /// The 17 COCO keypoints (camera frame) from the People message, when exported.
    pub keypoints: Option<Vec<[f32; 3]>>,
}

/// One exported frame.
#[derive(Debug, Clone)]
pub struct PredictedFrame {
    pub source: String,
    pub people: Vec<PredictedPerson>,
    /// `None` when the graph exports no contacts.
    pub contacts: Option<Vec<ContactEntry>>,
}

/// Reads every frame folder of an export stage, keyed by the frame's source image path.
pub fn read_export(dir: &Path) -> Result<BTreeMap<String, PredictedFrame>, EvalError> {
    let mut out = BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(out);
    };
    let to_camera = troupe_geometry::io::gltf_from_opencv().inverse();
    let mut dirs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    dirs.sort();
    for d in dirs {
        let file = d.join("scene.json");
        if !file.is_file() {
            continue;
        }
        let text = std::fs::read_to_string(&file).map_err(|e| file_error(&file)(e.to_string()))?;
        let scene: SceneFile = serde_json::from_str(&text)
            .map_err(|e| file_error(&file)(format!("not an export scene.json: {e}")))?;
        if scene.format != SCENE_FILE_FORMAT {
            return Err(file_error(&file)(format!(
                "format {:?}, this eval reads {SCENE_FILE_FORMAT:?} (re-run the graph with this build's troupe-export)",
                scene.format
            )));
        }
        let mut people = Vec::new();
        for p in scene.people {
            let ply = p
                .files
                .iter()
                .find(|f| f.ends_with(".ply"))
                .ok_or_else(|| {
                    file_error(&file)(format!(
                        "person {} has no PLY file (the export stage must keep `ply = true`)",
                        p.person_id
                    ))
                })?;
            let mesh = troupe_geometry::io::read_ply(d.join(ply))
                .map_err(|e| file_error(&d.join(ply))(e.to_string()))?
                .transformed(&to_camera);
            let keypoints = p
                .body
                .as_ref()
                .map(|b| b.keypoints_3d_opencv_m.clone())
                .filter(|k| !k.is_empty());
            people.push(PredictedPerson {
                person_id: p.person_id,
                kind: p.mesh_kind,
                mesh,
                root: p.body.map(|b| b.translation_m),
                keypoints,
            });
        }
        out.insert(
            scene.source.clone(),
            PredictedFrame {
                source: scene.source,
                people,
                contacts: scene.contacts,
            },
        );
    }
    Ok(out)
}
