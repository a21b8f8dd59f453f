//! `troupe-preprocess`: per frame, people (boxes, keypoints, masks, part masks, heatmaps, crops) and
//! their initial bodies; sends `People` and `Meshes` (kind Body) and logs everything to Rerun.

use std::process::ExitCode;

use troupe_graph::stage;
use troupe_preprocess::{log, PreprocessConfig, Preprocessor};
use troupe_schemas::{Frame, FrameSchema, Meshes, MeshesSchema, PeopleSchema};

troupe_graph::stage_spec! {
    SPEC: "preprocess", "people, 2D/3D keypoints, masks, part masks, heatmaps, crops and initial bodies (IK + 2D fit) per frame";
    inputs: FRAMES: FrameSchema = required("frames");
    outputs: PEOPLE: PeopleSchema = "people", MESHES: MeshesSchema = "meshes";
    paths: "movenet", "blazepose", "selfie", "fit_body", "mesh_body", "pose_prior";
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: PreprocessConfig| {
        let root = stage::files_root();
        let mut pre = Preprocessor::load(config, &root)?;
        let bone_count = pre.fit_body.body_bones().len();
        stage.for_each_frame(|ctx, joined| {
            let frame: Frame = joined.get(FRAMES)?;
            let (w, h) = (frame.info.width as usize, frame.info.height as usize);
            let position = troupe_preprocess::StreamPosition {
                stream_id: joined.key.stream_id,
                frame_index: joined.key.frame_index,
                time_s: frame.info.time_ns as f64 * 1e-9,
            };
            let result =
                pre.process_in_stream(Some(position), frame.pixels, w, h, frame.info.camera)?;
            for warning in &result.warnings {
                eprintln!("warning: frame {}: {warning}", joined.key.frame_index);
            }
            let t = &result.timings;
            eprintln!(
                "info: frame {}: {} people in {:.0} ms ({} {:.0}, BlazePose {:.0}, masks {:.0}, fitting {:.0}, rendering {:.0}, heatmaps {:.0})",
                joined.key.frame_index, result.persons.len(), t.total_ms,
                if t.followed { "followed, no MoveNet" } else { "MoveNet" }, t.movenet_ms,
                t.blazepose_ms, t.masks_ms, t.fitting_ms, t.rendering_ms, t.heatmaps_ms
            );
            let people = result.people(bone_count);
            let ts = joined.timestamp_ns();
            ctx.send(PEOPLE, joined.key, ts, &people.view())?;
            let meshes = result.meshes(&pre.mesh_body);
            let view: Meshes = meshes.view();
            ctx.send(MESHES, joined.key, ts, &view)?;
            if ctx.recorder.enabled() {
                let logged = log::Logged::new(&result, frame.pixels, &meshes);
                ctx.recorder.log_frame(joined.key, move |rec| logged.log(rec));
            }
            Ok(())
        })
    })
}
