//! Person masks: BlazePose's per-crop masks brought onto the image, overlaps resolved (each pixel goes
//! to the person whose mask is most confident there) and bounded by the selfie segmentation.
//!
//! The selfie segmentation can miss a person altogether (a backlit walker against a bright sky: the
//! Sports2D clip from its frame 11 on), and then bounding by it empties their mask. So a person whose
//! confident BlazePose mask the selfie segmentation sees as person over less than
//! [`SELFIE_MIN_AGREEMENT`] of its pixels keeps BlazePose's mask unbounded (overlaps with others are
//! still resolved by confidence): one segmentation trusted where the two agree, the other where the
//! first sees nobody over most of a person BlazePose is sure of.

use troupe_nn::perception::Mask;

/// A person's mask is bounded by the selfie segmentation only when it sees at least this share of
/// the person's confident BlazePose mask as person.
pub const SELFIE_MIN_AGREEMENT: f32 = 0.5;

/// The resolved masks of a frame's people.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedMasks {
    /// One mask per person (`width x height`, 0 or 255).
    pub masks: Vec<Vec<u8>>,
    /// Per person, the share of their confident BlazePose mask that the selfie segmentation sees as
    /// person (`None`: an empty BlazePose mask).
    pub selfie_agreement: Vec<Option<f32>>,
    /// Per person, whether the mask is BlazePose's alone (agreement below [`SELFIE_MIN_AGREEMENT`]).
    pub from_blazepose: Vec<bool>,
}

/// The share of `probability`'s pixels above `mask_threshold` where `selfie` is at least
/// `selfie_threshold`; `None` when none is above `mask_threshold`.
pub fn selfie_agreement(
    probability: &Mask,
    selfie: &Mask,
    mask_threshold: f32,
    selfie_threshold: f32,
) -> Option<f32> {
    let (mut inside, mut agreed) = (0usize, 0usize);
    for (i, &v) in probability.data.iter().enumerate() {
        if v > mask_threshold {
            inside += 1;
            agreed += (selfie.data.get(i).copied().unwrap_or(0.0) >= selfie_threshold) as usize;
        }
    }
    (inside > 0).then(|| agreed as f32 / inside as f32)
}

/// One mask per person. `person_probability[i]` is person i's mask probability over the image,
/// `selfie` the selfie segmentation's.
pub fn resolve_masks(
    person_probability: &[Mask],
    selfie: &Mask,
    mask_threshold: f32,
    selfie_threshold: f32,
) -> ResolvedMasks {
    let (w, h) = (selfie.width, selfie.height);
    let selfie_agreement: Vec<Option<f32>> = person_probability
        .iter()
        .map(|m| selfie_agreement(m, selfie, mask_threshold, selfie_threshold))
        .collect();
    let from_blazepose: Vec<bool> = selfie_agreement
        .iter()
        .map(|a| a.is_some_and(|a| a < SELFIE_MIN_AGREEMENT))
        .collect();
    let any_from_blazepose = from_blazepose.iter().any(|&b| b);
    let mut masks = vec![vec![0u8; w * h]; person_probability.len()];
    #[allow(clippy::needless_range_loop)] // one index into every person's mask
    for i in 0..w * h {
        let in_selfie = selfie.data.get(i).copied().unwrap_or(0.0) >= selfie_threshold;
        if !in_selfie && !any_from_blazepose {
            continue;
        }
        let mut best: Option<(usize, f32)> = None;
        for (p, m) in person_probability.iter().enumerate() {
            if !in_selfie && !from_blazepose[p] {
                continue;
            }
            let v = m.data.get(i).copied().unwrap_or(0.0);
            if v > mask_threshold && best.is_none_or(|(_, b)| v > b) {
                best = Some((p, v));
            }
        }
        if let Some((p, _)) = best {
            masks[p][i] = 255;
        }
    }
    ResolvedMasks {
        masks,
        selfie_agreement,
        from_blazepose,
    }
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
        // b's only pixel outside the selfie mask is a third of its mask: still bounded
        assert_eq!(m.from_blazepose, vec![false, false]);
        assert_eq!(m.masks[0], vec![255, 0, 255, 0]);
        assert_eq!(m.masks[1], vec![0, 255, 0, 0]);
    }

    #[test]
    fn a_person_the_selfie_segmentation_misses_keeps_blazepose_s_mask() {
        // a (x 0-3) is seen by both; b (x 3-9) only by BlazePose but for x = 3, which a wins
        let a = mask(10, 2, |x, _| if x < 4 { 0.9 } else { 0.0 });
        let b = mask(10, 2, |x, _| if x >= 3 { 0.8 } else { 0.0 });
        let selfie = mask(10, 2, |x, _| if x < 4 { 0.9 } else { 0.05 });
        let m = resolve_masks(&[a, b], &selfie, 0.5, 0.3);
        assert_eq!(m.from_blazepose, vec![false, true]);
        assert_eq!(m.selfie_agreement[0], Some(1.0));
        assert!((m.selfie_agreement[1].unwrap() - 1.0 / 7.0).abs() < 1e-6);
        let row: Vec<u8> = (0..10).map(|x| if x < 4 { 255 } else { 0 }).collect();
        assert_eq!(m.masks[0][..10], row[..]);
        let row: Vec<u8> = (0..10).map(|x| if x >= 4 { 255 } else { 0 }).collect();
        assert_eq!(m.masks[1][10..], row[..]);
        // a person BlazePose has no mask for stays empty
        let none = mask(10, 2, |_, _| 0.0);
        let m = resolve_masks(&[none], &selfie, 0.5, 0.3);
        assert_eq!(m.selfie_agreement, vec![None]);
        assert!(m.masks[0].iter().all(|&v| v == 0));
    }
}
