//! Helpers shared by the synth test files.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test
#![allow(dead_code)] // each test file uses some of them

use std::path::{Path, PathBuf};

use troupe_geometry::metrics::{penetration, Penetration};
use troupe_geometry::TriMesh;
use troupe_synth::scene::{Generator, Scene, SynthOptions};

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The generator on the real body model and garments.
pub fn generator() -> Generator {
    Generator::load(
        &root().join("models/body/anny_notoes.safetensors"),
        &root().join("assets/makehuman"),
    )
    .expect("load")
}

/// Images of `size` x `size` pixels.
pub fn square(size: u32) -> SynthOptions {
    SynthOptions {
        width: size,
        height: size,
    }
}

/// Every file of `dir` with its bytes, by name.
pub fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// The interpenetration of every person of `scene` with the others, measured on their true bodies
/// (independently of the generator's own bound).
pub fn penetrations(g: &Generator, scene: &Scene) -> Vec<Penetration> {
    let meshes: Vec<TriMesh> = scene
        .people
        .iter()
        .map(|p| TriMesh::new(p.body.clone(), g.model.faces().to_vec()))
        .collect();
    let refs: Vec<&TriMesh> = meshes.iter().collect();
    penetration(&refs).unwrap()
}
