//! Geometry for Troupe: the [`TriMesh`] type, mesh files (OBJ, PLY, binary glTF), a z-buffered
//! CPU rasteriser, signed distance to closed meshes and the evaluation metrics of the method
//! (Chamfer distance, P2S, penetration, contact scores, scene coherence).
//!
//! Conventions: positions are `f32` metres; triangles are wound counter-clockwise seen from
//! outside; sums over many elements are accumulated in `f64`.
//!
//! ```no_run
//! use troupe_geometry::{io, TriMesh};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let person = TriMesh::icosphere(0.3, 8).translated([0.0, 0.0, 3.0]);
//! person.validate()?;
//! io::write_glb("out/person.glb", &person)?;
//! io::write_scene_glb("out/scene.glb", &[("person_0", &person)])?;
//! # Ok(())
//! # }
//! ```

pub mod io;
pub mod mesh;
pub mod metrics;
mod parallel;
pub mod raster;
pub mod sdf;

pub use mesh::{MeshError, TriMesh};
