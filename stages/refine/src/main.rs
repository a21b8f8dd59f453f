//! `troupe-refine`: per frame, the groups of people predicted to touch refined by the paper's
//! L_opt (contact, penetration, pose prior, regularisation); sends refined `People` and posed
//! body `Meshes` and logs the loss terms per iteration and the bodies before and after to Rerun.

use std::process::ExitCode;

use troupe_graph::stage;
use troupe_refine::{log, RefineConfig, Refiner};
use troupe_schemas::{Contacts, ContactsSchema, Meshes, MeshesSchema, People, PeopleSchema};

troupe_graph::stage_spec! {
    SPEC: "refine", "contact- and penetration-aware refinement of the people predicted to touch (L_opt over pose, shape, translation)";
    inputs: PEOPLE_IN: PeopleSchema = required("people"), CONTACTS: ContactsSchema = required("contacts");
    outputs: PEOPLE_OUT: PeopleSchema = "people", MESHES: MeshesSchema = "meshes";
    paths: "body_model", "translation_body_model", "prior";
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: RefineConfig| {
        let root = stage::files_root();
        let mut notes = Vec::new();
        let refiner = Refiner::load(config, &root, &mut notes)?;
        for note in &notes {
            eprintln!("warning: {note}");
        }
        stage.for_each_frame(|ctx, joined| {
            let people: People = joined.get(PEOPLE_IN)?;
            let contacts: Contacts = joined.get(CONTACTS)?;
            let out = refiner.refine(&people, &contacts)?;
            let text = troupe_refine::summary(joined.key.frame_index, &people, &out);
            eprintln!("{text}");
            let mut refined = people;
            refined.persons = &out.persons;
            refined.bone_rotations = &out.bone_rotations;
            let ts = joined.timestamp_ns();
            ctx.send(PEOPLE_OUT, joined.key, ts, &refined)?;
            let meshes = refiner.meshes(&out.persons, &out.vertices_after);
            let view: Meshes = meshes.view();
            ctx.send(MESHES, joined.key, ts, &view)?;
            if ctx.recorder.enabled() {
                let logged =
                    log::Logged::new(&out, &refiner.config.weights, refiner.model.faces(), text);
                ctx.recorder
                    .log_frame(joined.key, move |rec| logged.log(rec));
            }
            Ok(())
        })
    })
}
