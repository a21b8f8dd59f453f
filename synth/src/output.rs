//! The scene folder writer (layout documented in `docs/synth.md`).

use std::path::Path;

use image::{ImageBuffer, Luma, Rgb};
use troupe_geometry::TriMesh as Mesh;
use troupe_geometry::TriMesh;

use crate::scene::{Generator, Scene};
use crate::SynthError;

fn io(path: &Path) -> impl Fn(String) -> SynthError + '_ {
    move |message| SynthError::Io {
        path: path.to_path_buf(),
        message,
    }
}

/// Writes a file without syncing it to disk (a data set is rewritten, not recovered; syncing every
/// file cost more than making the scene).
fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    std::fs::write(path, bytes).map_err(|e| io(path)(e.to_string()))
}

/// A PLY file (`troupe_geometry::io::ply_bytes`), written without the atomic rename and sync of
/// `troupe_geometry::io::write_ply` (see [`write_bytes`]).
fn write_ply(path: &Path, mesh: &Mesh) -> Result<(), SynthError> {
    mesh.validate().map_err(|e| io(path)(e.to_string()))?;
    write_bytes(
        path,
        &troupe_geometry::io::ply_bytes(mesh).map_err(io(path))?,
    )
}

fn png<P: image::Pixel<Subpixel = S> + image::PixelWithColorType, S: image::Primitive>(
    path: &Path,
    w: u32,
    h: u32,
    data: Vec<S>,
) -> Result<(), SynthError>
where
    [S]: image::EncodableLayout,
{
    let img: ImageBuffer<P, Vec<S>> =
        ImageBuffer::from_raw(w, h, data).ok_or_else(|| io(path)("image size mismatch".into()))?;
    let mut bytes = Vec::new();
    // Fast deflate: writing dominated the time per scene with the default compression.
    let encoder = image::codecs::png::PngEncoder::new_with_quality(
        &mut bytes,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    );
    img.write_with_encoder(encoder)
        .map_err(|e| io(path)(e.to_string()))?;
    write_bytes(path, &bytes)
}

/// Writes `scene` into folder `dir` (created): PNG images, PLY meshes and `scene.json`.
pub fn write_scene(
    generator: &Generator,
    scene: &Scene,
    dir: &Path,
    seed: u64,
    index: u64,
) -> Result<(), SynthError> {
    std::fs::create_dir_all(dir).map_err(|e| io(dir)(e.to_string()))?;
    let (w, h) = (scene.camera.width, scene.camera.height);
    png::<Rgb<u8>, u8>(
        &dir.join("rgb.png"),
        w,
        h,
        scene.rgb.iter().flatten().copied().collect(),
    )?;
    png::<Luma<u8>, u8>(&dir.join("instance.png"), w, h, scene.instance.clone())?;
    png::<Luma<u8>, u8>(&dir.join("parts.png"), w, h, scene.parts.clone())?;
    let depth_mm: Vec<u16> = scene
        .depth
        .iter()
        .map(|&d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16)
        .collect();
    png::<Luma<u16>, u16>(&dir.join("depth.png"), w, h, depth_mm)?;
    let normal: Vec<u8> = scene
        .normal
        .iter()
        .flat_map(|n| {
            if n == &[0.0; 3] {
                [0, 0, 0]
            } else {
                n.map(|c| ((c * 0.5 + 0.5) * 255.0).round().clamp(1.0, 255.0) as u8)
            }
        })
        .collect();
    png::<Rgb<u8>, u8>(&dir.join("normal.png"), w, h, normal)?;
    let faces = generator.model.faces().to_vec();
    let labels: Vec<u16> = generator
        .model
        .vertex_regions()
        .iter()
        .map(|&r| r as u16)
        .collect();
    for (k, p) in scene.people.iter().enumerate() {
        let body = TriMesh::new(p.body.clone(), faces.clone()).with_labels(labels.clone());
        let f = dir.join(format!("person{k}_body.ply"));
        write_ply(&f, &body)?;
        let f = dir.join(format!("person{k}_clothed.ply"));
        write_ply(&f, &p.clothed)?;
    }
    if let Some(o) = &scene.occluder {
        let f = dir.join("occluder.ply");
        write_ply(&f, &o.mesh)?;
    }
    let m = scene.camera_from_world.to_homogeneous();
    let rows: Vec<[f32; 4]> = (0..4)
        .map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]])
        .collect();
    let c = &scene.camera;
    let json = serde_json::json!({
        "format": "troupe-synth-scene",
        "format_version": 1,
        "category": scene.category,
        "seed": seed,
        "index": index,
        "template": scene.template,
        "body_model": {
            "file": "models/body/anny_notoes.safetensors",
            "topology": generator.model.topology(),
            "body_bones": generator.model.body_bones().iter().map(|&b| generator.model.bone_names()[b].clone()).collect::<Vec<_>>(),
            "phenotypes": generator.model.phenotype_names(),
        },
        "region_names": generator.model.regions().iter().map(|r| r.name.clone()).collect::<Vec<_>>(),
        "camera": {
            "width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
            "camera_from_world": rows,
            "convention": "OpenCV axes: x right, y down, z forward; pixel (i, j) centred at (i + 0.5, j + 0.5); world: metres, Z up, floor z = 0",
        },
        "people": scene.people,
        "occluder": scene.occluder.as_ref().map(|o| o.kind),
        "contact_distance_m": crate::scene::CONTACT_DISTANCE,
        "contacts": scene.contacts,
        "contact_regions": scene.contact_regions.iter().map(|s| s.iter().enumerate().filter(|x| *x.1).map(|x| x.0).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "contact_vertices": scene.contact_vertices,
        "max_penetration_m": scene.max_penetration,
    });
    let mut json = json;
    if let Some(i) = &scene.interaction {
        // contact scenes only: how the interaction was composed
        json["interaction"] = serde_json::to_value(i).map_err(|e| io(dir)(e.to_string()))?;
    }
    if scene.category != crate::scene::Category::Video {
        // still scenes: the family of loose garments drawn (people[k].loose[].split)
        json["garment_split"] = generator.garment_split().name().into();
    }
    if let Some(v) = &scene.video {
        // video frames only: the frame's place in its sequence
        json["video"] = v.clone();
    }
    let text = serde_json::to_string_pretty(&json).map_err(|e| io(dir)(e.to_string()))? + "\n";
    let f = dir.join("scene.json");
    write_bytes(&f, text.as_bytes())
}
