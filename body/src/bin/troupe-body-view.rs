//! Look at a body: pose and shape from the command line, written as binary glTF with the 75
//! contact regions coloured (and, built with `--features rerun`, logged to a Rerun recording).
//!
//! ```text
//! cargo run -p troupe-body --bin troupe-body-view -- --out body.glb \
//!     --shape 0.2,0.6,0.5,0.5,0.7,0.5 --pose upperarm01.L=0,-0.8,0 --pose lowerarm01.L=0,0,1.2
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use troupe_body::BodyModel;

const USAGE: &str = "usage: troupe-body-view --out BODY.glb [--model FILE.safetensors] \
[--shape gender,age,muscle,weight,height,proportions] [--pose BONE=x,y,z]... \
[--global x,y,z] [--translation x,y,z] [--rrd FILE.rrd] [--list-bones]
  rotations are axis-angle vectors in radians, world-aligned axes (Z up, -Y front, +X the body's left);
  --pose takes any bone of --list-bones; the default model is models/body/anny_notoes.safetensors";

struct Args {
    model: PathBuf,
    out: Option<PathBuf>,
    rrd: Option<PathBuf>,
    shape: Vec<f64>,
    poses: Vec<(String, [f64; 3])>,
    global: [f64; 3],
    translation: [f64; 3],
    list_bones: bool,
}

fn numbers(text: &str, n: usize, what: &str) -> Result<Vec<f64>> {
    let values: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what}: {text:?} is not a comma-separated list of numbers"))?;
    if values.len() != n {
        bail!("{what}: expected {n} numbers, got {}", values.len());
    }
    Ok(values)
}

fn vec3(text: &str, what: &str) -> Result<[f64; 3]> {
    let v = numbers(text, 3, what)?;
    Ok([v[0], v[1], v[2]])
}

fn parse(mut raw: impl Iterator<Item = String>) -> Result<Args> {
    let mut args = Args {
        model: PathBuf::from("models/body/anny_notoes.safetensors"),
        out: None,
        rrd: None,
        shape: vec![0.5; 6],
        poses: vec![],
        global: [0.0; 3],
        translation: [0.0; 3],
        list_bones: false,
    };
    while let Some(flag) = raw.next() {
        let mut value = || {
            raw.next()
                .with_context(|| format!("{flag} needs a value\n{USAGE}"))
        };
        match flag.as_str() {
            "--model" => args.model = value()?.into(),
            "--out" => args.out = Some(value()?.into()),
            "--rrd" => args.rrd = Some(value()?.into()),
            "--shape" => args.shape = numbers(&value()?, 6, "--shape")?,
            "--global" => args.global = vec3(&value()?, "--global")?,
            "--translation" => args.translation = vec3(&value()?, "--translation")?,
            "--pose" => {
                let v = value()?;
                let (bone, rot) = v
                    .split_once('=')
                    .with_context(|| format!("--pose expects BONE=x,y,z, got {v:?}"))?;
                args.poses.push((bone.to_string(), vec3(rot, "--pose")?));
            }
            "--list-bones" => args.list_bones = true,
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => bail!("unknown argument {other:?}\n{USAGE}"),
        }
    }
    Ok(args)
}

/// One colour per mirror pair of regions, spread around the hue circle.
fn region_colour(region: usize, mirror: usize) -> [u8; 4] {
    let key = region.min(mirror) as f64;
    let hue = (key * 0.618_033_988_75).fract() * 6.0;
    let light = if (region.min(mirror) / 7).is_multiple_of(2) {
        0.85
    } else {
        0.6
    };
    let x = 1.0 - ((hue % 2.0) - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let c = |v: f64| ((0.15 + 0.85 * v) * light * 255.0) as u8;
    [c(r), c(g), c(b), 255]
}

fn run() -> Result<ExitCode> {
    let args = parse(std::env::args().skip(1))?;
    let model = BodyModel::load(&args.model)?;
    if args.list_bones {
        for (i, name) in model.bone_names().iter().enumerate() {
            let fitted = if i == 0 {
                " (global rotation)"
            } else if model.body_bones().contains(&i) {
                " (fitted)"
            } else {
                ""
            };
            println!("{name}{fitted}");
        }
        return Ok(ExitCode::SUCCESS);
    }
    let Some(out) = args.out.clone() else {
        bail!("--out is required\n{USAGE}");
    };
    let mut rotations = vec![[0.0; 3]; model.bone_names().len()];
    rotations[0] = args.global;
    for (bone, rot) in &args.poses {
        let index = model
            .bone_names()
            .iter()
            .position(|b| b == bone)
            .with_context(|| {
                format!(
                    "unknown bone {bone:?}; --list-bones shows the {} bones",
                    model.bone_names().len()
                )
            })?;
        rotations[index] = *rot;
    }
    let posed = model.pose_all_bones(&args.shape, &rotations, args.translation)?;
    let regions = model.regions();
    let colours: Vec<[u8; 4]> = model
        .vertex_regions()
        .iter()
        .map(|&r| region_colour(r as usize, regions[r as usize].mirror))
        .collect();
    // glTF is Y-up with +Z towards the viewer: (x, y, z)_glTF = (x, z, -y)_body, so the body's
    // front (-Y) faces the viewer.
    let positions: Vec<[f32; 3]> = posed
        .vertices
        .iter()
        .map(|v| [v[0] as f32, v[2] as f32, -v[1] as f32])
        .collect();
    let mesh = troupe_geometry::TriMesh::new(positions, model.faces().to_vec())
        .with_colors(colours.clone());
    troupe_geometry::io::write_glb(&out, &mesh)?;
    println!(
        "wrote {} ({} vertices, {} faces, {} regions coloured)",
        out.display(),
        model.vertex_count(),
        model.faces().len(),
        regions.len()
    );
    if let Some(rrd) = &args.rrd {
        log_rerun(rrd, &model, &posed, &colours)?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "rerun")]
fn log_rerun(
    path: &std::path::Path,
    model: &BodyModel,
    posed: &troupe_body::Posed,
    colours: &[[u8; 4]],
) -> Result<()> {
    let rec = rerun::RecordingStreamBuilder::new("troupe-body-view").save(path)?;
    rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
    let vertices: Vec<[f32; 3]> = posed.vertices.iter().map(|v| v.map(|x| x as f32)).collect();
    let mesh = rerun::Mesh3D::new(vertices)
        .with_triangle_indices(
            model
                .faces()
                .iter()
                .map(|f| rerun::TriangleIndices::from(*f)),
        )
        .with_vertex_colors(
            colours
                .iter()
                .map(|c| rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])),
        );
    rec.log("world/body/mesh", &mesh)?;
    let joints: Vec<[f32; 3]> = posed.joints.iter().map(|v| v.map(|x| x as f32)).collect();
    rec.log(
        "world/body/joints",
        &rerun::Points3D::new(joints).with_labels(model.bone_names().to_vec()),
    )?;
    let keypoints: Vec<[f32; 3]> = posed
        .keypoints
        .iter()
        .map(|v| v.map(|x| x as f32))
        .collect();
    rec.log(
        "world/body/keypoints",
        &rerun::Points3D::new(keypoints)
            .with_labels(model.keypoint_names().to_vec())
            .with_radii([0.012]),
    )?;
    rec.flush_blocking()?;
    println!("wrote {}", path.display());
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn log_rerun(
    path: &std::path::Path,
    _model: &BodyModel,
    _posed: &troupe_body::Posed,
    _colours: &[[u8; 4]],
) -> Result<()> {
    bail!(
        "cannot write {}: this build has no Rerun support; rebuild with `--features rerun`",
        path.display()
    )
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("troupe-body-view: {e:#}");
            ExitCode::from(2)
        }
    }
}
