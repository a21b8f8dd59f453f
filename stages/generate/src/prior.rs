//! The learned displacement prior (issue 14; Tex2Shape's route): a network that looks at one
//! person's square crop (the image, the masks, the refined body's rendered normals and parts) and
//! predicts the outward displacement of every body vertex, including the parts nobody sees. The
//! stage then fits that prior to the silhouette (`d0` of the field in `lib.rs`).
//!
//! [`person_input`] makes the network's input. The training data (`examples/prior_dataset.rs`) and
//! the stage call the same function, so the network sees at run time what it was trained on.
//! [`true_displacement`] is the training target: per body vertex, how far out along its normal the
//! clothed truth is.

use std::path::Path;

use parry3d::math::Vector;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh as ParryMesh;
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions, NO_LABEL};
use troupe_geometry::TriMesh;
use troupe_nn::{LoadError, OnnxModel, RunError, SessionOptions, TensorData, TensorInput};

use crate::{GenerateError, Image};

/// The command that makes the model file, quoted when it is missing.
pub const MAKE_COMMAND: &str = "python3 tools/train_generate.py --make-data DATA && python3 tools/train_generate.py --data DATA";

/// Side of the crop, pixels.
pub const INPUT_SIZE: usize = 128;
/// Planes of the input, each `INPUT_SIZE`² bytes: R, G, B; the person's mask; the other people's
/// masks; the person's rendered body normal x, y, z (`(n + 1) / 2`, camera frame); the rendered
/// body's region (`3 (region + 1)`); other bodies in front of the background.
pub const INPUT_CHANNELS: usize = 10;
/// The planes that hold the rendered normals (the "w/o N" ablation zeroes them).
pub const NORMAL_CHANNELS: std::ops::Range<usize> = 5..8;
/// The crop's side, as a multiple of the larger side of the body's projected box (loose garments
/// reach out of it).
pub const CROP_SCALE: f32 = 1.3;

/// A square window of the frame: left, top and side, frame pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crop {
    pub left: f32,
    pub top: f32,
    pub side: f32,
}

impl Crop {
    /// The window around a body's projection.
    pub fn around(camera: &PinholeCamera, vertices: &[[f32; 3]]) -> Option<Self> {
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in vertices.iter().filter(|p| p[2] > 1e-3) {
            let q = camera.project(*p);
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        if !(lo[0] < hi[0] && lo[1] < hi[1]) {
            return None;
        }
        let side = CROP_SCALE * (hi[0] - lo[0]).max(hi[1] - lo[1]);
        Some(Self {
            left: 0.5 * (lo[0] + hi[0]) - 0.5 * side,
            top: 0.5 * (lo[1] + hi[1]) - 0.5 * side,
            side,
        })
    }

    /// The camera that sees this window as an `INPUT_SIZE` square image.
    fn camera(&self, camera: &PinholeCamera) -> PinholeCamera {
        let s = INPUT_SIZE as f32 / self.side;
        PinholeCamera {
            fx: camera.fx * s,
            fy: camera.fy * s,
            cx: (camera.cx - self.left) * s,
            cy: (camera.cy - self.top) * s,
            width: INPUT_SIZE as u32,
            height: INPUT_SIZE as u32,
        }
    }

    /// Frame coordinates of the centre of crop pixel (a, b).
    fn frame_point(&self, a: usize, b: usize) -> [f32; 2] {
        let s = self.side / INPUT_SIZE as f32;
        [
            self.left + (a as f32 + 0.5) * s,
            self.top + (b as f32 + 0.5) * s,
        ]
    }
}

/// The network's input for person `i` of a frame: `INPUT_CHANNELS` planes of `INPUT_SIZE`² bytes.
/// `bodies` are everyone's bodies (camera frame, with the body's vertex labels), `masks` their
/// frame-sized masks (nonzero = the person), `image` the frame. `None` when the body is not in
/// front of the camera.
pub fn person_input(
    camera: &PinholeCamera,
    image: Option<Image<'_>>,
    masks: &[Option<&[u8]>],
    bodies: &[TriMesh],
    i: usize,
) -> Result<Option<Vec<u8>>, GenerateError> {
    let Some(crop) = Crop::around(camera, &bodies[i].positions) else {
        return Ok(None);
    };
    let n = INPUT_SIZE * INPUT_SIZE;
    let mut out = vec![0u8; INPUT_CHANNELS * n];
    let (w, h) = (camera.width as usize, camera.height as usize);
    let image = image.filter(|im| {
        im.width == camera.width && im.height == camera.height && im.rgb.len() == w * h * 3
    });
    for b in 0..INPUT_SIZE {
        for a in 0..INPUT_SIZE {
            let q = crop.frame_point(a, b);
            let d = b * INPUT_SIZE + a;
            if let Some(im) = image {
                let rgb = bilinear(im.rgb, w, h, q);
                for c in 0..3 {
                    out[c * n + d] = rgb[c];
                }
            }
            let (u, v) = (q[0].floor(), q[1].floor());
            if u < 0.0 || v < 0.0 || u >= w as f32 || v >= h as f32 {
                continue;
            }
            let px = v as usize * w + u as usize;
            for (j, m) in masks.iter().enumerate() {
                if m.is_some_and(|m| m[px] != 0) {
                    let plane = if j == i { 3 } else { 4 };
                    out[plane * n + d] = 255;
                }
            }
        }
    }
    let refs: Vec<&TriMesh> = bodies.iter().collect();
    let options = RenderOptions {
        cull_back_faces: true,
        ..RenderOptions::default()
    };
    let r = render(
        &crop.camera(camera),
        &nalgebra::Isometry3::identity(),
        &refs,
        &options,
    )
    .map_err(|e| GenerateError::Render(e.to_string()))?;
    let own = (i + 1) as u16;
    for d in 0..n {
        if r.instance[d] == own {
            for c in 0..3 {
                out[(5 + c) * n + d] = ((r.normal[d][c] + 1.0) * 127.5).round() as u8;
            }
            if r.label[d] != NO_LABEL {
                out[8 * n + d] = (3 * (r.label[d] as u32 + 1)).min(255) as u8;
            }
        } else if r.instance[d] != 0 {
            out[9 * n + d] = 255;
        }
    }
    Ok(Some(out))
}

fn bilinear(rgb: &[u8], w: usize, h: usize, q: [f32; 2]) -> [u8; 3] {
    let x = (q[0] - 0.5).clamp(0.0, (w - 1) as f32);
    let y = (q[1] - 0.5).clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |x: usize, y: usize, c: usize| rgb[(y * w + x) * 3 + c] as f32;
    let mut o = [0u8; 3];
    for (c, v) in o.iter_mut().enumerate() {
        let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
        let bottom = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
        *v = (top * (1.0 - fy) + bottom * fy).round() as u8;
    }
    o
}

/// The training target: per body vertex, the distance along its outward normal to the clothed
/// surface (the first crossing of the ray from 1 mm outside the body), at most `max`; 0 where the
/// ray meets no cloth (bare skin). Where the ray meets the same body again first (between the legs,
/// an arm beside the torso), the target is at most half that gap, as the stage's outline rule
/// has it: a displacement along normals cannot make one surface of two facing limbs.
pub fn true_displacement(
    body: &TriMesh,
    clothed: &TriMesh,
    max: f32,
) -> Result<Vec<f32>, GenerateError> {
    let parry = |m: &TriMesh| {
        let v = m
            .positions
            .iter()
            .map(|p| Vector::new(p[0], p[1], p[2]))
            .collect();
        ParryMesh::new(v, m.triangles.clone())
            .map_err(|e| GenerateError::Render(format!("parry3d rejected a mesh: {e:?}")))
    };
    let (body_mesh, cloth_mesh) = (parry(body)?, parry(clothed)?);
    let normals = body.vertex_normals();
    Ok(body
        .positions
        .iter()
        .zip(&normals)
        .map(|(p, n)| {
            let dir = Vector::new(n[0], n[1], n[2]);
            let start = Vector::new(p[0], p[1], p[2]) + dir * 1e-3;
            let ray = Ray::new(start, dir);
            let cloth = cloth_mesh
                .cast_local_ray(&ray, max, false)
                .map_or(0.0, |t| t + 1e-3);
            let gap = body_mesh
                .cast_local_ray(&ray, 2.0 * max, false)
                .map_or(f32::INFINITY, |t| 0.5 * (t + 1e-3));
            cloth.min(gap).min(max)
        })
        .collect())
}

/// The trained network (`models/generate/displacement_prior.onnx`, made by
/// `tools/train_generate.py`): input `crop` (people x `INPUT_CHANNELS` x S x S bytes, as
/// [`person_input`] makes them), output `displacement` (people x body vertices, metres).
pub struct DisplacementPrior {
    model: OnnxModel,
}

impl DisplacementPrior {
    pub fn load(path: &Path) -> Result<Self, LoadError> {
        Ok(Self {
            model: OnnxModel::load(path, MAKE_COMMAND, &SessionOptions::with_threads(1))?,
        })
    }

    /// The predicted displacements of a batch of inputs, each `vertices` long.
    pub fn predict(
        &mut self,
        inputs: &[&[u8]],
        vertices: usize,
    ) -> Result<Vec<Vec<f32>>, RunError> {
        if inputs.is_empty() {
            return Ok(Vec::new());
        }
        let data: Vec<u8> = inputs.concat();
        let shape = [inputs.len(), INPUT_CHANNELS, INPUT_SIZE, INPUT_SIZE];
        let outputs = self.model.run(&[TensorInput {
            shape: &shape,
            data: TensorData::U8(&data),
        }])?;
        let out = &outputs[0];
        if out.data.len() != inputs.len() * vertices {
            return Err(RunError::Output {
                model: self.model.name().to_string(),
                message: format!(
                    "{} values for {} people of {vertices} vertices: the model was trained for another body topology; retrain it ({MAKE_COMMAND})",
                    out.data.len(),
                    inputs.len()
                ),
            });
        }
        Ok(out.data.chunks(vertices).map(<[f32]>::to_vec).collect())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn merged(a: &TriMesh, b: &TriMesh) -> TriMesh {
        let n = a.positions.len() as u32;
        let mut positions = a.positions.clone();
        positions.extend(&b.positions);
        let mut triangles = a.triangles.clone();
        triangles.extend(b.triangles.iter().map(|t| t.map(|i| i + n)));
        TriMesh::new(positions, triangles)
    }

    #[test]
    fn the_target_is_the_distance_out_to_the_cloth() {
        // turned a little, so that no ray runs exactly through a vertex or an edge of the cloth
        let turn = nalgebra::Isometry3::rotation(nalgebra::Vector3::new(0.05, 0.07, 0.03));
        let body = TriMesh::icosphere(0.2, 8);
        let cloth = TriMesh::icosphere(0.25, 7).transformed(&turn);
        let d = true_displacement(&body, &cloth, 0.2).unwrap();
        for x in &d {
            assert!((x - 0.05).abs() < 0.004, "{x}");
        }
        // bare skin: no cloth outside the body
        let skin = TriMesh::icosphere(0.2, 7).transformed(&turn);
        let d = true_displacement(&body, &skin, 0.2).unwrap();
        assert!(
            d.iter().all(|&x| x < 0.004),
            "{:?}",
            d.iter().cloned().fold(0.0, f32::max)
        );
    }

    #[test]
    fn facing_parts_of_one_body_get_at_most_half_their_gap() {
        // two limbs 10 cm apart inside one wide garment
        let body = merged(
            &TriMesh::icosphere(0.1, 6).translated([-0.15, 0.0, 0.0]),
            &TriMesh::icosphere(0.1, 6).translated([0.15, 0.0, 0.0]),
        );
        let turn = nalgebra::Isometry3::rotation(nalgebra::Vector3::new(0.05, 0.07, 0.03));
        let cloth = TriMesh::icosphere(0.45, 8).transformed(&turn);
        let d = true_displacement(&body, &cloth, 0.2).unwrap();
        let normals = body.vertex_normals();
        for ((p, n), x) in body.positions.iter().zip(&normals).zip(&d) {
            // the innermost points of the left limb face the right one
            if p[0] < -0.15 && n[0] > 0.99 {
                assert!(*x <= 0.05 + 0.003, "{x}");
            }
        }
        assert!(d.iter().cloned().fold(0.0, f32::max) > 0.15);
    }

    #[test]
    fn the_input_shows_the_person_centred_with_its_mask_and_normals() {
        let camera = PinholeCamera {
            fx: 300.0,
            fy: 300.0,
            cx: 160.0,
            cy: 120.0,
            width: 320,
            height: 240,
        };
        let body = TriMesh::icosphere(0.3, 6).translated([0.2, 0.0, 3.0]);
        let centre = camera.project([0.2, 0.0, 3.0]);
        let radius_px = 300.0 * 0.3 / 3.0;
        let mask: Vec<u8> = (0..240 * 320)
            .map(|i| {
                let (u, v) = ((i % 320) as f32 + 0.5, (i / 320) as f32 + 0.5);
                let r = ((u - centre[0]).powi(2) + (v - centre[1]).powi(2)).sqrt();
                u8::from(r < radius_px * 1.1) * 255
            })
            .collect();
        let rgb = vec![100u8; 320 * 240 * 3];
        let image = Image {
            width: 320,
            height: 240,
            rgb: &rgb,
        };
        let input = person_input(&camera, Some(image), &[Some(&mask)], &[body], 0)
            .unwrap()
            .unwrap();
        let n = INPUT_SIZE * INPUT_SIZE;
        assert_eq!(input.len(), INPUT_CHANNELS * n);
        let at = |c: usize, a: usize, b: usize| input[c * n + b * INPUT_SIZE + a];
        let mid = INPUT_SIZE / 2;
        assert_eq!(at(0, mid, mid), 100);
        assert_eq!(at(3, mid, mid), 255, "own mask at the centre");
        assert_eq!(at(4, mid, mid), 0, "nobody else");
        // the sphere's centre faces the camera: normal (0, 0, -1) -> planes 5, 6, 7 = 128, 128, 0
        let nz = at(7, mid, mid);
        assert!(nz < 10, "{nz}");
        assert!((at(5, mid, mid) as i32 - 128).abs() < 12);
        // the corners are outside the sphere and its mask
        assert_eq!(at(3, 1, 1), 0);
        assert_eq!(at(7, 1, 1), 0);
    }
}
