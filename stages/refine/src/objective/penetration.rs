//! L_penet: the depths of each person's vertices inside the other's body (module documentation
//! of [`crate::objective`]).

use parry3d::math::Vector as ParryVector;
use parry3d::query::{PointQueryWithLocation, Ray, RayCast};
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU32, Ordering};
use troupe_body::BodyModel;

use super::{cross, dot, norm, sub, BodyState, Objective, ObjectiveError, VertexForces};
use rayon::prelude::*;

/// A vertex of one person inside another's body.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Inside {
    pub person: usize,
    pub vertex: u32,
    pub other: usize,
    pub triangle: u32,
    /// Barycentric coordinates of the point of `triangle` the depth is measured to (the optimiser's
    /// model spreads the curvature over the corners by them).
    pub bary: [f64; 3],
    /// d depth / d vertex (unit length).
    pub direction: [f64; 3],
    /// d depth / d corner of `triangle`, in its order.
    pub corner_gradients: [[f64; 3]; 3],
    pub depth: f64,
}

/// Adjacency of the body model's faces, for the angle-weighted pseudo-normals that decide inside
/// and outside (exact for a closed, outward-wound mesh).
pub struct Topology {
    vertex_faces: Vec<Vec<u32>>,
    edge_faces: HashMap<(u32, u32), [u32; 2]>,
}

impl Topology {
    pub fn new(model: &BodyModel) -> Self {
        let mut vertex_faces = vec![Vec::new(); model.vertex_count()];
        let mut edge_faces: HashMap<(u32, u32), [u32; 2]> = HashMap::new();
        for (f, t) in model.faces().iter().enumerate() {
            for k in 0..3 {
                vertex_faces[t[k] as usize].push(f as u32);
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                edge_faces
                    .entry(key)
                    .and_modify(|e| e[1] = f as u32)
                    .or_insert([f as u32, f as u32]);
            }
        }
        Self {
            vertex_faces,
            edge_faces,
        }
    }
}

fn unit_normal(faces: &[[u32; 3]], vertices: &[[f64; 3]], f: u32) -> [f64; 3] {
    let t = faces[f as usize];
    let [a, b, c] = t.map(|k| vertices[k as usize]);
    let n = cross(sub(b, a), sub(c, a));
    let l = norm(n);
    if l > 0.0 {
        n.map(|x| x / l)
    } else {
        [0.0; 3]
    }
}

impl Topology {
    /// Pseudo-normal of the feature of face `f` that barycentric coordinates `bary` lie on: the
    /// face normal inside the face, the sum of both faces' normals on an edge, the angle-weighted
    /// normal at a vertex.
    fn pseudo_normal(
        &self,
        faces: &[[u32; 3]],
        vertices: &[[f64; 3]],
        f: u32,
        bary: [f64; 3],
    ) -> [f64; 3] {
        let t = faces[f as usize];
        let zeros = bary.iter().filter(|&&b| b == 0.0).count();
        match zeros {
            0 => unit_normal(faces, vertices, f),
            1 => {
                let k = (0..3).find(|&k| bary[k] == 0.0).unwrap_or(0);
                let (a, b) = (t[(k + 1) % 3], t[(k + 2) % 3]);
                let [f1, f2] = self
                    .edge_faces
                    .get(&(a.min(b), a.max(b)))
                    .copied()
                    .unwrap_or([f, f]);
                let n1 = unit_normal(faces, vertices, f1);
                let n2 = unit_normal(faces, vertices, f2);
                [n1[0] + n2[0], n1[1] + n2[1], n1[2] + n2[2]]
            }
            _ => {
                let k = (0..3).find(|&k| bary[k] != 0.0).unwrap_or(0);
                let v = t[k];
                let mut n = [0.0; 3];
                for &g in &self.vertex_faces[v as usize] {
                    let tg = faces[g as usize];
                    let i = (0..3).find(|&i| tg[i] == v).unwrap_or(0);
                    let p = vertices[v as usize];
                    let e1 = sub(vertices[tg[(i + 1) % 3] as usize], p);
                    let e2 = sub(vertices[tg[(i + 2) % 3] as usize], p);
                    let (l1, l2) = (norm(e1), norm(e2));
                    if l1 == 0.0 || l2 == 0.0 {
                        continue;
                    }
                    let angle = (dot(e1, e2) / (l1 * l2)).clamp(-1.0, 1.0).acos();
                    let fn_ = unit_normal(faces, vertices, g);
                    for d in 0..3 {
                        n[d] += angle * fn_[d];
                    }
                }
                n
            }
        }
    }
}

/// Distances of one person's vertices to another's surface at reference poses of both: a vertex
/// that was `d` outside stays outside while the two bodies' vertices have moved less than `d` in
/// all (every surface point is a convex combination of vertices), so it needs no query.
pub(super) struct Snapshot {
    reference_own: Vec<[f64; 3]>,
    reference_other: Vec<[f64; 3]>,
    /// Bounds of the distance to the other surface at the reference.
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Inside the other at the reference (always queried).
    inside: Vec<bool>,
}

/// No triangle: a vertex not queried yet.
const NO_TRIANGLE: u32 = u32::MAX;

/// Slack added to a hint's distance before it bounds a query (metres): the BVH measures in f32.
const HINT_SLACK_M: f64 = 1e-4;

/// Per vertex of one person, the other body's triangles that its last queries found: the closest
/// one and the one its inward ray left through. At a new pose the distance to that triangle (the
/// ray's hit on it) bounds the next query from above, so that the BVH traversal prunes every node
/// farther away than it from the start instead of only after its first leaves. A bounded query
/// returns what the unbounded one does whenever the bound is above the answer (the traversal's
/// order does not depend on the bound, and of equal costs the first in that order is kept); when
/// it finds nothing the query is repeated without the bound. So hints change the time, never a
/// result. Written by the queries themselves (each vertex once per evaluation, any order).
pub(super) struct Hints {
    closest: Vec<AtomicU32>,
    exit: Vec<AtomicU32>,
}

impl Hints {
    fn new(n: usize) -> Self {
        Self {
            closest: (0..n).map(|_| AtomicU32::new(NO_TRIANGLE)).collect(),
            exit: (0..n).map(|_| AtomicU32::new(NO_TRIANGLE)).collect(),
        }
    }
}

/// Distance of `p` to triangle (a, b, c), in f64.
fn triangle_distance(p: [f64; 3], [a, b, c]: [[f64; 3]; 3]) -> f64 {
    let w = closest_barycentric(p, a, b, c);
    norm(sub(p, at_barycentric(w, [a, b, c])))
}

/// The point with barycentric coordinates `w` in triangle (a, b, c).
fn at_barycentric(w: [f64; 3], [a, b, c]: [[f64; 3]; 3]) -> [f64; 3] {
    [0, 1, 2].map(|d| w[0] * a[d] + w[1] * b[d] + w[2] * c[d])
}

/// Where the ray `origin + t dir` (t >= 0) crosses triangle (a, b, c), from either side
/// (Moeller-Trumbore, f64); None when it misses.
fn ray_triangle(origin: [f64; 3], dir: [f64; 3], [a, b, c]: [[f64; 3]; 3]) -> Option<f64> {
    let e1 = sub(b, a);
    let e2 = sub(c, a);
    let pv = cross(dir, e2);
    let det = dot(e1, pv);
    if det.abs() < 1e-18 {
        return None;
    }
    let inv = 1.0 / det;
    let tv = sub(origin, a);
    let u = dot(tv, pv) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qv = cross(tv, e1);
    let v = dot(dir, qv) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = dot(e2, qv) * inv;
    (t >= 0.0).then_some(t)
}

/// A vertex is skipped only when it was more than `moved + SKIP_MARGIN_M` outside at the snapshot
/// (metres). The distance bound alone (margin 0) is exact for a closed, non-self-intersecting
/// surface, but posed bodies self-intersect (armpits, crotch, crossed limbs), where the closest
/// feature's pseudo-normal can call a point outside and, after a motion of a few millimetres,
/// inside 2-3 cm deep. Measured (bench seed 7, every skipped vertex re-queried): margin 0 and 3 cm
/// skipped such vertices (L_penet under-counted by up to 15 %, phase 2 then rejected every step),
/// 6 cm none, with results equal to querying every vertex.
const SKIP_MARGIN_M: f64 = 0.06;

/// Candidate vertices queried between checks of an evaluation's L_penet budget.
const PENETRATION_BLOCK: usize = 1024;

/// Longest ray of [`Objective::penetration_along_normal`] (metres).
const RAY_LENGTH_M: f32 = 0.5;

/// Smallest cosine between that ray and the normal of the triangle it leaves through (below: the
/// closest-point depth is used).
const GRAZING_COSINE: f64 = 0.2;

/// Refresh a snapshot when the bodies have moved more than this since it (metres).
const SNAPSHOT_MOVE_M: f64 = 0.02;

fn max_move(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| norm(sub(*p, *q)))
        .fold(0.0, f64::max)
}

/// Closest point of triangle (a, b, c) to p as barycentric coordinates (Ericson, Real-Time
/// Collision Detection, 5.1.5), in f64.
pub(crate) fn closest_barycentric(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    [1.0 - v - w, v, w]
}

/// L_penet from the vertices inside.
pub(super) fn penetration_value(inside: &[Inside]) -> f64 {
    inside.iter().map(|v| v.depth).sum::<f64>() + 0.0
}

impl Objective<'_> {
    /// The same objective with penetration depths along the vertices' own normals (see
    /// [`Objective::penetration_along_normal`]).
    pub fn with_penetration_along_normal(mut self, on: bool) -> Self {
        self.penetration_along_normal = on;
        self
    }

    /// lambda_p L_penet's forces on the vertices inside and on the corners of the triangles their
    /// depths are measured to (the optimiser's model: the depth reweighted with `floor`).
    pub(super) fn penetration_forces(
        &self,
        inside: &[Inside],
        floor: f64,
        forces: &mut VertexForces,
    ) {
        let faces = self.model.faces();
        let w = &self.weights;
        for v in inside {
            let f = v.direction.map(|x| w.penetration * x);
            let s = 2.0 * w.penetration / v.depth.max(floor);
            forces.add(v.person, v.vertex, f, s);
            let tri = faces[v.triangle as usize];
            for ((&corner, &b), g) in tri.iter().zip(&v.bary).zip(&v.corner_gradients) {
                if b > 0.0 || g.iter().any(|&x| x != 0.0) {
                    forces.add(v.other, corner, g.map(|x| w.penetration * x), s * b);
                }
            }
        }
    }

    /// Vertices of each person of a pair inside the other, both ways; None as soon as their
    /// depths sum to more than `budget` (checked after each block of candidates; the snapshot of
    /// a pair cut short is left as it was).
    pub(super) fn penetration(
        &self,
        states: &[BodyState],
        budget: f64,
    ) -> Result<Option<Vec<Inside>>, ObjectiveError> {
        let mut ordered = Vec::new();
        for pair in &self.pairs {
            if states[pair.a].overlaps(&states[pair.b]) {
                ordered.push((pair.a, pair.b));
                ordered.push((pair.b, pair.a));
            }
        }
        let mut meshes = self
            .meshes
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut refitted = vec![false; states.len()];
        for &(_, j) in &ordered {
            if refitted[j] {
                continue;
            }
            refitted[j] = true;
            let points: Vec<ParryVector> = states[j]
                .vertices
                .iter()
                .map(|v| ParryVector::new(v[0] as f32, v[1] as f32, v[2] as f32))
                .collect();
            match &mut meshes[j] {
                Some(m) => m.set_vertices(&points),
                slot => {
                    let m = ParryMesh::with_flags(
                        points,
                        self.model.faces().to_vec(),
                        TriMeshFlags::empty(),
                    )
                    .map_err(|e| ObjectiveError::Mesh {
                        person: j,
                        message: format!("{e:?}"),
                    })?;
                    *slot = Some(m);
                }
            }
        }
        let mut snapshots = self
            .snapshots
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut hints = self
            .hints
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        for &(i, j) in &ordered {
            hints
                .entry((i, j))
                .or_insert_with(|| Hints::new(states[i].vertices.len()));
        }
        let hints = &*hints;
        // Per ordered pair: its candidates, those inside at the snapshot first (`front` of them),
        // and the motion since the snapshot.
        struct Work<'s> {
            i: usize,
            j: usize,
            previous: Option<&'s Snapshot>,
            moved: f64,
            candidates: Vec<(u32, Option<f32>)>,
            front: usize,
            found: Vec<(f64, Option<Inside>)>,
        }
        let mut works = Vec::new();
        for &(i, j) in &ordered {
            let (si, sj) = (&states[i], &states[j]);
            if meshes[j].is_none() {
                continue;
            }
            let previous = snapshots.get(&(i, j));
            let moved = previous
                .map(|s| {
                    max_move(&si.vertices, &s.reference_own)
                        + max_move(&sj.vertices, &s.reference_other)
                })
                .unwrap_or(0.0);
            // Per candidate: the bound of its query (None: unbounded).
            let mut candidates: Vec<(u32, Option<f32>)> = Vec::new();
            for v in 0..si.vertices.len() as u32 {
                let p = si.vertices[v as usize];
                if !(0..3).all(|d| p[d] >= sj.lo[d] && p[d] <= sj.hi[d]) {
                    continue;
                }
                match previous {
                    Some(s) => {
                        let k = v as usize;
                        if !s.inside[k] && s.lower[k] > moved + SKIP_MARGIN_M {
                            continue;
                        }
                        let upper = s.upper[k] + moved;
                        candidates.push((v, upper.is_finite().then_some(upper as f32 + 1e-4)));
                    }
                    None => candidates.push((v, None)),
                }
            }
            let mut front = 0;
            if let Some(s) = previous {
                // Vertices inside at the snapshot first: a trial step that is rejected for its
                // L_penet usually passes the budget with them.
                candidates.sort_by_key(|&(v, _)| !s.inside[v as usize]);
                front = candidates
                    .iter()
                    .take_while(|&&(v, _)| s.inside[v as usize])
                    .count();
            }
            works.push(Work {
                i,
                j,
                previous,
                moved,
                found: Vec::with_capacity(candidates.len()),
                candidates,
                front,
            });
        }
        // Every pair's vertices inside at its snapshot, then every pair's others (so that a
        // trial whose L_penet passes the budget is usually stopped after the few vertices that
        // were inside, in whichever direction they are), in blocks; the budget is checked after
        // each block. The results are assembled in each pair's candidate order.
        let mut total = 0.0;
        for pass in 0..2 {
            for w in works.iter_mut() {
                let (i, j) = (w.i, w.j);
                let (si, sj) = (&states[i], &states[j]);
                let Some(mesh) = meshes[j].as_ref() else {
                    continue;
                };
                let Some(hint) = hints.get(&(i, j)) else {
                    continue;
                };
                let range = if pass == 0 {
                    0..w.front
                } else {
                    w.front..w.candidates.len()
                };
                let query =
                    |c: &(u32, Option<f32>)| self.query_vertex(mesh, (i, si), (j, sj), hint, *c);
                for block in w.candidates[range].chunks(PENETRATION_BLOCK) {
                    // At least 256 candidates per task; in the candidates' order.
                    let part: Vec<_> = block.par_iter().with_min_len(256).map(query).collect();
                    total += part
                        .iter()
                        .filter_map(|(_, inside)| inside.as_ref().map(|v| v.depth))
                        .sum::<f64>();
                    w.found.extend(part);
                    if total > budget {
                        return Ok(None);
                    }
                }
            }
        }
        let mut out = Vec::new();
        let mut refreshed = Vec::new();
        for w in works {
            let (si, sj) = (&states[w.i], &states[w.j]);
            let (previous, moved) = (w.previous, w.moved);
            let refresh = previous.is_none_or(|_| moved > SNAPSHOT_MOVE_M);
            if refresh {
                // Bounds relative to the new reference: exact where queried, widened by the
                // motion where skipped, unknown outside the bounding box.
                let nv = si.vertices.len();
                let mut next = Snapshot {
                    reference_own: si.vertices.clone(),
                    reference_other: sj.vertices.clone(),
                    lower: vec![0.0; nv],
                    upper: vec![f64::INFINITY; nv],
                    inside: vec![false; nv],
                };
                if let Some(s) = previous {
                    for k in 0..nv {
                        if !s.inside[k] {
                            next.lower[k] = (s.lower[k] - moved).max(0.0);
                            next.upper[k] = s.upper[k] + moved;
                        }
                    }
                }
                for (&(v, _), (d, inside)) in w.candidates.iter().zip(&w.found) {
                    let k = v as usize;
                    next.lower[k] = *d;
                    next.upper[k] = *d;
                    next.inside[k] = inside.is_some();
                }
                for v in 0..nv {
                    let p = si.vertices[v];
                    if !(0..3).all(|d| p[d] >= sj.lo[d] && p[d] <= sj.hi[d]) {
                        next.lower[v] = 0.0;
                        next.upper[v] = f64::INFINITY;
                        next.inside[v] = false;
                    }
                }
                refreshed.push(((w.i, w.j), next));
            }
            out.extend(w.found.into_iter().filter_map(|(_, inside)| inside));
        }
        snapshots.extend(refreshed);
        Ok(Some(out))
    }

    /// One candidate vertex `v` of `si` (with the bound of its query, None: unbounded) against
    /// `sj`'s mesh: its distance to `sj`'s surface, and where inside, its depth.
    fn query_vertex(
        &self,
        mesh: &ParryMesh,
        (i, si): (usize, &BodyState),
        (j, sj): (usize, &BodyState),
        hint: &Hints,
        (v, bound): (u32, Option<f32>),
    ) -> (f64, Option<Inside>) {
        let faces = self.model.faces();
        let p = si.vertices[v as usize];
        let q = ParryVector::new(p[0] as f32, p[1] as f32, p[2] as f32);
        let last = hint.closest[v as usize].load(Ordering::Relaxed);
        let warm = (last != NO_TRIANGLE).then(|| {
            let corners = faces[last as usize].map(|k| sj.vertices[k as usize]);
            (triangle_distance(p, corners) + HINT_SLACK_M) as f32
        });
        let bound = match (bound, warm) {
            (Some(b), Some(w)) => Some(b.min(w)),
            (b, w) => b.or(w),
        };
        let located = bound
            .and_then(|b| mesh.project_local_point_and_get_location_with_max_dist(q, false, b))
            .unwrap_or_else(|| mesh.project_local_point_and_get_location(q, false));
        let (_, (triangle, _)) = located;
        hint.closest[v as usize].store(triangle, Ordering::Relaxed);
        let t = faces[triangle as usize];
        let corners = t.map(|k| sj.vertices[k as usize]);
        let bary = closest_barycentric(p, corners[0], corners[1], corners[2]);
        let delta = sub(p, at_barycentric(bary, corners));
        let depth = norm(delta);
        let n = self
            .topology
            .pseudo_normal(faces, &sj.vertices, triangle, bary);
        if depth <= 0.0 || dot(delta, n) >= 0.0 {
            return (depth, None);
        }
        let closest = Inside {
            person: i,
            vertex: v,
            other: j,
            triangle,
            bary,
            direction: delta.map(|x| x / depth),
            corner_gradients: bary.map(|b| delta.map(|x| -b * x / depth)),
            depth,
        };
        if !self.penetration_along_normal {
            return (depth, Some(closest));
        }
        (
            depth,
            Some(
                self.depth_along_normal(mesh, (i, si), (j, sj), v, &hint.exit[v as usize])
                    .unwrap_or(closest),
            ),
        )
    }

    /// Vertex `v` of `si`, inside `sj`: the distance to the plane of `sj`'s triangle where the
    /// ray from the vertex along its own inward normal leaves `sj` (None when the ray misses or
    /// grazes that triangle). `exit`: the triangle the vertex's last ray left through, a bound of
    /// this ray ([`Hints`]), updated.
    fn depth_along_normal(
        &self,
        mesh: &ParryMesh,
        (i, si): (usize, &BodyState),
        (j, sj): (usize, &BodyState),
        v: u32,
        exit: &AtomicU32,
    ) -> Option<Inside> {
        let faces = self.model.faces();
        let first = *self.topology.vertex_faces[v as usize].first()?;
        let corner = faces[first as usize].iter().position(|&k| k == v)?;
        let mut one_hot = [0.0; 3];
        one_hot[corner] = 1.0;
        let n = self
            .topology
            .pseudo_normal(faces, &si.vertices, first, one_hot);
        let length = norm(n);
        if length == 0.0 {
            return None;
        }
        let ray_dir = n.map(|x| -x / length);
        let p = si.vertices[v as usize];
        let ray = Ray::new(
            ParryVector::new(p[0] as f32, p[1] as f32, p[2] as f32),
            ParryVector::new(ray_dir[0] as f32, ray_dir[1] as f32, ray_dir[2] as f32),
        );
        let last = exit.load(Ordering::Relaxed);
        let warm = (last != NO_TRIANGLE)
            .then(|| {
                let corners = faces[last as usize].map(|k| sj.vertices[k as usize]);
                ray_triangle(p, ray_dir, corners)
            })
            .flatten()
            .map(|t| (t + HINT_SLACK_M) as f32)
            .filter(|&t| t < RAY_LENGTH_M);
        let hit = warm
            .and_then(|t| mesh.cast_local_ray_and_get_normal(&ray, t, false))
            .or_else(|| mesh.cast_local_ray_and_get_normal(&ray, RAY_LENGTH_M, false))?;
        let triangle = hit.subshape;
        exit.store(triangle, Ordering::Relaxed);
        let corners = faces[triangle as usize].map(|k| sj.vertices[k as usize]);
        let m = unit_normal(faces, &sj.vertices, triangle);
        let depth = dot(m, sub(corners[0], p));
        let along = dot(m, ray_dir);
        if depth <= 0.0 || along < GRAZING_COSINE {
            return None;
        }
        let t = depth / along;
        let h = [0, 1, 2].map(|d| p[d] + t * ray_dir[d]);
        // depth = n.(q0 - p) / |n| with n = e1 x e2; g = d depth / d n.
        let (e1, e2) = (sub(corners[1], corners[0]), sub(corners[2], corners[0]));
        let area2 = norm(cross(e1, e2));
        let w = sub(corners[0], p);
        let g = [0, 1, 2].map(|d| (w[d] - depth * m[d]) / area2);
        let q1 = cross(e2, g);
        let q2 = cross(g, e1);
        let q0 = [0, 1, 2].map(|d| m[d] - q1[d] - q2[d]);
        Some(Inside {
            person: i,
            vertex: v,
            other: j,
            triangle,
            bary: closest_barycentric(h, corners[0], corners[1], corners[2]),
            direction: m.map(|x| -x),
            corner_gradients: [q0, q1, q2],
            depth,
        })
    }
}
