//! Close-ups of the clothed truth of scene folders, to check the drape: `cargo run --release -p
//! troupe-synth --example garment_view -- OUT.png SCENE_DIR...` renders every person's
//! `person<k>_clothed.ply` of each folder from the front, the side, the back and from below
//! (rows: persons), 320 x 320 pixels per view, lit by the default light.

#![allow(clippy::unwrap_used)] // run by hand: a panic with its message is the report

use image::RgbImage;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 3, "usage: garment_view OUT.png SCENE_DIR...");
    let s = 320u32;
    let mut meshes = Vec::new();
    for d in &args[2..] {
        let d = std::path::Path::new(d);
        let mut k = 0;
        while d.join(format!("person{k}_clothed.ply")).exists() {
            meshes.push(troupe_geometry::io::read_ply(
                d.join(format!("person{k}_clothed.ply")),
            )?);
            k += 1;
        }
    }
    let mut sheet = RgbImage::new(4 * s, s * meshes.len() as u32);
    for (row, mesh) in meshes.iter().enumerate() {
        let (lo, hi) = mesh.bounds().unwrap();
        let c = Vector3::new(
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        );
        let size = (hi[2] - lo[2]).max(hi[0] - lo[0]).max(hi[1] - lo[1]);
        let f = 0.5 * s as f32 / (0.5 * size / 3.0) * 0.9;
        let cam = PinholeCamera {
            fx: f,
            fy: f,
            cx: 0.5 * s as f32,
            cy: 0.5 * s as f32,
            width: s,
            height: s,
        };
        for (k, dir) in [
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(0.3f32, -0.5, -0.8) / (0.3f32 * 0.3 + 0.25 + 0.64).sqrt(),
        ]
        .into_iter()
        .enumerate()
        {
            let eye = c + 3.0 * dir;
            let z = -dir;
            let up = if z.z.abs() > 0.7 {
                Vector3::y()
            } else {
                Vector3::z()
            };
            // z is never parallel to up (up is y when z is mostly vertical)
            let x = z.cross(&up).try_normalize(1e-6).unwrap_or(Vector3::x());
            let y = z.cross(&x);
            let r = nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
            let rot = UnitQuaternion::from_matrix(&r);
            let t = -(rot * eye);
            let out = render(
                &cam,
                &Isometry3::from_parts(Translation3::from(t), rot),
                &[mesh],
                &RenderOptions::default(),
            )?;
            for (i, px) in out.rgb.iter().enumerate() {
                sheet.put_pixel(
                    k as u32 * s + (i as u32 % s),
                    row as u32 * s + i as u32 / s,
                    image::Rgb(*px),
                );
            }
        }
    }
    sheet.save(&args[1])?;
    Ok(())
}
