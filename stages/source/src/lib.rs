//! The source stage's work: finding image files and videos, and decoding them into RGB frames with
//! a camera.

pub mod video;

use std::path::{Path, PathBuf};

use image::{imageops::FilterType, ImageReader};
use troupe_schemas::{FrameInfo, PinholeCamera};

/// Source settings (the `config` table of a `troupe-source` stage).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// What to read, in this order: image files (PNG, JPEG), folders of images (in name order),
    /// video files (mp4, mov, mkv, webm, ...), camera devices (`/dev/video0`) and stream URLs
    /// (`rtsp://`, `udp://`, `http://`, ...). Everything goes out as one stream of frames.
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
    /// Optional file name, e.g. `"scene.json"`: each image's camera is read from the file of this
    /// name beside it (JSON with `fx`, `fy`, `cx`, `cy` at the top level or under `camera`, as
    /// `troupe synth` writes; `width` and `height`, when given, must match the image) instead of
    /// `fov_deg`. A missing or malformed file is an error naming it.
    pub intrinsics_file: Option<String>,
    /// Frames per second given to a sequence of still images, for their `time_ns` (videos carry
    /// their own timestamps).
    pub frame_rate: f32,
    /// The ffmpeg executable that decodes videos; by default `TROUPE_FFMPEG`, else the one PyPI
    /// `imageio-ffmpeg` put into `.venv`, else `ffmpeg` on `PATH`.
    pub ffmpeg: Option<PathBuf>,
    /// Of each video file: where to start (seconds into it) and how much to read (seconds; 0: to
    /// the end).
    pub start_s: f64,
    pub duration_s: f64,
    /// A video or stream that delivers no frame for this many seconds is reported as stalled and
    /// its stream ends.
    pub stall_timeout_s: f32,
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
            intrinsics_file: None,
            frame_rate: 30.0,
            ffmpeg: None,
            stall_timeout_s: 10.0,
            start_s: 0.0,
            duration_s: 0.0,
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
    #[error("{path}: {why} (the camera of {image}; `intrinsics_file` names this file)")]
    Intrinsics {
        path: PathBuf,
        image: PathBuf,
        why: String,
    },
}

/// Reads the camera of `image` (of `width` x `height` pixels as stored) from the file `name`
/// beside it (see [`SourceConfig::intrinsics_file`]).
pub fn read_intrinsics(
    image: &Path,
    name: &str,
    width: u32,
    height: u32,
) -> Result<PinholeCamera, SourceError> {
    let path = image.parent().unwrap_or(Path::new("")).join(name);
    let fail = |why: String| SourceError::Intrinsics {
        path: path.clone(),
        image: image.into(),
        why,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| fail(format!("cannot read: {e}")))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| fail(format!("not JSON: {e}")))?;
    let table = if json.get("fx").is_some() {
        &json
    } else {
        json.get("camera")
            .ok_or_else(|| fail("no `fx` at the top level and no `camera` object".into()))?
    };
    let number = |key: &str| -> Result<f64, SourceError> {
        table
            .get(key)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| fail(format!("`{key}` is missing or not a number")))
    };
    let (fx, fy, cx, cy) = (number("fx")?, number("fy")?, number("cx")?, number("cy")?);
    if !(fx > 0.0
        && fy > 0.0
        && fx.is_finite()
        && fy.is_finite()
        && cx.is_finite()
        && cy.is_finite())
    {
        return Err(fail(format!(
            "fx = {fx}, fy = {fy} must be positive, cx, cy finite"
        )));
    }
    for (key, size) in [("width", width), ("height", height)] {
        if let Some(v) = table.get(key) {
            if v.as_u64() != Some(size as u64) {
                return Err(fail(format!(
                    "`{key}` = {v} but the image is {width}x{height}"
                )));
            }
        }
    }
    Ok(PinholeCamera {
        fx: fx as f32,
        fy: fy as f32,
        cx: cx as f32,
        cy: cy as f32,
        width,
        height,
    })
}

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// The inputs that `paths` name, in order: files, URLs and devices as given, folders' images sorted
/// by name. A missing path is returned as an error entry, so that `skip` can go on past it.
pub fn list_inputs(paths: &[PathBuf]) -> Vec<Result<PathBuf, SourceError>> {
    let mut out = Vec::new();
    for p in paths {
        if video::is_url(p) {
            out.push(Ok(p.clone()));
        } else if p.is_dir() {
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
    let camera = frame_camera(path, config, (width, height), (w, h))?;
    let mut info = FrameInfo::rgb8(w, h, camera);
    info.source_bit_depth = source_bit_depth;
    Ok(Decoded {
        info,
        pixels: rgb.into_raw(),
        downscaled_from,
    })
}

/// The camera of a frame of `size` pixels decoded from `path`, which stores it at `stored` pixels:
/// from the config's `intrinsics_file` beside `path` (which describes the stored size; a downscaled
/// frame scales it), else a pinhole of `fov_deg`.
pub fn frame_camera(
    path: &Path,
    config: &SourceConfig,
    stored: (u32, u32),
    size: (u32, u32),
) -> Result<PinholeCamera, SourceError> {
    let ((width, height), (w, h)) = (stored, size);
    Ok(match &config.intrinsics_file {
        None => PinholeCamera::from_fov(w, h, config.fov_deg),
        Some(name) => {
            let c = read_intrinsics(path, name, width, height)?;
            let (sx, sy) = (w as f32 / width as f32, h as f32 / height as f32);
            PinholeCamera {
                fx: c.fx * sx,
                fy: c.fy * sy,
                cx: c.cx * sx,
                cy: c.cy * sy,
                width: w,
                height: h,
            }
        }
    })
}

impl SourceConfig {
    pub fn check(&self) -> Result<(), SourceError> {
        if self.paths.is_empty() {
            return Err(SourceError::Config(
                "`paths` is empty; give image files, folders, videos or stream URLs, e.g. `paths = [\"examples/basketball1.png\"]`".into(),
            ));
        }
        if !(self.frame_rate > 0.0 && self.frame_rate.is_finite()) {
            return Err(SourceError::Config(format!(
                "`frame_rate` = {} must be a positive number of frames per second (default 30)",
                self.frame_rate
            )));
        }
        if !(self.stall_timeout_s > 0.0 && self.stall_timeout_s.is_finite()) {
            return Err(SourceError::Config(format!(
                "`stall_timeout_s` = {} must be a positive number of seconds (default 10)",
                self.stall_timeout_s
            )));
        }
        if !(self.start_s >= 0.0
            && self.duration_s >= 0.0
            && (self.start_s + self.duration_s).is_finite())
        {
            return Err(SourceError::Config(format!(
                "`start_s` = {} and `duration_s` = {} must be 0 or more seconds",
                self.start_s, self.duration_s
            )));
        }
        if !(self.fov_deg > 1.0 && self.fov_deg < 179.0) {
            return Err(SourceError::Config(format!(
                "`fov_deg` = {} is not a field of view; give degrees between 1 and 179 (default 60)",
                self.fov_deg
            )));
        }
        if let Some(name) = &self.intrinsics_file {
            if name.is_empty() || Path::new(name).is_absolute() {
                return Err(SourceError::Config(format!(
                    "`intrinsics_file` = {name:?} must be a file name found beside each image, e.g. \"scene.json\""
                )));
            }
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

    #[test]
    fn intrinsics_come_from_the_file_beside_the_image() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rgb.png");
        image::RgbImage::new(64, 32).save(&path).unwrap();
        let mut c = config(2048, 250.0);
        c.intrinsics_file = Some("scene.json".into());
        // Missing file: named.
        let e = decode_image(&path, &c).unwrap_err().to_string();
        assert!(e.contains("scene.json") && e.contains("cannot read"), "{e}");
        // Under `camera`, as troupe synth writes it.
        std::fs::write(
            dir.path().join("scene.json"),
            r#"{"camera": {"width": 64, "height": 32, "fx": 50.5, "fy": 51, "cx": 31.5, "cy": 16.25}}"#,
        )
        .unwrap();
        let d = decode_image(&path, &c).unwrap();
        let cam = d.info.camera;
        assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (50.5, 51.0, 31.5, 16.25));
        // Downscaled: the camera scales with the image.
        let mut small = c.clone();
        small.max_side = 32;
        let d = decode_image(&path, &small).unwrap();
        assert_eq!(
            (d.info.camera.fx, d.info.camera.cx, d.info.camera.width),
            (25.25, 15.75, 32)
        );
        // At the top level; wrong size; malformed.
        std::fs::write(
            dir.path().join("k.json"),
            r#"{"fx": 10, "fy": 10, "cx": 1, "cy": 2}"#,
        )
        .unwrap();
        c.intrinsics_file = Some("k.json".into());
        assert_eq!(decode_image(&path, &c).unwrap().info.camera.fx, 10.0);
        std::fs::write(
            dir.path().join("k.json"),
            r#"{"fx": 10, "fy": 10, "cx": 1, "cy": 2, "width": 65}"#,
        )
        .unwrap();
        let e = decode_image(&path, &c).unwrap_err().to_string();
        assert!(e.contains("k.json") && e.contains("width"), "{e}");
        std::fs::write(dir.path().join("k.json"), r#"{"camera": {"fx": "a"}}"#).unwrap();
        let e = decode_image(&path, &c).unwrap_err().to_string();
        assert!(e.contains("k.json") && e.contains("`fx`"), "{e}");
        std::fs::write(dir.path().join("k.json"), "{").unwrap();
        let e = decode_image(&path, &c).unwrap_err().to_string();
        assert!(e.contains("k.json") && e.contains("not JSON"), "{e}");
    }
}
