//! An optional loader for a user's own SMPL model file (`.npz`, the layout of `SMPL_NEUTRAL.npz`
//! and friends: `v_template`, `shapedirs`, `posedirs`, `J_regressor`, `weights`,
//! `kintree_table`, `f`). No SMPL data ships with Troupe or is downloaded; its licence forbids
//! redistribution, so only a file the user owns can be loaded.
//!
//! Posing follows SMPL: shaped vertices `v_template + shapedirs . beta`, joints from
//! `J_regressor`, per-joint rotations relative to the parent (axis-angle), pose corrective
//! blend shapes `posedirs . (R_i - I)`, linear blend skinning. To match [`BodyParams`] for Anny,
//! `translation` is the position of the root joint.
//! Jacobians are central finite differences of the posing (SMPL is a user-supplied extra;
//! the analytic ones are for the shipped Anny model).

use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};

use crate::error::{LoadError, ParamsError};
use crate::model::{BodyParams, Jacobian, PointsJacobian, Posed};
use crate::rotation;
use crate::traits::ParametricBody;

/// SMPL's 24 joint names, used when the file has 24 joints.
const SMPL_JOINTS: [&str; 24] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
]; // fmt: skip

/// A user's SMPL model.
#[derive(Debug, Clone)]
pub struct SmplModel {
    path: PathBuf,
    n_vertices: usize,
    n_shapes: usize,
    n_joints: usize,
    template: Vec<f64>,
    /// `V x 3 x S`.
    shapedirs: Vec<f64>,
    /// `V x 3 x 9 (J - 1)`.
    posedirs: Vec<f64>,
    /// Sparse joint regressor: per joint, (vertex, weight).
    regressor: Vec<Vec<(usize, f64)>>,
    /// Per vertex, (joint, weight) with non-zero weights.
    weights: Vec<Vec<(usize, f64)>>,
    parents: Vec<Option<usize>>,
    faces: Vec<[u32; 3]>,
    joint_names: Vec<String>,
    keypoint_names: Vec<String>,
}

/// One array of an `.npy` file, converted to f64, row-major.
struct NpyArray {
    shape: Vec<usize>,
    data: Vec<f64>,
}

fn fail(path: &Path, what: String) -> LoadError {
    LoadError::Invalid {
        path: path.to_path_buf(),
        what,
    }
}

fn corrupt(path: &Path, reason: impl Into<String>) -> LoadError {
    LoadError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn u16_at(b: &[u8], at: usize) -> Option<usize> {
    b.get(at..at + 2)
        .map(|s| u16::from_le_bytes([s[0], s[1]]) as usize)
}

fn u32_at(b: &[u8], at: usize) -> Option<usize> {
    b.get(at..at + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
}

/// The members of a zip archive (stored or deflated), by name.
fn zip_members(path: &Path, bytes: &[u8]) -> Result<Vec<(String, Vec<u8>)>, LoadError> {
    let bad = |what: &str| corrupt(path, format!("not a readable .npz (zip) file: {what}"));
    // End of central directory: signature 0x06054b50 within the last 64 KiB + 22 bytes.
    let lowest = bytes.len().saturating_sub(22 + 65_535);
    let eocd = (lowest..bytes.len().saturating_sub(21))
        .rev()
        .find(|&i| bytes[i..i + 4] == [0x50, 0x4b, 0x05, 0x06])
        .ok_or_else(|| bad("no end-of-central-directory record"))?;
    let count = u16_at(bytes, eocd + 10).ok_or_else(|| bad("short record"))?;
    let mut at = u32_at(bytes, eocd + 16).ok_or_else(|| bad("short record"))?;
    let mut members = Vec::with_capacity(count);
    for _ in 0..count {
        if bytes.get(at..at + 4) != Some(&[0x50, 0x4b, 0x01, 0x02]) {
            return Err(bad("broken central directory"));
        }
        let field = |o: usize| u16_at(bytes, at + o).ok_or_else(|| bad("short entry"));
        let method = field(10)?;
        let compressed = u32_at(bytes, at + 20).ok_or_else(|| bad("short entry"))?;
        let size = u32_at(bytes, at + 24).ok_or_else(|| bad("short entry"))?;
        let (name_len, extra_len, comment_len) = (field(28)?, field(30)?, field(32)?);
        let local = u32_at(bytes, at + 42).ok_or_else(|| bad("short entry"))?;
        let name = bytes
            .get(at + 46..at + 46 + name_len)
            .map(|n| String::from_utf8_lossy(n).into_owned())
            .ok_or_else(|| bad("short entry name"))?;
        if compressed == 0xFFFF_FFFF || size == 0xFFFF_FFFF || local == 0xFFFF_FFFF {
            return Err(bad("zip64 members over 4 GiB are not supported"));
        }
        let lname = u16_at(bytes, local + 26).ok_or_else(|| bad("short local header"))?;
        let lextra = u16_at(bytes, local + 28).ok_or_else(|| bad("short local header"))?;
        let start = local + 30 + lname + lextra;
        let raw = bytes
            .get(start..start + compressed)
            .ok_or_else(|| bad(&format!("member {name} is truncated")))?;
        let data = match method {
            0 => raw.to_vec(),
            8 => {
                let mut out = Vec::with_capacity(size);
                flate2::read::DeflateDecoder::new(raw)
                    .read_to_end(&mut out)
                    .map_err(|e| bad(&format!("member {name}: {e}")))?;
                out
            }
            m => return Err(bad(&format!("member {name} uses compression method {m}"))),
        };
        members.push((name, data));
        at += 46 + name_len + extra_len + comment_len;
    }
    Ok(members)
}

/// Parses an `.npy` array of a numeric type (little-endian floats or integers).
fn parse_npy(path: &Path, name: &str, b: &[u8]) -> Result<NpyArray, LoadError> {
    let bad = |what: String| fail(path, format!("array {name:?}: {what}"));
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad("not an .npy array".into()));
    }
    let (header_len, start) = match b[6] {
        1 => (u16_at(b, 8).unwrap_or(0), 10),
        _ => (u32_at(b, 8).unwrap_or(0), 12),
    };
    let header = b
        .get(start..start + header_len)
        .map(|h| String::from_utf8_lossy(h).into_owned())
        .ok_or_else(|| bad("truncated header".into()))?;
    let value = |key: &str| -> Option<String> {
        let i = header.find(&format!("'{key}'"))? + key.len() + 2;
        let rest = header[i..].trim_start().strip_prefix(':')?.trim_start();
        let end = if rest.starts_with('(') {
            rest.find(')')? + 1
        } else {
            rest.find([',', '}'])?
        };
        Some(rest[..end].trim().to_string())
    };
    let descr = value("descr").ok_or_else(|| bad("no descr".into()))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let fortran = value("fortran_order").is_some_and(|v| v == "True");
    let shape: Vec<usize> = value("shape")
        .ok_or_else(|| bad("no shape".into()))?
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|e| bad(format!("bad shape: {e}")))?;
    let n: usize = shape.iter().product();
    let body = &b[start + header_len..];
    let size = match descr {
        "<f8" | "<i8" | "<u8" => 8,
        "<f4" | "<i4" | "<u4" => 4,
        "<i2" | "<u2" => 2,
        "|u1" | "|i1" | "|b1" => 1,
        other => return Err(bad(format!("unsupported type {other:?}"))),
    };
    if body.len() < n * size {
        return Err(bad(format!(
            "truncated data ({} of {} bytes)",
            body.len(),
            n * size
        )));
    }
    let mut data: Vec<f64> = body[..n * size]
        .chunks_exact(size)
        .map(|c| match descr {
            "<f8" => f64::from_le_bytes(c.try_into().unwrap_or([0; 8])),
            "<f4" => f64::from(f32::from_le_bytes(c.try_into().unwrap_or([0; 4]))),
            "<i8" => i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f64,
            "<u8" => u64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f64,
            "<i4" => f64::from(i32::from_le_bytes(c.try_into().unwrap_or([0; 4]))),
            "<u4" => f64::from(u32::from_le_bytes(c.try_into().unwrap_or([0; 4]))),
            "<i2" => f64::from(i16::from_le_bytes([c[0], c[1]])),
            "<u2" => f64::from(u16::from_le_bytes([c[0], c[1]])),
            "|i1" => f64::from(c[0] as i8),
            _ => f64::from(c[0]),
        })
        .collect();
    if fortran && shape.len() > 1 {
        // Column-major to row-major.
        let mut out = vec![0.0; n];
        let mut strides_c = vec![1; shape.len()];
        for i in (0..shape.len() - 1).rev() {
            strides_c[i] = strides_c[i + 1] * shape[i + 1];
        }
        let mut strides_f = vec![1; shape.len()];
        for i in 1..shape.len() {
            strides_f[i] = strides_f[i - 1] * shape[i - 1];
        }
        for (f_index, &v) in data.iter().enumerate() {
            let mut rem = f_index;
            let mut c_index = 0;
            for i in (0..shape.len()).rev() {
                let idx = rem / strides_f[i];
                rem %= strides_f[i];
                c_index += idx * strides_c[i];
            }
            out[c_index] = v;
        }
        data = out;
    }
    Ok(NpyArray { shape, data })
}

impl SmplModel {
    /// Loads an SMPL `.npz` the user owns.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let bytes = crate::file::read_file(path)?;
        let members = zip_members(path, &bytes)?;
        let get = |key: &str| -> Result<NpyArray, LoadError> {
            let member = format!("{key}.npy");
            let (_, data) = members.iter().find(|(n, _)| *n == member).ok_or_else(|| {
                fail(
                    path,
                    format!("array {key:?} is missing (not an SMPL model file?)"),
                )
            })?;
            parse_npy(path, key, data)
        };
        let template = get("v_template")?;
        let [n_vertices, 3] = template.shape[..] else {
            return Err(fail(
                path,
                format!("v_template has shape {:?}", template.shape),
            ));
        };
        let shapedirs = get("shapedirs")?;
        let n_shapes = match shapedirs.shape[..] {
            [v, 3, s] if v == n_vertices => s,
            _ => {
                return Err(fail(
                    path,
                    format!("shapedirs has shape {:?}", shapedirs.shape),
                ))
            }
        };
        let kintree = get("kintree_table")?;
        let n_joints = match kintree.shape[..] {
            [2, j] if j >= 1 => j,
            _ => {
                return Err(fail(
                    path,
                    format!("kintree_table has shape {:?}", kintree.shape),
                ))
            }
        };
        let mut parents = Vec::with_capacity(n_joints);
        for j in 0..n_joints {
            let p = kintree.data[j];
            parents.push(if j == 0 {
                None
            } else if p >= 0.0 && (p as usize) < j {
                Some(p as usize)
            } else {
                return Err(fail(
                    path,
                    format!("joint {j} has parent {p}; parents must precede children"),
                ));
            });
        }
        let posedirs = get("posedirs")?;
        if posedirs.shape != [n_vertices, 3, 9 * (n_joints - 1)] {
            return Err(fail(
                path,
                format!("posedirs has shape {:?}", posedirs.shape),
            ));
        }
        let jreg = get("J_regressor")?;
        if jreg.shape != [n_joints, n_vertices] {
            return Err(fail(
                path,
                format!("J_regressor has shape {:?}", jreg.shape),
            ));
        }
        let regressor = (0..n_joints)
            .map(|j| {
                (0..n_vertices)
                    .filter_map(|v| {
                        let w = jreg.data[j * n_vertices + v];
                        (w != 0.0).then_some((v, w))
                    })
                    .collect()
            })
            .collect();
        let w = get("weights")?;
        if w.shape != [n_vertices, n_joints] {
            return Err(fail(path, format!("weights has shape {:?}", w.shape)));
        }
        let weights = (0..n_vertices)
            .map(|v| {
                (0..n_joints)
                    .filter_map(|j| {
                        let x = w.data[v * n_joints + j];
                        (x != 0.0).then_some((j, x))
                    })
                    .collect()
            })
            .collect();
        let f = get("f")?;
        if f.shape.len() != 2 || f.shape[1] != 3 {
            return Err(fail(path, format!("f has shape {:?}", f.shape)));
        }
        if f.data.iter().any(|&i| i < 0.0 || i as usize >= n_vertices) {
            return Err(fail(path, "f indexes a vertex out of range".into()));
        }
        let faces = f
            .data
            .chunks_exact(3)
            .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
            .collect();
        let joint_names = if n_joints == SMPL_JOINTS.len() {
            SMPL_JOINTS.iter().map(|s| s.to_string()).collect()
        } else {
            (0..n_joints).map(|j| format!("joint{j}")).collect()
        };
        Ok(Self {
            path: path.to_path_buf(),
            n_vertices,
            n_shapes,
            n_joints,
            template: template.data,
            shapedirs: shapedirs.data,
            posedirs: posedirs.data,
            regressor,
            weights,
            parents,
            faces,
            joint_names,
            keypoint_names: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn check(&self, params: &BodyParams) -> Result<(), ParamsError> {
        if params.shape.len() != self.n_shapes {
            return Err(ParamsError::Count {
                what: "shape",
                expected: self.n_shapes,
                found: params.shape.len(),
            });
        }
        if params.body_pose.len() != self.n_joints - 1 {
            return Err(ParamsError::Count {
                what: "body_pose",
                expected: self.n_joints - 1,
                found: params.body_pose.len(),
            });
        }
        let finite = params.to_vector().iter().all(|v| v.is_finite());
        if !finite {
            return Err(ParamsError::NotFinite { what: "parameters" });
        }
        Ok(())
    }
}

impl ParametricBody for SmplModel {
    fn vertex_count(&self) -> usize {
        self.n_vertices
    }
    fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }
    fn shape_count(&self) -> usize {
        self.n_shapes
    }
    fn body_bone_count(&self) -> usize {
        self.n_joints - 1
    }
    fn joint_names(&self) -> &[String] {
        &self.joint_names
    }
    fn keypoint_names(&self) -> &[String] {
        &self.keypoint_names
    }
    fn neutral_params(&self) -> BodyParams {
        BodyParams {
            shape: vec![0.0; self.n_shapes],
            global_rotation: [0.0; 3],
            body_pose: vec![[0.0; 3]; self.n_joints - 1],
            translation: [0.0; 3],
        }
    }

    fn pose(&self, params: &BodyParams) -> Result<Posed, ParamsError> {
        self.check(params)?;
        let (nv, ns, nj) = (self.n_vertices, self.n_shapes, self.n_joints);
        let shaped: Vec<Vector3<f64>> = (0..nv)
            .map(|v| {
                Vector3::from_fn(|d, _| {
                    let row = &self.shapedirs[(v * 3 + d) * ns..(v * 3 + d + 1) * ns];
                    self.template[3 * v + d]
                        + row
                            .iter()
                            .zip(&params.shape)
                            .map(|(a, b)| a * b)
                            .sum::<f64>()
                })
            })
            .collect();
        let rest_joints: Vec<Vector3<f64>> = self
            .regressor
            .iter()
            .map(|r| r.iter().map(|&(v, w)| shaped[v] * w).sum())
            .collect();
        let local: Vec<Matrix3<f64>> = (0..nj)
            .map(|j| {
                let theta = if j == 0 {
                    params.global_rotation
                } else {
                    params.body_pose[j - 1]
                };
                rotation::exp(&Vector3::from(theta))
            })
            .collect();
        let mut feature = Vec::with_capacity(9 * (nj - 1));
        for r in &local[1..] {
            for i in 0..3 {
                for k in 0..3 {
                    feature.push(r[(i, k)] - if i == k { 1.0 } else { 0.0 });
                }
            }
        }
        let mut world_r = Vec::with_capacity(nj);
        let mut world_t: Vec<Vector3<f64>> = Vec::with_capacity(nj);
        for j in 0..nj {
            match self.parents[j] {
                None => {
                    world_r.push(local[0]);
                    world_t.push(rest_joints[0]);
                }
                Some(p) => {
                    let r = world_r[p] * local[j];
                    let t = world_r[p] * (rest_joints[j] - rest_joints[p]) + world_t[p];
                    world_r.push(r);
                    world_t.push(t);
                }
            }
        }
        // Translation places the root joint.
        let offset = Vector3::from(params.translation) - world_t[0];
        let np = 9 * (nj - 1);
        let vertices = (0..nv)
            .map(|v| {
                let x = shaped[v]
                    + Vector3::from_fn(|d, _| {
                        let row = &self.posedirs[(v * 3 + d) * np..(v * 3 + d + 1) * np];
                        row.iter().zip(&feature).map(|(a, b)| a * b).sum::<f64>()
                    });
                let mut out = Vector3::zeros();
                for &(j, w) in &self.weights[v] {
                    out += (world_r[j] * (x - rest_joints[j]) + world_t[j]) * w;
                }
                let p = out + offset;
                [p.x, p.y, p.z]
            })
            .collect();
        Ok(Posed {
            vertices,
            joints: world_t
                .iter()
                .map(|t| {
                    let p = t + offset;
                    [p.x, p.y, p.z]
                })
                .collect(),
            keypoints: Vec::new(),
        })
    }

    fn vertex_jacobian(
        &self,
        params: &BodyParams,
        vertices: Option<&[u32]>,
    ) -> Result<PointsJacobian, ParamsError> {
        self.check(params)?;
        if let Some(&index) = vertices
            .unwrap_or(&[])
            .iter()
            .find(|&&v| v as usize >= self.n_vertices)
        {
            return Err(ParamsError::VertexIndex {
                index,
                count: self.n_vertices,
            });
        }
        let select = |posed: &Posed| -> Vec<[f64; 3]> {
            match vertices {
                Some(list) => list.iter().map(|&v| posed.vertices[v as usize]).collect(),
                None => posed.vertices.clone(),
            }
        };
        let points = select(&self.pose(params)?);
        let x = params.to_vector();
        let cols = x.len();
        let rows = 3 * points.len();
        let mut data = vec![0.0; rows * cols];
        let step = 1e-6;
        for c in 0..cols {
            let mut plus = x.clone();
            let mut minus = x.clone();
            plus[c] += step;
            minus[c] -= step;
            let nb = self.n_joints - 1;
            let fp = select(&self.pose(&BodyParams::from_vector(&plus, nb, self.n_shapes)?)?);
            let fm = select(&self.pose(&BodyParams::from_vector(&minus, nb, self.n_shapes)?)?);
            for (i, (p, m)) in fp.iter().zip(&fm).enumerate() {
                for d in 0..3 {
                    data[(3 * i + d) * cols + c] = (p[d] - m[d]) / (2.0 * step);
                }
            }
        }
        Ok(PointsJacobian {
            points,
            jacobian: Jacobian { rows, cols, data },
        })
    }
}
