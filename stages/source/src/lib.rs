//! The source stage's work: finding image files and decoding them into RGB frames with a camera.

use std::path::{Path, PathBuf};

use image::{imageops::FilterType, ImageReader};
use troupe_schemas::{FrameInfo, PinholeCamera};

/// Source settings (the `config` table of a `troupe-source` stage).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// Image files or folders of images (PNG, JPEG), read in this order; folders in name order.
    pub paths: Vec<PathBuf>,
    /// Horizontal field of view across the larger image side, degrees.
    pub fov_deg: f32,
    /// Larger images are downscaled so that their larger side is at most this many pixels.
    pub max_side: u32,
    /// Images of more megapixels than this are refused before decoding (memory guard).
    pub max_megapixels: f64,
    /// What a missing or unreadable image does: `fail` stops the run, `skip` warns and goes on.
    pub on_error: OnError,
    /// The stream id stamped on every frame.
    pub stream_id: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnError {
    Fail,
    Skip,
}

impl Default for SourceConfig {
    fn default() -> Self {
        Self {
            paths: Vec::new(),
            fov_deg: 60.0,
            max_side: 2048,
            max_megapixels: 250.0,
            on_error: OnError::Fail,
            stream_id: 0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{path}: no such file or folder")]
    Missing { path: PathBuf },
    #[error("{path}: cannot read: {why}")]
    Read { path: PathBuf, why: String },
    #[error("{path}: not a readable PNG or JPEG image: {why}")]
    Corrupt { path: PathBuf, why: String },
    #[error("{path}: {width}x{height} is {mp:.0} megapixels, more than `max_megapixels` = {max}; downscale it first or raise `max_megapixels`")]
    TooLarge {
        path: PathBuf,
        width: u32,
        height: u32,
        mp: f64,
        max: f64,
    },
    #[error("config: {0}")]
    Config(String),
}

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// The image files that `paths` name, in order: files as given, folders' images sorted by name.
/// A missing path is returned as an error entry, so that `skip` can go on past it.
pub fn list_images(paths: &[PathBuf]) -> Vec<Result<PathBuf, SourceError>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            match std::fs::read_dir(p) {
                Ok(entries) => {
                    let mut files: Vec<PathBuf> = entries
                        .flatten()
                        .map(|e| e.path())
                        .filter(|f| {
                            f.is_file()
                                && f.extension().is_some_and(|x| {
                                    IMAGE_EXTENSIONS
                                        .contains(&x.to_string_lossy().to_lowercase().as_str())
                                })
                        })
                        .collect();
                    files.sort();
                    out.extend(files.into_iter().map(Ok));
                }
                Err(e) => out.push(Err(SourceError::Read {
                    path: p.clone(),
                    why: e.to_string(),
                })),
            }
        } else if p.exists() {
            out.push(Ok(p.clone()));
        } else {
            out.push(Err(SourceError::Missing { path: p.clone() }));
        }
    }
    out
}

/// A decoded frame: RGB8 pixels and their camera.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub info: FrameInfo,
    pub pixels: Vec<u8>,
    /// Whether the image was downscaled to `max_side`.
    pub downscaled_from: Option<(u32, u32)>,
}

/// Decodes one image (8- or 16-bit, grey or colour) into RGB8, downscaled to `max_side`.
pub fn decode_image(path: &Path, config: &SourceConfig) -> Result<Decoded, SourceError> {
    let corrupt = |why: String| SourceError::Corrupt {
        path: path.into(),
        why,
    };
    // opened twice: once to read the size from the header, once to decode
    let open = || -> Result<ImageReader<std::io::BufReader<std::fs::File>>, SourceError> {
        let reader = ImageReader::open(path)
            .map_err(|e| SourceError::Read {
                path: path.into(),
                why: e.to_string(),
            })?
            .with_guessed_format()
            .map_err(|e| corrupt(e.to_string()))?;
        if reader.format().is_none() {
            return Err(corrupt("unknown image format".into()));
        }
        Ok(reader)
    };
    let (width, height) = open()?
        .into_dimensions()
        .map_err(|e| corrupt(e.to_string()))?;
    let mp = width as f64 * height as f64 / 1e6;
    if mp > config.max_megapixels {
        return Err(SourceError::TooLarge {
            path: path.into(),
            width,
            height,
            mp,
            max: config.max_megapixels,
        });
    }
    let mut reader = open()?;
    // the decoder's own guard, in line with ours (RGBA16 is the largest layout it may use)
    let mut limits = image::Limits::default();
    limits.max_alloc = Some((config.max_megapixels * 1e6 * 8.0) as u64 + (64 << 20));
    reader.limits(limits);
    let img = reader.decode().map_err(|e| corrupt(e.to_string()))?;
    let source_bit_depth = match img.color() {
        image::ColorType::L16
        | image::ColorType::La16
        | image::ColorType::Rgb16
        | image::ColorType::Rgba16 => 16,
        image::ColorType::Rgb32F | image::ColorType::Rgba32F => 32,
        _ => 8,
    };
    let mut rgb = img.to_rgb8();
    drop(img);
    let mut downscaled_from = None;
    let side = rgb.width().max(rgb.height());
    if config.max_side > 0 && side > config.max_side {
        let s = config.max_side as f64 / side as f64;
        let nw = ((rgb.width() as f64 * s).round() as u32).max(1);
        let nh = ((rgb.height() as f64 * s).round() as u32).max(1);
        downscaled_from = Some((rgb.width(), rgb.height()));
        rgb = image::imageops::resize(&rgb, nw, nh, FilterType::Triangle);
    }
    let (w, h) = rgb.dimensions();
    let mut info = FrameInfo::rgb8(w, h, PinholeCamera::from_fov(w, h, config.fov_deg));
    info.source_bit_depth = source_bit_depth;
    Ok(Decoded {
        info,
        pixels: rgb.into_raw(),
        downscaled_from,
    })
}

impl SourceConfig {
    pub fn check(&self) -> Result<(), SourceError> {
        if self.paths.is_empty() {
            return Err(SourceError::Config(
                "`paths` is empty; give image files or folders, e.g. `paths = [\"examples/basketball1.png\"]`".into(),
            ));
        }
        if !(self.fov_deg > 1.0 && self.fov_deg < 179.0) {
            return Err(SourceError::Config(format!(
                "`fov_deg` = {} is not a field of view; give degrees between 1 and 179 (default 60)",
                self.fov_deg
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(max_side: u32, max_megapixels: f64) -> SourceConfig {
        SourceConfig {
            paths: vec![PathBuf::from("x")],
            max_side,
            max_megapixels,
            ..Default::default()
        }
    }

    #[test]
    fn a_large_image_is_downscaled_and_a_huge_one_refused_before_decoding() {
        let dir = std::env::temp_dir().join(format!("troupe-source-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("wide.png");
        image::RgbImage::from_fn(5000, 100, |x, _| image::Rgb([x as u8, 0, 0]))
            .save(&path)
            .unwrap();
        let d = decode_image(&path, &config(2048, 250.0)).unwrap();
        assert_eq!((d.info.width, d.info.height), (2048, 41));
        assert_eq!(d.downscaled_from, Some((5000, 100)));
        assert_eq!(d.pixels.len(), 2048 * 41 * 3);
        // 0.5 megapixels against a limit of 0.1: refused from the header alone
        let e = decode_image(&path, &config(2048, 0.1)).unwrap_err();
        assert!(e.to_string().contains("5000x100"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_file_that_is_no_image_is_named() {
        let dir = std::env::temp_dir().join(format!("troupe-source-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notes.jpg");
        std::fs::write(&path, b"hello").unwrap();
        let e = decode_image(&path, &config(2048, 250.0)).unwrap_err();
        assert!(
            e.to_string().starts_with(&format!("{}:", path.display())),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
