//! Typed wrappers of the perception models in `models/perception/` (see its README): MoveNet
//! MultiPose (people, 17 COCO keypoints), BlazePose GHUM 3D full (33 landmarks, metric world landmarks,
//! the person's mask, on a square crop of one person) and selfie segmentation (person probability).
//!
//! Inputs are plain interleaved RGB bytes ([`RgbImage`]); all image coordinates are continuous pixel
//! coordinates (pixel `i` covers `[i, i + 1)`).

mod heatmaps;
mod resample;

use std::path::Path;

pub use heatmaps::{keypoint_heatmaps, rgb_crop};
pub use resample::{resample, Window};

use crate::{
    LoadError, OnnxModel, RunError, SessionOptions, TensorData, TensorInput, TensorOutput,
};

/// The command that makes the perception model files (from the repository root).
pub const MAKE_COMMAND: &str = "python3 tools/convert_models.py";
/// Folder of the perception models, relative to the repository root.
pub const MODELS_DIR: &str = "models/perception";
/// File name of MoveNet MultiPose Lightning.
pub const MOVENET_FILE: &str = "movenet_multipose.onnx";
/// File name of BlazePose GHUM 3D full.
pub const BLAZEPOSE_FILE: &str = "blazepose_full.onnx";
/// File name of selfie segmentation.
pub const SELFIE_FILE: &str = "selfie_segmentation.onnx";

/// Side of BlazePose's square input and mask, and of selfie segmentation's input and output.
pub const CROP_SIZE: usize = 256;

/// COCO-17 keypoint names, in MoveNet's order.
pub const COCO_KEYPOINTS: [&str; 17] = [
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

/// The COCO-17 skeleton: pairs of indices into [`COCO_KEYPOINTS`].
pub const COCO_SKELETON: [(usize, usize); 16] = [
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 4),
    (5, 6),
    (5, 7),
    (7, 9),
    (6, 8),
    (8, 10),
    (5, 11),
    (6, 12),
    (11, 12),
    (11, 13),
    (13, 15),
    (12, 14),
    (14, 16),
];

/// BlazePose's 33 landmark names, in its order.
pub const BLAZEPOSE_LANDMARKS: [&str; 33] = [
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
];

/// An RGB buffer does not match its stated size.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("RGB image of {width}x{height} needs {} bytes (width x height x 3), got {len}", width * height * 3)]
    Size {
        width: usize,
        height: usize,
        len: usize,
    },
    #[error("image is empty ({width}x{height})")]
    Empty { width: usize, height: usize },
}

/// A borrowed 8-bit RGB image, row-major, interleaved.
#[derive(Debug, Clone, Copy)]
pub struct RgbImage<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
}

impl<'a> RgbImage<'a> {
    /// Checks that `data` holds `width * height * 3` bytes.
    pub fn new(data: &'a [u8], width: usize, height: usize) -> Result<Self, ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty { width, height });
        }
        if data.len() != width * height * 3 {
            return Err(ImageError::Size {
                width,
                height,
                len: data.len(),
            });
        }
        Ok(Self {
            data,
            width,
            height,
        })
    }

    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }
}

/// An axis-aligned box in image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundingBox {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

impl BoundingBox {
    pub fn width(&self) -> f32 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> f32 {
        self.y1 - self.y0
    }

    pub fn area(&self) -> f32 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    /// Intersection over union with another box.
    pub fn iou(&self, other: &BoundingBox) -> f32 {
        let w = self.x1.min(other.x1) - self.x0.max(other.x0);
        let h = self.y1.min(other.y1) - self.y0.max(other.y0);
        let inter = w.max(0.0) * h.max(0.0);
        let union = self.area() + other.area() - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }

    /// Whether the point lies inside the box grown by `margin` pixels on every side.
    pub fn contains(&self, x: f32, y: f32, margin: f32) -> bool {
        x >= self.x0 - margin
            && x <= self.x1 + margin
            && y >= self.y0 - margin
            && y <= self.y1 + margin
    }
}

/// A 2D keypoint in image pixels with its confidence in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    pub score: f32,
}

/// One person found by MoveNet.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// Box in image pixels, clamped to the image.
    pub bbox: BoundingBox,
    /// COCO-17 keypoints in image pixels, in [`COCO_KEYPOINTS`] order.
    pub keypoints: [Keypoint; 17],
    /// Person score in [0, 1].
    pub score: f32,
}

/// MoveNet's input size: the image's longer side is scaled to this, the other side keeps the aspect
/// ratio, and both are padded (right / bottom, zeros) to multiples of 32.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MoveNetSize {
    /// 256: MoveNet's native size, best for people that fill much of the image.
    #[default]
    S256,
    /// 512: for small, distant people; large people may be split in parts.
    S512,
}

impl MoveNetSize {
    pub fn pixels(self) -> usize {
        match self {
            MoveNetSize::S256 => 256,
            MoveNetSize::S512 => 512,
        }
    }
}

/// How MoveNet's raw detections become people.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveNetOptions {
    pub size: MoveNetSize,
    /// People below this score are dropped, unless the weak-person rule below keeps them.
    pub min_person_score: f32,
    /// A person scored below `min_person_score` but at least `weak_person_score` is kept when at
    /// least `weak_person_keypoints` of its 17 keypoints score `weak_keypoint_score` or more (0:
    /// never). MoveNet scores a person seen from behind or cut by the border low even when most of
    /// its joints are found; the rows it scores low without people have few confident keypoints.
    pub weak_person_score: f32,
    pub weak_person_keypoints: usize,
    pub weak_keypoint_score: f32,
    /// Of two people whose boxes overlap by more than this IoU, the lower-scored is dropped.
    pub max_overlap: f32,
}

impl Default for MoveNetOptions {
    fn default() -> Self {
        Self {
            size: MoveNetSize::S256,
            min_person_score: 0.15,
            weak_person_score: 0.05,
            weak_person_keypoints: 0,
            weak_keypoint_score: 0.3,
            max_overlap: 0.5,
        }
    }
}

/// MoveNet MultiPose Lightning: at most 6 people per image, each with a box and 17 keypoints.
#[derive(Debug)]
pub struct MoveNet {
    model: OnnxModel,
    options: MoveNetOptions,
}

/// Maximum number of people MoveNet MultiPose returns.
pub const MOVENET_MAX_PEOPLE: usize = 6;

impl MoveNet {
    /// Loads MoveNet from `path` (usually `models/perception/movenet_multipose.onnx`).
    pub fn load(
        path: impl AsRef<Path>,
        size: MoveNetSize,
        session: &SessionOptions,
    ) -> Result<Self, LoadError> {
        Self::with_options(
            path,
            MoveNetOptions {
                size,
                ..MoveNetOptions::default()
            },
            session,
        )
    }

    pub fn with_options(
        path: impl AsRef<Path>,
        options: MoveNetOptions,
        session: &SessionOptions,
    ) -> Result<Self, LoadError> {
        Ok(Self {
            model: OnnxModel::load(path, MAKE_COMMAND, session)?,
            options,
        })
    }

    pub fn options(&self) -> &MoveNetOptions {
        &self.options
    }

    /// The people in `image`, best first.
    pub fn detect(&mut self, image: RgbImage<'_>) -> Result<Vec<Person>, RunError> {
        let (w, h) = (image.width as f32, image.height as f32);
        let target = self.options.size.pixels() as f32;
        let scale = target / w.max(h);
        let new_w = ((w * scale).round() as usize).max(1);
        let new_h = ((h * scale).round() as usize).max(1);
        let pad_w = new_w.div_ceil(32) * 32;
        let pad_h = new_h.div_ceil(32) * 32;
        let resized = resample(
            image.data,
            image.width,
            image.height,
            3,
            Window {
                left: 0.0,
                top: 0.0,
                width: w,
                height: h,
            },
            new_w,
            new_h,
        );
        let mut input = vec![0u8; pad_w * pad_h * 3];
        for y in 0..new_h {
            for x in 0..new_w * 3 {
                input[y * pad_w * 3 + x] =
                    resized[y * new_w * 3 + x].round().clamp(0.0, 255.0) as u8;
            }
        }
        let shape = [1, pad_h, pad_w, 3];
        let outputs = self.model.run(&[TensorInput {
            shape: &shape,
            data: TensorData::U8(&input),
        }])?;
        let raw = single_output(&self.model, &outputs, &[1, MOVENET_MAX_PEOPLE, 56])?;
        // normalised input coordinates -> image pixels
        let to_x = |v: f32| v * pad_w as f32 * w / new_w as f32;
        let to_y = |v: f32| v * pad_h as f32 * h / new_h as f32;
        let o = &self.options;
        let kept_score = |row: &[f32]| {
            row[55] >= o.min_person_score
                || (o.weak_person_keypoints > 0
                    && row[55] >= o.weak_person_score
                    && (0..17)
                        .filter(|k| row[3 * k + 2] >= o.weak_keypoint_score)
                        .count()
                        >= o.weak_person_keypoints)
        };
        let mut people: Vec<Person> = raw
            .data
            .chunks_exact(56)
            .filter(|row| kept_score(row))
            .map(|row| {
                let keypoints = std::array::from_fn(|k| Keypoint {
                    x: to_x(row[3 * k + 1]),
                    y: to_y(row[3 * k]),
                    score: row[3 * k + 2],
                });
                let bbox = BoundingBox {
                    x0: to_x(row[52]).clamp(0.0, w),
                    y0: to_y(row[51]).clamp(0.0, h),
                    x1: to_x(row[54]).clamp(0.0, w),
                    y1: to_y(row[53]).clamp(0.0, h),
                };
                Person {
                    bbox,
                    keypoints,
                    score: row[55],
                }
            })
            .collect();
        people.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut kept: Vec<Person> = Vec::with_capacity(people.len());
        for person in people {
            if kept
                .iter()
                .all(|k| k.bbox.iou(&person.bbox) <= self.options.max_overlap)
            {
                kept.push(person);
            }
        }
        Ok(kept)
    }
}

fn single_output<'o>(
    model: &OnnxModel,
    outputs: &'o [TensorOutput],
    shape: &[usize],
) -> Result<&'o TensorOutput, RunError> {
    let hits: Vec<&TensorOutput> = outputs.iter().filter(|o| o.shape == shape).collect();
    match hits.as_slice() {
        [one] => Ok(one),
        _ => Err(RunError::Output {
            model: model.name().to_string(),
            message: format!(
                "expected one output of shape {shape:?}, got shapes {:?}",
                outputs.iter().map(|o| &o.shape).collect::<Vec<_>>()
            ),
        }),
    }
}

/// A square region of an image that becomes a `size` x `size` model input: the image's
/// `[left, left + side) x [top, top + side)`, zero outside the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SquareCrop {
    pub left: f32,
    pub top: f32,
    pub side: f32,
    pub size: usize,
}

impl SquareCrop {
    /// The square centred on `bbox` whose side is the box's longer side grown by `padding` of it on each
    /// side (0.25: 1.5 times the longer side), resized to `size`.
    pub fn around(bbox: &BoundingBox, padding: f32, size: usize) -> Self {
        let side = (bbox.width().max(bbox.height()) * (1.0 + 2.0 * padding)).max(1.0);
        let cx = (bbox.x0 + bbox.x1) / 2.0;
        let cy = (bbox.y0 + bbox.y1) / 2.0;
        Self {
            left: cx - side / 2.0,
            top: cy - side / 2.0,
            side,
            size,
        }
    }

    /// The crop as `size * size * 3` floats in [0, 1] (RGB interleaved), BlazePose's input.
    pub fn extract(&self, image: RgbImage<'_>) -> Vec<f32> {
        let window = Window {
            left: self.left,
            top: self.top,
            width: self.side,
            height: self.side,
        };
        let mut out = resample(
            image.data,
            image.width,
            image.height,
            3,
            window,
            self.size,
            self.size,
        );
        for v in &mut out {
            *v /= 255.0;
        }
        out
    }

    /// A point in crop pixels -> image pixels.
    pub fn to_image(&self, x: f32, y: f32) -> (f32, f32) {
        let s = self.side / self.size as f32;
        (self.left + x * s, self.top + y * s)
    }

    /// A point in image pixels -> crop pixels.
    pub fn from_image(&self, x: f32, y: f32) -> (f32, f32) {
        let s = self.size as f32 / self.side;
        ((x - self.left) * s, (y - self.top) * s)
    }

    /// A `size` x `size` mask of this crop resampled onto the whole image (`width` x `height`), zero
    /// outside the crop.
    pub fn mask_to_image(&self, mask: &[f32], width: usize, height: usize) -> Mask {
        let s = self.size as f32 / self.side;
        let window = Window {
            left: -self.left * s,
            top: -self.top * s,
            width: width as f32 * s,
            height: height as f32 * s,
        };
        Mask {
            width,
            height,
            data: resample(mask, self.size, self.size, 1, window, width, height),
        }
    }
}

/// A single-channel probability image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Mask {
    /// The value of pixel (`x`, `y`), or `None` outside the mask.
    pub fn get(&self, x: usize, y: usize) -> Option<f32> {
        if x < self.width && y < self.height {
            self.data.get(y * self.width + x).copied()
        } else {
            None
        }
    }

    /// The value of the pixel holding the point (`x`, `y`) in continuous pixel coordinates, clamped to
    /// the mask (0 for an empty mask).
    pub fn at(&self, x: f32, y: f32) -> f32 {
        let clamp = |v: f32, n: usize| (v.max(0.0) as usize).min(n.saturating_sub(1));
        self.get(clamp(x, self.width), clamp(y, self.height))
            .unwrap_or(0.0)
    }
}

/// One BlazePose landmark. `x`, `y` in pixels (of the crop, or of the image after
/// [`PoseLandmarks::to_image`]); `z` depth relative to the hips in the same pixel scale; `visibility` and
/// `presence` probabilities in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landmark {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub visibility: f32,
    pub presence: f32,
}

/// BlazePose's output for one person crop.
#[derive(Debug, Clone)]
pub struct PoseLandmarks {
    /// 33 landmarks in crop pixels ([`BLAZEPOSE_LANDMARKS`] order).
    pub landmarks: [Landmark; 33],
    /// 33 world landmarks in metres, origin between the hips, axes as the image's (x right, y down) and
    /// z growing away from the camera (MediaPipe's world landmarks).
    pub world: [[f32; 3]; 33],
    /// Probability that a person is in the crop.
    pub presence: f32,
    /// `CROP_SIZE` x `CROP_SIZE` probability that a pixel of the crop belongs to this person.
    pub mask: Vec<f32>,
}

impl PoseLandmarks {
    /// The landmarks mapped from `crop` pixels to image pixels (`z` scaled alike).
    pub fn to_image(&self, crop: &SquareCrop) -> [Landmark; 33] {
        let s = crop.side / crop.size as f32;
        self.landmarks.map(|l| {
            let (x, y) = crop.to_image(l.x, l.y);
            Landmark {
                x,
                y,
                z: l.z * s,
                ..l
            }
        })
    }
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// BlazePose GHUM 3D (full): landmarks, world landmarks and the mask of one person in a square crop.
#[derive(Debug)]
pub struct BlazePose {
    model: OnnxModel,
}

impl BlazePose {
    /// Loads BlazePose from `path` (usually `models/perception/blazepose_full.onnx`).
    pub fn load(path: impl AsRef<Path>, session: &SessionOptions) -> Result<Self, LoadError> {
        Ok(Self {
            model: OnnxModel::load(path, MAKE_COMMAND, session)?,
        })
    }

    /// Runs on a `CROP_SIZE` x `CROP_SIZE` x 3 crop in [0, 1] ([`SquareCrop::extract`]).
    pub fn estimate(&mut self, crop: &[f32]) -> Result<PoseLandmarks, RunError> {
        let shape = [1, CROP_SIZE, CROP_SIZE, 3];
        let outputs = self.model.run(&[TensorInput {
            shape: &shape,
            data: TensorData::F32(crop),
        }])?;
        let raw = single_output(&self.model, &outputs, &[1, 195])?;
        let world = single_output(&self.model, &outputs, &[1, 117])?;
        let presence = single_output(&self.model, &outputs, &[1, 1])?;
        let mask = single_output(&self.model, &outputs, &[1, CROP_SIZE, CROP_SIZE, 1])?;
        Ok(PoseLandmarks {
            landmarks: std::array::from_fn(|i| {
                let r = &raw.data[5 * i..5 * i + 5];
                Landmark {
                    x: r[0],
                    y: r[1],
                    z: r[2],
                    visibility: sigmoid(r[3]),
                    presence: sigmoid(r[4]),
                }
            }),
            world: std::array::from_fn(|i| {
                [
                    world.data[3 * i],
                    world.data[3 * i + 1],
                    world.data[3 * i + 2],
                ]
            }),
            presence: presence.data[0],
            mask: mask.data.iter().map(|&v| sigmoid(v)).collect(),
        })
    }

    /// Crops the person in `bbox` (square, padded by 25% of its longer side on each side) and runs.
    pub fn estimate_in_image(
        &mut self,
        image: RgbImage<'_>,
        bbox: &BoundingBox,
    ) -> Result<(SquareCrop, PoseLandmarks), RunError> {
        let crop = SquareCrop::around(bbox, 0.25, CROP_SIZE);
        let pose = self.estimate(&crop.extract(image))?;
        Ok((crop, pose))
    }
}

/// MediaPipe selfie segmentation (general, 256 x 256): probability that a pixel shows a person.
#[derive(Debug)]
pub struct SelfieSegmentation {
    model: OnnxModel,
}

impl SelfieSegmentation {
    /// Loads selfie segmentation from `path` (usually `models/perception/selfie_segmentation.onnx`).
    pub fn load(path: impl AsRef<Path>, session: &SessionOptions) -> Result<Self, LoadError> {
        Ok(Self {
            model: OnnxModel::load(path, MAKE_COMMAND, session)?,
        })
    }

    /// Runs on a `CROP_SIZE` x `CROP_SIZE` x 3 input in [0, 1]; returns `CROP_SIZE` x `CROP_SIZE`
    /// probabilities.
    pub fn run(&mut self, input: &[f32]) -> Result<Vec<f32>, RunError> {
        let shape = [1, CROP_SIZE, CROP_SIZE, 3];
        let outputs = self.model.run(&[TensorInput {
            shape: &shape,
            data: TensorData::F32(input),
        }])?;
        Ok(
            single_output(&self.model, &outputs, &[1, CROP_SIZE, CROP_SIZE, 1])?
                .data
                .clone(),
        )
    }

    /// The person probability of every pixel of `image`. The image is centred in a square (zero
    /// padding, aspect ratio kept) resized to the model's input, and the result mapped back.
    pub fn segment(&mut self, image: RgbImage<'_>) -> Result<Mask, RunError> {
        let whole = BoundingBox {
            x0: 0.0,
            y0: 0.0,
            x1: image.width as f32,
            y1: image.height as f32,
        };
        let square = SquareCrop::around(&whole, 0.0, CROP_SIZE);
        let probability = self.run(&square.extract(image))?;
        Ok(square.mask_to_image(&probability, image.width, image.height))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_crop_maps_points_both_ways_and_masks_back_to_the_image() {
        let bbox = BoundingBox {
            x0: 100.0,
            y0: 50.0,
            x1: 140.0,
            y1: 130.0,
        };
        let crop = SquareCrop::around(&bbox, 0.25, 256);
        assert!(
            (crop.side - 120.0).abs() < 1e-4
                && (crop.left - 60.0).abs() < 1e-4
                && (crop.top - 30.0).abs() < 1e-4
        );
        let (x, y) = crop.from_image(120.0, 90.0);
        assert!((x - 128.0).abs() < 1e-3 && (y - 128.0).abs() < 1e-3);
        let (bx, by) = crop.to_image(x, y);
        assert!((bx - 120.0).abs() < 1e-3 && (by - 90.0).abs() < 1e-3);
        let mask = crop.mask_to_image(&vec![1.0; 256 * 256], 320, 240);
        assert!(
            (mask.at(120.0, 90.0) - 1.0).abs() < 1e-5 && (mask.at(61.0, 31.0) - 1.0).abs() < 1e-5
        );
        assert_eq!(mask.at(59.0, 90.0), 0.0);
        assert_eq!(mask.at(200.0, 90.0), 0.0);
        assert_eq!(mask.get(320, 0), None);
        // a mask buffer of the wrong length is read as far as it goes, without panicking
        let short = crop.mask_to_image(&[1.0; 10], 320, 240);
        assert_eq!(short.data.len(), 320 * 240);
    }

    #[test]
    fn overlap_of_boxes() {
        let a = BoundingBox {
            x0: 0.0,
            y0: 0.0,
            x1: 2.0,
            y1: 2.0,
        };
        let b = BoundingBox {
            x0: 1.0,
            y0: 0.0,
            x1: 3.0,
            y1: 2.0,
        };
        assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(
            a.iou(&BoundingBox {
                x0: 5.0,
                y0: 5.0,
                x1: 6.0,
                y1: 6.0
            }),
            0.0
        );
    }
}
