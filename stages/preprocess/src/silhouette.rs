//! A person's silhouette as evidence for the 2D fit (issue 12, build item 3): keypoints fix where
//! the joints project, not how wide the body is, so a fit to keypoints alone keeps the prior's
//! girth. Two terms, both in image pixels, as in SMPLify-X-style silhouette fitting with a distance
//! transform:
//! - *body in the mask*: a projected body vertex that falls where this person cannot be seen costs
//!   its distance to the nearest pixel where it could be (its own mask, another person's mask,
//!   which may hide it, or outside the image);
//! - *mask covered by the body*: a point on the mask's outline that the body's projection leaves
//!   uncovered costs its distance to the nearest projected vertex, except where the outline borders
//!   another person or the image edge (there the outline is the occluder's, not this person's).
//!
//! Masks are sampled on a grid of about [`GRID_CELLS`] cells over the person's height around its box,
//! so the cost does not grow with the image's resolution.

use troupe_schemas::PinholeCamera;

/// Cells along the person's box height.
const GRID_CELLS: f64 = 128.0;
/// Margin of the grid around the box, as a share of the box size.
const MARGIN: f64 = 0.3;
/// At most this many outline points are used.
const MAX_OUTLINE_POINTS: usize = 160;

/// The silhouette evidence of one person.
#[derive(Debug, Clone)]
pub struct Silhouette {
    /// Image position of cell (0, 0)'s centre and the cell size, pixels.
    x0: f64,
    y0: f64,
    step: f64,
    w: usize,
    h: usize,
    /// Per cell, the distance (pixels) to the nearest cell where the person may project.
    outside: Vec<f32>,
    /// Outline points of the person's own mask that nothing else explains, pixels, and their cells.
    outline: Vec<[f64; 2]>,
    outline_cells: Vec<usize>,
}

impl Silhouette {
    /// The evidence of person `person` from everyone's masks (`width x height`, non-zero where a
    /// person is seen) and its box `[x0, y0, x1, y1]`. `None` when its mask is empty.
    pub fn new(
        masks: &[Vec<u8>],
        person: usize,
        width: usize,
        height: usize,
        bbox: [f32; 4],
    ) -> Option<Self> {
        let own = masks.get(person)?;
        let (bw, bh) = ((bbox[2] - bbox[0]) as f64, (bbox[3] - bbox[1]) as f64);
        let step = (bh.max(bw) / GRID_CELLS).max(1.0);
        let gx0 = bbox[0] as f64 - MARGIN * bw;
        let gy0 = bbox[1] as f64 - MARGIN * bh;
        let w = ((bw * (1.0 + 2.0 * MARGIN)) / step).ceil() as usize + 1;
        let h = ((bh * (1.0 + 2.0 * MARGIN)) / step).ceil() as usize + 1;
        // cell states: 0 nobody may be seen here, 1 another person or outside the image, 2 this person
        let mut state = vec![0u8; w * h];
        let mut any = false;
        for cy in 0..h {
            for cx in 0..w {
                let u = (gx0 + (cx as f64 + 0.5) * step).floor();
                let v = (gy0 + (cy as f64 + 0.5) * step).floor();
                let s = if u < 0.0 || v < 0.0 || u >= width as f64 || v >= height as f64 {
                    1
                } else {
                    let i = v as usize * width + u as usize;
                    if own.get(i).copied().unwrap_or(0) != 0 {
                        any = true;
                        2
                    } else if masks
                        .iter()
                        .enumerate()
                        .any(|(k, m)| k != person && m.get(i).copied().unwrap_or(0) != 0)
                    {
                        1
                    } else {
                        0
                    }
                };
                state[cy * w + cx] = s;
            }
        }
        if !any {
            return None;
        }
        let allowed: Vec<bool> = state.iter().map(|&s| s != 0).collect();
        let outside: Vec<f32> = distance_transform(&allowed, w, h)
            .into_iter()
            .map(|d| (d.sqrt() * step) as f32)
            .collect();
        // own cells with a 4-neighbour where nobody is seen
        let mut outline = Vec::new();
        for cy in 0..h {
            for cx in 0..w {
                if state[cy * w + cx] != 2 {
                    continue;
                }
                let free = |x: isize, y: isize| {
                    x >= 0
                        && y >= 0
                        && (x as usize) < w
                        && (y as usize) < h
                        && state[y as usize * w + x as usize] == 0
                };
                let (x, y) = (cx as isize, cy as isize);
                if free(x - 1, y) || free(x + 1, y) || free(x, y - 1) || free(x, y + 1) {
                    outline.push(cy * w + cx);
                }
            }
        }
        if outline.len() > MAX_OUTLINE_POINTS {
            let stride = outline.len() as f64 / MAX_OUTLINE_POINTS as f64;
            outline = (0..MAX_OUTLINE_POINTS)
                .map(|i| outline[(i as f64 * stride) as usize])
                .collect();
        }
        let outline_cells = outline;
        let outline = outline_cells
            .iter()
            .map(|&c| {
                [
                    gx0 + ((c % w) as f64 + 0.5) * step,
                    gy0 + ((c / w) as f64 + 0.5) * step,
                ]
            })
            .collect();
        Some(Self {
            x0: gx0 + 0.5 * step,
            y0: gy0 + 0.5 * step,
            step,
            w,
            h,
            outside,
            outline,
            outline_cells,
        })
    }

    /// The camera whose image is this grid (one pixel per cell), for rendering a body onto it.
    pub fn grid_camera(&self, camera: &PinholeCamera) -> PinholeCamera {
        let (gx0, gy0) = (self.x0 - 0.5 * self.step, self.y0 - 0.5 * self.step);
        PinholeCamera {
            fx: (camera.fx as f64 / self.step) as f32,
            fy: (camera.fy as f64 / self.step) as f32,
            cx: ((camera.cx as f64 - gx0) / self.step) as f32,
            cy: ((camera.cy as f64 - gy0) / self.step) as f32,
            width: self.w as u32,
            height: self.h as u32,
        }
    }

    /// The outline points (pixels) that `covered` (one flag per grid cell, as rendered with
    /// [`Silhouette::grid_camera`]) leaves uncovered.
    pub fn uncovered_outline<'a>(
        &'a self,
        covered: &'a [bool],
    ) -> impl Iterator<Item = &'a [f64; 2]> + 'a {
        self.outline
            .iter()
            .zip(&self.outline_cells)
            .filter(|(_, &c)| !covered.get(c).copied().unwrap_or(false))
            .map(|(p, _)| p)
    }

    /// Outline points of the own mask that no occluder or image edge explains, pixels.
    pub fn outline(&self) -> &[[f64; 2]] {
        &self.outline
    }

    /// Distance (pixels) from image point (u, v) to where the person may project, and its gradient;
    /// bilinear inside the grid, growing with the distance to the grid beyond it.
    pub fn outside_distance(&self, u: f64, v: f64) -> (f64, [f64; 2]) {
        let gx = (u - self.x0) / self.step;
        let gy = (v - self.y0) / self.step;
        let max_x = (self.w - 1) as f64;
        let max_y = (self.h - 1) as f64;
        let (cx, cy) = (gx.clamp(0.0, max_x), gy.clamp(0.0, max_y));
        let (ix, iy) = (
            (cx.floor() as usize).min(self.w.saturating_sub(2)),
            (cy.floor() as usize).min(self.h.saturating_sub(2)),
        );
        let (fx, fy) = (cx - ix as f64, cy - iy as f64);
        let at = |x: usize, y: usize| {
            self.outside[(y.min(self.h - 1)) * self.w + x.min(self.w - 1)] as f64
        };
        let (d00, d10, d01, d11) = (
            at(ix, iy),
            at(ix + 1, iy),
            at(ix, iy + 1),
            at(ix + 1, iy + 1),
        );
        let d = (1.0 - fy) * ((1.0 - fx) * d00 + fx * d10) + fy * ((1.0 - fx) * d01 + fx * d11);
        let mut gu = ((1.0 - fy) * (d10 - d00) + fy * (d11 - d01)) / self.step;
        let mut gv = ((1.0 - fx) * (d01 - d00) + fx * (d11 - d10)) / self.step;
        // beyond the grid: the distance to the grid's edge adds up
        let ex = (gx - cx) * self.step;
        let ey = (gy - cy) * self.step;
        let beyond = (ex * ex + ey * ey).sqrt();
        if beyond > 0.0 {
            gu = ex / beyond;
            gv = ey / beyond;
        }
        (d + beyond, [gu, gv])
    }
}

/// Squared Euclidean distance (in cells) of every cell to the nearest `true` cell (Felzenszwalb and
/// Huttenlocher's separable transform); `f64::MAX`-like values when there is none.
fn distance_transform(seed: &[bool], w: usize, h: usize) -> Vec<f64> {
    const FAR: f64 = 1e12;
    let mut d: Vec<f64> = seed.iter().map(|&s| if s { 0.0 } else { FAR }).collect();
    let mut line = Vec::new();
    let mut out = Vec::new();
    for x in 0..w {
        line.clear();
        line.extend((0..h).map(|y| d[y * w + x]));
        transform_1d(&line, &mut out);
        for y in 0..h {
            d[y * w + x] = out[y];
        }
    }
    for y in 0..h {
        line.clear();
        line.extend_from_slice(&d[y * w..(y + 1) * w]);
        transform_1d(&line, &mut out);
        d[y * w..(y + 1) * w].copy_from_slice(&out);
    }
    d
}

/// One dimension of the transform: `out[q] = min_p (q - p)^2 + f[p]` (lower envelope of parabolas).
fn transform_1d(f: &[f64], out: &mut Vec<f64>) {
    let n = f.len();
    out.clear();
    out.resize(n, 0.0);
    let mut v = vec![0usize; n];
    let mut z = vec![0.0f64; n + 1];
    let mut k = 0usize;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let meet =
            |p: usize| ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q - p) as f64);
        let mut s = meet(v[k]);
        // z[0] is -inf: the loop stops at k = 0 at the latest
        while s <= z[k] {
            k -= 1;
            s = meet(v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    let mut k = 0usize;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *o = (q as f64 - p as f64).powi(2) + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distance_transform_is_exact_on_a_small_grid() {
        let (w, h) = (7, 5);
        let seeds = [(1usize, 1usize), (5, 3)];
        let seed: Vec<bool> = (0..w * h)
            .map(|i| seeds.contains(&(i % w, i / w)))
            .collect();
        let d = distance_transform(&seed, w, h);
        for y in 0..h {
            for x in 0..w {
                let want = seeds
                    .iter()
                    .map(|&(sx, sy)| {
                        (x as f64 - sx as f64).powi(2) + (y as f64 - sy as f64).powi(2)
                    })
                    .fold(f64::INFINITY, f64::min);
                assert_eq!(d[y * w + x], want, "cell ({x}, {y})");
            }
        }
    }

    /// A 100 x 100 image; person 0 a 20 x 60 rectangle at x 40-60, person 1 covering x 60-70.
    fn two_people() -> (Vec<Vec<u8>>, [f32; 4]) {
        let (w, h) = (100usize, 100usize);
        let rect = |x0: usize, x1: usize| -> Vec<u8> {
            (0..w * h)
                .map(|i| ((x0..x1).contains(&(i % w)) && (20..80).contains(&(i / w))) as u8 * 255)
                .collect()
        };
        (vec![rect(40, 60), rect(60, 70)], [40.0, 20.0, 60.0, 80.0])
    }

    #[test]
    fn a_point_outside_the_mask_costs_its_distance_and_an_occluder_hides_nothing() {
        let (masks, bbox) = two_people();
        let s = Silhouette::new(&masks, 0, 100, 100, bbox).expect("a mask");
        // inside its own mask, inside the other person's: free
        assert!(s.outside_distance(50.0, 50.0).0 < 1e-9);
        assert!(s.outside_distance(65.0, 50.0).0 < 1e-9);
        // 10 px left of its mask: about 10 px, the gradient pointing away from the mask
        let (d, g) = s.outside_distance(30.0, 50.0);
        assert!((d - 10.0).abs() < 1.5, "distance {d}");
        assert!(g[0] < -0.5, "gradient {g:?}");
        // the outline: the left, top and bottom edges, not the right one (another person there)
        assert!(!s.outline().is_empty());
        let right_edge = |p: &&[f64; 2]| p[0] > 59.0 && p[1] > 21.0 && p[1] < 79.0;
        assert!(
            !s.outline().iter().any(|p| right_edge(&p)),
            "{:?}",
            s.outline()
        );
        assert!(s.outline().iter().any(|p| p[0] < 41.0));
    }

    #[test]
    fn no_mask_no_evidence() {
        let masks = vec![vec![0u8; 100]];
        assert!(Silhouette::new(&masks, 0, 10, 10, [0.0, 0.0, 5.0, 5.0]).is_none());
    }
}
