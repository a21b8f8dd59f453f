//! One scene for everyone in the frame: a common ground plane and stature priors place the people
//! relative to each other, instead of each person's own (scale-ambiguous) guess.
//!
//! A person fitted to 2D keypoints is only known up to a scale about the camera centre: a body k times
//! as large, k times as far along the same rays, projects to the same pixels. Each person i gets a
//! factor `k_i` (its stature becomes `k_i H_i`, its position `k_i X_i`), and the factors are chosen
//! together by least squares with
//! - a stature prior on every person: `ln(k_i H_i)` near `ln H_prior` (as Ugrinovic et al., "Body
//!   size and depth disambiguation in multi-person reconstruction from single images", 3DV 2021,
//!   who pair a height prior with a common ground plane);
//! - the fit's own scale, weakly: `ln k_i` near 0;
//! - one ground plane `n . X + d = 0` (n the up direction in the camera frame, d the camera's height)
//!   that the soles of everyone whose feet are seen lie on (Huber-weighted, so a jumping or sitting
//!   person does not tilt it); its normal is the camera's up turned by a pitch and a roll, with priors
//!   towards a level camera;
//! - depth order from occlusion (Jiang et al., "Coherent reconstruction of multiple humans from a
//!   single image", CVPR 2020): where one person's mask covers another's projected body, the first is
//!   nearer, a hinge on their depths.
//!
//! The up direction found is also what the upright priors of the second fit use, so that people
//! stand upright on the ground rather than in the camera's frame.

use nalgebra::{DMatrix, DVector, Rotation3, Vector3};

/// Settings of the scene solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneOptions {
    /// Mean adult stature, metres.
    pub stature_m: f64,
    /// Its spread, as a fraction of it (log-space standard deviation).
    pub stature_sd: f64,
    /// How far (log-space standard deviation) a person's scale may leave its own fit's.
    pub fit_scale_sd: f64,
    /// How far one person's scale may leave the group's mean scale: each fit's size relative to the
    /// others' is evidence (bone lengths, how much of the image it spans), the group's absolute size
    /// is not.
    pub relative_scale_sd: f64,
    /// Sole-to-plane distance counted as one standard deviation: metres, plus this share of the
    /// person's depth.
    pub ground_sd_m: f64,
    pub ground_sd_depth: f64,
    /// Beyond this many standard deviations a sole counts linearly (Huber).
    pub ground_huber: f64,
    /// Priors of a level camera: pitch and roll standard deviations, radians.
    pub pitch_sd: f64,
    pub roll_sd: f64,
    /// Depth margin of an occlusion ordering (metres) and its hinge's standard deviation (a 5 cm
    /// margin at 2 cm moved hugging people apart on the tuning scenes).
    pub order_margin_m: f64,
    pub order_sd_m: f64,
}

impl Default for SceneOptions {
    fn default() -> Self {
        Self {
            stature_m: 1.70,
            stature_sd: 0.045,
            fit_scale_sd: 0.15,
            relative_scale_sd: 0.1,
            ground_sd_m: 0.03,
            ground_sd_depth: 0.01,
            ground_huber: 2.0,
            pitch_sd: 0.1,
            roll_sd: 0.05,
            order_margin_m: 0.0,
            order_sd_m: 0.05,
        }
    }
}

/// What the scene solve knows of one person.
#[derive(Debug, Clone)]
pub struct PersonInScene {
    /// Standing height of the fitted body, metres.
    pub stature_m: f64,
    /// The fitted body's posed vertices (camera frame) when its feet are seen, for its sole (the
    /// lowest point along the up direction); `None` when the feet are hidden or outside the image.
    pub body_on_ground: Option<Vec<[f64; 3]>>,
    /// Depth of its root joint, metres.
    pub depth_m: f64,
    /// In a tracked stream, the stature the person's track has had (metres, and its spread as a
    /// share): it replaces the adult stature prior, and the person's scale is not tied to the
    /// group's (their relative sizes are the tracks').
    pub track_stature: Option<(f64, f64)>,
}

/// `nearer` occludes `farther` in the image, so it is nearer to the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Occlusion {
    pub nearer: usize,
    pub farther: usize,
}

/// Who occludes whom: where the projections of two fitted bodies overlap (`silhouettes`, non-zero
/// where a body projects), the image's masks (`masks`, non-zero where a person is seen) tell whose
/// surface is in front. A pair is ordered when at least `MIN_PIXELS` of the overlap belong to one of
/// the two and at least `DOMINANCE` of those to the same one.
pub fn occlusions(silhouettes: &[Vec<u8>], masks: &[Vec<u8>]) -> Vec<Occlusion> {
    const MIN_PIXELS: usize = 50;
    const DOMINANCE: f64 = 0.7;
    let mut out = Vec::new();
    for a in 0..silhouettes.len() {
        for b in a + 1..silhouettes.len() {
            let (mut seen_a, mut seen_b) = (0usize, 0usize);
            for (i, (&sa, &sb)) in silhouettes[a].iter().zip(&silhouettes[b]).enumerate() {
                if sa != 0 && sb != 0 {
                    seen_a += (masks[a].get(i).copied().unwrap_or(0) != 0) as usize;
                    seen_b += (masks[b].get(i).copied().unwrap_or(0) != 0) as usize;
                }
            }
            let total = seen_a + seen_b;
            if total < MIN_PIXELS {
                continue;
            }
            if seen_a as f64 >= DOMINANCE * total as f64 {
                out.push(Occlusion {
                    nearer: a,
                    farther: b,
                });
            } else if seen_b as f64 >= DOMINANCE * total as f64 {
                out.push(Occlusion {
                    nearer: b,
                    farther: a,
                });
            }
        }
    }
    out
}

/// The solved scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Per person, the factor its body and position are scaled by about the camera centre.
    pub scales: Vec<f64>,
    /// Up direction (unit, camera frame: OpenCV axes).
    pub up: Vector3<f64>,
    /// Camera pitch (positive: looking down) and roll, radians.
    pub pitch: f64,
    pub roll: f64,
    /// Camera height above the ground plane (metres), when anyone's feet were seen.
    pub camera_height_m: Option<f64>,
}

/// Up direction in the camera frame (x right, y down, z forward) of a camera pitched down by
/// `pitch` and rolled by `roll` (about its optical axis).
pub fn up_from_pitch_roll(pitch: f64, roll: f64) -> Vector3<f64> {
    // a level camera sees up as -y; looking down by `pitch` turns it towards -z
    let level = Vector3::new(0.0, -1.0, 0.0);
    Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), pitch)
        * level
}

fn sole(vertices: &[[f64; 3]], up: &Vector3<f64>) -> Vector3<f64> {
    let mut best = (f64::INFINITY, Vector3::zeros());
    for v in vertices {
        let p = Vector3::new(v[0], v[1], v[2]);
        let h = up.dot(&p);
        if h < best.0 {
            best = (h, p);
        }
    }
    best.1
}

/// Solves the scene: `x = [pitch, roll, ln d, ln k_0, ..]` by Gauss-Newton with numerical
/// derivatives (a handful of unknowns).
pub fn solve(people: &[PersonInScene], occlusions: &[Occlusion], o: &SceneOptions) -> Scene {
    let n = people.len();
    // (person, its body) for everyone whose feet are seen
    let grounded: Vec<(usize, &[[f64; 3]])> = people
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.body_on_ground.as_deref().map(|v| (i, v)))
        .collect();
    // initial camera height: the median sole height below a level camera
    let up0 = up_from_pitch_roll(0.0, 0.0);
    let mut heights: Vec<f64> = grounded
        .iter()
        .map(|&(_, body)| -up0.dot(&sole(body, &up0)))
        .filter(|h| *h > 0.05)
        .collect();
    heights.sort_by(f64::total_cmp);
    let d0 = heights.get(heights.len() / 2).copied().unwrap_or(1.5);
    let mut x = DVector::zeros(3 + n);
    x[2] = d0.ln();
    for (i, p) in people.iter().enumerate() {
        // start at the stature prior's scale, halfway
        let prior = p.track_stature.map_or(o.stature_m, |t| t.0);
        x[3 + i] = 0.5 * (prior / p.stature_m.max(0.5)).ln();
    }
    let untracked: Vec<usize> = (0..n)
        .filter(|&i| people[i].track_stature.is_none())
        .collect();
    let residuals = |x: &DVector<f64>| -> Vec<f64> {
        let up = up_from_pitch_roll(x[0], x[1]);
        let d = x[2].exp();
        let mut r = Vec::with_capacity(3 * n + 2 + occlusions.len());
        r.push(x[0] / o.pitch_sd);
        r.push(x[1] / o.roll_sd);
        for (i, p) in people.iter().enumerate() {
            let lk = x[3 + i];
            let (prior, sd) = p.track_stature.unwrap_or((o.stature_m, o.stature_sd));
            r.push((lk + p.stature_m.max(0.5).ln() - prior.ln()) / sd);
            r.push(lk / o.fit_scale_sd);
        }
        if untracked.len() > 1 {
            let m = untracked.len() as f64;
            let mean_lk = untracked.iter().map(|&i| x[3 + i]).sum::<f64>() / m;
            for &i in &untracked {
                r.push((x[3 + i] - mean_lk) / o.relative_scale_sd);
            }
        }
        for &(i, body) in &grounded {
            let p = &people[i];
            let k = x[3 + i].exp();
            let s = sole(body, &up);
            let sd = o.ground_sd_m + o.ground_sd_depth * k * p.depth_m.abs();
            let e = (up.dot(&(k * s)) + d) / sd;
            // Huber as a reweighted square: sqrt of the Huber cost, signed
            let h = o.ground_huber;
            r.push(if e.abs() <= h {
                e
            } else {
                e.signum() * (2.0 * h * e.abs() - h * h).sqrt()
            });
        }
        if grounded.is_empty() {
            // the camera height is then unobserved: hold it
            r.push(x[2] - d0.ln());
        }
        for oc in occlusions {
            let zn = x[3 + oc.nearer].exp() * people[oc.nearer].depth_m;
            let zf = x[3 + oc.farther].exp() * people[oc.farther].depth_m;
            r.push((zn + o.order_margin_m - zf).max(0.0) / o.order_sd_m);
        }
        r
    };
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut r = residuals(&x);
    let mut lambda = 1e-3;
    for _ in 0..30 {
        let m = x.len();
        let mut j = DMatrix::zeros(r.len(), m);
        for c in 0..m {
            let h = 1e-6;
            let mut xp = x.clone();
            xp[c] += h;
            let rp = residuals(&xp);
            for (row, (a, b)) in rp.iter().zip(&r).enumerate() {
                j[(row, c)] = (a - b) / h;
            }
        }
        let rv = DVector::from_column_slice(&r);
        let jt = j.transpose();
        let g = &jt * &rv;
        let jtj = &jt * &j;
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for c in 0..m {
                a[(c, c)] += lambda * (1.0 + jtj[(c, c)]);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let xn = &x + &step;
            let rn = residuals(&xn);
            if cost(&rn) < cost(&r) {
                let small = step.norm() < 1e-7;
                x = xn;
                r = rn;
                lambda = (lambda * 0.3).max(1e-9);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Scene {
        scales: (0..n).map(|i| x[3 + i].exp()).collect(),
        up: up_from_pitch_roll(x[0], x[1]),
        pitch: x[0],
        roll: x[1],
        camera_height_m: (!grounded.is_empty()).then(|| x[2].exp()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box-shaped "body" standing on the plane of a camera `height` m above the ground, pitched
    /// down by `pitch`, at ground position (x, forward distance), `stature` tall.
    fn standing(pitch: f64, height: f64, x: f64, dist: f64, stature: f64) -> Vec<[f64; 3]> {
        let up = up_from_pitch_roll(pitch, 0.0);
        // forward along the ground: the camera's z projected onto the plane
        let fwd = (Vector3::z() - up * up.dot(&Vector3::z()))
            .try_normalize(0.0)
            .unwrap();
        let right = Vector3::x();
        let foot = -height * up + dist * fwd + x * right;
        [0.0, 0.25, 0.5, 0.75, 1.0]
            .iter()
            .flat_map(|t| {
                [-0.15, 0.15].map(|s| {
                    let p = foot + up * (t * stature) + right * s;
                    [p.x, p.y, p.z]
                })
            })
            .collect()
    }

    fn depth(v: &[[f64; 3]]) -> f64 {
        v.iter().map(|p| p[2]).sum::<f64>() / v.len() as f64
    }

    #[test]
    fn the_ground_plane_the_pitch_and_the_group_scale_are_recovered() {
        let (pitch, height) = (0.2, 1.6);
        // people spread in depth (the level-camera prior gives way only to evidence that strong)
        let truth = [(-1.0, 3.0), (0.4, 6.0), (1.2, 9.0)];
        // every person fitted 10 % too large and too far (their sizes relative to each other right)
        let wrong = 1.1;
        let people: Vec<PersonInScene> = truth
            .iter()
            .map(|&(x, dist)| {
                let v: Vec<[f64; 3]> = standing(pitch, height, x, dist, 1.70)
                    .iter()
                    .map(|p| p.map(|c| c * wrong))
                    .collect();
                PersonInScene {
                    track_stature: None,
                    stature_m: 1.70 * wrong,
                    depth_m: depth(&v),
                    body_on_ground: Some(v),
                }
            })
            .collect();
        let scene = solve(&people, &[], &SceneOptions::default());
        assert!((scene.pitch - pitch).abs() < 0.03, "pitch {}", scene.pitch);
        assert!(scene.roll.abs() < 0.02, "roll {}", scene.roll);
        let h = scene.camera_height_m.expect("feet were seen");
        assert!((h - height).abs() < 0.1, "camera height {h}");
        for s in &scene.scales {
            assert!((s * wrong - 1.0).abs() < 0.02, "scale {s}");
        }
        // the up direction of a camera looking down turns towards its forward axis' opposite
        assert!(scene.up.z < 0.0 && scene.up.y < 0.0, "{:?}", scene.up);
    }

    #[test]
    fn the_person_whose_mask_fills_the_overlap_is_in_front() {
        // two 20x20 squares overlapping in a 10x20 band of a 30x20 image; the band is seen as person 1
        let (w, h) = (30, 20);
        let square = |x0: usize| -> Vec<u8> {
            (0..w * h)
                .map(|i| ((x0..x0 + 20).contains(&(i % w))) as u8)
                .collect()
        };
        let sil = vec![square(0), square(10)];
        let mask0: Vec<u8> = (0..w * h).map(|i| (i % w < 10) as u8 * 255).collect();
        let mask1: Vec<u8> = (0..w * h).map(|i| (i % w >= 10) as u8 * 255).collect();
        let found = occlusions(&sil, &[mask0.clone(), mask1.clone()]);
        assert_eq!(
            found,
            vec![Occlusion {
                nearer: 1,
                farther: 0
            }]
        );
        // the band split evenly between them: no order
        let half: Vec<u8> = (0..w * h).map(|i| ((i % w) < 15) as u8 * 255).collect();
        let rest: Vec<u8> = half.iter().map(|&v| 255 - v).collect();
        assert!(occlusions(&sil, &[half, rest]).is_empty());
    }

    #[test]
    fn an_occluder_is_moved_in_front_of_whom_it_covers() {
        let people = vec![
            PersonInScene {
                stature_m: 1.70,
                body_on_ground: None,
                depth_m: 3.0,
                track_stature: None,
            },
            PersonInScene {
                stature_m: 1.70,
                body_on_ground: None,
                depth_m: 2.9,
                track_stature: None,
            },
        ];
        let occ = [Occlusion {
            nearer: 0,
            farther: 1,
        }];
        // the mechanism, with a margin and room for one person to move against the other
        let options = SceneOptions {
            order_margin_m: 0.05,
            relative_scale_sd: 0.05,
            ..SceneOptions::default()
        };
        let scene = solve(&people, &occ, &options);
        let z0 = scene.scales[0] * 3.0;
        let z1 = scene.scales[1] * 2.9;
        assert!(z0 < z1, "nearer at {z0} m, farther at {z1} m");
        // without the occlusion both keep the prior's scale
        let free = solve(&people, &[], &SceneOptions::default());
        assert!((free.scales[0] - 1.0).abs() < 1e-6 && (free.scales[1] - 1.0).abs() < 1e-6);
        assert!(free.camera_height_m.is_none());
    }
}
