//! People that MoveNet misses because someone stands in front of them.
//!
//! MoveNet MultiPose finds a person by its centre; when two people overlap closely, one centre wins
//! and the person behind is not returned at any score threshold (measured on `troupe synth` seed
//! 2026: every missed person was mostly hidden, 1,100-7,200 visible pixels of 262,144). The selfie
//! segmentation still sees the visible part: pixels that it marks as a person but that no fitted
//! body covers are evidence of someone not found. The stage (`find_hidden` in `lib.rs`) paints the
//! fitted bodies out of the image with what surrounds them and runs MoveNet on it again; this
//! module holds the pixel work: the unexplained regions, the painting, the checks.

use troupe_nn::perception::{BoundingBox, Keypoint, Landmark, Mask, Person};

/// COCO-17 keypoints from BlazePose's 33 landmarks (BlazePose index per COCO keypoint).
pub const COCO_FROM_BLAZEPOSE: [usize; 17] = [
    0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28,
];

/// A connected region of person pixels that no found person explains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unexplained {
    pub bbox: BoundingBox,
    /// Number of pixels.
    pub area: usize,
    /// Centroid, pixels.
    pub centre: (f32, f32),
}

/// Whether pixel `i` shows a person (`selfie` at least `selfie_threshold`) whom none of `people`
/// explains (each at most `mask_threshold` there).
fn unexplained(
    i: usize,
    selfie: &Mask,
    people: &[Mask],
    selfie_threshold: f32,
    mask_threshold: f32,
) -> bool {
    selfie.data.get(i).copied().unwrap_or(0.0) >= selfie_threshold
        && people
            .iter()
            .all(|m| m.data.get(i).copied().unwrap_or(0.0) <= mask_threshold)
}

/// The unexplained regions of at least `min_area` pixels: selfie probability at least
/// `selfie_threshold`, no person's probability above `mask_threshold`, largest first.
pub fn unexplained_regions(
    selfie: &Mask,
    people: &[Mask],
    selfie_threshold: f32,
    mask_threshold: f32,
    min_area: usize,
) -> Vec<Unexplained> {
    let (w, h) = (selfie.width, selfie.height);
    let free: Vec<bool> = (0..w * h)
        .map(|i| unexplained(i, selfie, people, selfie_threshold, mask_threshold))
        .collect();
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !free[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut area, mut sx, mut sy) = (0usize, 0f64, 0f64);
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            area += 1;
            sx += x as f64;
            sy += y as f64;
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
            let mut visit = |j: usize| {
                if free[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if area >= min_area {
            out.push(Unexplained {
                bbox: BoundingBox {
                    x0: x0 as f32,
                    y0: y0 as f32,
                    x1: (x1 + 1) as f32,
                    y1: (y1 + 1) as f32,
                },
                area,
                centre: (
                    (sx / area as f64) as f32 + 0.5,
                    (sy / area as f64) as f32 + 0.5,
                ),
            });
        }
    }
    out.sort_by_key(|r| std::cmp::Reverse(r.area));
    out
}

/// `rgb` with the `covered` pixels replaced, row by row, by the colours left and right of each
/// covered run blended linearly (the image border: the one side there is).
pub fn paint_out(rgb: &[u8], width: usize, height: usize, covered: &[bool]) -> Vec<u8> {
    let mut out = rgb.to_vec();
    for y in 0..height {
        let row = y * width;
        let mut x = 0;
        while x < width {
            if !covered[row + x] {
                x += 1;
                continue;
            }
            let start = x;
            while x < width && covered[row + x] {
                x += 1;
            }
            let left = (start > 0).then(|| start - 1);
            let right = (x < width).then_some(x);
            let colour =
                |c: usize| -> [f32; 3] { std::array::from_fn(|k| rgb[3 * (row + c) + k] as f32) };
            let (a, b) = match (left, right) {
                (Some(l), Some(r)) => (colour(l), colour(r)),
                (Some(l), None) => (colour(l), colour(l)),
                (None, Some(r)) => (colour(r), colour(r)),
                (None, None) => ([128.0; 3], [128.0; 3]),
            };
            let n = (x - start + 1) as f32;
            for (j, px) in (start..x).enumerate() {
                let t = (j + 1) as f32 / n;
                for k in 0..3 {
                    out[3 * (row + px) + k] = (a[k] + t * (b[k] - a[k])).round() as u8;
                }
            }
        }
    }
    out
}

/// `mask` grown by `radius` pixels (a square neighbourhood: rows, then columns, each a running
/// count over the window, so the cost does not grow with the radius).
pub fn dilate(mask: &[bool], width: usize, height: usize, radius: usize) -> Vec<bool> {
    if radius == 0 {
        return mask.to_vec();
    }
    // along one line of `n` cells: `set(i)` where a cell that `get` finds set lies within `radius`
    fn grow(n: usize, radius: usize, get: impl Fn(usize) -> bool, mut set: impl FnMut(usize)) {
        let mut count = (0..radius.min(n)).filter(|&i| get(i)).count();
        for i in 0..n {
            if i + radius < n && get(i + radius) {
                count += 1;
            }
            if i > radius && get(i - radius - 1) {
                count -= 1;
            }
            if count > 0 {
                set(i);
            }
        }
    }
    let mut rows = vec![false; mask.len()];
    for y in 0..height {
        let row = y * width;
        grow(width, radius, |x| mask[row + x], |x| rows[row + x] = true);
    }
    let mut out = vec![false; mask.len()];
    for x in 0..width {
        grow(
            height,
            radius,
            |y| rows[y * width + x],
            |y| out[y * width + x] = true,
        );
    }
    out
}

/// A person from BlazePose's landmarks (image pixels): COCO-17 keypoints scored by visibility, the
/// box around the visible ones (10 % margin, clamped to the image), the person score `presence`.
/// `None` when fewer than 4 landmarks are visible (`min_visibility`).
pub fn person_from_landmarks(
    landmarks: &[Landmark; 33],
    presence: f32,
    min_visibility: f32,
    width: usize,
    height: usize,
) -> Option<Person> {
    let keypoints: [Keypoint; 17] = std::array::from_fn(|k| {
        let l = landmarks[COCO_FROM_BLAZEPOSE[k]];
        Keypoint {
            x: l.x,
            y: l.y,
            score: l.visibility,
        }
    });
    let visible: Vec<&Landmark> = landmarks
        .iter()
        .filter(|l| {
            l.visibility >= min_visibility
                && l.x >= 0.0
                && l.y >= 0.0
                && l.x < width as f32
                && l.y < height as f32
        })
        .collect();
    if visible.len() < 4 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for l in &visible {
        x0 = x0.min(l.x);
        y0 = y0.min(l.y);
        x1 = x1.max(l.x);
        y1 = y1.max(l.y);
    }
    let m = 0.1 * (x1 - x0).max(y1 - y0);
    Some(Person {
        bbox: BoundingBox {
            x0: (x0 - m).max(0.0),
            y0: (y0 - m).max(0.0),
            x1: (x1 + m).min(width as f32),
            y1: (y1 + m).min(height as f32),
        },
        keypoints,
        score: presence,
    })
}

/// Number of unexplained pixels (`selfie` above `selfie_threshold`, none of `people` above
/// `threshold`) in `bbox`.
pub fn unexplained_count(
    bbox: &BoundingBox,
    selfie: &Mask,
    people: &[Mask],
    selfie_threshold: f32,
    threshold: f32,
) -> usize {
    let w = selfie.width;
    let mut n = 0;
    for y in bbox.y0 as usize..(bbox.y1 as usize).min(selfie.height) {
        for x in bbox.x0 as usize..(bbox.x1 as usize).min(w) {
            n += unexplained(y * w + x, selfie, people, selfie_threshold, threshold) as usize;
        }
    }
    n
}

/// Share of the unexplained pixels in `bbox` (`selfie` above `selfie_threshold`, none of
/// `people` above `threshold`) where `mask` is above `threshold`.
pub fn explained_share(
    mask: &Mask,
    bbox: &BoundingBox,
    selfie: &Mask,
    people: &[Mask],
    selfie_threshold: f32,
    threshold: f32,
) -> f32 {
    let w = mask.width;
    let (mut hit, mut total) = (0usize, 0usize);
    for y in bbox.y0 as usize..(bbox.y1 as usize).min(mask.height) {
        for x in bbox.x0 as usize..(bbox.x1 as usize).min(w) {
            let i = y * w + x;
            if unexplained(i, selfie, people, selfie_threshold, threshold) {
                total += 1;
                hit += (mask.data.get(i).copied().unwrap_or(0.0) > threshold) as usize;
            }
        }
    }
    if total == 0 {
        0.0
    } else {
        hit as f32 / total as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(w: usize, h: usize, f: impl Fn(usize, usize) -> bool) -> Mask {
        Mask {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| if f(i % w, i / w) { 0.9 } else { 0.0 })
                .collect(),
        }
    }

    #[test]
    fn only_person_pixels_no_one_explains_form_regions() {
        // the selfie mask covers x < 30; the found person explains x < 20; a 2-pixel speck at x 40
        let selfie = mask(50, 20, |x, y| x < 30 || (x == 40 && y < 2));
        let found = mask(50, 20, |x, _| x < 20);
        let regions = unexplained_regions(&selfie, std::slice::from_ref(&found), 0.5, 0.5, 10);
        assert_eq!(regions.len(), 1, "{regions:?}");
        let r = regions[0];
        assert_eq!(r.area, 10 * 20);
        assert_eq!(
            (r.bbox.x0, r.bbox.x1, r.bbox.y0, r.bbox.y1),
            (20.0, 30.0, 0.0, 20.0)
        );
        assert!((r.centre.0 - 25.0).abs() < 1e-4 && (r.centre.1 - 10.0).abs() < 1e-4);
        // a mask over the region explains all of it
        let new = mask(50, 20, |x, _| (18..32).contains(&x));
        let share = explained_share(&new, &r.bbox, &selfie, &[found], 0.5, 0.5);
        assert!((share - 1.0).abs() < 1e-6, "{share}");
    }

    #[test]
    fn dilation_grows_a_mask_by_its_radius_and_no_more() {
        let mut m = vec![false; 7 * 5];
        m[2 * 7 + 3] = true;
        let d = dilate(&m, 7, 5, 1);
        let on: Vec<(usize, usize)> = (0..35).filter(|&i| d[i]).map(|i| (i % 7, i / 7)).collect();
        let want: Vec<(usize, usize)> = (1..4).flat_map(|y| (2..5).map(move |x| (x, y))).collect();
        assert_eq!(on, want, "the 3 x 3 square around (3, 2)");
        assert_eq!(dilate(&m, 7, 5, 0), m, "radius 0 leaves the mask as it is");
        // at the border the square is cut, not wrapped
        let mut c = vec![false; 7 * 5];
        c[0] = true;
        assert_eq!((0..35).filter(|&i| dilate(&c, 7, 5, 2)[i]).count(), 9);
        // the running count agrees with the square looked at pixel by pixel
        let (w, h) = (23, 17);
        let mut state = 12345u32;
        let m: Vec<bool> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                (state >> 16).is_multiple_of(11)
            })
            .collect();
        for r in [1, 2, 5] {
            let slow: Vec<bool> = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as i64, (i / w) as i64);
                    (0..w * h).any(|j| {
                        let (u, v) = ((j % w) as i64, (j / w) as i64);
                        m[j] && (u - x).abs() <= r as i64 && (v - y).abs() <= r as i64
                    })
                })
                .collect();
            assert_eq!(dilate(&m, w, h, r), slow, "radius {r}");
        }
    }

    #[test]
    fn covered_runs_are_blended_from_their_two_sides() {
        // one row: 0, [covered x3], 200 -> 50, 100, 150
        let rgb: Vec<u8> = [0u8, 9, 9, 9, 200]
            .iter()
            .flat_map(|&v| [v, v, v])
            .collect();
        let covered = [false, true, true, true, false];
        let out = paint_out(&rgb, 5, 1, &covered);
        let reds: Vec<u8> = out.chunks(3).map(|p| p[0]).collect();
        assert_eq!(reds, vec![0, 50, 100, 150, 200]);
    }

    #[test]
    fn a_person_needs_four_visible_landmarks_and_gets_their_box() {
        let mut l = [Landmark {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            visibility: 0.1,
            presence: 0.9,
        }; 33];
        for (i, (x, y)) in [(10.0, 10.0), (30.0, 10.0), (10.0, 50.0)]
            .into_iter()
            .enumerate()
        {
            l[i] = Landmark {
                x,
                y,
                z: 0.0,
                visibility: 0.9,
                presence: 0.9,
            };
        }
        assert!(person_from_landmarks(&l, 0.9, 0.5, 100, 100).is_none());
        l[11] = Landmark {
            x: 30.0,
            y: 50.0,
            z: 0.0,
            visibility: 0.9,
            presence: 0.9,
        };
        let p = person_from_landmarks(&l, 0.8, 0.5, 100, 100).expect("four visible");
        assert_eq!(p.score, 0.8);
        assert_eq!(
            (p.bbox.x0, p.bbox.y0, p.bbox.x1, p.bbox.y1),
            (6.0, 6.0, 34.0, 54.0)
        );
        assert_eq!(p.keypoints[5].x, 30.0, "COCO left shoulder is BlazePose 11");
    }
}
