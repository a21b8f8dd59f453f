//! Separable triangle-filter resampling of interleaved images, with zeros outside the source.

/// A rectangle of the source image in continuous pixel coordinates (pixel `i` covers `[i, i + 1)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub left: f32,
    pub top: f32,
    pub width: f32,
    pub height: f32,
}

/// For each output index, the source indices (inside `0..src_len`) and their weights. An output whose
/// centre falls outside the source gets no taps (zero); inside, weights are normalised over the taps
/// inside the source, so the image's own border is not darkened.
fn taps(out_len: usize, offset: f32, span: f32, src_len: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = f64::from(span) / out_len.max(1) as f64;
    let support = scale.max(1.0);
    (0..out_len)
        .map(|i| {
            let centre = f64::from(offset) + (i as f64 + 0.5) * scale;
            if centre < 0.0 || centre >= src_len as f64 {
                return Vec::new();
            }
            let first = (centre - support).floor().max(0.0) as usize;
            let last = ((centre + support).ceil() as usize).min(src_len.saturating_sub(1));
            let mut kept: Vec<(usize, f64)> = (first..=last)
                .map(|j| (j, 1.0 - ((j as f64 + 0.5 - centre).abs() / support)))
                .filter(|&(_, w)| w > 0.0)
                .collect();
            let total: f64 = kept.iter().map(|&(_, w)| w).sum();
            if total <= 0.0 {
                // only possible with a degenerate window: take the nearest pixel
                kept = vec![((centre.floor() as usize).min(src_len - 1), 1.0)];
                return kept.into_iter().map(|(j, w)| (j, w as f32)).collect();
            }
            kept.into_iter()
                .map(|(j, w)| (j, (w / total) as f32))
                .collect()
        })
        .collect()
}

/// Resamples `window` of `src` (`width` x `height` x `channels`, row-major, interleaved) to
/// `out_width` x `out_height`, antialiased when shrinking; output pixels whose centre is outside `src` are
/// zero. Rows missing from a too-short `src` count as outside.
pub fn resample<T: Copy + Into<f32>>(
    src: &[T],
    width: usize,
    height: usize,
    channels: usize,
    window: Window,
    out_width: usize,
    out_height: usize,
) -> Vec<f32> {
    // a buffer shorter than width x height x channels is read as far as it goes (never out of bounds)
    let height = src
        .len()
        .checked_div(width * channels)
        .map_or(0, |rows| height.min(rows));
    let x_taps = taps(out_width, window.left, window.width, width);
    let y_taps = taps(out_height, window.top, window.height, height);
    let (row_min, row_max) = y_taps
        .iter()
        .flatten()
        .fold((usize::MAX, 0), |(lo, hi), &(j, _)| (lo.min(j), hi.max(j)));
    let mut out = vec![0.0f32; out_width * out_height * channels];
    if row_min > row_max {
        return out;
    }
    // horizontal pass over the rows the vertical taps need
    let rows = row_max - row_min + 1;
    let mut tmp = vec![0.0f32; rows * out_width * channels];
    for r in 0..rows {
        let src_row = &src[(row_min + r) * width * channels..(row_min + r + 1) * width * channels];
        let tmp_row = &mut tmp[r * out_width * channels..(r + 1) * out_width * channels];
        for (ox, taps) in x_taps.iter().enumerate() {
            let dst = &mut tmp_row[ox * channels..(ox + 1) * channels];
            for &(j, w) in taps {
                for c in 0..channels {
                    dst[c] += w * src_row[j * channels + c].into();
                }
            }
        }
    }
    // vertical pass
    for (oy, taps) in y_taps.iter().enumerate() {
        let dst_row = &mut out[oy * out_width * channels..(oy + 1) * out_width * channels];
        for &(j, w) in taps {
            let tmp_row = &tmp
                [(j - row_min) * out_width * channels..(j - row_min + 1) * out_width * channels];
            for (d, s) in dst_row.iter_mut().zip(tmp_row) {
                *d += w * s;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_window_keeps_the_image() {
        let src: Vec<f32> = (0..4 * 3 * 2).map(|v| v as f32).collect();
        let out = resample(
            &src,
            4,
            3,
            2,
            Window {
                left: 0.0,
                top: 0.0,
                width: 4.0,
                height: 3.0,
            },
            4,
            3,
        );
        for (a, b) in src.iter().zip(&out) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn halving_averages_and_outside_is_zero() {
        let src = vec![10u8, 20, 30, 40];
        let out = resample(
            &src,
            2,
            2,
            1,
            Window {
                left: 0.0,
                top: 0.0,
                width: 2.0,
                height: 2.0,
            },
            1,
            1,
        );
        assert!((out[0] - 25.0).abs() < 1e-4, "{out:?}");
        // a window three times the image's size, centred: the image is the middle, the border zero
        let out = resample(
            &[100u8; 16],
            4,
            4,
            1,
            Window {
                left: -4.0,
                top: -4.0,
                width: 12.0,
                height: 12.0,
            },
            12,
            12,
        );
        assert!(
            (out[5 * 12 + 5] - 100.0).abs() < 1e-4
                && out[0].abs() < 1e-6
                && out[3 * 12 + 5].abs() < 1e-6,
            "{out:?}"
        );
    }
}
