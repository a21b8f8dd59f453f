//! The generation stage's work: one complete clothed mesh per person.
//!
//! The paper (Sec. 3.1) generates a canonical clothed mesh per person and skins it to the refined
//! body. Troupe's clothed surface is a displacement field over the refined body's surface (the
//! Tex2Shape route of issue 14): every body vertex moves outward along its normal by `d >= 0`, so
//! the clothed mesh keeps the body's topology (closed, the body's skinning and region labels) and
//! follows any pose the body takes. Here `d` is fitted at run time to the person's image mask:
//!
//! 1. **Contour targets.** The bodies of everyone in the frame are rendered. At each body vertex on
//!    its visible outline (normal nearly perpendicular to the view ray, in front of everything
//!    else), a ray is marched in the image along the projected normal, from the body's rendered edge
//!    to where the person's mask ends; that distance, turned into metres at the vertex's depth, is
//!    the vertex's target. A ray that reaches the image border or a boundary shared with another
//!    person's mask says nothing (the garment may go on behind the border or the other person) and
//!    gives no target; one that comes back onto the same body (the gap between the legs under a
//!    skirt) gives half the gap.
//! 2. **A smooth field.** `d` minimises `sum_c w (d_c - t_c)^2 + lambda sum_edges (d_i - d_j)^2 +
//!    sum_i mu_i (d_i - d0_i)^2` (Gauss-Seidel): the targets spread over the surface, so the parts
//!    nobody sees (the back, a side hidden by the other person) get the looseness seen nearby, and
//!    far from any target the field returns to a thin cloth layer `d0`. Bare parts (the hands) are
//!    held at 0.
//! 3. **No interpenetration.** A vertex inside (or within `margin_m` of) another person's clothed
//!    surface has its displacement lowered until it is out, both ways.
//! 4. **Colour** from the image where the clothed vertex is visible inside its person's mask, spread
//!    over the mesh (the same smoothing) where it is hidden.
//!
//! `d0`, the prior, is either a constant cloth layer or (`prior = "network"`) the displacement a
//! network predicts from the person's crop (`prior.rs`), trained on `troupe synth`'s loose garments.

pub mod prior;

use std::path::PathBuf;
use std::sync::Mutex;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use troupe_body::BodyModel;
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions, Rendering};
use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;

/// Everything the generate stage can be told (the `config` table in a graph file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateConfig {
    /// The body model whose meshes come in (for its region names and faces).
    pub body_model: PathBuf,
    /// Largest outward displacement, metres.
    pub max_displacement_m: f32,
    /// The cloth layer where the image says nothing, metres.
    pub base_offset_m: f32,
    /// Weight of a contour target (`w`).
    pub target_weight: f32,
    /// Weight of the differences along mesh edges (`lambda`).
    pub smoothness: f32,
    /// Pull towards the prior `d0` (`mu`): lower spreads the targets further. The default is
    /// tuned with the network's prior; with `prior = "constant"` 0.005 measured best.
    pub prior_weight: f32,
    /// Gauss-Seidel sweeps of the displacement and colour fields.
    pub iterations: usize,
    /// A vertex is on the outline when |normal . view ray| is below this.
    pub contour_cos: f32,
    /// Body parts (region name prefixes, `troupe-body`'s 75 regions) kept bare: no displacement.
    pub bare_parts: Vec<String>,
    /// Lower the displacements that put a person inside another one.
    pub depenetrate: bool,
    /// Gap kept between two people's clothed surfaces, metres.
    pub margin_m: f32,
    /// Where the field returns to away from the outline targets: `"network"` (the displacement
    /// that `prior_model` predicts from the crop) or `"constant"` (`base_offset_m` everywhere).
    pub prior: PriorKind,
    /// The displacement network (`tools/train_generate.py`).
    pub prior_model: PathBuf,
    /// Tracked people (video, where `person_id` is a track id): a track's displacement is
    /// averaged over the first `canonical_frames` frames in which the person is seen, then kept
    /// as the track's canonical clothing and re-posed on every later frame's body. 0: every
    /// frame is dressed on its own.
    pub canonical_frames: usize,
}

/// What the displacement field falls back on where the image gives no outline target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PriorKind {
    Network,
    Constant,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        Self {
            body_model: "models/body/anny_notoes.safetensors".into(),
            max_displacement_m: 0.2,
            base_offset_m: 0.005,
            target_weight: 20.0,
            smoothness: 1.0,
            prior_weight: 0.05,
            iterations: 300,
            contour_cos: 0.4,
            bare_parts: vec!["hand".into()],
            depenetrate: true,
            margin_m: 0.002,
            prior: PriorKind::Network,
            prior_model: "models/generate/displacement_prior.onnx".into(),
            canonical_frames: 0,
        }
    }
}

/// What can go wrong before or while generating.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("generate: {0}")]
    Config(String),
    #[error("generate: cannot load the body model: {0}")]
    Model(String),
    #[error("generate: person {person}: {what}")]
    Person { person: u32, what: String },
    #[error("generate: {0}")]
    Render(String),
    #[error("generate: {0}")]
    PriorModel(#[from] troupe_nn::LoadError),
    #[error("generate: {0}")]
    PriorRun(#[from] troupe_nn::RunError),
}

/// One person as the stage receives them: the refined body in the camera frame and the mask.
#[derive(Debug, Clone, Copy)]
pub struct PersonInput<'a> {
    pub person_id: u32,
    /// The body's vertices (the body model's topology), camera frame, metres.
    pub vertices: &'a [[f32; 3]],
    /// The person's mask over the image (`camera.width x camera.height`, 0 or 255), if any.
    pub mask: Option<&'a [u8]>,
    /// Colour for a person of whom no pixel is seen.
    pub color: [u8; 4],
    /// A displacement fixed earlier (a tracked person's canonical clothing, [`TrackClothing`]):
    /// used as it is on this body instead of being fitted again.
    pub canonical: Option<&'a [f32]>,
}

/// The canonical clothing of tracked people: per (stream, track id), the displacement averaged
/// over the first `frames` frames in which the person was seen (outline targets found), then
/// fixed. A displacement over the body's vertices re-poses with the body, so the fixed one
/// dresses every later frame's body (the paper: one canonical clothed mesh per person, skinned).
#[derive(Debug, Clone, Default)]
pub struct TrackClothing {
    frames: usize,
    tracks: std::collections::HashMap<(u32, u32), (Vec<f32>, usize)>,
}

impl TrackClothing {
    pub fn new(frames: usize) -> Self {
        Self {
            frames,
            tracks: Default::default(),
        }
    }

    /// The track's canonical displacement, once it has been seen `frames` times.
    pub fn canonical(&self, stream: u32, track: u32) -> Option<&[f32]> {
        match self.tracks.get(&(stream, track)) {
            Some((mean, n)) if self.frames > 0 && *n >= self.frames => Some(mean),
            _ => None,
        }
    }

    /// Adds a frame's fitted clothing of a track that is not fixed yet; a person of whom nothing
    /// was seen does not count.
    pub fn add(&mut self, stream: u32, clothed: &Clothed) {
        if self.frames == 0 || clothed.targets == 0 || clothed.warning.is_some() {
            return;
        }
        let (sum, n) = self
            .tracks
            .entry((stream, clothed.person_id))
            .or_insert_with(|| (vec![0.0; clothed.displacement.len()], 0));
        if *n >= self.frames || sum.len() != clothed.displacement.len() {
            return;
        }
        for (s, d) in sum.iter_mut().zip(&clothed.displacement) {
            *s += d;
        }
        *n += 1;
        if *n == self.frames {
            let k = *n as f32;
            sum.iter_mut().for_each(|s| *s /= k);
        }
    }
}

/// The image the colours are sampled from: RGB8, the camera's size.
#[derive(Debug, Clone, Copy)]
pub struct Image<'a> {
    pub width: u32,
    pub height: u32,
    pub rgb: &'a [u8],
}

/// One person's clothed mesh (the body's triangles) and what went into it.
#[derive(Debug, Clone)]
pub struct Clothed {
    pub person_id: u32,
    pub positions: Vec<[f32; 3]>,
    pub colors: Vec<[u8; 4]>,
    /// Per vertex, the outward displacement along the body normal, metres.
    pub displacement: Vec<f32>,
    /// Contour targets found in the image.
    pub targets: usize,
    /// Share of vertices coloured from the image (the rest are spread from them).
    pub seen_share: f32,
    /// Vertices whose displacement was lowered to keep them out of another person.
    pub depenetrated: usize,
    /// Set when the person has no mask pixels: the mesh is the body prior alone.
    pub warning: Option<String>,
}

/// The loaded model pieces the stage needs, and its configuration.
pub struct Generator {
    pub config: GenerateConfig,
    faces: Vec<[u32; 3]>,
    /// Vertex neighbours, compressed: `neighbours[offsets[v]..offsets[v + 1]]`.
    offsets: Vec<u32>,
    neighbours: Vec<u32>,
    /// Per vertex: whether its part stays bare.
    bare: Vec<bool>,
    /// Per vertex: its contact region (the meshes' labels).
    pub vertex_regions: Vec<u16>,
    /// The displacement network, when `prior = "network"` (one session, run for all people of a
    /// frame in one batch).
    network: Option<Mutex<prior::DisplacementPrior>>,
}

impl Generator {
    /// Loads the body model named by `config` (relative paths against `root`).
    pub fn load(config: GenerateConfig, root: &std::path::Path) -> Result<Self, GenerateError> {
        check(&config)?;
        let path = root.join(&config.body_model);
        let model = BodyModel::load(&path)
            .map_err(|e| GenerateError::Model(format!("{}: {e}", path.display())))?;
        let regions = model.regions();
        let unknown: Vec<&String> = config
            .bare_parts
            .iter()
            .filter(|p| !regions.iter().any(|r| r.name.starts_with(p.as_str())))
            .collect();
        if !unknown.is_empty() {
            let names: Vec<&str> = regions.iter().map(|r| r.name.as_str()).collect();
            return Err(GenerateError::Config(format!(
                "bare_parts {unknown:?} name no region of the body model; its regions: {}",
                names.join(", ")
            )));
        }
        let bare_region: Vec<bool> = regions
            .iter()
            .map(|r| {
                config
                    .bare_parts
                    .iter()
                    .any(|p| r.name.starts_with(p.as_str()))
            })
            .collect();
        let vertex_regions: Vec<u16> = model.vertex_regions().iter().map(|&r| r as u16).collect();
        let bare = model
            .vertex_regions()
            .iter()
            .map(|&r| bare_region[r as usize])
            .collect();
        let network = match config.prior {
            PriorKind::Network => Some(Mutex::new(prior::DisplacementPrior::load(
                &root.join(&config.prior_model),
            )?)),
            PriorKind::Constant => None,
        };
        let mut generator = Self::from_parts(config, model.faces().to_vec(), bare, vertex_regions);
        generator.network = network;
        Ok(generator)
    }

    /// A generator over any closed mesh topology (`bare`: per vertex, kept at 0).
    pub fn from_parts(
        config: GenerateConfig,
        faces: Vec<[u32; 3]>,
        bare: Vec<bool>,
        vertex_regions: Vec<u16>,
    ) -> Self {
        let n = bare.len();
        let mut sets: Vec<Vec<u32>> = vec![Vec::new(); n];
        for t in &faces {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                sets[a as usize].push(b);
                sets[b as usize].push(a);
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::new();
        offsets.push(0);
        for mut s in sets {
            s.sort_unstable();
            s.dedup();
            neighbours.extend(s);
            offsets.push(neighbours.len() as u32);
        }
        Self {
            config,
            faces,
            offsets,
            neighbours,
            bare,
            vertex_regions,
            network: None,
        }
    }

    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    fn neighbours_of(&self, v: usize) -> &[u32] {
        &self.neighbours[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }

    /// The clothed meshes of everyone in one frame, in `people`'s order.
    pub fn generate(
        &self,
        camera: &PinholeCamera,
        image: Option<Image<'_>>,
        people: &[PersonInput<'_>],
    ) -> Result<Vec<Clothed>, GenerateError> {
        let n = self.bare.len();
        for p in people {
            if p.vertices.len() != n {
                return Err(GenerateError::Person {
                    person: p.person_id,
                    what: format!(
                        "its body has {} vertices, the body model {n}: feed generate the meshes of the same body model",
                        p.vertices.len()
                    ),
                });
            }
            let want = camera.width as usize * camera.height as usize;
            if let Some(m) = p.mask {
                if m.len() != want {
                    return Err(GenerateError::Person {
                        person: p.person_id,
                        what: format!(
                            "its mask has {} pixels, the camera {}x{}",
                            m.len(),
                            camera.width,
                            camera.height
                        ),
                    });
                }
            }
        }
        let bodies: Vec<TriMesh> = people
            .iter()
            .map(|p| {
                TriMesh::new(p.vertices.to_vec(), self.faces.clone())
                    .with_labels(self.vertex_regions.clone())
            })
            .collect();
        let normals: Vec<Vec<[f32; 3]>> = bodies.iter().map(|b| b.vertex_normals()).collect();
        let body_render = self.render(camera, &bodies)?;
        // an empty mask says nothing (the person is hidden or the segmentation missed them)
        let masks: Vec<Option<&[u8]>> = people
            .iter()
            .map(|p| p.mask.filter(|m| m.iter().any(|&v| v != 0)))
            .collect();
        let fitted: Vec<bool> = people.iter().map(|p| p.canonical.is_none()).collect();
        let priors = self.network_priors(camera, image, &masks, &bodies, &fitted)?;

        let out: Vec<Clothed> = people
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
            let targets = contour_targets(
                i,
                p.vertices,
                &normals[i],
                camera,
                &body_render,
                &masks,
                &self.config,
            );
            if let Some(fixed) = p.canonical.filter(|d| d.len() == n) {
                return Clothed {
                    person_id: p.person_id,
                    positions: displaced(p.vertices, &normals[i], fixed),
                    colors: Vec::new(),
                    displacement: fixed.to_vec(),
                    targets: 0,
                    seen_share: 0.0,
                    depenetrated: 0,
                    warning: None,
                };
            }
            let prior = priors.as_ref().and_then(|d| d[i].as_deref());
            let warning = match masks[i] {
                Some(_) => None,
                None if prior.is_some() => Some(format!(
                    "person {}: no visible mask pixels: its clothed mesh is the network's prior displacement of the body alone",
                    p.person_id
                )),
                None => Some(format!(
                    "person {}: no visible mask pixels: its clothed mesh is the body with the {:.1} cm cloth layer of the prior",
                    p.person_id,
                    self.config.base_offset_m * 100.0
                )),
            };
            let targets = self.median_filtered(&targets);
            let mut displacement = self.solve_displacement(&targets, prior);
            self.unfold(p.vertices, &normals[i], &mut displacement);
            Clothed {
                person_id: p.person_id,
                positions: displaced(p.vertices, &normals[i], &displacement),
                colors: Vec::new(),
                displacement,
                targets: targets.len(),
                seen_share: 0.0,
                depenetrated: 0,
                warning,
            }
            })
            .collect();
        let mut out = out;
        if self.config.depenetrate && people.len() > 1 {
            self.depenetrate(people, &normals, &mut out)?;
        }
        self.colour(camera, image, people, &mut out)?;
        Ok(out)
    }

    fn render(
        &self,
        camera: &PinholeCamera,
        meshes: &[TriMesh],
    ) -> Result<Rendering, GenerateError> {
        let refs: Vec<&TriMesh> = meshes.iter().collect();
        let options = RenderOptions {
            cull_back_faces: true,
            ..RenderOptions::default()
        };
        render(camera, &nalgebra::Isometry3::identity(), &refs, &options)
            .map_err(|e| GenerateError::Render(e.to_string()))
    }

    /// Each target replaced by the median of the targets on its vertex and on the vertices up to
    /// two edges away: a single ray that ran along a shadow or a stray mask blob does not make a
    /// bump.
    fn median_filtered(&self, targets: &[(u32, f32)]) -> Vec<(u32, f32)> {
        let mut at = vec![f32::NAN; self.bare.len()];
        for &(v, t) in targets {
            at[v as usize] = t;
        }
        let mut ring = Vec::new();
        targets
            .iter()
            .map(|&(v, _)| {
                ring.clear();
                ring.push(at[v as usize]);
                for &j in self.neighbours_of(v as usize) {
                    for &k in std::iter::once(&j).chain(self.neighbours_of(j as usize)) {
                        if k != v && !at[k as usize].is_nan() {
                            ring.push(at[k as usize]);
                        }
                    }
                }
                ring.sort_by(f32::total_cmp);
                (v, ring[ring.len() / 2])
            })
            .collect()
    }

    /// Lowers the displacement where the surface would fold over (a triangle turned more than
    /// about 70 degrees from the body's, as around a small concave part pushed far out), so that
    /// the clothed surface stays free of inverted triangles and inside/outside stays meaningful.
    fn unfold(&self, vertices: &[[f32; 3]], normals: &[[f32; 3]], d: &mut [f32]) {
        let normal = |p: &[[f32; 3]], t: &[u32; 3]| {
            let [a, b, c] = t.map(|i| p[i as usize]);
            let (u, v) = (sub(b, a), sub(c, a));
            [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ]
        };
        let body: Vec<[f32; 3]> = self.faces.iter().map(|t| normal(vertices, t)).collect();
        let mut shrink = vec![false; d.len()];
        let mut changed = false;
        for _ in 0..30 {
            let p = displaced(vertices, normals, d);
            shrink.iter_mut().for_each(|s| *s = false);
            let mut any = false;
            for (t, nb) in self.faces.iter().zip(&body) {
                let nc = normal(&p, t);
                let (lb, lc) = (dot(*nb, *nb).sqrt(), dot(nc, nc).sqrt());
                if dot(*nb, nc) < 0.35 * lb * lc {
                    for &v in t {
                        shrink[v as usize] = true;
                    }
                    any = true;
                }
            }
            if !any {
                break;
            }
            changed = true;
            for (x, &s) in d.iter_mut().zip(&shrink) {
                if s {
                    *x *= 0.7;
                }
            }
        }
        if changed {
            // The lowered vertices leave steps; smoothing that only ever lowers takes them out
            // without undoing the unfolding.
            for _ in 0..10 {
                for v in 0..d.len() {
                    let nb = self.neighbours_of(v);
                    if nb.is_empty() {
                        continue;
                    }
                    let mean = nb.iter().map(|&j| d[j as usize]).sum::<f32>() / nb.len() as f32;
                    d[v] = d[v].min(0.5 * (d[v] + mean));
                }
            }
        }
    }

    /// The network's prior displacement per person (`None` without the network; a person's
    /// entry `None` when not `wanted` or their body is not in front of the camera), clamped to
    /// `0..=max_displacement_m`.
    fn network_priors(
        &self,
        camera: &PinholeCamera,
        image: Option<Image<'_>>,
        masks: &[Option<&[u8]>],
        bodies: &[TriMesh],
        wanted: &[bool],
    ) -> Result<Option<Vec<Option<Vec<f32>>>>, GenerateError> {
        let Some(network) = &self.network else {
            return Ok(None);
        };
        let inputs: Vec<Option<Vec<u8>>> = (0..bodies.len())
            .into_par_iter()
            .map(|i| match wanted[i] {
                true => prior::person_input(camera, image, masks, bodies, i),
                false => Ok(None),
            })
            .collect::<Result<_, _>>()?;
        let batch: Vec<&[u8]> = inputs.iter().flatten().map(Vec::as_slice).collect();
        let mut predicted = network
            .lock()
            .map_err(|_| {
                GenerateError::Render("the displacement network's lock is poisoned".into())
            })?
            .predict(&batch, self.bare.len())?
            .into_iter();
        let max = self.config.max_displacement_m;
        Ok(Some(
            inputs
                .iter()
                .map(|input| {
                    input.as_ref()?;
                    let d = predicted.next()?;
                    Some(
                        d.iter()
                            .map(|x| {
                                if x.is_finite() {
                                    x.clamp(0.0, max)
                                } else {
                                    0.0
                                }
                            })
                            .collect(),
                    )
                })
                .collect(),
        ))
    }

    /// Gauss-Seidel on the displacement field's normal equations; `d0` per vertex is the prior's
    /// (the constant cloth layer when `None`).
    fn solve_displacement(&self, targets: &[(u32, f32)], d0: Option<&[f32]>) -> Vec<f32> {
        let c = &self.config;
        let n = self.bare.len();
        let mut weight = vec![0.0f32; n];
        let mut target = vec![0.0f32; n];
        for &(v, t) in targets {
            weight[v as usize] += c.target_weight;
            target[v as usize] += c.target_weight * t;
        }
        let prior: Vec<(f32, f32)> = self
            .bare
            .iter()
            .enumerate()
            .map(|(v, &b)| {
                if b {
                    (1e3, 0.0)
                } else {
                    (c.prior_weight, d0.map_or(c.base_offset_m, |d| d[v]))
                }
            })
            .collect();
        let mut d: Vec<f32> = prior.iter().map(|&(_, d0)| d0).collect();
        for _ in 0..c.iterations {
            for v in 0..n {
                let nb = self.neighbours_of(v);
                let sum: f32 = nb.iter().map(|&j| d[j as usize]).sum();
                let (mu, d0) = prior[v];
                let num = target[v] + c.smoothness * sum + mu * d0;
                let den = weight[v] + c.smoothness * nb.len() as f32 + mu;
                d[v] = num / den;
            }
        }
        for x in &mut d {
            *x = x.clamp(0.0, c.max_displacement_m);
        }
        d
    }

    /// Lowers displacements until no clothed vertex is inside (or within the margin of) another
    /// person's clothed surface; two rounds over every pair whose boxes meet.
    fn depenetrate(
        &self,
        people: &[PersonInput<'_>],
        normals: &[Vec<[f32; 3]>],
        out: &mut [Clothed],
    ) -> Result<(), GenerateError> {
        let margin = self.config.margin_m;
        for _round in 0..2 {
            for i in 0..out.len() {
                for j in 0..out.len() {
                    if i == j || !boxes_meet(&out[i].positions, &out[j].positions, margin) {
                        continue;
                    }
                    let other = TriMesh::new(out[j].positions.clone(), self.faces.clone());
                    let sdf = MeshSdf::new(&other).map_err(|e| GenerateError::Person {
                        person: out[j].person_id,
                        what: format!("its clothed mesh cannot be queried: {e}"),
                    })?;
                    let distances = sdf.signed_distances(&out[i].positions);
                    let mut changed = false;
                    for (v, &sd) in distances.iter().enumerate() {
                        if sd < margin && out[i].displacement[v] > 0.0 {
                            let lowered = (out[i].displacement[v] - (margin - sd)).max(0.0);
                            out[i].displacement[v] = lowered;
                            out[i].depenetrated += 1;
                            changed = true;
                        }
                    }
                    if changed {
                        self.unfold(people[i].vertices, &normals[i], &mut out[i].displacement);
                        out[i].positions =
                            displaced(people[i].vertices, &normals[i], &out[i].displacement);
                    }
                }
            }
        }
        Ok(())
    }

    /// Per-vertex colours: the image where the clothed vertex is seen inside its person's mask,
    /// spread over the mesh where it is not.
    fn colour(
        &self,
        camera: &PinholeCamera,
        image: Option<Image<'_>>,
        people: &[PersonInput<'_>],
        out: &mut [Clothed],
    ) -> Result<(), GenerateError> {
        let image = image.filter(|im| {
            im.width == camera.width
                && im.height == camera.height
                && im.rgb.len() == im.width as usize * im.height as usize * 3
        });
        let rendering = match image {
            Some(_) => {
                let meshes: Vec<TriMesh> = out
                    .iter()
                    .map(|c| TriMesh::new(c.positions.clone(), self.faces.clone()))
                    .collect();
                Some(self.render(camera, &meshes)?)
            }
            None => None,
        };
        out.par_iter_mut().enumerate().for_each(|(i, c)| {
            let n = c.positions.len();
            let mut known: Vec<Option<[f32; 3]>> = vec![None; n];
            if let (Some(im), Some(r)) = (image, rendering.as_ref()) {
                for (v, p) in c.positions.iter().enumerate() {
                    let Some(px) = pixel(camera, *p) else {
                        continue;
                    };
                    let seen = r.instance[px] as usize == i + 1 && r.depth[px] >= p[2] - 0.02;
                    let in_mask = people[i].mask.is_none_or(|m| m[px] != 0);
                    if seen && in_mask {
                        let rgb = &im.rgb[px * 3..px * 3 + 3];
                        known[v] = Some([rgb[0] as f32, rgb[1] as f32, rgb[2] as f32]);
                    }
                }
            }
            let seen = known.iter().filter(|k| k.is_some()).count();
            c.seen_share = seen as f32 / n.max(1) as f32;
            let fallback = {
                let col = people[i].color;
                [col[0] as f32, col[1] as f32, col[2] as f32]
            };
            let colours = self.spread(&known, fallback);
            c.colors = colours
                .iter()
                .map(|x| {
                    [
                        x[0].round() as u8,
                        x[1].round() as u8,
                        x[2].round() as u8,
                        255,
                    ]
                })
                .collect();
        });
        Ok(())
    }

    /// Fills the unknown entries of a per-vertex field: each takes the value of the nearest known
    /// vertex (breadth first over the mesh edges), then a few rounds of neighbour averaging (the
    /// known ones fixed) soften the seams. All `fallback` when none is known.
    fn spread(&self, known: &[Option<[f32; 3]>], fallback: [f32; 3]) -> Vec<[f32; 3]> {
        let mut f: Vec<Option<[f32; 3]>> = known.to_vec();
        let mut queue: std::collections::VecDeque<usize> =
            (0..f.len()).filter(|&v| f[v].is_some()).collect();
        if queue.is_empty() {
            return vec![fallback; known.len()];
        }
        while let Some(v) = queue.pop_front() {
            let value = f[v];
            for &j in self.neighbours_of(v) {
                if f[j as usize].is_none() {
                    f[j as usize] = value;
                    queue.push_back(j as usize);
                }
            }
        }
        let mut f: Vec<[f32; 3]> = f.into_iter().map(|x| x.unwrap_or(fallback)).collect();
        for _ in 0..COLOUR_SMOOTHING_SWEEPS {
            for v in 0..f.len() {
                let nb = self.neighbours_of(v);
                if known[v].is_some() || nb.is_empty() {
                    continue;
                }
                let mut s = [0.0f32; 3];
                for &j in nb {
                    for c in 0..3 {
                        s[c] += f[j as usize][c];
                    }
                }
                f[v] = s.map(|x| x / nb.len() as f32);
            }
        }
        f
    }
}

/// Neighbour-averaging rounds after the nearest-seen fill of the hidden colours.
const COLOUR_SMOOTHING_SWEEPS: usize = 20;

fn check(c: &GenerateConfig) -> Result<(), GenerateError> {
    let bad = |m: String| Err(GenerateError::Config(m));
    for (name, v) in [
        ("max_displacement_m", c.max_displacement_m),
        ("base_offset_m", c.base_offset_m),
        ("target_weight", c.target_weight),
        ("smoothness", c.smoothness),
        ("prior_weight", c.prior_weight),
        ("margin_m", c.margin_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(format!("{name} = {v}: give a number >= 0"));
        }
    }
    if c.base_offset_m > c.max_displacement_m {
        return bad(format!(
            "base_offset_m = {} is above max_displacement_m = {}: lower it",
            c.base_offset_m, c.max_displacement_m
        ));
    }
    if !(c.contour_cos > 0.0 && c.contour_cos < 1.0) {
        return bad(format!(
            "contour_cos = {}: give a number between 0 and 1 (0.4)",
            c.contour_cos
        ));
    }
    if c.smoothness + c.prior_weight <= 0.0 {
        return bad("smoothness and prior_weight are both 0: the field is undetermined away from the targets; give prior_weight > 0".into());
    }
    Ok(())
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn displaced(vertices: &[[f32; 3]], normals: &[[f32; 3]], d: &[f32]) -> Vec<[f32; 3]> {
    vertices
        .iter()
        .zip(normals)
        .zip(d)
        .map(|((p, n), &d)| [p[0] + d * n[0], p[1] + d * n[1], p[2] + d * n[2]])
        .collect()
}

/// Index of the pixel a camera-frame point projects into, `None` outside the image or behind.
fn pixel(camera: &PinholeCamera, p: [f32; 3]) -> Option<usize> {
    if p[2] <= 1e-3 {
        return None;
    }
    let q = camera.project(p);
    pixel_at(camera, q)
}

fn pixel_at(camera: &PinholeCamera, q: [f32; 2]) -> Option<usize> {
    let (u, v) = (q[0].floor(), q[1].floor());
    if u < 0.0 || v < 0.0 || u >= camera.width as f32 || v >= camera.height as f32 {
        return None;
    }
    Some(v as usize * camera.width as usize + u as usize)
}

fn boxes_meet(a: &[[f32; 3]], b: &[[f32; 3]], margin: f32) -> bool {
    let bound = |p: &[[f32; 3]]| {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for q in p {
            for k in 0..3 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        (lo, hi)
    };
    let ((alo, ahi), (blo, bhi)) = (bound(a), bound(b));
    (0..3).all(|k| alo[k] <= bhi[k] + margin && blo[k] <= ahi[k] + margin)
}

/// The contour targets of person `i`: `(vertex, displacement in metres)` (module docs, step 1).
fn contour_targets(
    i: usize,
    vertices: &[[f32; 3]],
    normals: &[[f32; 3]],
    camera: &PinholeCamera,
    render: &Rendering,
    masks: &[Option<&[u8]>],
    config: &GenerateConfig,
) -> Vec<(u32, f32)> {
    let Some(mask) = masks[i] else {
        return Vec::new();
    };
    let own = (i + 1) as u16;
    let others_mask = |px: usize| {
        masks
            .iter()
            .enumerate()
            .any(|(j, m)| j != i && m.is_some_and(|m| m[px] != 0))
    };
    const STEP: f32 = 0.75;
    let mut out = Vec::new();
    for (v, (&p, &n)) in vertices.iter().zip(normals).enumerate() {
        if p[2] <= 0.05 {
            continue;
        }
        let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let cos = (n[0] * p[0] + n[1] * p[1] + n[2] * p[2]) / len;
        if cos.abs() > config.contour_cos {
            continue;
        }
        let q = camera.project(p);
        let eps = 0.01;
        let q2 = camera.project([p[0] + eps * n[0], p[1] + eps * n[1], p[2] + eps * n[2]]);
        let (du, dv) = (q2[0] - q[0], q2[1] - q[1]);
        let dlen = (du * du + dv * dv).sqrt();
        if dlen < 1e-4 {
            continue;
        }
        let px_per_m = dlen / eps;
        let u = [du / dlen, dv / dlen];
        let at = |s: f32| pixel_at(camera, [q[0] + u[0] * s, q[1] + u[1] * s]);
        // The vertex must be seen: its pixel (or the one just inside) is this body, not something
        // nearer.
        let Some(here) = at(-STEP).or_else(|| at(0.0)) else {
            continue;
        };
        if render.instance[here] != own || render.depth[here] < p[2] - 0.05 {
            continue;
        }
        // Phase 1: the body's rendered edge, a few pixels out at most.
        let mut s0 = None;
        let mut s = 0.0;
        while s <= 6.0 {
            match at(s) {
                None => break,
                Some(px) if render.instance[px] != own => {
                    s0 = Some(s);
                    break;
                }
                Some(_) => s += STEP,
            }
        }
        let Some(s0) = s0 else { continue };
        // Phase 2: on to where the mask ends.
        let max_px = config.max_displacement_m * px_per_m;
        let mut s = s0;
        let target = loop {
            let Some(px) = at(s) else { break None };
            if mask[px] == 0 {
                break if others_mask(px) {
                    None
                } else {
                    Some((s - s0) / px_per_m)
                };
            }
            if s > s0 + STEP && render.instance[px] == own {
                break Some((s - s0) / (2.0 * px_per_m));
            }
            if s - s0 >= max_px {
                break Some(config.max_displacement_m);
            }
            s += STEP;
        };
        if let Some(t) = target {
            out.push((v as u32, t.min(config.max_displacement_m)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> PinholeCamera {
        PinholeCamera {
            fx: 500.0,
            fy: 500.0,
            cx: 128.0,
            cy: 128.0,
            width: 256,
            height: 256,
        }
    }

    /// A disc mask of `radius_px` around the image centre.
    fn disc(radius_px: f32) -> Vec<u8> {
        let mut m = vec![0u8; 256 * 256];
        for v in 0..256 {
            for u in 0..256 {
                let (x, y) = (u as f32 + 0.5 - 128.0, v as f32 + 0.5 - 128.0);
                if (x * x + y * y).sqrt() <= radius_px {
                    m[v * 256 + u] = 255;
                }
            }
        }
        m
    }

    fn person<'a>(
        id: u32,
        vertices: &'a [[f32; 3]],
        mask: &'a [u8],
        color: [u8; 4],
    ) -> PersonInput<'a> {
        PersonInput {
            person_id: id,
            vertices,
            mask: Some(mask),
            color,
            canonical: None,
        }
    }

    fn sphere_generator(config: GenerateConfig) -> (Generator, TriMesh) {
        let sphere = TriMesh::icosphere(0.2, 12).translated([0.0, 0.0, 2.0]);
        let n = sphere.positions.len();
        let g = Generator::from_parts(config, sphere.triangles.clone(), vec![false; n], vec![0; n]);
        (g, sphere)
    }

    #[test]
    fn a_sphere_grows_to_its_wider_mask() {
        // the constant prior at the weight measured best for it (the default is the network's)
        let (g, sphere) = sphere_generator(GenerateConfig {
            prior_weight: 0.005,
            ..GenerateConfig::default()
        });
        // The sphere of 0.2 m at 2 m covers a disc of about 50 px; the mask is 10 px wider, which
        // is 10 / 500 * 2 = 4 cm at that depth.
        let mask = disc(60.0);
        let out = g
            .generate(
                &camera(),
                None,
                &[person(0, &sphere.positions, &mask, [1, 2, 3, 255])],
            )
            .unwrap();
        let c = &out[0];
        assert!(c.targets > 100, "{} targets", c.targets);
        let mean = c.displacement.iter().sum::<f32>() / c.displacement.len() as f32;
        // the outline sits a little nearer than the centre, so a bit more than 4 cm
        assert!((0.03..0.06).contains(&mean), "mean displacement {mean}");
        // the whole surface moved out, the back too (spread from the outline)
        let min = c.displacement.iter().cloned().fold(f32::INFINITY, f32::min);
        assert!(min > 0.02, "least displacement {min}");
        // the same topology: still closed
        assert!(TriMesh::new(c.positions.clone(), g.faces().to_vec()).is_closed());
        // no image: the person's colour everywhere
        assert!(c.colors.iter().all(|&k| k == [1, 2, 3, 255]));
    }

    #[test]
    fn a_mask_no_wider_than_the_body_leaves_the_cloth_layer() {
        let (g, sphere) = sphere_generator(GenerateConfig::default());
        let mask = disc(49.0);
        let out = g
            .generate(
                &camera(),
                None,
                &[person(0, &sphere.positions, &mask, [0; 4])],
            )
            .unwrap();
        let max = out[0].displacement.iter().cloned().fold(0.0, f32::max);
        assert!(max < 0.01, "largest displacement {max}");
        assert!(out[0].warning.is_none());
    }

    #[test]
    fn no_mask_pixels_gives_the_prior_with_a_warning() {
        let (g, sphere) = sphere_generator(GenerateConfig::default());
        let mask = vec![0u8; 256 * 256];
        let out = g
            .generate(
                &camera(),
                None,
                &[person(4, &sphere.positions, &mask, [0; 4])],
            )
            .unwrap();
        let w = out[0].warning.as_deref().unwrap();
        assert!(w.contains("person 4: no visible mask pixels"), "{w}");
        assert_eq!(out[0].targets, 0);
        for &d in &out[0].displacement {
            assert!((d - 0.005).abs() < 1e-4, "{d}");
        }
    }

    #[test]
    fn a_mask_edge_shared_with_another_person_says_nothing() {
        let (g, sphere) = sphere_generator(GenerateConfig::default());
        let mask = disc(60.0);
        // the other person's mask is the ring beyond: every ray ends on it
        let other: Vec<u8> = disc(120.0)
            .iter()
            .zip(&mask)
            .map(|(&a, &b)| if b == 0 { a } else { 0 })
            .collect();
        // the other person stands behind, mostly hidden
        let far = TriMesh::icosphere(0.2, 12).translated([0.0, 0.0, 9.0]);
        let out = g
            .generate(
                &camera(),
                None,
                &[
                    person(0, &sphere.positions, &mask, [0; 4]),
                    person(1, &far.positions, &other, [0; 4]),
                ],
            )
            .unwrap();
        assert_eq!(out[0].targets, 0);
    }

    #[test]
    fn two_people_grown_into_each_other_are_pushed_apart() {
        let (g, _) = sphere_generator(GenerateConfig::default());
        let a = TriMesh::icosphere(0.2, 12).translated([-0.21, 0.0, 2.0]);
        let b = TriMesh::icosphere(0.2, 12).translated([0.21, 0.0, 2.0]);
        // each mask 10 px wider than its sphere: 4 cm each, into a 2 cm gap
        let shifted = |dx: f32| {
            let mut m = vec![0u8; 256 * 256];
            for v in 0..256 {
                for u in 0..256 {
                    let (x, y) = (u as f32 + 0.5 - 128.0 - dx, v as f32 + 0.5 - 128.0);
                    if (x * x + y * y).sqrt() <= 60.0 {
                        m[v * 256 + u] = 255;
                    }
                }
            }
            m
        };
        let (ma, mb) = (shifted(-52.5), shifted(52.5));
        let out = g
            .generate(
                &camera(),
                None,
                &[
                    person(0, &a.positions, &ma, [0; 4]),
                    person(1, &b.positions, &mb, [0; 4]),
                ],
            )
            .unwrap();
        assert!(out[0].depenetrated > 0 && out[1].depenetrated > 0);
        let sdf =
            MeshSdf::new(&TriMesh::new(out[1].positions.clone(), g.faces().to_vec())).unwrap();
        let inside = out[0]
            .positions
            .iter()
            .filter(|&&p| sdf.signed_distance(p) < -0.005)
            .count();
        assert_eq!(inside, 0, "vertices deeper than 5 mm inside the other");
    }

    #[test]
    fn a_track_keeps_the_mean_of_its_first_frames_and_reposes_it() {
        let (g, sphere) = sphere_generator(GenerateConfig::default());
        let cam = camera();
        let mut tracks = TrackClothing::new(2);
        let mut seen = Vec::new();
        for radius in [40.0, 50.0] {
            let mask = disc(radius);
            let p = person(7, &sphere.positions, &mask, [1, 2, 3, 255]);
            let out = g.generate(&cam, None, &[p]).unwrap();
            assert!(tracks.canonical(0, 7).is_none());
            tracks.add(0, &out[0]);
            seen.push(out[0].displacement.clone());
        }
        let fixed = tracks.canonical(0, 7).unwrap().to_vec();
        for (v, d) in fixed.iter().enumerate() {
            assert!((d - 0.5 * (seen[0][v] + seen[1][v])).abs() < 1e-6);
        }
        assert!(tracks.canonical(1, 7).is_none(), "another stream's track");
        // a later frame: the body has moved; the clothing moves with it, whatever the mask says
        let moved: Vec<[f32; 3]> = sphere
            .positions
            .iter()
            .map(|p| [p[0] + 0.1, p[1], p[2]])
            .collect();
        let mask = disc(10.0);
        let mut p = person(7, &moved, &mask, [1, 2, 3, 255]);
        p.canonical = tracks.canonical(0, 7);
        let out = g.generate(&cam, None, &[p]).unwrap();
        assert_eq!(out[0].displacement, fixed);
        assert_eq!(out[0].targets, 0);
        let normals = TriMesh::new(moved.clone(), g.faces().to_vec()).vertex_normals();
        for v in 0..moved.len() {
            for k in 0..3 {
                let want = moved[v][k] + fixed[v] * normals[v][k];
                assert!((out[0].positions[v][k] - want).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn bad_config_is_named() {
        let c = GenerateConfig {
            contour_cos: 1.5,
            ..GenerateConfig::default()
        };
        let e = check(&c).unwrap_err().to_string();
        assert!(e.contains("contour_cos = 1.5"), "{e}");
    }
}
