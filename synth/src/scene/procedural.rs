//! The `contact` category: interactions composed procedurally, with exact truth.
//!
//! Two (in 20 % of scenes three) people get poses drawn from the shipped pose prior
//! (`models/prior/pose_gmm.safetensors`, a Gaussian mixture fitted on CMU motion capture):
//! a component by weight, then `mu_k + U_k^-T z` with `P_k = U_k U_k^T` and `z` normal, scaled by
//! [`TEMPERATURE`]; samples with an energy above the training poses' 95th percentile, a knee or
//! elbow bent backwards, or a sunken pelvis (sitting in the air) are drawn again. The raw mocap
//! is not needed.
//!
//! Each pair is a receiver (placed first) and an actor (moved). A contact kind
//! ([`ContactKind`]) picks a point of the receiver's body (shoulder, back, waist, arm, chest,
//! or a meeting point of the hands), turns and places the actor so that the point is within
//! reach, bends the actor's arm onto it (two-bone inverse kinematics: the elbow hinge for the
//! distance, the upper arm for the direction, the elbow kept low and outside), then moves the
//! actor along its approach direction to the smallest distance at which the bodies
//! interpenetrate by at most [`MAX_PENETRATION`] (the `close` category's bisection). Body kinds
//! (back to back, side by side, front to back) skip the arm and stand with half the stride. A
//! hug opens both people's arms, moves the actor in until the torsos touch, wraps both pairs of
//! arms to the other's back (one pair high, one low) and opens any arm that cuts into the other
//! just enough (bisection). The truth is whatever the contact definition then finds; a
//! composition whose intended contact is missing (the actor's hand on the kind's regions; for
//! body kinds and hugs, any upper-body pair) or whose bodies interpenetrate by more than
//! [`MAX_PENETRATION`] (every vertex tested) is drawn again: new people, poses and targets, the
//! same kinds for [`KEEP_KIND_TRIES`] tries, then new kinds, then body kinds for the last two of
//! [`COMPOSE_TRIES`].
//!
//! Hard negatives ([`NEGATIVE_SHARE`] of scenes, no hugs): the same compositions, with every
//! actor moved further out along its approach direction until its closest distance to the
//! people placed before it is a drawn gap of 2-20 cm: a hand hovering near a shoulder, two backs
//! a few cm apart. A negative with any contact is drawn again.
//!
//! The group is turned about the vertical so that the first pair is seen from the side, more or
//! less (within +-0.5 rad; the camera adds its own +-60 degrees).

use std::f64::consts::PI;
use std::path::Path;

use nalgebra::{DMatrix, DVector, Rotation3, Unit, Vector3};
use safetensors::SafeTensors;
use troupe_body::prior::{Hinge, PosePrior};
use troupe_body::BodyModel;

use super::{rot_z, Generator, Placed, PoseSpec, Side, Solid, MAX_PENETRATION};
use crate::rng::Rng;
use crate::SynthError;

/// Scale of the prior's standard normal draws (1 samples the mixture itself; lower keeps the
/// poses nearer the mocap, whose energies are far below those of full-dimension samples).
pub const TEMPERATURE: f64 = 0.8;
/// Largest accepted prior energy: the 95th percentile of the training poses' energies (the
/// prior file's `report`).
pub const MAX_ENERGY: f64 = 37.6;
/// Largest accepted bend of a knee or elbow backwards beyond straight (radians).
pub const MAX_HYPEREXTENSION: f64 = 0.15;
/// Share of scenes that are hard negatives (close, not touching).
pub const NEGATIVE_SHARE: f64 = 0.28;
/// Share of scenes with a third person (in contact with one of the first two, or, in a
/// negative scene, near them).
pub const THREE_SHARE: f64 = 0.2;
/// Compositions tried per scene before the last one is kept.
pub const COMPOSE_TRIES: u32 = 12;
/// Largest turn of a wrist that puts a palm towards a surface (radians).
pub const MAX_WRIST_TURN: f64 = 1.2;
/// Largest wrist rotation left by that turn (radians).
pub const MAX_WRIST: f64 = 1.4;
/// Tries that keep the scene's first drawn kinds.
pub const KEEP_KIND_TRIES: u32 = 4;
/// Adjustments tried to free a hug from interpenetration.
const HUG_STEPS: usize = 4;
/// Gaps of the hard negatives (closest distance between the bodies, metres).
pub const NEGATIVE_GAP_M: (f64, f64) = (0.02, 0.20);

/// The shipped prior as a sampler.
pub struct PoseSampler {
    prior: PosePrior,
    hinges: Vec<Hinge>,
    cumulative: Vec<f64>,
    means: Vec<DVector<f64>>,
    /// `U_k^-T` per component (the covariance is `U_k^-T U_k^-1`).
    factors: Vec<DMatrix<f64>>,
}

impl PoseSampler {
    /// Reads `models/prior/pose_gmm.safetensors` (checked by `troupe_body::prior::PosePrior`)
    /// and checks that it was fitted for `model`'s bones.
    pub fn load(path: &Path, model: &BodyModel) -> Result<Self, SynthError> {
        let asset = |what: String| SynthError::Asset {
            path: path.to_path_buf(),
            what,
        };
        let bytes = std::fs::read(path).map_err(|e| SynthError::Io {
            path: path.to_path_buf(),
            message: format!(
                "{e}; the contact category draws poses from the pose prior that ships as \
                 models/prior/pose_gmm.safetensors"
            ),
        })?;
        let prior = PosePrior::from_bytes(path, &bytes).map_err(|e| asset(e.to_string()))?;
        prior.check_bones(model).map_err(|e| asset(e.to_string()))?;
        let hinges = Hinge::of_model(model).map_err(|e| SynthError::Body(e.to_string()))?;
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| asset(e.to_string()))?;
        let view = tensors
            .tensor("precision_cholesky")
            .map_err(|e| asset(format!("precision_cholesky: {e}")))?;
        let (d, k) = (prior.dim(), prior.components());
        let chol: Vec<f64> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
            .collect();
        if chol.len() != k * d * d {
            return Err(asset(format!(
                "precision_cholesky has {} values, expected {}",
                chol.len(),
                k * d * d
            )));
        }
        let mut factors = Vec::with_capacity(k);
        let mut means = Vec::with_capacity(k);
        for c in 0..k {
            let u = DMatrix::from_row_slice(d, d, &chol[c * d * d..(c + 1) * d * d]);
            factors.push(
                u.transpose()
                    .try_inverse()
                    .ok_or_else(|| asset(format!("component {c}: singular precision")))?,
            );
            let mean = prior
                .mean(c)
                .ok_or_else(|| asset(format!("component {c}: no mean")))?;
            means.push(DVector::from_column_slice(mean));
        }
        let mut total = 0.0;
        let cumulative = prior
            .weights()
            .iter()
            .map(|w| {
                total += w;
                total
            })
            .collect();
        Ok(Self {
            prior,
            hinges,
            cumulative,
            means,
            factors,
        })
    }

    /// The prior.
    pub fn prior(&self) -> &PosePrior {
        &self.prior
    }

    /// One plausible body pose (`BodyParams::body_pose`): drawn until its energy is at most
    /// [`MAX_ENERGY`], no rotation exceeds pi and no knee or elbow bends backwards by more than
    /// [`MAX_HYPEREXTENSION`]; after 100 rejections, the mean of a component.
    pub fn sample(&self, rng: &mut Rng) -> Vec<[f64; 3]> {
        let d = self.prior.dim();
        let last = self.cumulative.len().saturating_sub(1);
        let mut c = 0;
        for _ in 0..100 {
            let u = rng.unit() * self.cumulative[last];
            c = self.cumulative.iter().position(|&w| u < w).unwrap_or(last);
            let z = DVector::from_fn(d, |_, _| TEMPERATURE * gaussian(rng));
            let x = &self.means[c] + &self.factors[c] * z;
            let x = x.as_slice();
            if x.chunks_exact(3)
                .any(|r| (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt() > PI)
            {
                continue;
            }
            let (energy, _) = self.prior.energy(x);
            if energy.is_nan() || energy > MAX_ENERGY {
                continue;
            }
            if self
                .hinges
                .iter()
                .any(|h| h.hyperextension(x).0 > MAX_HYPEREXTENSION)
            {
                continue;
            }
            return x.chunks_exact(3).map(|r| [r[0], r[1], r[2]]).collect();
        }
        self.means[c]
            .as_slice()
            .chunks_exact(3)
            .map(|r| [r[0], r[1], r[2]])
            .collect()
    }

    fn hinge(&self, bone: &str) -> Option<&Hinge> {
        self.hinges.iter().find(|h| h.bone == bone)
    }
}

/// A standard normal number (Box-Muller).
fn gaussian(rng: &mut Rng) -> f64 {
    let u1 = 1.0 - rng.unit();
    let u2 = rng.unit();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// How a pair is brought into contact (the actor does it to the receiver).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactKind {
    /// One hand on a shoulder (top, front, side or back of it).
    HandOnShoulder,
    /// One hand on the back (the receiver turned away, more or less).
    HandOnBack,
    /// One hand on the waist or hip.
    HandOnWaist,
    /// One hand on the upper arm or forearm.
    HandOnArm,
    /// One hand on the chest.
    HandOnChest,
    /// Both reach out and their hands meet (low: holding hands; middle: a handshake; high: a
    /// high five).
    HandInHand,
    /// Both hands on the front of the chest or shoulders (pushing, holding at arm's length).
    TwoHandsFront,
    /// Both hands on the back (pushing from behind).
    TwoHandsBack,
    /// Back to back.
    BackToBack,
    /// Side by side, shoulder or arm against the other's (leaning).
    SideBySide,
    /// One behind the other, front against back.
    FrontToBack,
    /// Side by side, the actor's near hand in the crook of the receiver's near elbow (walking
    /// arm in arm, more or less).
    ArmInArm,
    /// A hug: face to face, both wrap their arms around the other (one pair of arms higher,
    /// at the shoulder blades, the other around the waist). Not among the negatives.
    Hug,
}

impl ContactKind {
    const ALL: [ContactKind; 13] = [
        ContactKind::HandOnShoulder,
        ContactKind::HandOnBack,
        ContactKind::HandOnWaist,
        ContactKind::HandOnArm,
        ContactKind::HandOnChest,
        ContactKind::HandInHand,
        ContactKind::TwoHandsFront,
        ContactKind::TwoHandsBack,
        ContactKind::BackToBack,
        ContactKind::SideBySide,
        ContactKind::FrontToBack,
        ContactKind::ArmInArm,
        ContactKind::Hug,
    ];
    /// Relative frequency of each kind.
    fn weight(self) -> f64 {
        match self {
            ContactKind::HandOnShoulder | ContactKind::HandInHand | ContactKind::Hug => 3.0,
            ContactKind::HandOnBack
            | ContactKind::HandOnWaist
            | ContactKind::HandOnArm
            | ContactKind::TwoHandsFront
            | ContactKind::SideBySide
            | ContactKind::ArmInArm => 2.0,
            ContactKind::HandOnChest
            | ContactKind::TwoHandsBack
            | ContactKind::BackToBack
            | ContactKind::FrontToBack => 1.0,
        }
    }
    /// The name in `scene.json`.
    pub fn name(self) -> &'static str {
        match self {
            ContactKind::HandOnShoulder => "hand_on_shoulder",
            ContactKind::HandOnBack => "hand_on_back",
            ContactKind::HandOnWaist => "hand_on_waist",
            ContactKind::HandOnArm => "hand_on_arm",
            ContactKind::HandOnChest => "hand_on_chest",
            ContactKind::HandInHand => "hand_in_hand",
            ContactKind::TwoHandsFront => "two_hands_front",
            ContactKind::TwoHandsBack => "two_hands_back",
            ContactKind::BackToBack => "back_to_back",
            ContactKind::SideBySide => "side_by_side",
            ContactKind::FrontToBack => "front_to_back",
            ContactKind::ArmInArm => "arm_in_arm",
            ContactKind::Hug => "hug",
        }
    }
    fn draw(rng: &mut Rng, third: bool, negative: bool) -> Self {
        // A third person does not re-pose an already composed receiver (no hand in hand, no
        // hug); a hug cannot be pulled apart into a negative.
        let kinds: Vec<ContactKind> = Self::ALL
            .into_iter()
            .filter(|k| {
                let reposes_receiver = matches!(k, ContactKind::HandInHand | ContactKind::Hug);
                let cannot_part = *k == ContactKind::Hug;
                !((third && reposes_receiver) || (negative && cannot_part))
            })
            .collect();
        let total: f64 = kinds.iter().map(|k| k.weight()).sum();
        let mut u = rng.unit() * total;
        for k in &kinds {
            u -= k.weight();
            if u < 0.0 {
                return *k;
            }
        }
        kinds[kinds.len() - 1]
    }
    fn uses_hands(self) -> bool {
        !matches!(
            self,
            ContactKind::BackToBack | ContactKind::SideBySide | ContactKind::FrontToBack
        )
    }
    /// Region name prefixes of the receiver that the intended contact is with.
    fn receiver_regions(self) -> &'static [&'static str] {
        match self {
            ContactKind::HandOnShoulder => &["upperarm.", "chest.", "neck."],
            ContactKind::HandOnBack | ContactKind::TwoHandsBack => {
                &["chest.", "abdomen.", "pelvis.", "upperarm."]
            }
            ContactKind::HandOnWaist => &["abdomen.", "pelvis.", "chest.", "forearm."],
            ContactKind::HandOnArm | ContactKind::ArmInArm => &["upperarm.", "forearm.", "hand."],
            ContactKind::HandOnChest | ContactKind::TwoHandsFront => {
                &["chest.", "abdomen.", "neck.", "upperarm."]
            }
            ContactKind::HandInHand => &["hand.", "forearm."],
            ContactKind::Hug => UPPER,
            ContactKind::BackToBack | ContactKind::SideBySide | ContactKind::FrontToBack => UPPER,
        }
    }
}

/// Region name prefixes of the upper body: the body kinds must touch there (not only with
/// the feet).
const UPPER: &[&str] = &[
    "head.",
    "neck.",
    "chest.",
    "abdomen.",
    "pelvis.",
    "upperarm.",
    "forearm.",
    "hand.",
];

/// How a `contact` scene was composed (`scene.json` `interaction`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Interaction {
    /// A hard negative: people near each other, none touching.
    pub negative: bool,
    /// One entry per actor.
    pub pairs: Vec<InteractionPair>,
    /// Compositions drawn before this one was kept (1 = the first).
    pub tries: u32,
    /// Where the poses come from.
    pub poses: &'static str,
}

/// One receiver-actor pair of a `contact` scene.
#[derive(Debug, Clone, serde::Serialize)]
pub struct InteractionPair {
    /// `[receiver, actor]` (indices of `people`; the actor was placed against the receiver).
    pub people: [usize; 2],
    /// The contact kind.
    pub kind: ContactKind,
    /// The actor's hands used (`left`, `right`), none for body kinds.
    pub hands: Vec<&'static str>,
    /// Whether the truth has the intended contact: the actor's hand (any region for body kinds)
    /// on a region of the kind's target. False in negatives.
    pub intended: bool,
    /// Closest distance from the actor's body to anyone placed before it (metres; 0 when the
    /// pair touches; None when over 25 cm).
    pub gap_m: Option<f32>,
}

/// A placed group, ready to dress.
pub(super) struct Composed {
    pub placed: Vec<Placed>,
    pub sdfs: Vec<Solid>,
    pub max_penetration: f32,
    pub interaction: Interaction,
}

/// A point of a body's surface and its outward normal (world).
type Target = (Vector3<f64>, Vector3<f64>);
/// How an actor was composed against its receiver.
struct Approach {
    /// Horizontal direction away from the receiver, along which the actor is moved to touch.
    dir: [f64; 2],
    /// The actor's hands used.
    hands: Vec<Side>,
    /// Placed already (a hug): not moved by the search.
    fixed: bool,
}

impl Approach {
    fn moving(dir: [f64; 2], hands: Vec<Side>) -> Self {
        Self {
            dir,
            hands,
            fixed: false,
        }
    }
}

/// One actor of a composition.
struct Plan {
    receiver: usize,
    kind: ContactKind,
    approach: Approach,
}

/// A person being composed: placement plus the root-relative joints of its zero pose.
struct Body {
    p: Placed,
    zero: Vec<Vector3<f64>>,
}

/// The bones of one arm.
struct Arm {
    upper: usize,
    lower: usize,
    wrist: usize,
    knuckle: usize,
    index: usize,
    pinky: usize,
    upper_pose: usize,
    lower_pose: usize,
    wrist_pose: usize,
    axis: Vector3<f64>,
    straight: f64,
}

fn side_name(side: Side) -> &'static str {
    match side {
        Side::Left => "left",
        Side::Right => "right",
    }
}

fn angle(v: [f64; 2]) -> f64 {
    v[1].atan2(v[0])
}

fn unit2(v: [f64; 2]) -> Option<[f64; 2]> {
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
    (n > 1e-9).then(|| [v[0] / n, v[1] / n])
}

impl Generator {
    fn sampler(&self) -> Result<&PoseSampler, SynthError> {
        self.sampler.as_ref().ok_or_else(|| {
            SynthError::Usage(
                "the contact category draws poses from the pose prior: load it first \
                 (Generator::load_pose_prior; troupe synth --prior, default \
                 models/prior/pose_gmm.safetensors)"
                    .into(),
            )
        })
    }

    fn bone(&self, name: &str) -> Result<usize, SynthError> {
        self.model
            .bone_names()
            .iter()
            .position(|b| b == name)
            .ok_or_else(|| SynthError::Body(format!("the body model has no bone {name:?}")))
    }

    fn arm_bones(&self, side: Side) -> Result<Arm, SynthError> {
        let s = match side {
            Side::Left => "L",
            Side::Right => "R",
        };
        let pose_index = |name: &str| {
            self.bone_index
                .get(name)
                .copied()
                .ok_or_else(|| SynthError::Body(format!("{name} is not a fitted bone")))
        };
        let lower_name = format!("lowerarm01.{s}");
        let hinge = self
            .sampler()?
            .hinge(&lower_name)
            .ok_or_else(|| SynthError::Body(format!("no hinge for {lower_name}")))?;
        Ok(Arm {
            upper: self.bone(&format!("upperarm01.{s}"))?,
            lower: self.bone(&lower_name)?,
            wrist: self.bone(&format!("wrist.{s}"))?,
            knuckle: self.bone(&format!("finger3-1.{s}"))?,
            index: self.bone(&format!("finger2-1.{s}"))?,
            pinky: self.bone(&format!("finger5-1.{s}"))?,
            upper_pose: pose_index(&format!("upperarm01.{s}"))?,
            lower_pose: pose_index(&lower_name)?,
            wrist_pose: pose_index(&format!("wrist.{s}"))?,
            axis: Vector3::from(hinge.axis),
            straight: hinge.straight,
        })
    }

    /// A person with a pose drawn from the prior, standing: a draw whose pelvis sinks below 85 %
    /// of its standing height (sitting, a deep crouch: there is nothing to sit on) is drawn again.
    fn prior_person(&self, rng: &mut Rng, yaw: f64) -> Result<Body, SynthError> {
        let sampler = self.sampler()?;
        let mut params = self.model.neutral_params();
        params.shape = self.random_shape(rng)?;
        let rest = self
            .model
            .rest(&params.shape)
            .map_err(|e| SynthError::Body(e.to_string()))?;
        let zero = self
            .model
            .pose_rest(&rest, &params)
            .map_err(|e| SynthError::Body(e.to_string()))?;
        let standing = -zero
            .vertices
            .iter()
            .map(|v| v[2])
            .fold(f64::INFINITY, f64::min);
        let root = Vector3::from(zero.joints[0]);
        let zero: Vec<Vector3<f64>> = zero
            .joints
            .iter()
            .map(|j| Vector3::from(*j) - root)
            .collect();
        params.global_rotation = [0.0, 0.0, yaw];
        let mut placed = None;
        for _ in 0..8 {
            params.body_pose = sampler.sample(rng);
            let p = self.pose_with_rest(rest.clone(), params.clone())?;
            let ok = p.params.translation[2] >= 0.85 * standing;
            placed = Some(p);
            if ok {
                break;
            }
        }
        let p = placed.ok_or_else(|| SynthError::Body("no pose drawn".into()))?;
        Ok(Body { p, zero })
    }

    /// Poses `b` again after its parameters changed (feet on the floor, offset kept).
    fn repose(&self, b: &mut Body) -> Result<(), SynthError> {
        let offset = b.p.offset;
        b.p = self.pose_with_rest(b.p.rest.clone(), b.p.params.clone())?;
        b.p.offset = offset;
        Ok(())
    }

    /// World rotations and positions of every bone of `b` (exact forward kinematics of the
    /// body model's `local-ref` parameters: a bone turns about its head in world-aligned axes).
    fn kinematics(&self, b: &Body) -> (Vec<Rotation3<f64>>, Vec<Vector3<f64>>) {
        let n = self.model.bone_names().len();
        let mut rot = vec![[0.0; 3]; n];
        rot[0] = b.p.params.global_rotation;
        for (i, &bone) in self.model.body_bones().iter().enumerate() {
            rot[bone] = b.p.params.body_pose[i];
        }
        let t = b.p.params.translation;
        let o = b.p.offset;
        let root = Vector3::new(t[0] + o[0] as f64, t[1] + o[1] as f64, t[2] + o[2] as f64);
        let mut om: Vec<Rotation3<f64>> = Vec::with_capacity(n);
        let mut w: Vec<Vector3<f64>> = Vec::with_capacity(n);
        for (bone, r) in rot.iter().enumerate() {
            let d = Rotation3::from_scaled_axis(Vector3::from(*r));
            match self.model.parents()[bone] {
                Some(p) if p < bone => {
                    w.push(w[p] + om[p] * (b.zero[bone] - b.zero[p]));
                    om.push(om[p] * d);
                }
                _ => {
                    w.push(root);
                    om.push(d);
                }
            }
        }
        (om, w)
    }

    fn effector(arm: &Arm, w: &[Vector3<f64>]) -> Vector3<f64> {
        0.5 * (w[arm.wrist] + w[arm.knuckle])
    }

    /// Shoulder to palm with the elbow straight (metres).
    fn arm_length(arm: &Arm, b: &Body) -> f64 {
        let z = &b.zero;
        (z[arm.lower] - z[arm.upper]).norm()
            + (0.5 * (z[arm.wrist] + z[arm.knuckle]) - z[arm.lower]).norm()
    }

    /// Puts the palm's centre of `b`'s `side` hand on `target` ([`Generator::ik_arm`], the elbow
    /// low and outside) with the palm turned towards `facing` (a unit direction: the palm's
    /// normal is turned to it at the wrist by at most [`MAX_WRIST_TURN`], then the arm is
    /// solved again, twice). Re-poses `b`; returns the distance left (metres).
    fn reach(
        &self,
        b: &mut Body,
        side: Side,
        target: Vector3<f64>,
        facing: Vector3<f64>,
        rng: &mut Rng,
    ) -> Result<f64, SynthError> {
        self.reach_with(b, side, target, false, facing, rng)
    }

    /// [`Generator::reach`]; `wide`: the elbow as far out as it goes (around someone), not low.
    fn reach_with(
        &self,
        b: &mut Body,
        side: Side,
        target: Vector3<f64>,
        wide: bool,
        facing: Vector3<f64>,
        rng: &mut Rng,
    ) -> Result<f64, SynthError> {
        let jitter = rng.normal(if wide { 0.1 } else { 0.25 });
        let mut left = self.ik_arm(b, side, target, wide, jitter)?;
        for _ in 0..2 {
            self.turn_palm(b, side, facing)?;
            left = self.ik_arm(b, side, target, wide, jitter)?;
        }
        Ok(left)
    }

    /// Turns `b`'s `side` wrist so that the palm's normal points along `facing`, by at most
    /// [`MAX_WRIST_TURN`]; the wrist's rotation is kept within [`MAX_WRIST`]. Re-poses `b`.
    fn turn_palm(&self, b: &mut Body, side: Side, facing: Vector3<f64>) -> Result<(), SynthError> {
        let arm = self.arm_bones(side)?;
        let (om, w) = self.kinematics(b);
        // The palm's normal: the hand's direction crossed with the knuckles' line, signed so that
        // the fingers curl towards it (measured on the reference pose).
        let along = w[arm.knuckle] - w[arm.wrist];
        let across = w[arm.index] - w[arm.pinky];
        let sign = if side == Side::Left { 1.0 } else { -1.0 };
        let Some(palm) = (sign * along.cross(&across)).try_normalize(1e-9) else {
            return Ok(());
        };
        let Some(turn) = Rotation3::rotation_between(&palm, &facing) else {
            return Ok(());
        };
        let turn = match turn.axis_angle() {
            Some((axis, angle)) => Rotation3::from_axis_angle(&axis, angle.min(MAX_WRIST_TURN)),
            None => return Ok(()),
        };
        let parent = self.model.parents()[arm.wrist].unwrap_or(0);
        let mut r = (om[parent].inverse() * turn * om[arm.wrist]).scaled_axis();
        let angle = r.norm();
        if angle > MAX_WRIST {
            r *= MAX_WRIST / angle;
        }
        b.p.params.body_pose[arm.wrist_pose] = [r.x, r.y, r.z];
        self.repose(b)
    }

    /// Two-bone inverse kinematics: bends the elbow (about its hinge) so that the palm's centre
    /// is as far from the shoulder as `target`, then turns the upper arm so that it points
    /// there, the elbow low and outside (`wide`: as far out as it goes), then by `jitter`
    /// radians about the shoulder-target line. Re-poses `b`; returns the distance left (metres).
    fn ik_arm(
        &self,
        b: &mut Body,
        side: Side,
        target: Vector3<f64>,
        wide: bool,
        jitter: f64,
    ) -> Result<f64, SynthError> {
        let arm = self.arm_bones(side)?;
        let parents = self.model.parents();
        let (om, w) = self.kinematics(b);
        let s = w[arm.upper];
        let e = w[arm.lower];
        let q = om[arm.lower].inverse() * (Self::effector(&arm, &w) - e);
        let above_elbow = om[parents[arm.lower].unwrap_or(0)];
        let want = (target - s).norm();
        let mut best = (f64::INFINITY, arm.straight);
        for i in 0..=120 {
            let theta = arm.straight + 0.02 * i as f64;
            let p = e + above_elbow * Rotation3::from_scaled_axis(arm.axis * theta) * q;
            let err = ((p - s).norm() - want).abs();
            if err < best.0 {
                best = (err, theta);
            }
        }
        let elbow = arm.axis * best.1;
        b.p.params.body_pose[arm.lower_pose] = [elbow.x, elbow.y, elbow.z];
        let (om, w) = self.kinematics(b);
        let v = Self::effector(&arm, &w) - s;
        let t = target - s;
        let turn = Rotation3::rotation_between(&v, &t).unwrap_or_else(Rotation3::identity);
        let yaw = b.p.params.global_rotation[2];
        let out = match side {
            Side::Left => rot_z(yaw, [1.0, 0.0]),
            Side::Right => rot_z(yaw, [-1.0, 0.0]),
        };
        let out = Vector3::new(out[0], out[1], 0.0);
        let mut spin = 0.0;
        if let Some(axis) = Unit::try_new(t, 1e-9) {
            let mut lowest = f64::INFINITY;
            for i in 0..24 {
                let phi = i as f64 * std::f64::consts::TAU / 24.0;
                let el = Rotation3::from_axis_angle(&axis, phi) * turn * (w[arm.lower] - s);
                let score = if wide {
                    0.3 * el.z - el.dot(&out)
                } else {
                    el.z - 0.6 * el.dot(&out)
                };
                if score < lowest {
                    lowest = score;
                    spin = phi;
                }
            }
            spin += jitter;
        }
        let r = match Unit::try_new(t, 1e-9) {
            Some(axis) => Rotation3::from_axis_angle(&axis, spin) * turn,
            None => turn,
        };
        let above_upper = om[parents[arm.upper].unwrap_or(0)];
        let upper = (above_upper.inverse() * r * om[arm.upper]).scaled_axis();
        b.p.params.body_pose[arm.upper_pose] = [upper.x, upper.y, upper.z];
        let (_, w) = self.kinematics(b);
        let left = (Self::effector(&arm, &w) - target).norm();
        self.repose(b)?;
        Ok(left)
    }

    /// Vertex normals of a posed body (area-weighted).
    fn normals(&self, v: &[[f32; 3]]) -> Vec<Vector3<f64>> {
        let mut n = vec![Vector3::zeros(); v.len()];
        for t in &self.faces {
            let p = t.map(|i| {
                let x = v[i as usize];
                Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64)
            });
            let f = (p[1] - p[0]).cross(&(p[2] - p[0]));
            for &i in t {
                n[i as usize] += f;
            }
        }
        n.into_iter()
            .map(|x| x.try_normalize(1e-12).unwrap_or_else(Vector3::z))
            .collect()
    }

    /// Vertices of `r` that a hand of `kind` may be put on (world positions and normals).
    fn targets(&self, r: &Body, kind: ContactKind, side: Side) -> Result<Vec<Target>, SynthError> {
        let verts = r.p.vertices();
        let normals = self.normals(&verts);
        let (_, w) = self.kinematics(r);
        let yaw = r.p.params.global_rotation[2];
        let f = rot_z(yaw, [0.0, -1.0]);
        let front = Vector3::new(f[0], f[1], 0.0);
        let l = rot_z(yaw, [1.0, 0.0]);
        let left = Vector3::new(l[0], l[1], 0.0);
        let s = match side {
            Side::Left => "L",
            Side::Right => "R",
        };
        let shoulder = w[self.bone(&format!("upperarm01.{s}"))?];
        let elbow = w[self.bone(&format!("lowerarm01.{s}"))?];
        let shoulders_z = 0.5 * (w[self.bone("upperarm01.L")?].z + w[self.bone("upperarm01.R")?].z);
        let hip_z = 0.5 * (w[self.bone("upperleg01.L")?].z + w[self.bone("upperleg01.R")?].z);
        let root = w[0];
        let regions = self.model.regions();
        let vreg = self.model.vertex_regions();
        let mut out = Vec::new();
        for (i, v) in verts.iter().enumerate() {
            let p = Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            let n = normals[i];
            let name = regions[vreg[i] as usize].name.as_str();
            let on_side = name.contains(&format!(".{s}."));
            let has = |prefixes: &[&str]| prefixes.iter().any(|x| name.starts_with(x));
            let ok = match kind {
                ContactKind::HandOnShoulder => {
                    has(&["upperarm.", "chest."]) && (p - shoulder).norm() < 0.1 && n.z > -0.1
                }
                ContactKind::HandOnBack => {
                    has(&["chest.", "abdomen."])
                        && n.dot(&-front) > 0.65
                        && p.z > hip_z + 0.08
                        && p.z < shoulders_z - 0.03
                }
                ContactKind::HandOnWaist => {
                    has(&["abdomen.", "pelvis."])
                        && n.z.abs() < 0.45
                        && p.z > hip_z - 0.02
                        && p.z < hip_z + 0.22
                }
                ContactKind::HandOnArm => has(&["upperarm.", "forearm."]) && on_side && n.z > -0.5,
                ContactKind::HandOnChest => {
                    has(&["chest."]) && n.dot(&front) > 0.6 && p.z < shoulders_z
                }
                ContactKind::TwoHandsFront => {
                    has(&["chest.", "upperarm."])
                        && n.dot(&front) > 0.5
                        && p.z > shoulders_z - 0.3
                        && p.z < shoulders_z + 0.04
                        && (p - root).dot(&left) * if side == Side::Left { 1.0 } else { -1.0 }
                            > 0.04
                }
                ContactKind::TwoHandsBack => {
                    has(&["chest.", "upperarm."])
                        && n.dot(&-front) > 0.5
                        && p.z > shoulders_z - 0.35
                        && p.z < shoulders_z
                        && (p - root).dot(&left) * if side == Side::Left { 1.0 } else { -1.0 }
                            > 0.04
                }
                ContactKind::ArmInArm => {
                    // the crook and the outside of the elbow: facing front or sideways out
                    let out_dir = if side == Side::Left { left } else { -left };
                    has(&["upperarm.", "forearm."])
                        && on_side
                        && (p - elbow).norm() < 0.09
                        && (n.dot(&front) > 0.3 || n.dot(&out_dir) > 0.3)
                }
                _ => false,
            };
            if ok {
                out.push((p, n));
            }
        }
        Ok(out)
    }

    /// Turns and places `actor` so that `target` (on a body whose outward horizontal normal
    /// there is `outward`) is within reach of its `side` hand, then puts the hand on it.
    /// Returns the actor's approach direction (horizontal, away from the target), or None
    /// when the target is out of reach.
    fn place_reacher(
        &self,
        actor: &mut Body,
        side: Side,
        target: Vector3<f64>,
        normal: Vector3<f64>,
        outward: [f64; 2],
        rng: &mut Rng,
    ) -> Result<Option<[f64; 2]>, SynthError> {
        let arm = self.arm_bones(side)?;
        let length = Self::arm_length(&arm, actor);
        // Reach direction (shoulder to target): against the outward normal, more or less.
        let u = rot_z(rng.normal(0.35), [-outward[0], -outward[1]]);
        // The arm's horizontal direction relative to the actor's front, outwards positive.
        let alpha = rng.range(-0.2, 1.0);
        let local = rot_z(if side == Side::Left { alpha } else { -alpha }, [0.0, -1.0]);
        actor.p.params.global_rotation = [0.0, 0.0, angle(u) - angle(local)];
        actor.p.offset = [0.0; 3];
        self.repose(actor)?;
        let (_, w) = self.kinematics(actor);
        let s = w[arm.upper];
        let dz = target.z - s.z;
        let mut f = rng.range(0.6, 0.9);
        if dz.abs() > 0.95 * f * length {
            f = (dz.abs() / length + 0.04).min(0.95);
            if dz.abs() > 0.9 * length {
                return Ok(None);
            }
        }
        let rh = ((f * length).powi(2) - dz * dz).max(0.0).sqrt();
        actor.p.offset = [
            (target.x - rh * u[0] - s.x) as f32,
            (target.y - rh * u[1] - s.y) as f32,
            0.0,
        ];
        // The palm's centre a little outside the surface.
        self.reach(actor, side, target + 0.015 * normal, -normal, rng)?;
        Ok(Some([-u[0], -u[1]]))
    }

    /// Poses and places `actor` against `receiver` for `kind`. Returns the approach direction
    /// and the hands used, or None when this draw does not work out (out of reach, no target).
    fn compose_pair(
        &self,
        receiver: &mut Body,
        actor: &mut Body,
        kind: ContactKind,
        receiver_free: bool,
        rng: &mut Rng,
    ) -> Result<Option<Approach>, SynthError> {
        let ryaw = receiver.p.params.global_rotation[2];
        let pick_side = |rng: &mut Rng| {
            if rng.chance(0.5) {
                Side::Left
            } else {
                Side::Right
            }
        };
        match kind {
            ContactKind::HandOnShoulder
            | ContactKind::HandOnBack
            | ContactKind::HandOnWaist
            | ContactKind::HandOnArm
            | ContactKind::HandOnChest => {
                let targets = self.targets(receiver, kind, pick_side(rng))?;
                if targets.is_empty() {
                    return Ok(None);
                }
                let (t, n) = targets[rng.below(targets.len())];
                let outward = unit2([n.x, n.y]).unwrap_or_else(|| {
                    // A normal pointing up (top of a shoulder): out from the body's axis.
                    let c = receiver.p.params.translation;
                    let o = receiver.p.offset;
                    unit2([t.x - c[0] - o[0] as f64, t.y - c[1] - o[1] as f64])
                        .unwrap_or([0.0, -1.0])
                });
                let side = pick_side(rng);
                Ok(self
                    .place_reacher(actor, side, t, n, outward, rng)?
                    .map(|d| Approach::moving(d, vec![side])))
            }
            ContactKind::HandInHand => {
                // The receiver reaches out first; the actor's hand meets it.
                let rs = pick_side(rng);
                let arm = self.arm_bones(rs)?;
                let length = Self::arm_length(&arm, receiver);
                let alpha = rng.range(0.0, 0.9);
                let dir = rot_z(
                    ryaw + if rs == Side::Left { alpha } else { -alpha },
                    [0.0, -1.0],
                );
                let elevation = rng.range(-0.9, 1.2);
                let f = rng.range(0.6, 0.88) * length;
                let (_, w) = self.kinematics(receiver);
                let s = w[arm.upper];
                let meet = s + f * Vector3::new(
                    elevation.cos() * dir[0],
                    elevation.cos() * dir[1],
                    elevation.sin(),
                );
                let towards = Vector3::new(dir[0], dir[1], 0.0);
                self.reach(receiver, rs, meet, towards, rng)?;
                let normal = Vector3::new(dir[0], dir[1], 0.0);
                let side = pick_side(rng);
                Ok(self
                    .place_reacher(actor, side, meet + 0.02 * normal, normal, dir, rng)?
                    .map(|d| Approach::moving(d, vec![side])))
            }
            ContactKind::TwoHandsFront | ContactKind::TwoHandsBack => {
                let tl = self.targets(receiver, kind, Side::Left)?;
                let tr = self.targets(receiver, kind, Side::Right)?;
                if tl.is_empty() || tr.is_empty() {
                    return Ok(None);
                }
                let a = tl[rng.below(tl.len())];
                let b = tr[rng.below(tr.len())];
                let Some(outward) = unit2([a.1.x + b.1.x, a.1.y + b.1.y]) else {
                    return Ok(None);
                };
                let u = rot_z(rng.normal(0.2), [-outward[0], -outward[1]]);
                let yaw = angle(u) - angle([0.0, -1.0]);
                actor.p.params.global_rotation = [0.0, 0.0, yaw];
                actor.p.offset = [0.0; 3];
                self.repose(actor)?;
                // The actor's left hand takes the target on its left.
                let l = rot_z(yaw, [1.0, 0.0]);
                let lv = Vector3::new(l[0], l[1], 0.0);
                let (left_t, right_t) = if (a.0 - b.0).dot(&lv) > 0.0 {
                    (a, b)
                } else {
                    (b, a)
                };
                let arms = [self.arm_bones(Side::Left)?, self.arm_bones(Side::Right)?];
                let lengths = [
                    Self::arm_length(&arms[0], actor),
                    Self::arm_length(&arms[1], actor),
                ];
                let (_, w) = self.kinematics(actor);
                let root = w[0];
                let sh = [w[arms[0].upper] - root, w[arms[1].upper] - root];
                let mid = 0.5 * (left_t.0 + right_t.0);
                let want = rng.range(0.6, 0.88);
                let mut found = None;
                for i in 0..110 {
                    let dist = 0.1 + 0.01 * i as f64;
                    let at = Vector3::new(mid.x - u[0] * dist, mid.y - u[1] * dist, root.z);
                    let fl = (left_t.0 - (at + sh[0])).norm() / lengths[0];
                    let fr = (right_t.0 - (at + sh[1])).norm() / lengths[1];
                    if fl.max(fr) >= want {
                        found = (fl.max(fr) < 0.95).then_some(at);
                        break;
                    }
                }
                let Some(at) = found else {
                    return Ok(None);
                };
                let o = actor.p.offset;
                actor.p.offset = [
                    o[0] + (at.x - root.x) as f32,
                    o[1] + (at.y - root.y) as f32,
                    0.0,
                ];
                self.reach(
                    actor,
                    Side::Left,
                    left_t.0 + 0.015 * left_t.1,
                    -left_t.1,
                    rng,
                )?;
                self.reach(
                    actor,
                    Side::Right,
                    right_t.0 + 0.015 * right_t.1,
                    -right_t.1,
                    rng,
                )?;
                Ok(Some(Approach::moving(
                    [-u[0], -u[1]],
                    vec![Side::Left, Side::Right],
                )))
            }
            ContactKind::BackToBack | ContactKind::SideBySide | ContactKind::FrontToBack => {
                let (yaw, dir) = match kind {
                    ContactKind::BackToBack => (ryaw + PI + rng.normal(0.25), [0.0, 1.0]),
                    ContactKind::SideBySide => (
                        ryaw + rng.normal(0.3),
                        if rng.chance(0.5) {
                            [1.0, 0.0]
                        } else {
                            [-1.0, 0.0]
                        },
                    ),
                    _ => (ryaw + rng.normal(0.3), [0.0, 1.0]),
                };
                let d = rot_z(ryaw + rng.normal(0.2), dir);
                actor.p.params.global_rotation = [0.0, 0.0, yaw];
                // Standing closer to upright (half the stride), so that the bodies and not only
                // the feet meet.
                self.narrow_stance(actor);
                if receiver_free {
                    self.narrow_stance(receiver);
                    self.repose(receiver)?;
                }
                self.repose(actor)?;
                // Start overlapping the receiver (a lateral jitter only), then move out along d.
                let lateral = rng.normal(0.05);
                let o = receiver.p.offset;
                actor.p.offset = [
                    o[0] - (d[1] * lateral) as f32,
                    o[1] + (d[0] * lateral) as f32,
                    0.0,
                ];
                Ok(Some(Approach::moving(d, Vec::new())))
            }
            ContactKind::ArmInArm => {
                // The actor beside the receiver (on the receiver's `rs` side), about as turned;
                // the actor's near hand (its other side) to the receiver's near elbow.
                let rs = pick_side(rng);
                let targets = self.targets(receiver, kind, rs)?;
                if targets.is_empty() {
                    return Ok(None);
                }
                let (t, n) = targets[rng.below(targets.len())];
                let lat = rot_z(
                    ryaw,
                    if rs == Side::Left {
                        [1.0, 0.0]
                    } else {
                        [-1.0, 0.0]
                    },
                );
                let front = rot_z(ryaw, [0.0, -1.0]);
                actor.p.params.global_rotation = [0.0, 0.0, ryaw + rng.normal(0.2)];
                self.repose(actor)?;
                let (_, wr) = self.kinematics(receiver);
                let spacing = rng.range(0.4, 0.55);
                let ahead = rng.normal(0.06);
                let root_r = wr[0];
                let t0 = actor.p.params.translation;
                actor.p.offset = [
                    (root_r.x + lat[0] * spacing + front[0] * ahead - t0[0]) as f32,
                    (root_r.y + lat[1] * spacing + front[1] * ahead - t0[1]) as f32,
                    0.0,
                ];
                let hand = if rs == Side::Left {
                    Side::Right
                } else {
                    Side::Left
                };
                self.reach(actor, hand, t + 0.015 * n, -n, rng)?;
                Ok(Some(Approach::moving(lat, vec![hand])))
            }
            ContactKind::Hug => self.compose_hug(receiver, actor, rng),
        }
    }

    /// Halves the rotations of the legs (hips, knees, feet).
    fn narrow_stance(&self, b: &mut Body) {
        for bone in [
            "upperleg01.L",
            "upperleg01.R",
            "lowerleg01.L",
            "lowerleg01.R",
            "foot.L",
            "foot.R",
        ] {
            if let Some(&i) = self.bone_index.get(bone) {
                b.p.params.body_pose[i] = b.p.params.body_pose[i].map(|x| 0.5 * x);
            }
        }
    }

    /// Points of `r`'s back for a hand of a hug: on `side` of the spine, between `z0` and `z1`
    /// metres above the hips.
    fn back_targets(
        &self,
        r: &Body,
        side: Side,
        z0: f64,
        z1: f64,
    ) -> Result<Vec<Target>, SynthError> {
        let verts = r.p.vertices();
        let normals = self.normals(&verts);
        let (_, w) = self.kinematics(r);
        let yaw = r.p.params.global_rotation[2];
        let f = rot_z(yaw, [0.0, -1.0]);
        let back = Vector3::new(-f[0], -f[1], 0.0);
        let l = rot_z(yaw, [1.0, 0.0]);
        let left = Vector3::new(l[0], l[1], 0.0);
        let sign = if side == Side::Left { 1.0 } else { -1.0 };
        let hip_z = 0.5 * (w[self.bone("upperleg01.L")?].z + w[self.bone("upperleg01.R")?].z);
        let root = w[0];
        let regions = self.model.regions();
        let vreg = self.model.vertex_regions();
        Ok(verts
            .iter()
            .enumerate()
            .filter_map(|(i, v)| {
                let p = Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
                let n = normals[i];
                let name = regions[vreg[i] as usize].name.as_str();
                let lateral = (p - root).dot(&left) * sign;
                let ok = ["chest.", "abdomen.", "pelvis."]
                    .iter()
                    .any(|x| name.starts_with(x))
                    && n.dot(&back) > 0.4
                    && lateral > 0.04
                    && lateral < 0.14
                    && p.z > hip_z + z0
                    && p.z < hip_z + z1;
                ok.then_some((p, n))
            })
            .collect())
    }

    /// A hug: face to face, arms opened, the actor moved in until the torsos touch; then both
    /// wrap their arms around the other (the higher pair at the shoulder blades, the lower at
    /// the waist), stepping back by up to 5 cm until nothing interpenetrates by more than
    /// [`MAX_PENETRATION`]. None when no step works.
    fn compose_hug(
        &self,
        receiver: &mut Body,
        actor: &mut Body,
        rng: &mut Rng,
    ) -> Result<Option<Approach>, SynthError> {
        let ryaw = receiver.p.params.global_rotation[2];
        let d = rot_z(ryaw + rng.normal(0.1), [0.0, -1.0]);
        actor.p.params.global_rotation = [0.0, 0.0, ryaw + PI + rng.normal(0.15)];
        // Arms open, out of the way of the torsos.
        for b in [&mut *receiver, &mut *actor] {
            let mut spec = PoseSpec::new();
            for side in [Side::Left, Side::Right] {
                super::arm(&mut spec, side, 0.8, -0.2, 0.2);
            }
            for (bone, r) in spec {
                if let Some(&i) = self.bone_index.get(bone) {
                    b.p.params.body_pose[i] = r;
                }
            }
            self.narrow_stance(b);
            self.repose(b)?;
        }
        actor.p.offset = receiver.p.offset;
        let mut pair = vec![receiver.p.clone(), actor.p.clone()];
        let solids: Vec<Solid> = pair
            .iter()
            .map(|p| Solid::new(super::TriMesh::new(p.local.clone(), self.faces.clone())))
            .collect();
        self.place_people(
            &mut pair,
            &solids,
            &[[0.0; 2], [d[0] as f32, d[1] as f32]],
            true,
        );
        let touch = pair[1].offset;
        actor.p.offset = touch;
        // The actor's arms high or low; each hand goes to the other's back on the hand's own
        // side (face to face, one's left is the other's right).
        let actor_high = rng.chance(0.5);
        let (high, low) = ((0.22, 0.42), (0.0, 0.2));
        let (za, zr) = if actor_high { (high, low) } else { (low, high) };
        let mut picks = Vec::new();
        for (on_receiver, z) in [(true, za), (false, zr)] {
            for side in [Side::Left, Side::Right] {
                let other_side = if side == Side::Left {
                    Side::Right
                } else {
                    Side::Left
                };
                let on = if on_receiver { &*receiver } else { &*actor };
                let t = self.back_targets(on, other_side, z.0, z.1)?;
                if t.is_empty() {
                    return Ok(None);
                }
                picks.push((on_receiver, side, t[rng.below(t.len())]));
            }
        }
        // Hands to the other's back; an arm that then cuts into the other is opened (turned
        // outwards about the vertical through its shoulder) to the smallest angle at which it
        // does not (bisection), the actor's arms first, then the receiver's around the actor as
        // it is then; torsos that still overlap step apart by a centimetre and all is redone.
        let mut clearance = 0.0;
        for _ in 0..HUG_STEPS {
            actor.p.offset = [
                touch[0] + (d[0] * clearance) as f32,
                touch[1] + (d[1] * clearance) as f32,
                0.0,
            ];
            // Targets on the actor's back move with its step back (taken at `touch`).
            let shift = Vector3::new(d[0] * clearance, d[1] * clearance, 0.0);
            for &(on_receiver, side, (t, n)) in &picks {
                if on_receiver {
                    self.reach_with(actor, side, t + 0.015 * n, true, -n, rng)?;
                } else {
                    self.reach_with(receiver, side, t + shift + 0.015 * n, true, -n, rng)?;
                }
            }
            // Opening one person's arm can move it into the other's arm: two rounds.
            let mut solids = None;
            for _ in 0..2 {
                let solid_r = Solid::new(super::TriMesh::new(
                    receiver.p.local.clone(),
                    self.faces.clone(),
                ));
                for side in [Side::Left, Side::Right] {
                    self.open_arm(actor, side, &receiver.p, &solid_r)?;
                }
                let solid_a = Solid::new(super::TriMesh::new(
                    actor.p.local.clone(),
                    self.faces.clone(),
                ));
                for side in [Side::Left, Side::Right] {
                    self.open_arm(receiver, side, &actor.p, &solid_a)?;
                }
                solids = Some(solid_a);
            }
            let Some(solid_a) = solids else {
                return Ok(None);
            };
            let solid_r = Solid::new(super::TriMesh::new(
                receiver.p.local.clone(),
                self.faces.clone(),
            ));
            if self.exact_penetration(&receiver.p, &solid_r, &actor.p, &solid_a) <= MAX_PENETRATION
            {
                return Ok(Some(Approach {
                    dir: d,
                    hands: vec![Side::Left, Side::Right],
                    fixed: true,
                }));
            }
            clearance += 0.01;
        }
        Ok(None)
    }

    /// Deepest point of `b`'s `side` arm (upper arm, forearm, hand) inside `other` (metres).
    fn arm_depth(&self, b: &Body, side: Side, other: &Placed, solid: &Solid) -> f32 {
        let regions = self.model.regions();
        let s = match side {
            Side::Left => ".L.",
            Side::Right => ".R.",
        };
        let shift = [0, 1, 2].map(|k| b.p.offset[k] - other.offset[k]);
        let pts: Vec<[f32; 3]> = self
            .model
            .vertex_regions()
            .iter()
            .zip(&b.p.local)
            .filter(|(r, _)| {
                let n = regions[**r as usize].name.as_str();
                n.contains(s)
                    && (n.starts_with("upperarm.")
                        || n.starts_with("forearm.")
                        || n.starts_with("hand."))
            })
            .map(|(_, v)| [v[0] + shift[0], v[1] + shift[1], v[2] + shift[2]])
            .collect();
        solid
            .sdf()
            .points_inside(&pts)
            .into_iter()
            .map(|x| x.1)
            .fold(0.0, f32::max)
    }

    /// Turns `b`'s `side` upper arm outwards about the vertical through its shoulder, by the
    /// smallest angle (bisection, up to 1.5 rad) at which the arm is at most
    /// [`MAX_PENETRATION`] inside `other`. Re-poses `b`.
    fn open_arm(
        &self,
        b: &mut Body,
        side: Side,
        other: &Placed,
        solid: &Solid,
    ) -> Result<(), SynthError> {
        if self.arm_depth(b, side, other, solid) <= MAX_PENETRATION {
            return Ok(());
        }
        let arm = self.arm_bones(side)?;
        let parent = self.model.parents()[arm.upper].unwrap_or(0);
        let original = b.p.params.body_pose[arm.upper_pose];
        let (om, _) = self.kinematics(b);
        let sign = if side == Side::Left { 1.0 } else { -1.0 };
        let set = |b: &mut Body, angle: f64| -> Result<(), SynthError> {
            let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), sign * angle);
            let current = Rotation3::from_scaled_axis(Vector3::from(original));
            let upper = (om[parent].inverse() * turn * om[parent] * current).scaled_axis();
            b.p.params.body_pose[arm.upper_pose] = [upper.x, upper.y, upper.z];
            self.repose(b)
        };
        let (mut lo, mut hi) = (0.0, 1.5);
        for _ in 0..8 {
            let mid = 0.5 * (lo + hi);
            set(b, mid)?;
            if self.arm_depth(b, side, other, solid) > MAX_PENETRATION {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        set(b, hi)
    }

    /// Deepest point of either body inside the other, every vertex tested (metres).
    fn exact_penetration(&self, a: &Placed, sa: &Solid, b: &Placed, sb: &Solid) -> f32 {
        let mut worst = 0f32;
        for (x, sx, y) in [(a, sa, b), (b, sb, a)] {
            let pts: Vec<[f32; 3]> = in_frame_of(x, y).collect();
            for (_, depth) in sx.sdf().points_inside(&pts) {
                worst = worst.max(depth);
            }
        }
        worst
    }

    /// Closest distance between two placed bodies (metres), `None` when over 25 cm.
    fn closest_distance(&self, a: &Placed, sa: &Solid, b: &Placed, sb: &Solid) -> Option<f32> {
        const NEAR: f32 = 0.25;
        let mut best = f32::INFINITY;
        for (x, sx, y) in [(a, sa, b), (b, sb, a)] {
            let pts: Vec<[f32; 3]> = in_frame_of(x, y)
                .filter(|p| (0..3).all(|k| p[k] > sx.lo[k] - NEAR && p[k] < sx.hi[k] + NEAR))
                .collect();
            if pts.is_empty() {
                continue;
            }
            // The distance only: the sign of far points is not reliable (overlaps are found by
            // the contact and penetration checks).
            for c in sx.sdf().closest_points(&pts) {
                best = best.min(c.signed_distance.abs());
            }
        }
        (best <= NEAR).then_some(best)
    }

    /// Composes a `contact` scene: people, poses and placement (see the module documentation).
    pub(super) fn compose_contact(&self, rng: &mut Rng) -> Result<Composed, SynthError> {
        let negative = rng.chance(NEGATIVE_SHARE);
        let three = rng.chance(THREE_SHARE);
        // Who meets whom, and how, is drawn once for the first KEEP_KIND_TRIES tries (each try
        // draws new people, poses and targets), then again for every try, so that kinds that
        // are harder to compose keep their share.
        let n = if three { 3 } else { 2 };
        let draw = |rng: &mut Rng| -> Vec<(usize, ContactKind)> {
            (1..n)
                .map(|k| {
                    let receiver = if k == 1 { 0 } else { rng.below(k) };
                    (receiver, ContactKind::draw(rng, k > 1, negative))
                })
                .collect()
        };
        let mut pairs = draw(rng);
        let mut kept = None;
        for attempt in 1..=COMPOSE_TRIES {
            if attempt > KEEP_KIND_TRIES {
                pairs = draw(rng);
            }
            let (c, ok) = self.compose_once(rng, negative, &pairs, attempt)?;
            kept = Some(c);
            if ok {
                break;
            }
        }
        kept.ok_or_else(|| SynthError::Body("no composition".into()))
    }

    /// One composition; true when it is what was asked for (every pair in its intended contact,
    /// or, for a negative, no contact at all).
    fn compose_once(
        &self,
        rng: &mut Rng,
        negative: bool,
        pairs: &[(usize, ContactKind)],
        attempt: u32,
    ) -> Result<(Composed, bool), SynthError> {
        // The last two tries use body kinds, which nearly always end touching.
        let late = attempt + 2 > COMPOSE_TRIES;
        let yaw = rng.range(-0.8, 0.8);
        let mut bodies = vec![self.prior_person(rng, yaw)?];
        let mut plan: Vec<Plan> = Vec::new();
        for (k, &(receiver, kind)) in (1..).zip(pairs) {
            let mut kind = kind;
            if late {
                kind = [
                    ContactKind::BackToBack,
                    ContactKind::SideBySide,
                    ContactKind::FrontToBack,
                ][rng.below(3)];
            }
            let mut actor = self.prior_person(rng, 0.0)?;
            let Some(approach) =
                self.compose_pair(&mut bodies[receiver], &mut actor, kind, k == 1, rng)?
            else {
                // Out of reach: this try fails as a whole.
                bodies.push(actor);
                return self.finish(bodies, plan, negative, attempt, false, rng);
            };
            bodies.push(actor);
            plan.push(Plan {
                receiver,
                kind,
                approach,
            });
        }
        self.finish(bodies, plan, negative, attempt, true, rng)
    }

    /// Places the actors, makes the negatives, checks the contacts.
    fn finish(
        &self,
        bodies: Vec<Body>,
        plan: Vec<Plan>,
        negative: bool,
        attempt: u32,
        planned: bool,
        rng: &mut Rng,
    ) -> Result<(Composed, bool), SynthError> {
        let mut bodies = bodies;
        let mut plan = plan;
        if planned && !plan.is_empty() {
            // Turn the whole group about the vertical so that the first pair is seen from the
            // side, more or less (the camera looks along +Y, within +-60 degrees): an actor
            // behind its receiver would otherwise be hidden.
            let d = plan[0].approach.dir;
            let want = if rng.chance(0.5) { 0.0 } else { PI } + rng.range(-0.5, 0.5);
            let turn = want - angle(d);
            for b in bodies.iter_mut() {
                b.p.params.global_rotation[2] += turn;
                let o = rot_z(turn, [b.p.offset[0] as f64, b.p.offset[1] as f64]);
                b.p.offset = [o[0] as f32, o[1] as f32, 0.0];
                self.repose(b)?;
            }
            for p in plan.iter_mut() {
                p.approach.dir = rot_z(turn, p.approach.dir);
            }
        }
        let mut placed: Vec<Placed> = bodies.into_iter().map(|b| b.p).collect();
        let n = placed.len();
        let sdfs: Vec<Solid> = placed
            .iter()
            .map(|p| Solid::new(super::TriMesh::new(p.local.clone(), self.faces.clone())))
            .collect();
        let poses = "pose prior models/prior/pose_gmm.safetensors (CMU mocap)";
        if !planned || plan.len() + 1 != n {
            let composed = Composed {
                placed,
                sdfs,
                max_penetration: 0.0,
                interaction: Interaction {
                    negative,
                    pairs: Vec::new(),
                    tries: attempt,
                    poses,
                },
            };
            return Ok((composed, false));
        }
        let mut dirs = vec![[0f32; 2]; n];
        for (k, p) in plan.iter().enumerate() {
            if !p.approach.fixed {
                dirs[k + 1] = [p.approach.dir[0] as f32, p.approach.dir[1] as f32];
            }
        }
        self.place_people(&mut placed, &sdfs, &dirs, true);
        if negative {
            // Move each actor out along its approach (and with its receiver's move), to a
            // drawn gap from everyone placed before it.
            let mut moved = vec![[0f32; 2]; n];
            for k in 1..n {
                let r = plan[k - 1].receiver;
                let d = dirs[k];
                let want = rng.range(NEGATIVE_GAP_M.0, NEGATIVE_GAP_M.1) as f32;
                let mut t = want;
                let base = [
                    placed[k].offset[0] + moved[r][0],
                    placed[k].offset[1] + moved[r][1],
                ];
                for _ in 0..8 {
                    placed[k].offset[0] = base[0] + d[0] * t;
                    placed[k].offset[1] = base[1] + d[1] * t;
                    let gap = (0..k)
                        .filter_map(|j| {
                            self.closest_distance(&placed[j], &sdfs[j], &placed[k], &sdfs[k])
                        })
                        .fold(f32::INFINITY, f32::min);
                    if !gap.is_finite() {
                        // Over 25 cm from everyone: come back in.
                        t -= 0.05;
                        continue;
                    }
                    if (gap - want).abs() < 0.004 && gap > 0.016 {
                        break;
                    }
                    t += want - gap;
                }
                moved[k] = [
                    placed[k].offset[0] - (base[0] - moved[r][0]),
                    placed[k].offset[1] - (base[1] - moved[r][1]),
                ];
            }
        }
        // Deepest interpenetration and the contacts as the truth will find them.
        // Every vertex is tested without the outside-cell cache of the search: with a body
        // whose own parts cross (an arm through its chest), the sign at a cached cell centre
        // can be wrong, and the evaluation's penetration measure tests every vertex.
        let mut worst = 0f32;
        for a in 0..n {
            for b in a + 1..n {
                worst =
                    worst.max(self.exact_penetration(&placed[a], &sdfs[a], &placed[b], &sdfs[b]));
            }
        }
        let verts: Vec<Vec<[f32; 3]>> = placed.iter().map(|p| p.vertices()).collect();
        let refs: Vec<&[[f32; 3]]> = verts.iter().map(|v| v.as_slice()).collect();
        let offsets: Vec<[f32; 3]> = placed.iter().map(|p| p.offset).collect();
        let (contacts, _, _) = self.contacts(&refs, &sdfs, &offsets);
        let regions = self.model.regions();
        let mut pairs = Vec::new();
        let mut ok = worst <= MAX_PENETRATION;
        for (k, plan) in plan.iter().enumerate() {
            let (r, kind, hands) = (&plan.receiver, &plan.kind, &plan.approach.hands);
            let actor = k + 1;
            let (lo, hi) = ((*r).min(actor), (*r).max(actor));
            let found = contacts.iter().find(|c| c.people == [lo, hi]);
            let hand_prefixes: Vec<String> = hands
                .iter()
                .map(|&s| match s {
                    Side::Left => "hand.L.".to_string(),
                    Side::Right => "hand.R.".to_string(),
                })
                .collect();
            let intended = found.is_some_and(|c| {
                c.regions.iter().any(|pair| {
                    let (ra, rr) = if lo == actor {
                        (pair[0], pair[1])
                    } else {
                        (pair[1], pair[0])
                    };
                    let an = regions[ra as usize].name.as_str();
                    let rn = regions[rr as usize].name.as_str();
                    (if hand_prefixes.is_empty() || *kind == ContactKind::Hug {
                        UPPER.iter().any(|p| an.starts_with(p))
                    } else {
                        hand_prefixes.iter().any(|h| an.starts_with(h))
                    }) && kind.receiver_regions().iter().any(|p| rn.starts_with(p))
                })
            });
            let gap = if found.is_some() {
                Some(0.0)
            } else {
                (0..actor)
                    .filter_map(|j| {
                        self.closest_distance(&placed[j], &sdfs[j], &placed[actor], &sdfs[actor])
                    })
                    .reduce(f32::min)
            };
            if negative {
                ok &= contacts.is_empty();
            } else {
                ok &= intended;
            }
            debug_assert!(kind.uses_hands() != hand_prefixes.is_empty());
            pairs.push(InteractionPair {
                people: [*r, actor],
                kind: *kind,
                hands: hands.iter().map(|&s| side_name(s)).collect(),
                intended,
                gap_m: gap,
            });
        }
        Ok((
            Composed {
                placed,
                sdfs,
                max_penetration: worst,
                interaction: Interaction {
                    negative,
                    pairs,
                    tries: attempt,
                    poses,
                },
            },
            ok,
        ))
    }
}

/// `y`'s posed vertices in `x`'s local frame (where `x`'s solid lies): shifted by the difference of
/// their horizontal offsets.
fn in_frame_of<'a>(x: &Placed, y: &'a Placed) -> impl Iterator<Item = [f32; 3]> + 'a {
    let shift = [0, 1, 2].map(|k| y.offset[k] - x.offset[k]);
    y.local
        .iter()
        .map(move |v| [v[0] + shift[0], v[1] + shift[1], v[2] + shift[2]])
}
