//! `scene.json`, the description of one exported frame: written by the export stage, read back by
//! `troupe eval` and by users. One type for both sides, so that the file has one definition.
//!
//! Two frames appear in it, both in metres and both the frame's camera frame:
//! - the mesh files (`files`, `scene_file`) use glTF's axes (x right, y up, z towards the viewer),
//!   as [`SceneFile::coordinate_frame`] says;
//! - the body parameters and keypoints ([`BodyEntry`]) use OpenCV's axes (x right, y down,
//!   z forward), as the messages do and as [`SceneFile::body_coordinate_frame`] says: the 2D
//!   keypoints are their projections with [`SceneFile::camera`].

use crate::{PersonRecord, PinholeCamera};

/// [`SceneFile::format`] of the files this version writes.
pub const SCENE_FILE_FORMAT: &str = "troupe-scene/1";

/// [`SceneFile::coordinate_frame`]: the frame of the mesh files.
pub const MESH_COORDINATE_FRAME: &str = "metres; camera frame turned to glTF axes: x right, y up, z towards the viewer (a half turn about x of OpenCV's x right, y down, z forward)";

/// [`SceneFile::body_coordinate_frame`]: the frame of the body parameters and 3D keypoints.
pub const BODY_COORDINATE_FRAME: &str = "metres; camera frame with OpenCV axes: x right, y down, z forward (body translation, rotations and keypoints_3d_opencv_m; keypoints_2d_px are their projections with the camera, pixels from the top-left corner)";

/// One exported frame (`scene.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneFile {
    /// [`SCENE_FILE_FORMAT`].
    pub format: String,
    pub stream_id: u32,
    pub frame_index: u64,
    /// The frame's name: its source image path, or `video#index` for a frame of a video.
    pub source: String,
    /// The frame's presentation time within its stream, seconds ([`crate::FrameInfo::time_ns`]);
    /// absent in files written before it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_s: Option<f64>,
    pub camera: PinholeCamera,
    /// The frame of the mesh files ([`MESH_COORDINATE_FRAME`]).
    pub coordinate_frame: String,
    /// The frame of the body entries ([`BODY_COORDINATE_FRAME`]); absent in files written before
    /// the keypoints were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_coordinate_frame: Option<String>,
    /// Names of [`BodyEntry::keypoints_3d_opencv_m`], in order (COCO-17); empty without bodies.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub keypoint_names: Vec<String>,
    pub people: Vec<PersonEntry>,
    pub scene_file: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overlay_file: Option<String>,
    /// From the Contacts message, when the graph connects one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contacts: Option<Vec<ContactEntry>>,
}

/// One person of a [`SceneFile`]: their mesh files and, when the graph connects People, their body.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PersonEntry {
    pub person_id: u32,
    /// `"body"`, `"clothed"` or `"other"` (the mesh's `MeshKind`).
    pub mesh_kind: String,
    pub vertices: usize,
    pub triangles: usize,
    /// From the People message, when the graph connects one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body: Option<BodyEntry>,
    /// The person's mesh files, relative to the frame's folder.
    pub files: Vec<String>,
}

/// A person's body ([`BODY_COORDINATE_FRAME`]: camera frame, OpenCV axes, metres).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BodyEntry {
    pub score: f32,
    pub bbox_xyxy: [f32; 4],
    /// The root joint (pelvis).
    pub translation_m: [f32; 3],
    pub global_rotation_axis_angle: [f32; 3],
    pub shape: [f32; 6],
    pub height_m: f32,
    pub bone_rotations_axis_angle: Vec<[f32; 3]>,
    /// The body model's 17 COCO keypoints of these parameters ([`SceneFile::keypoint_names`]);
    /// empty in files written before the keypoints were.
    #[serde(default)]
    pub keypoints_3d_opencv_m: Vec<[f32; 3]>,
    /// Their projections with the frame's camera (pixels); `None` for a keypoint not in front of
    /// the camera.
    #[serde(default)]
    pub keypoints_2d_px: Vec<Option<[f32; 2]>>,
}

impl BodyEntry {
    /// The entry of People record `p` with bone rotations `bones` and 3D keypoints `keypoints`
    /// (camera frame), projected with `camera`.
    pub fn new(
        p: &PersonRecord,
        bones: &[[f32; 3]],
        keypoints: Vec<[f32; 3]>,
        camera: &PinholeCamera,
    ) -> Self {
        let keypoints_2d_px = keypoints
            .iter()
            .map(|&k| (k[2] > 0.0).then(|| camera.project(k)))
            .collect();
        Self {
            score: p.score,
            bbox_xyxy: p.bbox,
            translation_m: p.translation,
            global_rotation_axis_angle: p.global_rotation,
            shape: p.shape,
            height_m: p.height_m,
            bone_rotations_axis_angle: bones.to_vec(),
            keypoints_3d_opencv_m: keypoints,
            keypoints_2d_px,
        }
    }
}

/// One pair of people of a Contacts message in a [`SceneFile`].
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
