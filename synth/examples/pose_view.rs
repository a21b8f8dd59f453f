//! Renders one dressed body in a given pose, front and side, to check pose templates:
//! `cargo run --release -p troupe-synth --example pose_view -- OUT.png [bone=rx,ry,rz ...]`.

#![allow(clippy::unwrap_used)] // run by hand: a panic with its message is the report

use image::RgbImage;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions};
use troupe_geometry::TriMesh;
use troupe_synth::scene::Generator;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let g = Generator::load(
        "models/body/anny_notoes.safetensors".as_ref(),
        "assets/makehuman".as_ref(),
    )?;
    let mut p = g.model.neutral_params();
    for a in &args[2..] {
        let (bone, v) = a.split_once('=').unwrap();
        let r: Vec<f64> = v.split(',').map(|x| x.parse().unwrap()).collect();
        let i = g
            .model
            .body_bones()
            .iter()
            .position(|&b| g.model.bone_names()[b] == bone)
            .unwrap();
        p.body_pose[i] = [r[0], r[1], r[2]];
    }
    let posed = g.model.pose(&p)?;
    let mesh = TriMesh::new(
        posed.vertices.iter().map(|v| v.map(|x| x as f32)).collect(),
        g.model.faces().to_vec(),
    );
    let cam = PinholeCamera {
        fx: 450.0,
        fy: 450.0,
        cx: 192.0,
        cy: 192.0,
        width: 384,
        height: 384,
    };
    let mut sheet = RgbImage::new(768, 384);
    // Front: camera at -Y looking +Y; side: camera at +X looking -X.
    for (k, (eye, fwd)) in [
        (Vector3::new(0.0, -3.5, 0.0), Vector3::y()),
        (Vector3::new(3.5, 0.0, 0.0), -Vector3::x()),
    ]
    .into_iter()
    .enumerate()
    {
        let z = fwd;
        let x = z.cross(&Vector3::z());
        let y = z.cross(&x);
        let r = nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        let rot = UnitQuaternion::from_matrix(&r);
        let t = -(rot * eye);
        let out = render(
            &cam,
            &Isometry3::from_parts(Translation3::from(t), rot),
            &[&mesh],
            &RenderOptions::default(),
        )?;
        for (i, c) in out.rgb.iter().enumerate() {
            sheet.put_pixel(
                k as u32 * 384 + (i % 384) as u32,
                (i / 384) as u32,
                image::Rgb(*c),
            );
        }
    }
    sheet.save(&args[1])?;
    Ok(())
}
