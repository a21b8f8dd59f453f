//! Shared helpers: the repository root, a generated close synthetic scene, truth bodies as inputs.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use troupe_body::BodyModel;
use troupe_contact::PersonInput;
use troupe_synth::scene::{Category, Generator, SynthOptions};
use troupe_synth::truth::SceneTruth;

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// One folder holding close scenes 0 and 1 of seed 31 (256 x 256), generated once per test binary.
pub fn close_scenes() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let generator = Generator::load(
            &repo().join("models/body/anny_notoes.safetensors"),
            &repo().join("assets/makehuman"),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let options = SynthOptions {
            width: 256,
            height: 256,
        };
        for index in 0..2 {
            let scene = generator
                .generate(Category::Close, 31, index, &options)
                .unwrap_or_else(|e| panic!("{e}"));
            let out = dir.path().join(format!("close_{index:05}"));
            troupe_synth::output::write_scene(&generator, &scene, &out, 31, index)
                .unwrap_or_else(|e| panic!("{e}"));
        }
        dir
    })
    .path()
}

pub fn model() -> &'static BodyModel {
    static M: OnceLock<BodyModel> = OnceLock::new();
    M.get_or_init(|| {
        BodyModel::load(repo().join("models/body/anny_notoes.safetensors"))
            .unwrap_or_else(|e| panic!("{e}"))
    })
}

pub fn labels() -> Vec<u16> {
    model().vertex_regions().iter().map(|&r| r as u16).collect()
}

fn l8(path: &Path) -> Vec<u8> {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_luma8()
        .into_raw()
}

/// A scene's truth bodies in the camera frame and per-person part masks from `parts.png` and
/// `instance.png`.
pub struct TruthBodies {
    pub truth: SceneTruth,
    pub positions: Vec<Vec<[f32; 3]>>,
    pub part_masks: Vec<Vec<u8>>,
    pub labels: Vec<u16>,
}

impl TruthBodies {
    pub fn load(dir: &Path) -> Self {
        let truth = SceneTruth::load(dir).unwrap_or_else(|e| panic!("{e}"));
        let parts = l8(&dir.join("parts.png"));
        let inst = l8(&dir.join("instance.png"));
        let mut positions = Vec::new();
        let mut part_masks = Vec::new();
        for (k, p) in truth.people.iter().enumerate() {
            let posed = model()
                .pose(&p.params_camera)
                .unwrap_or_else(|e| panic!("{e}"));
            positions.push(
                posed
                    .vertices
                    .iter()
                    .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
                    .collect(),
            );
            part_masks.push(
                parts
                    .iter()
                    .zip(&inst)
                    .map(|(&r, &i)| if i as usize == k + 1 { r } else { 0 })
                    .collect(),
            );
        }
        Self {
            truth,
            positions,
            part_masks,
            labels: labels(),
        }
    }

    pub fn size(&self) -> (usize, usize) {
        (
            self.truth.camera.width as usize,
            self.truth.camera.height as usize,
        )
    }

    pub fn input(&self, k: usize) -> PersonInput<'_> {
        PersonInput {
            person_id: k as u32,
            positions: &self.positions[k],
            triangles: model().faces(),
            vertex_regions: &self.labels,
            part_mask: Some(&self.part_masks[k]),
        }
    }
}
