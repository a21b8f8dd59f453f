//! Keypoint heatmaps (one Gaussian per keypoint) and the person's RGB crop, both over the same square
//! crop of the person.

use super::{RgbImage, SquareCrop};

/// `17 x size x size` heatmaps in [0, 1]: keypoint k (image pixels) becomes a Gaussian of standard
/// deviation `sigma` heatmap pixels centred on its place in `crop`; keypoints below `min_score` give an
/// all-zero map.
pub fn keypoint_heatmaps(
    keypoints: &[[f32; 3]; 17],
    crop: &SquareCrop,
    size: usize,
    sigma: f32,
    min_score: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; 17 * size * size];
    let to_map = size as f32 / crop.side;
    let inv = 1.0 / (2.0 * sigma * sigma);
    for (k, kp) in keypoints.iter().enumerate() {
        if kp[2] < min_score {
            continue;
        }
        // continuous coordinates: heatmap pixel i covers [i, i + 1), its centre is i + 0.5
        let cx = (kp[0] - crop.left) * to_map;
        let cy = (kp[1] - crop.top) * to_map;
        let map = &mut out[k * size * size..(k + 1) * size * size];
        for y in 0..size {
            let dy = y as f32 + 0.5 - cy;
            for x in 0..size {
                let dx = x as f32 + 0.5 - cx;
                map[y * size + x] = (-(dx * dx + dy * dy) * inv).exp();
            }
        }
    }
    out
}

/// The `crop` of `image` as `size x size x 3` RGB bytes.
pub fn rgb_crop(image: RgbImage<'_>, crop: &SquareCrop) -> Vec<u8> {
    crop.extract(image)
        .iter()
        .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_keypoint_peaks_where_it_lies_in_the_crop() {
        let crop = SquareCrop {
            left: 100.0,
            top: 50.0,
            side: 128.0,
            size: 64,
        };
        let mut kp = [[0.0, 0.0, 0.0]; 17];
        // 4 image pixels per heatmap pixel: the centre of heatmap pixel (16, 5)
        kp[3] = [100.0 + 16.5 * 4.0, 50.0 + 5.5 * 4.0, 0.9];
        let maps = keypoint_heatmaps(&kp, &crop, 32, 1.5, 0.3);
        let map = &maps[3 * 32 * 32..4 * 32 * 32];
        let (best, v) = map
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        assert_eq!((best % 32, best / 32), (16, 5), "peak value {v}");
        assert!(maps[..3 * 32 * 32].iter().all(|&v| v == 0.0));
    }
}
