//! Test stage: checks every message against the known content and writes a report at the end.

use std::process::ExitCode;

use troupe_graph::stage;
use troupe_schemas::{ContactsSchema, Frame, FrameSchema, MeshesSchema, PeopleSchema, SceneSchema};
use troupe_tests::*;

troupe_graph::stage_spec! {
    SPEC: "test-check", "test stage: verifies known content and reports what arrived";
    inputs: FRAMES: FrameSchema = required("frames"), PEOPLE: PeopleSchema = optional("people"), MESHES: MeshesSchema = optional("meshes"), CONTACTS: ContactsSchema = optional("contacts"), SCENE: SceneSchema = optional("scene");
    outputs: ;
    paths: ;
}

#[derive(Default, serde::Serialize, serde::Deserialize)]
struct Config {
    delay_ms: u64,
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, Config { delay_ms }| {
        write_pid(&stage.ctx.out_dir, &stage.ctx.stage_id)?;
        let mut report = CheckReport::default();
        stage.for_each_frame(|_ctx, joined| {
            let i = joined.key.frame_index;
            report.frames.push(i);
            let mut note = |schema: &str, r: Result<(), String>| match r {
                Ok(()) => *report.intact.entry(schema.into()).or_default() += 1,
                Err(e) => report.errors.push(e),
            };
            let f: Frame = joined.get(FRAMES)?;
            note("FRAM", check_frame(i, &f));
            if joined.has(PEOPLE) {
                note("PEOP", check_people(i, &joined.get(PEOPLE)?));
            }
            if joined.has(MESHES) {
                note("MESH", check_meshes(i, &joined.get(MESHES)?));
            }
            if joined.has(CONTACTS) {
                note("CONT", check_contacts(i, &joined.get(CONTACTS)?));
            }
            if joined.has(SCENE) {
                note("SCEN", check_scene(i, &joined.get(SCENE)?));
            }
            if delay_ms > 0 {
                std::thread::sleep(std::time::Duration::from_millis(delay_ms));
            }
            Ok(())
        })?;
        let path = report_path(&stage.ctx.out_dir, &stage.ctx.stage_id);
        std::fs::write(&path, serde_json::to_vec_pretty(&report)?)?;
        Ok(())
    })
}
