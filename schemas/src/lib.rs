//! Every message that crosses a process boundary in Troupe.
//!
//! One type per concept: [`Frame`] (an image and its camera), [`People`] (per person: box, keypoints,
//! masks, body parameters), [`Meshes`] (per person: a triangle mesh in the scene frame), [`Contacts`]
//! (per pair of people: touching probability, region segmentations, 75x75 signature) and [`Scene`]
//! (the final people with their meshes and the camera). [`SceneFile`] is not a message but a file
//! contract: the `scene.json` that the export stage writes and `troupe eval` reads.
//!
//! Each type is a view of borrowed slices: a reader gets it from a received sample without copying
//! (`Frame::decode(header, payload)`), a writer builds it from its own buffers and the runtime copies
//! it into shared memory once ([`Encode`]).
//!
//! Coordinates: pixels have their origin at the top-left corner, x right, y down. The scene frame is
//! the camera frame of the frame's pinhole camera (OpenCV convention: x right, y down, z forward),
//! in metres.
//!
//! ```
//! use troupe_schemas::{Decode, Frame, FrameInfo, PinholeCamera, MessageHeader, encode_to_vec};
//! let pixels = vec![0u8; 4 * 2 * 3];
//! let frame = Frame { info: FrameInfo::rgb8(4, 2, PinholeCamera::from_fov(4, 2, 60.0)), pixels: &pixels, name: "a.png" };
//! let mut header = MessageHeader::default();
//! let payload = encode_to_vec(&frame, &mut header);
//! let back = Frame::decode(&header, payload.as_slice()).unwrap();
//! assert_eq!(back.info.width, 4);
//! ```

pub mod home;
pub mod scene_file;
pub mod tracks_file;
mod wire;

pub use scene_file::SceneFile;
pub use tracks_file::TracksFile;
pub use wire::*;

use bytemuck::{Pod, Zeroable};

/// Number of contact regions on the body (after Fieraru et al.'s 75 regions on SMPL): the size of
/// [`Contacts`]' segmentations and signatures. Defined beside the contact metrics, which this crate
/// builds on, and used from here by every stage.
pub use troupe_geometry::REGION_COUNT;
/// COCO keypoints per person in [`People::keypoints_2d`].
pub const KEYPOINT_2D_COUNT: usize = 17;

/// The camera of frames and people (defined with the rasteriser that draws through it).
pub use troupe_geometry::raster::PinholeCamera;

/// Display colour (RGBA) of the `i`-th person of a frame: one palette for every stage's meshes and
/// logs, so that a person keeps its colour from stage to stage in the viewer.
pub fn person_color(i: usize) -> [u8; 4] {
    const PALETTE: [[u8; 4]; 6] = [
        [230, 97, 60, 255],
        [60, 140, 230, 255],
        [90, 190, 90, 255],
        [220, 180, 50, 255],
        [170, 90, 200, 255],
        [60, 200, 200, 255],
    ];
    PALETTE[i % PALETTE.len()]
}

fn pod_bytes<T: Pod>(s: &[T]) -> &[u8] {
    bytemuck::cast_slice(s)
}

fn expect_len(arrays: &Arrays<'_>, name: &str, got: usize, want: usize) -> Result<(), ReadError> {
    if got == want {
        Ok(())
    } else {
        Err(ReadError::Truncated {
            schema: arrays.header().schema_name(),
            what: format!("array `{name}` has {got} elements, expected {want}"),
        })
    }
}

// ---------------------------------------------------------------------------------------------- Frame

/// Size and camera of a [`Frame`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct FrameInfo {
    pub width: u32,
    pub height: u32,
    /// Always 3: pixels are RGB, 8 bits per channel, row-major, no row padding.
    pub channels: u32,
    /// Bits per channel of the file the frame was decoded from (8 or 16), for information.
    pub source_bit_depth: u32,
    pub camera: PinholeCamera,
    /// Presentation time of the frame within its stream, nanoseconds from the stream's start: a
    /// video's timestamp, or for a sequence of still images the index over the source's
    /// `frame_rate`. (The header's `timestamp_ns` is the wall-clock time it was decoded.)
    pub time_ns: i64,
}

impl FrameInfo {
    pub fn rgb8(width: u32, height: u32, camera: PinholeCamera) -> Self {
        Self {
            width,
            height,
            channels: 3,
            source_bit_depth: 8,
            camera,
            time_ns: 0,
        }
    }
}

/// An image with its camera. `name` says where it came from (a file name), for logs and file names.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub info: FrameInfo,
    pub pixels: &'a [u8],
    pub name: &'a str,
}

pub struct FrameSchema;
impl Schema for FrameSchema {
    const NAME: &'static str = "FRAM";
    const TITLE: &'static str = "Frame";
    const VERSION: u32 = 2;
    const ARRAY_COUNT: usize = 3;
}

impl Encode for Frame<'_> {
    type Schema = FrameSchema;
    fn arrays(&self) -> Vec<&[u8]> {
        vec![
            pod_bytes(core::slice::from_ref(&self.info)),
            self.pixels,
            self.name.as_bytes(),
        ]
    }
}

impl<'a> Decode<'a> for Frame<'a> {
    type Schema = FrameSchema;
    fn decode(header: &'a MessageHeader, payload: &'a [u8]) -> Result<Self, ReadError> {
        let a = Arrays::check::<FrameSchema>(header, payload)?;
        let info = *a.record::<FrameInfo>(0, "info")?;
        if info.channels != 3 {
            return Err(a.malformed(format!("{} channels, expected 3 (RGB)", info.channels)));
        }
        let n = a.count("pixels", &[info.width as usize, info.height as usize, 3])?;
        let pixels = a.slice_exact::<u8>(1, "pixels", n)?;
        let name = a.text(2, "name")?;
        Ok(Self { info, pixels, name })
    }
}

// --------------------------------------------------------------------------------------------- People

/// One person's scalar data in [`People`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, Default)]
pub struct PersonRecord {
    /// Stable within a frame; the same id labels this person's mesh and contacts.
    pub person_id: u32,
    /// Detection confidence in [0, 1].
    pub score: f32,
    /// Box in pixels: x0, y0, x1, y1.
    pub bbox: [f32; 4],
    /// Weak-perspective camera (s, tx, ty) of the paper's eq. 1.
    pub weak_camera: [f32; 3],
    /// Root translation T3D in the scene (camera) frame, metres.
    pub translation: [f32; 3],
    /// Global body rotation, axis-angle (radians), in the camera frame.
    pub global_rotation: [f32; 3],
    /// Body-model shape parameters (Anny's 6 phenotype parameters in [0, 1]).
    pub shape: [f32; 6],
    /// Standing height of the fitted body, metres (0 when not fitted).
    pub height_m: f32,
    pub reserved: [u32; 2],
}

/// Sizes shared by every person of a [`People`] message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct PeopleInfo {
    pub person_count: u32,
    /// 2D keypoints per person (17, COCO order) in `keypoints_2d`.
    pub keypoint_2d_count: u32,
    /// 3D keypoints per person in `keypoints_3d` (33 BlazePose world landmarks, or 0).
    pub keypoint_3d_count: u32,
    /// Body-model bones whose rotations `bone_rotations` holds per person.
    pub bone_count: u32,
    /// Size of each person's `masks` and `part_masks` (the frame's size, or 0 when absent).
    pub mask_width: u32,
    pub mask_height: u32,
    /// Side of each keypoint heatmap (0 when absent).
    pub heatmap_size: u32,
    /// Side of each person's RGB crop (0 when absent).
    pub crop_size: u32,
    pub camera: PinholeCamera,
}

/// Everyone found in one frame. Arrays are per person, back to back, in `persons` order.
#[derive(Debug, Clone, Copy)]
pub struct People<'a> {
    pub info: PeopleInfo,
    pub persons: &'a [PersonRecord],
    /// `person_count x keypoint_2d_count x (x, y, score)`, pixels.
    pub keypoints_2d: &'a [f32],
    /// `person_count x keypoint_3d_count x (x, y, z, score)`, metres, person-centred.
    pub keypoints_3d: &'a [f32],
    /// `person_count x bone_count x 3` axis-angle rotations of the body model's fitted bones.
    pub bone_rotations: &'a [f32],
    /// `person_count x mask_height x mask_width`, 0 or 255.
    pub masks: &'a [u8],
    /// `person_count x mask_height x mask_width`: contact region + 1, 0 for background.
    pub part_masks: &'a [u8],
    /// `person_count x keypoint_2d_count x heatmap_size x heatmap_size`, in [0, 1].
    pub heatmaps: &'a [f32],
    /// `person_count x crop_size x crop_size x 3`, RGB.
    pub crops: &'a [u8],
}

/// Owned buffers of a [`People`] message, filled person by person in `persons` order (every array as
/// its [`People`] field describes). Stages, the oracle and tests build their messages with it.
#[derive(Debug, Clone, PartialEq)]
pub struct PeopleBuf {
    pub info: PeopleInfo,
    pub persons: Vec<PersonRecord>,
    pub keypoints_2d: Vec<f32>,
    pub keypoints_3d: Vec<f32>,
    pub bone_rotations: Vec<f32>,
    pub masks: Vec<u8>,
    pub part_masks: Vec<u8>,
    pub heatmaps: Vec<f32>,
    pub crops: Vec<u8>,
}

/// One person's arrays for [`PeopleBuf::push`].
#[derive(Debug, Clone, Copy)]
pub struct PersonArrays<'a> {
    /// `keypoint_2d_count` of (x, y, score), pixels.
    pub keypoints_2d: &'a [[f32; 3]],
    /// `keypoint_3d_count` of (x, y, z, score).
    pub keypoints_3d: &'a [[f32; 4]],
    /// `bone_count` axis-angle rotations of the body model's fitted bones (the body model's f64;
    /// sent as f32).
    pub bone_rotations: &'a [[f64; 3]],
    pub mask: &'a [u8],
    pub part_mask: &'a [u8],
    pub heatmaps: &'a [f32],
    pub crop: &'a [u8],
}

impl PeopleBuf {
    /// No people yet, with `info`'s sizes and camera.
    pub fn new(info: PeopleInfo) -> Self {
        Self {
            info,
            persons: Vec::new(),
            keypoints_2d: Vec::new(),
            keypoints_3d: Vec::new(),
            bone_rotations: Vec::new(),
            masks: Vec::new(),
            part_masks: Vec::new(),
            heatmaps: Vec::new(),
            crops: Vec::new(),
        }
    }

    /// Appends one person: its record and its arrays, laid out as the [`People`] fields describe
    /// (a message with a wrong size is refused when it is decoded).
    pub fn push(&mut self, record: PersonRecord, arrays: PersonArrays<'_>) {
        self.persons.push(record);
        self.keypoints_2d
            .extend(arrays.keypoints_2d.iter().flatten());
        self.keypoints_3d
            .extend(arrays.keypoints_3d.iter().flatten());
        let bones = arrays.bone_rotations.iter().flatten();
        self.bone_rotations.extend(bones.map(|&v| v as f32));
        self.masks.extend_from_slice(arrays.mask);
        self.part_masks.extend_from_slice(arrays.part_mask);
        self.heatmaps.extend_from_slice(arrays.heatmaps);
        self.crops.extend_from_slice(arrays.crop);
    }

    /// The message; its `person_count` is the number of `persons`.
    pub fn view(&self) -> People<'_> {
        People {
            info: PeopleInfo {
                person_count: self.persons.len() as u32,
                ..self.info
            },
            persons: &self.persons,
            keypoints_2d: &self.keypoints_2d,
            keypoints_3d: &self.keypoints_3d,
            bone_rotations: &self.bone_rotations,
            masks: &self.masks,
            part_masks: &self.part_masks,
            heatmaps: &self.heatmaps,
            crops: &self.crops,
        }
    }
}

pub struct PeopleSchema;
impl Schema for PeopleSchema {
    const NAME: &'static str = "PEOP";
    const TITLE: &'static str = "People";
    const VERSION: u32 = 1;
    const ARRAY_COUNT: usize = 9;
}

impl Encode for People<'_> {
    type Schema = PeopleSchema;
    fn arrays(&self) -> Vec<&[u8]> {
        vec![
            pod_bytes(core::slice::from_ref(&self.info)),
            pod_bytes(self.persons),
            pod_bytes(self.keypoints_2d),
            pod_bytes(self.keypoints_3d),
            pod_bytes(self.bone_rotations),
            self.masks,
            self.part_masks,
            pod_bytes(self.heatmaps),
            self.crops,
        ]
    }
}

impl<'a> Decode<'a> for People<'a> {
    type Schema = PeopleSchema;
    fn decode(header: &'a MessageHeader, payload: &'a [u8]) -> Result<Self, ReadError> {
        let a = Arrays::check::<PeopleSchema>(header, payload)?;
        let info = *a.record::<PeopleInfo>(0, "info")?;
        let n = info.person_count as usize;
        let persons = a.slice_exact::<PersonRecord>(1, "persons", n)?;
        let k2 = info.keypoint_2d_count as usize;
        let k3 = info.keypoint_3d_count as usize;
        let keypoints_2d =
            a.slice_exact::<f32>(2, "keypoints_2d", a.count("keypoints_2d", &[n, k2, 3])?)?;
        let keypoints_3d =
            a.slice_exact::<f32>(3, "keypoints_3d", a.count("keypoints_3d", &[n, k3, 4])?)?;
        let bones = info.bone_count as usize;
        let bone_rotations = a.slice_exact::<f32>(
            4,
            "bone_rotations",
            a.count("bone_rotations", &[n, bones, 3])?,
        )?;
        let (mw, mh) = (info.mask_width as usize, info.mask_height as usize);
        let mask_len = a.count("masks", &[n, mw, mh])?;
        let masks = a.slice::<u8>(5, "masks")?;
        let part_masks = a.slice::<u8>(6, "part_masks")?;
        // masks and part masks are each either absent or complete
        for (name, s) in [("masks", masks), ("part_masks", part_masks)] {
            if !s.is_empty() {
                expect_len(&a, name, s.len(), mask_len)?;
            }
        }
        let hs = info.heatmap_size as usize;
        let heatmaps =
            a.slice_exact::<f32>(7, "heatmaps", a.count("heatmaps", &[n, k2, hs, hs])?)?;
        let cs = info.crop_size as usize;
        let crops = a.slice_exact::<u8>(8, "crops", a.count("crops", &[n, cs, cs, 3])?)?;
        Ok(Self {
            info,
            persons,
            keypoints_2d,
            keypoints_3d,
            bone_rotations,
            masks,
            part_masks,
            heatmaps,
            crops,
        })
    }
}

impl<'a> People<'a> {
    /// Person `i`'s 2D keypoints as (x, y, score).
    pub fn keypoints_2d_of(&self, i: usize) -> &'a [[f32; 3]] {
        let k = self.info.keypoint_2d_count as usize;
        bytemuck::cast_slice(&self.keypoints_2d[i * k * 3..(i + 1) * k * 3])
    }

    /// Person `i`'s fitted bone rotations (axis-angle).
    pub fn bone_rotations_of(&self, i: usize) -> &'a [[f32; 3]] {
        let b = self.info.bone_count as usize;
        bytemuck::cast_slice(&self.bone_rotations[i * b * 3..(i + 1) * b * 3])
    }

    /// Person `i`'s mask, if masks were sent.
    pub fn mask_of(&self, i: usize) -> Option<&'a [u8]> {
        let len = self.info.mask_width as usize * self.info.mask_height as usize;
        (!self.masks.is_empty()).then(|| &self.masks[i * len..(i + 1) * len])
    }
}

// --------------------------------------------------------------------------------------------- Meshes

/// What a mesh in [`Meshes`] shows.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshKind {
    /// The fitted parametric body.
    Body = 0,
    /// The reconstructed clothed surface.
    Clothed = 1,
    /// Anything else (debug geometry).
    Other = 2,
}

/// One mesh's place in the [`Meshes`] arrays.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, Default)]
pub struct MeshRecord {
    pub person_id: u32,
    /// A [`MeshKind`] as `u32`.
    pub kind: u32,
    /// First vertex of this mesh in `positions` (counted in vertices).
    pub vertex_start: u32,
    pub vertex_count: u32,
    /// First triangle of this mesh in `triangles` (counted in triangles).
    pub triangle_start: u32,
    pub triangle_count: u32,
    /// Display colour, RGBA.
    pub color: [u8; 4],
    pub reserved: u32,
}

/// Triangle meshes in the scene frame. Triangle indices are local to their mesh.
#[derive(Debug, Clone, Copy)]
pub struct Meshes<'a> {
    pub meshes: &'a [MeshRecord],
    /// All meshes' vertices, `x, y, z` in metres.
    pub positions: &'a [[f32; 3]],
    /// All meshes' triangles, counter-clockwise seen from outside.
    pub triangles: &'a [[u32; 3]],
    /// Per vertex: contact region id (0..75), or `u16::MAX`; empty when not labelled.
    pub vertex_labels: &'a [u16],
    /// Per vertex RGBA; empty when the record's colour applies to the whole mesh.
    pub vertex_colors: &'a [[u8; 4]],
}

/// One mesh of a [`Meshes`] message.
#[derive(Debug, Clone, Copy)]
pub struct MeshView<'a> {
    pub record: MeshRecord,
    pub positions: &'a [[f32; 3]],
    pub triangles: &'a [[u32; 3]],
    pub vertex_labels: Option<&'a [u16]>,
    pub vertex_colors: Option<&'a [[u8; 4]]>,
}

pub struct MeshesSchema;
impl Schema for MeshesSchema {
    const NAME: &'static str = "MESH";
    const TITLE: &'static str = "Meshes";
    const VERSION: u32 = 1;
    const ARRAY_COUNT: usize = 5;
}

impl Encode for Meshes<'_> {
    type Schema = MeshesSchema;
    fn arrays(&self) -> Vec<&[u8]> {
        vec![
            pod_bytes(self.meshes),
            pod_bytes(self.positions),
            pod_bytes(self.triangles),
            pod_bytes(self.vertex_labels),
            pod_bytes(self.vertex_colors),
        ]
    }
}

impl<'a> Decode<'a> for Meshes<'a> {
    type Schema = MeshesSchema;
    fn decode(header: &'a MessageHeader, payload: &'a [u8]) -> Result<Self, ReadError> {
        let a = Arrays::check::<MeshesSchema>(header, payload)?;
        Self::from_arrays(&a, 0)
    }
}

impl<'a> Meshes<'a> {
    fn from_arrays(a: &Arrays<'a>, first: usize) -> Result<Self, ReadError> {
        let meshes = a.slice::<MeshRecord>(first, "meshes")?;
        let positions = a.slice::<[f32; 3]>(first + 1, "positions")?;
        let triangles = a.slice::<[u32; 3]>(first + 2, "triangles")?;
        let vertex_labels = a.slice::<u16>(first + 3, "vertex_labels")?;
        let vertex_colors = a.slice::<[u8; 4]>(first + 4, "vertex_colors")?;
        for (name, len) in [
            ("vertex_labels", vertex_labels.len()),
            ("vertex_colors", vertex_colors.len()),
        ] {
            if len != 0 {
                expect_len(a, name, len, positions.len())?;
            }
        }
        let out = Self {
            meshes,
            positions,
            triangles,
            vertex_labels,
            vertex_colors,
        };
        for (i, m) in meshes.iter().enumerate() {
            let v_end = m.vertex_start as u64 + m.vertex_count as u64;
            let t_end = m.triangle_start as u64 + m.triangle_count as u64;
            if v_end > positions.len() as u64 || t_end > triangles.len() as u64 {
                return Err(ReadError::Truncated {
                    schema: a.header().schema_name(),
                    what: format!("mesh {i} reaches past the vertex or triangle arrays"),
                });
            }
            let tris = &triangles[m.triangle_start as usize..t_end as usize];
            if let Some(bad) = tris.iter().flatten().find(|&&v| v >= m.vertex_count) {
                return Err(a.malformed(format!(
                    "mesh {i} has a triangle index {bad} >= its {} vertices",
                    m.vertex_count
                )));
            }
        }
        Ok(out)
    }

    pub fn len(&self) -> usize {
        self.meshes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.meshes.is_empty()
    }

    /// Mesh `i` with its slices.
    pub fn mesh(&self, i: usize) -> MeshView<'a> {
        let r = self.meshes[i];
        let v = r.vertex_start as usize..(r.vertex_start + r.vertex_count) as usize;
        let t = r.triangle_start as usize..(r.triangle_start + r.triangle_count) as usize;
        MeshView {
            record: r,
            positions: &self.positions[v.clone()],
            triangles: &self.triangles[t],
            vertex_labels: (!self.vertex_labels.is_empty()).then(|| &self.vertex_labels[v.clone()]),
            vertex_colors: (!self.vertex_colors.is_empty()).then(|| &self.vertex_colors[v]),
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = MeshView<'a>> + '_ {
        (0..self.len()).map(|i| self.mesh(i))
    }

    /// An owned copy, e.g. to log after the received sample is released.
    pub fn to_buf(&self) -> MeshesBuf {
        MeshesBuf {
            meshes: self.meshes.to_vec(),
            positions: self.positions.to_vec(),
            triangles: self.triangles.to_vec(),
            vertex_labels: self.vertex_labels.to_vec(),
            vertex_colors: self.vertex_colors.to_vec(),
        }
    }
}

/// Owned buffers to build a [`Meshes`] message mesh by mesh.
#[derive(Debug, Clone, Default)]
pub struct MeshesBuf {
    pub meshes: Vec<MeshRecord>,
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub vertex_labels: Vec<u16>,
    pub vertex_colors: Vec<[u8; 4]>,
}

impl MeshesBuf {
    /// Appends one mesh. Labels and colours must be given for every mesh or for none.
    #[allow(clippy::too_many_arguments)] // a mesh's seven parts, each named at the call
    pub fn push(
        &mut self,
        person_id: u32,
        kind: MeshKind,
        color: [u8; 4],
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
        vertex_labels: Option<&[u16]>,
        vertex_colors: Option<&[[u8; 4]]>,
    ) {
        self.meshes.push(MeshRecord {
            person_id,
            kind: kind as u32,
            vertex_start: self.positions.len() as u32,
            vertex_count: positions.len() as u32,
            triangle_start: self.triangles.len() as u32,
            triangle_count: triangles.len() as u32,
            color,
            reserved: 0,
        });
        self.positions.extend_from_slice(positions);
        self.triangles.extend_from_slice(triangles);
        if let Some(l) = vertex_labels {
            self.vertex_labels.extend_from_slice(l);
        }
        if let Some(c) = vertex_colors {
            self.vertex_colors.extend_from_slice(c);
        }
    }

    pub fn view(&self) -> Meshes<'_> {
        Meshes {
            meshes: &self.meshes,
            positions: &self.positions,
            triangles: &self.triangles,
            vertex_labels: &self.vertex_labels,
            vertex_colors: &self.vertex_colors,
        }
    }
}

// ------------------------------------------------------------------------------------------- Contacts

/// One pair of people in [`Contacts`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, Default)]
pub struct PairRecord {
    pub person_a: u32,
    pub person_b: u32,
    /// Probability that the two touch at all.
    pub probability: f32,
    pub reserved: u32,
}

/// Estimated contact between pairs of people of one frame.
#[derive(Debug, Clone, Copy)]
pub struct Contacts<'a> {
    pub pairs: &'a [PairRecord],
    /// `pairs x 2 x 75`: per pair, person a's then person b's per-region contact probability.
    pub segmentation: &'a [f32],
    /// `pairs x 75 x 75`: probability that region r of a touches region s of b, row r, column s.
    pub signature: &'a [f32],
}

/// Owned buffers of a [`Contacts`] message, filled pair by pair.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactsBuf {
    pub pairs: Vec<PairRecord>,
    pub segmentation: Vec<f32>,
    pub signature: Vec<f32>,
}

impl ContactsBuf {
    /// Appends one pair: each segmentation holds [`REGION_COUNT`] probabilities, the signature
    /// `REGION_COUNT x REGION_COUNT` (row: a region of `pair.person_a`).
    pub fn push(
        &mut self,
        pair: PairRecord,
        segmentation_a: &[f32],
        segmentation_b: &[f32],
        signature: &[f32],
    ) {
        self.pairs.push(pair);
        self.segmentation.extend_from_slice(segmentation_a);
        self.segmentation.extend_from_slice(segmentation_b);
        self.signature.extend_from_slice(signature);
    }

    pub fn view(&self) -> Contacts<'_> {
        Contacts {
            pairs: &self.pairs,
            segmentation: &self.segmentation,
            signature: &self.signature,
        }
    }
}

pub struct ContactsSchema;
impl Schema for ContactsSchema {
    const NAME: &'static str = "CONT";
    const TITLE: &'static str = "Contacts";
    const VERSION: u32 = 1;
    const ARRAY_COUNT: usize = 3;
}

impl Encode for Contacts<'_> {
    type Schema = ContactsSchema;
    fn arrays(&self) -> Vec<&[u8]> {
        vec![
            pod_bytes(self.pairs),
            pod_bytes(self.segmentation),
            pod_bytes(self.signature),
        ]
    }
}

impl<'a> Decode<'a> for Contacts<'a> {
    type Schema = ContactsSchema;
    fn decode(header: &'a MessageHeader, payload: &'a [u8]) -> Result<Self, ReadError> {
        let a = Arrays::check::<ContactsSchema>(header, payload)?;
        let pairs = a.slice::<PairRecord>(0, "pairs")?;
        let p = pairs.len();
        let segmentation = a.slice_exact::<f32>(1, "segmentation", p * 2 * REGION_COUNT)?;
        let signature = a.slice_exact::<f32>(2, "signature", p * REGION_COUNT * REGION_COUNT)?;
        Ok(Self {
            pairs,
            segmentation,
            signature,
        })
    }
}

impl<'a> Contacts<'a> {
    /// Pair `i`'s 75x75 signature, row-major.
    pub fn signature_of(&self, i: usize) -> &'a [f32] {
        let n = REGION_COUNT * REGION_COUNT;
        &self.signature[i * n..(i + 1) * n]
    }
}

// ---------------------------------------------------------------------------------------------- Scene

/// The camera and the number of people of a [`Scene`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct SceneInfo {
    pub camera: PinholeCamera,
    pub bone_count: u32,
    pub reserved: u32,
}

/// The final reconstruction of one frame: everyone's body parameters and meshes in one scene frame.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    pub info: SceneInfo,
    pub persons: &'a [PersonRecord],
    /// `persons x bone_count x 3` axis-angle.
    pub bone_rotations: &'a [f32],
    pub meshes: Meshes<'a>,
}

pub struct SceneSchema;
impl Schema for SceneSchema {
    const NAME: &'static str = "SCEN";
    const TITLE: &'static str = "Scene";
    const VERSION: u32 = 1;
    const ARRAY_COUNT: usize = 8;
}

impl Encode for Scene<'_> {
    type Schema = SceneSchema;
    fn arrays(&self) -> Vec<&[u8]> {
        let mut v = vec![
            pod_bytes(core::slice::from_ref(&self.info)),
            pod_bytes(self.persons),
            pod_bytes(self.bone_rotations),
        ];
        v.extend(self.meshes.arrays());
        v
    }
}

impl<'a> Decode<'a> for Scene<'a> {
    type Schema = SceneSchema;
    fn decode(header: &'a MessageHeader, payload: &'a [u8]) -> Result<Self, ReadError> {
        let a = Arrays::check::<SceneSchema>(header, payload)?;
        let info = *a.record::<SceneInfo>(0, "info")?;
        let persons = a.slice::<PersonRecord>(1, "persons")?;
        let bones = info.bone_count as usize;
        let bone_rotations = a.slice_exact::<f32>(
            2,
            "bone_rotations",
            a.count("bone_rotations", &[persons.len(), bones, 3])?,
        )?;
        let meshes = Meshes::from_arrays(&a, 3)?;
        Ok(Self {
            info,
            persons,
            bone_rotations,
            meshes,
        })
    }
}

/// Name and title of every schema, for `--describe` and graph checking.
const SCHEMAS: [(&str, &str); 5] = [
    (FrameSchema::NAME, FrameSchema::TITLE),
    (PeopleSchema::NAME, PeopleSchema::TITLE),
    (MeshesSchema::NAME, MeshesSchema::TITLE),
    (ContactsSchema::NAME, ContactsSchema::TITLE),
    (SceneSchema::NAME, SceneSchema::TITLE),
];

/// Names of every schema: `"FRAM"`, `"PEOP"`, ...
pub const SCHEMA_NAMES: [&str; 5] = [
    SCHEMAS[0].0,
    SCHEMAS[1].0,
    SCHEMAS[2].0,
    SCHEMAS[3].0,
    SCHEMAS[4].0,
];

/// Readable name of a schema for messages: `"FRAM"` -> `"Frame"`.
pub fn schema_title(name: &str) -> &'static str {
    SCHEMAS
        .iter()
        .find(|(n, _)| *n == name)
        .map_or("unknown", |(_, title)| title)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_payload() -> (MessageHeader, AlignedBuf) {
        let pixels: Vec<u8> = (0..5 * 3 * 3).map(|i| i as u8).collect();
        let f = Frame {
            info: FrameInfo::rgb8(5, 3, PinholeCamera::from_fov(5, 3, 60.0)),
            pixels: &pixels,
            name: "x.png",
        };
        let mut h = MessageHeader {
            frame_index: 7,
            ..Default::default()
        };
        let buf = encode_to_vec(&f, &mut h);
        (h, buf)
    }

    #[test]
    fn frame_round_trips() {
        let (h, buf) = frame_payload();
        let f = Frame::decode(&h, buf.as_slice()).unwrap();
        assert_eq!(f.info.width, 5);
        assert_eq!(f.pixels[44], 44);
        assert_eq!(f.name, "x.png");
    }

    #[test]
    fn wrong_schema_version_and_truncation_are_named() {
        let (h, buf) = frame_payload();
        let e = People::decode(&h, buf.as_slice()).unwrap_err();
        assert!(matches!(e, ReadError::WrongSchema { .. }), "{e}");
        assert!(e.to_string().contains("expected a PEOP message, got FRAM"));

        let mut h2 = h;
        h2.schema_version = 9;
        let e = Frame::decode(&h2, buf.as_slice()).unwrap_err();
        let want = format!("expected version {}, got 9", FrameSchema::VERSION);
        assert!(e.to_string().contains(&want), "{e}");

        let short = &buf.as_slice()[..buf.as_slice().len() - 10];
        let e = Frame::decode(&h, short).unwrap_err();
        assert!(matches!(e, ReadError::Truncated { .. }), "{e}");
    }

    #[test]
    fn meshes_reject_out_of_range_indices() {
        let mut m = MeshesBuf::default();
        m.push(
            1,
            MeshKind::Body,
            [255; 4],
            &[[0.0; 3]; 3],
            &[[0, 1, 3]],
            None,
            None,
        );
        let mut h = MessageHeader::default();
        let buf = encode_to_vec(&m.view(), &mut h);
        let e = Meshes::decode(&h, buf.as_slice()).unwrap_err();
        assert!(e.to_string().contains("triangle index 3"), "{e}");
    }

    #[test]
    fn fov_gives_focal_length() {
        let c = PinholeCamera::from_fov(640, 480, 60.0);
        assert!((c.fx - 320.0 / (30f32).to_radians().tan()).abs() < 1e-3);
        assert_eq!(c.cx, 320.0);
    }
}
