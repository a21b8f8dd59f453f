//! What the stage logs to Rerun per frame: the image with boxes, 2D keypoints and skeleton lines per
//! person, masks and part masks as segmentation images, keypoint heatmaps, BlazePose's 3D landmarks,
//! and the posed bodies in `world/` (the camera frame, seen through the source's `world/camera`).

use troupe_graph::recording::{
    log_person_2d, log_person_masks, person_label_images, rerun, Person2d,
};
use troupe_nn::perception::COCO_SKELETON;
use troupe_schemas::MeshesBuf;

use crate::{person_color, FrameResult};

/// BlazePose landmark pairs drawn in 3D (shoulders, arms, torso, legs, feet).
const BLAZEPOSE_SKELETON: [(usize, usize); 18] = [
    (11, 12),
    (11, 13),
    (13, 15),
    (12, 14),
    (14, 16),
    (11, 23),
    (12, 24),
    (23, 24),
    (23, 25),
    (25, 27),
    (24, 26),
    (26, 28),
    (27, 29),
    (29, 31),
    (27, 31),
    (28, 30),
    (30, 32),
    (28, 32),
];

struct LoggedPerson {
    id: u32,
    color: [u8; 4],
    bbox: [f32; 4],
    keypoints: [[f32; 3]; 17],
    projected: [[f32; 2]; 17],
    landmarks_3d: Vec<[f32; 3]>,
    heatmap: Vec<u8>,
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
}

/// An owned copy of what one frame logs (the logging runs on the recorder's thread).
pub struct Logged {
    width: u32,
    height: u32,
    min_score: f32,
    heatmap_size: u32,
    mask_ids: Vec<u8>,
    part_ids: Vec<u8>,
    persons: Vec<LoggedPerson>,
    text: String,
}

impl Logged {
    pub fn new(result: &FrameResult, _pixels: &[u8], meshes: &MeshesBuf) -> Self {
        let (mask_ids, part_ids) = person_label_images(
            result.width * result.height,
            result
                .persons
                .iter()
                .map(|p| (&p.mask[..], &p.part_mask[..])),
        );
        let hs = result.heatmap_size;
        let persons = result
            .persons
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut heatmap = vec![0u8; hs * hs];
                for k in 0..17 {
                    for (h, &v) in heatmap
                        .iter_mut()
                        .zip(&p.heatmaps[k * hs * hs..(k + 1) * hs * hs])
                    {
                        *h = (*h).max((v * 255.0) as u8);
                    }
                }
                let m = &meshes.meshes[i];
                let tris = &meshes.triangles
                    [m.triangle_start as usize..(m.triangle_start + m.triangle_count) as usize];
                // BlazePose's landmarks are hip-centred: draw them at the fitted body's root
                let root = p.fit.root;
                LoggedPerson {
                    id: p.person_id,
                    color: person_color(p.person_id as usize),
                    bbox: [p.bbox.x0, p.bbox.y0, p.bbox.x1, p.bbox.y1],
                    keypoints: p.keypoints_2d,
                    projected: p.fit.projected.map(|q| [q[0] as f32, q[1] as f32]),
                    landmarks_3d: p
                        .landmarks_3d
                        .iter()
                        .map(|l| {
                            [
                                l[0] + root[0] as f32,
                                l[1] + root[1] as f32,
                                l[2] + root[2] as f32,
                            ]
                        })
                        .collect(),
                    heatmap,
                    positions: p.mesh_vertices.clone(),
                    triangles: tris.to_vec(),
                }
            })
            .collect();
        let t = &result.timings;
        let mut text = format!(
            "{} people; {:.0} ms (MoveNet {:.0}, BlazePose {:.0}, masks {:.0}, fitting {:.0}, rendering {:.0})",
            result.persons.len(),
            t.total_ms,
            t.movenet_ms,
            t.blazepose_ms,
            t.masks_ms,
            t.fitting_ms,
            t.rendering_ms
        );
        for w in &result.warnings {
            text.push_str("\nwarning: ");
            text.push_str(w);
        }
        Self {
            width: result.width as u32,
            height: result.height as u32,
            min_score: 0.3,
            heatmap_size: hs as u32,
            mask_ids,
            part_ids,
            persons,
            text,
        }
    }

    /// Logs to `rec` (errors of single entries are ignored: logging never stops the stage).
    pub fn log(self, rec: &rerun::RecordingStream) {
        let image = "world/camera/image";
        log_person_masks(rec, [self.width, self.height], self.mask_ids, self.part_ids);
        for p in self.persons {
            let base = format!("{image}/people/{}", p.id);
            let person = Person2d {
                bbox: p.bbox,
                label: format!("person {}", p.id),
                keypoints: &p.keypoints,
                skeleton: &COCO_SKELETON,
                min_score: self.min_score,
                color: p.color,
            };
            log_person_2d(rec, &base, &person);
            rec.log(
                format!("{base}/fitted_keypoints"),
                &rerun::Points2D::new(p.projected.to_vec())
                    .with_colors([rerun::Color::from_rgb(255, 255, 255)])
                    .with_radii([2.0]),
            )
            .ok();
            rec.log(
                format!("preprocess/heatmaps/{}", p.id),
                &rerun::Image::from_l8(p.heatmap, [self.heatmap_size, self.heatmap_size]),
            )
            .ok();
            let [r, g, b, a] = p.color;
            let c = rerun::Color::from_unmultiplied_rgba(r, g, b, a);
            let lines: Vec<Vec<[f32; 3]>> = BLAZEPOSE_SKELETON
                .iter()
                .map(|&(a, b)| vec![p.landmarks_3d[a], p.landmarks_3d[b]])
                .collect();
            rec.log(
                format!("world/people/{}/landmarks_3d", p.id),
                &rerun::Points3D::new(p.landmarks_3d)
                    .with_colors([c])
                    .with_radii([0.02]),
            )
            .ok();
            rec.log(
                format!("world/people/{}/landmarks_3d/skeleton", p.id),
                &rerun::LineStrips3D::new(lines).with_colors([c]),
            )
            .ok();
            rec.log(
                format!("world/people/{}/initial_body", p.id),
                &rerun::Mesh3D::new(p.positions)
                    .with_triangle_indices(p.triangles)
                    .with_albedo_factor(rerun::Rgba32::from_unmultiplied_rgba(
                        p.color[0], p.color[1], p.color[2], 160,
                    )),
            )
            .ok();
        }
        rec.log("preprocess/log", &rerun::TextLog::new(self.text))
            .ok();
    }
}
