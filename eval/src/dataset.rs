//! The data set: `troupe synth` scene folders, or plain images ([`Dataset::open`]).

use std::path::{Path, PathBuf};

use crate::EvalError;

/// One item of a data set.
#[derive(Debug, Clone)]
pub struct Item {
    /// The image the graph reads.
    pub image: PathBuf,
    /// Name for tables (the scene folder's or image's name).
    pub name: String,
    /// `troupe synth` scene folder, when the item has ground truth.
    pub scene: Option<PathBuf>,
}

/// A `troupe synth --video` sequence: a folder with `sequence.json` and its frames' scene folders.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// The sequence folder's name.
    pub name: String,
    pub dir: PathBuf,
    /// Its frames' items ([`Dataset::items`]), in frame order.
    pub items: std::ops::Range<usize>,
}

/// The scenes or images to evaluate.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub items: Vec<Item>,
    /// Whether the items are synth scenes with ground truth.
    pub has_truth: bool,
    /// The video sequences among the items (each run as one stream).
    pub sequences: Vec<Sequence>,
}

impl Dataset {
    /// Lists `dir`: its sub-folders holding `scene.json` and `rgb.png` (in name order), then its
    /// sub-folders holding `sequence.json` (`troupe synth --video`: their sub-folders with
    /// `scene.json` and `rgb.png`, in name order, are the sequence's frames); else its PNG and JPEG
    /// images.
    pub fn open(dir: &Path) -> Result<Self, EvalError> {
        let fail = |why: String| EvalError::Dataset {
            path: dir.to_path_buf(),
            why,
        };
        let entries = std::fs::read_dir(dir).map_err(|e| {
            fail(format!(
                "cannot read the data set folder: {e} (make one with `troupe synth --category all --count 10 --seed 1 --out DIR`)"
            ))
        })?;
        // absolute, as the launcher makes the source's paths: the exported frames name their
        // source image, and the items are found again by that name
        let cwd = std::env::current_dir().unwrap_or_default();
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| cwd.join(e.path())).collect();
        paths.sort();
        let name = |p: &Path| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let is_scene = |p: &PathBuf| p.join("scene.json").is_file() && p.join("rgb.png").is_file();
        let mut scenes: Vec<Item> = paths
            .iter()
            .filter(|p| is_scene(p))
            .map(|p| Item {
                image: p.join("rgb.png"),
                name: name(p),
                scene: Some(p.clone()),
            })
            .collect();
        let mut sequences = Vec::new();
        for p in paths.iter().filter(|p| p.join("sequence.json").is_file()) {
            let mut frames: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| fail(format!("cannot read the sequence {}: {e}", p.display())))?
                .flatten()
                .map(|e| e.path())
                .filter(is_scene)
                .collect();
            frames.sort();
            let first = scenes.len();
            scenes.extend(frames.iter().map(|f| Item {
                image: f.join("rgb.png"),
                name: format!("{}/{}", name(p), name(f)),
                scene: Some(f.clone()),
            }));
            sequences.push(Sequence {
                name: name(p),
                dir: p.clone(),
                items: first..scenes.len(),
            });
        }
        if !scenes.is_empty() {
            return Ok(Self {
                dir: dir.to_path_buf(),
                items: scenes,
                has_truth: true,
                sequences,
            });
        }
        let images: Vec<Item> = paths
            .iter()
            .filter(|p| {
                p.is_file()
                    && p.extension().is_some_and(|x| {
                        matches!(
                            x.to_string_lossy().to_lowercase().as_str(),
                            "png" | "jpg" | "jpeg"
                        )
                    })
            })
            .map(|p| Item {
                image: p.clone(),
                name: p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                scene: None,
            })
            .collect();
        if images.is_empty() {
            return Err(fail(
                "no scene folders (with scene.json and rgb.png) and no PNG/JPEG images in it: nothing to evaluate; make scenes with `troupe synth --category all --count 10 --seed 1 --out DIR`".into(),
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            items: images,
            has_truth: false,
            sequences: Vec::new(),
        })
    }
}
