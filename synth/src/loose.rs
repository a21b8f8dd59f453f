//! Loose procedural garments (skirts, dresses, coats, wide trousers, hoodies with hoods, long
//! hair), built around the posed body and draped on it by a small XPBD cloth solver.
//!
//! A garment is one or more grid panels (a tube around an axis, or an open patch). Each panel is
//! made from the posed body: per row, the 2-D convex hull of the body's cross-section (the
//! vertices of the regions it covers, in a slab about the row's plane), grown by the design's ease
//! and flare. The panels are then draped ([`drape`]): gravity, distance constraints along the
//! grid (stretch, weak compression, shear and bending), pinned top rows (waistband, shoulders,
//! scalp) and collision against every body of the scene (and the loose garments already draped)
//! with a margin, then an exact push-out against the bodies' signed distance. Finally each panel
//! is given thickness: an inner surface along the inward normals, joined to the outer one at
//! every hem (boundary edge), so every garment is closed (watertight) and outward-wound.

use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;

use crate::rng::Rng;

/// Which garments may be drawn: the training designs or the held-out test family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// The training designs.
    Train,
    /// The held-out designs (a test family no training scene contains).
    Test,
}

impl Split {
    /// Parses `train` or `test`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "train" => Some(Split::Train),
            "test" => Some(Split::Test),
            _ => None,
        }
    }
    /// `train` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

/// What a loose garment is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LooseKind {
    /// A flared tube from the waist.
    Skirt,
    /// A tube from the chest, following the torso to the waist, flared below.
    Dress,
    /// An open-front shell over the torso, with sleeves.
    Coat,
    /// A waist tube and two flared leg tubes to the ankles.
    WideTrousers,
    /// A closed torso shell with sleeves and a hood.
    Hoodie,
    /// A sheet from the scalp down the back.
    LongHair,
}

/// A garment design: a kind and its measures.
#[derive(Debug, Clone, Copy)]
pub struct Design {
    /// The design's name (`scene.json` `garments` and `loose[].design`).
    pub name: &'static str,
    /// What it is.
    pub kind: LooseKind,
    /// Train or held-out test family.
    pub split: Split,
    /// Drawn for women only (Anny's gender phenotype >= 0.5).
    pub women_only: bool,
    /// Length: skirts and dresses, the share of the hip-to-ankle height below the hips; coats
    /// and hoodies, the share of the hip-to-knee height below the hips; hair, metres below the
    /// shoulders; trousers: unused (to the ankles).
    pub length: f32,
    /// Room left around the body at the top (metres).
    pub ease: f32,
    /// Radius gained per metre along the garment (below the waist or knee).
    pub flare: f32,
    /// Sleeve length as a share of shoulder to wrist (coats and hoodies).
    pub sleeves: f32,
}

#[allow(clippy::too_many_arguments)]
const fn d(
    name: &'static str,
    kind: LooseKind,
    split: Split,
    women_only: bool,
    length: f32,
    ease: f32,
    flare: f32,
    sleeves: f32,
) -> Design {
    Design {
        name,
        kind,
        split,
        women_only,
        length,
        ease,
        flare,
        sleeves,
    }
}

/// Every design. The test family are other cuts of the same kinds (longer, wider), never drawn
/// for `--split train`.
pub const DESIGNS: [Design; 12] = {
    use LooseKind::*;
    use Split::*;
    [
        d("skirt_aline", Skirt, Train, true, 0.5, 0.02, 0.45, 0.0),
        d("skirt_midi", Skirt, Train, true, 0.72, 0.02, 0.32, 0.0),
        d("dress_shift", Dress, Train, true, 0.6, 0.025, 0.35, 0.0),
        d("coat_jacket", Coat, Train, false, 0.3, 0.035, 0.15, 0.97),
        d(
            "trousers_wide",
            WideTrousers,
            Train,
            false,
            1.0,
            0.03,
            0.12,
            0.0,
        ),
        d("hoodie", Hoodie, Train, false, 0.2, 0.04, 0.08, 1.0),
        d("hair_long", LongHair, Train, true, 0.18, 0.012, 0.0, 0.0),
        d("skirt_maxi", Skirt, Test, true, 0.95, 0.02, 0.3, 0.0),
        d("dress_long", Dress, Test, true, 0.88, 0.025, 0.4, 0.0),
        d("coat_long", Coat, Test, false, 0.85, 0.04, 0.2, 0.9),
        d(
            "trousers_flared",
            WideTrousers,
            Test,
            false,
            1.0,
            0.025,
            0.25,
            0.0,
        ),
        d(
            "hair_very_long",
            LongHair,
            Test,
            true,
            0.32,
            0.012,
            0.0,
            0.0,
        ),
    ]
};

/// What `scene.json` records of a person's loose garment (`people[k].loose[]`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct LooseRecord {
    /// The design's name.
    pub design: &'static str,
    /// Its kind.
    pub kind: LooseKind,
    /// Its family: `train` or `test`.
    pub split: Split,
    /// Ease drawn for this person (metres).
    pub ease_m: f32,
    /// Flare drawn for this person.
    pub flare: f32,
    /// Its vertices and triangles in the clothed mesh (closed shell, both surfaces).
    pub vertices: usize,
    /// Triangles.
    pub triangles: usize,
    /// Outer-surface vertices the drape's exact check found closer than the margin to a body
    /// and pushed out.
    pub pushed_out: usize,
}

/// A built loose garment: a closed mesh, which of its triangles face the body, and its record.
pub struct LooseGarment {
    /// Closed, outward-wound shell (world).
    pub mesh: TriMesh,
    /// Per triangle: how far in front of it a point is covered (metres): 0 for the outer
    /// surface and the rims, the panel's reach for the inner (body-facing) surface.
    pub reach: Vec<f32>,
    /// Outer-surface vertices (indices into `mesh`) and their outward normals.
    pub outer: Vec<(u32, [f32; 3])>,
    /// The record.
    pub record: LooseRecord,
}

// Keypoints (Anny's 23).
const NOSE: usize = 0;
const L_SHOULDER: usize = 5;
const R_SHOULDER: usize = 6;
const L_ELBOW: usize = 7;
const R_ELBOW: usize = 8;
const L_WRIST: usize = 9;
const R_WRIST: usize = 10;
const L_HIP: usize = 11;
const R_HIP: usize = 12;
const L_KNEE: usize = 13;
const R_KNEE: usize = 14;
const L_ANKLE: usize = 15;
const R_ANKLE: usize = 16;

/// Garment thickness (inner surface to outer, metres).
pub const THICKNESS: f32 = 0.004;
/// Smallest distance of the outer surface from any body while draping (metres).
pub const MARGIN: f32 = 0.012;
/// How far under a tube's inner surface a point is covered (metres).
const TUBE_REACH: f32 = 0.4;
/// How far under a hood's or hair's inner surface a point is covered (metres): the scalp, not
/// the face.
const DOME_REACH: f32 = 0.045;
/// Cell of the collision grid (metres): collider points within one cell are found.
const COLLIDER_CELL: f32 = 0.02;
/// Smallest distance of any garment vertex from a body after the exact check (metres).
pub const MIN_CLEARANCE: f32 = 0.002;

type V3 = [f32; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: V3, s: f32) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(u: V3, v: V3) -> V3 {
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}
fn norm(a: V3) -> f32 {
    dot(a, a).sqrt()
}
fn unit(a: V3) -> V3 {
    let l = norm(a);
    if l < 1e-12 {
        [0.0, 0.0, 1.0]
    } else {
        scale(a, 1.0 / l)
    }
}
fn lerp(a: V3, b: V3, t: f32) -> V3 {
    add(a, scale(sub(b, a), t))
}
fn mid(a: V3, b: V3) -> V3 {
    lerp(a, b, 0.5)
}
const UP: V3 = [0.0, 0.0, 1.0];

/// The posed body a garment is made for (world frame).
pub struct Body<'a> {
    /// Vertices.
    pub vertices: &'a [V3],
    /// Unit vertex normals.
    pub normals: &'a [V3],
    /// Triangles.
    pub faces: &'a [[u32; 3]],
    /// Region of every vertex.
    pub vertex_regions: &'a [u8],
    /// Region of every face.
    pub face_regions: &'a [u8],
    /// Region names (75).
    pub region_names: &'a [String],
    /// The 23 keypoints.
    pub keypoints: &'a [V3],
}

impl Body<'_> {
    /// Per vertex: whether its region name starts with one of `prefixes`.
    fn mask(&self, prefixes: &[&str]) -> Vec<bool> {
        let by_region: Vec<bool> = self
            .region_names
            .iter()
            .map(|n| prefixes.iter().any(|p| n.starts_with(p)))
            .collect();
        self.vertex_regions
            .iter()
            .map(|&r| by_region.get(r as usize).copied().unwrap_or(false))
            .collect()
    }
    fn kp(&self, i: usize) -> V3 {
        self.keypoints[i]
    }
    /// The person's left (unit, horizontal) and forward (unit, horizontal).
    fn lateral(&self) -> (V3, V3) {
        let l = sub(self.kp(L_HIP), self.kp(R_HIP));
        let s = sub(self.kp(L_SHOULDER), self.kp(R_SHOULDER));
        let left = unit([l[0] + s[0], l[1] + s[1], 0.0]);
        (left, cross(left, UP))
    }
}

/// A grid panel: `rows` x `cols` vertices, row-major; tubes wrap around (`wrap`).
struct Panel {
    rows: usize,
    cols: usize,
    wrap: bool,
    pos: Vec<V3>,
    pinned: Vec<bool>,
    /// A point inside the garment per row (for the outward direction).
    centre: Vec<V3>,
    /// How far under its inner surface the panel covers the body (metres): the whole width of
    /// a tube; a few centimetres for a hood or hair, whose inner surface also faces the face.
    reach: f32,
}

/// Convex hull (counter-clockwise) of 2-D points (monotone chain).
fn hull(mut p: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cr = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut h: Vec<[f32; 2]> = Vec::with_capacity(2 * p.len());
    for &q in &p {
        while h.len() >= 2 && cr(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
            h.pop();
        }
        h.push(q);
    }
    let lower = h.len() + 1;
    for &q in p.iter().rev().skip(1) {
        while h.len() >= lower && cr(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
            h.pop();
        }
        h.push(q);
    }
    h.pop();
    h
}

/// Distance from `c` along unit direction `u` to the boundary of the convex polygon `h` (c
/// inside), or 0 when `h` is degenerate.
fn ray_to_hull(h: &[[f32; 2]], c: [f32; 2], u: [f32; 2]) -> f32 {
    let mut best = 0f32;
    for i in 0..h.len() {
        let a = h[i];
        let b = h[(i + 1) % h.len()];
        let e = [b[0] - a[0], b[1] - a[1]];
        let den = u[0] * e[1] - u[1] * e[0];
        if den.abs() < 1e-12 {
            continue;
        }
        let w = [a[0] - c[0], a[1] - c[1]];
        let t = (w[0] * e[1] - w[1] * e[0]) / den;
        let s = (w[0] * u[1] - w[1] * u[0]) / den;
        if t > 0.0 && (-1e-4..=1.0 + 1e-4).contains(&s) {
            best = best.max(t);
        }
    }
    best
}

/// Area centroid of a convex polygon (vertex mean when degenerate).
fn polygon_centroid(h: &[[f32; 2]]) -> [f32; 2] {
    let (mut a, mut cx, mut cy) = (0f32, 0f32, 0f32);
    for i in 0..h.len() {
        let p = h[i];
        let q = h[(i + 1) % h.len()];
        let w = p[0] * q[1] - q[0] * p[1];
        a += w;
        cx += (p[0] + q[0]) * w;
        cy += (p[1] + q[1]) * w;
    }
    if a.abs() < 1e-9 {
        let n = h.len().max(1) as f32;
        return [
            h.iter().map(|p| p[0]).sum::<f32>() / n,
            h.iter().map(|p| p[1]).sum::<f32>() / n,
        ];
    }
    [cx / (3.0 * a), cy / (3.0 * a)]
}

/// How a tube's radius grows along it.
struct Radius {
    /// Ease per row (metres).
    ease: Vec<f32>,
    /// Flare per metre of arc length, applied from row `flare_from` on.
    flare: f32,
    flare_from: usize,
    /// The radius never shrinks below the previous row's plus the flare (skirts).
    monotone: bool,
}

/// A tube around the polyline `axis` (rows sampled by arc length, top first), around the masked
/// vertices; columns over `theta` (radians from `reference`, about the axis). `lateral_limit`
/// drops slab vertices farther than that from the axis.
#[allow(clippy::too_many_arguments)]
fn tube(
    body: &Body,
    mask: &[bool],
    axis: &[V3],
    rows: usize,
    cols: usize,
    theta: (f32, f32),
    wrap: bool,
    reference: V3,
    radius: &Radius,
    lateral_limit: f32,
    pinned_rows: usize,
) -> Panel {
    // Arc length of the axis.
    let mut acc = vec![0f32];
    for w in axis.windows(2) {
        acc.push(acc[acc.len() - 1] + norm(sub(w[1], w[0])));
    }
    let total = acc[acc.len() - 1].max(1e-6);
    let at = |s: f32| -> (V3, V3) {
        let s = s.clamp(0.0, total);
        let mut k = 0;
        while k + 2 < acc.len() && acc[k + 1] < s {
            k += 1;
        }
        let seg = (acc[k + 1] - acc[k]).max(1e-9);
        let p = lerp(axis[k], axis[k + 1], (s - acc[k]) / seg);
        // Tangent blended across joints over 6 cm.
        let t0 = unit(sub(axis[k + 1], axis[k]));
        let mut t = t0;
        if k + 2 < axis.len() && acc[k + 1] - s < 0.06 {
            let t1 = unit(sub(axis[k + 2], axis[k + 1]));
            let w = 0.5 * (1.0 - (acc[k + 1] - s) / 0.06);
            t = unit(lerp(t0, t1, w));
        } else if k > 0 && s - acc[k] < 0.06 {
            let tp = unit(sub(axis[k], axis[k - 1]));
            let w = 0.5 * (1.0 - (s - acc[k]) / 0.06);
            t = unit(lerp(t0, tp, w));
        }
        (p, t)
    };
    let spacing = total / (rows - 1).max(1) as f32;
    let slab = (0.5 * spacing).max(0.012);
    let mut pos = Vec::with_capacity(rows * cols);
    let mut centres = Vec::with_capacity(rows);
    let mut prev: Option<Vec<f32>> = None;
    let col_angle = |j: usize| {
        if wrap {
            theta.0 + (theta.1 - theta.0) * j as f32 / cols as f32
        } else {
            theta.0 + (theta.1 - theta.0) * j as f32 / (cols - 1) as f32
        }
    };
    let mut last_centre2 = [0f32; 2];
    for i in 0..rows {
        let s = i as f32 * spacing;
        let (c, a) = at(s);
        // The reference across the axis (up when the axis runs along the reference).
        let r1 = sub(reference, scale(a, dot(reference, a)));
        let r2 = sub(UP, scale(a, dot(UP, a)));
        let e1 = unit(if norm(r1) >= 0.3 || norm(r1) >= norm(r2) {
            r1
        } else {
            r2
        });
        let e2 = cross(a, e1);
        let pts: Vec<[f32; 2]> = body
            .vertices
            .iter()
            .zip(mask)
            .filter(|(_, m)| **m)
            .filter_map(|(v, _)| {
                let r = sub(*v, c);
                if dot(r, a).abs() > slab {
                    return None;
                }
                let q = [dot(r, e1), dot(r, e2)];
                (q[0].hypot(q[1]) < lateral_limit).then_some(q)
            })
            .collect();
        let h = hull(pts);
        // Below the flare start a monotone (hanging) tube keeps its axis: a centre that moved
        // with each row's hull would make the surface zig-zag.
        let frozen = radius.monotone && i > radius.flare_from && prev.is_some();
        let centre2 = if h.len() >= 3 && !frozen {
            polygon_centroid(&h)
        } else {
            last_centre2
        };
        last_centre2 = centre2;
        let centre = add(c, add(scale(e1, centre2[0]), scale(e2, centre2[1])));
        let mut radii = Vec::with_capacity(cols);
        for j in 0..cols {
            let t = col_angle(j);
            let u = [t.cos(), t.sin()];
            let hr = if h.len() >= 3 {
                ray_to_hull(&h, centre2, u)
            } else {
                0.0
            };
            let flare = if i >= radius.flare_from {
                radius.flare * spacing
            } else {
                0.0
            };
            let mut r = hr + radius.ease[i];
            if let Some(p) = &prev {
                if radius.monotone && i >= radius.flare_from {
                    r = r.max(p[j] + flare);
                } else if hr == 0.0 {
                    r = p[j] + flare;
                } else if i >= radius.flare_from {
                    // flare over the body's own width: the accumulated extra radius
                    r += radius.flare * (s - radius.flare_from as f32 * spacing);
                }
            }
            radii.push(r.max(0.02));
        }
        for (j, r) in radii.iter().enumerate() {
            let t = col_angle(j);
            let dir = add(scale(e1, t.cos()), scale(e2, t.sin()));
            pos.push(add(centre, scale(dir, *r)));
        }
        centres.push(centre);
        prev = Some(radii);
    }
    let pinned = (0..rows * cols).map(|k| k / cols < pinned_rows).collect();
    Panel {
        rows,
        cols,
        wrap,
        pos,
        pinned,
        centre: centres,
        reach: TUBE_REACH,
    }
}

/// An open patch over a sphere about `centre` (radius `r`): rows over elevation `phi` (top
/// first), columns over azimuth `theta` from `back` towards `left`; rows below the equator are
/// continued straight down by `drop` metres (hair).
#[allow(clippy::too_many_arguments)]
fn dome(
    centre: V3,
    r: f32,
    back: V3,
    left: V3,
    phi: (f32, f32),
    theta: (f32, f32),
    drop: f32,
    rows: usize,
    cols: usize,
    pinned_rows: usize,
) -> Panel {
    let mut pos = Vec::with_capacity(rows * cols);
    let mut centres = Vec::with_capacity(rows);
    // Arc length over the sphere part, then the straight drop, split evenly over rows.
    let sphere_len = r * (phi.0 - phi.1).max(0.0);
    let total = sphere_len + drop;
    for i in 0..rows {
        let s = total * i as f32 / (rows - 1) as f32;
        let (ph, down) = if s <= sphere_len {
            (phi.0 - s / r, 0.0)
        } else {
            (phi.1, s - sphere_len)
        };
        let ring_c = add(centre, scale(UP, r * ph.sin() - down));
        centres.push(add(centre, scale(UP, -down)));
        for j in 0..cols {
            let t = theta.0 + (theta.1 - theta.0) * j as f32 / (cols - 1) as f32;
            let dir = add(scale(back, t.cos()), scale(left, t.sin()));
            pos.push(add(ring_c, scale(dir, r * ph.cos())));
        }
    }
    let pinned = (0..rows * cols).map(|k| k / cols < pinned_rows).collect();
    Panel {
        rows,
        cols,
        wrap: false,
        pos,
        pinned,
        centre: centres,
        reach: DOME_REACH,
    }
}

/// Points and outward normals to collide with, bucketed in a uniform grid (CSR) for nearest
/// queries.
pub struct Collider {
    points: Vec<V3>,
    normals: Vec<V3>,
    /// Per point: the clearance it asks for (metres).
    margin: Vec<f32>,
    lo: V3,
    cell: f32,
    dims: [usize; 3],
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Collider {
    /// Buckets `points` (with unit outward `normals` and per-point margins) that lie within the
    /// box `lo`..`hi`.
    pub fn new(sets: &[(&[V3], &[V3], f32)], lo: V3, hi: V3, cell: f32) -> Self {
        let mut points = Vec::new();
        let mut normals = Vec::new();
        let mut margin = Vec::new();
        for (p, n, m) in sets {
            for (x, y) in p.iter().zip(n.iter()) {
                if (0..3).all(|k| x[k] >= lo[k] && x[k] <= hi[k]) {
                    points.push(*x);
                    normals.push(*y);
                    margin.push(*m);
                }
            }
        }
        let dims = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / cell).ceil() as usize).max(1));
        let ncell = dims[0] * dims[1] * dims[2];
        let idx = |p: V3| -> usize {
            let c = [0, 1, 2].map(|k| (((p[k] - lo[k]) / cell) as usize).min(dims[k] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let mut count = vec![0u32; ncell + 1];
        for p in &points {
            count[idx(*p) + 1] += 1;
        }
        for k in 0..ncell {
            count[k + 1] += count[k];
        }
        let start = count.clone();
        let mut fill = count;
        let mut items = vec![0u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = idx(*p);
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self {
            points,
            normals,
            margin,
            lo,
            cell,
            dims,
            start,
            items,
        }
    }

    /// The nearest point within one cell of `p`: (point, normal, margin).
    fn nearest(&self, p: V3) -> Option<(V3, V3, f32)> {
        let c = [0, 1, 2].map(|k| ((p[k] - self.lo[k]) / self.cell).floor() as i64);
        let mut best = (f32::INFINITY, u32::MAX);
        for z in c[2] - 1..=c[2] + 1 {
            if z < 0 || z >= self.dims[2] as i64 {
                continue;
            }
            for y in c[1] - 1..=c[1] + 1 {
                if y < 0 || y >= self.dims[1] as i64 {
                    continue;
                }
                for x in c[0] - 1..=c[0] + 1 {
                    if x < 0 || x >= self.dims[0] as i64 {
                        continue;
                    }
                    let cell =
                        ((z as usize * self.dims[1]) + y as usize) * self.dims[0] + x as usize;
                    for &i in &self.items[self.start[cell] as usize..self.start[cell + 1] as usize]
                    {
                        let q = self.points[i as usize];
                        let d = sub(p, q);
                        let d2 = dot(d, d);
                        if d2 < best.0 || (d2 == best.0 && i < best.1) {
                            best = (d2, i);
                        }
                    }
                }
            }
        }
        (best.1 != u32::MAX).then(|| {
            let i = best.1 as usize;
            (self.points[i], self.normals[i], self.margin[i])
        })
    }
}

/// Settings of the cloth solver.
#[derive(Debug, Clone, Copy)]
pub struct DrapeSettings {
    /// Substeps (each: gravity, one pass over the constraints, collisions).
    pub substeps: usize,
    /// Substep length (seconds).
    pub dt: f32,
    /// Velocity kept per substep.
    pub damping: f32,
    /// Compliance of stretching, compression and bending (XPBD alpha, m/N).
    pub stretch: f32,
    /// Compliance of compression (cloth buckles rather than shrinks).
    pub compress: f32,
    /// Compliance of the bending (two-apart) constraints.
    pub bend: f32,
    /// Share of the tangential motion removed at a contact.
    pub friction: f32,
}

impl Default for DrapeSettings {
    fn default() -> Self {
        Self {
            substeps: 120,
            dt: 1.0 / 240.0,
            damping: 0.985,
            stretch: 0.0,
            compress: 2e-6,
            bend: 2e-5,
            friction: 0.4,
        }
    }
}

/// Drapes the vertices `x` (pinned ones stay) with distance constraints `cons` (a, b, rest,
/// compliance), gravity and `collider`.
fn drape(
    x: &mut [V3],
    pinned: &[bool],
    cons: &[(u32, u32, f32, f32, f32)],
    collider: &Collider,
    s: &DrapeSettings,
) {
    let n = x.len();
    let mut v = vec![[0f32; 3]; n];
    let mut p = x.to_vec();
    let dt2 = s.dt * s.dt;
    const REFRESH: usize = 4;
    let mut contact: Vec<Option<(V3, V3, f32)>> = vec![None; n];
    for step in 0..s.substeps {
        for i in 0..n {
            if pinned[i] {
                continue;
            }
            v[i][2] -= 9.81 * s.dt;
            v[i] = scale(v[i], s.damping);
            p[i] = add(x[i], scale(v[i], s.dt));
        }
        for &(a, b, rest, a_stretch, a_compress) in cons {
            let (a, b) = (a as usize, b as usize);
            let wa = if pinned[a] { 0.0 } else { 1.0 };
            let wb = if pinned[b] { 0.0 } else { 1.0 };
            if wa + wb == 0.0 {
                continue;
            }
            let dlt = sub(p[a], p[b]);
            let len = norm(dlt);
            if len < 1e-9 {
                continue;
            }
            let c = len - rest;
            let alpha = if c > 0.0 { a_stretch } else { a_compress } / dt2;
            let lambda = -c / (wa + wb + alpha);
            let g = scale(dlt, 1.0 / len);
            p[a] = add(p[a], scale(g, lambda * wa));
            p[b] = sub(p[b], scale(g, lambda * wb));
        }
        for i in 0..n {
            if pinned[i] {
                continue;
            }
            // The nearest collider point is looked up every few substeps and its tangent plane
            // reused in between (vertices move millimetres per substep).
            if step % REFRESH == 0 {
                contact[i] = collider.nearest(p[i]);
            }
            if let Some((q, nq, m)) = contact[i] {
                let depth = m - dot(sub(p[i], q), nq);
                if depth > 0.0 {
                    p[i] = add(p[i], scale(nq, depth));
                    // Friction: remove part of the tangential motion of this substep.
                    let mv = sub(p[i], x[i]);
                    let tang = sub(mv, scale(nq, dot(mv, nq)));
                    p[i] = sub(p[i], scale(tang, s.friction));
                }
            }
        }
        for i in 0..n {
            if !pinned[i] {
                v[i] = scale(sub(p[i], x[i]), 1.0 / s.dt);
                x[i] = p[i];
            }
        }
    }
}

/// Distance constraints of a panel whose vertices start at `base`: structural, shear and
/// bending (two apart).
fn constraints(pl: &Panel, base: u32, s: &DrapeSettings, out: &mut Vec<(u32, u32, f32, f32, f32)>) {
    let (r, c) = (pl.rows, pl.cols);
    let id = |i: usize, j: usize| (i * c + j) as u32;
    let mut push = |a: u32, b: u32, stretch: f32, compress: f32| {
        let rest = norm(sub(pl.pos[a as usize], pl.pos[b as usize]));
        out.push((a + base, b + base, rest, stretch, compress));
    };
    let colj = |j: usize, k: usize| -> Option<usize> {
        if pl.wrap {
            Some((j + k) % c)
        } else {
            (j + k < c).then_some(j + k)
        }
    };
    for i in 0..r {
        for j in 0..c {
            if let Some(j1) = colj(j, 1) {
                // rows keep their length too: the cloth folds out of its plane instead
                push(id(i, j), id(i, j1), s.stretch, s.stretch);
            }
            if i + 1 < r {
                // rows keep their spacing both ways (a hanging garment does not concertina)
                push(id(i, j), id(i + 1, j), s.stretch, s.stretch);
                if let Some(j1) = colj(j, 1) {
                    push(id(i, j), id(i + 1, j1), s.compress, s.compress);
                    push(id(i, j1), id(i + 1, j), s.compress, s.compress);
                }
            }
            if let Some(j2) = colj(j, 2) {
                push(id(i, j), id(i, j2), s.bend, s.bend);
            }
            if i + 2 < r {
                push(id(i, j), id(i + 2, j), s.bend, s.bend);
            }
        }
    }
}

/// Triangles of a panel's grid (local indices), wound so that their normals point away from the
/// row centres.
fn grid_triangles(pl: &Panel) -> Vec<[u32; 3]> {
    let (r, c) = (pl.rows, pl.cols);
    let id = |i: usize, j: usize| (i * c + j) as u32;
    let jn = if pl.wrap { c } else { c - 1 };
    let mut t = Vec::new();
    for i in 0..r - 1 {
        for j in 0..jn {
            let j1 = (j + 1) % c;
            let (a, b, cc, dd) = (id(i, j), id(i, j1), id(i + 1, j), id(i + 1, j1));
            t.push([a, cc, b]);
            t.push([b, cc, dd]);
        }
    }
    // Orientation: the mean of (normal . (vertex - row centre)) must be positive.
    let mut score = 0f32;
    for tri in &t {
        let [a, b, cc] = tri.map(|i| pl.pos[i as usize]);
        let n = cross(sub(b, a), sub(cc, a));
        let row = tri[0] as usize / c;
        score += dot(n, sub(a, pl.centre[row]));
    }
    if score < 0.0 {
        for tri in &mut t {
            tri.swap(1, 2);
        }
    }
    t
}

fn unit_vertex_normals(pos: &[V3], tris: &[[u32; 3]]) -> Vec<V3> {
    crate::garment::vertex_normals(pos, tris)
        .into_iter()
        .map(unit)
        .collect()
}

/// A closed shell from an outer surface (positions, outward-wound triangles): an inner copy
/// `THICKNESS` inwards, reversed, and a rim strip along every boundary edge. Returns the mesh,
/// the per-triangle inner flags and the outer normals.
fn thicken(outer: &[V3], tris: &[[u32; 3]]) -> (Vec<V3>, Vec<[u32; 3]>, Vec<bool>, Vec<V3>) {
    let n = outer.len() as u32;
    let normals = unit_vertex_normals(outer, tris);
    let mut pos = outer.to_vec();
    pos.extend(
        outer
            .iter()
            .zip(&normals)
            .map(|(p, m)| sub(*p, scale(*m, THICKNESS))),
    );
    let mut out: Vec<[u32; 3]> = tris.to_vec();
    let mut inner = vec![false; tris.len()];
    for t in tris {
        out.push([t[0] + n, t[2] + n, t[1] + n]);
        inner.push(true);
    }
    // Boundary edges: directed edges whose reverse is not used.
    let mut edges = std::collections::BTreeSet::new();
    for t in tris {
        for k in 0..3 {
            edges.insert((t[k], t[(k + 1) % 3]));
        }
    }
    for &(a, b) in &edges {
        if !edges.contains(&(b, a)) {
            out.push([b, a, a + n]);
            out.push([b, a + n, b + n]);
            inner.push(false);
            inner.push(false);
        }
    }
    (pos, out, inner, normals)
}

/// Everything a garment is draped against: the scene's bodies and earlier loose garments.
pub struct Obstacles<'a> {
    /// Every body of the scene (this person's first) as vertices and unit normals.
    pub bodies: Vec<(&'a [V3], &'a [V3])>,
    /// Exact signed distances of the bodies (same order), for the final push-out, each with
    /// the offset from its frame to the world (a point p of the world is p - offset there).
    pub sdfs: Vec<(&'a MeshSdf, V3)>,
    /// Outer surfaces (vertices, outward normals) of loose garments draped already.
    pub garments: Vec<(Vec<V3>, Vec<V3>)>,
    /// The MakeHuman garments (suits, shoes, hair) of the people within reach: vertices and
    /// outward normals (those of the body under them).
    pub suits: Vec<(&'a [V3], &'a [V3])>,
}

/// Draws the loose garment (or none) of a person: `None` with probability `1 - share`.
pub fn draw(rng: &mut Rng, female: bool, split: Split, share: f64) -> Vec<(Design, f32, f32)> {
    let mut out = Vec::new();
    let pool: Vec<&Design> = DESIGNS
        .iter()
        .filter(|d| d.split == split && d.kind != LooseKind::LongHair && (female || !d.women_only))
        .collect();
    if rng.chance(share) && !pool.is_empty() {
        let d = *pool[rng.below(pool.len())];
        let ease = d.ease * rng.range(0.8, 1.3) as f32;
        let flare = d.flare * rng.range(0.8, 1.25) as f32;
        out.push((d, ease, flare));
    }
    let hooded = out.iter().any(|x| x.0.kind == LooseKind::Hoodie);
    if female && !hooded && rng.chance(0.3) {
        let hair: Vec<&Design> = DESIGNS
            .iter()
            .filter(|d| d.split == split && d.kind == LooseKind::LongHair)
            .collect();
        if !hair.is_empty() {
            let d = *hair[rng.below(hair.len())];
            out.push((d, d.ease, 0.0));
        }
    }
    out
}

/// Builds, drapes and closes one design on `body`.
pub fn make(
    design: &Design,
    ease: f32,
    flare: f32,
    body: &Body,
    obstacles: &Obstacles,
    settings: &DrapeSettings,
) -> LooseGarment {
    let panels = panels(design, ease, flare, body);
    // Collision: the bodies within reach of the garment.
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in panels.iter().flat_map(|p| &p.pos) {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] - 0.4);
            hi[k] = hi[k].max(p[k] + 0.4);
        }
    }
    let mut sets: Vec<(&[V3], &[V3], f32)> = obstacles
        .bodies
        .iter()
        .map(|(p, n)| (*p, *n, MARGIN))
        .collect();
    for (p, n) in &obstacles.garments {
        sets.push((p.as_slice(), n.as_slice(), THICKNESS + 0.006));
    }
    for (p, n) in &obstacles.suits {
        sets.push((p, n, THICKNESS + 0.005));
    }
    let collider = Collider::new(&sets, lo, hi, COLLIDER_CELL);
    let mut x: Vec<V3> = Vec::new();
    let mut pinned = Vec::new();
    let mut cons = Vec::new();
    for pl in &panels {
        constraints(pl, x.len() as u32, settings, &mut cons);
        x.extend_from_slice(&pl.pos);
        pinned.extend_from_slice(&pl.pinned);
    }
    // Start outside every body (the hull can cut a hand or an arm): exact push-out first.
    let prof = std::env::var_os("TROUPE_SYNTH_PROFILE").is_some();
    let t0 = std::time::Instant::now();
    push_out(&mut x, &obstacles.sdfs, MARGIN);
    let t1 = std::time::Instant::now();
    drape(&mut x, &pinned, &cons, &collider, settings);
    let t2 = std::time::Instant::now();
    let pushed = push_out(&mut x, &obstacles.sdfs, THICKNESS + MIN_CLEARANCE);
    if prof {
        eprintln!(
            "    {}: {} vertices, {} collider points; push-out {:.1} ms, drape {:.1} ms, check {:.1} ms",
            design.name,
            x.len(),
            collider.points.len(),
            (t1 - t0).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            t2.elapsed().as_secs_f64() * 1e3
        );
    }
    // Close every panel into a shell.
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut inner = Vec::new();
    let mut outer = Vec::new();
    let mut k = 0usize;
    for pl in &panels {
        let n = pl.rows * pl.cols;
        let surf = &x[k..k + n];
        k += n;
        let tris = grid_triangles(&Panel {
            rows: pl.rows,
            cols: pl.cols,
            wrap: pl.wrap,
            pos: surf.to_vec(),
            pinned: vec![],
            centre: pl.centre.clone(),
            reach: pl.reach,
        });
        let (mut pos, t, inn, normals) = thicken(surf, &tris);
        // The inner surface must stay clear of the bodies too.
        let mut inner_pts = pos[n..].to_vec();
        if push_out(&mut inner_pts, &obstacles.sdfs, MIN_CLEARANCE) > 0 {
            pos[n..].copy_from_slice(&inner_pts);
        }
        let base = positions.len() as u32;
        outer.extend(
            normals
                .iter()
                .enumerate()
                .map(|(i, m)| (base + i as u32, *m)),
        );
        positions.extend(pos);
        triangles.extend(t.iter().map(|t| t.map(|i| i + base)));
        inner.extend(inn.iter().map(|&i| if i { pl.reach } else { 0.0 }));
    }
    let mesh = TriMesh::new(positions, triangles);
    let record = LooseRecord {
        design: design.name,
        kind: design.kind,
        split: design.split,
        ease_m: ease,
        flare,
        vertices: mesh.positions.len(),
        triangles: mesh.triangles.len(),
        pushed_out: pushed,
    };
    LooseGarment {
        mesh,
        reach: inner,
        outer,
        record,
    }
}

/// Moves every point closer than `clearance` to (or inside) a body out to `clearance` along the
/// direction to its closest point; returns how many moved.
fn push_out(x: &mut [V3], sdfs: &[(&MeshSdf, V3)], clearance: f32) -> usize {
    // A point pushed off one part of a body can land near another (an armpit, between the
    // legs): a few passes, until none moves.
    let mut moved = 0;
    for _ in 0..4 {
        let m = push_out_once(x, sdfs, clearance);
        moved += m;
        if m == 0 {
            break;
        }
    }
    moved
}

fn push_out_once(x: &mut [V3], sdfs: &[(&MeshSdf, V3)], clearance: f32) -> usize {
    let mut moved = 0;
    // The own body (first) last: where two bodies touch, clearing its own body wins.
    for (sdf, o) in sdfs.iter().rev() {
        let local: Vec<V3> = x.iter().map(|p| sub(*p, *o)).collect();
        let cps = sdf.closest_points(&local);
        for (p, c) in x.iter_mut().zip(cps) {
            if c.signed_distance < clearance {
                let cpoint = add(c.point, *o);
                let dvec = sub(*p, cpoint);
                let len = norm(dvec);
                let dir = if len < 1e-7 {
                    continue;
                } else if c.signed_distance < 0.0 {
                    scale(dvec, -1.0 / len)
                } else {
                    scale(dvec, 1.0 / len)
                };
                *p = add(cpoint, scale(dir, clearance));
                moved += 1;
            }
        }
    }
    moved
}

/// The panels of a design on `body`.
fn panels(design: &Design, ease: f32, flare: f32, body: &Body) -> Vec<Panel> {
    use std::f32::consts::PI;
    let (left, forward) = body.lateral();
    let hip = mid(body.kp(L_HIP), body.kp(R_HIP));
    let shoulder = mid(body.kp(L_SHOULDER), body.kp(R_SHOULDER));
    let knee_z = 0.5 * (body.kp(L_KNEE)[2] + body.kp(R_KNEE)[2]);
    let ankle_z = 0.5 * (body.kp(L_ANKLE)[2] + body.kp(R_ANKLE)[2]);
    let spine = unit(sub(shoulder, hip));
    let waist = add(hip, scale(spine, 0.1));
    let legs = body.mask(&["abdomen", "pelvis", "thigh", "shin"]);
    let full = |xs: &[f32]| xs.to_vec();
    match design.kind {
        LooseKind::Skirt | LooseKind::Dress => {
            let dress = design.kind == LooseKind::Dress;
            let bottom_z = hip[2] - design.length * (hip[2] - ankle_z).max(0.2);
            let top = if dress {
                add(shoulder, scale(spine, -0.13))
            } else {
                waist
            };
            let bottom = [top[0], top[1], bottom_z];
            let len = norm(sub(top, bottom));
            let rows = ((len / 0.025) as usize).clamp(12, 48);
            let mask = if dress {
                body.mask(&["chest", "abdomen", "pelvis", "thigh", "shin"])
            } else {
                legs
            };
            // Rows above the waist follow the body; below, the skirt flares and never narrows.
            let waist_row = if dress {
                (((top[2] - waist[2]) / len * (rows - 1) as f32).round() as usize).min(rows - 1)
            } else {
                0
            };
            let eases: Vec<f32> = (0..rows)
                .map(|i| if i <= waist_row { ease * 0.6 } else { ease })
                .collect();
            vec![tube(
                body,
                &mask,
                &[top, bottom],
                rows,
                40,
                (0.0, 2.0 * PI),
                true,
                forward,
                &Radius {
                    ease: full(&eases),
                    flare,
                    flare_from: waist_row,
                    monotone: true,
                },
                0.5,
                2,
            )]
        }
        LooseKind::Coat | LooseKind::Hoodie => {
            let hood = design.kind == LooseKind::Hoodie;
            let mut out = Vec::new();
            let top = add(shoulder, scale(spine, 0.04));
            let bottom_z = hip[2] - design.length * (hip[2] - knee_z).max(0.2);
            let bottom = add(hip, scale(spine, -(hip[2] - bottom_z) / spine[2].max(0.5)));
            let len = norm(sub(top, bottom));
            let rows = ((len / 0.03) as usize).clamp(10, 40);
            // Torso: chest and below, plus the tops of the upper arms at the shoulders.
            let mut mask = if design.length > 0.5 {
                body.mask(&["chest", "abdomen", "pelvis", "thigh", "neck"])
            } else {
                body.mask(&["chest", "abdomen", "pelvis", "neck"])
            };
            let arms = body.mask(&["upperarm"]);
            for (i, v) in body.vertices.iter().enumerate() {
                if arms[i]
                    && (norm(sub(*v, body.kp(L_SHOULDER))) < 0.07
                        || norm(sub(*v, body.kp(R_SHOULDER))) < 0.07)
                {
                    mask[i] = true;
                }
            }
            // The front opening of a coat: +-0.3 rad about the forward direction.
            let (theta, wrap) = if hood {
                ((0.0, 2.0 * PI), true)
            } else {
                ((0.3, 2.0 * PI - 0.3), false)
            };
            let eases = vec![ease; rows];
            let hip_row = (((top[2] - hip[2]) / (top[2] - bottom[2]).max(0.1)) * (rows - 1) as f32)
                .round()
                .clamp(0.0, (rows - 1) as f32) as usize;
            out.push(tube(
                body,
                &mask,
                &[top, bottom],
                rows,
                36,
                theta,
                wrap,
                forward,
                &Radius {
                    ease: eases,
                    flare,
                    flare_from: hip_row,
                    monotone: true,
                },
                0.45,
                2,
            ));
            // Sleeves.
            for (s, e, w, name) in [
                (L_SHOULDER, L_ELBOW, L_WRIST, "upperarm.L"),
                (R_SHOULDER, R_ELBOW, R_WRIST, "upperarm.R"),
            ] {
                let side = if name.ends_with('L') { "L" } else { "R" };
                let m = body.mask(&[
                    format!("upperarm.{side}").as_str(),
                    format!("forearm.{side}").as_str(),
                ]);
                let (ps, pe, pw) = (body.kp(s), body.kp(e), body.kp(w));
                let upper = norm(sub(pe, ps));
                let fore = norm(sub(pw, pe));
                let want = design.sleeves * (upper + fore);
                let start = lerp(ps, pe, 0.08);
                let end = if want <= upper {
                    lerp(ps, pe, want / upper.max(1e-3))
                } else {
                    lerp(pe, pw, ((want - upper) / fore.max(1e-3)).min(1.0))
                };
                let axis = if want <= upper {
                    vec![start, end]
                } else {
                    vec![start, pe, end]
                };
                let len: f32 = axis.windows(2).map(|w| norm(sub(w[1], w[0]))).sum();
                let rows = ((len / 0.03) as usize).clamp(8, 30);
                out.push(tube(
                    body,
                    &m,
                    &axis,
                    rows,
                    18,
                    (0.0, 2.0 * PI),
                    true,
                    forward,
                    &Radius {
                        ease: vec![ease * 0.8; rows],
                        flare: flare * 0.5,
                        flare_from: 0,
                        monotone: false,
                    },
                    0.2,
                    1,
                ));
            }
            if hood {
                let head = head_sphere(body);
                let (hf, left) = head_frame(body, forward, left);
                let back = scale(hf, -1.0);
                out.push(dome(
                    head.0,
                    head.1 + 0.5 * ease,
                    back,
                    left,
                    (1.5, -0.55),
                    (-2.2, 2.2),
                    0.0,
                    14,
                    24,
                    1,
                ));
                // pin the neck end (the last row) and the face opening's edges (first and last
                // columns), not the crown: the hood settles on the head around the face
                if let Some(h) = out.last_mut() {
                    let c = h.cols;
                    let r = h.rows;
                    for k in 0..r * c {
                        h.pinned[k] = k / c == r - 1 || k % c == 0 || k % c == c - 1;
                    }
                }
            }
            out
        }
        LooseKind::WideTrousers => {
            let mut out = Vec::new();
            let crotch = add(hip, scale(spine, -0.09));
            let rows = 8;
            out.push(tube(
                body,
                &legs,
                &[waist, crotch],
                rows,
                36,
                (0.0, 2.0 * PI),
                true,
                forward,
                &Radius {
                    ease: vec![ease * 0.6; rows],
                    flare: 0.0,
                    flare_from: rows,
                    monotone: false,
                },
                0.45,
                2,
            ));
            for (h, k, a, side) in [(L_HIP, L_KNEE, L_ANKLE, "L"), (R_HIP, R_KNEE, R_ANKLE, "R")] {
                let m = body.mask(&[
                    format!("thigh.{side}").as_str(),
                    format!("shin.{side}").as_str(),
                ]);
                let start = add(body.kp(h), scale(spine, -0.04));
                let end = add(body.kp(a), [0.0, 0.0, 0.01]);
                let axis = [start, body.kp(k), end];
                let len: f32 = axis.windows(2).map(|w| norm(sub(w[1], w[0]))).sum();
                let rows = ((len / 0.03) as usize).clamp(10, 40);
                out.push(tube(
                    body,
                    &m,
                    &axis,
                    rows,
                    22,
                    (0.0, 2.0 * PI),
                    true,
                    forward,
                    &Radius {
                        ease: vec![ease; rows],
                        flare,
                        flare_from: rows / 3,
                        monotone: true,
                    },
                    0.25,
                    1,
                ));
            }
            out
        }
        LooseKind::LongHair => {
            let (c, r) = head_sphere(body);
            let (hf, left) = head_frame(body, forward, left);
            let back = scale(hf, -1.0);
            let drop = (c[2] - shoulder[2]) + design.length;
            vec![dome(
                c,
                r + design.ease,
                back,
                left,
                (1.5, 0.0),
                (-1.3, 1.3),
                drop,
                26,
                22,
                5,
            )]
        }
    }
}

/// The head's forward and left (horizontal, from the nose and the ears; the body's when the
/// head looks straight up or down).
fn head_frame(body: &Body, forward: V3, left: V3) -> (V3, V3) {
    let ears = mid(body.kp(3), body.kp(4));
    let f = sub(body.kp(NOSE), ears);
    let f = [f[0], f[1], 0.0];
    if norm(f) < 0.02 {
        return (forward, left);
    }
    let f = unit(f);
    (f, cross(UP, f))
}

/// Centre and radius of the head (its regions' vertices above the nose's height minus 6 cm).
fn head_sphere(body: &Body) -> (V3, f32) {
    let m = body.mask(&["head"]);
    let nose = body.kp(NOSE);
    let pts: Vec<V3> = body
        .vertices
        .iter()
        .zip(&m)
        .filter(|(v, k)| **k && v[2] > nose[2] - 0.06)
        .map(|(v, _)| *v)
        .collect();
    if pts.is_empty() {
        return (nose, 0.1);
    }
    let n = pts.len() as f32;
    let c = pts
        .iter()
        .fold([0f32; 3], |a, p| add(a, scale(*p, 1.0 / n)));
    let r = pts.iter().map(|p| norm(sub(*p, c))).fold(0f32, f32::max);
    (c, r)
}

/// Per point: whether a loose garment covers it, i.e. its closest point on the garments' closed
/// shells lies on an inner (body-facing) triangle, straight in front of that triangle and within
/// its reach. `shell` is the merge of the garments and `reach` its per-triangle reach
/// ([`LooseGarment::reach`]).
pub fn covered(shell: &MeshSdf, shell_mesh: &TriMesh, reach: &[f32], points: &[V3]) -> Vec<bool> {
    let Some((lo, hi)) = shell_mesh.bounds() else {
        return vec![false; points.len()];
    };
    let idx: Vec<usize> = (0..points.len())
        .filter(|&i| (0..3).all(|k| points[i][k] >= lo[k] - 0.02 && points[i][k] <= hi[k] + 0.02))
        .collect();
    let pts: Vec<V3> = idx.iter().map(|&i| points[i]).collect();
    let mut out = vec![false; points.len()];
    for (&i, c) in idx.iter().zip(shell.closest_points(&pts)) {
        let t = c.triangle as usize;
        if reach[t] <= 0.0 {
            continue;
        }
        let [a, b, cc] = shell_mesh.triangles[t].map(|k| shell_mesh.positions[k as usize]);
        let n = unit(cross(sub(b, a), sub(cc, a)));
        let dvec = sub(points[i], c.point);
        let len = norm(dvec);
        // Inner triangles face the body: the point lies in front of the triangle (its foot on
        // the plane inside it), or, when its closest point is on an edge or corner, straight
        // along the normal (smooth surface), not off a hem.
        if len >= reach[t] || dot(dvec, n) <= 0.0 {
            continue;
        }
        if inside_triangle(points[i], [a, b, cc]) || dot(dvec, n) > 0.95 * len {
            out[i] = true;
        }
    }
    out
}

/// Whether the foot of `p` on the plane of `t` lies inside `t`.
fn inside_triangle(p: V3, t: [V3; 3]) -> bool {
    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let nn = dot(n, n);
    if nn < 1e-20 {
        return false;
    }
    (0..3).all(|k| {
        let a = t[k];
        let b = t[(k + 1) % 3];
        dot(cross(sub(b, a), sub(p, a)), n) >= 0.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_and_ray() {
        let h = hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
        ]);
        assert_eq!(h.len(), 4);
        let r = ray_to_hull(&h, [0.5, 0.5], [1.0, 0.0]);
        assert!((r - 0.5).abs() < 1e-5);
        let r = ray_to_hull(&h, [0.5, 0.5], [std::f32::consts::FRAC_1_SQRT_2; 2]);
        assert!((r - 0.5f32.hypot(0.5)).abs() < 1e-4);
    }

    #[test]
    fn thickened_panels_are_closed() {
        for wrap in [false, true] {
            let pl = dome(
                [0.0, 0.0, 1.0],
                0.1,
                [0.0, 1.0, 0.0],
                [1.0, 0.0, 0.0],
                (1.2, -0.3),
                if wrap { (0.0, 6.0) } else { (-2.0, 2.0) },
                0.2,
                10,
                12,
                1,
            );
            let pl = Panel { wrap, ..pl };
            let t = grid_triangles(&pl);
            let (pos, tris, inner, _) = thicken(&pl.pos, &t);
            let m = TriMesh::new(pos, tris);
            assert!(m.is_closed(), "wrap {wrap}");
            assert_eq!(inner.len(), m.triangles.len());
            // Outward wound: positive volume.
            let vol: f32 = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| m.positions[i as usize]);
                    dot(a, cross(b, c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "wrap {wrap}: volume {vol}");
        }
    }
}
