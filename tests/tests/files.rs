//! What a run writes: export's mesh files and scene.json, the source on real and broken images, and
//! the Rerun recording.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

#[test]
fn export_writes_meshes_that_gltf_and_ply_readers_load_back() {
    let run = run_graph_ok(
        &emit_and(
            "count = 2",
            "export",
            "troupe-export",
            r#"inputs = { frames = "emit.frames", meshes = "emit.meshes", people = "emit.people" }"#,
        ),
        &[],
    );
    let out = &run.out;
    for frame in 0..2u64 {
        let d = out.join(format!("scenes/frame_{frame:06}"));
        let want = troupe_tests::meshes_for(frame);
        for (p, rec) in want.meshes.iter().enumerate() {
            let stem = d.join(format!("person_{p}_body"));
            // glTF
            let (doc, buffers, _) = gltf::import(stem.with_extension("glb")).expect("glb loads");
            let mesh = doc.meshes().next().expect("a mesh");
            let prim = mesh.primitives().next().expect("a primitive");
            let reader = prim.reader(|b| Some(&buffers[b.index()]));
            assert_eq!(
                reader.read_positions().unwrap().count(),
                rec.vertex_count as usize
            );
            let indices = reader.read_indices().unwrap().into_u32().count();
            assert_eq!(indices, rec.triangle_count as usize * 3);
            // PLY
            let f = std::fs::File::open(stem.with_extension("ply")).unwrap();
            let mut f = std::io::BufReader::new(f);
            let ply = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new()
                .read_ply(&mut f)
                .expect("ply loads");
            assert_eq!(ply.payload["vertex"].len(), rec.vertex_count as usize);
            assert_eq!(ply.payload["face"].len(), rec.triangle_count as usize);
            // OBJ
            let obj = std::fs::read_to_string(stem.with_extension("obj")).unwrap();
            assert_eq!(
                obj.lines().filter(|l| l.starts_with("v ")).count(),
                rec.vertex_count as usize
            );
            assert_eq!(
                obj.lines().filter(|l| l.starts_with("f ")).count(),
                rec.triangle_count as usize
            );
        }
        let overlay = image::open(d.join("overlay.png")).expect("overlay.png decodes");
        assert_eq!((overlay.width(), overlay.height()), (32, 24));
        let (doc, _, _) = gltf::import(d.join("scene.glb")).expect("scene glb loads");
        assert_eq!(doc.meshes().count(), 2);
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("scene.json")).unwrap()).unwrap();
        assert_eq!(json["frame_index"], frame);
        assert_eq!(json["people"].as_array().unwrap().len(), 2);
        assert_eq!(json["people"][1]["body"]["height_m"], 1.75);
        assert_eq!(json["camera"]["width"], 32);
        // nothing half-written is left behind
        let temporaries: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
            .collect();
        assert!(temporaries.is_empty(), "{temporaries:?}");
    }
}

fn source_graph(dir: &Path, paths: &[PathBuf], on_error: &str) -> PathBuf {
    let list: Vec<String> = paths
        .iter()
        .map(|p| format!("{:?}", p.display().to_string()))
        .collect();
    write_graph(
        dir,
        "g.toml",
        &format!(
            r#"
[[stage]]
id = "source"
exec = "troupe-source"
config = {{ paths = [{}], on_error = "{on_error}", max_side = 256 }}

[[stage]]
id = "export"
exec = "troupe-export"
inputs.frames = "source.frames"
"#,
            list.join(", ")
        ),
    )
}

fn scene_json(out: &Path, frame: u64) -> serde_json::Value {
    let p = out.join(format!("scenes/frame_{frame:06}/scene.json"));
    serde_json::from_str(
        &std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

#[test]
fn source_reads_folders_of_8_and_16_bit_grey_and_colour_images_and_skips_broken_ones() {
    let dir = temp();
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    image::GrayImage::from_fn(40, 30, |x, y| image::Luma([(x + y) as u8]))
        .save(images.join("a_grey8.png"))
        .unwrap();
    image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(50, 20, |x, _| {
        image::Rgb([x as u16 * 1000, 0, 65535])
    })
    .save(images.join("b_rgb16.png"))
    .unwrap();
    image::ImageBuffer::<image::Luma<u16>, _>::from_fn(20, 20, |x, _| {
        image::Luma([x as u16 * 3000])
    })
    .save(images.join("c_grey16.png"))
    .unwrap();
    image::RgbImage::from_fn(600, 300, |x, _| image::Rgb([x as u8, 100, 200]))
        .save(images.join("d_big.jpg"))
        .unwrap();
    std::fs::write(images.join("e_corrupt.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let missing = dir.path().join("missing.png");

    let graph = source_graph(dir.path(), &[images.clone(), missing.clone()], "skip");
    let out = dir.path().join("out");
    let r = run_graph_file(&graph, &out, &[]);
    assert!(r.status.success(), "{}", r.stderr);
    assert_logged(
        &r,
        &[
            "e_corrupt.png: not a readable PNG or JPEG image",
            "missing.png: no such file or folder",
        ],
    );
    let sizes: Vec<(u64, u64)> = (0..4)
        .map(|i| {
            let j = scene_json(&out, i);
            (
                j["camera"]["width"].as_u64().unwrap(),
                j["camera"]["height"].as_u64().unwrap(),
            )
        })
        .collect();
    // the 600 x 300 JPEG is downscaled to max_side = 256
    assert_eq!(sizes, vec![(40, 30), (50, 20), (20, 20), (256, 128)]);
    assert!(!out.join("scenes/frame_000004").exists());
    let cam = &scene_json(&out, 3)["camera"];
    // 60 degrees across the larger side, principal point at the centre
    let f = 128.0 / (30f64).to_radians().tan();
    assert!((cam["fx"].as_f64().unwrap() - f).abs() < 1e-3, "{cam}");
    assert_eq!(cam["cx"], 128.0);
    assert_eq!(cam["cy"], 64.0);

    // with `fail`, the broken file stops the run and is named
    let graph = source_graph(dir.path(), &[images.join("e_corrupt.png")], "fail");
    let r = run_graph_file(&graph, &dir.path().join("out2"), &[]);
    assert_failed(
        &r,
        &[
            "stage `source` failed",
            "e_corrupt.png: not a readable PNG or JPEG image",
        ],
    );
}

/// The `rerun` command of the project's environment (`.venv`, made by the README's set-up).
fn rerun_cli() -> PathBuf {
    let venv = repo_root().join(".venv/bin/rerun");
    if venv.exists() {
        return venv;
    }
    panic!(
        "the Rerun CLI is missing: run the README's set-up command (it installs rerun-sdk==0.36.3 into .venv), or `python3 -m venv .venv && .venv/bin/pip install rerun-sdk==0.36.3`"
    );
}

fn rerun_cmd(xdg: &Path) -> Command {
    let mut c = Command::new(rerun_cli());
    // the CLI writes analytics settings on first use: keep them out of the home folder
    c.env("XDG_CONFIG_HOME", xdg.join("config"))
        .env("XDG_DATA_HOME", xdg.join("data"));
    c
}

#[test]
fn the_recording_verifies_and_holds_every_stage_under_one_recording_id() {
    let dir = temp();
    let out = dir.path().join("out");
    // the recording as `troupe run` makes it by default
    let r = troupe_tests::process::run_graph(Path::new("graph/graphs/image.toml"), &out, &[]);
    assert!(r.status.success(), "{}", r.stderr);
    let rrds: Vec<PathBuf> = std::fs::read_dir(out.join("rerun"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert!(rrds.len() >= 2, "one .rrd per stage: {rrds:?}");
    let verify = rerun_cmd(dir.path())
        .args(["rrd", "verify"])
        .args(&rrds)
        .output()
        .unwrap();
    assert!(
        verify.status.success(),
        "rerun rrd verify failed:\n{}{}",
        String::from_utf8_lossy(&verify.stdout),
        String::from_utf8_lossy(&verify.stderr)
    );
    let mut recording_ids = std::collections::BTreeSet::new();
    let mut entities = std::collections::BTreeSet::new();
    for rrd in &rrds {
        let print = rerun_cmd(dir.path())
            .args(["rrd", "print"])
            .arg(rrd)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&print.stdout).into_owned();
        assert!(
            print.status.success(),
            "{}",
            String::from_utf8_lossy(&print.stderr)
        );
        for line in text.lines() {
            if let Some(rest) = line.trim().strip_prefix("\"troupe-") {
                recording_ids.insert(rest.trim_end_matches([',', '"']).to_string());
            }
            if let Some((_, after)) = line.split_once(" - /") {
                if let Some(path) = after.split(" - ").next() {
                    entities.insert(path.trim().to_string());
                }
            }
        }
    }
    assert_eq!(
        recording_ids.len(),
        1,
        "one recording id for all stages: {recording_ids:?}"
    );
    for want in [
        "world/camera",
        "world/camera/image",
        "source/log",
        "export/log",
        "generate/log",
        "world/people/0/clothed",
        "timing/preprocess",
        "timing/generate",
        "timing/export",
    ] {
        assert!(entities.contains(want), "no entity {want} in {entities:?}");
    }
}
