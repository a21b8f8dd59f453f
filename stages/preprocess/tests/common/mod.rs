//! Shared helpers: the repository root, images, one loaded preprocessor for all tests of a binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};

use troupe_preprocess::{FrameResult, PreprocessConfig, Preprocessor};
use troupe_schemas::PinholeCamera;

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub struct Rgb {
    pub data: Vec<u8>,
    pub width: usize,
    pub height: usize,
}

pub fn open(path: &Path) -> Rgb {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    let (width, height) = (img.width() as usize, img.height() as usize);
    Rgb {
        data: img.into_raw(),
        width,
        height,
    }
}

/// The camera the source stage gives an image with `fov_deg = 60` (as in `graph/graphs/image.toml`).
pub fn camera(img: &Rgb) -> PinholeCamera {
    PinholeCamera::from_fov(img.width as u32, img.height as u32, 60.0)
}

pub fn preprocessor(movenet_size: u32) -> MutexGuard<'static, Preprocessor> {
    static S256: OnceLock<Mutex<Preprocessor>> = OnceLock::new();
    static S512: OnceLock<Mutex<Preprocessor>> = OnceLock::new();
    let cell = if movenet_size == 512 { &S512 } else { &S256 };
    cell.get_or_init(|| {
        let config = PreprocessConfig {
            movenet_size,
            ..PreprocessConfig::default()
        };
        Mutex::new(Preprocessor::load(config, &repo()).unwrap_or_else(|e| panic!("{e}")))
    })
    .lock()
    .unwrap_or_else(|p| p.into_inner())
}

pub fn process(img: &Rgb, movenet_size: u32) -> FrameResult {
    preprocessor(movenet_size)
        .process(&img.data, img.width, img.height, camera(img))
        .unwrap_or_else(|e| panic!("{e}"))
}
