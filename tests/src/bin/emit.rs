//! Test stage: sends `count` frames of known content on every connected output.

use std::process::ExitCode;
use std::time::Duration;

use troupe_graph::stage;
use troupe_schemas::{
    ContactsSchema, Frame, FrameKey, FrameSchema, MeshesSchema, PeopleSchema, Scene, SceneSchema,
};
use troupe_tests::*;

troupe_graph::stage_spec! {
    SPEC: "test-emit", "test stage: emits frames of known content on every output";
    inputs: ;
    outputs: FRAMES: FrameSchema = "frames", PEOPLE: PeopleSchema = "people", MESHES: MeshesSchema = "meshes", CONTACTS: ContactsSchema = "contacts", SCENE: SceneSchema = "scene";
    paths: ;
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Config {
    count: u64,
    delay_ms: u64,
    width: u32,
    height: u32,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            count: 20,
            delay_ms: 0,
            width: FRAME_W,
            height: FRAME_H,
        }
    }
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, c: Config| {
        let ctx = &mut stage.ctx;
        write_pid(&ctx.out_dir, &ctx.stage_id)?;
        for i in 0..c.count {
            if ctx.stopping() {
                break;
            }
            let key = FrameKey {
                stream_id: 0,
                frame_index: i,
            };
            let pixels = frame_pixels(i, c.width, c.height);
            let name = frame_name(i);
            let frame = Frame {
                info: frame_info(c.width, c.height),
                pixels: &pixels,
                name: &name,
            };
            if ctx.is_connected(FRAMES) {
                ctx.send(FRAMES, key, i, &frame)?;
            }
            let people = people_for(i);
            let meshes = meshes_for(i);
            if ctx.is_connected(PEOPLE) {
                ctx.send(PEOPLE, key, i, &people.view())?;
            }
            if ctx.is_connected(MESHES) {
                ctx.send(MESHES, key, i, &meshes.view())?;
            }
            if ctx.is_connected(CONTACTS) {
                ctx.send(CONTACTS, key, i, &contacts_for(i).view())?;
            }
            if ctx.is_connected(SCENE) {
                let scene = Scene {
                    info: scene_info(),
                    persons: &people.persons,
                    bone_rotations: &people.bone_rotations,
                    meshes: meshes.view(),
                };
                ctx.send(SCENE, key, i, &scene)?;
            }
            if c.delay_ms > 0 {
                std::thread::sleep(Duration::from_millis(c.delay_ms));
            }
        }
        Ok(())
    })
}
