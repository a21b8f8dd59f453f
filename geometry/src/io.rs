//! Mesh files: Wavefront OBJ, binary little-endian PLY and binary glTF 2.0 (GLB).
//!
//! Every writer validates the mesh first, then writes to a temporary file next to the target,
//! named `.<file name>.tmp-<pid>`, and renames it over the target only once everything is
//! written and synced. An error (or a crash) therefore never leaves a half-written file under
//! the final name; on error the temporary file is removed.
//!
//! Positions are written as given, in metres, without any change of axes. glTF viewers expect
//! y up; for vertices in the OpenCV camera frame (y down, z forward) map them with
//! [`gltf_from_opencv`] first if the file is meant to be looked at.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use gltf_json as json;
use json::validation::{Checked, USize64};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::mesh::{MeshError, TriMesh};

/// Why a mesh file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The mesh failed [`TriMesh::validate`]; nothing was written.
    #[error("not writing {path}: mesh {name:?} is invalid: {source}")]
    InvalidMesh {
        /// The file that was to be written.
        path: PathBuf,
        /// Name of the mesh (`"mesh"` for single-mesh writers).
        name: String,
        /// What is wrong with it.
        #[source]
        source: MeshError,
    },
    /// The file system refused (missing folder, no permission, disk full, ...).
    #[error("could not write {path}: {source} (check that the folder exists and is writable)")]
    Io {
        /// The file being written (the final name, not the temporary one).
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The data cannot be represented in this format.
    #[error("could not encode {path}: {message}")]
    Encode {
        /// The file that was to be written.
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
}

/// The temporary name used while writing `path`: `.<file name>.tmp-<pid>` in the same folder.
pub fn temporary_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".to_owned());
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Runs `write` on a buffered temporary file next to `path` and renames it to `path` when it
/// succeeds; removes the temporary file when anything fails.
pub(crate) fn write_atomically<F>(path: &Path, write: F) -> Result<(), WriteError>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<(), WriteError>,
{
    let tmp = temporary_path(path);
    let io_err = |source| WriteError::Io {
        path: path.to_path_buf(),
        source,
    };
    let result = (|| {
        let file = File::create(&tmp).map_err(io_err)?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| io_err(e.into_error()))?;
        file.sync_all().map_err(io_err)?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(io_err)
    })();
    if result.is_err() {
        // Best effort: the temporary file may not even exist.
        std::fs::remove_file(&tmp).ok();
    }
    result
}

/// Writes `bytes` to `path` atomically (temporary file, sync, rename), like the mesh writers.
pub fn write_bytes_atomically(path: impl AsRef<Path>, bytes: &[u8]) -> Result<(), WriteError> {
    let path = path.as_ref();
    write_atomically(path, |w| w.write_all(bytes).map_err(io_error(path)))
}

fn check(path: &Path, name: &str, mesh: &TriMesh) -> Result<(), WriteError> {
    mesh.validate().map_err(|source| WriteError::InvalidMesh {
        path: path.to_path_buf(),
        name: name.to_owned(),
        source,
    })
}

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> WriteError + '_ {
    move |source| WriteError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes a Wavefront OBJ file: `v x y z` lines (with `r g b` in 0..1 appended when the mesh
/// has colours, the common MeshLab extension), then 1-based `f a b c` lines. Labels and alpha
/// are not stored.
pub fn write_obj(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), WriteError> {
    let path = path.as_ref();
    check(path, "mesh", mesh)?;
    write_atomically(path, |w| {
        let e = io_error(path);
        writeln!(w, "# written by troupe-geometry").map_err(&e)?;
        for (i, p) in mesh.positions.iter().enumerate() {
            match &mesh.colors {
                Some(c) => {
                    let c = c[i];
                    writeln!(
                        w,
                        "v {} {} {} {} {} {}",
                        p[0],
                        p[1],
                        p[2],
                        c[0] as f32 / 255.0,
                        c[1] as f32 / 255.0,
                        c[2] as f32 / 255.0
                    )
                }
                None => writeln!(w, "v {} {} {}", p[0], p[1], p[2]),
            }
            .map_err(&e)?;
        }
        for t in &mesh.triangles {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).map_err(&e)?;
        }
        Ok(())
    })
}

/// Writes a binary little-endian PLY file ([`ply_bytes`]) atomically.
pub fn write_ply(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), WriteError> {
    let path = path.as_ref();
    check(path, "mesh", mesh)?;
    let bytes = ply_bytes(mesh).map_err(|message| WriteError::Encode {
        path: path.to_path_buf(),
        message,
    })?;
    write_bytes_atomically(path, &bytes)
}

/// A binary little-endian PLY file of a valid mesh: vertex `x y z` floats, `red green blue alpha`
/// uchars when the mesh has colours, a `label` ushort when it has labels, and faces as
/// `list uchar int vertex_indices` (plus a `label` ushort when it has face labels). Err: more
/// vertices than PLY int indices hold.
pub fn ply_bytes(mesh: &TriMesh) -> Result<Vec<u8>, String> {
    if mesh.positions.len() > i32::MAX as usize {
        return Err(format!(
            "{} vertices do not fit PLY int indices",
            mesh.positions.len()
        ));
    }
    let mut header =
        String::from("ply\nformat binary_little_endian 1.0\ncomment written by troupe-geometry\n");
    header += &format!("element vertex {}\n", mesh.positions.len());
    header += "property float x\nproperty float y\nproperty float z\n";
    if mesh.colors.is_some() {
        header +=
            "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n";
    }
    if mesh.labels.is_some() {
        header += "property ushort label\n";
    }
    header += &format!("element face {}\n", mesh.triangles.len());
    header += "property list uchar int vertex_indices\n";
    if mesh.face_labels.is_some() {
        header += "property ushort label\n";
    }
    header += "end_header\n";
    let mut b =
        Vec::with_capacity(header.len() + mesh.positions.len() * 18 + mesh.triangles.len() * 15);
    b.extend_from_slice(header.as_bytes());
    for i in 0..mesh.positions.len() {
        for c in mesh.positions[i] {
            b.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(colors) = &mesh.colors {
            b.extend_from_slice(&colors[i]);
        }
        if let Some(labels) = &mesh.labels {
            b.extend_from_slice(&labels[i].to_le_bytes());
        }
    }
    for (i, t) in mesh.triangles.iter().enumerate() {
        b.push(3u8);
        for &v in t {
            // In range: checked against the vertex count above.
            b.extend_from_slice(&(v as i32).to_le_bytes());
        }
        if let Some(labels) = &mesh.face_labels {
            b.extend_from_slice(&labels[i].to_le_bytes());
        }
    }
    Ok(b)
}

/// Why a mesh file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("could not read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a PLY file this reader understands, or it is truncated or inconsistent.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong (and what the reader expects).
        message: String,
    },
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Reads one little-endian value (the caller checked the length).
    fn read(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Self::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Self::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F64 => f64::from_le_bytes(b[..8].try_into().unwrap_or([0; 8])),
        }
    }
}

/// One property of a PLY element: a scalar, or a list (count type, item type).
#[derive(Debug, Clone)]
struct PlyProperty {
    name: String,
    scalar: PlyType,
    list_count: Option<PlyType>,
}

#[derive(Debug, Clone)]
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<PlyProperty>,
}

/// Reads a PLY mesh: binary little-endian or ASCII, any scalar types. Vertex `x y z` are required;
/// `red green blue [alpha]` become colours (alpha 255 when absent), a vertex `label` becomes
/// [`TriMesh::labels`], faces come from `vertex_indices` (or `vertex_index`) lists (polygons
/// are fanned into triangles) and a face `label` becomes [`TriMesh::face_labels`]. Other
/// elements and properties are skipped. The mesh is validated before it is returned. Reads what
/// [`write_ply`] and `troupe synth` write.
pub fn read_ply(path: impl AsRef<Path>) -> Result<TriMesh, ReadError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_ply(&bytes).map_err(|message| ReadError::Format {
        path: path.to_path_buf(),
        message,
    })
}

fn parse_ply(bytes: &[u8]) -> Result<TriMesh, String> {
    const END: &[u8] = b"end_header";
    let end = bytes
        .windows(END.len())
        .position(|w| w == END)
        .ok_or("no end_header line: not a PLY file")?;
    let mut body = end + END.len();
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) != Some(&b'\n') {
        return Err("end_header is not followed by a new line".into());
    }
    body += 1;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "the header is not text")?;
    let mut lines = header.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err("the file does not start with \"ply\"".into());
    }
    let mut ascii = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                ascii = Some(match *f {
                    "ascii" => true,
                    "binary_little_endian" => false,
                    _ => {
                        return Err(format!(
                            "format {f} is not supported (binary_little_endian or ascii)"
                        ))
                    }
                })
            }
            ["element", name, count] => elements.push(PlyElement {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| format!("element {name}: bad count {count:?}"))?,
                properties: Vec::new(),
            }),
            ["property", "list", c, t, name] => {
                let e = elements.last_mut().ok_or("a property before any element")?;
                e.properties.push(PlyProperty {
                    name: name.to_string(),
                    scalar: PlyType::parse(t).ok_or(format!("unknown type {t:?}"))?,
                    list_count: Some(PlyType::parse(c).ok_or(format!("unknown type {c:?}"))?),
                });
            }
            ["property", t, name] => {
                let e = elements.last_mut().ok_or("a property before any element")?;
                e.properties.push(PlyProperty {
                    name: name.to_string(),
                    scalar: PlyType::parse(t).ok_or(format!("unknown type {t:?}"))?,
                    list_count: None,
                });
            }
            _ => return Err(format!("unexpected header line {line:?}")),
        }
    }
    let ascii = ascii.ok_or("no format line in the header")?;
    let data = &bytes[body..];
    let mut reader = PlyValues {
        data,
        at: 0,
        ascii,
        tokens: if ascii {
            std::str::from_utf8(data)
                .map_err(|_| "ASCII body is not text")?
                .split_ascii_whitespace()
                .collect()
        } else {
            Vec::new()
        },
    };
    let mut positions = Vec::new();
    let mut colors: Vec<[u8; 4]> = Vec::new();
    let mut labels = Vec::new();
    let mut triangles = Vec::new();
    let mut face_labels = Vec::new();
    let (mut has_color, mut has_label, mut has_face_label) = (false, false, false);
    for e in &elements {
        let index = |n: &str| e.properties.iter().position(|p| p.name == n);
        match e.name.as_str() {
            "vertex" => {
                let xyz = [index("x"), index("y"), index("z")];
                let [Some(x), Some(y), Some(z)] = xyz else {
                    return Err("vertex element without x, y and z".into());
                };
                let rgba = [index("red"), index("green"), index("blue"), index("alpha")];
                has_color = rgba[..3].iter().all(Option::is_some);
                let label = index("label");
                has_label = label.is_some();
                positions.reserve(e.count);
                let mut values = vec![0.0; e.properties.len()];
                for v in 0..e.count {
                    for (k, p) in e.properties.iter().enumerate() {
                        if p.list_count.is_some() {
                            reader
                                .skip_list(p)
                                .map_err(|m| format!("vertex {v}: {m}"))?;
                        } else {
                            values[k] = reader
                                .value(p.scalar)
                                .map_err(|m| format!("vertex {v}: {m}"))?;
                        }
                    }
                    positions.push([values[x] as f32, values[y] as f32, values[z] as f32]);
                    if has_color {
                        let c =
                            |i: Option<usize>| i.map_or(255, |i| values[i].clamp(0.0, 255.0) as u8);
                        colors.push([c(rgba[0]), c(rgba[1]), c(rgba[2]), c(rgba[3])]);
                    }
                    if let Some(l) = label {
                        labels.push(values[l] as u16);
                    }
                }
            }
            "face" => {
                let list = index("vertex_indices")
                    .or_else(|| index("vertex_index"))
                    .ok_or("face element without a vertex_indices list")?;
                let label = index("label");
                has_face_label = label.is_some();
                triangles.reserve(e.count);
                let mut polygon = Vec::new();
                for f in 0..e.count {
                    let mut face_label = 0;
                    let first = triangles.len();
                    for (k, p) in e.properties.iter().enumerate() {
                        if k == list {
                            let count = p.list_count.ok_or("vertex_indices is not a list")?;
                            let n =
                                reader.value(count).map_err(|m| format!("face {f}: {m}"))? as usize;
                            polygon.clear();
                            for _ in 0..n {
                                let i = reader
                                    .value(p.scalar)
                                    .map_err(|m| format!("face {f}: {m}"))?;
                                if i < 0.0 {
                                    return Err(format!("face {f}: negative vertex index"));
                                }
                                polygon.push(i as u32);
                            }
                            if n < 3 {
                                return Err(format!("face {f} has {n} vertices"));
                            }
                            for j in 1..n - 1 {
                                triangles.push([polygon[0], polygon[j], polygon[j + 1]]);
                            }
                        } else if p.list_count.is_some() {
                            reader.skip_list(p).map_err(|m| format!("face {f}: {m}"))?;
                        } else {
                            let value = reader
                                .value(p.scalar)
                                .map_err(|m| format!("face {f}: {m}"))?;
                            if Some(k) == label {
                                face_label = value as u16;
                            }
                        }
                    }
                    if has_face_label {
                        face_labels
                            .extend(std::iter::repeat_n(face_label, triangles.len() - first));
                    }
                }
            }
            _ => {
                for i in 0..e.count {
                    for p in &e.properties {
                        if p.list_count.is_some() {
                            reader.skip_list(p)
                        } else {
                            reader.value(p.scalar).map(|_| ())
                        }
                        .map_err(|m| format!("{} {i}: {m}", e.name))?;
                    }
                }
            }
        }
    }
    if positions.is_empty() && !elements.iter().any(|e| e.name == "vertex") {
        return Err("no vertex element".into());
    }
    let mut mesh = TriMesh::new(positions, triangles);
    if has_color {
        mesh.colors = Some(colors);
    }
    if has_label {
        mesh.labels = Some(labels);
    }
    if has_face_label {
        mesh.face_labels = Some(face_labels);
    }
    mesh.validate()
        .map_err(|e| format!("the mesh is invalid: {e}"))?;
    Ok(mesh)
}

/// Reads values from a PLY body, binary little-endian or ASCII.
struct PlyValues<'a> {
    data: &'a [u8],
    at: usize,
    ascii: bool,
    tokens: Vec<&'a str>,
}

impl PlyValues<'_> {
    fn value(&mut self, t: PlyType) -> Result<f64, String> {
        if self.ascii {
            let token = self.tokens.get(self.at).ok_or("the file ends early")?;
            self.at += 1;
            return token
                .parse::<f64>()
                .map_err(|_| format!("{token:?} is not a number"));
        }
        let n = t.size();
        let b = self
            .data
            .get(self.at..self.at + n)
            .ok_or("the file ends early (truncated?)")?;
        self.at += n;
        Ok(t.read(b))
    }

    fn skip_list(&mut self, p: &PlyProperty) -> Result<(), String> {
        let count = p.list_count.ok_or("not a list")?;
        let n = self.value(count)? as usize;
        for _ in 0..n {
            self.value(p.scalar)?;
        }
        Ok(())
    }
}

/// Writes a binary glTF 2.0 file holding one mesh (named `"mesh"`) with POSITION, NORMAL
/// (area-weighted vertex normals) and, when present, COLOR_0 (normalised RGBA8).
pub fn write_glb(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), WriteError> {
    write_scene_glb(path, &[("mesh", mesh)])
}

/// Writes a binary glTF 2.0 file with several named meshes (e.g. one per person), one node per
/// mesh carrying the same name and no transform, all in one scene: every mesh stays in the
/// common coordinate frame its positions are given in. A mesh without vertices or triangles
/// becomes a named node without a mesh (glTF does not allow empty buffers).
pub fn write_scene_glb(
    path: impl AsRef<Path>,
    meshes: &[(&str, &TriMesh)],
) -> Result<(), WriteError> {
    let path = path.as_ref();
    for (name, mesh) in meshes {
        check(path, name, mesh)?;
    }
    let glb = encode_glb(meshes).map_err(|message| WriteError::Encode {
        path: path.to_path_buf(),
        message,
    })?;
    write_atomically(path, |w| w.write_all(&glb).map_err(io_error(path)))
}

/// The rigid transform that maps OpenCV camera axes (x right, y down, z forward) onto glTF's
/// (x right, y up, z towards the viewer): a half turn about x.
pub fn gltf_from_opencv() -> Isometry3<f32> {
    Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI),
    )
}

fn push_view(
    root: &mut json::Root,
    bin: &mut Vec<u8>,
    bytes: &[u8],
    target: json::buffer::Target,
) -> json::Index<json::buffer::View> {
    // Every attribute here is a multiple of 4 bytes, so views stay 4-byte aligned.
    let offset = bin.len();
    bin.extend_from_slice(bytes);
    root.push(json::buffer::View {
        buffer: json::Index::new(0),
        byte_length: USize64::from(bytes.len()),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        name: None,
        target: Some(Checked::Valid(target)),
        extensions: Default::default(),
        extras: Default::default(),
    })
}

#[allow(clippy::too_many_arguments)]
fn push_accessor(
    root: &mut json::Root,
    view: json::Index<json::buffer::View>,
    count: usize,
    component: json::accessor::ComponentType,
    type_: json::accessor::Type,
    normalized: bool,
    min: Option<serde_json::Value>,
    max: Option<serde_json::Value>,
) -> json::Index<json::Accessor> {
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(count),
        component_type: Checked::Valid(json::accessor::GenericComponentType(component)),
        extensions: Default::default(),
        extras: Default::default(),
        type_: Checked::Valid(type_),
        min,
        max,
        name: None,
        normalized,
        sparse: None,
    })
}

fn encode_glb(meshes: &[(&str, &TriMesh)]) -> Result<Vec<u8>, String> {
    use json::accessor::{ComponentType, Type};
    use json::buffer::Target;
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some("troupe-geometry".to_owned()),
            version: "2.0".to_owned(),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut bin: Vec<u8> = Vec::new();
    let mut nodes = Vec::with_capacity(meshes.len());
    for (name, mesh) in meshes {
        let n = mesh.positions.len();
        if n == 0 || mesh.triangles.is_empty() {
            // glTF forbids empty accessors and buffers: an empty mesh is a named node only.
            nodes.push(root.push(json::Node {
                name: Some((*name).to_owned()),
                ..Default::default()
            }));
            continue;
        }
        let mut attributes = std::collections::BTreeMap::new();
        let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        let view = push_view(
            &mut root,
            &mut bin,
            bytemuck::cast_slice(&mesh.positions),
            Target::ArrayBuffer,
        );
        let acc = push_accessor(
            &mut root,
            view,
            n,
            ComponentType::F32,
            Type::Vec3,
            false,
            Some(serde_json::json!(lo)),
            Some(serde_json::json!(hi)),
        );
        attributes.insert(Checked::Valid(json::mesh::Semantic::Positions), acc);
        let normals = mesh.vertex_normals();
        let view = push_view(
            &mut root,
            &mut bin,
            bytemuck::cast_slice(&normals),
            Target::ArrayBuffer,
        );
        let acc = push_accessor(
            &mut root,
            view,
            n,
            ComponentType::F32,
            Type::Vec3,
            false,
            None,
            None,
        );
        attributes.insert(Checked::Valid(json::mesh::Semantic::Normals), acc);
        if let Some(colors) = &mesh.colors {
            let view = push_view(
                &mut root,
                &mut bin,
                bytemuck::cast_slice(colors),
                Target::ArrayBuffer,
            );
            let acc = push_accessor(
                &mut root,
                view,
                n,
                ComponentType::U8,
                Type::Vec4,
                true,
                None,
                None,
            );
            attributes.insert(Checked::Valid(json::mesh::Semantic::Colors(0)), acc);
        }
        let view = push_view(
            &mut root,
            &mut bin,
            bytemuck::cast_slice(&mesh.triangles),
            Target::ElementArrayBuffer,
        );
        let indices = push_accessor(
            &mut root,
            view,
            mesh.triangles.len() * 3,
            ComponentType::U32,
            Type::Scalar,
            false,
            None,
            None,
        );
        let mesh_index = root.push(json::Mesh {
            extensions: Default::default(),
            extras: Default::default(),
            name: Some((*name).to_owned()),
            primitives: vec![json::mesh::Primitive {
                attributes,
                extensions: Default::default(),
                extras: Default::default(),
                indices: Some(indices),
                material: None,
                mode: Checked::Valid(json::mesh::Mode::Triangles),
                targets: None,
            }],
            weights: None,
        });
        nodes.push(root.push(json::Node {
            mesh: Some(mesh_index),
            name: Some((*name).to_owned()),
            ..Default::default()
        }));
    }
    if !bin.is_empty() {
        root.push(json::Buffer {
            byte_length: USize64::from(bin.len()),
            name: None,
            uri: None,
            extensions: Default::default(),
            extras: Default::default(),
        });
    }
    let scene = root.push(json::Scene {
        extensions: Default::default(),
        extras: Default::default(),
        name: Some("troupe".to_owned()),
        nodes,
    });
    root.scene = Some(scene);

    let mut json_bytes = root.to_vec().map_err(|e| format!("glTF JSON: {e}"))?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let bin_chunk = if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total = 12 + 8 + json_bytes.len() + bin_chunk;
    let total =
        u32::try_from(total).map_err(|_| format!("{total} bytes exceed the 4 GiB GLB limit"))?;
    let mut out = Vec::with_capacity(total as usize);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn colored_sphere() -> TriMesh {
        let m = TriMesh::icosphere(0.5, 4).translated([0.1, -0.2, 2.0]);
        let colors = (0..m.positions.len())
            .map(|i| [(i % 256) as u8, (i * 7 % 256) as u8, 200, 255])
            .collect();
        let labels = (0..m.positions.len()).map(|i| (i % 75) as u16).collect();
        let face_labels = (0..m.triangles.len()).map(|i| (i % 75) as u16).collect();
        m.with_colors(colors)
            .with_labels(labels)
            .with_face_labels(face_labels)
    }

    fn no_temporary_files(dir: &Path) -> bool {
        std::fs::read_dir(dir)
            .unwrap()
            .all(|e| !e.unwrap().file_name().to_string_lossy().contains(".tmp-"))
    }

    #[test]
    fn obj_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.obj");
        let mesh = colored_sphere();
        write_obj(&path, &mesh).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let mut positions = Vec::new();
        let mut colors = Vec::new();
        let mut faces = Vec::new();
        for line in text.lines() {
            let mut it = line.split_whitespace();
            match it.next() {
                Some("v") => {
                    let v: Vec<f32> = it.map(|s| s.parse().unwrap()).collect();
                    assert_eq!(v.len(), 6);
                    positions.push([v[0], v[1], v[2]]);
                    colors.push([v[3], v[4], v[5]]);
                }
                Some("f") => {
                    let f: Vec<u32> = it.map(|s| s.parse::<u32>().unwrap() - 1).collect();
                    faces.push([f[0], f[1], f[2]]);
                }
                _ => {}
            }
        }
        assert_eq!(positions, mesh.positions);
        assert_eq!(faces, mesh.triangles);
        let c0 = mesh.colors.as_ref().unwrap()[5];
        assert!((colors[5][1] - c0[1] as f32 / 255.0).abs() < 1e-6);
        assert!(no_temporary_files(dir.path()));
    }

    #[test]
    fn ply_round_trip() {
        use ply_rs_bw::parser::Parser;
        use ply_rs_bw::ply::{DefaultElement, Property};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.ply");
        let mesh = colored_sphere();
        write_ply(&path, &mesh).unwrap();
        let mut f = std::io::BufReader::new(File::open(&path).unwrap());
        let ply = Parser::<DefaultElement>::new().read_ply(&mut f).unwrap();
        let verts = &ply.payload["vertex"];
        let faces = &ply.payload["face"];
        assert_eq!(verts.len(), mesh.positions.len());
        assert_eq!(faces.len(), mesh.triangles.len());
        let float = |p: &Property| match p {
            Property::Float(x) => *x,
            other => panic!("expected float, got {other:?}"),
        };
        for (v, p) in verts.iter().zip(&mesh.positions) {
            assert_eq!([float(&v["x"]), float(&v["y"]), float(&v["z"])], *p);
        }
        let v7 = &verts[7];
        assert!(
            matches!(v7["red"], Property::UChar(r) if r == mesh.colors.as_ref().unwrap()[7][0])
        );
        assert!(matches!(v7["label"], Property::UShort(l) if l == 7));
        assert!(matches!(faces[9]["label"], Property::UShort(9)));
        for (f, t) in faces.iter().zip(&mesh.triangles) {
            match &f["vertex_indices"] {
                Property::ListInt(ix) => {
                    assert_eq!(ix.iter().map(|&i| i as u32).collect::<Vec<_>>(), t.to_vec())
                }
                other => panic!("expected int list, got {other:?}"),
            }
        }
        assert!(no_temporary_files(dir.path()));
    }

    #[test]
    fn glb_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.glb");
        let mesh = colored_sphere();
        write_glb(&path, &mesh).unwrap();
        let (doc, buffers, _) = gltf::import(&path).unwrap();
        let meshes: Vec<_> = doc.meshes().collect();
        assert_eq!(meshes.len(), 1);
        let prim = meshes[0].primitives().next().unwrap();
        let reader = prim.reader(|b| Some(&buffers[b.index()]));
        let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
        assert_eq!(positions, mesh.positions);
        let normals: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
        assert_eq!(normals.len(), mesh.positions.len());
        let colors: Vec<[u8; 4]> = reader.read_colors(0).unwrap().into_rgba_u8().collect();
        assert_eq!(&colors, mesh.colors.as_ref().unwrap());
        let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
        assert_eq!(
            indices,
            mesh.triangles.iter().flatten().copied().collect::<Vec<_>>()
        );
        assert!(no_temporary_files(dir.path()));
    }

    #[test]
    fn scene_glb_has_one_named_node_per_mesh() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.glb");
        let a = TriMesh::icosphere(0.3, 2);
        let b = TriMesh::cuboid([1.0, 0.0, 2.0], [1.5, 1.8, 2.4]);
        write_scene_glb(&path, &[("person_0", &a), ("person_1", &b)]).unwrap();
        let empty_path = dir.path().join("empty.glb");
        write_scene_glb(
            &empty_path,
            &[("nobody", &TriMesh::default()), ("person_1", &b)],
        )
        .unwrap();
        let (doc, _, _) = gltf::import(&empty_path).unwrap();
        let names: Vec<_> = doc
            .nodes()
            .map(|n| (n.name().map(str::to_owned), n.mesh().is_some()))
            .collect();
        assert_eq!(
            names,
            vec![
                (Some("nobody".to_owned()), false),
                (Some("person_1".to_owned()), true)
            ]
        );
        let (doc, buffers, _) = gltf::import(&path).unwrap();
        let scene = doc.default_scene().unwrap();
        let nodes: Vec<_> = scene.nodes().collect();
        assert_eq!(nodes.len(), 2);
        for (node, (name, mesh)) in nodes.iter().zip([("person_0", &a), ("person_1", &b)]) {
            assert_eq!(node.name(), Some(name));
            // No transform: the meshes share the scene frame.
            let identity: [[f32; 4]; 4] = nalgebra::Matrix4::<f32>::identity().into();
            assert_eq!(node.transform().matrix(), identity);
            let m = node.mesh().unwrap();
            assert_eq!(m.name(), Some(name));
            let prim = m.primitives().next().unwrap();
            let reader = prim.reader(|b| Some(&buffers[b.index()]));
            let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
            assert_eq!(&positions, &mesh.positions);
            assert!(reader.read_colors(0).is_none());
            assert_eq!(
                reader.read_indices().unwrap().into_u32().count(),
                mesh.triangles.len() * 3
            );
        }
    }

    #[test]
    fn error_in_the_middle_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("half.ply");
        let err = write_atomically(&path, |w| {
            w.write_all(&[0u8; 100_000]).unwrap();
            Err(WriteError::Encode {
                path: path.clone(),
                message: "simulated failure half-way".to_owned(),
            })
        })
        .unwrap_err();
        assert!(err.to_string().contains("half.ply"), "{err}");
        assert!(!path.exists());
        assert!(no_temporary_files(dir.path()));

        // An existing file is left untouched by a failed rewrite.
        std::fs::write(&path, b"old").unwrap();
        let mut bad = colored_sphere();
        bad.positions[3][0] = f32::INFINITY;
        let err = write_ply(&path, &bad).unwrap_err();
        assert!(matches!(err, WriteError::InvalidMesh { .. }), "{err}");
        assert!(err.to_string().contains("vertex 3"), "{err}");
        let err = write_atomically(&path, |w| {
            w.write_all(b"new, but incomplete").unwrap();
            Err(WriteError::Encode {
                path: path.clone(),
                message: "simulated".to_owned(),
            })
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert!(no_temporary_files(dir.path()));

        // A missing folder is reported with the path.
        let err = write_obj(dir.path().join("no/such/dir/a.obj"), &colored_sphere()).unwrap_err();
        assert!(matches!(err, WriteError::Io { .. }));
        assert!(err.to_string().contains("no/such/dir/a.obj"), "{err}");
    }

    #[test]
    fn bytes_are_written_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.json");
        write_bytes_atomically(&path, b"{}").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"{}");
        write_bytes_atomically(&path, b"{\"a\": 1}").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"{\"a\": 1}");
        assert!(no_temporary_files(dir.path()));
    }

    #[test]
    fn temporary_name_is_recognisable() {
        let tmp = temporary_path(Path::new("out/scene.glb"));
        assert_eq!(
            tmp,
            PathBuf::from(format!("out/.scene.glb.tmp-{}", std::process::id()))
        );
    }

    #[test]
    fn opencv_to_gltf_flips_y_and_z() {
        let p = gltf_from_opencv() * nalgebra::Point3::new(1.0, 2.0, 3.0);
        assert!((p - nalgebra::Point3::new(1.0, -2.0, -3.0)).norm() < 1e-6);
    }

    #[test]
    fn ply_reader_reads_what_write_ply_writes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.ply");
        let mesh = colored_sphere();
        write_ply(&path, &mesh).unwrap();
        let back = read_ply(&path).unwrap();
        assert_eq!(back, mesh);
        // Without colours and labels too.
        let plain = TriMesh::icosphere(0.2, 2);
        write_ply(&path, &plain).unwrap();
        assert_eq!(read_ply(&path).unwrap(), plain);
    }

    #[test]
    fn ply_reader_reads_ascii_quads_and_reports_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("quad.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n\
             property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
             element face 1\nproperty list uchar uint vertex_indices\nend_header\n\
             0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 9 9 9\n4 0 1 2 3\n",
        )
        .unwrap();
        let m = read_ply(&path).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.positions[2], [1.0, 1.0, 0.0]);
        assert_eq!(m.colors.as_ref().unwrap()[1], [0, 255, 0, 255]);
        // Truncated binary file: the error names the file and the problem.
        let full = dir.path().join("full.ply");
        write_ply(&full, &colored_sphere()).unwrap();
        let bytes = std::fs::read(&full).unwrap();
        let cut = dir.path().join("cut.ply");
        std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
        let err = read_ply(&cut).unwrap_err().to_string();
        assert!(
            err.contains("cut.ply") && err.contains("ends early"),
            "{err}"
        );
        // Not a PLY file; a missing file.
        std::fs::write(&cut, "hello").unwrap();
        let err = read_ply(&cut).unwrap_err().to_string();
        assert!(
            err.contains("cut.ply") && err.contains("not a PLY"),
            "{err}"
        );
        let err = read_ply(dir.path().join("none.ply"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("none.ply"), "{err}");
        // An index out of range fails validation.
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0\n1 0 0\n1 1 0\n3 0 1 7\n",
        )
        .unwrap();
        let err = read_ply(&path).unwrap_err().to_string();
        assert!(err.contains("invalid"), "{err}");
    }
}
