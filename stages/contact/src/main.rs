//! `troupe-contact`: per frame and per pair of people, a contact probability, two 75-region
//! segmentations and a 75x75 signature from the initial bodies' proximity and the part masks'
//! adjacency; sends `Contacts`, optionally writes them as JSON, and logs them to Rerun.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use troupe_contact::learned::{LearnedEstimator, PersonView};
use troupe_contact::{
    contacts_message, log, person_inputs, ContactConfig, ContactEstimator, ContactMethod,
    FrameJson, PairContact,
};
use troupe_graph::stage;
use troupe_schemas::{
    ContactsSchema, Frame, FrameSchema, Meshes, MeshesSchema, People, PeopleSchema,
};

// FRAMES: read by the learned estimator only.
troupe_graph::stage_spec! {
    SPEC: "contact", "per pair of people: contact probability, 75-region segmentations and 75x75 signature (non-learned baseline: 3D proximity of the initial bodies + 2D part-mask adjacency)";
    inputs: FRAMES: FrameSchema = optional("frames"), PEOPLE: PeopleSchema = required("people"), MESHES: MeshesSchema = required("meshes");
    outputs: CONTACTS: ContactsSchema = "contacts";
    paths: "model";
}

/// Writes `value` to `path` through a temporary file and a rename.
fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let dir = path.parent().context("JSON path without a folder")?;
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(&tmp, text).with_context(|| format!("write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("rename to {}", path.display()))?;
    Ok(())
}

/// The learned estimator on every pair of `people` in `frame`.
fn learned_pairs(
    net: &mut LearnedEstimator,
    frame: &Frame,
    people: &People,
) -> anyhow::Result<Vec<PairContact>> {
    let (w, h) = (frame.info.width as usize, frame.info.height as usize);
    anyhow::ensure!(
        people.info.keypoint_2d_count == 17,
        "the learned estimator needs the 17 COCO keypoints per person, People has {}",
        people.info.keypoint_2d_count
    );
    anyhow::ensure!(
        people.info.mask_width as usize == w && people.info.mask_height as usize == h,
        "part masks of {}x{} for a {w}x{h} frame: the learned estimator needs frame-sized part masks",
        people.info.mask_width,
        people.info.mask_height
    );
    let views: Vec<(u32, PersonView)> = people
        .persons
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let keypoints: &[[f32; 3]; 17] = people
                .keypoints_2d_of(i)
                .try_into()
                .context("17 keypoints")?;
            let part_mask = people
                .part_masks
                .get(i * w * h..(i + 1) * w * h)
                .context("People without part masks: the learned estimator needs them")?;
            Ok((
                p.person_id,
                PersonView {
                    bbox: p.bbox,
                    part_mask,
                    keypoints,
                },
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    Ok(net.estimate_all(frame.pixels, w, h, &views)?)
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: ContactConfig| {
        let estimator = ContactEstimator::new(config.clone())?;
        let mut learned = match config.method {
            ContactMethod::Proximity => None,
            ContactMethod::Learned => {
                anyhow::ensure!(
                    stage.has_input(FRAMES),
                    "method = \"learned\" reads the image: connect the `frames` input (`inputs.frames = \"source.frames\"` in its [[stage]] table)"
                );
                Some(LearnedEstimator::load(&config.model, config.threads)?)
            }
        };
        let json_dir = stage.ctx.out_dir.join("contacts");
        stage.for_each_frame(|ctx, joined| {
            let people: People = joined.get(PEOPLE)?;
            let meshes: Meshes = joined.get(MESHES)?;
            let start = Instant::now();
            let (inputs, missing) = person_inputs(&people, &meshes);
            for id in &missing {
                eprintln!(
                    "warning: frame {}: person {id} has no labelled mesh; left out of the contacts",
                    joined.key.frame_index
                );
            }
            let size = (
                people.info.mask_width as usize,
                people.info.mask_height as usize,
            );
            let pairs = match learned.as_mut() {
                None => estimator
                    .estimate_all(&inputs, size)
                    .map_err(anyhow::Error::from),
                Some(net) => {
                    let frame: Frame = joined.get(FRAMES)?;
                    learned_pairs(net, &frame, &people)
                }
            }
            .with_context(|| format!("frame {}", joined.key.frame_index))?;
            let ms = start.elapsed().as_secs_f64() * 1e3;
            let touching = pairs
                .iter()
                .filter(|p| p.probability >= config.threshold)
                .count();
            let summary = format!(
                "frame {}: {} people, {} pairs, {} in contact, {:.1} ms",
                joined.key.frame_index,
                inputs.len(),
                pairs.len(),
                touching,
                ms
            );
            eprintln!("info: {summary}");
            let buf = contacts_message(&pairs);
            ctx.send(CONTACTS, joined.key, joined.timestamp_ns(), &buf.view())?;
            if config.write_json {
                let name = if joined.key.stream_id == 0 {
                    format!("frame_{:06}.json", joined.key.frame_index)
                } else {
                    format!(
                        "stream{}_frame_{:06}.json",
                        joined.key.stream_id, joined.key.frame_index
                    )
                };
                let path = json_dir.join(name);
                write_json(
                    &path,
                    &FrameJson::new(joined.key.frame_index, config.threshold, &pairs),
                )?;
            }
            if ctx.recorder.enabled() {
                let logged = log::Logged::new(&inputs, &pairs, config.threshold, summary);
                ctx.recorder
                    .log_frame(joined.key, move |rec| logged.log(rec));
            }
            Ok(())
        })
    })
}
