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

/// The scenes or images to evaluate.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub items: Vec<Item>,
    /// Whether the items are synth scenes with ground truth.
    pub has_truth: bool,
}

impl Dataset {
    /// Lists `dir`: its sub-folders holding `scene.json` and `rgb.png` (in name order), else its
    /// PNG and JPEG images.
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
        let scenes: Vec<Item> = paths
            .iter()
            .filter(|p| p.join("scene.json").is_file() && p.join("rgb.png").is_file())
            .map(|p| Item {
                image: p.join("rgb.png"),
                name: p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                scene: Some(p.clone()),
            })
            .collect();
        if !scenes.is_empty() {
            return Ok(Self {
                dir: dir.to_path_buf(),
                items: scenes,
                has_truth: true,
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
        })
    }
}
