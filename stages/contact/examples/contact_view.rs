//! Renders a picture of the estimate: left, the bodies over the image from the frame's camera with
//! contact regions in red (as logged to `world/`); middle, the same bodies seen from the side (camera
//! turned 90 degrees about the people's centre); right, the first pair's signature (75 x 75 x 4,
//! rows = regions of a).
//!
//! ```text
//! cargo run --release -p troupe-contact --example contact_view -- SCENE_DIR|IMAGE OUT.png
//! ```
//! A `troupe synth` scene folder uses its truth bodies; an image goes through `troupe_preprocess`
//! (60 degree field of view, as `graph/graphs/image.toml`). Run from the repository root.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use troupe_body::BodyModel;
use troupe_contact::log::{contact_colours, person_region_probability, signature_image};
use troupe_contact::{ContactConfig, ContactEstimator, PersonInput};
use troupe_geometry::raster::{self, RenderOptions};
use troupe_geometry::TriMesh;
use troupe_preprocess::{PreprocessConfig, Preprocessor};
use troupe_schemas::PinholeCamera;

fn main() -> anyhow::Result<()> {
    let args: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if args.len() != 2 {
        bail!("usage: contact_view SCENE_DIR|IMAGE OUT.png");
    }
    let root = std::env::current_dir()?;
    let model = BodyModel::load(root.join("models/body/anny_notoes.safetensors"))?;
    let labels: Vec<u16> = model.vertex_regions().iter().map(|&r| r as u16).collect();
    let (rgb, camera, bodies, masks) = load(&args[0], &root, &model)?;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let people: Vec<PersonInput> = bodies
        .iter()
        .zip(&masks)
        .enumerate()
        .map(|(k, (b, m))| PersonInput {
            person_id: k as u32,
            positions: b,
            triangles: model.faces(),
            vertex_regions: &labels,
            part_mask: Some(m),
        })
        .collect();
    let est = ContactEstimator::new(ContactConfig::default())?;
    let pairs = est.estimate_all(&people, (w, h))?;
    for p in &pairs {
        println!(
            "pair {}-{}: probability {:.3}, region pairs >= 0.5: {:?}",
            p.person_a,
            p.person_b,
            p.probability,
            p.region_pairs(0.5)
        );
    }
    let meshes: Vec<TriMesh> = people
        .iter()
        .map(|p| {
            let prob = person_region_probability(p.person_id, &pairs);
            TriMesh::new(p.positions.to_vec(), p.triangles.to_vec())
                .with_colors(contact_colours(p.vertex_regions, &prob))
        })
        .collect();
    let refs: Vec<&TriMesh> = meshes.iter().collect();
    let front = raster::render(
        &camera,
        &Isometry3::identity(),
        &refs,
        &RenderOptions::default(),
    )?;
    // side view: rotate the scene 90 degrees about the vertical through the people's centre
    let mut c = Vector3::zeros();
    let mut n = 0.0f32;
    for b in &bodies {
        for v in b.iter().step_by(50) {
            c += Vector3::new(v[0], v[1], v[2]);
            n += 1.0;
        }
    }
    let c = c / n.max(1.0);
    let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::FRAC_PI_2);
    let side_from_cam = Translation3::from(Vector3::new(0.0, 0.0, c.z))
        * turn
        * Translation3::from(-Vector3::new(c.x, c.y, c.z));
    let side_from_cam = Isometry3::from_parts(side_from_cam.translation, side_from_cam.rotation);
    let side = raster::render(&camera, &side_from_cam, &refs, &RenderOptions::default())?;
    let (sig, side_px) = pairs
        .first()
        .map(|p| signature_image(&p.signature, 4))
        .unwrap_or_else(|| (vec![0; 300 * 300 * 3], 300));
    let out_w = 2 * w + side_px;
    let out_h = h.max(side_px);
    let mut out = image::RgbImage::new(out_w as u32, out_h as u32);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut px = [rgb[i * 3], rgb[i * 3 + 1], rgb[i * 3 + 2]];
            if front.instance[i] > 0 {
                px = front.rgb[i];
            }
            out.put_pixel(x as u32, y as u32, image::Rgb(px));
            let s = if side.instance[i] > 0 {
                side.rgb[i]
            } else {
                [40, 40, 40]
            };
            out.put_pixel((w + x) as u32, y as u32, image::Rgb(s));
        }
    }
    for y in 0..side_px {
        for x in 0..side_px {
            let i = (y * side_px + x) * 3;
            out.put_pixel(
                (2 * w + x) as u32,
                y as u32,
                image::Rgb([sig[i], sig[i + 1], sig[i + 2]]),
            );
        }
    }
    out.save(&args[1])
        .with_context(|| format!("{}", args[1].display()))?;
    println!("wrote {}", args[1].display());
    Ok(())
}

type Loaded = (Vec<u8>, PinholeCamera, Vec<Vec<[f32; 3]>>, Vec<Vec<u8>>);

fn load(path: &Path, root: &Path, model: &BodyModel) -> anyhow::Result<Loaded> {
    if path.join("scene.json").exists() {
        let truth = troupe_synth::truth::SceneTruth::load(path)?;
        let rgb = image::open(path.join("rgb.png"))?.to_rgb8().into_raw();
        let parts = image::open(path.join("parts.png"))?.to_luma8().into_raw();
        let inst = image::open(path.join("instance.png"))?
            .to_luma8()
            .into_raw();
        let mut bodies = Vec::new();
        let mut masks = Vec::new();
        for (k, p) in truth.people.iter().enumerate() {
            let posed = model.pose(&p.params_camera)?;
            bodies.push(posed.vertices.iter().map(|v| v.map(|x| x as f32)).collect());
            masks.push(
                parts
                    .iter()
                    .zip(&inst)
                    .map(|(&r, &i)| if i as usize == k + 1 { r } else { 0 })
                    .collect(),
            );
        }
        Ok((rgb, truth.camera, bodies, masks))
    } else {
        let img = image::open(path)
            .with_context(|| format!("{}", path.display()))?
            .to_rgb8();
        let camera = PinholeCamera::from_fov(img.width(), img.height(), 60.0);
        let mut pre = Preprocessor::load(PreprocessConfig::default(), root)?;
        let r = pre.process(
            img.as_raw(),
            img.width() as usize,
            img.height() as usize,
            camera,
        )?;
        let bodies = r.persons.iter().map(|p| p.mesh_vertices.clone()).collect();
        let masks = r.persons.iter().map(|p| p.part_mask.clone()).collect();
        Ok((img.into_raw(), camera, bodies, masks))
    }
}
