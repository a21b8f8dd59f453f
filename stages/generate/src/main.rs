//! `troupe-generate`: per frame, one complete clothed mesh per person (the refined body displaced
//! to the person's silhouette, coloured from the image; `troupe_generate`), sent as `Meshes` of kind
//! Clothed with the body's region labels.

use std::process::ExitCode;
use std::time::Instant;

use troupe_generate::{Clothed, GenerateConfig, Generator, Image, PersonInput, TrackClothing};
use troupe_graph::recording::rerun;
use troupe_graph::stage;
use troupe_schemas::{
    Frame, FrameSchema, MeshKind, Meshes, MeshesBuf, MeshesSchema, People, PeopleSchema,
};

troupe_graph::stage_spec! {
    SPEC: "generate", "a complete clothed mesh per person: the refined body displaced to the person's silhouette, coloured from the image";
    inputs: FRAMES: FrameSchema = required("frames"), PEOPLE: PeopleSchema = required("people"), BODIES: MeshesSchema = required("meshes");
    outputs: MESHES: MeshesSchema = "meshes";
    paths: "body_model", "prior_model";
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: GenerateConfig| {
        let mut tracks = TrackClothing::new(config.canonical_frames);
        let generator = Generator::load(config, &stage::files_root())?;
        stage.for_each_frame(|ctx, joined| {
            let stream = joined.key.stream_id;
            let start = Instant::now();
            let frame: Frame = joined.get(FRAMES)?;
            let people: People = joined.get(PEOPLE)?;
            let bodies: Meshes = joined.get(BODIES)?;
            let camera = people.info.camera;
            let mask_len = people.info.mask_width as usize * people.info.mask_height as usize;
            let masks_fit = people.info.mask_width == camera.width
                && people.info.mask_height == camera.height
                && people.masks.len() == mask_len * people.persons.len();
            let views: Vec<_> = bodies
                .iter()
                .filter(|m| m.record.kind == MeshKind::Body as u32)
                .collect();
            let inputs: Vec<PersonInput> = views
                .iter()
                .map(|m| {
                    let id = m.record.person_id;
                    let k = people.persons.iter().position(|p| p.person_id == id);
                    let mask = k
                        .filter(|_| masks_fit && mask_len > 0)
                        .map(|k| &people.masks[k * mask_len..(k + 1) * mask_len]);
                    PersonInput {
                        person_id: id,
                        vertices: m.positions,
                        mask,
                        color: m.record.color,
                        canonical: tracks.canonical(stream, id),
                    }
                })
                .collect();
            let image = Image {
                width: frame.info.width,
                height: frame.info.height,
                rgb: frame.pixels,
            };
            let clothed = generator.generate(&camera, Some(image), &inputs)?;
            drop(inputs);
            for c in &clothed {
                tracks.add(stream, c);
            }
            let mut out = MeshesBuf::default();
            for (c, m) in clothed.iter().zip(&views) {
                out.push(
                    c.person_id,
                    MeshKind::Clothed,
                    m.record.color,
                    &c.positions,
                    m.triangles,
                    m.vertex_labels,
                    Some(&c.colors),
                );
            }
            ctx.send(MESHES, joined.key, joined.timestamp_ns(), &out.view())?;
            let text = summary(
                joined.key.frame_index,
                &clothed,
                start.elapsed().as_secs_f64(),
            );
            eprintln!("{text}");
            if ctx.recorder.enabled() {
                ctx.recorder.log_frame(joined.key, move |rec| {
                    rec.log("generate/log", &rerun::TextLog::new(text)).ok();
                });
            }
            Ok(())
        })
    })
}

/// One line per frame, and a warning line per person of whom nothing is seen.
fn summary(frame: u64, clothed: &[Clothed], seconds: f64) -> String {
    let mut text = format!(
        "info: frame {frame}: {} clothed meshes in {:.0} ms",
        clothed.len(),
        seconds * 1e3
    );
    for c in clothed {
        let n = c.displacement.len().max(1) as f32;
        let mean = c.displacement.iter().sum::<f32>() / n;
        let max = c.displacement.iter().cloned().fold(0.0, f32::max);
        text += &format!(
            "; person {}: {} outline targets, displacement mean {:.1} cm max {:.1} cm, {:.0} % coloured from the image, {} vertices lowered out of others",
            c.person_id,
            c.targets,
            mean * 100.0,
            max * 100.0,
            c.seen_share * 100.0,
            c.depenetrated
        );
    }
    for c in clothed {
        if let Some(w) = &c.warning {
            text += &format!("\nwarning: frame {frame}: {w}");
        }
    }
    text
}
