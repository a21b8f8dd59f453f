//! Pictures of one exported frame, to look at what generate made:
//!
//! ```text
//! cargo run --release -p troupe-generate --example view_generate -- IMAGE BODY_DIR CLOTHED_DIR OUT.png [SHEET_WIDTH]
//! ```
//! `BODY_DIR` and `CLOTHED_DIR` are frame folders written by export (e.g. `body/frame_000000` and
//! `scenes/frame_000000` of a `graph/graphs/image_clothing_ablation.toml` run). Columns: the photo,
//! the refined bodies over it (flat colour per person, outline in white), the clothed meshes over it
//! (the same colours), the clothed meshes with their own (image) colours, the clothed meshes coloured
//! by displacement (blue 0, red 10 cm or more), and the clothed meshes seen
//! from the side (turned 90 degrees about the group's vertical axis).

use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use troupe_geometry::io::read_ply;
use troupe_geometry::raster::{self, PinholeCamera, RenderOptions};
use troupe_geometry::TriMesh;

const COLOURS: [[u8; 4]; 4] = [
    [230, 140, 100, 255],
    [110, 160, 230, 255],
    [120, 200, 120, 255],
    [220, 200, 90, 255],
];

/// The frame's meshes back in the camera frame (files are in glTF axes), sorted by file name.
fn meshes(dir: &Path) -> anyhow::Result<Vec<TriMesh>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            name.starts_with("person_") && name.ends_with(".ply")
        })
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let mut m = read_ply(f)?;
            for p in &mut m.positions {
                *p = [p[0], -p[1], -p[2]];
            }
            Ok(m)
        })
        .collect()
}

fn camera(dir: &Path) -> anyhow::Result<PinholeCamera> {
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scene.json"))?)?;
    Ok(serde_json::from_value(scene["camera"].clone())?)
}

fn flat(ms: &[TriMesh]) -> Vec<TriMesh> {
    ms.iter()
        .enumerate()
        .map(|(i, m)| {
            m.clone()
                .with_colors(vec![COLOURS[i % COLOURS.len()]; m.positions.len()])
        })
        .collect()
}

/// `meshes` drawn over `photo` (half blended), the outline of the drawn pixels in white.
fn overlay(
    photo: &image::RgbImage,
    camera: &PinholeCamera,
    pose: &Isometry3<f32>,
    meshes: &[TriMesh],
    blend: f32,
) -> anyhow::Result<image::RgbImage> {
    let refs: Vec<&TriMesh> = meshes.iter().collect();
    let options = RenderOptions {
        cull_back_faces: true,
        ambient: 0.4,
        ..RenderOptions::default()
    };
    let r = raster::render(camera, pose, &refs, &options)?;
    let (w, h) = (camera.width, camera.height);
    let mut out = photo.clone();
    for v in 0..h {
        for u in 0..w {
            let i = r.index(u, v);
            if r.instance[i] == 0 {
                continue;
            }
            let edge = [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(du, dv)| {
                    let (x, y) = (u as i32 + du, v as i32 + dv);
                    x < 0
                        || y < 0
                        || x >= w as i32
                        || y >= h as i32
                        || r.instance[r.index(x as u32, y as u32)] != r.instance[i]
                });
            let px = out.get_pixel_mut(u, v);
            if edge {
                *px = image::Rgb([255, 255, 255]);
            } else {
                for c in 0..3 {
                    px[c] = (px[c] as f32 * (1.0 - blend) + r.rgb[i][c] as f32 * blend) as u8;
                }
            }
        }
    }
    Ok(out)
}

/// The clothed meshes coloured by how far each vertex moved from the body (same topology): blue 0,
/// red 10 cm or more.
fn by_displacement(bodies: &[TriMesh], clothed: &[TriMesh]) -> Vec<TriMesh> {
    clothed
        .iter()
        .zip(bodies)
        .map(|(c, b)| {
            let colors = c
                .positions
                .iter()
                .zip(&b.positions)
                .map(|(p, q)| {
                    let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                        .sqrt();
                    let t = (d / 0.1).clamp(0.0, 1.0);
                    [(60.0 + 195.0 * t) as u8, 80, (255.0 - 195.0 * t) as u8, 255]
                })
                .collect();
            c.clone().with_colors(colors)
        })
        .collect()
}

/// The pixel box `(x, y, width, height)` of the meshes' projected vertices, grown by 10 % of its
/// size each way and kept inside the image.
fn people_box(
    camera: &PinholeCamera,
    pose: &Isometry3<f32>,
    meshes: &[TriMesh],
) -> (u32, u32, u32, u32) {
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for m in meshes {
        for p in &m.positions {
            let q = pose * nalgebra::Point3::new(p[0], p[1], p[2]);
            if q.z <= 0.01 {
                continue;
            }
            let uv = camera.project([q.x, q.y, q.z]);
            for k in 0..2 {
                lo[k] = lo[k].min(uv[k]);
                hi[k] = hi[k].max(uv[k]);
            }
        }
    }
    if !(lo[0].is_finite() && hi[0].is_finite()) {
        return (0, 0, camera.width, camera.height);
    }
    let grow = |a: f32, b: f32, size: u32| {
        let m = 0.1 * (b - a);
        let a = (a - m).floor().clamp(0.0, size as f32 - 1.0) as u32;
        let b = (b + m).ceil().clamp(a as f32 + 1.0, size as f32) as u32;
        (a, b - a)
    };
    let (x, w) = grow(lo[0], hi[0], camera.width);
    let (y, h) = grow(lo[1], hi[1], camera.height);
    (x, y, w, h)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (image, body_dir, clothed_dir, out, width) = match &args[..] {
        [a, b, c, d] => (a, b, c, d, None),
        [a, b, c, d, w] => (a, b, c, d, Some(w.parse::<u32>()?)),
        _ => anyhow::bail!("usage: view_generate IMAGE BODY_DIR CLOTHED_DIR OUT.png [SHEET_WIDTH]"),
    };
    let camera = camera(Path::new(clothed_dir))?;
    let photo = image::open(image)?
        .resize_exact(
            camera.width,
            camera.height,
            image::imageops::FilterType::Triangle,
        )
        .to_rgb8();
    let bodies = meshes(Path::new(body_dir))?;
    let clothed = meshes(Path::new(clothed_dir))?;
    let id = Isometry3::identity();
    // the side view: turned 90 degrees about the camera's y axis through the group's centre
    let mut centre = Vector3::zeros();
    let mut n: f32 = 0.0;
    for m in &clothed {
        for p in &m.positions {
            centre += Vector3::new(p[0], p[1], p[2]);
            n += 1.0;
        }
    }
    centre /= n.max(1.0);
    let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::FRAC_PI_2);
    // pushed back so that the group fits: its radius again behind the centre
    let radius = clothed
        .iter()
        .flat_map(|m| &m.positions)
        .map(|p| (Vector3::new(p[0], p[1], p[2]) - centre).norm())
        .fold(0.0f32, f32::max);
    let back = Vector3::new(0.0, 0.0, radius);
    let side = Translation3::from(centre + back) * turn * Translation3::from(-centre);
    let grey = image::RgbImage::from_pixel(camera.width, camera.height, image::Rgb([40, 40, 40]));
    let panels = [
        photo.clone(),
        overlay(&photo, &camera, &id, &flat(&bodies), 0.6)?,
        overlay(&photo, &camera, &id, &flat(&clothed), 0.6)?,
        overlay(&grey, &camera, &id, &clothed, 1.0)?,
        overlay(
            &grey,
            &camera,
            &id,
            &by_displacement(&bodies, &clothed),
            1.0,
        )?,
        overlay(
            &grey,
            &camera,
            &Isometry3::from_parts(side.translation, side.rotation),
            &flat(&clothed),
            1.0,
        )?,
    ];
    // Each panel cropped to the people (the box of their projected vertices, 10 % more each way),
    // all panels of the camera's view to the same box.
    let front = people_box(&camera, &id, &clothed);
    let beside = people_box(
        &camera,
        &Isometry3::from_parts(side.translation, side.rotation),
        &clothed,
    );
    let crops: Vec<image::RgbImage> = panels
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let (x, y, w, h) = if k + 1 == panels.len() { beside } else { front };
            image::imageops::crop_imm(p, x, y, w, h).to_image()
        })
        .collect();
    let h = crops.iter().map(|c| c.height()).max().unwrap_or(1);
    let w: u32 = crops.iter().map(|c| c.width()).sum();
    let mut sheet = image::RgbImage::from_pixel(w, h, image::Rgb([40, 40, 40]));
    let mut x = 0;
    for c in &crops {
        image::imageops::replace(&mut sheet, c, x as i64, 0);
        x += c.width();
    }
    let sheet = match width {
        Some(w) if w < sheet.width() => {
            let h = (sheet.height() as f64 * w as f64 / sheet.width() as f64).round() as u32;
            image::imageops::resize(&sheet, w, h.max(1), image::imageops::FilterType::Triangle)
        }
        _ => sheet,
    };
    sheet.save(out)?;
    if std::env::var_os("VIEW_PANELS").is_some() {
        for (k, p) in panels.iter().enumerate() {
            p.save(format!("{out}.{k}.png"))?;
        }
    }
    println!("wrote {out}");
    Ok(())
}
