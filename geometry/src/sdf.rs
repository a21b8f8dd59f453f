//! Signed distance, closest points and containment for closed meshes, on top of parry3d.
//!
//! parry3d 0.31 is glam-based; this module is the only place that converts between its types
//! and this crate's `[f32; 3]` / nalgebra types.
//!
//! Inside and outside come from parry's angle-weighted pseudo-normals
//! (`TriMeshFlags::ORIENTED`), which are exact for a **closed, welded, outward-wound** mesh
//! (see [`TriMesh::is_closed`]). On an open mesh the sign near the holes is meaningless.
//!
//! Sign convention: negative inside, positive outside, in metres.

use parry3d::math::Vector;
use parry3d::query::{PointQuery, PointQueryWithLocation};
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags};

use crate::mesh::{MeshError, TriMesh};
use crate::parallel::par_map;

/// Why a distance query structure could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SdfError {
    /// The mesh failed [`TriMesh::validate`].
    #[error("cannot build a distance query for this mesh: {0}")]
    InvalidMesh(#[from] MeshError),
    /// parry3d refused the mesh.
    #[error("parry3d rejected the mesh: {0}")]
    Parry(String),
}

/// Closest surface point to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// The closest point on the surface.
    pub point: [f32; 3],
    /// Index of the triangle it lies on.
    pub triangle: u32,
    /// Signed distance from the query point: negative inside.
    pub signed_distance: f32,
}

/// A closed mesh prepared for signed-distance and containment queries (a BVH plus
/// pseudo-normals). Build once, query many times; queries may run on several threads.
pub struct MeshSdf {
    mesh: ParryMesh,
    /// Bounding box: a point outside it is outside the closed mesh.
    lo: [f32; 3],
    hi: [f32; 3],
}

impl std::fmt::Debug for MeshSdf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshSdf")
            .field("vertices", &self.mesh.vertices().len())
            .field("triangles", &self.mesh.indices().len())
            .finish()
    }
}

#[inline]
fn to_parry(p: [f32; 3]) -> Vector {
    Vector::new(p[0], p[1], p[2])
}

#[inline]
fn from_parry(v: Vector) -> [f32; 3] {
    [v.x, v.y, v.z]
}

/// Builds a parry mesh; `oriented` adds the pseudo-normals needed for inside/outside.
pub(crate) fn parry_mesh(mesh: &TriMesh, oriented: bool) -> Result<ParryMesh, SdfError> {
    mesh.validate()?;
    if mesh.triangles.is_empty() {
        return Err(SdfError::InvalidMesh(MeshError::Empty));
    }
    let vertices = mesh.positions.iter().map(|&p| to_parry(p)).collect();
    let flags = if oriented {
        TriMeshFlags::ORIENTED
    } else {
        TriMeshFlags::empty()
    };
    ParryMesh::with_flags(vertices, mesh.triangles.clone(), flags)
        .map_err(|e| SdfError::Parry(format!("{e:?}")))
}

/// Unsigned distance from `point` to the surface of `mesh` (no orientation needed).
#[inline]
pub(crate) fn unsigned_distance(mesh: &ParryMesh, point: [f32; 3]) -> f32 {
    let p = to_parry(point);
    let proj = mesh.project_local_point(p, false);
    (proj.point - p).length()
}

impl MeshSdf {
    /// Prepares `mesh` for queries. Errors on invalid or empty meshes.
    pub fn new(mesh: &TriMesh) -> Result<Self, SdfError> {
        let parry = parry_mesh(mesh, true)?;
        let (lo, hi) = mesh
            .bounds()
            .ok_or(SdfError::InvalidMesh(MeshError::Empty))?;
        Ok(Self {
            mesh: parry,
            lo,
            hi,
        })
    }

    /// Closest surface point, its triangle and the signed distance.
    pub fn closest_point(&self, point: [f32; 3]) -> ClosestPoint {
        let p = to_parry(point);
        let (proj, (triangle, _)) = self.mesh.project_local_point_and_get_location(p, false);
        let distance = (proj.point - p).length();
        ClosestPoint {
            point: from_parry(proj.point),
            triangle,
            signed_distance: if proj.is_inside { -distance } else { distance },
        }
    }

    /// Signed distance in metres: negative inside.
    pub fn signed_distance(&self, point: [f32; 3]) -> f32 {
        self.closest_point(point).signed_distance
    }

    /// Whether `point` is inside (or on) the surface.
    pub fn contains(&self, point: [f32; 3]) -> bool {
        self.mesh.contains_local_point(to_parry(point))
    }

    /// Signed distances of many points, computed on all cores.
    pub fn signed_distances(&self, points: &[[f32; 3]]) -> Vec<f32> {
        par_map(points, |&p| self.signed_distance(p))
    }

    /// Closest points of many points, computed on all cores.
    pub fn closest_points(&self, points: &[[f32; 3]]) -> Vec<ClosestPoint> {
        par_map(points, |&p| self.closest_point(p))
    }

    /// The points strictly inside the surface as `(index into points, depth)`, depth being the
    /// distance to the surface in metres (positive), in input order.
    pub fn points_inside(&self, points: &[[f32; 3]]) -> Vec<(usize, f32)> {
        // Only points in the bounding box can be inside: skip the distance query for the rest.
        let candidates: Vec<usize> = (0..points.len())
            .filter(|&i| {
                let p = points[i];
                (0..3).all(|k| p[k] >= self.lo[k] && p[k] <= self.hi[k])
            })
            .collect();
        par_map(&candidates, |&i| (i, self.signed_distance(points[i])))
            .into_iter()
            .filter(|&(_, d)| d < 0.0)
            .map(|(i, d)| (i, -d))
            .collect()
    }
}

/// The points strictly inside the closed `mesh` as `(index into points, depth in metres)`.
/// Builds a [`MeshSdf`]; keep one yourself when querying the same mesh repeatedly.
pub fn points_inside(mesh: &TriMesh, points: &[[f32; 3]]) -> Result<Vec<(usize, f32)>, SdfError> {
    Ok(MeshSdf::new(mesh)?.points_inside(points))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_signed_distance() {
        let sphere = TriMesh::icosphere(1.0, 16);
        assert!(sphere.is_closed());
        let sdf = MeshSdf::new(&sphere).unwrap();
        // The polyhedron lies inside the unit sphere by at most its sagitta (~1e-3 at f = 16).
        for (p, expected) in [
            ([0.0, 0.0, 0.0], -1.0),
            ([0.5, 0.0, 0.0], -0.5),
            ([0.0, -0.2, 0.3], -(1.0 - (0.13f32).sqrt())),
            ([2.0, 0.0, 0.0], 1.0),
            ([0.0, 0.0, -3.0], 2.0),
            ([0.9, 0.9, 0.9], 3f32.sqrt() * 0.9 - 1.0),
        ] {
            let d = sdf.signed_distance(p);
            assert!((d - expected).abs() < 4e-3, "{p:?}: {d} vs {expected}");
            assert_eq!(sdf.contains(p), expected < 0.0, "{p:?}");
        }
        let c = sdf.closest_point([0.0, 0.0, 5.0]);
        assert!((c.point[2] - 1.0).abs() < 4e-3 && c.point[0].abs() < 0.05);
        let t = sphere.triangles[c.triangle as usize];
        assert!(t.iter().any(|&v| sphere.positions[v as usize][2] > 0.95));
    }

    #[test]
    fn points_inside_a_box_with_depth() {
        let b = TriMesh::cuboid([0.0, 0.0, 0.0], [1.0, 2.0, 3.0]);
        let points = [
            [0.5, 1.0, 1.5], // centre: 0.5 from the x faces
            [0.1, 1.0, 1.5], // 0.1 from x = 0
            [1.5, 1.0, 1.5], // outside
            [0.5, 1.9, 2.9], // 0.1 from y = 2 and z = 3
            [-0.1, -0.1, -0.1],
            [0.99, 0.5, 0.02],
        ];
        let inside = points_inside(&b, &points).unwrap();
        let idx: Vec<usize> = inside.iter().map(|x| x.0).collect();
        assert_eq!(idx, vec![0, 1, 3, 5]);
        for ((_, depth), expected) in inside.iter().zip([0.5, 0.1, 0.1, 0.01]) {
            assert!((depth - expected).abs() < 1e-5, "{depth} vs {expected}");
        }
        // Near edges and corners (where pseudo-normals matter), outside points stay outside.
        let sdf = MeshSdf::new(&b).unwrap();
        for p in [
            [1.01, 2.01, 1.0],
            [1.01, 2.01, 3.01],
            [-0.01, 1.0, -0.01],
            [0.5, 2.0001, 3.0001],
        ] {
            assert!(sdf.signed_distance(p) > 0.0, "{p:?}");
        }
        assert!((sdf.signed_distance([2.0, 3.0, 4.0]) - 3f32.sqrt()).abs() < 1e-5);
    }

    #[test]
    fn invalid_meshes_are_errors() {
        let mut m = TriMesh::cuboid([0.0; 3], [1.0; 3]);
        m.triangles[0][0] = 100;
        assert!(matches!(
            MeshSdf::new(&m),
            Err(SdfError::InvalidMesh(MeshError::IndexOutOfRange { .. }))
        ));
        let empty = TriMesh::new(vec![[0.0; 3]], vec![]);
        assert!(matches!(
            MeshSdf::new(&empty),
            Err(SdfError::InvalidMesh(MeshError::Empty))
        ));
    }
}
