//! One frame of the stage: People + Contacts in, groups of touching people refined, People and
//! posed body meshes out.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, Vector3};
use troupe_body::{BodyModel, BodyParams};
use troupe_schemas::{Contacts, MeshKind, MeshesBuf, People, PersonRecord, REGION_COUNT};

use crate::config::{RefineConfig, SignatureWeighting};
use crate::objective::{
    normalise_by_faces, region_pair_faces, Objective, ObjectiveError, PairSignature, PoseEnergy,
    SignatureEntry, Topology,
};
use crate::solve::{refine_group_with, GroupResult};

/// The command that makes the body model files (from the repository root).
pub const BODY_MODEL_COMMAND: &str = "tools/export_body_model.py (see models/body/README.md)";

/// Why the stage could not start or refine a frame.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    #[error("body model file {} not found. Fix: make it with {BODY_MODEL_COMMAND}, or set refine.body_model", path.display())]
    BodyModelMissing { path: PathBuf },
    #[error("body model {}: {source}", path.display())]
    BodyModel {
        path: PathBuf,
        source: troupe_body::LoadError,
    },
    #[error("body model {}: topology '{found}' has {vertices} vertices; refine needs the 12,272-vertex 'notoes' body (models/body/anny_notoes.safetensors)", path.display())]
    WrongTopology {
        path: PathBuf,
        found: String,
        vertices: usize,
    },
    #[error("translation body model {}: {why}. Fix: point refine.translation_body_model at a coarser topology of {} (e.g. models/body/anny_notoes_collapse10pc.safetensors), or set it to null", path.display(), body.display())]
    TranslationBody {
        path: PathBuf,
        body: PathBuf,
        why: String,
    },
    #[error("config: {0}")]
    Config(String),
    #[error("People message: {0}")]
    People(String),
    #[error("Contacts message: pair {pair} names person {person_id}, which is not in the frame's People")]
    UnknownPerson { pair: usize, person_id: u32 },
    #[error("refining group {group}: {source}")]
    Objective {
        group: usize,
        source: ObjectiveError,
    },
    #[error("posing person {person}: {source}")]
    Pose {
        person: usize,
        source: troupe_body::ParamsError,
    },
}

/// A group of people refined together: a connected component of the touching pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// Indices into the frame's People, ascending.
    pub members: Vec<usize>,
    /// Signatures with `a`, `b` indices into `members`.
    pub pairs: Vec<PairSignature>,
}

/// The outcome of one group.
#[derive(Debug, Clone)]
pub struct GroupOutcome {
    pub group: Group,
    pub result: GroupResult,
}

/// Everything one frame produced.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// The refined records (untouched people copied bit for bit).
    pub persons: Vec<PersonRecord>,
    /// `people x bones x 3` refined bone rotations (untouched people copied).
    pub bone_rotations: Vec<f32>,
    /// Posed `notoes` vertices per person before and after (camera frame).
    pub vertices_before: Vec<Vec<[f32; 3]>>,
    pub vertices_after: Vec<Vec<[f32; 3]>>,
    pub groups: Vec<GroupOutcome>,
    pub total_ms: f64,
}

enum PriorSource<'n> {
    Given(Option<Box<dyn PoseEnergy>>),
    FromConfig(&'n mut Vec<String>),
}

/// The loaded body model and prior and the constants of the refinement.
pub struct Refiner {
    pub config: RefineConfig,
    pub model: BodyModel,
    pub topology: Topology,
    pub prior: Option<Box<dyn PoseEnergy>>,
    /// Phase 1's body (`translation_body_model`) and its topology.
    pub translation_body: Option<(BodyModel, Topology)>,
    /// d root joint / d translation parameter (the root joint is PersonRecord::translation).
    root_from_translation: Matrix3<f64>,
}

pub use troupe_schemas::person_color;

impl Refiner {
    /// Loads the model named by `config` (paths relative to `root`) and uses `prior` for L_gmm
    /// (`None`: L_gmm = 0).
    pub fn new(
        config: RefineConfig,
        root: &Path,
        prior: Option<Box<dyn PoseEnergy>>,
    ) -> Result<Self, RefineError> {
        Self::with_prior(config, root, PriorSource::Given(prior))
    }

    /// Loads the model and the prior named by `config` (paths relative to `root`); a prior that
    /// cannot be used turns L_gmm off, with the reason pushed onto `notes`.
    pub fn load(
        config: RefineConfig,
        root: &Path,
        notes: &mut Vec<String>,
    ) -> Result<Self, RefineError> {
        Self::with_prior(config, root, PriorSource::FromConfig(notes))
    }

    fn with_prior(
        config: RefineConfig,
        root: &Path,
        prior: PriorSource<'_>,
    ) -> Result<Self, RefineError> {
        check(&config)?;
        let path = root.join(&config.body_model);
        if !path.is_file() {
            return Err(RefineError::BodyModelMissing { path });
        }
        let model = BodyModel::load(&path).map_err(|source| RefineError::BodyModel {
            path: path.clone(),
            source,
        })?;
        if model.topology() != "notoes" {
            return Err(RefineError::WrongTopology {
                path,
                found: model.topology().to_string(),
                vertices: model.vertex_count(),
            });
        }
        let root_from_translation = model.root_from_translation();
        let topology = Topology::new(&model);
        let translation_body = match &config.translation_body_model {
            None => None,
            Some(name) => {
                let coarse_path = root.join(name);
                let fail = |why: String| RefineError::TranslationBody {
                    path: coarse_path.clone(),
                    body: path.clone(),
                    why,
                };
                if !coarse_path.is_file() {
                    return Err(fail(format!("not found ({BODY_MODEL_COMMAND} makes it)")));
                }
                let coarse = BodyModel::load(&coarse_path).map_err(|e| fail(e.to_string()))?;
                if coarse.parameter_count() != model.parameter_count()
                    || coarse.regions().len() != model.regions().len()
                {
                    return Err(fail(format!(
                        "{} parameters and {} regions, the body has {} and {}",
                        coarse.parameter_count(),
                        coarse.regions().len(),
                        model.parameter_count(),
                        model.regions().len()
                    )));
                }
                let coarse_topology = Topology::new(&coarse);
                Some((coarse, coarse_topology))
            }
        };
        let prior = match prior {
            PriorSource::Given(p) => p,
            PriorSource::FromConfig(notes) => {
                let (p, note) = load_prior(&root.join(&config.prior), &model);
                notes.extend(note);
                p
            }
        };
        Ok(Self {
            config,
            model,
            topology,
            prior,
            translation_body,
            root_from_translation,
        })
    }

    /// Body parameters of a People record (the record's translation is the root joint).
    pub fn params_of(&self, record: &PersonRecord, bones: &[[f32; 3]]) -> BodyParams {
        let root = Vector3::from(record.translation.map(f64::from));
        // a rotation: its inverse is its transpose
        let t = self.root_from_translation.transpose() * root;
        BodyParams {
            shape: record.shape.iter().map(|&s| s as f64).collect(),
            global_rotation: record.global_rotation.map(f64::from),
            body_pose: bones.iter().map(|r| r.map(f64::from)).collect(),
            translation: [t.x, t.y, t.z],
        }
    }

    /// `record` with the refined parameters (everything else copied).
    pub fn record_of(&self, record: &PersonRecord, params: &BodyParams) -> PersonRecord {
        let root = self.root_from_translation * Vector3::from(params.translation);
        let mut out = *record;
        out.translation = [root.x as f32, root.y as f32, root.z as f32];
        out.global_rotation = params.global_rotation.map(|v| v as f32);
        for (k, s) in params.shape.iter().enumerate().take(6) {
            out.shape[k] = *s as f32;
        }
        out
    }

    /// `pairs` (normalised to `self.model`'s region sizes when `contact_mean`) normalised to
    /// `other`'s instead.
    fn renormalised(&self, pairs: &[PairSignature], other: &BodyModel) -> Vec<PairSignature> {
        let mut pairs = pairs.to_vec();
        if self.config.contact_mean {
            for p in &mut pairs {
                for e in &mut p.entries {
                    e.weight *= region_pair_faces(&self.model, e);
                }
                normalise_by_faces(other, &mut p.entries);
            }
        }
        pairs
    }

    /// Signature entries of pair `i` after the threshold and weighting.
    fn entries(&self, contacts: &Contacts, i: usize) -> Vec<SignatureEntry> {
        let sig = contacts.signature_of(i);
        let mut entries = Vec::new();
        for ra in 0..REGION_COUNT {
            for rb in 0..REGION_COUNT {
                let p = sig[ra * REGION_COUNT + rb];
                if p >= self.config.signature_threshold && p > 0.0 {
                    entries.push(SignatureEntry {
                        region_a: ra as u8,
                        region_b: rb as u8,
                        weight: match self.config.signature_weighting {
                            SignatureWeighting::Threshold => 1.0,
                            SignatureWeighting::Probability => p as f64,
                        },
                    });
                }
            }
        }
        if self.config.contact_mean {
            normalise_by_faces(&self.model, &mut entries);
        }
        entries
    }

    /// The groups of people to refine: pairs at or above the probability threshold with at least
    /// one signature entry, joined into connected components.
    pub fn groups(
        &self,
        persons: &[PersonRecord],
        contacts: &Contacts,
    ) -> Result<Vec<Group>, RefineError> {
        let index = |pair: usize, id: u32| {
            persons
                .iter()
                .position(|p| p.person_id == id)
                .ok_or(RefineError::UnknownPerson {
                    pair,
                    person_id: id,
                })
        };
        let n = persons.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        let mut pairs = Vec::new();
        for (k, rec) in contacts.pairs.iter().enumerate() {
            if rec.probability < self.config.pair_threshold {
                continue;
            }
            let (a, b) = (index(k, rec.person_a)?, index(k, rec.person_b)?);
            if a == b {
                continue;
            }
            let entries = self.entries(contacts, k);
            if entries.is_empty() {
                continue;
            }
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            parent[ra] = rb;
            pairs.push((a, b, entries));
        }
        let mut groups: Vec<Group> = Vec::new();
        let mut root_of_group: Vec<usize> = Vec::new();
        for (a, b, entries) in pairs {
            let r = find(&mut parent, a);
            let g = match root_of_group.iter().position(|&x| x == r) {
                Some(g) => g,
                None => {
                    root_of_group.push(r);
                    groups.push(Group {
                        members: (0..n).filter(|&i| find(&mut parent, i) == r).collect(),
                        pairs: Vec::new(),
                    });
                    groups.len() - 1
                }
            };
            let local = |i: usize| groups[g].members.iter().position(|&m| m == i).unwrap_or(0);
            let (la, lb) = (local(a), local(b));
            groups[g].pairs.push(PairSignature {
                a: la,
                b: lb,
                entries,
            });
        }
        groups.sort_by_key(|g| g.members[0]);
        Ok(groups)
    }

    fn pose_f32(&self, person: usize, params: &BodyParams) -> Result<Vec<[f32; 3]>, RefineError> {
        Ok(self
            .model
            .pose(params)
            .map_err(|source| RefineError::Pose { person, source })?
            .vertices
            .iter()
            .map(|v| v.map(|x| x as f32))
            .collect())
    }

    /// Refines one frame.
    pub fn refine(&self, people: &People, contacts: &Contacts) -> Result<FrameOutput, RefineError> {
        let start = Instant::now();
        let n = people.persons.len();
        let bones = people.info.bone_count as usize;
        if n > 0 && bones != self.model.body_bones().len() {
            return Err(RefineError::People(format!(
                "bone_count {bones}, but the body model has {} body bones",
                self.model.body_bones().len()
            )));
        }
        if people.bone_rotations.len() != n * bones * 3 {
            return Err(RefineError::People(format!(
                "{} bone rotation values for {n} people x {bones} bones",
                people.bone_rotations.len()
            )));
        }
        let initial: Vec<BodyParams> = (0..n)
            .map(|i| self.params_of(&people.persons[i], people.bone_rotations_of(i)))
            .collect();
        let groups = self.groups(people.persons, contacts)?;
        let mut persons = people.persons.to_vec();
        let mut bone_rotations = people.bone_rotations.to_vec();
        let mut vertices_before = Vec::with_capacity(n);
        for (i, p) in initial.iter().enumerate() {
            vertices_before.push(self.pose_f32(i, p)?);
        }
        let mut vertices_after = vertices_before.clone();
        let mut outcomes = Vec::new();
        for (gi, group) in groups.into_iter().enumerate() {
            let members: Vec<BodyParams> =
                group.members.iter().map(|&m| initial[m].clone()).collect();
            let translation_objective = self.translation_body.as_ref().map(|(coarse, topology)| {
                self.config.configure(Objective::new(
                    coarse,
                    topology,
                    self.prior.as_deref(),
                    members.clone(),
                    self.renormalised(&group.pairs, coarse),
                    self.config.weights,
                ))
            });
            let objective = self.config.configure(Objective::new(
                &self.model,
                &self.topology,
                self.prior.as_deref(),
                members,
                group.pairs.clone(),
                self.config.weights,
            ));
            let result = refine_group_with(
                &objective,
                translation_objective.as_ref(),
                &self.config.solve,
            )
            .map_err(|source| RefineError::Objective { group: gi, source })?;
            if !result.kept_initial {
                for (k, &m) in group.members.iter().enumerate() {
                    let p = &result.params[k];
                    persons[m] = self.record_of(&people.persons[m], p);
                    for (b, r) in p.body_pose.iter().enumerate() {
                        for d in 0..3 {
                            bone_rotations[(m * bones + b) * 3 + d] = r[d] as f32;
                        }
                    }
                    vertices_after[m] = self.pose_f32(m, p)?;
                }
            }
            outcomes.push(GroupOutcome { group, result });
        }
        Ok(FrameOutput {
            persons,
            bone_rotations,
            vertices_before,
            vertices_after,
            groups: outcomes,
            total_ms: start.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// The Meshes message of the refined bodies: one `notoes` body per person, kind Body, region
    /// labels, the preprocess colours.
    pub fn meshes(&self, persons: &[PersonRecord], vertices: &[Vec<[f32; 3]>]) -> MeshesBuf {
        let labels: Vec<u16> = self
            .model
            .vertex_regions()
            .iter()
            .map(|&r| r as u16)
            .collect();
        let mut m = MeshesBuf::default();
        for (p, v) in persons.iter().zip(vertices) {
            // by id: a tracked person keeps their colour across frames
            m.push(
                p.person_id,
                MeshKind::Body,
                person_color(p.person_id as usize),
                v,
                self.model.faces(),
                Some(&labels),
                None,
            );
        }
        m
    }
}

fn check(c: &RefineConfig) -> Result<(), RefineError> {
    let bad = |m: String| Err(RefineError::Config(m));
    let w = &c.weights;
    for (name, v) in [
        ("weights.contact", w.contact),
        ("weights.penetration", w.penetration),
        ("weights.prior", w.prior),
        ("weights.regularisation", w.regularisation),
        ("weights.shape_regularisation", w.shape_regularisation),
        ("distance_floor_m", c.solve.distance_floor_m),
        ("initial_damping", c.solve.initial_damping),
        ("contact_tolerance_m", c.contact_tolerance_m),
    ] {
        if !v.is_finite() || v < 0.0 {
            return bad(format!("{name} = {v} must be a finite number >= 0"));
        }
    }
    if c.solve.distance_floor_m <= 0.0 {
        return bad("distance_floor_m must be positive (e.g. 0.005)".into());
    }
    for (name, v) in [
        ("pair_threshold", c.pair_threshold),
        ("signature_threshold", c.signature_threshold),
    ] {
        if !(0.0..=1.0).contains(&v) {
            return bad(format!("{name} = {v} must be in [0, 1]"));
        }
    }
    if !(c.contact_share > 0.0 && c.contact_share <= 1.0) {
        return bad(format!(
            "contact_share = {} must be in (0, 1] (1: every face centre, the paper)",
            c.contact_share
        ));
    }
    Ok(())
}

impl PoseEnergy for troupe_body::prior::PosePrior {
    fn dim(&self) -> usize {
        troupe_body::prior::PosePrior::dim(self)
    }
    fn energy(&self, pose: &[f64]) -> (f64, Vec<f64>) {
        troupe_body::prior::PosePrior::energy(self, pose)
    }
    fn residuals(&self, pose: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
        Some(troupe_body::prior::PosePrior::residuals(self, pose))
    }
}

/// L_gmm's prior (`troupe_body::prior::PosePrior`) from `path`, checked against `model`'s bones.
/// Returns `None` with the reason when it cannot be used (L_gmm is then 0 and the stage says so).
pub fn load_prior(path: &Path, model: &BodyModel) -> (Option<Box<dyn PoseEnergy>>, Option<String>) {
    if !path.is_file() {
        return (
            None,
            Some(format!(
                "L_gmm is off: pose prior {} not found (set refine.prior)",
                path.display()
            )),
        );
    }
    let prior =
        troupe_body::prior::PosePrior::load(path).and_then(|p| p.check_bones(model).map(|()| p));
    match prior {
        Ok(p) => (Some(Box::new(p)), None),
        Err(e) => (None, Some(format!("L_gmm is off: {e}"))),
    }
}

/// The stderr line of one frame: people, groups, iterations, L_opt and each term before -> after,
/// penetration share before -> after, time.
pub fn summary(frame_index: u64, people: &People, out: &FrameOutput) -> String {
    let mut s = format!(
        "info: frame {frame_index}: {} people, {} group(s) refined in {:.0} ms",
        people.persons.len(),
        out.groups.len(),
        out.total_ms
    );
    for (g, o) in out.groups.iter().enumerate() {
        let r = &o.result;
        let ids: Vec<String> = o
            .group
            .members
            .iter()
            .map(|&m| people.persons[m].person_id.to_string())
            .collect();
        let n1 = r
            .iterations
            .iter()
            .filter(|i| i.phase == crate::solve::Phase::Translation)
            .count();
        s.push_str(&format!(
            "\n  group {g} (people {}): {} + {} iterations, L_opt {:.4} -> {:.4} (L_contact {:.4} -> {:.4}, L_penet {:.4} -> {:.4}, L_gmm {:.4} -> {:.4}, L_reg {:.5} -> {:.5}), penetration share (> 5 mm) {:.2} % -> {:.2} %, {:.0} ms{}",
            ids.join(", "),
            n1,
            r.iterations.len() - n1,
            r.l_opt_before,
            r.l_opt_after,
            r.before.contact,
            r.after.contact,
            r.before.penetration,
            r.after.penetration,
            r.before.prior,
            r.after.prior,
            r.before.regularisation,
            r.after.regularisation,
            100.0 * r.deep_share_before,
            100.0 * r.deep_share_after,
            r.timings.total_ms,
            if r.kept_initial {
                " (input kept: the optimum was not lower in L_opt)"
            } else {
                ""
            }
        ));
    }
    s
}
