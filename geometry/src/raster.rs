//! A z-buffered CPU triangle rasteriser for several meshes at once.
//!
//! # Conventions
//! - **Camera frame** (OpenCV): x right, y down, z forward; the camera looks down +z and sees
//!   points with z > [`RenderOptions::near`].
//! - **Projection**: a world point is first mapped by `camera_from_world`, then
//!   `u = fx·x/z + cx`, `v = fy·y/z + cy`, in pixels.
//! - **Pixels**: the convention of [`PinholeCamera`]: pixel `(u, v)` covers `[u, u + 1) x
//!   [v, v + 1)` and its centre is at `(u + 0.5, v + 0.5)`; coverage is sampled at pixel centres
//!   only (no anti-aliasing). Images are row-major: pixel `(u, v)` is element `v·width + u`.
//! - **Fill rule**: top-left, evaluated exactly in fixed point (1/256 pixel): a pixel centre on
//!   an edge shared by two triangles is drawn by exactly one of them, so closed surfaces have
//!   neither cracks nor double-drawn pixels.
//! - **Depth** is camera-space z in metres (distance along the optical axis, not along the
//!   ray), interpolated perspective-correctly; the nearest surface wins.
//!
//! Visibility is resolved first (depth, mesh and triangle per pixel, perspective-correct
//! barycentrics); labels, normals and shading are then computed once per visible pixel.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use crate::mesh::{MeshError, TriMesh};
use crate::parallel;

/// Label of pixels that show the background or a mesh without labels.
pub const NO_LABEL: u16 = u16::MAX;

/// Largest accepted image side, in pixels.
pub const MAX_IMAGE_SIDE: u32 = 16384;

/// Sub-pixel precision of the rasteriser: coordinates are snapped to 1/256 pixel.
const SUBPIXEL_BITS: u32 = 8;
const SUBPIXEL: f64 = (1u32 << SUBPIXEL_BITS) as f64;
/// Triangles are clipped to the image grown by this many pixels on each side, which bounds the
/// fixed-point coordinates (and so keeps the 64-bit edge functions exact).
const GUARD_BAND: f32 = 8192.0;
/// Images smaller than this are rasterised on one thread.
const PARALLEL_MIN_PIXELS: usize = 128 * 128;
/// Meshes with fewer triangles are set up on one thread.
const SETUP_MIN_TRIANGLES: usize = 2048;

/// A pinhole camera: intrinsics in pixels and the image size. The one camera type of the project:
/// messages carry it as it is (`troupe_schemas` re-exports it; `repr(C)` plain data).
///
/// Pixel coordinates are continuous: pixel `(i, j)` covers `[i, i + 1) x [j, j + 1)`, so its
/// centre is at `(i + 0.5, j + 0.5)` and the image centre at `(width / 2, height / 2)` (as in
/// keypoint detectors and OpenGL; an OpenCV calibration's principal point, which puts pixel centres
/// at integers, is 0.5 less on each axis).
#[repr(C)]
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
    serde::Deserialize,
)]
pub struct PinholeCamera {
    /// Focal length along x, in pixels.
    pub fx: f32,
    /// Focal length along y, in pixels.
    pub fy: f32,
    /// Principal point x, in pixels.
    pub cx: f32,
    /// Principal point y, in pixels.
    pub cy: f32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl PinholeCamera {
    /// Square pixels, principal point at the image centre, `fov_deg` across the larger side.
    pub fn from_fov(width: u32, height: u32, fov_deg: f32) -> Self {
        let side = width.max(height) as f32;
        let f = 0.5 * side / (0.5 * fov_deg.to_radians()).tan();
        Self {
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            width,
            height,
        }
    }

    /// Pixel of a point in the camera frame (z > 0 in front of the camera; not checked).
    pub fn project(&self, p: [f32; 3]) -> [f32; 2] {
        [
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ]
    }
}

/// What to draw and how to shade it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Skip triangles seen from behind (clockwise on screen). Only right for closed meshes;
    /// off by default.
    pub cull_back_faces: bool,
    /// Near clipping distance in metres (triangles are clipped against z = near).
    pub near: f32,
    /// Ambient share of the shading, 0..1.
    pub ambient: f32,
    /// Direction towards the light in camera space (need not be unit length); the default is a
    /// headlight, `[0, 0, -1]`.
    pub light_in_camera: [f32; 3],
    /// Colour of meshes without per-vertex colours.
    pub default_color: [u8; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            cull_back_faces: false,
            near: 0.01,
            ambient: 0.3,
            light_in_camera: [0.0, 0.0, -1.0],
            default_color: [200, 200, 200],
        }
    }
}

/// The images produced by [`render`], all `width × height`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendering {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Camera-space z in metres; 0 for background.
    pub depth: Vec<f32>,
    /// Which mesh is visible: mesh `i` of the input gives `i + 1`; 0 is background.
    pub instance: Vec<u16>,
    /// Label of the visible triangle ([`TriMesh::triangle_labels`]: the mesh's face labels, or
    /// ones derived from its vertex labels); [`NO_LABEL`] for background and unlabelled meshes.
    pub label: Vec<u16>,
    /// Unit camera-space normal (interpolated vertex normals, turned towards the camera on back
    /// faces); zero for background.
    pub normal: Vec<[f32; 3]>,
    /// Lambert plus ambient shading of the per-vertex colours; black background.
    pub rgb: Vec<[u8; 3]>,
}

impl Rendering {
    /// Index of pixel `(u, v)` in the images.
    #[inline]
    pub fn index(&self, u: u32, v: u32) -> usize {
        v as usize * self.width as usize + u as usize
    }
}

/// Why nothing could be rendered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// One of the meshes failed [`TriMesh::validate`].
    #[error("cannot render mesh {index}: {source}")]
    InvalidMesh {
        /// Position of the mesh in the input.
        index: usize,
        /// What is wrong with it.
        #[source]
        source: MeshError,
    },
    /// The camera cannot be used.
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// A worker thread could not be started.
    #[error("could not start a rendering thread: {0}")]
    Thread(String),
    /// More meshes than instance ids.
    #[error("{0} meshes given, at most 65534 can be told apart in the u16 instance image")]
    TooManyMeshes(usize),
}

/// A clipped triangle corner: camera-space position and barycentric coordinates in the
/// original triangle.
#[derive(Clone, Copy)]
struct ClipVertex {
    p: Vector3<f32>,
    bary: [f32; 3],
}

/// Per-pixel visibility: the nearest triangle and where on it the pixel lies.
struct Visibility {
    zbuf: Vec<f32>,
    instance: Vec<u16>,
    triangle: Vec<u32>,
    /// Perspective-correct barycentrics of corners 1 and 2 of the original triangle.
    bary: Vec<[f32; 2]>,
}

/// Renders `meshes` (all in the world frame) seen through `camera` at `camera_from_world`.
///
/// ```
/// use nalgebra::Isometry3;
/// use troupe_geometry::raster::{render, PinholeCamera, RenderOptions};
/// use troupe_geometry::TriMesh;
/// let camera = PinholeCamera { fx: 100.0, fy: 100.0, cx: 32.0, cy: 32.0, width: 64, height: 64 };
/// let sphere = TriMesh::icosphere(0.2, 4).translated([0.0, 0.0, 2.0]);
/// let out = render(&camera, &Isometry3::identity(), &[&sphere], &RenderOptions::default())?;
/// let centre = out.index(32, 32);
/// assert_eq!(out.instance[centre], 1);
/// assert!((out.depth[centre] - 1.8).abs() < 0.01);
/// # Ok::<(), troupe_geometry::raster::RenderError>(())
/// ```
pub fn render(
    camera: &PinholeCamera,
    camera_from_world: &Isometry3<f32>,
    meshes: &[&TriMesh],
    options: &RenderOptions,
) -> Result<Rendering, RenderError> {
    render_with_threads(camera, camera_from_world, meshes, options, None)
}

/// [`render`] with the number of row bands (threads) given, or chosen from the image size.
fn render_with_threads(
    camera: &PinholeCamera,
    camera_from_world: &Isometry3<f32>,
    meshes: &[&TriMesh],
    options: &RenderOptions,
    threads: Option<usize>,
) -> Result<Rendering, RenderError> {
    check_camera(camera, options)?;
    // Inside, pixel centres are at integer coordinates.
    let centred = PinholeCamera {
        cx: camera.cx - 0.5,
        cy: camera.cy - 0.5,
        ..*camera
    };
    let camera = &centred;
    if meshes.len() >= u16::MAX as usize {
        return Err(RenderError::TooManyMeshes(meshes.len()));
    }
    for (index, mesh) in meshes.iter().enumerate() {
        mesh.validate()
            .map_err(|source| RenderError::InvalidMesh { index, source })?;
    }
    let n = camera.width as usize * camera.height as usize;
    let mut vis = Visibility {
        zbuf: vec![f32::INFINITY; n],
        instance: vec![0; n],
        triangle: vec![0; n],
        bary: vec![[0.0; 2]; n],
    };
    let mut in_camera: Vec<Vec<Vector3<f32>>> = Vec::with_capacity(meshes.len());
    let mut screen = Vec::new();
    for (mesh_index, mesh) in meshes.iter().enumerate() {
        let points: Vec<Vector3<f32>> = mesh
            .positions
            .iter()
            .map(|p| (camera_from_world * Point3::from(*p)).coords)
            .collect();
        let instance = (mesh_index + 1) as u16;
        let projected = project_vertices(camera, options, &points);
        let parts = parallel::par_chunks(&mesh.triangles, SETUP_MIN_TRIANGLES, |first, part| {
            setup_triangles(camera, options, &points, &projected, instance, first, part)
        });
        screen.extend(parts);
        in_camera.push(points);
    }
    let threads = match threads {
        Some(t) => t,
        None if n >= PARALLEL_MIN_PIXELS => parallel::threads(),
        None => 1,
    };
    raster_all(camera, &screen, &mut vis, threads)?;
    resolve(
        camera,
        camera_from_world,
        options,
        meshes,
        &in_camera,
        vis,
        threads,
    )
}

fn check_camera(camera: &PinholeCamera, options: &RenderOptions) -> Result<(), RenderError> {
    let c = camera;
    if c.width == 0 || c.height == 0 || c.width > MAX_IMAGE_SIDE || c.height > MAX_IMAGE_SIDE {
        return Err(RenderError::InvalidCamera(format!(
            "image size {}x{} must be between 1 and {MAX_IMAGE_SIDE} on each side",
            c.width, c.height
        )));
    }
    let all_finite = [c.fx, c.fy, c.cx, c.cy].iter().all(|v| v.is_finite());
    if !all_finite || c.fx <= 0.0 || c.fy <= 0.0 {
        return Err(RenderError::InvalidCamera(format!(
            "focal lengths must be positive and all intrinsics finite, got fx {} fy {} cx {} cy {}",
            c.fx, c.fy, c.cx, c.cy
        )));
    }
    if c.cx.abs() > 4.0 * MAX_IMAGE_SIDE as f32 || c.cy.abs() > 4.0 * MAX_IMAGE_SIDE as f32 {
        return Err(RenderError::InvalidCamera(format!(
            "principal point ({}, {}) is far outside the image",
            c.cx, c.cy
        )));
    }
    if !(options.near.is_finite() && options.near > 0.0) {
        return Err(RenderError::InvalidCamera(format!(
            "near distance must be positive, got {}",
            options.near
        )));
    }
    Ok(())
}

/// Clipping planes in camera space as `(normal, offset)`: a point is inside when
/// `normal·p + offset ≥ 0`. The first is the near plane, the rest the guard band.
fn clip_planes(camera: &PinholeCamera, near: f32) -> [(Vector3<f32>, f32); 5] {
    let (w, h) = (camera.width as f32, camera.height as f32);
    let g = GUARD_BAND;
    [
        (Vector3::new(0.0, 0.0, 1.0), -near),
        // u ≥ -g  ⇔  fx·x + (cx + g)·z ≥ 0
        (Vector3::new(camera.fx, 0.0, camera.cx + g), 0.0),
        // u ≤ w + g  ⇔  -fx·x + (w + g - cx)·z ≥ 0
        (Vector3::new(-camera.fx, 0.0, w + g - camera.cx), 0.0),
        (Vector3::new(0.0, camera.fy, camera.cy + g), 0.0),
        (Vector3::new(0.0, -camera.fy, h + g - camera.cy), 0.0),
    ]
}

/// Sutherland–Hodgman clipping of a convex polygon against one plane.
fn clip_polygon(input: &[ClipVertex], plane: &(Vector3<f32>, f32), output: &mut Vec<ClipVertex>) {
    output.clear();
    let dist = |v: &ClipVertex| plane.0.dot(&v.p) + plane.1;
    for i in 0..input.len() {
        let a = &input[i];
        let b = &input[(i + 1) % input.len()];
        let (da, db) = (dist(a), dist(b));
        if da >= 0.0 {
            output.push(*a);
        }
        if (da >= 0.0) != (db >= 0.0) {
            let t = da / (da - db);
            let bary = [0, 1, 2].map(|k| a.bary[k] + t * (b.bary[k] - a.bary[k]));
            output.push(ClipVertex {
                p: a.p + (b.p - a.p) * t,
                bary,
            });
        }
    }
}

/// A triangle ready for scan conversion.
struct ScreenTriangle {
    /// Fixed-point screen corners, ordered so that the area is positive.
    q: [[i64; 2]; 3],
    /// Camera-space depth of each corner.
    z: [f32; 3],
    /// Barycentrics of each corner in the original mesh triangle.
    bary: [[f32; 3]; 3],
    /// Twice the area, in fixed-point units (positive).
    area: i64,
    /// Inclusive pixel range `[min_x, min_y, max_x, max_y]`, clipped to the image.
    bbox: [i64; 4],
    instance: u16,
    triangle: u32,
}

/// Clips, projects and snaps triangles `range` of one mesh.
/// A camera-space vertex classified against the clipping planes, with its snapped screen
/// position when it is inside all of them.
#[derive(Clone, Copy)]
struct ProjectedVertex {
    /// Bit k set: outside clipping plane k.
    outcode: u8,
    /// Fixed-point screen position (meaningful only when `outcode == 0`).
    q: [i64; 2],
}

fn project_vertices(
    camera: &PinholeCamera,
    options: &RenderOptions,
    points: &[Vector3<f32>],
) -> Vec<ProjectedVertex> {
    let planes = clip_planes(camera, options.near);
    points
        .iter()
        .map(|p| {
            let mut outcode = 0u8;
            for (k, plane) in planes.iter().enumerate() {
                if plane.0.dot(p) + plane.1 < 0.0 {
                    outcode |= 1 << k;
                }
            }
            let q = if outcode == 0 {
                let uv = project(camera, p);
                [snap(uv[0]), snap(uv[1])]
            } else {
                [0, 0]
            };
            ProjectedVertex { outcode, q }
        })
        .collect()
}

/// Rounds a pixel coordinate to the fixed-point grid, half up, without `f64::round` (a
/// library call on baseline x86-64).
#[inline]
fn snap(x: f32) -> i64 {
    let v = x as f64 * SUBPIXEL + 0.5;
    let t = v as i64;
    if (t as f64) > v {
        t - 1
    } else {
        t
    }
}

/// Clips, projects and snaps triangles `first ..` of one mesh.
#[allow(clippy::too_many_arguments)]
fn setup_triangles(
    camera: &PinholeCamera,
    options: &RenderOptions,
    points: &[Vector3<f32>],
    projected: &[ProjectedVertex],
    instance: u16,
    first: usize,
    triangles: &[[u32; 3]],
) -> Vec<ScreenTriangle> {
    const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let planes = clip_planes(camera, options.near);
    let mut out = Vec::with_capacity(triangles.len());
    let mut poly_a: Vec<ClipVertex> = Vec::with_capacity(9);
    let mut poly_b: Vec<ClipVertex> = Vec::with_capacity(9);
    for (k, tri) in triangles.iter().enumerate() {
        let t = (first + k) as u32;
        let v = tri.map(|i| projected[i as usize]);
        if v[0].outcode & v[1].outcode & v[2].outcode != 0 {
            // All three corners outside one plane: nothing to draw.
            continue;
        }
        let p = tri.map(|i| points[i as usize]);
        if v[0].outcode | v[1].outcode | v[2].outcode == 0 {
            // Fast path: in front of the near plane and inside the guard band.
            let q = v.map(|c| c.q);
            let z = p.map(|c| c.z);
            out.extend(setup_triangle(camera, options, q, z, IDENTITY, instance, t));
            continue;
        }
        poly_a.clear();
        poly_a.extend((0..3).map(|k| ClipVertex {
            p: p[k],
            bary: IDENTITY[k],
        }));
        for plane in &planes {
            clip_polygon(&poly_a, plane, &mut poly_b);
            std::mem::swap(&mut poly_a, &mut poly_b);
            if poly_a.len() < 3 {
                break;
            }
        }
        for k in 1..poly_a.len().saturating_sub(1) {
            let c = [poly_a[0], poly_a[k], poly_a[k + 1]];
            let q = c.map(|c| {
                let uv = project(camera, &c.p);
                [snap(uv[0]), snap(uv[1])]
            });
            let z = c.map(|c| c.p.z);
            let bary = c.map(|c| c.bary);
            out.extend(setup_triangle(camera, options, q, z, bary, instance, t));
        }
    }
    out
}

#[inline]
fn project(camera: &PinholeCamera, p: &Vector3<f32>) -> [f32; 2] {
    [
        camera.fx * p.x / p.z + camera.cx,
        camera.fy * p.y / p.z + camera.cy,
    ]
}

const ONE: i64 = 1 << SUBPIXEL_BITS;

/// Snaps a (clipped) triangle to the fixed-point grid, orients it and finds its pixel range;
/// `None` when it is degenerate, culled or covers no pixel centre.
#[allow(clippy::too_many_arguments)]
fn setup_triangle(
    camera: &PinholeCamera,
    options: &RenderOptions,
    q: [[i64; 2]; 3],
    z: [f32; 3],
    bary: [[f32; 3]; 3],
    instance: u16,
    triangle: u32,
) -> Option<ScreenTriangle> {
    let mut area = cross(q[0], q[1], q[2]);
    if area == 0 {
        return None;
    }
    // Positive area in x-right/y-down pixels is clockwise on screen, which is a back face for
    // counter-clockwise (outward) meshes.
    if area > 0 && options.cull_back_faces {
        return None;
    }
    let mut order = [0usize, 1, 2];
    if area < 0 {
        order = [0, 2, 1];
        area = -area;
    }
    let q = order.map(|k| q[k]);
    // Pixel range whose centres (integer coordinates) can be inside.
    let ceil_div = |a: i64| (a + ONE - 1).div_euclid(ONE);
    let floor_div = |a: i64| a.div_euclid(ONE);
    let min_x = ceil_div(q[0][0].min(q[1][0]).min(q[2][0])).max(0);
    let min_y = ceil_div(q[0][1].min(q[1][1]).min(q[2][1])).max(0);
    let max_x = floor_div(q[0][0].max(q[1][0]).max(q[2][0])).min(camera.width as i64 - 1);
    let max_y = floor_div(q[0][1].max(q[1][1]).max(q[2][1])).min(camera.height as i64 - 1);
    if min_x > max_x || min_y > max_y {
        return None;
    }
    Some(ScreenTriangle {
        q,
        z: order.map(|k| z[k]),
        bary: order.map(|k| bary[k]),
        area,
        bbox: [min_x, min_y, max_x, max_y],
        instance,
        triangle,
    })
}

/// The rows `first_row .. first_row + rows` of the visibility buffer.
struct Band<'a> {
    first_row: i64,
    rows: i64,
    zbuf: &'a mut [f32],
    instance: &'a mut [u16],
    triangle: &'a mut [u32],
    bary: &'a mut [[f32; 2]],
}

/// Scan-converts the part of `tri` that falls in `band`.
fn raster_into_band(tri: &ScreenTriangle, width: usize, band: &mut Band) {
    let [min_x, min_y, max_x, max_y] = tri.bbox;
    let min_y = min_y.max(band.first_row);
    let max_y = max_y.min(band.first_row + band.rows - 1);
    if min_y > max_y {
        return;
    }
    let q = &tri.q;
    // Edge k is opposite corner k, from corner k+1 to corner k+2; its function is positive
    // inside and equals the area at corner k.
    let mut e_row = [0i64; 3];
    let mut step_x = [0i64; 3];
    let mut step_y = [0i64; 3];
    let p0 = [min_x * ONE, min_y * ONE];
    for k in 0..3 {
        let (a, b) = (q[(k + 1) % 3], q[(k + 2) % 3]);
        let d = [b[0] - a[0], b[1] - a[1]];
        // Top-left rule, for this (clockwise on screen, y down) orientation: a top edge is
        // horizontal going right, a left edge goes up. Pixels exactly on other edges are out.
        let top_left = (d[1] == 0 && d[0] > 0) || d[1] < 0;
        let bias = if top_left { 0 } else { -1 };
        e_row[k] = d[0] * (p0[1] - a[1]) - d[1] * (p0[0] - a[0]) + bias;
        step_x[k] = -d[1] * ONE;
        step_y[k] = d[0] * ONE;
    }
    let inv_area = 1.0 / tri.area as f64;
    let inv_z = tri.z.map(|z| 1.0 / z);
    let bary = &tri.bary;
    for y in min_y..=max_y {
        let mut e = e_row;
        let row = (y - band.first_row) as usize * width;
        for x in min_x..=max_x {
            if (e[0] | e[1] | e[2]) >= 0 {
                // The bias is left in the weights; it is at most 1/65536 of a pixel².
                let l = [0, 1, 2].map(|k| (e[k] as f64 * inv_area) as f32);
                let w = [l[0] * inv_z[0], l[1] * inv_z[1], l[2] * inv_z[2]];
                let sum = w[0] + w[1] + w[2];
                if sum > 0.0 {
                    let depth = 1.0 / sum;
                    let i = row + x as usize;
                    if depth < band.zbuf[i] {
                        let b = [w[0] * depth, w[1] * depth, w[2] * depth];
                        band.zbuf[i] = depth;
                        band.instance[i] = tri.instance;
                        band.triangle[i] = tri.triangle;
                        let b1 = b[0] * bary[0][1] + b[1] * bary[1][1] + b[2] * bary[2][1];
                        let b2 = b[0] * bary[0][2] + b[1] * bary[1][2] + b[2] * bary[2][2];
                        band.bary[i] = [b1, b2];
                    }
                }
            }
            for k in 0..3 {
                e[k] += step_x[k];
            }
        }
        for k in 0..3 {
            e_row[k] += step_y[k];
        }
    }
}

/// Scan-converts all triangles, in order, splitting the image into horizontal bands that are
/// filled on separate threads (each band sees the triangles in the same order, so the result
/// does not depend on the number of threads).
fn raster_all(
    camera: &PinholeCamera,
    tris: &[Vec<ScreenTriangle>],
    vis: &mut Visibility,
    threads: usize,
) -> Result<(), RenderError> {
    let width = camera.width as usize;
    let height = camera.height as usize;
    let rows_per_band = height.div_ceil(threads.clamp(1, height));
    let chunk = rows_per_band * width;
    let bands = vis
        .zbuf
        .chunks_mut(chunk)
        .zip(vis.instance.chunks_mut(chunk))
        .zip(vis.triangle.chunks_mut(chunk))
        .zip(vis.bary.chunks_mut(chunk))
        .enumerate()
        .map(|(i, (((zbuf, instance), triangle), bary))| Band {
            first_row: (i * rows_per_band) as i64,
            rows: (zbuf.len() / width) as i64,
            zbuf,
            instance,
            triangle,
            bary,
        });
    let fill = move |mut band: Band| {
        for tri in tris.iter().flatten() {
            raster_into_band(tri, width, &mut band);
        }
    };
    // bands are disjoint, so the pool may fill them in any order
    bands.collect::<Vec<Band>>().into_par_iter().for_each(fill);
    Ok(())
}

/// Twice the signed area of a fixed-point triangle.
#[inline]
fn cross(a: [i64; 2], b: [i64; 2], c: [i64; 2]) -> i64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Per-mesh data needed to shade visible pixels.
struct Shading<'a> {
    meshes: &'a [&'a TriMesh],
    in_camera: &'a [Vec<Vector3<f32>>],
    /// Camera-space unit vertex normals.
    normals: Vec<Vec<Vector3<f32>>>,
    labels: Vec<Option<Vec<u16>>>,
    light: Vector3<f32>,
    ambient: f32,
    default_color: [f32; 3],
}

/// Output rows of one band.
struct OutBand<'a> {
    depth: &'a mut [f32],
    instance: &'a [u16],
    triangle: &'a [u32],
    bary: &'a [[f32; 2]],
    label: &'a mut [u16],
    normal: &'a mut [[f32; 3]],
    rgb: &'a mut [[u8; 3]],
}

fn shade_band(s: &Shading, band: OutBand) {
    for i in 0..band.instance.len() {
        let inst = band.instance[i];
        if inst == 0 {
            // Background: the z-buffer's infinity becomes 0.
            band.depth[i] = 0.0;
            continue;
        }
        let m = (inst - 1) as usize;
        let mesh = s.meshes[m];
        let t = band.triangle[i] as usize;
        let tri = mesh.triangles[t];
        let [b1, b2] = band.bary[i];
        let b = [1.0 - b1 - b2, b1, b2];
        if let Some(l) = &s.labels[m] {
            band.label[i] = l[t];
        }
        let pc = &s.in_camera[m];
        let (p0, p1, p2) = (
            pc[tri[0] as usize],
            pc[tri[1] as usize],
            pc[tri[2] as usize],
        );
        let face = (p1 - p0).cross(&(p2 - p0));
        let point = p0 * b[0] + p1 * b[1] + p2 * b[2];
        let nv = &s.normals[m];
        let mut normal =
            nv[tri[0] as usize] * b[0] + nv[tri[1] as usize] * b[1] + nv[tri[2] as usize] * b[2];
        // Seen from behind: show the side that faces the camera.
        if face.dot(&point) > 0.0 {
            normal = -normal;
        }
        let len = normal.norm();
        normal = if len > 1e-12 {
            normal / len
        } else {
            // a degenerate triangle: face the camera
            -point.try_normalize(0.0).unwrap_or(Vector3::z())
        };
        band.normal[i] = normal.into();
        let color = match &mesh.colors {
            Some(c) => {
                let c = [c[tri[0] as usize], c[tri[1] as usize], c[tri[2] as usize]];
                [0, 1, 2]
                    .map(|k| c[0][k] as f32 * b[0] + c[1][k] as f32 * b[1] + c[2][k] as f32 * b[2])
            }
            None => s.default_color,
        };
        let shade = s.ambient + (1.0 - s.ambient) * normal.dot(&s.light).max(0.0);
        // Non-negative, so adding 0.5 and truncating rounds; `as u8` saturates at 255.
        band.rgb[i] = color.map(|c| (c * shade + 0.5) as u8);
    }
}

/// Turns the visibility buffer into the output images, in `threads` row bands.
#[allow(clippy::too_many_arguments)]
fn resolve(
    camera: &PinholeCamera,
    camera_from_world: &Isometry3<f32>,
    options: &RenderOptions,
    meshes: &[&TriMesh],
    in_camera: &[Vec<Vector3<f32>>],
    vis: Visibility,
    threads: usize,
) -> Result<Rendering, RenderError> {
    let n = vis.zbuf.len();
    let rotation = camera_from_world.rotation;
    let light = Vector3::from(options.light_in_camera);
    let shading = Shading {
        meshes,
        in_camera,
        normals: meshes
            .iter()
            .map(|m| {
                m.vertex_normals()
                    .into_iter()
                    .map(|n| rotation * Vector3::from(n))
                    .collect()
            })
            .collect(),
        labels: meshes.iter().map(|m| m.triangle_labels()).collect(),
        light: light
            .try_normalize(0.0)
            .unwrap_or(Vector3::new(0.0, 0.0, -1.0)),
        ambient: options.ambient.clamp(0.0, 1.0),
        default_color: options.default_color.map(|c| c as f32),
    };
    let Visibility {
        zbuf: mut depth,
        instance,
        triangle,
        bary,
    } = vis;
    let mut label = vec![NO_LABEL; n];
    let mut normal = vec![[0.0f32; 3]; n];
    let mut rgb = vec![[0u8; 3]; n];
    let width = camera.width as usize;
    let height = camera.height as usize;
    let chunk = height.div_ceil(threads.clamp(1, height)) * width;
    let shading = &shading;
    let bands: Vec<OutBand> = depth
        .chunks_mut(chunk)
        .zip(instance.chunks(chunk))
        .zip(triangle.chunks(chunk))
        .zip(bary.chunks(chunk))
        .zip(label.chunks_mut(chunk))
        .zip(normal.chunks_mut(chunk))
        .zip(rgb.chunks_mut(chunk))
        .map(
            |((((((depth, instance), triangle), bary), label), normal), rgb)| OutBand {
                depth,
                instance,
                triangle,
                bary,
                label,
                normal,
                rgb,
            },
        )
        .collect();
    bands
        .into_par_iter()
        .for_each(|band| shade_band(shading, band));
    Ok(Rendering {
        width: camera.width,
        height: camera.height,
        depth,
        instance,
        label,
        normal,
        rgb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(width: u32, height: u32) -> PinholeCamera {
        PinholeCamera {
            fx: 100.0,
            fy: 100.0,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            width,
            height,
        }
    }

    /// A square facing the camera (counter-clockwise seen from -z) at depth `z`.
    fn square(half: f32, z: f32) -> TriMesh {
        TriMesh::new(
            vec![
                [-half, -half, z],
                [half, -half, z],
                [half, half, z],
                [-half, half, z],
            ],
            vec![[0, 2, 1], [0, 3, 2]],
        )
    }

    fn covered(r: &Rendering, instance: u16) -> Vec<(u32, u32)> {
        let mut px = Vec::new();
        for v in 0..r.height {
            for u in 0..r.width {
                if r.instance[r.index(u, v)] == instance {
                    px.push((u, v));
                }
            }
        }
        px
    }

    #[test]
    fn square_covers_expected_pixels_at_expected_depth() {
        // Principal point 50.5: corners project to u, v = 50.5 ± 100·0.1/1 = 40.5 and 60.5,
        // exactly on the centres of pixels 40 and 60, so the top-left rule takes columns and rows
        // 40..=59.
        let cam = PinholeCamera {
            cx: 50.5,
            cy: 50.5,
            ..camera(100, 100)
        };
        let sq = square(0.1, 1.0);
        let r = render(
            &cam,
            &Isometry3::identity(),
            &[&sq],
            &RenderOptions::default(),
        )
        .unwrap();
        let px = covered(&r, 1);
        assert_eq!(px.len(), 400);
        assert!(px
            .iter()
            .all(|&(u, v)| (40..60).contains(&u) && (40..60).contains(&v)));
        for &(u, v) in &px {
            let i = r.index(u, v);
            assert!((r.depth[i] - 1.0).abs() < 1e-6);
            // Facing the camera: normal -z, and the headlight gives full brightness.
            assert!((r.normal[i][2] + 1.0).abs() < 1e-5, "{:?}", r.normal[i]);
            assert_eq!(r.rgb[i], [200, 200, 200]);
            assert_eq!(r.label[i], NO_LABEL);
        }
        assert_eq!(r.depth[r.index(0, 0)], 0.0);
        assert_eq!(r.normal[r.index(0, 0)], [0.0; 3]);
    }

    #[test]
    fn world_from_camera_moves_the_view() {
        let cam = camera(100, 100);
        let sq = square(0.1, 0.0);
        // Camera 2 m behind the square (at z = -2), looking along +z.
        let world_from_camera = Isometry3::translation(0.0, 0.0, -2.0);
        let r = render(
            &cam,
            &world_from_camera.inverse(),
            &[&sq],
            &RenderOptions::default(),
        )
        .unwrap();
        let px = covered(&r, 1);
        // Half-size 0.1 at 2 m: 5 px each way from the centre.
        assert_eq!(px.len(), 100);
        assert!((r.depth[r.index(50, 50)] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn nearer_mesh_occludes_farther_regardless_of_order() {
        let cam = camera(100, 100);
        let far = square(0.2, 2.0).with_labels(vec![5; 4]);
        // Vertex labels on one, face labels on the other: both reach the label image.
        let near = square(0.05, 1.0).with_face_labels(vec![9; 2]);
        for (meshes, near_id, far_id) in [(vec![&far, &near], 2, 1), (vec![&near, &far], 1, 2)] {
            let r = render(
                &cam,
                &Isometry3::identity(),
                &meshes,
                &RenderOptions::default(),
            )
            .unwrap();
            // near: u in 45..55 (10x10 = 100 px); far: u in 40..60 (20x20 = 400 px) minus near.
            assert_eq!(covered(&r, near_id).len(), 100);
            assert_eq!(covered(&r, far_id).len(), 300);
            let c = r.index(50, 50);
            assert_eq!(r.instance[c], near_id);
            assert_eq!(r.label[c], 9);
            assert!((r.depth[c] - 1.0).abs() < 1e-6);
            let e = r.index(41, 41);
            assert_eq!(r.instance[e], far_id);
            assert_eq!(r.label[e], 5);
            assert!((r.depth[e] - 2.0).abs() < 1e-6);
        }
    }

    #[test]
    fn shared_edges_have_no_holes_and_no_double_draws() {
        // A fan of thin triangles around a centre that sits exactly on a pixel centre, covering
        // a square whose corners are at non-integer positions: every pixel centre inside must be
        // drawn exactly once.
        let cam = camera(64, 64);
        let z = 1.0;
        let c = [0.0123f32, -0.0071, z];
        let corners = [
            [-0.213f32, -0.187],
            [0.241, -0.199],
            [0.229, 0.204],
            [-0.197, 0.233],
        ];
        let mut positions = vec![c];
        let steps = 37;
        for s in 0..4 {
            let (a, b) = (corners[s], corners[(s + 1) % 4]);
            for k in 0..steps {
                let t = k as f32 / steps as f32;
                positions.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), z]);
            }
        }
        let ring = (positions.len() - 1) as u32;
        let triangles: Vec<[u32; 3]> = (0..ring).map(|k| [0, 1 + (k + 1) % ring, 1 + k]).collect();
        let mesh = TriMesh::new(positions, triangles.clone());
        mesh.validate().unwrap();
        // Count, per pixel, how many single-triangle renders cover it.
        let mut count = vec![0u32; 64 * 64];
        for t in &triangles {
            let single = TriMesh::new(mesh.positions.clone(), vec![*t]);
            let r = render(
                &cam,
                &Isometry3::identity(),
                &[&single],
                &RenderOptions::default(),
            )
            .unwrap();
            for (i, &inst) in r.instance.iter().enumerate() {
                count[i] += inst as u32;
            }
        }
        let whole = render(
            &cam,
            &Isometry3::identity(),
            &[&mesh],
            &RenderOptions::default(),
        )
        .unwrap();
        let mut inside = 0;
        for (i, &n) in count.iter().enumerate() {
            assert!(n <= 1, "pixel {i} drawn {n} times");
            assert_eq!(n, whole.instance[i] as u32, "pixel {i}");
            inside += n;
        }
        // The polygon spans about 44 x 42 px (area ≈ 0.183 m² at fx = 100): a fully covered
        // interior with no holes.
        let expected_area = 0.5
            * (0..4)
                .map(|s| {
                    let (a, b) = (corners[s], corners[(s + 1) % 4]);
                    a[0] * b[1] - b[0] * a[1]
                })
                .sum::<f32>()
            * 100.0
            * 100.0;
        assert!(
            (inside as f32 - expected_area).abs() < 0.05 * expected_area,
            "{inside} vs {expected_area}"
        );
        // No holes: every pixel strictly inside the bounding box shrunk by 2 px of the polygon is
        // covered.
        for v in 32 - 17..32 + 17 {
            for u in 32 - 17..32 + 17 {
                assert_eq!(
                    whole.instance[(v * 64 + u) as usize],
                    1,
                    "hole at ({u}, {v})"
                );
            }
        }
    }

    #[test]
    fn closed_sphere_has_no_holes_and_culling_changes_nothing() {
        let cam = camera(128, 128);
        let sphere = TriMesh::icosphere(0.5, 12).translated([0.0, 0.0, 3.0]);
        let both = render(
            &cam,
            &Isometry3::identity(),
            &[&sphere],
            &RenderOptions::default(),
        )
        .unwrap();
        let culled = render(
            &cam,
            &Isometry3::identity(),
            &[&sphere],
            &RenderOptions {
                cull_back_faces: true,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(both.instance, culled.instance);
        // Silhouette radius: 100·0.5/sqrt(3² - 0.5²) ≈ 16.9 px; all pixels within 16 px are covered.
        let mut n = 0;
        for v in 0..128u32 {
            for u in 0..128u32 {
                let d = ((u as f32 - 64.0).powi(2) + (v as f32 - 64.0).powi(2)).sqrt();
                let i = both.index(u, v);
                if d < 16.0 {
                    assert_eq!(both.instance[i], 1, "hole at ({u}, {v})");
                }
                if d > 17.5 {
                    assert_eq!(both.instance[i], 0);
                }
                n += (both.instance[i] == 1) as u32;
            }
        }
        let expected = std::f32::consts::PI * (100.0 * 0.5 / (9.0f32 - 0.25).sqrt()).powi(2);
        assert!(
            (n as f32 - expected).abs() < 0.03 * expected,
            "{n} vs {expected}"
        );
        // The centre pixel sees the front of the sphere at z ≈ 2.5.
        assert!((both.depth[both.index(64, 64)] - 2.5).abs() < 2e-3);
    }

    #[test]
    fn perspective_correct_depth_on_a_slanted_plane() {
        // A large plane z = 2 + y (tilted), seen from the origin: depth at pixel (u, v) must be
        // exactly the ray-plane intersection, which linear screen-space interpolation misses.
        let cam = camera(100, 100);
        let plane = TriMesh::new(
            vec![
                [-1.0, -1.0, 1.0],
                [1.0, -1.0, 1.0],
                [1.0, 1.0, 3.0],
                [-1.0, 1.0, 3.0],
            ],
            vec![[0, 2, 1], [0, 3, 2]],
        );
        let r = render(
            &cam,
            &Isometry3::identity(),
            &[&plane],
            &RenderOptions::default(),
        )
        .unwrap();
        for (u, v) in [(50u32, 50u32), (50, 20), (50, 80), (30, 70), (70, 35)] {
            // Through the pixel's centre (u + 0.5, v + 0.5): ray direction (x/z, y/z) =
            // ((u + 0.5 - 50)/100, (v + 0.5 - 50)/100); z = 2 + y = 2 + z·dy.
            let dy = (v as f32 + 0.5 - 50.0) / 100.0;
            let expected = 2.0 / (1.0 - dy);
            let got = r.depth[r.index(u, v)];
            assert!(
                (got - expected).abs() < 1e-4,
                "({u}, {v}): {got} vs {expected}"
            );
        }
    }

    #[test]
    fn near_plane_clipping_keeps_the_visible_part() {
        // A triangle from behind the camera to in front of it: only the part beyond `near`
        // shows, with correct depth.
        let cam = camera(100, 100);
        let floor = TriMesh::new(
            vec![
                [-1.0, 0.3, -1.0],
                [1.0, 0.3, -1.0],
                [1.0, 0.3, 5.0],
                [-1.0, 0.3, 5.0],
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let r = render(
            &cam,
            &Isometry3::identity(),
            &[&floor],
            &RenderOptions::default(),
        )
        .unwrap();
        // Floor at y = 0.3: pixel row v (centre v + 0.5) sees it at z = 100·0.3/(v + 0.5 - 50).
        for v in [60u32, 70, 90, 99] {
            let expected = 30.0 / (v as f32 + 0.5 - 50.0);
            let i = r.index(50, v);
            assert_eq!(r.instance[i], 1, "row {v}");
            assert!(
                (r.depth[i] - expected).abs() < 1e-3 * expected,
                "row {v}: {} vs {expected}",
                r.depth[i]
            );
        }
        assert_eq!(r.instance[r.index(50, 40)], 0);
    }

    #[test]
    fn colours_are_interpolated_and_shaded() {
        let cam = camera(100, 100);
        let sq = square(0.2, 1.0).with_colors(vec![[255, 0, 0, 255]; 4]);
        let options = RenderOptions {
            light_in_camera: [0.0, -1.0, -1.0],
            ambient: 0.2,
            ..Default::default()
        };
        let r = render(&cam, &Isometry3::identity(), &[&sq], &options).unwrap();
        // Lambert: 0.2 + 0.8·cos(45°) = 0.766 of 255.
        let expected = (255.0 * (0.2 + 0.8 * std::f32::consts::FRAC_1_SQRT_2)).round() as u8;
        assert_eq!(r.rgb[r.index(50, 50)], [expected, 0, 0]);
    }

    #[test]
    fn bands_give_the_same_images_as_one_thread() {
        let cam = camera(97, 61);
        let a = TriMesh::icosphere(0.3, 8).translated([0.05, 0.0, 1.5]);
        let b = TriMesh::cuboid([-0.4, -0.2, 1.6], [0.1, 0.3, 2.0]);
        let options = RenderOptions::default();
        let one = render_with_threads(&cam, &Isometry3::identity(), &[&a, &b], &options, Some(1))
            .unwrap();
        assert!(one.instance.contains(&1) && one.instance.contains(&2));
        for threads in [2, 3, 7, 61, 200] {
            let many = render_with_threads(
                &cam,
                &Isometry3::identity(),
                &[&a, &b],
                &options,
                Some(threads),
            )
            .unwrap();
            assert_eq!(one, many, "{threads} bands");
        }
    }

    #[test]
    fn back_faces_are_drawn_facing_the_camera_or_culled() {
        let cam = camera(100, 100);
        let mut back = square(0.1, 1.0);
        for t in &mut back.triangles {
            t.swap(1, 2);
        }
        let r = render(
            &cam,
            &Isometry3::identity(),
            &[&back],
            &RenderOptions::default(),
        )
        .unwrap();
        let c = r.index(50, 50);
        assert_eq!(r.instance[c], 1);
        // The outward normal points away (+z); the image shows the side facing the camera.
        assert!((r.normal[c][2] + 1.0).abs() < 1e-5, "{:?}", r.normal[c]);
        let culled = RenderOptions {
            cull_back_faces: true,
            ..Default::default()
        };
        let r = render(&cam, &Isometry3::identity(), &[&back], &culled).unwrap();
        assert!(r.instance.iter().all(|&i| i == 0));
        let r = render(&cam, &Isometry3::identity(), &[&square(0.1, 1.0)], &culled).unwrap();
        assert_eq!(covered(&r, 1).len(), 400);
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut bad = square(0.1, 1.0);
        bad.triangles[1][2] = 9;
        let err = render(
            &camera(10, 10),
            &Isometry3::identity(),
            &[&bad],
            &RenderOptions::default(),
        )
        .unwrap_err();
        assert!(
            matches!(err, RenderError::InvalidMesh { index: 0, .. }),
            "{err}"
        );
        let mut cam = camera(10, 10);
        cam.fx = 0.0;
        let err = render(&cam, &Isometry3::identity(), &[], &RenderOptions::default()).unwrap_err();
        assert!(err.to_string().contains("focal"), "{err}");
    }
}
