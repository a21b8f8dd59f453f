//! Person masks: BlazePose's per-crop masks brought onto the image, overlaps resolved (each pixel goes
//! to the person whose mask is most confident there) and bounded by the selfie segmentation.

use troupe_nn::perception::Mask;

/// One mask per person (`width x height`, 0 or 255). `person_probability[i]` is person i's mask
/// probability over the image, `selfie` the selfie segmentation's.
pub fn resolve_masks(
    person_probability: &[Mask],
    selfie: &Mask,
    mask_threshold: f32,
    selfie_threshold: f32,
) -> Vec<Vec<u8>> {
    let (w, h) = (selfie.width, selfie.height);
    let mut out = vec![vec![0u8; w * h]; person_probability.len()];
    #[allow(clippy::needless_range_loop)] // one index into every person's mask
    for i in 0..w * h {
        if selfie.data.get(i).copied().unwrap_or(0.0) < selfie_threshold {
            continue;
        }
        let mut best: Option<(usize, f32)> = None;
        for (p, m) in person_probability.iter().enumerate() {
            let v = m.data.get(i).copied().unwrap_or(0.0);
            if v > mask_threshold && best.is_none_or(|(_, b)| v > b) {
                best = Some((p, v));
            }
        }
        if let Some((p, _)) = best {
            out[p][i] = 255;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Mask {
        Mask {
            width: w,
            height: h,
            data: (0..w * h).map(|i| f(i % w, i / w)).collect(),
        }
    }

    #[test]
    fn overlaps_go_to_the_more_confident_person_inside_the_selfie_mask() {
        let a = mask(4, 1, |x, _| [0.9, 0.8, 0.6, 0.0][x]);
        let b = mask(4, 1, |x, _| [0.0, 0.9, 0.55, 0.9][x]);
        let selfie = mask(4, 1, |x, _| if x == 3 { 0.1 } else { 0.9 });
        let m = resolve_masks(&[a, b], &selfie, 0.5, 0.3);
        assert_eq!(m[0], vec![255, 0, 255, 0]);
        assert_eq!(m[1], vec![0, 255, 0, 0]);
    }
}
