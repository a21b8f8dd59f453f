//! MakeHuman `.mhclo` garments bound to Anny's `notoes` body.
//!
//! A `.mhclo` vertex is `wi·B[i] + wj·B[j] + wk·B[k] + offset`, B the MakeHuman base mesh
//! (19,158 vertices). Troupe's body is the `notoes` topology, so every base vertex is stored
//! (`assets/makehuman/base_on_notoes.safetensors`) as a point on the `notoes` surface (face,
//! barycentrics) plus a signed offset along the surface normal. Posing: the base vertices are
//! rebuilt on the posed `notoes` surface, and each garment offset turns with the frame of its
//! three base vertices (rest to posed).

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use crate::SynthError;

/// What a garment is worn as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GarmentKind {
    /// A whole outfit (top and bottom in one item).
    Suit,
    /// A pair of shoes.
    Shoes,
    /// Hair.
    Hair,
}

/// One vertex binding of a `.mhclo` file.
#[derive(Debug, Clone, Copy)]
struct Binding {
    base: [u32; 3],
    weight: [f32; 3],
    /// Offset in MakeHuman axes and units (x left, y up, z front; decimetres).
    offset: [f32; 3],
}

/// A parsed garment: its mesh (triangulated) and its binding to the base mesh.
#[derive(Debug, Clone)]
pub struct Garment {
    /// The item's name (file stem).
    pub name: String,
    /// What it is worn as.
    pub kind: GarmentKind,
    /// Triangles over the garment's vertices.
    pub triangles: Vec<[u32; 3]>,
    bindings: Vec<Binding>,
    /// `(vertex a, vertex b, reference length)` for MakeHuman's x, y, z axes.
    scales: [(u32, u32, f32); 3],
    /// Base-mesh vertices hidden under the garment.
    pub deleted_base: Vec<u32>,
    /// Layer order (higher is outer).
    pub z_depth: i32,
}

fn bad(path: &Path, line: usize, what: impl Into<String>) -> SynthError {
    SynthError::Asset {
        path: path.to_path_buf(),
        what: format!("line {line}: {}", what.into()),
    }
}

fn read(path: &Path) -> Result<String, SynthError> {
    std::fs::read_to_string(path).map_err(|e| SynthError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Triangles of an OBJ file (polygons fanned) and its vertex count.
fn read_obj(path: &Path) -> Result<(usize, Vec<[u32; 3]>), SynthError> {
    let text = read(path)?;
    let mut vertices = 0usize;
    let mut triangles = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => vertices += 1,
            Some("f") => {
                let mut corners = Vec::with_capacity(4);
                for c in it {
                    let i: i64 = c
                        .split('/')
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| bad(path, n + 1, format!("bad face corner {c:?}")))?;
                    let i = if i < 0 { vertices as i64 + i } else { i - 1 };
                    if i < 0 {
                        return Err(bad(path, n + 1, "face index out of range"));
                    }
                    corners.push(i as u32);
                }
                for k in 1..corners.len().saturating_sub(1) {
                    triangles.push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if let Some(t) = triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= vertices))
    {
        return Err(SynthError::Asset {
            path: path.to_path_buf(),
            what: format!("face {t:?} indexes past the {vertices} vertices"),
        });
    }
    Ok((vertices, triangles))
}

impl Garment {
    /// Reads a `.mhclo` file and the `.obj` it names (beside it).
    pub fn load(path: &Path, kind: GarmentKind) -> Result<Self, SynthError> {
        let text = read(path)?;
        let mut obj = None;
        let mut scales = [(0u32, 0u32, 0f32); 3];
        let mut bindings = Vec::new();
        let mut deleted = Vec::new();
        let mut z_depth = 50;
        let mut section = "";
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let words: Vec<&str> = line.split_whitespace().collect();
            let num = |s: &str| -> Result<f32, SynthError> {
                s.parse::<f32>()
                    .map_err(|_| bad(path, n + 1, format!("not a number: {s:?}")))
            };
            let idx = |s: &str| -> Result<u32, SynthError> {
                s.parse::<u32>()
                    .map_err(|_| bad(path, n + 1, format!("not an index: {s:?}")))
            };
            match words[0] {
                "verts" => section = "verts",
                "delete_verts" => section = "delete",
                "obj_file" if words.len() > 1 => obj = Some(words[1].to_string()),
                "z_depth" if words.len() > 1 => z_depth = num(words[1])? as i32,
                a @ ("x_scale" | "y_scale" | "z_scale") if words.len() == 4 => {
                    let axis = (a.as_bytes()[0] - b'x') as usize;
                    scales[axis] = (idx(words[1])?, idx(words[2])?, num(words[3])?);
                }
                _ if section == "verts" && words[0].as_bytes()[0].is_ascii_digit() => {
                    if words.len() == 1 {
                        let i = idx(words[0])?;
                        bindings.push(Binding {
                            base: [i, i, i],
                            weight: [1.0, 0.0, 0.0],
                            offset: [0.0; 3],
                        });
                    } else if words.len() >= 9 {
                        bindings.push(Binding {
                            base: [idx(words[0])?, idx(words[1])?, idx(words[2])?],
                            weight: [num(words[3])?, num(words[4])?, num(words[5])?],
                            offset: [num(words[6])?, num(words[7])?, num(words[8])?],
                        });
                    } else {
                        return Err(bad(path, n + 1, "a vertex binding needs 1 or 9 numbers"));
                    }
                }
                _ if section == "delete" && words[0].as_bytes()[0].is_ascii_digit() => {
                    let mut k = 0;
                    while k < words.len() {
                        let a = idx(words[k])?;
                        if k + 2 < words.len() && words[k + 1] == "-" {
                            deleted.extend(a..=idx(words[k + 2])?);
                            k += 3;
                        } else {
                            deleted.push(a);
                            k += 1;
                        }
                    }
                }
                _ => section = if section == "delete" { "" } else { section },
            }
        }
        let obj = obj.ok_or_else(|| bad(path, 0, "no obj_file line"))?;
        let obj_path = path.with_file_name(&obj);
        let (vertex_count, triangles) = read_obj(&obj_path)?;
        if vertex_count != bindings.len() {
            return Err(SynthError::Asset {
                path: path.to_path_buf(),
                what: format!(
                    "{} vertex bindings for the {vertex_count} vertices of {obj}",
                    bindings.len()
                ),
            });
        }
        if scales.iter().any(|s| s.2 <= 0.0) {
            return Err(bad(path, 0, "missing or non-positive x/y/z_scale"));
        }
        Ok(Self {
            name: path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            kind,
            triangles,
            bindings,
            scales,
            deleted_base: deleted,
            z_depth,
        })
    }

    pub(crate) fn first_bases(&self) -> impl Iterator<Item = u32> + '_ {
        self.bindings.iter().map(|b| b.base[0])
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.bindings.len()
    }

    fn check(&self, base_count: usize, path: &Path) -> Result<(), SynthError> {
        let too_big = |i: u32| i as usize >= base_count;
        if self
            .bindings
            .iter()
            .any(|b| b.base.iter().any(|&i| too_big(i)))
            || self.scales.iter().any(|s| too_big(s.0) || too_big(s.1))
            || self.deleted_base.iter().any(|&i| too_big(i))
        {
            return Err(SynthError::Asset {
                path: path.to_path_buf(),
                what: format!(
                    "a base-mesh index is past the {base_count} base vertices (not hm08?)"
                ),
            });
        }
        Ok(())
    }
}

/// The base mesh on the `notoes` surface (see the module documentation).
#[derive(Debug, Clone)]
pub struct BaseBinding {
    face: Vec<u32>,
    barycentric: Vec<[f32; 3]>,
    normal_offset: Vec<f32>,
    /// Nearest base vertex of every `notoes` vertex.
    pub notoes_nearest_base: Vec<u32>,
}

/// Everything needed to dress a body: the base binding and the garments by kind.
#[derive(Debug, Clone)]
pub struct Wardrobe {
    /// The binding of the base mesh to `notoes`.
    pub base: BaseBinding,
    /// Suits (top and bottom).
    pub suits: Vec<Garment>,
    /// Shoes.
    pub shoes: Vec<Garment>,
    /// Hair.
    pub hair: Vec<Garment>,
}

fn tensor<'a>(
    st: &'a safetensors::SafeTensors<'a>,
    path: &Path,
    name: &str,
    dtype: safetensors::Dtype,
) -> Result<(&'a [u8], Vec<usize>), SynthError> {
    let t = st.tensor(name).map_err(|e| SynthError::Asset {
        path: path.to_path_buf(),
        what: format!("tensor {name}: {e}"),
    })?;
    if t.dtype() != dtype {
        return Err(SynthError::Asset {
            path: path.to_path_buf(),
            what: format!("tensor {name} is {:?}, expected {dtype:?}", t.dtype()),
        });
    }
    Ok((t.data(), t.shape().to_vec()))
}

fn le_u32(b: &[u8]) -> Vec<u32> {
    b.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}
fn le_f32(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

impl BaseBinding {
    /// Reads `base_on_notoes.safetensors` (written by `tools/export_body_model.py
    /// --garment-binding`).
    pub fn load(
        path: &Path,
        notoes_vertices: usize,
        notoes_faces: usize,
    ) -> Result<Self, SynthError> {
        let bytes = std::fs::read(path).map_err(|e| SynthError::Io {
            path: path.to_path_buf(),
            message: format!(
                "{e} (create it with `python3 tools/export_body_model.py --garment-binding {}`)",
                path.display()
            ),
        })?;
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| SynthError::Asset {
            path: path.to_path_buf(),
            what: e.to_string(),
        })?;
        use safetensors::Dtype;
        let face = le_u32(tensor(&st, path, "base_face", Dtype::U32)?.0);
        let bary = le_f32(tensor(&st, path, "base_barycentric", Dtype::F32)?.0);
        let offset = le_f32(tensor(&st, path, "base_normal_offset", Dtype::F32)?.0);
        let nearest = le_u32(tensor(&st, path, "notoes_nearest_base", Dtype::U32)?.0);
        let n = face.len();
        if bary.len() != 3 * n || offset.len() != n || nearest.len() != notoes_vertices {
            return Err(SynthError::Asset {
                path: path.to_path_buf(),
                what: format!(
                    "tensor sizes disagree ({n} base vertices, {} notoes vertices expected)",
                    notoes_vertices
                ),
            });
        }
        if face.iter().any(|&f| f as usize >= notoes_faces)
            || nearest.iter().any(|&b| b as usize >= n)
        {
            return Err(SynthError::Asset {
                path: path.to_path_buf(),
                what: "an index is out of range for the notoes body model".into(),
            });
        }
        Ok(Self {
            face,
            barycentric: bary.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            normal_offset: offset,
            notoes_nearest_base: nearest,
        })
    }

    /// Number of base-mesh vertices.
    pub fn base_count(&self) -> usize {
        self.face.len()
    }

    /// Base vertex `i` on a `notoes` surface with per-vertex normals.
    fn base_vertex(
        &self,
        i: u32,
        verts: &[[f32; 3]],
        normals: &[[f32; 3]],
        faces: &[[u32; 3]],
    ) -> [f32; 3] {
        let i = i as usize;
        let f = faces[self.face[i] as usize];
        let b = self.barycentric[i];
        let h = self.normal_offset[i];
        let mut p = [0f32; 3];
        let mut n = [0f32; 3];
        for k in 0..3 {
            let v = verts[f[k] as usize];
            let m = normals[f[k] as usize];
            for a in 0..3 {
                p[a] += b[k] * v[a];
                n[a] += b[k] * m[a];
            }
        }
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
        [
            p[0] + h * n[0] / len,
            p[1] + h * n[1] / len,
            p[2] + h * n[2] / len,
        ]
    }

    /// The `notoes` vertex that carries base vertex `i`'s region (largest barycentric corner).
    pub fn carrier(&self, i: u32, faces: &[[u32; 3]]) -> u32 {
        let b = self.barycentric[i as usize];
        let f = faces[self.face[i as usize] as usize];
        let k = if b[0] >= b[1] && b[0] >= b[2] {
            0
        } else if b[1] >= b[2] {
            1
        } else {
            2
        };
        f[k]
    }
}

/// Area-weighted vertex normals.
pub fn vertex_normals(verts: &[[f32; 3]], faces: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut n = vec![[0f32; 3]; verts.len()];
    for t in faces {
        let [a, b, c] = t.map(|i| verts[i as usize]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let x = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for &i in t {
            for k in 0..3 {
                n[i as usize][k] += x[k];
            }
        }
    }
    n
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(u: [f32; 3], v: [f32; 3]) -> [f32; 3] {
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}
fn norm(u: [f32; 3]) -> f32 {
    (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt()
}
/// Orthonormal frame (columns) of three points, `None` when degenerate.
fn frame(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<[[f32; 3]; 3]> {
    let e1 = sub(b, a);
    let l1 = norm(e1);
    let n = cross(e1, sub(c, a));
    let ln = norm(n);
    if l1 < 1e-7 || ln < 1e-10 {
        return None;
    }
    let e1 = e1.map(|x| x / l1);
    let n = n.map(|x| x / ln);
    Some([e1, cross(n, e1), n])
}

/// A body mesh with its garments, ready to pose.
pub struct Dresser<'a> {
    /// The base binding.
    pub base: &'a BaseBinding,
    /// `notoes` faces.
    pub faces: &'a [[u32; 3]],
}

impl Dresser<'_> {
    /// Garment vertex positions on a posed body, given the same body's rest (shaped) and posed
    /// `notoes` vertices.
    pub fn place(
        &self,
        garment: &Garment,
        rest: &[[f32; 3]],
        posed: &[[f32; 3]],
        path: &Path,
    ) -> Result<Vec<[f32; 3]>, SynthError> {
        garment.check(self.base.base_count(), path)?;
        let rest_n = vertex_normals(rest, self.faces);
        let posed_n = vertex_normals(posed, self.faces);
        let mut cache_r = std::collections::HashMap::new();
        let mut cache_p = std::collections::HashMap::new();
        let mut br = |i: u32| {
            *cache_r
                .entry(i)
                .or_insert_with(|| self.base.base_vertex(i, rest, &rest_n, self.faces))
        };
        // Scales (MakeHuman x, y, z -> Anny x, z, -y): base distance along the axis over the
        // reference length; metres per MakeHuman offset unit.
        let anny_axis = [0usize, 2, 1];
        let mut scale = [0f32; 3];
        for a in 0..3 {
            let (i, j, s) = garment.scales[a];
            scale[a] = (br(i)[anny_axis[a]] - br(j)[anny_axis[a]]).abs() / s;
        }
        let mut out = Vec::with_capacity(garment.bindings.len());
        for b in &garment.bindings {
            let r = b.base.map(&mut br);
            let p = b.base.map(|i| {
                *cache_p
                    .entry(i)
                    .or_insert_with(|| self.base.base_vertex(i, posed, &posed_n, self.faces))
            });
            let mut x = [0f32; 3];
            for k in 0..3 {
                for a in 0..3 {
                    x[a] += b.weight[k] * p[k][a];
                }
            }
            let off = [
                b.offset[0] * scale[0],
                -b.offset[2] * scale[2],
                b.offset[1] * scale[1],
            ];
            let rotated = match (frame(r[0], r[1], r[2]), frame(p[0], p[1], p[2])) {
                (Some(fr), Some(fp)) => {
                    // local = Fr^T off; world = Fp local
                    let l = [0, 1, 2]
                        .map(|c| fr[c][0] * off[0] + fr[c][1] * off[1] + fr[c][2] * off[2]);
                    [0, 1, 2].map(|a| fp[0][a] * l[0] + fp[1][a] * l[1] + fp[2][a] * l[2])
                }
                _ => off,
            };
            out.push([x[0] + rotated[0], x[1] + rotated[1], x[2] + rotated[2]]);
        }
        Ok(out)
    }
}

impl Wardrobe {
    /// Loads `dir/base_on_notoes.safetensors` and every `.mhclo` under `dir/clothes` and
    /// `dir/hair` (folders named `shoes*` are shoes, other clothes are suits; fedoras are skipped).
    pub fn load(
        dir: &Path,
        notoes_vertices: usize,
        notoes_faces: usize,
    ) -> Result<Self, SynthError> {
        let base = BaseBinding::load(
            &dir.join("base_on_notoes.safetensors"),
            notoes_vertices,
            notoes_faces,
        )?;
        let mut w = Self {
            base,
            suits: vec![],
            shoes: vec![],
            hair: vec![],
        };
        for (sub, hair) in [("clothes", false), ("hair", true)] {
            for item in sorted_dir(&dir.join(sub))? {
                let name = item
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                for file in sorted_dir(&item)? {
                    if file.extension().is_some_and(|e| e == "mhclo") {
                        let kind = if hair {
                            GarmentKind::Hair
                        } else if name.starts_with("shoes") {
                            GarmentKind::Shoes
                        } else {
                            GarmentKind::Suit
                        };
                        let g = Garment::load(&file, kind)?;
                        g.check(w.base.base_count(), &file)?;
                        match kind {
                            GarmentKind::Suit => w.suits.push(g),
                            GarmentKind::Shoes => w.shoes.push(g),
                            GarmentKind::Hair => w.hair.push(g),
                        }
                    }
                }
            }
        }
        if w.suits.is_empty() || w.shoes.is_empty() {
            return Err(SynthError::Asset {
                path: dir.to_path_buf(),
                what: "no suits or no shoes found under clothes/".into(),
            });
        }
        Ok(w)
    }

    /// `notoes` vertices hidden by the given garments.
    pub fn hidden_vertices(&self, garments: &[&Garment]) -> Vec<bool> {
        let deleted: HashSet<u32> = garments
            .iter()
            .flat_map(|g| g.deleted_base.iter().copied())
            .collect();
        self.base
            .notoes_nearest_base
            .iter()
            .map(|b| deleted.contains(b))
            .collect()
    }
}

fn sorted_dir(dir: &Path) -> Result<Vec<PathBuf>, SynthError> {
    let rd = std::fs::read_dir(dir).map_err(|e| SynthError::Io {
        path: dir.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut v: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    v.sort();
    Ok(v)
}
