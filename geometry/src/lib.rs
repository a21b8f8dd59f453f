//! Geometry for Troupe: the [`TriMesh`] type, mesh files (OBJ, PLY, binary glTF), a z-buffered
//! CPU rasteriser, signed distance to closed meshes and the evaluation metrics of the method.
//!
//! | module | what |
//! |---|---|
//! | [`mesh`] | [`TriMesh`]: positions, triangles, optional RGBA8 colours and `u16` labels; validation, normals, closedness, icosphere and box generators |
//! | [`io`] | [`io::write_obj`], [`io::write_ply`], [`io::write_glb`], [`io::write_scene_glb`]: each writes a temporary file and renames it when complete |
//! | [`raster`] | [`raster::render`]: several meshes through an OpenCV pinhole camera into depth, instance, label, normal and shaded RGB images |
//! | [`sdf`] | [`sdf::MeshSdf`]: signed distance, closest points and containment (parry3d with pseudo-normals) |
//! | [`metrics`] | surface sampling, P2S and Chamfer distance (cm), penetration, contact IoU/precision/recall/F1, root error, depth order |
//!
//! Conventions: positions are `f32` metres; triangles are wound counter-clockwise seen from
//! outside; the camera frame is OpenCV's (x right, y down, z forward); sums over many elements
//! are accumulated in `f64`. Functions check their input and return typed errors.
//!
//! ```no_run
//! use nalgebra::Isometry3;
//! use troupe_geometry::raster::{render, PinholeCamera, RenderOptions};
//! use troupe_geometry::{io, metrics, TriMesh};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // Two people (spheres here), in the camera frame, 3 m in front of the camera.
//! let a = TriMesh::icosphere(0.3, 8).translated([-0.2, 0.0, 3.0]);
//! let b = TriMesh::icosphere(0.3, 8).translated([0.3, 0.0, 3.1]);
//! a.validate()?;
//!
//! // Files: one GLB with a node per person, turned to glTF's y-up axes.
//! let to_gltf = io::gltf_from_opencv();
//! let (ga, gb) = (a.transformed(&to_gltf), b.transformed(&to_gltf));
//! io::write_scene_glb("out/scene.glb", &[("person_0", &ga), ("person_1", &gb)])?;
//!
//! // Images: depth, which person each pixel shows, normals, shading.
//! let camera = PinholeCamera { fx: 500.0, fy: 500.0, cx: 256.0, cy: 256.0, width: 512, height: 512 };
//! let images = render(&camera, &Isometry3::identity(), &[&a, &b], &RenderOptions::default())?;
//! println!("person 1 covers {} pixels", images.instance.iter().filter(|&&i| i == 1).count());
//!
//! // Metrics: interpenetration and surface distance.
//! let pen = metrics::penetration(&[&a, &b])?;
//! let cd = metrics::chamfer_cm(&a, &b, &metrics::SamplingOptions::default())?;
//! println!("{:.1}% of person 0 inside person 1; CD {:.2} cm", 100.0 * pen[0].share_inside, cd.chamfer_cm);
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

/// Number of contact regions of the body model (after Fieraru et al.'s 75 regions on SMPL): the
/// one definition, used by the contact metrics here and, through `troupe_schemas::REGION_COUNT`, by
/// the messages and every stage.
pub const REGION_COUNT: usize = 75;
