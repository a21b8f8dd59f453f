//! Per-stream outputs, written when the export's inputs end: `tracks.json` (every track's
//! parameters frame by frame, [`TracksFile`]) and one animated glTF (`animation.glb`): per track a
//! skinned body mesh at the track's median shape, its bones a joint hierarchy, and one animation
//! that keys every frame's bone rotations and root position at the frames' times and hides a track
//! (scale 0, step interpolation) in the frames it is not in.
//!
//! The glTF uses the per-frame mesh files' frame ([`MESH_COORDINATE_FRAME`]): each track's node
//! turns the People message's camera frame (OpenCV axes) to glTF's by a half turn about x, and
//! its skeleton below is in the message's frame. Its times start at 0 at the stream's first
//! exported frame (`extras.first_time_s` gives that frame's time in the stream).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use troupe_body::BodyModel;
use troupe_schemas::scene_file::{BODY_COORDINATE_FRAME, MESH_COORDINATE_FRAME};
use troupe_schemas::tracks_file::{FrameTime, Track, TrackFrame, TRACKS_FILE_FORMAT};
use troupe_schemas::{PersonRecord, TracksFile};

use crate::Keypointer;

/// Most bones that move one vertex in the glTF (`JOINTS_0`/`WEIGHTS_0`).
pub const MAX_INFLUENCES: usize = 4;

/// Name of a per-stream file in the scenes folder: `name` for stream 0, `stream<N>_name` for
/// others (as [`crate::frame_dir_name`] names the frames' folders).
pub fn stream_file_name(stream_id: u32, name: &str) -> String {
    if stream_id == 0 {
        name.to_string()
    } else {
        format!("stream{stream_id}_{name}")
    }
}

/// One person of one frame, as export received them.
#[derive(Debug, Clone)]
pub struct LoggedPerson {
    pub record: PersonRecord,
    pub bones: Vec<[f32; 3]>,
    /// The colour of the person's mesh in that frame, when the graph connects meshes.
    pub color: Option<[u8; 4]>,
}

/// What export keeps of one frame for the per-stream files.
#[derive(Debug, Clone)]
pub struct LoggedFrame {
    pub frame_index: u64,
    pub time_s: f64,
    pub people: Vec<LoggedPerson>,
}

/// The frames of one stream, in the order they were exported (frame-index order).
#[derive(Debug, Clone, Default)]
pub struct StreamLog {
    pub frames: Vec<LoggedFrame>,
}

impl StreamLog {
    /// The colour each person was first drawn with.
    pub fn colors(&self) -> BTreeMap<u32, [u8; 4]> {
        let mut out = BTreeMap::new();
        for p in self.frames.iter().flat_map(|f| &f.people) {
            if let Some(c) = p.color {
                out.entry(p.record.person_id).or_insert(c);
            }
        }
        out
    }

    /// The stream's `tracks.json`; `bone_names` and `shape_names` name the bone rotations and
    /// the shape parameters.
    pub fn tracks_file(
        &self,
        stream_id: u32,
        bone_names: Vec<String>,
        shape_names: Vec<String>,
    ) -> TracksFile {
        let mut frames: Vec<&LoggedFrame> = self.frames.iter().collect();
        frames.sort_by_key(|f| f.frame_index);
        let mut tracks: BTreeMap<u32, Vec<TrackFrame>> = BTreeMap::new();
        for f in &frames {
            for p in &f.people {
                let r = &p.record;
                tracks.entry(r.person_id).or_default().push(TrackFrame {
                    frame_index: f.frame_index,
                    time_s: f.time_s,
                    translation_m: r.translation,
                    global_rotation_axis_angle: r.global_rotation,
                    shape: r.shape,
                    height_m: r.height_m,
                    bone_rotations_axis_angle: p.bones.clone(),
                });
            }
        }
        let times: Vec<f64> = frames.iter().map(|f| f.time_s).collect();
        TracksFile {
            format: TRACKS_FILE_FORMAT.into(),
            stream_id,
            coordinate_frame: BODY_COORDINATE_FRAME.into(),
            fps: fps_of(&times),
            frames: frames
                .iter()
                .map(|f| FrameTime {
                    frame_index: f.frame_index,
                    time_s: f.time_s,
                })
                .collect(),
            bone_names,
            shape_names,
            tracks: tracks
                .into_iter()
                .map(|(person_id, frames)| Track { person_id, frames })
                .collect(),
        }
    }
}

/// Frames per second from the median interval between consecutive times (`None` without an
/// interval above zero).
pub fn fps_of(times: &[f64]) -> Option<f64> {
    let mut dt: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0 && d.is_finite())
        .collect();
    if dt.is_empty() {
        return None;
    }
    dt.sort_by(f64::total_cmp);
    Some(1.0 / dt[dt.len() / 2])
}

/// Animation times of `frames` (seconds from the first): the frames' own times when they
/// increase strictly, else frame indices at `fps` (30 when unknown).
pub fn animation_times(frames: &[FrameTime], fps: Option<f64>) -> Vec<f64> {
    let Some(first) = frames.first() else {
        return Vec::new();
    };
    if frames.windows(2).all(|w| w[1].time_s > w[0].time_s) {
        frames.iter().map(|f| f.time_s - first.time_s).collect()
    } else {
        let fps = fps.unwrap_or(30.0);
        frames
            .iter()
            .map(|f| (f.frame_index - first.frame_index) as f64 / fps)
            .collect()
    }
}

/// Per-component median of the shapes of a track's frames.
pub fn median_shape(frames: &[TrackFrame]) -> [f32; 6] {
    let mut out = [0.5; 6];
    for (d, o) in out.iter_mut().enumerate() {
        let mut v: Vec<f32> = frames.iter().map(|f| f.shape[d]).collect();
        v.sort_by(f32::total_cmp);
        if !v.is_empty() {
            *o = v[v.len() / 2];
        }
    }
    out
}

/// The binary glTF of [`StreamLog`]'s tracks (see the module's documentation), and the tracks
/// left out (person id and why: their bones do not fit the model).
struct Gltf {
    json: Value,
    bin: Vec<u8>,
}

impl Gltf {
    fn new() -> Self {
        Self {
            json: json!({
                "asset": {"version": "2.0", "generator": "troupe-export"},
                "buffers": [], "bufferViews": [], "accessors": [], "nodes": [], "meshes": [],
                "materials": [], "skins": [], "scenes": [{"name": "tracks", "nodes": []}], "scene": 0,
            }),
            bin: Vec::new(),
        }
    }

    fn push(&mut self, key: &str, value: Value) -> usize {
        let list = self.json[key].as_array_mut().expect("a list");
        list.push(value);
        list.len() - 1
    }

    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        let mut v = json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.push("bufferViews", v)
    }

    /// An accessor of float values, `width` per element (`kind` its glTF type).
    fn floats(
        &mut self,
        values: &[f32],
        width: usize,
        kind: &str,
        bounds: bool,
        target: Option<u32>,
    ) -> usize {
        let view = self.view(bytemuck::cast_slice(values), target);
        let count = values.len() / width;
        let mut a =
            json!({"bufferView": view, "componentType": 5126, "count": count, "type": kind});
        if bounds {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for e in values.chunks_exact(width) {
                for d in 0..width {
                    lo[d] = lo[d].min(e[d]);
                    hi[d] = hi[d].max(e[d]);
                }
            }
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.push("accessors", a)
    }

    fn glb(mut self) -> Vec<u8> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.json["buffers"] = json!([{"byteLength": self.bin.len()}]);
        for key in [
            "skins",
            "materials",
            "meshes",
            "nodes",
            "accessors",
            "bufferViews",
        ] {
            if self.json[key].as_array().is_some_and(Vec::is_empty) {
                if let Some(o) = self.json.as_object_mut() {
                    o.remove(key);
                }
            }
        }
        let mut text = serde_json::to_vec(&self.json).unwrap_or_default();
        while !text.len().is_multiple_of(4) {
            text.push(b' ');
        }
        let total = 12 + 8 + text.len() + 8 + self.bin.len();
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&text);
        out.extend_from_slice(&(self.bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&self.bin);
        out
    }
}

/// A matrix as glTF's column-major 16 floats.
fn column_major(m: &Matrix4<f64>) -> [f32; 16] {
    let mut out = [0.0; 16];
    for c in 0..4 {
        for r in 0..4 {
            out[c * 4 + r] = m[(r, c)] as f32;
        }
    }
    out
}

/// glTF's quaternion order: x, y, z, w.
fn quat_xyzw(q: &UnitQuaternion<f64>) -> [f32; 4] {
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

fn quaternion(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_matrix(m)
}

/// The skinning weights of every vertex cut to the [`MAX_INFLUENCES`] largest, renormalised:
/// `(joints, weights)`, 4 per vertex.
pub fn truncated_skin(model: &BodyModel) -> (Vec<u16>, Vec<f32>) {
    let n = model.vertex_count();
    let mut joints = Vec::with_capacity(n * MAX_INFLUENCES);
    let mut weights = Vec::with_capacity(n * MAX_INFLUENCES);
    for v in 0..n {
        let mut s: Vec<(usize, f64)> = model.vertex_skin(v).collect();
        s.sort_by(|a, b| b.1.total_cmp(&a.1));
        s.truncate(MAX_INFLUENCES);
        let total: f64 = s.iter().map(|x| x.1).sum();
        for k in 0..MAX_INFLUENCES {
            let (b, w) = s.get(k).copied().unwrap_or((0, 0.0));
            joints.push(b as u16);
            weights.push(if total > 0.0 {
                (w / total) as f32
            } else if k == 0 {
                1.0
            } else {
                0.0
            });
        }
    }
    (joints, weights)
}

/// Area-weighted vertex normals.
fn vertex_normals(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f32> {
    let mut n = vec![Vector3::<f64>::zeros(); vertices.len()];
    for f in faces {
        let p = f.map(|i| Vector3::from(vertices[i as usize]));
        let c = (p[1] - p[0]).cross(&(p[2] - p[0]));
        for &i in f {
            n[i as usize] += c;
        }
    }
    n.iter()
        .flat_map(|v| {
            let l = v.norm();
            let u = if l > 0.0 { v / l } else { Vector3::z() };
            [u.x as f32, u.y as f32, u.z as f32]
        })
        .collect()
}

/// The stream's animated glTF (binary) from its `tracks.json` content, with `colors` per person
/// id; also the person ids left out and why (their parameters do not fit `keypointer`'s model).
pub fn animation_glb(
    tracks: &TracksFile,
    keypointer: &Keypointer,
    colors: &BTreeMap<u32, [u8; 4]>,
) -> (Vec<u8>, Vec<(u32, String)>) {
    let model = keypointer.model();
    let mut g = Gltf::new();
    g.json["asset"]["extras"] = json!({
        "coordinate_frame": MESH_COORDINATE_FRAME,
        "stream_id": tracks.stream_id,
        "first_time_s": tracks.frames.first().map(|f| f.time_s),
    });
    let times = animation_times(&tracks.frames, tracks.fps);
    let time_of: BTreeMap<u64, f64> = tracks
        .frames
        .iter()
        .zip(&times)
        .map(|(f, &t)| (f.frame_index, t))
        .collect();
    let mut skipped = Vec::new();
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let bones = model.bone_names().len();
    // The topology and the skinning are the same for every track.
    let mut shared: Option<(usize, usize, usize)> = None;
    let mut all_times: Option<usize> = None;
    for track in &tracks.tracks {
        // parameters of every frame, checked before anything of the track is written
        let shape = median_shape(&track.frames);
        let rotations: Result<Vec<Vec<Matrix3<f64>>>, String> = track
            .frames
            .iter()
            .map(|f| {
                let record = record_of(track.person_id, f);
                let params = keypointer.params(&record, &f.bone_rotations_axis_angle);
                model.joint_rotations(&params).map_err(|e| e.to_string())
            })
            .collect();
        let rest = model.rest(&shape.map(f64::from));
        let (rotations, rest) = match (rotations, rest) {
            (Ok(r), Ok(rest)) if !r.is_empty() => (r, rest),
            (Err(e), _) => {
                skipped.push((track.person_id, e));
                continue;
            }
            (_, Err(e)) => {
                skipped.push((track.person_id, e.to_string()));
                continue;
            }
            _ => continue,
        };
        let (indices, joints, weights) = *shared.get_or_insert_with(|| {
            let faces: Vec<u32> = model.faces().as_flattened().to_vec();
            let iv = g.view(bytemuck::cast_slice(&faces), Some(34963));
            let indices = g.push(
                "accessors",
                json!({"bufferView": iv, "componentType": 5125, "count": faces.len(), "type": "SCALAR"}),
            );
            let (j, w) = truncated_skin(model);
            let joints = if bones <= 256 {
                let b: Vec<u8> = j.iter().map(|&x| x as u8).collect();
                let jv = g.view(&b, Some(34962));
                g.push("accessors", json!({"bufferView": jv, "componentType": 5121, "count": j.len() / 4, "type": "VEC4"}))
            } else {
                let b: Vec<u8> = j.iter().flat_map(|x| x.to_le_bytes()).collect();
                let jv = g.view(&b, Some(34962));
                g.push("accessors", json!({"bufferView": jv, "componentType": 5123, "count": j.len() / 4, "type": "VEC4"}))
            };
            let weights = g.floats(&w, 4, "VEC4", false, Some(34962));
            (indices, joints, weights)
        });
        let id = track.person_id;
        let rig = model.rig(&rest);
        let rest_vertices = rest.vertices();
        let positions: Vec<f32> = rest_vertices
            .as_flattened()
            .iter()
            .map(|&x| x as f32)
            .collect();
        let pos = g.floats(&positions, 3, "VEC3", true, Some(34962));
        let normals = vertex_normals(&rest_vertices, model.faces());
        let nrm = g.floats(&normals, 3, "VEC3", false, Some(34962));
        let c = colors.get(&id).copied().unwrap_or([200, 200, 200, 255]);
        let material = g.push(
            "materials",
            json!({"name": format!("person_{id}"), "pbrMetallicRoughness": {
                "baseColorFactor": c.map(|x| x as f32 / 255.0), "metallicFactor": 0.0, "roughnessFactor": 0.8}}),
        );
        let mesh = g.push(
            "meshes",
            json!({"name": format!("person_{id}_body"), "primitives": [{
                "attributes": {"POSITION": pos, "NORMAL": nrm, "JOINTS_0": joints, "WEIGHTS_0": weights},
                "indices": indices, "material": material}]}),
        );
        // nodes: the track's node, its bones (in bone order), the mesh node
        let first_node = g.json["nodes"].as_array().map_or(0, Vec::len);
        let bone_node = |b: usize| first_node + 1 + b;
        let mesh_node = first_node + 1 + bones;
        let first = &track.frames[0];
        g.push(
            "nodes",
            json!({"name": format!("person_{id}"), "rotation": [1.0, 0.0, 0.0, 0.0],
                   "children": [bone_node(0)]}),
        );
        for (b, first_rotation) in rotations[0].iter().enumerate() {
            let children: Vec<usize> = (0..bones)
                .filter(|&c| rig.parents[c] == Some(b))
                .map(bone_node)
                .collect();
            let q = quaternion(first_rotation);
            let t = if b == 0 {
                first.translation_m.map(f64::from)
            } else {
                rig.offsets[b].into()
            };
            let mut node = json!({"name": model.bone_names()[b], "rotation": quat_xyzw(&q),
                                  "translation": t.map(|x| x as f32)});
            if !children.is_empty() {
                node["children"] = json!(children);
            }
            g.push("nodes", node);
        }
        let ibm: Vec<f32> = rig.inverse_bind.iter().flat_map(column_major).collect();
        let ibm = g.floats(&ibm, 16, "MAT4", false, None);
        let skin = g.push(
            "skins",
            json!({"name": format!("person_{id}"), "inverseBindMatrices": ibm,
                   "skeleton": bone_node(0), "joints": (0..bones).map(bone_node).collect::<Vec<_>>()}),
        );
        g.push(
            "nodes",
            json!({"name": format!("person_{id}_body"), "mesh": mesh, "skin": skin}),
        );
        let scene_nodes = g.json["scenes"][0]["nodes"].as_array_mut().expect("a list");
        // the skinned mesh node is a root (its own transform is not used: the joints place it)
        scene_nodes.push(json!(first_node));
        scene_nodes.push(json!(mesh_node));
        // the animation: the track's frames
        let t: Vec<f32> = track
            .frames
            .iter()
            .map(|f| time_of.get(&f.frame_index).copied().unwrap_or(0.0) as f32)
            .collect();
        let input = g.floats(&t, 1, "SCALAR", true, None);
        let animated: Vec<usize> = std::iter::once(0)
            .chain(model.body_bones().iter().copied())
            .collect();
        for &b in &animated {
            let mut prev: Option<UnitQuaternion<f64>> = None;
            let q: Vec<f32> = rotations
                .iter()
                .flat_map(|r| {
                    let mut q = quaternion(&r[b]);
                    // the shorter way from the previous key
                    if prev.is_some_and(|p| p.coords.dot(&q.coords) < 0.0) {
                        q = UnitQuaternion::new_unchecked(-q.into_inner());
                    }
                    prev = Some(q);
                    quat_xyzw(&q)
                })
                .collect();
            let output = g.floats(&q, 4, "VEC4", false, None);
            samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
            channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": bone_node(b), "path": "rotation"}}));
        }
        let root: Vec<f32> = track.frames.iter().flat_map(|f| f.translation_m).collect();
        let output = g.floats(&root, 3, "VEC3", false, None);
        samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
        channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": bone_node(0), "path": "translation"}}));
        // visible (scale 1) in its frames, hidden (scale 0) in the others
        let all = *all_times.get_or_insert_with(|| {
            let t: Vec<f32> = times.iter().map(|&x| x as f32).collect();
            g.floats(&t, 1, "SCALAR", true, None)
        });
        let present: std::collections::BTreeSet<u64> =
            track.frames.iter().map(|f| f.frame_index).collect();
        let scale: Vec<f32> = tracks
            .frames
            .iter()
            .flat_map(|f| {
                [if present.contains(&f.frame_index) {
                    1.0
                } else {
                    0.0
                }; 3]
            })
            .collect();
        let output = g.floats(&scale, 3, "VEC3", false, None);
        samplers.push(json!({"input": all, "output": output, "interpolation": "STEP"}));
        channels.push(
            json!({"sampler": samplers.len() - 1, "target": {"node": first_node, "path": "scale"}}),
        );
        // the node's own scale: as in the first frame
        if !present.contains(&tracks.frames[0].frame_index) {
            g.json["nodes"][first_node]["scale"] = json!([0.0, 0.0, 0.0]);
        }
    }
    if !channels.is_empty() {
        g.json["animations"] =
            json!([{"name": "tracks", "samplers": samplers, "channels": channels}]);
    }
    (g.glb(), skipped)
}

/// A People record holding a track frame's parameters.
pub fn record_of(person_id: u32, f: &TrackFrame) -> PersonRecord {
    PersonRecord {
        person_id,
        score: 1.0,
        bbox: [0.0; 4],
        weak_camera: [0.0; 3],
        translation: f.translation_m,
        global_rotation: f.global_rotation_axis_angle,
        shape: f.shape,
        height_m: f.height_m,
        reserved: [0; 2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use troupe_body::BodyParams;

    fn keypointer() -> Keypointer {
        Keypointer::load(Path::new("../../models/body/anny_notoes.safetensors")).expect("model")
    }

    fn person(id: u32, frame: u64) -> LoggedPerson {
        let f = frame as f32;
        let s = 0.02 * f - 0.03 * id as f32;
        LoggedPerson {
            record: PersonRecord {
                person_id: id,
                score: 0.9,
                bbox: [0.0; 4],
                weak_camera: [1.0, 0.0, 0.0],
                translation: [0.4 * id as f32 - 0.3 + 0.05 * f, 0.1, 3.0 + 0.1 * f],
                global_rotation: [0.2 + 0.1 * f, 2.9 - 0.3 * id as f32, -0.2],
                shape: [0.3 + s, 0.6, 0.5 - s, 0.4, 0.7, 0.5 + s],
                height_m: 1.7,
                reserved: [0; 2],
            },
            bones: (0..23)
                .map(|b| {
                    let b = b as f32;
                    [
                        0.3 * (0.7 * b + f).sin(),
                        0.2 * (b - f).cos(),
                        0.1 * b.sin() + 0.05 * f,
                    ]
                })
                .collect(),
            color: Some([200, 40 * id as u8, 40, 255]),
        }
    }

    /// Track 0 in frames 0, 1, 3; track 5 in frames 1, 2; 25 frames/s, starting at 2 s.
    fn log() -> StreamLog {
        let present: [&[u32]; 4] = [&[0], &[0, 5], &[5], &[0]];
        StreamLog {
            frames: present
                .iter()
                .enumerate()
                .map(|(i, ids)| LoggedFrame {
                    frame_index: i as u64,
                    time_s: 2.0 + i as f64 / 25.0,
                    people: ids.iter().map(|&id| person(id, i as u64)).collect(),
                })
                .collect(),
        }
    }

    fn tracks(k: &Keypointer) -> TracksFile {
        let m = k.model();
        let bones = m
            .body_bones()
            .iter()
            .map(|&b| m.bone_names()[b].clone())
            .collect();
        log().tracks_file(3, bones, m.phenotype_names().to_vec())
    }

    #[test]
    fn tracks_hold_every_frame_of_every_person() {
        let k = keypointer();
        let t = tracks(&k);
        assert_eq!(t.format, TRACKS_FILE_FORMAT);
        assert_eq!(t.stream_id, 3);
        assert_eq!(t.coordinate_frame, BODY_COORDINATE_FRAME);
        assert!((t.fps.expect("fps") - 25.0).abs() < 1e-9);
        assert_eq!(t.frames.len(), 4);
        assert_eq!(t.bone_names.len(), 23);
        assert_eq!(t.shape_names.len(), 6);
        assert_eq!(
            t.tracks.iter().map(|t| t.person_id).collect::<Vec<_>>(),
            [0, 5]
        );
        let ids = |id| -> Vec<u64> {
            t.track(id)
                .expect("track")
                .frames
                .iter()
                .map(|f| f.frame_index)
                .collect()
        };
        assert_eq!(ids(0), [0, 1, 3]);
        assert_eq!(ids(5), [1, 2]);
        let f = &t.track(5).expect("track").frames[1];
        let want = person(5, 2);
        assert_eq!(f.translation_m, want.record.translation);
        assert_eq!(f.global_rotation_axis_angle, want.record.global_rotation);
        assert_eq!(f.shape, want.record.shape);
        assert_eq!(f.bone_rotations_axis_angle, want.bones);
        assert!((f.time_s - 2.08).abs() < 1e-12);
        assert_eq!(stream_file_name(0, "tracks.json"), "tracks.json");
        assert_eq!(stream_file_name(3, "tracks.json"), "stream3_tracks.json");
        assert_eq!(fps_of(&[1.0]), None);
    }

    type Trs = ([f32; 3], [f32; 4], [f32; 3]);

    fn matrix((t, r, s): Trs) -> Matrix4<f64> {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r[3] as f64,
            r[0] as f64,
            r[1] as f64,
            r[2] as f64,
        ));
        let mut m = q.to_homogeneous();
        for c in 0..3 {
            for row in 0..3 {
                m[(row, c)] *= s[c] as f64;
            }
            m[(c, 3)] = t[c] as f64;
        }
        m
    }

    /// A skinned mesh node of a glb at one time: its skinned vertices, its rest positions and
    /// its joint matrices (joint world transform times inverse bind matrix).
    struct Skinned {
        vertices: Vec<[f64; 3]>,
        rest: Vec<[f32; 3]>,
        joints: Vec<Matrix4<f64>>,
    }

    /// Every skinned mesh node (by node name) of a glb at animation time `time`, with the keys
    /// exactly at that time.
    fn skinned_at(glb: &[u8], time: f32) -> BTreeMap<String, Skinned> {
        use gltf::animation::util::ReadOutputs;
        let (doc, buffers, _) = gltf::import_slice(glb).expect("the glb loads");
        let mut trs: Vec<Trs> = doc
            .nodes()
            .map(|n| {
                let (t, r, s) = n.transform().decomposed();
                (t, r, s)
            })
            .collect();
        for a in doc.animations() {
            for ch in a.channels() {
                let r = ch.reader(|b| Some(&buffers[b.index()]));
                let inputs: Vec<f32> = r.read_inputs().expect("inputs").collect();
                let k = inputs.iter().position(|&x| (x - time).abs() < 1e-6);
                let node = ch.target().node().index();
                match r.read_outputs().expect("outputs") {
                    ReadOutputs::Rotations(q) => {
                        if let Some(k) = k {
                            trs[node].1 = q.into_f32().nth(k).expect("key");
                        }
                    }
                    ReadOutputs::Translations(t) => {
                        if let Some(k) = k {
                            trs[node].0 = t.into_iter().nth(k).expect("key");
                        }
                    }
                    ReadOutputs::Scales(s) => {
                        // step interpolation: the last key at or before the time
                        let k = inputs.iter().rposition(|&x| x <= time + 1e-6).unwrap_or(0);
                        trs[node].2 = s.into_iter().nth(k).expect("key");
                    }
                    ReadOutputs::MorphTargetWeights(_) => {}
                }
            }
        }
        let mut world = vec![Matrix4::identity(); trs.len()];
        fn walk(n: gltf::Node, parent: Matrix4<f64>, trs: &[Trs], world: &mut [Matrix4<f64>]) {
            let m = parent * matrix(trs[n.index()]);
            world[n.index()] = m;
            for c in n.children() {
                walk(c, m, trs, world);
            }
        }
        for n in doc.default_scene().expect("a scene").nodes() {
            walk(n, Matrix4::identity(), &trs, &mut world);
        }
        let mut out = BTreeMap::new();
        for n in doc.nodes() {
            let (Some(mesh), Some(skin)) = (n.mesh(), n.skin()) else {
                continue;
            };
            let sr = skin.reader(|b| Some(&buffers[b.index()]));
            let ibm: Vec<[[f32; 4]; 4]> = sr.read_inverse_bind_matrices().expect("ibm").collect();
            let joints: Vec<Matrix4<f64>> = skin
                .joints()
                .zip(&ibm)
                .map(|(j, m)| {
                    let m = Matrix4::from_fn(|r, c| m[c][r] as f64);
                    world[j.index()] * m
                })
                .collect();
            let prim = mesh.primitives().next().expect("a primitive");
            let r = prim.reader(|b| Some(&buffers[b.index()]));
            let pos: Vec<[f32; 3]> = r.read_positions().expect("positions").collect();
            let js: Vec<[u16; 4]> = r.read_joints(0).expect("joints").into_u16().collect();
            let ws: Vec<[f32; 4]> = r.read_weights(0).expect("weights").into_f32().collect();
            let v = pos
                .iter()
                .zip(js.iter().zip(&ws))
                .map(|(p, (j, w))| {
                    let x = nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    let y: nalgebra::Vector4<f64> = (0..4)
                        .map(|i| joints[j[i] as usize] * x * w[i] as f64)
                        .sum();
                    [y.x, y.y, y.z]
                })
                .collect();
            out.insert(
                n.name().unwrap_or_default().to_string(),
                Skinned {
                    vertices: v,
                    rest: pos,
                    joints,
                },
            );
        }
        out
    }

    #[test]
    fn the_animation_skins_each_frame_into_the_body_models_vertices() {
        let k = keypointer();
        let t = tracks(&k);
        let (glb, skipped) = animation_glb(&t, &k, &log().colors());
        assert!(skipped.is_empty(), "{skipped:?}");
        let model = k.model();
        let mut errors = Vec::new();
        let mut exact: f64 = 0.0;
        for (frame, time) in t.frames.iter().zip(animation_times(&t.frames, t.fps)) {
            let skinned = skinned_at(&glb, time as f32);
            assert_eq!(skinned.len(), 2);
            for track in &t.tracks {
                let s = &skinned[&format!("person_{}_body", track.person_id)];
                let got = &s.vertices;
                let Some(f) = track
                    .frames
                    .iter()
                    .find(|f| f.frame_index == frame.frame_index)
                else {
                    // out of view: every vertex collapsed onto one point
                    assert!(got
                        .iter()
                        .all(|v| (0..3).all(|d| (v[d] - got[0][d]).abs() < 1e-9)));
                    continue;
                };
                let shape = median_shape(&track.frames);
                let record = record_of(track.person_id, f);
                let params = BodyParams {
                    shape: shape.iter().map(|&s| s as f64).collect(),
                    ..k.params(&record, &f.bone_rotations_axis_angle)
                };
                let want = model.pose(&params).expect("pose").vertices;
                // glTF axes: a half turn about x
                let error = |g: &[f64; 3], w: &[f64; 3]| {
                    ((g[0] - w[0]).powi(2) + (g[1] + w[1]).powi(2) + (g[2] + w[2]).powi(2)).sqrt()
                };
                for (v, (g, w)) in got.iter().zip(&want).enumerate() {
                    errors.push(error(g, w));
                    // the same joints with every skinning weight: the hierarchy itself is exact
                    let p = s.rest[v];
                    let x = nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    let y: nalgebra::Vector4<f64> = model
                        .vertex_skin(v)
                        .map(|(b, wt)| s.joints[b] * x * wt)
                        .sum();
                    exact = exact.max(error(&[y.x, y.y, y.z], w));
                }
            }
        }
        errors.sort_by(f64::total_cmp);
        let n = errors.len();
        let mean = errors.iter().sum::<f64>() / n as f64;
        let (p99, worst) = (errors[n * 99 / 100], errors[n - 1]);
        eprintln!(
            "glTF skin vs BodyModel::pose, {n} vertices: with all weights max {:.4} mm; with {MAX_INFLUENCES} influences mean {:.3} mm, p99 {:.3} mm, max {:.3} mm",
            1e3 * exact,
            1e3 * mean,
            1e3 * p99,
            1e3 * worst
        );
        assert!(exact < 1e-4, "{exact}");
        assert!(
            mean < 1e-3 && p99 < 5e-3 && worst < 0.02,
            "{mean} {p99} {worst}"
        );
    }

    #[test]
    fn full_skinning_weights_would_match_exactly() {
        // The 4-influence truncation is the only loss: with every weight the rig is exact
        // (troupe_body's own test); here, how many vertices it touches.
        let k = keypointer();
        let m = k.model();
        let more = (0..m.vertex_count())
            .filter(|&v| m.vertex_skin(v).count() > MAX_INFLUENCES)
            .count();
        eprintln!(
            "{more} of {} vertices have more than {MAX_INFLUENCES} bones",
            m.vertex_count()
        );
        let (j, w) = truncated_skin(m);
        assert_eq!(j.len(), 4 * m.vertex_count());
        for v in w.chunks_exact(4) {
            assert!((v.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
}
