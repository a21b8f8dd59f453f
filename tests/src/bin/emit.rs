//! Test stage: sends `count` frames of known content on every connected output.

use std::process::ExitCode;
use std::time::Duration;

use troupe_graph::stage::{self, Port, StageSpec};
use troupe_schemas::{Frame, FrameKey, Scene};
use troupe_tests::*;

const SPEC: StageSpec = StageSpec {
    stage: "test-emit",
    about: "test stage: emits frames of known content on every output",
    inputs: &[],
    outputs: &[
        Port::output("frames", "FRAM"),
        Port::output("people", "PEOP"),
        Port::output("meshes", "MESH"),
        Port::output("contacts", "CONT"),
        Port::output("scene", "SCEN"),
    ],
};

#[derive(serde::Deserialize)]
struct Config {
    count: u64,
    delay_ms: u64,
    width: u32,
    height: u32,
}

fn main() -> ExitCode {
    let defaults =
        serde_json::json!({ "count": 20, "delay_ms": 0, "width": FRAME_W, "height": FRAME_H });
    stage::main(&SPEC, defaults, |stage| {
        let ctx = &mut stage.ctx;
        let c: Config = ctx.config()?;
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
            if ctx.is_connected("frames") {
                ctx.send("frames", key, i, &frame)?;
            }
            let people = people_for(i);
            let meshes = meshes_for(i);
            if ctx.is_connected("people") {
                ctx.send("people", key, i, &people.view())?;
            }
            if ctx.is_connected("meshes") {
                ctx.send("meshes", key, i, &meshes.view())?;
            }
            if ctx.is_connected("contacts") {
                ctx.send("contacts", key, i, &contacts_for(i).view())?;
            }
            if ctx.is_connected("scene") {
                let scene = Scene {
                    info: scene_info(),
                    persons: &people.persons,
                    bone_rotations: &people.bones,
                    meshes: meshes.view(),
                };
                ctx.send("scene", key, i, &scene)?;
            }
            if c.delay_ms > 0 {
                std::thread::sleep(Duration::from_millis(c.delay_ms));
            }
        }
        Ok(())
    })
}
