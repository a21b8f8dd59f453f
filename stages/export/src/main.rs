//! `troupe-export`: writes each frame's meshes (OBJ, PLY, GLB per person, one scene GLB) and
//! `scene.json`, and logs the meshes to Rerun under `world/`; when its inputs end (or the run is
//! stopped), per stream `tracks.json` and an animated glTF of the tracks (`troupe_export::stream`).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use troupe_export::stream::{
    animation_glb, stream_file_name, LoggedFrame, LoggedPerson, StreamLog,
};
use troupe_export::{
    contact_entries, frame_dir_name, mesh_kind_name, render_overlay, to_file_mesh, write_frame,
    ExportConfig, Keypointer,
};
use troupe_geometry::io::write_bytes_atomically;
use troupe_geometry::TriMesh;
use troupe_graph::recording::rerun;
use troupe_graph::stage;
use troupe_schemas::scene_file::{
    BodyEntry, PersonEntry, BODY_COORDINATE_FRAME, MESH_COORDINATE_FRAME, SCENE_FILE_FORMAT,
};
use troupe_schemas::{
    Contacts, ContactsSchema, Frame, FrameSchema, Meshes, MeshesSchema, People, PeopleSchema,
    SceneFile,
};

troupe_graph::stage_spec! {
    SPEC: "export", "writes per-person OBJ/PLY/GLB, a scene GLB and scene.json for every frame";
    inputs: FRAMES: FrameSchema = required("frames"), MESHES: MeshesSchema = optional("meshes"), PEOPLE: PeopleSchema = optional("people"), CONTACTS: ContactsSchema = optional("contacts");
    outputs: ;
    paths: "body_model";
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: ExportConfig| {
        let root = stage.ctx.out_dir.join(&config.dir);
        // Loaded once, before the first frame (the keypoints of every person in scene.json).
        let body_model = stage::files_root().join(&config.body_model);
        let keypointer = Keypointer::load(&body_model).map_err(anyhow::Error::msg)?;
        // What the per-stream files need of every frame, by stream.
        let mut streams: BTreeMap<u32, StreamLog> = BTreeMap::new();
        let with_people = stage.has_input(PEOPLE);
        let result = stage.for_each_frame(|ctx, joined| {
            let frame: Frame = joined.get(FRAMES)?;
            let meshes: Option<Meshes> = if joined.has(MESHES) {
                Some(joined.get(MESHES)?)
            } else {
                None
            };
            let people: Option<People> = if joined.has(PEOPLE) {
                Some(joined.get(PEOPLE)?)
            } else {
                None
            };
            let mut scene = SceneFile {
                format: SCENE_FILE_FORMAT.into(),
                stream_id: joined.key.stream_id,
                frame_index: joined.key.frame_index,
                source: frame.name.to_string(),
                time_s: Some(frame.info.time_ns as f64 * 1e-9),
                camera: frame.info.camera,
                coordinate_frame: MESH_COORDINATE_FRAME.into(),
                body_coordinate_frame: None,
                keypoint_names: Vec::new(),
                people: Vec::new(),
                scene_file: None,
                overlay_file: None,
                contacts: None,
            };
            if joined.has(CONTACTS) {
                let contacts: Contacts = joined.get(CONTACTS)?;
                scene.contacts = Some(contact_entries(&contacts));
            }
            if with_people {
                let records = people.as_ref().map_or(&[][..], |p| p.persons);
                let logged = records
                    .iter()
                    .enumerate()
                    .map(|(i, r)| LoggedPerson {
                        record: *r,
                        bones: people_bones(&people, i),
                        color: meshes.as_ref().and_then(|m| {
                            m.iter()
                                .find(|m| m.record.person_id == r.person_id)
                                .map(|m| m.record.color)
                        }),
                    })
                    .collect();
                streams
                    .entry(joined.key.stream_id)
                    .or_default()
                    .frames
                    .push(LoggedFrame {
                        frame_index: joined.key.frame_index,
                        time_s: frame.info.time_ns as f64 * 1e-9,
                        people: logged,
                    });
            }
            let mut file_meshes = Vec::new();
            for m in meshes.iter().flat_map(|m| m.iter()) {
                let record = people.as_ref().and_then(|p| {
                    p.persons
                        .iter()
                        .position(|r| r.person_id == m.record.person_id)
                        .map(|i| (&p.persons[i], p.bone_rotations_of(i)))
                });
                let body = record.map(|(r, bones)| {
                    let keypoints = keypointer.keypoints_of(r, bones).unwrap_or_else(|e| {
                        eprintln!("warning: frame {}: {e}", joined.key.frame_index);
                        Vec::new()
                    });
                    BodyEntry::new(r, bones, keypoints, &frame.info.camera)
                });
                if body.is_some() {
                    scene.body_coordinate_frame = Some(BODY_COORDINATE_FRAME.into());
                }
                if body
                    .as_ref()
                    .is_some_and(|b| !b.keypoints_3d_opencv_m.is_empty())
                {
                    scene.keypoint_names = keypointer.keypoint_names();
                }
                scene.people.push(PersonEntry {
                    person_id: m.record.person_id,
                    mesh_kind: mesh_kind_name(m.record.kind).into(),
                    vertices: m.positions.len(),
                    triangles: m.triangles.len(),
                    body,
                    files: Vec::new(),
                });
                file_meshes.push((m.record.person_id, m.record.kind, to_file_mesh(&m)));
            }
            let dir = root.join(frame_dir_name(joined.key));
            if config.overlay {
                let camera_meshes: Vec<TriMesh> = meshes
                    .iter()
                    .flat_map(|m| m.iter())
                    .map(|m| {
                        let colors = m
                            .vertex_colors
                            .map(<[_]>::to_vec)
                            .unwrap_or_else(|| vec![m.record.color; m.positions.len()]);
                        TriMesh::new(m.positions.to_vec(), m.triangles.to_vec()).with_colors(colors)
                    })
                    .collect();
                match render_overlay(&frame.info.camera, frame.pixels, &camera_meshes) {
                    Ok(png) => {
                        std::fs::create_dir_all(&dir)?;
                        write_bytes_atomically(dir.join("overlay.png"), &png)?;
                        scene.overlay_file = Some("overlay.png".into());
                    }
                    Err(e) => {
                        eprintln!("warning: frame {}: no overlay: {e}", joined.key.frame_index)
                    }
                }
            }
            let scene = write_frame(&dir, &config, scene, &file_meshes)?;
            if scene.people.is_empty() {
                eprintln!(
                    "warning: frame {}: no people; wrote an empty scene",
                    joined.key.frame_index
                );
            }
            if ctx.recorder.enabled() {
                let summary = format!(
                    "frame {}: {} people -> {}",
                    joined.key.frame_index,
                    scene.people.len(),
                    dir.display()
                );
                let logged = meshes.map(|m| m.to_buf()).unwrap_or_default();
                ctx.recorder.log_frame(joined.key, move |rec| {
                    rec.log_static("world", &rerun::ViewCoordinates::RDF()).ok();
                    for m in logged.view().iter() {
                        let (id, color) = (m.record.person_id, m.record.color);
                        // bodies under `mesh`, clothed surfaces beside them under `clothed`
                        let entity = match mesh_kind_name(m.record.kind) {
                            "body" => "mesh",
                            other => other,
                        };
                        let mut mesh = rerun::Mesh3D::new(m.positions.iter().copied())
                            .with_triangle_indices(m.triangles.iter().copied());
                        mesh = match m.vertex_colors {
                            Some(c) => mesh.with_vertex_colors(c.iter().map(|c| {
                                rerun::Rgba32::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])
                            })),
                            None => mesh.with_albedo_factor(rerun::Rgba32::from_unmultiplied_rgba(
                                color[0], color[1], color[2], color[3],
                            )),
                        };
                        rec.log(format!("world/people/{id}/{entity}"), &mesh).ok();
                    }
                    rec.log("export/log", &rerun::TextLog::new(summary)).ok();
                });
            }
            Ok(())
        });
        // Also after a stop: the frames exported so far.
        if !with_people {
            if config.tracks || config.animation {
                eprintln!("info: the graph connects no People to export, so no tracks.json or animation.glb is written");
            }
        } else {
            for (&stream_id, log) in &streams {
                write_stream_files(&root, &config, &keypointer, stream_id, log)?;
            }
        }
        result
    })
}

/// Writes one stream's `tracks.json` and animated glTF (as `config` asks) into `root`.
fn write_stream_files(
    root: &Path,
    config: &ExportConfig,
    keypointer: &Keypointer,
    stream_id: u32,
    log: &StreamLog,
) -> anyhow::Result<()> {
    if !(config.tracks || config.animation) {
        return Ok(());
    }
    let started = Instant::now();
    let model = keypointer.model();
    let bone_names = model
        .body_bones()
        .iter()
        .map(|&b| model.bone_names()[b].clone())
        .collect();
    let tracks = log.tracks_file(stream_id, bone_names, model.phenotype_names().to_vec());
    std::fs::create_dir_all(root)?;
    if config.tracks {
        let path = root.join(stream_file_name(stream_id, "tracks.json"));
        write_bytes_atomically(&path, &serde_json::to_vec_pretty(&tracks)?)?;
        eprintln!(
            "info: stream {stream_id}: {} tracks over {} frames -> {} ({} ms)",
            tracks.tracks.len(),
            tracks.frames.len(),
            path.display(),
            started.elapsed().as_millis()
        );
    }
    if config.animation {
        let started = Instant::now();
        let path = root.join(stream_file_name(stream_id, "animation.glb"));
        let (glb, skipped) = animation_glb(&tracks, keypointer, &log.colors());
        for (id, why) in &skipped {
            eprintln!("warning: stream {stream_id}: track {id} is not in the animation: {why}");
        }
        if tracks.tracks.len() > skipped.len() {
            write_bytes_atomically(&path, &glb)?;
            eprintln!(
                "info: stream {stream_id}: {} animated tracks -> {} ({:.1} MB, {} ms)",
                tracks.tracks.len() - skipped.len(),
                path.display(),
                glb.len() as f64 / 1e6,
                started.elapsed().as_millis()
            );
        } else {
            eprintln!("info: stream {stream_id}: no track to animate; no animation.glb written");
        }
    }
    Ok(())
}

/// The bone rotations of person `i` of a People message.
fn people_bones(people: &Option<People>, i: usize) -> Vec<[f32; 3]> {
    people
        .as_ref()
        .map(|p| p.bone_rotations_of(i).to_vec())
        .unwrap_or_default()
}
