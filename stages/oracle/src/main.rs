//! `troupe-oracle`: per frame of a `troupe synth` scene, the ground truth as `People`, `Meshes` and
//! `Contacts` (in place of `preprocess`), optionally with the bodies disturbed by noise; logs the
//! masks, boxes, keypoints, depth, the meshes with their contact regions coloured and the contacts.

use std::process::ExitCode;

use troupe_graph::recording::{
    log_person_2d, log_person_masks, person_label_images, rerun, Person2d,
};
use troupe_graph::stage;
use troupe_nn::perception::COCO_SKELETON;
use troupe_oracle::{Oracle, OracleConfig, OracleFrame};
use troupe_schemas::{
    person_color, ContactsSchema, Frame, FrameSchema, Meshes, MeshesSchema, PeopleSchema,
};

troupe_graph::stage_spec! {
    SPEC: "oracle", "ground truth of troupe synth scenes (people, body or clothed meshes, contacts) in place of preprocess, optionally with noisy bodies";
    inputs: FRAMES: FrameSchema = required("frames");
    outputs: PEOPLE: PeopleSchema = "people", MESHES: MeshesSchema = "meshes", CONTACTS: ContactsSchema = "contacts";
    paths: "body_model";
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: OracleConfig| {
        let root = stage::files_root();
        let oracle = Oracle::load(config, &root)?;
        stage.for_each_frame(|ctx, joined| {
            let frame: Frame = joined.get(FRAMES)?;
            let (w, h) = (frame.info.width as usize, frame.info.height as usize);
            let result = oracle.process(frame.name, frame.pixels, w, h)?;
            let ts = joined.timestamp_ns();
            ctx.send(PEOPLE, joined.key, ts, &result.people().view())?;
            let meshes = result.meshes(oracle.config.mesh);
            let view: Meshes = meshes.view();
            ctx.send(MESHES, joined.key, ts, &view)?;
            let contacts = result.contacts();
            ctx.send(CONTACTS, joined.key, ts, &contacts.view())?;
            let pairs = &contacts.pairs;
            let touching = pairs.iter().filter(|p| p.probability > 0.5).count();
            eprintln!(
                "info: frame {}: {} ({} people, {} of {} pairs in contact)",
                joined.key.frame_index,
                result.truth.dir.display(),
                result.persons.len(),
                touching,
                pairs.len()
            );
            if ctx.recorder.enabled() {
                let logged = Logged::new(&result);
                ctx.recorder
                    .log_frame(joined.key, move |rec| logged.log(rec));
            }
            Ok(())
        })
    })
}

struct LoggedPerson {
    bbox: [f32; 4],
    keypoints: [[f32; 3]; 17],
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    colours: Vec<[u8; 4]>,
}

/// An owned copy of what one frame logs.
struct Logged {
    width: u32,
    height: u32,
    mask_ids: Vec<u8>,
    part_ids: Vec<u8>,
    depth_mm: Option<Vec<u16>>,
    persons: Vec<LoggedPerson>,
    text: String,
}

impl Logged {
    fn new(r: &OracleFrame) -> Self {
        // a person's part mask is non-zero only inside their mask
        let (mask_ids, part_ids) = person_label_images(
            r.width * r.height,
            r.persons.iter().map(|p| (&p.mask[..], &p.part_mask[..])),
        );
        let names = &r.truth.region_names;
        let name = |x: u16| names.get(x as usize).cloned().unwrap_or(x.to_string());
        let mut text = format!(
            "{} ({}, {} people)",
            r.truth.dir.display(),
            r.truth.category,
            r.persons.len()
        );
        for c in &r.contacts {
            let regions: Vec<String> = c
                .regions
                .iter()
                .map(|&[a, b]| format!("{}-{}", name(a), name(b)))
                .collect();
            text += &format!(
                "\ncontact {} - {}: {}",
                c.people[0],
                c.people[1],
                regions.join(", ")
            );
        }
        let persons = r
            .persons
            .iter()
            .enumerate()
            .map(|(i, p)| LoggedPerson {
                bbox: p.bbox,
                keypoints: p.keypoints_2d,
                positions: p.mesh.positions.clone(),
                triangles: p.mesh.triangles.clone(),
                colours: r.contact_colours(i),
            })
            .collect();
        Self {
            width: r.width as u32,
            height: r.height as u32,
            mask_ids,
            part_ids,
            depth_mm: r.depth_mm.clone(),
            persons,
            text,
        }
    }

    /// Logs to `rec` (errors of single entries are ignored: logging never stops the stage).
    fn log(self, rec: &rerun::RecordingStream) {
        rec.log_static("world", &rerun::ViewCoordinates::RDF()).ok();
        let image = "world/camera/image";
        let size = [self.width, self.height];
        log_person_masks(rec, size, self.mask_ids, self.part_ids);
        if let Some(depth) = self.depth_mm {
            let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
            rec.log(
                "world/camera/depth",
                &rerun::DepthImage::from_gray16(bytes, size).with_meter(1000.0),
            )
            .ok();
        }
        for (i, p) in self.persons.into_iter().enumerate() {
            let base = format!("{image}/people/{i}");
            let person = Person2d {
                bbox: p.bbox,
                label: format!("person {i} (truth)"),
                keypoints: &p.keypoints,
                skeleton: &COCO_SKELETON,
                // the truth's keypoints score 1 in the image, 0 outside it
                min_score: 0.5,
                color: person_color(i),
            };
            log_person_2d(rec, &base, &person);
            let colours: Vec<rerun::Color> = p
                .colours
                .iter()
                .map(|c| rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3]))
                .collect();
            rec.log(
                format!("world/people/{i}/mesh"),
                &rerun::Mesh3D::new(p.positions)
                    .with_triangle_indices(p.triangles)
                    .with_vertex_colors(colours),
            )
            .ok();
        }
        rec.log("oracle/log", &rerun::TextLog::new(self.text)).ok();
    }
}
