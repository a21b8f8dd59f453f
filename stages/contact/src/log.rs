//! What the stage logs to Rerun per frame: each pair's signature as an image
//! (`contact/signature/<a>_<b>`, 75 x 75 scaled up, rows = regions of a), a text summary, and every
//! person's body in `world/contact/person_<id>` with vertex colours by contact probability (grey 0,
//! red 1: the largest segmentation probability of the vertex's region over the person's pairs).

use troupe_graph::recording::rerun;

use troupe_schemas::REGION_COUNT;

use crate::{PairContact, PersonInput};

/// Pixels per signature entry in the logged image.
pub const SIGNATURE_SCALE: usize = 4;

/// A heat colour for `p` in [0, 1]: black, red, yellow, white.
pub fn heat(p: f32) -> [u8; 3] {
    let p = p.clamp(0.0, 1.0) * 3.0;
    let c = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    [c(p), c(p - 1.0), c(p - 2.0)]
}

/// The signature as an RGB image, `75 * scale` a side (row r = region r of a, from the top).
pub fn signature_image(signature: &[f32], scale: usize) -> (Vec<u8>, usize) {
    let side = REGION_COUNT * scale;
    let mut img = vec![0u8; side * side * 3];
    for y in 0..side {
        for x in 0..side {
            let p = signature
                .get((y / scale) * REGION_COUNT + x / scale)
                .copied()
                .unwrap_or(0.0);
            img[(y * side + x) * 3..(y * side + x) * 3 + 3].copy_from_slice(&heat(p));
        }
    }
    (img, side)
}

/// Per-vertex colours of a body by its regions' contact probability.
pub fn contact_colours(
    vertex_regions: &[u16],
    region_probability: &[f32; REGION_COUNT],
) -> Vec<[u8; 4]> {
    vertex_regions
        .iter()
        .map(|&r| {
            let p = region_probability
                .get(r as usize)
                .copied()
                .unwrap_or(0.0)
                .clamp(0.0, 1.0);
            let mix = |a: f32, b: f32| (a + (b - a) * p).round() as u8;
            [mix(190.0, 230.0), mix(190.0, 20.0), mix(190.0, 20.0), 255]
        })
        .collect()
}

/// Each person's largest segmentation probability per region over all pairs.
pub fn person_region_probability(person_id: u32, pairs: &[PairContact]) -> [f32; REGION_COUNT] {
    let mut out = [0.0f32; REGION_COUNT];
    for p in pairs {
        let seg = if p.person_a == person_id {
            &p.segmentation_a
        } else if p.person_b == person_id {
            &p.segmentation_b
        } else {
            continue;
        };
        for r in 0..REGION_COUNT {
            out[r] = out[r].max(seg[r]);
        }
    }
    out
}

struct LoggedBody {
    id: u32,
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    colours: Vec<[u8; 4]>,
}

/// An owned copy of what one frame logs (logging runs on the recorder's thread).
pub struct Logged {
    signatures: Vec<(u32, u32, Vec<u8>, usize)>,
    bodies: Vec<LoggedBody>,
    text: String,
}

impl Logged {
    pub fn new(
        people: &[PersonInput],
        pairs: &[PairContact],
        threshold: f32,
        text: String,
    ) -> Self {
        let signatures = pairs
            .iter()
            .map(|p| {
                let (img, side) = signature_image(&p.signature, SIGNATURE_SCALE);
                (p.person_a, p.person_b, img, side)
            })
            .collect();
        let bodies = people
            .iter()
            .map(|person| {
                let probability = person_region_probability(person.person_id, pairs);
                LoggedBody {
                    id: person.person_id,
                    positions: person.positions.to_vec(),
                    triangles: person.triangles.to_vec(),
                    colours: contact_colours(person.vertex_regions, &probability),
                }
            })
            .collect();
        let mut text = text;
        for p in pairs {
            text.push_str(&format!(
                "\npair {}-{}: p = {:.2}, {} region pairs >= {threshold}",
                p.person_a,
                p.person_b,
                p.probability,
                p.region_pairs(threshold).len()
            ));
        }
        Self {
            signatures,
            bodies,
            text,
        }
    }

    /// Logs to `rec` (errors of single entries are ignored: logging never stops the stage).
    pub fn log(self, rec: &rerun::RecordingStream) {
        for (a, b, img, side) in self.signatures {
            rec.log(
                format!("contact/signature/{a}_{b}"),
                &rerun::Image::from_rgb24(img, [side as u32, side as u32]),
            )
            .ok();
        }
        for body in self.bodies {
            rec.log(
                format!("world/contact/person_{}", body.id),
                &rerun::Mesh3D::new(body.positions)
                    .with_triangle_indices(
                        body.triangles.into_iter().map(rerun::TriangleIndices::from),
                    )
                    .with_vertex_colors(
                        body.colours
                            .iter()
                            .map(|c| rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])),
                    ),
            )
            .ok();
        }
        rec.log("contact/log", &rerun::TextLog::new(self.text)).ok();
    }
}
