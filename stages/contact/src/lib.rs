//! `troupe-contact`: a non-learned contact estimator, the baseline the learned contact networks of the
//! paper's Contact Estimation stage must beat.
//!
//! For every unordered pair of people (a < b by person id) it combines two cues per region pair (r, s):
//! - **3D proximity** of the initial bodies: the closest distance between the vertices of region r of
//!   a and region s of b (0 where a vertex of one lies inside the other), with depth (camera z)
//!   differences divided by [`ContactConfig::depth_discount`] because depth is the weak axis of a
//!   single image;
//! - **2D adjacency** in the part masks: how many pixels of region r of a have a pixel of region s of
//!   b within [`ContactConfig::adjacency_px`] pixels, plus the same count from b's side.
//!
//! The signature entry is `sigmoid((d50 - d) / scale + w2 * (1 - exp(-n / n0)))` for region pairs
//! closer than [`ContactConfig::max_distance_m`] and 0 beyond (an occlusion boundary is adjacent in
//! the image but far in 3D, so 2D adjacency alone never makes a contact). Segmentations are the row and
//! column maxima of the signature; the pair's probability is its largest entry.

use std::fmt;

use serde::{Deserialize, Serialize};
use troupe_schemas::{ContactsBuf, MeshKind, Meshes, PairRecord, People, REGION_COUNT};

pub mod learned;
pub mod log;

/// Entries of one signature.
pub const SIGNATURE_LEN: usize = REGION_COUNT * REGION_COUNT;

/// Which estimator the stage runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactMethod {
    /// The geometric baseline: 3D proximity of the initial bodies (+ 2D adjacency).
    #[default]
    Proximity,
    /// The trained network of [`learned`] on the image, part masks and keypoints.
    Learned,
}

/// The stage's configuration (`[stage.config]` in a graph file; every key optional).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactConfig {
    /// `proximity` (default) or `learned` (needs the `frames` input and `model`).
    pub method: ContactMethod,
    /// The learned estimator's ONNX file (relative paths: the Troupe home).
    pub model: std::path::PathBuf,
    /// ONNX Runtime threads of the learned estimator.
    pub threads: usize,
    /// Distance (metres, after the depth discount) at which the 3D cue alone gives probability 0.5.
    pub contact_distance_m: f32,
    /// Width of the logistic from distance to probability, metres: how far the initial bodies may be
    /// off (larger = softer).
    pub distance_scale_m: f32,
    /// Camera-z differences are divided by this before distances are taken (1 = isotropic; > 1
    /// forgives depth errors of the initial bodies more than lateral ones).
    pub depth_discount: f32,
    /// Region pairs farther apart than this (metres, after the discount and the offset tolerance) are
    /// never in contact (the 3D plausibility gate).
    pub max_distance_m: f32,
    /// Global offset of the two initial bodies that is forgiven: distances are taken relative to the
    /// pair's closest region distance, up to this much (0 = absolute distances). With it the closest
    /// regions of two bodies that a depth or translation error left a few centimetres apart still
    /// count as touching.
    pub offset_tolerance_m: f32,
    /// Pixels of two people within this many pixels (Chebyshev) of each other are adjacent.
    pub adjacency_px: u32,
    /// Logit added by saturated 2D adjacency of a region pair (0 = 3D only).
    pub adjacency_weight: f32,
    /// Adjacent pixels at which the 2D cue reaches 63 % of its weight (at the part masks' resolution).
    pub adjacency_pixels: f32,
    /// Region pairs with fewer adjacent pixels than this are never in contact (0 = 2D adjacency not
    /// required; needs part masks, else it is ignored). With it the 2D cue is the evidence and the
    /// 3D distance the plausibility gate.
    pub min_adjacent_pixels: u32,
    /// Every `vertex_stride`-th vertex of each body is used (1 = all; larger is faster and coarser).
    pub vertex_stride: usize,
    /// At most this many pairs are estimated per frame (the closest by body bounding boxes); the others
    /// are sent with probability 0.
    pub max_pairs: usize,
    /// Signature entries and segmentations at or above this count as contact in logs and JSON.
    pub threshold: f32,
    /// Writes `<out>/contacts/frame_<index>.json` per frame (pairs, probabilities, thresholded region
    /// pairs and segmentations).
    pub write_json: bool,
}

/// The defaults are tuned for the real pipeline's initial bodies (`troupe_preprocess`) on synthetic
/// scenes of seed 11 (close, interacting, three; 30 each): see the crate README.
impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            method: ContactMethod::Proximity,
            model: "models/contact/contact_net.onnx".into(),
            threads: 1,
            contact_distance_m: 0.01,
            distance_scale_m: 0.004,
            depth_discount: 3.0,
            max_distance_m: 0.15,
            offset_tolerance_m: 0.05,
            adjacency_px: 3,
            adjacency_weight: 0.0,
            adjacency_pixels: 8.0,
            min_adjacent_pixels: 0,
            vertex_stride: 1,
            max_pairs: 15,
            threshold: 0.5,
            write_json: true,
        }
    }
}

impl ContactConfig {
    /// Tuned for exact bodies (the synthetic truth bodies, e.g. fed by the oracle stage), on the same
    /// tuning scenes: absolute, isotropic distances, contact within 1.5 cm.
    pub fn exact_bodies() -> Self {
        Self {
            contact_distance_m: 0.015,
            depth_discount: 1.0,
            offset_tolerance_m: 0.0,
            adjacency_weight: 0.0,
            ..Self::default()
        }
    }
}

/// Errors of the estimator.
#[derive(Debug, thiserror::Error)]
pub enum ContactError {
    #[error("contact config: {0}; fix the stage's `config` table in the graph file")]
    Config(String),
    #[error("{what} of person {person} has {got} entries, expected {expected}")]
    Size {
        what: &'static str,
        person: u32,
        got: usize,
        expected: usize,
    },
}

impl ContactConfig {
    /// How far the 3D search looks: `offset_tolerance_m` plus `max_distance_m`, or plus less where
    /// the probability would be below 0.001 anyway (`contact_distance_m + (adjacency_weight + 7) *
    /// distance_scale_m`).
    pub fn search_distance_m(&self) -> f32 {
        self.offset_tolerance_m
            + self.max_distance_m.min(
                self.contact_distance_m + (self.adjacency_weight + 7.0) * self.distance_scale_m,
            )
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), ContactError> {
        let positive = [
            ("contact_distance_m", self.contact_distance_m),
            ("distance_scale_m", self.distance_scale_m),
            ("depth_discount", self.depth_discount),
            ("max_distance_m", self.max_distance_m),
            ("adjacency_pixels", self.adjacency_pixels),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ContactError::Config(format!(
                    "`{name}` is {v}; it must be a positive number"
                )));
            }
        }
        if !(self.offset_tolerance_m.is_finite() && self.offset_tolerance_m >= 0.0) {
            return Err(ContactError::Config(format!(
                "`offset_tolerance_m` is {}; it must be 0 or more",
                self.offset_tolerance_m
            )));
        }
        if !(self.adjacency_weight.is_finite() && self.adjacency_weight >= 0.0) {
            return Err(ContactError::Config(format!(
                "`adjacency_weight` is {}; it must be 0 or more",
                self.adjacency_weight
            )));
        }
        if self.vertex_stride == 0 {
            return Err(ContactError::Config(
                "`vertex_stride` is 0; it must be 1 or more".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.threshold) {
            return Err(ContactError::Config(format!(
                "`threshold` is {}; it must be in [0, 1]",
                self.threshold
            )));
        }
        Ok(())
    }
}

/// One person's inputs: the posed body in the camera frame with per-vertex regions, and optionally
/// the part mask (region + 1 per pixel, 0 elsewhere; `width x height`).
#[derive(Debug, Clone, Copy)]
pub struct PersonInput<'a> {
    pub person_id: u32,
    pub positions: &'a [[f32; 3]],
    pub triangles: &'a [[u32; 3]],
    pub vertex_regions: &'a [u16],
    pub part_mask: Option<&'a [u8]>,
}

/// The estimate for one pair.
#[derive(Clone, PartialEq)]
pub struct PairContact {
    pub person_a: u32,
    pub person_b: u32,
    /// Probability that the two touch at all.
    pub probability: f32,
    /// Per-region probability of a (row maxima of the signature).
    pub segmentation_a: [f32; REGION_COUNT],
    /// Per-region probability of b (column maxima).
    pub segmentation_b: [f32; REGION_COUNT],
    /// `75 x 75`, row = region of a, column = region of b.
    pub signature: Vec<f32>,
    /// Closest distance per region pair (metres after the depth discount; infinite beyond
    /// [`ContactConfig::search_distance_m`]), row = region of a.
    pub distance: Vec<f32>,
    /// Adjacent pixel counts per region pair: pixels of region r of a with a pixel of region s of b
    /// within the radius, plus pixels of s of b with a pixel of r of a.
    pub adjacency: Vec<u32>,
}

impl fmt::Debug for PairContact {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PairContact")
            .field("person_a", &self.person_a)
            .field("person_b", &self.person_b)
            .field("probability", &self.probability)
            .field(
                "entries_over_half",
                &self.signature.iter().filter(|&&p| p >= 0.5).count(),
            )
            .finish()
    }
}

impl PairContact {
    /// A pair with no contact at all.
    pub fn none(person_a: u32, person_b: u32) -> Self {
        Self {
            person_a,
            person_b,
            probability: 0.0,
            segmentation_a: [0.0; REGION_COUNT],
            segmentation_b: [0.0; REGION_COUNT],
            signature: vec![0.0; SIGNATURE_LEN],
            distance: vec![f32::INFINITY; SIGNATURE_LEN],
            adjacency: vec![0; SIGNATURE_LEN],
        }
    }

    /// The region pairs (r of a, s of b) whose signature entry is at least `threshold`.
    pub fn region_pairs(&self, threshold: f32) -> Vec<[usize; 2]> {
        (0..SIGNATURE_LEN)
            .filter(|&i| self.signature[i] >= threshold)
            .map(|i| [i / REGION_COUNT, i % REGION_COUNT])
            .collect()
    }
}

fn check_person(p: &PersonInput, mask_len: Option<usize>) -> Result<(), ContactError> {
    if p.vertex_regions.len() != p.positions.len() {
        return Err(ContactError::Size {
            what: "vertex region labels",
            person: p.person_id,
            got: p.vertex_regions.len(),
            expected: p.positions.len(),
        });
    }
    if let (Some(m), Some(len)) = (p.part_mask, mask_len) {
        if m.len() != len {
            return Err(ContactError::Size {
                what: "part mask",
                person: p.person_id,
                got: m.len(),
                expected: len,
            });
        }
    }
    Ok(())
}

/// Vertex normals (area-weighted, unnormalised is fine for a sign test).
fn vertex_normals(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut n = vec![[0.0f32; 3]; positions.len()];
    for t in triangles {
        let [i, j, k] = t.map(|x| x as usize);
        if i >= positions.len() || j >= positions.len() || k >= positions.len() {
            continue;
        }
        let (a, b, c) = (positions[i], positions[j], positions[k]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let f = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for x in [i, j, k] {
            for d in 0..3 {
                n[x][d] += f[d];
            }
        }
    }
    n
}

/// A uniform grid over a point set (counting-sorted point indices per cell).
struct Grid {
    origin: [f32; 3],
    cell: f32,
    dims: [usize; 3],
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    /// `cell` is the smallest cell side; it grows where the box would need more than 128 cells a side.
    fn new(points: &[[f32; 3]], lo: [f32; 3], hi: [f32; 3], cell: f32) -> Self {
        let extent = (0..3).map(|d| hi[d] - lo[d]).fold(0.0f32, f32::max);
        let cell = cell.max(extent / 128.0);
        let dims = [0, 1, 2].map(|d| ((hi[d] - lo[d]) / cell).floor().max(0.0) as usize + 1);
        let cells = dims[0] * dims[1] * dims[2];
        let mut starts = vec![0u32; cells + 1];
        let mut idx = Vec::with_capacity(points.len());
        for p in points {
            let c = Self::cell_of(lo, cell, dims, *p);
            idx.push(c);
            if let Some(c) = c {
                starts[c + 1] += 1;
            }
        }
        for i in 0..cells {
            starts[i + 1] += starts[i];
        }
        let mut fill = starts.clone();
        let mut items = vec![0u32; starts[cells] as usize];
        for (i, c) in idx.iter().enumerate() {
            if let Some(c) = c {
                items[fill[*c] as usize] = i as u32;
                fill[*c] += 1;
            }
        }
        Self {
            origin: lo,
            cell,
            dims,
            starts,
            items,
        }
    }

    fn coords(origin: [f32; 3], cell: f32, p: [f32; 3]) -> [i64; 3] {
        [0, 1, 2].map(|d| ((p[d] - origin[d]) / cell).floor() as i64)
    }

    fn cell_of(origin: [f32; 3], cell: f32, dims: [usize; 3], p: [f32; 3]) -> Option<usize> {
        let c = Self::coords(origin, cell, p);
        if (0..3).all(|d| c[d] >= 0 && (c[d] as usize) < dims[d]) {
            Some((c[2] as usize * dims[1] + c[1] as usize) * dims[0] + c[0] as usize)
        } else {
            None
        }
    }

    /// Calls `f` with every point index in the 27 cells around `p`.
    fn for_near(&self, p: [f32; 3], mut f: impl FnMut(u32)) {
        let c = Self::coords(self.origin, self.cell, p);
        for z in c[2] - 1..=c[2] + 1 {
            if z < 0 || z as usize >= self.dims[2] {
                continue;
            }
            for y in c[1] - 1..=c[1] + 1 {
                if y < 0 || y as usize >= self.dims[1] {
                    continue;
                }
                let row = (z as usize * self.dims[1] + y as usize) * self.dims[0];
                let x0 = (c[0] - 1).max(0) as usize;
                let x1 = ((c[0] + 1).min(self.dims[0] as i64 - 1)).max(-1);
                if x1 < x0 as i64 {
                    continue;
                }
                let (s, e) = (
                    self.starts[row + x0] as usize,
                    self.starts[row + x1 as usize + 1] as usize,
                );
                for &i in &self.items[s..e] {
                    f(i);
                }
            }
        }
    }
}

fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo, hi)
}

/// Gap between two boxes (0 when they overlap), metres.
fn box_gap(a: &([f32; 3], [f32; 3]), b: &([f32; 3], [f32; 3])) -> f32 {
    let mut s = 0.0f32;
    for d in 0..3 {
        let g = (a.0[d] - b.1[d]).max(b.0[d] - a.1[d]).max(0.0);
        s += g * g;
    }
    s.sqrt()
}

/// A body prepared for distance queries: strided vertices in discounted coordinates, their regions
/// and normals.
struct Prepared {
    points: Vec<[f32; 3]>,
    regions: Vec<u8>,
    normals: Vec<[f32; 3]>,
    bounds: ([f32; 3], [f32; 3]),
}

impl Prepared {
    fn new(p: &PersonInput, config: &ContactConfig) -> Self {
        let normals_all = vertex_normals(p.positions, p.triangles);
        let k = 1.0 / config.depth_discount;
        let mut points = Vec::new();
        let mut regions = Vec::new();
        let mut normals = Vec::new();
        for i in (0..p.positions.len()).step_by(config.vertex_stride) {
            let r = p.vertex_regions[i] as usize;
            let v = p.positions[i];
            if r >= REGION_COUNT || !v.iter().all(|x| x.is_finite()) {
                continue;
            }
            points.push([v[0], v[1], v[2] * k]);
            regions.push(r as u8);
            let n = normals_all[i];
            normals.push([n[0], n[1], n[2] * config.depth_discount]);
        }
        let bounds = bounds(&points);
        Self {
            points,
            regions,
            normals,
            bounds,
        }
    }
}

/// Closest squared distances per region pair (row = region of `a`) below `max`, in one pass over
/// the vertices of `a` against `b`'s grid; a region pair's distance is 0 where a vertex of either body
/// lies on the inside (against the normal) of its nearest vertex of the other within `max`.
fn region_distances(a: &Prepared, b: &Prepared, grid: &Grid, max: f32, d2: &mut [f32]) {
    let max2 = max * max;
    let mut best_b = vec![max2; b.points.len()];
    let mut near_b = vec![u32::MAX; b.points.len()];
    let inside = |p: [f32; 3], q: [f32; 3], n: [f32; 3]| {
        (p[0] - q[0]) * n[0] + (p[1] - q[1]) * n[1] + (p[2] - q[2]) * n[2] < 0.0
    };
    for (i, &p) in a.points.iter().enumerate() {
        let ra = a.regions[i] as usize;
        let row = &mut d2[ra * REGION_COUNT..(ra + 1) * REGION_COUNT];
        let mut best = max2;
        let mut nearest = u32::MAX;
        grid.for_near(p, |j| {
            let q = b.points[j as usize];
            let e = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            if e < max2 {
                let rb = b.regions[j as usize] as usize;
                if e < row[rb] {
                    row[rb] = e;
                }
                if e < best {
                    best = e;
                    nearest = j;
                }
                if e < best_b[j as usize] {
                    best_b[j as usize] = e;
                    near_b[j as usize] = i as u32;
                }
            }
        });
        if nearest != u32::MAX {
            let j = nearest as usize;
            if inside(p, b.points[j], b.normals[j]) {
                row[b.regions[j] as usize] = 0.0;
            }
        }
    }
    for (j, &i) in near_b.iter().enumerate() {
        if i != u32::MAX {
            let i = i as usize;
            if inside(b.points[j], a.points[i], a.normals[i]) {
                d2[a.regions[i] as usize * REGION_COUNT + b.regions[j] as usize] = 0.0;
            }
        }
    }
}

/// Adjacency counts: for each pixel of region r of `a`, every distinct region s of `b` within
/// `radius` pixels adds one to `counts[r * 75 + s]`.
pub fn adjacency_counts(
    a: &[u8],
    b: &[u8],
    width: usize,
    height: usize,
    radius: usize,
    counts: &mut [u32],
) {
    if width == 0 || height == 0 || a.len() != width * height || b.len() != width * height {
        return;
    }
    // box of b's pixels, grown by the radius
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for y in 0..height {
        let row = &b[y * width..(y + 1) * width];
        if let Some(first) = row.iter().position(|&v| v != 0) {
            let last = row.iter().rposition(|&v| v != 0).unwrap_or(first);
            x0 = x0.min(first);
            x1 = x1.max(last);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 == usize::MAX {
        return;
    }
    let (x0, y0) = (x0.saturating_sub(radius), y0.saturating_sub(radius));
    let (x1, y1) = ((x1 + radius).min(width - 1), (y1 + radius).min(height - 1));
    let mut seen = [u32::MAX; REGION_COUNT + 1];
    let mut stamp = 0u32;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let ra = a[y * width + x];
            if ra == 0 || ra as usize > REGION_COUNT {
                continue;
            }
            stamp += 1;
            let ra = ra as usize - 1;
            let (wy0, wy1) = (y.saturating_sub(radius), (y + radius).min(height - 1));
            let (wx0, wx1) = (x.saturating_sub(radius), (x + radius).min(width - 1));
            for wy in wy0..=wy1 {
                for &rb in &b[wy * width + wx0..=wy * width + wx1] {
                    let rb = rb as usize;
                    if rb != 0 && rb <= REGION_COUNT && seen[rb] != stamp {
                        seen[rb] = stamp;
                        counts[ra * REGION_COUNT + rb - 1] += 1;
                    }
                }
            }
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The estimator: configuration plus the per-pair computation.
#[derive(Debug, Clone)]
pub struct ContactEstimator {
    pub config: ContactConfig,
}

impl ContactEstimator {
    pub fn new(config: ContactConfig) -> Result<Self, ContactError> {
        config.validate()?;
        Ok(Self { config })
    }

    /// Estimates contact between `a` and `b`; `mask_size` is the part masks' `(width, height)`.
    pub fn estimate_pair(
        &self,
        a: &PersonInput,
        b: &PersonInput,
        mask_size: (usize, usize),
    ) -> Result<PairContact, ContactError> {
        let mask_len = (mask_size.0 * mask_size.1 > 0).then_some(mask_size.0 * mask_size.1);
        check_person(a, mask_len)?;
        check_person(b, mask_len)?;
        let pa = Prepared::new(a, &self.config);
        let pb = Prepared::new(b, &self.config);
        self.estimate_prepared(a, b, &pa, &pb, mask_size)
    }

    fn estimate_prepared(
        &self,
        a: &PersonInput,
        b: &PersonInput,
        pa: &Prepared,
        pb: &Prepared,
        (width, height): (usize, usize),
    ) -> Result<PairContact, ContactError> {
        let c = &self.config;
        let mut out = PairContact::none(a.person_id, b.person_id);
        if pa.points.is_empty()
            || pb.points.is_empty()
            || box_gap(&pa.bounds, &pb.bounds) > c.max_distance_m
        {
            return Ok(out);
        }
        // 3D: closest distances per region pair over the boxes' overlap (grown by the gate)
        let max = c.search_distance_m();
        let lo = [0, 1, 2].map(|d| pa.bounds.0[d].max(pb.bounds.0[d]) - max);
        let hi = [0, 1, 2].map(|d| pa.bounds.1[d].min(pb.bounds.1[d]) + max);
        let mut d2 = vec![f32::INFINITY; SIGNATURE_LEN];
        let grid_b = Grid::new(&pb.points, lo, hi, max);
        region_distances(pa, pb, &grid_b, max, &mut d2);
        // 2D: adjacency of the two part masks
        let mut adjacency = vec![0u32; SIGNATURE_LEN];
        let have_masks = a.part_mask.is_some() && b.part_mask.is_some() && width * height > 0;
        if let (Some(ma), Some(mb)) = (a.part_mask, b.part_mask) {
            if c.adjacency_weight > 0.0 || c.min_adjacent_pixels > 0 {
                // both directions, so that the result does not depend on which person is a
                let radius = c.adjacency_px as usize;
                adjacency_counts(ma, mb, width, height, radius, &mut adjacency);
                let mut reverse = vec![0u32; SIGNATURE_LEN];
                adjacency_counts(mb, ma, width, height, radius, &mut reverse);
                for r in 0..REGION_COUNT {
                    for s in 0..REGION_COUNT {
                        adjacency[r * REGION_COUNT + s] += reverse[s * REGION_COUNT + r];
                    }
                }
            }
        }
        let closest = d2.iter().copied().fold(f32::INFINITY, f32::min).sqrt();
        let shift = closest.min(c.offset_tolerance_m);
        for i in 0..SIGNATURE_LEN {
            if !d2[i].is_finite() {
                continue;
            }
            out.distance[i] = d2[i].sqrt();
            let d = (out.distance[i] - shift).max(0.0);
            if d > c.max_distance_m || (have_masks && adjacency[i] < c.min_adjacent_pixels) {
                continue;
            }
            let adj = 1.0 - (-(adjacency[i] as f32) / c.adjacency_pixels).exp();
            let logit = (c.contact_distance_m - d) / c.distance_scale_m + c.adjacency_weight * adj;
            let p = sigmoid(logit);
            out.signature[i] = p;
            let (r, s) = (i / REGION_COUNT, i % REGION_COUNT);
            out.segmentation_a[r] = out.segmentation_a[r].max(p);
            out.segmentation_b[s] = out.segmentation_b[s].max(p);
            out.probability = out.probability.max(p);
        }
        out.adjacency = adjacency;
        Ok(out)
    }

    /// Estimates every unordered pair of `people` (sorted by person id, a < b). At most
    /// `max_pairs` pairs, the closest by body bounding boxes, are computed; the others are returned
    /// with probability 0. `mask_size` is the part masks' `(width, height)`.
    pub fn estimate_all(
        &self,
        people: &[PersonInput],
        mask_size: (usize, usize),
    ) -> Result<Vec<PairContact>, ContactError> {
        let mask_len = (mask_size.0 * mask_size.1 > 0).then_some(mask_size.0 * mask_size.1);
        for p in people {
            check_person(p, mask_len)?;
        }
        let mut order: Vec<usize> = (0..people.len()).collect();
        order.sort_by_key(|&i| people[i].person_id);
        let prepared: Vec<Prepared> = order
            .iter()
            .map(|&i| Prepared::new(&people[i], &self.config))
            .collect();
        let mut pairs = Vec::new();
        for x in 0..order.len() {
            for y in x + 1..order.len() {
                pairs.push((x, y, box_gap(&prepared[x].bounds, &prepared[y].bounds)));
            }
        }
        let mut by_gap: Vec<usize> = (0..pairs.len()).collect();
        by_gap.sort_by(|&i, &j| pairs[i].2.total_cmp(&pairs[j].2));
        let mut chosen = vec![false; pairs.len()];
        for &i in by_gap.iter().take(self.config.max_pairs) {
            chosen[i] = true;
        }
        let mut out = Vec::with_capacity(pairs.len());
        for (k, &(x, y, _)) in pairs.iter().enumerate() {
            let (a, b) = (&people[order[x]], &people[order[y]]);
            if chosen[k] {
                out.push(self.estimate_prepared(a, b, &prepared[x], &prepared[y], mask_size)?);
            } else {
                out.push(PairContact::none(a.person_id, b.person_id));
            }
        }
        Ok(out)
    }
}

/// The inputs of every person of a frame: each person of `people` that has a Body mesh (else any
/// labelled mesh) in `meshes`; people without one are left out (the second value lists them).
pub fn person_inputs<'a>(
    people: &People<'a>,
    meshes: &Meshes<'a>,
) -> (Vec<PersonInput<'a>>, Vec<u32>) {
    let mask_len = people.info.mask_width as usize * people.info.mask_height as usize;
    let mut inputs = Vec::new();
    let mut missing = Vec::new();
    for (i, p) in people.persons.iter().enumerate() {
        let views: Vec<_> = meshes
            .iter()
            .filter(|m| m.record.person_id == p.person_id && m.vertex_labels.is_some())
            .collect();
        let mesh = views
            .iter()
            .find(|m| m.record.kind == MeshKind::Body as u32)
            .or_else(|| views.first());
        let Some(m) = mesh else {
            missing.push(p.person_id);
            continue;
        };
        let part_mask = (!people.part_masks.is_empty() && mask_len > 0)
            .then(|| &people.part_masks[i * mask_len..(i + 1) * mask_len]);
        inputs.push(PersonInput {
            person_id: p.person_id,
            positions: m.positions,
            triangles: m.triangles,
            vertex_regions: m.vertex_labels.unwrap_or(&[]),
            part_mask,
        });
    }
    (inputs, missing)
}

/// The `Contacts` message of `pairs`.
pub fn contacts_message(pairs: &[PairContact]) -> ContactsBuf {
    let mut b = ContactsBuf::default();
    for p in pairs {
        let pair = PairRecord {
            person_a: p.person_a,
            person_b: p.person_b,
            probability: p.probability,
            reserved: 0,
        };
        b.push(pair, &p.segmentation_a, &p.segmentation_b, &p.signature);
    }
    b
}

/// The per-frame JSON written with `write_json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairJson {
    pub person_a: u32,
    pub person_b: u32,
    pub probability: f32,
    /// Region pairs (region of a, region of b) at or above the threshold.
    pub regions: Vec<[usize; 2]>,
    /// Regions of a and of b at or above the threshold.
    pub segmentation_a: Vec<usize>,
    pub segmentation_b: Vec<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameJson {
    pub format: String,
    pub frame_index: u64,
    pub threshold: f32,
    pub pairs: Vec<PairJson>,
}

impl FrameJson {
    pub fn new(frame_index: u64, threshold: f32, pairs: &[PairContact]) -> Self {
        let above =
            |s: &[f32; REGION_COUNT]| (0..REGION_COUNT).filter(|&r| s[r] >= threshold).collect();
        Self {
            format: "troupe-contacts/1".into(),
            frame_index,
            threshold,
            pairs: pairs
                .iter()
                .map(|p| PairJson {
                    person_a: p.person_a,
                    person_b: p.person_b,
                    probability: p.probability,
                    regions: p.region_pairs(threshold),
                    segmentation_a: above(&p.segmentation_a),
                    segmentation_b: above(&p.segmentation_b),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adjacency_counts_neighbouring_regions_only() {
        // a: region 0 on the left half; b: region 4 starting two pixels to the right
        let (w, h) = (10, 4);
        let mut a = vec![0u8; w * h];
        let mut b = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..4 {
                a[y * w + x] = 1;
            }
            for x in 6..10 {
                b[y * w + x] = 5;
            }
        }
        let mut c = vec![0u32; SIGNATURE_LEN];
        adjacency_counts(&a, &b, w, h, 2, &mut c);
        // only column x = 3 of a is within 2 px of b's x = 5.. no: b starts at 6, so x = 4 would be
        // needed; nothing is adjacent at radius 2 from x = 3 (distance 3)
        assert_eq!(c.iter().sum::<u32>(), 0);
        adjacency_counts(&a, &b, w, h, 3, &mut c);
        assert_eq!(c[4], h as u32);
        assert_eq!(c.iter().sum::<u32>(), h as u32);
    }

    #[test]
    fn config_rejects_bad_values() {
        let c = ContactConfig {
            distance_scale_m: 0.0,
            ..ContactConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("distance_scale_m"), "{e}");
    }
}
