//! The triangle mesh type shared by every part of this crate, plus a few generated shapes
//! (icosphere, box) used by tests, benchmarks and debugging.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Vector3};

/// Why a [`TriMesh`] is not usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// A triangle names a vertex that does not exist.
    #[error(
        "triangle {triangle} refers to vertex {index}, but the mesh has only {vertex_count} \
         vertices; indices are 0-based and must be below the vertex count"
    )]
    IndexOutOfRange {
        /// Index of the offending triangle.
        triangle: usize,
        /// The out-of-range vertex index.
        index: u32,
        /// Number of vertices in the mesh.
        vertex_count: usize,
    },
    /// A position holds NaN or an infinity.
    #[error(
        "vertex {vertex} has a non-finite position {position:?}; check the stage that produced it"
    )]
    NonFinitePosition {
        /// Index of the offending vertex.
        vertex: usize,
        /// Its position.
        position: [f32; 3],
    },
    /// A per-vertex attribute array does not have one entry per vertex.
    #[error("{attribute} has {len} entries but the mesh has {vertex_count} vertices; give one per vertex")]
    AttributeLength {
        /// `"colors"` or `"labels"`.
        attribute: &'static str,
        /// Length of that array.
        len: usize,
        /// Number of vertices in the mesh.
        vertex_count: usize,
    },
    /// The per-triangle labels do not have one entry per triangle.
    #[error(
        "face_labels has {len} entries but the mesh has {triangle_count} triangles; give one per \
         triangle"
    )]
    FaceLabelLength {
        /// Length of `face_labels`.
        len: usize,
        /// Number of triangles.
        triangle_count: usize,
    },
    /// The mesh has no triangles where some are needed.
    #[error("the mesh has no triangles")]
    Empty,
}

/// A triangle mesh: positions, counter-clockwise (outward-facing) triangles and optional
/// per-vertex RGBA8 colours, per-vertex `u16` labels and per-triangle `u16` labels (e.g. the 75
/// contact-region ids).
///
/// All fields are public; call [`TriMesh::validate`] after building one by hand.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions in metres.
    pub positions: Vec<[f32; 3]>,
    /// Vertex indices of each triangle, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Optional per-vertex colour, RGBA with 8 bits per channel.
    pub colors: Option<Vec<[u8; 4]>>,
    /// Optional per-vertex label.
    pub labels: Option<Vec<u16>>,
    /// Optional per-triangle label; when absent, [`TriMesh::triangle_labels`] derives one from
    /// the per-vertex labels.
    pub face_labels: Option<Vec<u16>>,
}

impl TriMesh {
    /// A mesh without colours or labels.
    pub fn new(positions: Vec<[f32; 3]>, triangles: Vec<[u32; 3]>) -> Self {
        Self {
            positions,
            triangles,
            colors: None,
            labels: None,
            face_labels: None,
        }
    }

    /// Sets per-vertex colours.
    pub fn with_colors(mut self, colors: Vec<[u8; 4]>) -> Self {
        self.colors = Some(colors);
        self
    }

    /// Sets per-triangle labels.
    pub fn with_face_labels(mut self, face_labels: Vec<u16>) -> Self {
        self.face_labels = Some(face_labels);
        self
    }

    /// Sets per-vertex labels.
    pub fn with_labels(mut self, labels: Vec<u16>) -> Self {
        self.labels = Some(labels);
        self
    }

    /// Checks that every index is in range, every position is finite and that the optional
    /// attributes have one entry per vertex. An empty mesh is valid.
    pub fn validate(&self) -> Result<(), MeshError> {
        let vertex_count = self.positions.len();
        for (vertex, p) in self.positions.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(MeshError::NonFinitePosition {
                    vertex,
                    position: *p,
                });
            }
        }
        for (triangle, t) in self.triangles.iter().enumerate() {
            for &index in t {
                if index as usize >= vertex_count {
                    return Err(MeshError::IndexOutOfRange {
                        triangle,
                        index,
                        vertex_count,
                    });
                }
            }
        }
        if let Some(c) = &self.colors {
            if c.len() != vertex_count {
                return Err(MeshError::AttributeLength {
                    attribute: "colors",
                    len: c.len(),
                    vertex_count,
                });
            }
        }
        if let Some(l) = &self.labels {
            if l.len() != vertex_count {
                return Err(MeshError::AttributeLength {
                    attribute: "labels",
                    len: l.len(),
                    vertex_count,
                });
            }
        }
        if let Some(l) = &self.face_labels {
            if l.len() != self.triangles.len() {
                return Err(MeshError::FaceLabelLength {
                    len: l.len(),
                    triangle_count: self.triangles.len(),
                });
            }
        }
        Ok(())
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// The three corners of triangle `t`. The mesh must be valid.
    #[inline]
    pub(crate) fn corners(&self, t: usize) -> [Vector3<f32>; 3] {
        let [a, b, c] = self.triangles[t];
        [
            Vector3::from(self.positions[a as usize]),
            Vector3::from(self.positions[b as usize]),
            Vector3::from(self.positions[c as usize]),
        ]
    }

    /// Area of each triangle in square metres.
    pub fn triangle_areas(&self) -> Vec<f32> {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.corners(t);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .collect()
    }

    /// Total surface area in square metres (accumulated in f64).
    pub fn surface_area(&self) -> f64 {
        self.triangle_areas().iter().map(|&a| a as f64).sum()
    }

    /// Area-weighted unit vertex normals. A vertex that touches only degenerate triangles (or
    /// none) gets `[0, 0, 1]` so that the result is always unit length.
    pub fn vertex_normals(&self) -> Vec<[f32; 3]> {
        let mut sum = vec![Vector3::<f32>::zeros(); self.positions.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            let [a, b, c] = self.corners(t);
            // The cross product's length is twice the area: area weighting for free.
            let n = (b - a).cross(&(c - a));
            for &v in tri {
                sum[v as usize] += n;
            }
        }
        sum.into_iter()
            .map(|n| {
                let len = n.norm();
                if len > f32::MIN_POSITIVE && len.is_finite() {
                    (n / len).into()
                } else {
                    [0.0, 0.0, 1.0]
                }
            })
            .collect()
    }

    /// One label per triangle: [`TriMesh::face_labels`] when set, else derived from the
    /// per-vertex labels (the label shared by at least two corners, else the first corner's).
    /// `None` when the mesh has neither.
    pub fn triangle_labels(&self) -> Option<Vec<u16>> {
        if let Some(f) = &self.face_labels {
            return Some(f.clone());
        }
        let labels = self.labels.as_ref()?;
        Some(
            self.triangles
                .iter()
                .map(|&[a, b, c]| {
                    let (la, lb, lc) = (labels[a as usize], labels[b as usize], labels[c as usize]);
                    if lb == lc {
                        lb
                    } else {
                        la
                    }
                })
                .collect(),
        )
    }

    /// Whether the mesh is closed and consistently wound: every directed edge appears once and
    /// its reverse appears once too (no boundary, no non-manifold or flipped edges). Signed
    /// distance and containment ([`crate::sdf`]) need this.
    pub fn is_closed(&self) -> bool {
        if self.triangles.is_empty() {
            return false;
        }
        let mut directed: HashMap<(u32, u32), u32> =
            HashMap::with_capacity(self.triangles.len() * 3);
        for t in &self.triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        directed
            .iter()
            .all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    /// Minimum and maximum corner of the axis-aligned bounding box, `None` when empty.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.positions.first()?;
        let mut lo = first;
        let mut hi = first;
        for p in &self.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Some((lo, hi))
    }

    /// A copy with every position mapped by `b_from_a` (colours, labels and triangles kept).
    pub fn transformed(&self, b_from_a: &Isometry3<f32>) -> TriMesh {
        let positions = self
            .positions
            .iter()
            .map(|p| (b_from_a * Point3::from(*p)).coords.into())
            .collect();
        TriMesh {
            positions,
            ..self.clone()
        }
    }

    /// A copy moved by `offset`.
    pub fn translated(&self, offset: [f32; 3]) -> TriMesh {
        let positions = self
            .positions
            .iter()
            .map(|p| [p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]])
            .collect();
        TriMesh {
            positions,
            ..self.clone()
        }
    }

    /// A closed geodesic sphere of the given radius centred at the origin, made by splitting
    /// each face of an icosahedron into `frequency²` triangles and projecting onto the sphere.
    ///
    /// It has `10·f² + 2` vertices and `20·f²` triangles (f = 35: 12,252 and 24,500), welded and
    /// wound outward. `frequency` 0 is treated as 1 (the icosahedron).
    pub fn icosphere(radius: f32, frequency: u32) -> TriMesh {
        let n = frequency.max(1);
        let t = (1.0 + 5.0_f64.sqrt()) / 2.0;
        let base: [[f64; 3]; 12] = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ];
        let faces: [[u32; 3]; 20] = [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        let mut positions: Vec<[f32; 3]> = Vec::new();
        let mut triangles: Vec<[u32; 3]> = Vec::new();
        // A lattice point is identified exactly by its (base vertex, weight) pairs, so points
        // on shared edges and corners are welded without any tolerance.
        let mut index_of: HashMap<[(u32, u32); 3], u32> = HashMap::new();
        let mut vertex = |corners: [u32; 3], w: [u32; 3]| -> u32 {
            let mut key = [(u32::MAX, 0); 3];
            for k in 0..3 {
                if w[k] > 0 {
                    key[k] = (corners[k], w[k]);
                }
            }
            key.sort_unstable();
            *index_of.entry(key).or_insert_with(|| {
                let mut p = [0.0f64; 3];
                for k in 0..3 {
                    for (d, pd) in p.iter_mut().enumerate() {
                        *pd += base[corners[k] as usize][d] * w[k] as f64;
                    }
                }
                let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                let r = radius as f64 / len;
                positions.push([(p[0] * r) as f32, (p[1] * r) as f32, (p[2] * r) as f32]);
                (positions.len() - 1) as u32
            })
        };
        for f in faces {
            // Point (i, j) of this face has weights (n - i - j, i, j) on corners (a, b, c).
            for i in 0..n {
                for j in 0..(n - i) {
                    let p00 = vertex(f, [n - i - j, i, j]);
                    let p10 = vertex(f, [n - i - j - 1, i + 1, j]);
                    let p01 = vertex(f, [n - i - j - 1, i, j + 1]);
                    triangles.push([p00, p10, p01]);
                    if i + j + 2 <= n {
                        let p11 = vertex(f, [n - i - j - 2, i + 1, j + 1]);
                        triangles.push([p10, p11, p01]);
                    }
                }
            }
        }
        let mut mesh = TriMesh::new(positions, triangles);
        orient_outward_from_origin(&mut mesh);
        mesh
    }

    /// A closed axis-aligned box between `min` and `max`: 8 vertices, 12 outward triangles.
    pub fn cuboid(min: [f32; 3], max: [f32; 3]) -> TriMesh {
        let c = |x: bool, y: bool, z: bool| {
            [
                if x { max[0] } else { min[0] },
                if y { max[1] } else { min[1] },
                if z { max[2] } else { min[2] },
            ]
        };
        let positions = vec![
            c(false, false, false),
            c(true, false, false),
            c(true, true, false),
            c(false, true, false),
            c(false, false, true),
            c(true, false, true),
            c(true, true, true),
            c(false, true, true),
        ];
        let triangles = vec![
            [0, 3, 2],
            [0, 2, 1], // z = min
            [4, 5, 6],
            [4, 6, 7], // z = max
            [0, 1, 5],
            [0, 5, 4], // y = min
            [3, 7, 6],
            [3, 6, 2], // y = max
            [0, 4, 7],
            [0, 7, 3], // x = min
            [1, 2, 6],
            [1, 6, 5], // x = max
        ];
        TriMesh::new(positions, triangles)
    }
}

/// Flips every triangle whose normal points towards the origin: only right for shapes that are
/// star-shaped around the origin, which is what the generated primitives are.
fn orient_outward_from_origin(mesh: &mut TriMesh) {
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(t);
        let n = (b - a).cross(&(c - a));
        if n.dot(&(a + b + c)) < 0.0 {
            mesh.triangles[t].swap(1, 2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_rejects_bad_index_and_nan() {
        let mut m = TriMesh::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2]],
        );
        assert_eq!(m.validate(), Ok(()));
        m.triangles.push([0, 1, 3]);
        let err = m.validate().unwrap_err();
        assert_eq!(
            err,
            MeshError::IndexOutOfRange {
                triangle: 1,
                index: 3,
                vertex_count: 3
            }
        );
        assert!(err.to_string().contains("vertex 3"), "{err}");
        m.triangles.pop();
        m.positions[1][2] = f32::NAN;
        assert!(matches!(
            m.validate(),
            Err(MeshError::NonFinitePosition { vertex: 1, .. })
        ));
        m.positions[1][2] = 0.0;
        m.labels = Some(vec![1, 2]);
        assert!(matches!(
            m.validate(),
            Err(MeshError::AttributeLength {
                attribute: "labels",
                len: 2,
                vertex_count: 3
            })
        ));
    }

    #[test]
    fn icosphere_counts_closed_and_outward() {
        for f in [1u32, 2, 5, 35] {
            let m = TriMesh::icosphere(2.0, f);
            assert_eq!(m.positions.len() as u32, 10 * f * f + 2);
            assert_eq!(m.triangles.len() as u32, 20 * f * f);
            m.validate().unwrap();
            assert!(m.is_closed());
            // Closed: every undirected edge is used by exactly two triangles, in opposite
            // directions.
            let mut edges = HashMap::new();
            for t in &m.triangles {
                for k in 0..3 {
                    *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
                }
            }
            for (&(a, b), &count) in &edges {
                assert_eq!(count, 1);
                assert_eq!(edges.get(&(b, a)), Some(&1));
            }
            for p in &m.positions {
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                assert!((r - 2.0).abs() < 1e-5);
            }
        }
        // The area tends to 4πr².
        let area = TriMesh::icosphere(1.0, 35).surface_area();
        assert!((area - 4.0 * std::f64::consts::PI).abs() < 0.01, "{area}");
    }

    #[test]
    fn closedness() {
        assert!(TriMesh::cuboid([0.0; 3], [1.0; 3]).is_closed());
        let mut m = TriMesh::icosphere(1.0, 3);
        m.triangles[10].swap(1, 2);
        assert!(!m.is_closed(), "a flipped triangle must be detected");
        m.triangles.remove(10);
        assert!(!m.is_closed(), "a hole must be detected");
        assert!(!TriMesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 2]]).is_closed());
    }

    #[test]
    fn cuboid_is_outward() {
        let m = TriMesh::cuboid([0.0; 3], [1.0, 2.0, 3.0]);
        assert!((m.surface_area() - 22.0).abs() < 1e-9);
        let centre = Vector3::new(0.5, 1.0, 1.5);
        for t in 0..m.triangles.len() {
            let [a, b, c] = m.corners(t);
            let n = (b - a).cross(&(c - a));
            assert!(n.dot(&(a - centre)) > 0.0, "triangle {t} faces inward");
        }
    }

    #[test]
    fn normals_and_labels() {
        let m = TriMesh::icosphere(1.0, 3);
        for (p, n) in m.positions.iter().zip(m.vertex_normals()) {
            let d = p[0] * n[0] + p[1] * n[1] + p[2] * n[2];
            assert!(d > 0.99, "normal not radial: {d}");
        }
        let m = TriMesh::new(vec![[0.0; 3]; 4], vec![[0, 1, 2], [1, 2, 3]])
            .with_labels(vec![7, 8, 8, 9]);
        assert_eq!(m.triangle_labels(), Some(vec![8, 8]));
        let m = m.with_face_labels(vec![3, 4]);
        assert_eq!(m.triangle_labels(), Some(vec![3, 4]));
        let mut bad = m.clone();
        bad.face_labels = Some(vec![1]);
        assert_eq!(
            bad.validate(),
            Err(MeshError::FaceLabelLength {
                len: 1,
                triangle_count: 2
            })
        );
        // A degenerate mesh still gets unit normals.
        assert!(m.vertex_normals().iter().all(|n| *n == [0.0, 0.0, 1.0]));
    }
}
