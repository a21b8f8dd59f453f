//! Renders a disturbed synthetic close scene before and after refinement, from the scene's camera
//! and from the side, penetrating vertices (> 5 mm inside the other) in red:
//!
//! ```text
//! cargo run --release -p troupe-refine --example view_refine -- OUT.png [scene index] [lambda_p] [lambda_r]
//! ```
//! (default: the stage's defaults, the setting measured in the README). Columns: disturbed input, refined, ground truth.
//! Rows: a view from the scene camera's side of the pair, and one turned 90 degrees.

#[path = "../tests/common/mod.rs"]
mod common;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use troupe_body::{BodyModel, BodyParams};
use troupe_geometry::raster::{self, PinholeCamera, RenderOptions};
use troupe_geometry::TriMesh;
use troupe_refine::{refine_group, Topology};
use troupe_synth::scene::Category;

fn meshes(model: &BodyModel, params: &[BodyParams]) -> anyhow::Result<Vec<TriMesh>> {
    let posed: Vec<TriMesh> = params
        .iter()
        .map(|p| {
            let v = model.pose(p)?.vertices;
            Ok(TriMesh::new(
                v.iter().map(|x| x.map(|c| c as f32)).collect(),
                model.faces().to_vec(),
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    let base = [[230u8, 140, 100, 255], [110, 160, 230, 255]];
    let mut out = Vec::new();
    for (i, m) in posed.iter().enumerate() {
        let mut colors = vec![base[i % 2]; m.positions.len()];
        for (j, other) in posed.iter().enumerate() {
            if i != j {
                for (v, depth) in troupe_geometry::sdf::points_inside(other, &m.positions)? {
                    if depth > 0.005 {
                        colors[v] = [230, 20, 20, 255];
                    }
                }
            }
        }
        out.push(m.clone().with_colors(colors));
    }
    Ok(out)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let out = args.next().unwrap_or_else(|| "refine_view.png".into());
    let index: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3);
    let seed: u64 = std::env::var("REFINE_SEED")
        .ok()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(7);
    let mut config = common::measured_config();
    if let Some(p) = args.next() {
        config.weights.penetration = p.parse()?;
    }
    if let Some(r) = args.next() {
        config.weights.regularisation = r.parse()?;
    }
    let model = BodyModel::load(common::notoes_path())?;
    let topology = Topology::new(&model);
    let generator = common::generator();
    let dir = tempfile::tempdir()?;
    let truth = common::scene(&generator, Category::Close, seed, index, dir.path());
    let initial = common::disturbed(&truth, 0.08, 0.05, index + 1);
    let objective = common::objective(
        &model,
        &topology,
        initial.clone(),
        vec![common::truth_signature(&truth, 0, 1)],
        &config,
    );
    let r = refine_group(&objective, &config.solve)?;
    let gt: Vec<BodyParams> = truth
        .people
        .iter()
        .map(|p| p.params_camera.clone())
        .collect();
    let sets = [initial, r.params.clone(), gt];
    let size = 320u32;
    // Centre of the pair (camera frame) for the views.
    let all = meshes(&model, &sets[2])?;
    let mut c = Vector3::zeros();
    let mut n = 0.0;
    for m in &all {
        for p in &m.positions {
            c += Vector3::new(p[0], p[1], p[2]);
            n += 1.0;
        }
    }
    let c = c / n;
    let cam = PinholeCamera {
        fx: size as f32 * 1.1,
        fy: size as f32 * 1.1,
        cx: size as f32 / 2.0,
        cy: size as f32 / 2.0,
        width: size,
        height: size,
    };
    let dist = 2.6f32;
    let views: Vec<Isometry3<f32>> = [0.0f32, std::f32::consts::FRAC_PI_2]
        .iter()
        .map(|&yaw| {
            // Look at the centre from the scene camera's direction turned by `yaw` about the
            // camera's vertical (y) axis.
            let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
            let centre = Point3::from(c);
            let eye_offset = rot * Vector3::new(0.0, 0.0, -dist);
            // camera_from_scene = R^T (p - eye), R the view rotation.
            let r_inv = rot.inverse();
            let eye = centre + eye_offset;
            Isometry3::from_parts(Translation3::from(r_inv * -eye.coords), r_inv)
        })
        .collect();
    let mut image = image::RgbImage::new(size * 3, size * 2);
    for (col, set) in sets.iter().enumerate() {
        let ms = meshes(&model, set)?;
        let refs: Vec<&TriMesh> = ms.iter().collect();
        for (row, view) in views.iter().enumerate() {
            let rend = raster::render(&cam, view, &refs, &RenderOptions::default())?;
            for v in 0..size {
                for u in 0..size {
                    let px = rend.rgb[rend.index(u, v)];
                    let bg = if rend.instance[rend.index(u, v)] == 0 {
                        [245, 245, 245]
                    } else {
                        px
                    };
                    image.put_pixel(col as u32 * size + u, row as u32 * size + v, image::Rgb(bg));
                }
            }
        }
    }
    image.save(&out)?;
    println!(
        "{out}: scene {index}, share {:.4} -> {:.4}, L_opt {:.1} -> {:.1}",
        r.deep_share_before, r.deep_share_after, r.l_opt_before, r.l_opt_after
    );
    Ok(())
}
