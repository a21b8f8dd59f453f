//! `tracks.json`, the people of one exported stream as tracks: per track (person id), the frames it
//! appears in with its body parameters there. Written by the export stage when its inputs end, read
//! by users and tools. One type for both sides, so that the file has one definition.
//!
//! The parameters are those of the People message, in its frame: the camera frame with OpenCV
//! axes, metres ([`crate::scene_file::BODY_COORDINATE_FRAME`], as [`TracksFile::coordinate_frame`]
//! says), the same values as each frame's `scene.json` body entries.

/// [`TracksFile::format`] of the files this version writes.
pub const TRACKS_FILE_FORMAT: &str = "troupe-tracks/1";

/// The tracks of one stream (`tracks.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TracksFile {
    /// [`TRACKS_FILE_FORMAT`].
    pub format: String,
    pub stream_id: u32,
    /// The frame of the parameters ([`crate::scene_file::BODY_COORDINATE_FRAME`]).
    pub coordinate_frame: String,
    /// Frames per second of the stream, from the median interval between consecutive frames'
    /// times; `None` with fewer than two frames or no interval above zero.
    pub fps: Option<f64>,
    /// Every frame exported in the stream (with people or not), by frame index.
    pub frames: Vec<FrameTime>,
    /// Names of [`TrackFrame::bone_rotations_axis_angle`], in order (the body model's fitted
    /// bones); empty when the body model is not known.
    pub bone_names: Vec<String>,
    /// Names of [`TrackFrame::shape`], in order (the body model's phenotypes).
    pub shape_names: Vec<String>,
    /// By person id, ascending.
    pub tracks: Vec<Track>,
}

/// A frame of the stream and its time.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameTime {
    pub frame_index: u64,
    /// The frame's presentation time within its stream, seconds.
    pub time_s: f64,
}

/// One person across a stream.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Track {
    pub person_id: u32,
    /// The frames it appears in, by frame index.
    pub frames: Vec<TrackFrame>,
}

/// A track in one frame: the People record's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackFrame {
    pub frame_index: u64,
    /// The frame's presentation time within its stream, seconds.
    pub time_s: f64,
    /// The root joint (pelvis).
    pub translation_m: [f32; 3],
    pub global_rotation_axis_angle: [f32; 3],
    pub shape: [f32; 6],
    pub height_m: f32,
    pub bone_rotations_axis_angle: Vec<[f32; 3]>,
}

impl TracksFile {
    /// The track of `person_id`, if any.
    pub fn track(&self, person_id: u32) -> Option<&Track> {
        self.tracks.iter().find(|t| t.person_id == person_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tracks_file_round_trips_through_json() {
        let frame = |i: u64| TrackFrame {
            frame_index: i,
            time_s: i as f64 / 25.0,
            translation_m: [0.1, -0.2, 3.0 + i as f32],
            global_rotation_axis_angle: [0.1, 2.9, -0.2],
            shape: [0.3, 0.6, 0.5, 0.4, 0.7, 0.5],
            height_m: 1.72,
            bone_rotations_axis_angle: vec![[0.01, -0.25, 1e-7]; 3],
        };
        let file = TracksFile {
            format: TRACKS_FILE_FORMAT.into(),
            stream_id: 2,
            coordinate_frame: crate::scene_file::BODY_COORDINATE_FRAME.into(),
            fps: Some(25.0),
            frames: (0..4)
                .map(|i| FrameTime {
                    frame_index: i,
                    time_s: i as f64 / 25.0,
                })
                .collect(),
            bone_names: vec!["a".into(), "b".into(), "c".into()],
            shape_names: (0..6).map(|i| format!("p{i}")).collect(),
            tracks: vec![
                Track {
                    person_id: 0,
                    frames: vec![frame(0), frame(1), frame(3)],
                },
                Track {
                    person_id: 7,
                    frames: vec![frame(2)],
                },
            ],
        };
        let text = serde_json::to_string_pretty(&file).unwrap();
        let back: TracksFile = serde_json::from_str(&text).unwrap();
        assert_eq!(back, file);
        assert_eq!(back.track(7).map(|t| t.frames[0].frame_index), Some(2));
        assert!(back.track(3).is_none());
        let none = TracksFile { fps: None, ..file };
        let back: TracksFile =
            serde_json::from_str(&serde_json::to_string(&none).unwrap()).unwrap();
        assert_eq!(back, none);
    }
}
