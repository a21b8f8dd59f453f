//! The troupe-body-view command writes a readable binary glTF of the posed, coloured body.

mod common;
use common::repo_path;
use std::process::Command;

#[test]
fn view_writes_a_coloured_glb() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("body.glb");
    let status = Command::new(env!("CARGO_BIN_EXE_troupe-body-view"))
        .args(["--model"])
        .arg(repo_path(
            "models/body/anny_notoes_collapse10pc.safetensors",
        ))
        .args(["--out"])
        .arg(&out)
        .args([
            "--shape",
            "0.2,0.6,0.5,0.5,0.7,0.5",
            "--pose",
            "lowerarm01.L=0,0,1.2",
        ])
        .args(["--global", "0,0,0.5", "--translation", "0,0,1"])
        .output()
        .expect("binary runs");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let (doc, buffers, _) = gltf::import(&out).expect("valid glTF");
    let mesh = doc.meshes().next().expect("one mesh");
    let prim = mesh.primitives().next().expect("one primitive");
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    assert_eq!(reader.read_positions().expect("positions").count(), 1229);
    assert_eq!(
        reader.read_indices().expect("indices").into_u32().count(),
        3 * 2454
    );
    let colours: Vec<[u8; 4]> = reader
        .read_colors(0)
        .expect("colours")
        .into_rgba_u8()
        .collect();
    let distinct: std::collections::HashSet<_> = colours.iter().collect();
    assert!(
        distinct.len() > 20,
        "regions get distinct colours ({})",
        distinct.len()
    );
}

#[test]
fn view_reports_bad_arguments() {
    let out = Command::new(env!("CARGO_BIN_EXE_troupe-body-view"))
        .args(["--model"])
        .arg(repo_path(
            "models/body/anny_notoes_collapse10pc.safetensors",
        ))
        .args(["--out", "never.glb", "--pose", "tail=0,0,1"])
        .output()
        .expect("binary runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown bone \"tail\"") && err.contains("--list-bones"),
        "{err}"
    );
}
