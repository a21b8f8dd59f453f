//! The input of the learned contact estimator (issue 13; the paper's f_Contact, f_CS and f_sig):
//! for a pair of people, the image, both people's part masks and both people's keypoints in one
//! square window around the two. The network renders the keypoint heatmaps itself from the
//! keypoints, so that the training data (`examples/evaluate.rs --write-pairs`) and this stage feed
//! it the same thing from one function, [`pair_input`].

use std::path::Path;

use troupe_nn::{LoadError, OnnxModel, RunError, SessionOptions, TensorData, TensorInput};
use troupe_schemas::REGION_COUNT;

use crate::PairContact;

/// The command that makes the model file, quoted when it is missing.
pub const MAKE_COMMAND: &str =
    "python3 tools/train_contact.py --make-data DATA && python3 tools/train_contact.py --data DATA";

/// Side of the window, pixels.
pub const INPUT_SIZE: usize = 128;
/// Margin around the union of the two boxes, as a share of its larger side.
pub const WINDOW_MARGIN: f32 = 0.1;

/// What the window needs of one person, in frame pixels.
#[derive(Debug, Clone, Copy)]
pub struct PersonView<'a> {
    /// x0, y0, x1, y1.
    pub bbox: [f32; 4],
    /// Frame-sized part mask: region + 1, 0 where the person is not.
    pub part_mask: &'a [u8],
    /// The 17 COCO keypoints: x, y, score.
    pub keypoints: &'a [[f32; 3]; 17],
}

/// A square window of the frame: left, top and side, frame pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub left: f32,
    pub top: f32,
    pub side: f32,
}

impl Window {
    /// The square around both boxes, centred on their union, with [`WINDOW_MARGIN`].
    pub fn around(a: [f32; 4], b: [f32; 4]) -> Self {
        let (x0, y0) = (a[0].min(b[0]), a[1].min(b[1]));
        let (x1, y1) = (a[2].max(b[2]), a[3].max(b[3]));
        let side = ((x1 - x0).max(y1 - y0) * (1.0 + 2.0 * WINDOW_MARGIN)).max(1.0);
        Self {
            left: 0.5 * (x0 + x1) - 0.5 * side,
            top: 0.5 * (y0 + y1) - 0.5 * side,
            side,
        }
    }

    /// Frame pixel (column, row) that window pixel (`i`, `j`) samples, or None outside the frame.
    fn source(&self, i: usize, j: usize, width: usize, height: usize) -> Option<usize> {
        let scale = self.side / INPUT_SIZE as f32;
        let x = (self.left + (i as f32 + 0.5) * scale).floor();
        let y = (self.top + (j as f32 + 0.5) * scale).floor();
        (x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height)
            .then(|| y as usize * width + x as usize)
    }

    /// A frame point in window pixels.
    pub fn to_window(&self, x: f32, y: f32) -> [f32; 2] {
        let scale = INPUT_SIZE as f32 / self.side;
        [(x - self.left) * scale, (y - self.top) * scale]
    }
}

/// The network's input for one pair: `rgb` (INPUT_SIZE² x 3, row-major, 0 outside the frame),
/// `parts` (2 x INPUT_SIZE², region + 1, 0 background), `keypoints` (2 x 17 x (x, y, score),
/// window pixels).
#[derive(Debug, Clone, PartialEq)]
pub struct PairInput {
    pub window: Window,
    pub rgb: Vec<u8>,
    pub parts: Vec<u8>,
    pub keypoints: [[[f32; 3]; 17]; 2],
}

/// The window around `a` and `b` of the `width` x `height` RGB frame, nearest-pixel sampled.
pub fn pair_input(
    frame: &[u8],
    width: usize,
    height: usize,
    a: &PersonView<'_>,
    b: &PersonView<'_>,
) -> PairInput {
    let window = Window::around(a.bbox, b.bbox);
    let n = INPUT_SIZE * INPUT_SIZE;
    let mut rgb = vec![0u8; n * 3];
    let mut parts = vec![0u8; 2 * n];
    for j in 0..INPUT_SIZE {
        for i in 0..INPUT_SIZE {
            let Some(s) = window.source(i, j, width, height) else {
                continue;
            };
            let d = j * INPUT_SIZE + i;
            if let Some(px) = frame.get(3 * s..3 * s + 3) {
                rgb[3 * d..3 * d + 3].copy_from_slice(px);
            }
            parts[d] = a.part_mask.get(s).copied().unwrap_or(0);
            parts[n + d] = b.part_mask.get(s).copied().unwrap_or(0);
        }
    }
    let keypoints = [a, b].map(|p| {
        p.keypoints.map(|[x, y, score]| {
            let [u, v] = window.to_window(x, y);
            [u, v, score]
        })
    });
    PairInput {
        window,
        rgb,
        parts,
        keypoints,
    }
}

/// The trained network (`models/contact/contact_net.onnx`, made by `tools/train_contact.py`):
/// inputs `rgb` (pairs x 3 x S x S, 0-1), `parts` (pairs x 2 x S x S, region + 1) and `keypoints`
/// (pairs x 2 x 17 x 3); outputs the probabilities `contact` (pairs), `segmentation` (pairs x 2 x
/// 75) and `signature` (pairs x 75 x 75).
pub struct LearnedEstimator {
    model: OnnxModel,
}

impl LearnedEstimator {
    pub fn load(path: &Path, threads: usize) -> Result<Self, LoadError> {
        Ok(Self {
            model: OnnxModel::load(path, MAKE_COMMAND, &SessionOptions::with_threads(threads))?,
        })
    }

    /// Every pair of `people` (person id and view, in the `width` x `height` RGB `frame`), in one
    /// batch. The signature's row maxima are not the segmentation here: f_CS predicts it.
    pub fn estimate_all(
        &mut self,
        frame: &[u8],
        width: usize,
        height: usize,
        people: &[(u32, PersonView<'_>)],
    ) -> Result<Vec<PairContact>, RunError> {
        let mut pairs = Vec::new();
        for i in 0..people.len() {
            for j in i + 1..people.len() {
                pairs.push((i, j));
            }
        }
        if pairs.is_empty() {
            return Ok(Vec::new());
        }
        let n = INPUT_SIZE * INPUT_SIZE;
        let b = pairs.len();
        let (mut rgb, mut parts, mut keypoints) = (
            Vec::with_capacity(b * 3 * n),
            Vec::with_capacity(b * 2 * n),
            Vec::with_capacity(b * 2 * 17 * 3),
        );
        for &(i, j) in &pairs {
            let input = pair_input(frame, width, height, &people[i].1, &people[j].1);
            // interleaved RGB -> planes, 0-1
            for c in 0..3 {
                rgb.extend((0..n).map(|d| input.rgb[3 * d + c] as f32 / 255.0));
            }
            parts.extend(input.parts.iter().map(|&v| v as f32));
            keypoints.extend(input.keypoints.iter().flatten().flatten());
        }
        let s = INPUT_SIZE;
        let outputs = self.model.run(&[
            TensorInput {
                shape: &[b, 3, s, s],
                data: TensorData::F32(&rgb),
            },
            TensorInput {
                shape: &[b, 2, s, s],
                data: TensorData::F32(&parts),
            },
            TensorInput {
                shape: &[b, 2, 17, 3],
                data: TensorData::F32(&keypoints),
            },
        ])?;
        let output = |name: &str, len: usize| -> Result<&[f32], RunError> {
            outputs
                .iter()
                .find(|o| o.name == name && o.data.len() == b * len)
                .map(|o| o.data.as_slice())
                .ok_or_else(|| RunError::Output {
                    model: self.model.name().to_string(),
                    message: format!(
                        "expected an output {name} of {b} x {len} values, got {}",
                        outputs
                            .iter()
                            .map(|o| format!("{} {:?}", o.name, o.shape))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                })
        };
        let r = REGION_COUNT;
        let contact = output("contact", 1)?;
        let segmentation = output("segmentation", 2 * r)?;
        let signature = output("signature", r * r)?;
        Ok(pairs
            .iter()
            .enumerate()
            .map(|(k, &(i, j))| {
                let seg = &segmentation[k * 2 * r..(k + 1) * 2 * r];
                let mut signature = signature[k * r * r..(k + 1) * r * r].to_vec();
                give_touching_pairs_a_region_pair(contact[k], &mut signature);
                PairContact {
                    person_a: people[i].0,
                    person_b: people[j].0,
                    probability: contact[k],
                    segmentation_a: std::array::from_fn(|q| seg[q]),
                    segmentation_b: std::array::from_fn(|q| seg[r + q]),
                    signature,
                    distance: Vec::new(),
                    adjacency: Vec::new(),
                }
            })
            .collect())
    }
}

/// f_Contact decides whether a pair touches, f_sig where. When f_Contact says yes (`probability`
/// at least 0.5) but no signature entry reaches 0.5, the most likely region pair is raised to the
/// pair's probability: a touching pair always names where (refinement and `troupe eval` read the
/// region pairs; without one, a pair the network found touching would count as not touching).
fn give_touching_pairs_a_region_pair(probability: f32, signature: &mut [f32]) {
    if probability < 0.5 {
        return;
    }
    if let Some(best) = signature.iter_mut().max_by(|x, y| x.total_cmp(y)) {
        if *best < 0.5 {
            *best = probability;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_touching_pair_names_its_most_likely_region_pair() {
        let mut sig = vec![0.1f32; 9];
        sig[5] = 0.3;
        give_touching_pairs_a_region_pair(0.8, &mut sig);
        assert_eq!(sig[5], 0.8);
        assert_eq!(sig.iter().filter(|&&v| v >= 0.5).count(), 1);
        // not touching, or already naming a region pair: unchanged
        let mut apart = vec![0.1f32; 9];
        give_touching_pairs_a_region_pair(0.4, &mut apart);
        assert!(apart.iter().all(|&v| v == 0.1));
        let mut named = vec![0.1f32; 9];
        named[2] = 0.6;
        named[7] = 0.45;
        let before = named.clone();
        give_touching_pairs_a_region_pair(0.9, &mut named);
        assert_eq!(named, before);
    }

    #[test]
    fn the_window_holds_both_people_and_maps_their_pixels_and_keypoints() {
        let (w, h) = (200usize, 100usize);
        // frame: red channel = column, green = row
        let frame: Vec<u8> = (0..w * h)
            .flat_map(|p| [(p % w) as u8, (p / w) as u8, 7])
            .collect();
        let mut mask_a = vec![0u8; w * h];
        let mut mask_b = vec![0u8; w * h];
        // 3 x 3 labels around each keypoint: a window pixel (1.125 frame pixels) samples one of them
        for d in [0, 1, 2] {
            for e in [0, 1, 2] {
                mask_a[(49 + d) * w + 29 + e] = 5;
                mask_b[(59 + d) * w + 119 + e] = 9;
            }
        }
        let kp_a = [[30.0, 50.0, 0.9]; 17];
        let kp_b = [[120.0, 60.0, 0.8]; 17];
        let a = PersonView {
            bbox: [20.0, 20.0, 60.0, 90.0],
            part_mask: &mask_a,
            keypoints: &kp_a,
        };
        let b = PersonView {
            bbox: [100.0, 30.0, 140.0, 95.0],
            part_mask: &mask_b,
            keypoints: &kp_b,
        };
        let input = pair_input(&frame, w, h, &a, &b);
        // union 20..140 x 20..95: side 120 * 1.2 = 144, centred on (80, 57.5)
        assert_eq!(
            input.window,
            Window {
                left: 8.0,
                top: -14.5,
                side: 144.0
            }
        );
        // each keypoint's window pixel samples the frame within a pixel of it
        let n = INPUT_SIZE * INPUT_SIZE;
        for (p, kp) in [(0usize, kp_a[0]), (1, kp_b[0])] {
            let [u, v, s] = input.keypoints[p][0];
            assert!((s - kp[2]).abs() < 1e-6);
            let d = v.floor() as usize * INPUT_SIZE + u.floor() as usize;
            assert!((input.rgb[3 * d] as f32 - kp[0]).abs() <= 1.0, "person {p}");
            assert!(
                (input.rgb[3 * d + 1] as f32 - kp[1]).abs() <= 1.0,
                "person {p}"
            );
            assert_eq!(input.parts[p * n + d], if p == 0 { 5 } else { 9 });
        }
        // rows above the frame are black, and each person's labels stay in its own plane
        assert_eq!(&input.rgb[..3], &[0, 0, 0]);
        assert!(input.parts[..n].iter().all(|&v| v == 0 || v == 5));
        assert!(input.parts[n..].iter().all(|&v| v == 0 || v == 9));
    }
}
