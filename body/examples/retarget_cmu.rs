//! Retargets CMU motion capture to the body model's 23 fitted bones, for fitting the pose prior
//! (`tools/fit_pose_prior.py`, `docs/prior.md`).
//!
//! Forward kinematics of each CMU skeleton gives joint positions per frame; the body model's
//! bone rotations are fitted to the normalised directions of corresponding segments (hip to
//! knee, knee to ankle, ...) by Levenberg-Marquardt with a small regulariser (twist is not seen by
//! directions; knees and elbows are held close to hinges). The root's rotation is fitted too and
//! then dropped: the prior covers the 69 body-pose numbers only.
//!
//! ```text
//! cargo run --release -p troupe-body --example retarget_cmu -- \
//!     --data ../shared/data/poses --model models/body/anny_notoes_collapse10pc.safetensors \
//!     --out target/prior/poses [--limit-files N] [--views 6]
//! ```
//! With `--motions assets/motions` it writes instead the motion clips that `troupe synth --video`
//! plays (`CLIPS` below; `assets/motions/README.md`): per frame at 30 fps the root rotation, the
//! 23 bone rotations and the root's position, into `cmu_clips.f32` and `cmu_clips.json`.
//!
//! Writes `<out>.f32` (frames x 69 little-endian float32, `BodyParams::body_pose` flattened),
//! `<out>.json` (per sequence: set, split, action, file, first row, frame count, subsampling,
//! mean direction residual) and, with `--views`, `<out>_views.json` (mocap points and posed body
//! joints of a few frames, for `tools/fit_pose_prior_view.py`).

// run by hand on known data: a panic with its message is the report, a NaN shows in the output
#![allow(clippy::unwrap_used, clippy::disallowed_methods)]

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use troupe_body::{rotation, BodyModel};

/// A point of the body model that moves rigidly with one fitted bone: `owner` indexes
/// `Rig::fitted`, `p0` is its position at the zero pose.
#[derive(Clone, Copy, Debug)]
struct RigPoint {
    owner: usize,
    p0: Vector3<f64>,
}

/// Rigid-chain kinematics of the fitted bones (exact for bone heads, the unfitted bones between
/// fitted ones having rotation 0; keypoints are taken as rigid with their bone).
struct Rig {
    /// Root first, then `BodyModel::body_bones()`.
    fitted: Vec<usize>,
    /// Per fitted bone: the fitted owner of its parent (None for the root).
    fitted_parent: Vec<Option<usize>>,
    /// Per bone of the model: the fitted bone at or above it.
    owner: Vec<usize>,
    parents: Vec<Option<usize>>,
    names: Vec<String>,
    w0: Vec<Vector3<f64>>,
    kp_names: Vec<String>,
    kp0: Vec<Vector3<f64>>,
}

impl Rig {
    fn new(model: &BodyModel) -> Result<Self> {
        let names = model.bone_names().to_vec();
        let parents = model.parents().to_vec();
        let root = parents
            .iter()
            .position(|p| p.is_none())
            .ok_or_else(|| anyhow!("the model has no root bone"))?;
        let mut fitted = vec![root];
        fitted.extend_from_slice(model.body_bones());
        let mut owner = vec![usize::MAX; names.len()];
        for b in 0..names.len() {
            let mut c = b;
            loop {
                if let Some(i) = fitted.iter().position(|&f| f == c) {
                    owner[b] = i;
                    break;
                }
                match parents[c] {
                    Some(p) => c = p,
                    None => bail!("bone {} has no fitted ancestor", names[b]),
                }
            }
        }
        let fitted_parent = fitted
            .iter()
            .map(|&f| parents[f].map(|p| owner[p]))
            .collect();
        let params = model.neutral_params();
        let posed = model.pose(&params)?;
        let v = |p: &[f64; 3]| Vector3::new(p[0], p[1], p[2]);
        Ok(Rig {
            fitted,
            fitted_parent,
            owner,
            parents,
            names,
            w0: posed.joints.iter().map(v).collect(),
            kp_names: model.keypoint_names().to_vec(),
            kp0: posed.keypoints.iter().map(v).collect(),
        })
    }

    fn bone(&self, name: &str) -> Result<usize> {
        self.names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| anyhow!("the body model has no bone {name}"))
    }

    /// The head of a bone (moves with its parent's fitted owner).
    fn joint(&self, name: &str) -> Result<RigPoint> {
        let b = self.bone(name)?;
        let owner = match self.parents[b] {
            Some(p) => self.owner[p],
            None => 0,
        };
        Ok(RigPoint {
            owner,
            p0: self.w0[b],
        })
    }

    /// A point at a zero-pose offset from a bone's head, moving with that bone.
    fn attached(&self, name: &str, offset: Vector3<f64>) -> Result<RigPoint> {
        let b = self.bone(name)?;
        Ok(RigPoint {
            owner: self.owner[b],
            p0: self.w0[b] + offset,
        })
    }

    /// The mean of keypoints, taken as moving with bone `name`.
    fn keypoints(&self, kps: &[&str], name: &str) -> Result<RigPoint> {
        let b = self.bone(name)?;
        let mut p0 = Vector3::zeros();
        for k in kps {
            let i = self
                .kp_names
                .iter()
                .position(|n| n == k)
                .ok_or_else(|| anyhow!("the body model has no keypoint {k}"))?;
            p0 += self.kp0[i];
        }
        Ok(RigPoint {
            owner: self.owner[b],
            p0: p0 / kps.len() as f64,
        })
    }

    /// Global rotations (Q) and head positions (W) of the fitted bones; `theta` is 3 per fitted
    /// bone, root first.
    fn kinematics(&self, theta: &[f64]) -> (Vec<Matrix3<f64>>, Vec<Vector3<f64>>) {
        let n = self.fitted.len();
        let mut q = vec![Matrix3::identity(); n];
        let mut w = vec![Vector3::zeros(); n];
        // Parents precede children in the model's bone order (not always in the fitted order).
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| self.fitted[i]);
        for i in order {
            let d = rotation::exp(&Vector3::new(
                theta[3 * i],
                theta[3 * i + 1],
                theta[3 * i + 2],
            ));
            match self.fitted_parent[i] {
                None => {
                    q[i] = d;
                    w[i] = self.w0[self.fitted[i]];
                }
                Some(p) => {
                    q[i] = q[p] * d;
                    w[i] = w[p] + q[p] * (self.w0[self.fitted[i]] - self.w0[self.fitted[p]]);
                }
            }
        }
        (q, w)
    }

    fn position(&self, kin: &(Vec<Matrix3<f64>>, Vec<Vector3<f64>>), p: &RigPoint) -> Vector3<f64> {
        kin.1[p.owner] + kin.0[p.owner] * (p.p0 - self.w0[self.fitted[p.owner]])
    }
}

/// One corresponding segment: body-model points a -> b against mocap points A -> B.
struct Segment {
    a: RigPoint,
    b: RigPoint,
    src_a: usize,
    src_b: usize,
    weight: f64,
}

/// Regularisation per parameter (3 per fitted bone, root first): `rows` x `3 * fitted` matrix.
/// Also gives the hinges (fitted bone, flexion axis): knees and elbows, whose flexion is
/// positive about the axis (a negative one, hyperextension, is penalised in `residuals`).
fn regulariser(rig: &Rig, general: f64, hinge: f64) -> Result<Reg> {
    let mut hinges = Vec::new();
    let n = rig.fitted.len();
    let mut rows: Vec<[f64; 3]> = Vec::new();
    let mut cols = Vec::new();
    for i in 1..n {
        let name = &rig.names[rig.fitted[i]];
        let side = &name[name.len().saturating_sub(2)..];
        let axis = if name.starts_with("lowerleg01") {
            // The knee: flexion about the body's left-right axis at the reference pose.
            let joints = [
                format!("upperleg01{side}"),
                name.clone(),
                format!("foot{side}"),
            ];
            Some((Vector3::x(), bend(rig, &joints, &Vector3::x())?))
        } else if name.starts_with("lowerarm01") {
            // The elbow: flexion brings the forearm to the front (-Y).
            let up = rig.w0[rig.bone(&format!("upperarm01{side}"))?];
            let lo = rig.w0[rig.bone(name)?];
            let h = (lo - up).normalize().cross(&-Vector3::y()).normalize();
            let joints = [
                format!("upperarm01{side}"),
                name.clone(),
                format!("wrist{side}"),
            ];
            Some((h, bend(rig, &joints, &h)?))
        } else {
            None
        };
        for k in 0..3 {
            let mut e = [0.0; 3];
            e[k] = general;
            rows.push(e);
            cols.push(i);
        }
        if let Some((h, bend0)) = axis {
            hinges.push((i, h, bend0));
            // Penalise the part of the rotation off the hinge axis: (I - h h^T) theta.
            let m = Matrix3::identity() - h * h.transpose();
            for r in 0..3 {
                rows.push([hinge * m[(r, 0)], hinge * m[(r, 1)], hinge * m[(r, 2)]]);
                cols.push(i);
            }
        }
    }
    let mut out = DMatrix::zeros(rows.len(), 3 * n);
    for (r, (row, &c)) in rows.iter().zip(&cols).enumerate() {
        for k in 0..3 {
            out[(r, 3 * c + k)] = row[k];
        }
    }
    Ok((out, hinges))
}

/// Weight of the hyperextension penalty of knees and elbows (per radian).
const HYPEREXTENSION: f64 = 3.0;
/// Hyperextension allowed beyond a straight limb before the penalty starts (radians, 5 degrees).
const HYPEREXTENSION_FREE: f64 = 0.0873;

/// The flexion (radians, about `axis`) of the chain a -> b -> c at the body model's reference
/// pose: the limb is straight at rotation `-bend`.
fn bend(rig: &Rig, joints: &[String; 3], axis: &Vector3<f64>) -> Result<f64> {
    let p: Vec<Vector3<f64>> = joints
        .iter()
        .map(|j| rig.bone(j).map(|b| rig.w0[b]))
        .collect::<Result<_>>()?;
    let u = p[1] - p[0];
    let v = p[2] - p[1];
    // Signed angle from u to v about the axis, in the plane normal to it.
    let u = (u - axis * axis.dot(&u)).normalize();
    let v = (v - axis * axis.dot(&v)).normalize();
    Ok(axis.dot(&u.cross(&v)).atan2(u.dot(&v)))
}

fn residuals(
    rig: &Rig,
    segs: &[Segment],
    reg: &Reg,
    src: &[Vector3<f64>],
    theta: &[f64],
) -> DVector<f64> {
    let (reg, hinges) = reg;
    let kin = rig.kinematics(theta);
    let mut r = DVector::zeros(3 * segs.len() + reg.nrows() + hinges.len());
    for (s, seg) in segs.iter().enumerate() {
        let d = (rig.position(&kin, &seg.b) - rig.position(&kin, &seg.a)).normalize();
        let t = (src[seg.src_b] - src[seg.src_a]).normalize();
        for k in 0..3 {
            r[3 * s + k] = seg.weight * (d[k] - t[k]);
        }
    }
    let rr = reg * DVector::from_column_slice(theta);
    r.rows_mut(3 * segs.len(), reg.nrows()).copy_from(&rr);
    for (h, (i, axis, bend0)) in hinges.iter().enumerate() {
        let flexion = axis.dot(&Vector3::new(
            theta[3 * i],
            theta[3 * i + 1],
            theta[3 * i + 2],
        ));
        r[3 * segs.len() + reg.nrows() + h] =
            HYPEREXTENSION * (flexion + bend0 + HYPEREXTENSION_FREE).min(0.0);
    }
    r
}

/// The linear regulariser and the hinges (fitted bone, flexion axis, flexion at the reference).
type Reg = (DMatrix<f64>, Vec<(usize, Vector3<f64>, f64)>);

/// Levenberg-Marquardt from `theta` (updated in place); returns the mean angle (degrees) between
/// fitted and mocap segment directions.
fn fit(
    rig: &Rig,
    segs: &[Segment],
    reg: &Reg,
    src: &[Vector3<f64>],
    theta: &mut [f64],
    iterations: usize,
) -> f64 {
    let n = theta.len();
    let mut lambda = 1e-3;
    let mut r = residuals(rig, segs, reg, src, theta);
    let mut cost = r.norm_squared();
    let h = 1e-6;
    for _ in 0..iterations {
        let mut jac = DMatrix::zeros(r.len(), n);
        let mut t = theta.to_vec();
        for j in 0..n {
            t[j] = theta[j] + h;
            let rp = residuals(rig, segs, reg, src, &t);
            t[j] = theta[j];
            jac.set_column(j, &((rp - &r) / h));
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for d in 0..n {
                a[(d, d)] += lambda * (1.0 + jtj[(d, d)]);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let cand: Vec<f64> = theta.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            let rc = residuals(rig, segs, reg, src, &cand);
            let cc = rc.norm_squared();
            if cc < cost {
                theta.copy_from_slice(&cand);
                r = rc;
                let gain = cost - cc;
                cost = cc;
                lambda = (lambda * 0.3).max(1e-7);
                improved = gain > 1e-10;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    // Mean angle between directions.
    let kin = rig.kinematics(theta);
    let mut total = 0.0;
    for seg in segs {
        let d = (rig.position(&kin, &seg.b) - rig.position(&kin, &seg.a)).normalize();
        let t = (src[seg.src_b] - src[seg.src_a]).normalize();
        let e = d.dot(&t).clamp(-1.0, 1.0).acos().to_degrees();
        if std::env::var("SEG_DEBUG").is_ok() {
            eprintln!("  seg {}->{} {:.1} deg", seg.src_a, seg.src_b, e);
        }
        total += e;
    }
    total / segs.len() as f64
}

/// Wraps a rotation vector into the ball of radius pi (same rotation).
fn canonical(theta: &mut [f64]) {
    for c in theta.chunks_mut(3) {
        let v = Vector3::new(c[0], c[1], c[2]);
        let a = v.norm();
        if a > std::f64::consts::PI {
            let axis = v / a;
            let wrapped = a - 2.0
                * std::f64::consts::PI
                * ((a + std::f64::consts::PI) / (2.0 * std::f64::consts::PI)).floor();
            let nv = axis * wrapped;
            c.copy_from_slice(nv.as_slice());
        }
    }
}

fn read_gz(path: &Path) -> Result<String> {
    let file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    let mut s = String::new();
    flate2::read::GzDecoder::new(file)
        .read_to_string(&mut s)
        .with_context(|| format!("{}: not a readable gzip text file", path.display()))?;
    Ok(s)
}

/// Y-up mocap axes (x the subject's left, z the front) to the body model's (Z up, -Y front).
fn to_model_axes(p: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.x, -p.z, p.y)
}

// ---------------------------------------------------------------- CMU expmap (38 joints)

struct ExpmapSkeleton {
    parents: Vec<i64>,
    offsets: Vec<Vector3<f64>>,
}

fn expmap_skeleton(path: &Path) -> Result<ExpmapSkeleton> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let parents: Vec<i64> = serde_json::from_value(v["parents"].clone())?;
    let offsets: Vec<[f64; 3]> = serde_json::from_value(v["offsets"].clone())?;
    Ok(ExpmapSkeleton {
        parents,
        offsets: offsets.iter().map(|o| Vector3::from(*o)).collect(),
    })
}

/// Joint positions (model axes) of one row: R_j = exp(r_j) R_parent, p_j = R_parent^T o_j + p_parent
/// (the source's row-vector convention written with column vectors).
fn expmap_fk(sk: &ExpmapSkeleton, row: &[f64]) -> Vec<Vector3<f64>> {
    let n = sk.parents.len();
    let mut r = vec![Matrix3::identity(); n];
    let mut p = vec![Vector3::zeros(); n];
    for j in 0..n {
        let e = rotation::exp(&Vector3::new(
            row[3 + 3 * j],
            row[4 + 3 * j],
            row[5 + 3 * j],
        ));
        if sk.parents[j] < 0 {
            r[j] = e;
            p[j] = sk.offsets[j] + Vector3::new(row[0], row[1], row[2]);
        } else {
            let q = sk.parents[j] as usize;
            r[j] = e * r[q];
            p[j] = r[q].transpose() * sk.offsets[j] + p[q];
        }
    }
    // Appended: the midpoint of the hip joints (index 38).
    p.push((p[2] + p[8]) / 2.0);
    p.into_iter().map(to_model_axes).collect()
}

// ---------------------------------------------------------------- BVH

struct BvhJoint {
    name: String,
    parent: Option<usize>,
    offset: Vector3<f64>,
    channels: Vec<String>,
    first_channel: usize,
}

struct Bvh {
    joints: Vec<BvhJoint>,
    frames: Vec<Vec<f64>>,
    frame_time: f64,
}

fn parse_bvh(text: &str, path: &Path) -> Result<Bvh> {
    let mut tok = text.split_whitespace().peekable();
    let mut joints: Vec<BvhJoint> = Vec::new();
    let mut stack: Vec<Option<usize>> = Vec::new();
    let mut n_channels = 0;
    let bad = |what: &str| anyhow!("{}: bad BVH ({what})", path.display());
    let mut pending_end = false;
    while let Some(t) = tok.next() {
        match t {
            "HIERARCHY" => {}
            "ROOT" | "JOINT" => {
                let name = tok.next().ok_or_else(|| bad("joint name"))?.to_string();
                let parent = stack.last().copied().flatten();
                joints.push(BvhJoint {
                    name,
                    parent,
                    offset: Vector3::zeros(),
                    channels: vec![],
                    first_channel: n_channels,
                });
                pending_end = false;
            }
            "End" => {
                tok.next();
                pending_end = true;
            }
            "{" => {
                if pending_end {
                    stack.push(None);
                } else {
                    stack.push(Some(joints.len() - 1));
                }
            }
            "}" => {
                stack.pop();
                pending_end = false;
            }
            "OFFSET" => {
                let mut o = [0.0; 3];
                for v in &mut o {
                    *v = tok.next().ok_or_else(|| bad("offset"))?.parse()?;
                }
                if !pending_end {
                    if let Some(j) = joints.last_mut() {
                        j.offset = Vector3::from(o);
                    }
                }
            }
            "CHANNELS" => {
                let k: usize = tok.next().ok_or_else(|| bad("channel count"))?.parse()?;
                let j = joints
                    .last_mut()
                    .ok_or_else(|| bad("channels before a joint"))?;
                j.first_channel = n_channels;
                for _ in 0..k {
                    j.channels
                        .push(tok.next().ok_or_else(|| bad("channel"))?.to_string());
                }
                n_channels += k;
            }
            "MOTION" => break,
            other => bail!("{}: bad BVH (unexpected {other})", path.display()),
        }
    }
    if tok.next() != Some("Frames:") {
        return Err(bad("no Frames:"));
    }
    let n_frames: usize = tok.next().ok_or_else(|| bad("frame count"))?.parse()?;
    if tok.next() != Some("Frame") || tok.next() != Some("Time:") {
        return Err(bad("no Frame Time:"));
    }
    let frame_time: f64 = tok.next().ok_or_else(|| bad("frame time"))?.parse()?;
    let values: Vec<f64> = tok.map(|t| t.parse::<f64>()).collect::<Result<_, _>>()?;
    if values.len() < n_frames * n_channels {
        bail!(
            "{}: truncated BVH ({} values for {n_frames} frames of {n_channels} channels)",
            path.display(),
            values.len()
        );
    }
    let frames = values
        .chunks(n_channels)
        .take(n_frames)
        .map(|c| c.to_vec())
        .collect();
    Ok(Bvh {
        joints,
        frames,
        frame_time,
    })
}

fn axis_rotation(axis: char, degrees: f64) -> Matrix3<f64> {
    let a = degrees.to_radians();
    let v = match axis {
        'X' => Vector3::x(),
        'Y' => Vector3::y(),
        _ => Vector3::z(),
    };
    rotation::exp(&(v * a))
}

fn bvh_fk(bvh: &Bvh, frame: &[f64]) -> Vec<Vector3<f64>> {
    let n = bvh.joints.len();
    let mut r = vec![Matrix3::identity(); n];
    let mut p = vec![Vector3::zeros(); n];
    for (j, joint) in bvh.joints.iter().enumerate() {
        let mut local = Matrix3::identity();
        let mut pos = joint.offset;
        for (c, ch) in joint.channels.iter().enumerate() {
            let v = frame[joint.first_channel + c];
            let axis = ch.chars().next().unwrap_or('X');
            if ch.ends_with("rotation") {
                local *= axis_rotation(axis, v);
            } else if ch.ends_with("position") {
                let k = match axis {
                    'X' => 0,
                    'Y' => 1,
                    _ => 2,
                };
                pos[k] = v;
            }
        }
        match joint.parent {
            None => {
                r[j] = local;
                p[j] = pos;
            }
            Some(q) => {
                r[j] = r[q] * local;
                p[j] = p[q] + r[q] * pos;
            }
        }
    }
    p.into_iter().map(to_model_axes).collect()
}

/// Joint positions of a BVH frame, with the midpoints of the eyes and of the thighs appended.
fn bvh_points(bvh: &Bvh, frame: &[f64]) -> Vec<Vector3<f64>> {
    let mut p = bvh_fk(bvh, frame);
    let l = bvh.joints.iter().position(|j| j.name == "CC_Base_L_Eye");
    let r = bvh.joints.iter().position(|j| j.name == "CC_Base_R_Eye");
    let m = match (l, r) {
        (Some(l), Some(r)) => (p[l] + p[r]) / 2.0,
        _ => p[0],
    };
    p.push(m);
    let l = bvh.joints.iter().position(|j| j.name == "CC_Base_L_Thigh");
    let r = bvh.joints.iter().position(|j| j.name == "CC_Base_R_Thigh");
    let m = match (l, r) {
        (Some(l), Some(r)) => (p[l] + p[r]) / 2.0,
        _ => p[0],
    };
    p.push(m);
    p
}

// ---------------------------------------------------------------- correspondences

fn expmap_segments(rig: &Rig) -> Result<Vec<Segment>> {
    let j = |n: &str| rig.joint(n);
    let mut s = Vec::new();
    let mut add = |a: RigPoint, b: RigPoint, src_a: usize, src_b: usize, weight: f64| {
        s.push(Segment {
            a,
            b,
            src_a,
            src_b,
            weight,
        })
    };
    // Mocap joints (skeleton.json): 0 root (above the hips), 2/3/4/6 left hip/knee/ankle/toe end,
    // 8/9/10/12 right, 14 mid spine, 15 thorax (where the clavicles start), 17 neck, 18 head
    // base, 19 head top, 21/22/23/25 left shoulder/elbow/wrist/hand, 30/31/32/34 right; 38 the
    // hips' midpoint (appended by `expmap_fk`).
    let hips = hip_middle(rig)?;
    add(j("upperleg01.R")?, j("upperleg01.L")?, 8, 2, 2.0);
    add(hips, j("spine02")?, 38, 14, 1.5);
    add(j("spine02")?, j("spine01")?, 14, 15, 1.0);
    add(j("spine01")?, j("neck01")?, 15, 17, 1.0);
    add(j("neck01")?, j("head")?, 17, 18, 1.0);
    add(
        j("head")?,
        rig.attached("head", Vector3::new(0.0, 0.0, 0.15))?,
        18,
        19,
        0.7,
    );
    add(j("upperarm01.R")?, j("upperarm01.L")?, 30, 21, 1.0);
    for (side, hip, knee, ankle, toe, sh, el, wr, ha) in [
        (".L", 2, 3, 4, 6, 21, 22, 23, 25),
        (".R", 8, 9, 10, 12, 30, 31, 32, 34),
    ] {
        let foot = if side == ".L" { "left" } else { "right" };
        let toes = rig.keypoints(
            &[&format!("{foot}_big_toe"), &format!("{foot}_small_toe")],
            &format!("foot{side}"),
        )?;
        add(
            j(&format!("upperleg01{side}"))?,
            j(&format!("lowerleg01{side}"))?,
            hip,
            knee,
            1.0,
        );
        add(
            j(&format!("lowerleg01{side}"))?,
            j(&format!("foot{side}"))?,
            knee,
            ankle,
            1.0,
        );
        add(j(&format!("foot{side}"))?, toes, ankle, toe, 0.7);
        add(j("spine01")?, j(&format!("upperarm01{side}"))?, 15, sh, 1.0);
        add(
            j(&format!("upperarm01{side}"))?,
            j(&format!("lowerarm01{side}"))?,
            sh,
            el,
            1.0,
        );
        add(
            j(&format!("lowerarm01{side}"))?,
            j(&format!("wrist{side}"))?,
            el,
            wr,
            1.0,
        );
        add(
            j(&format!("wrist{side}"))?,
            j(&format!("finger3-1{side}"))?,
            wr,
            ha,
            0.5,
        );
    }
    Ok(s)
}

/// The midpoint of the body model's hip joints (moves with the root).
fn hip_middle(rig: &Rig) -> Result<RigPoint> {
    let l = rig.joint("upperleg01.L")?;
    let r = rig.joint("upperleg01.R")?;
    Ok(RigPoint {
        owner: l.owner,
        p0: (l.p0 + r.p0) / 2.0,
    })
}

fn bvh_segments(rig: &Rig, bvh: &Bvh) -> Result<Vec<Segment>> {
    let names: HashMap<&str, usize> = bvh
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| (j.name.as_str(), i))
        .collect();
    let b = |n: &str| -> Result<usize> {
        match n {
            // Appended by `bvh_points`.
            "eyes" => Ok(bvh.joints.len()),
            "hips" => Ok(bvh.joints.len() + 1),
            _ => names
                .get(format!("CC_Base_{n}").as_str())
                .copied()
                .ok_or_else(|| anyhow!("BVH has no joint CC_Base_{n}")),
        }
    };
    for n in ["L_Eye", "R_Eye", "L_Thigh", "R_Thigh"] {
        b(n)?;
    }
    let j = |n: &str| rig.joint(n);
    let eyes = {
        let l = rig.joint("eye.L")?;
        let r = rig.joint("eye.R")?;
        RigPoint {
            owner: l.owner,
            p0: (l.p0 + r.p0) / 2.0,
        }
    };
    let mut list: Vec<(RigPoint, RigPoint, String, String, f64)> = vec![
        (
            j("upperleg01.R")?,
            j("upperleg01.L")?,
            "R_Thigh".into(),
            "L_Thigh".into(),
            2.0,
        ),
        (
            hip_middle(rig)?,
            j("spine02")?,
            "hips".into(),
            "Spine02".into(),
            1.5,
        ),
        (
            j("spine02")?,
            j("neck01")?,
            "Spine02".into(),
            "NeckTwist01".into(),
            1.0,
        ),
        (
            j("clavicle.R")?,
            j("clavicle.L")?,
            "R_Clavicle".into(),
            "L_Clavicle".into(),
            1.0,
        ),
        (
            j("neck01")?,
            j("head")?,
            "NeckTwist01".into(),
            "Head".into(),
            1.0,
        ),
        (j("head")?, eyes, "Head".into(), "eyes".into(), 0.7),
    ];
    for (side, s2) in [(".L", "L_"), (".R", "R_")] {
        let foot = if side == ".L" { "left" } else { "right" };
        let toes = rig.keypoints(
            &[&format!("{foot}_big_toe"), &format!("{foot}_small_toe")],
            &format!("foot{side}"),
        )?;
        let jj = |n: &str| j(&format!("{n}{side}"));
        let m = |n: &str| format!("{s2}{n}");
        list.extend([
            (
                jj("upperleg01")?,
                jj("lowerleg01")?,
                m("Thigh"),
                m("Calf"),
                1.0,
            ),
            (jj("lowerleg01")?, jj("foot")?, m("Calf"), m("Foot"), 1.0),
            (jj("foot")?, toes, m("Foot"), m("MidToe1"), 0.7),
            (
                jj("clavicle")?,
                jj("upperarm01")?,
                m("Clavicle"),
                m("Upperarm"),
                1.0,
            ),
            (
                jj("upperarm01")?,
                jj("lowerarm01")?,
                m("Upperarm"),
                m("Forearm"),
                1.0,
            ),
            (
                jj("lowerarm01")?,
                jj("wrist")?,
                m("Forearm"),
                m("Hand"),
                1.0,
            ),
            (jj("wrist")?, jj("finger3-1")?, m("Hand"), m("Mid1"), 0.5),
        ]);
    }
    list.into_iter()
        .map(|(a, bb, sa, sb, weight)| {
            Ok(Segment {
                a,
                b: bb,
                src_a: b(&sa)?,
                src_b: b(&sb)?,
                weight,
            })
        })
        .collect()
}

// ---------------------------------------------------------------- driver

#[derive(serde::Serialize)]
struct SequenceInfo {
    set: String,
    split: String,
    action: String,
    file: String,
    first_row: usize,
    frames: usize,
    source_fps: f64,
    step: usize,
    mean_direction_error_deg: f64,
}

#[derive(serde::Serialize)]
struct View {
    file: String,
    frame: usize,
    mocap: Vec<[f64; 3]>,
    mocap_parents: Vec<i64>,
    body_joints: Vec<[f64; 3]>,
    body_parents: Vec<i64>,
    body_pose: Vec<f64>,
    mean_direction_error_deg: f64,
    /// The posed mesh (global rotation kept, root at the origin).
    vertices: Vec<[f32; 3]>,
    faces: Vec<[u32; 3]>,
}

/// Posed vertices and faces.
type Mesh = (Vec<[f32; 3]>, Vec<[u32; 3]>);

/// The body model's mesh posed with `theta` (root rotation first).
fn mesh(model: &BodyModel, theta: &[f64]) -> Result<Mesh> {
    let mut p = model.neutral_params();
    p.global_rotation = [theta[0], theta[1], theta[2]];
    for (b, r) in p.body_pose.iter_mut().enumerate() {
        *r = [theta[3 + 3 * b], theta[4 + 3 * b], theta[5 + 3 * b]];
    }
    let posed = model.pose(&p)?;
    let v = posed
        .vertices
        .iter()
        .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
        .collect();
    Ok((v, model.faces().to_vec()))
}

struct Args {
    data: PathBuf,
    model: PathBuf,
    out: PathBuf,
    limit_files: usize,
    views: usize,
    /// `--motions DIR`: write the shipped motion clips (`CLIPS`) there instead of the prior's poses.
    motions: Option<PathBuf>,
}

fn args() -> Result<Args> {
    let mut a = Args {
        data: PathBuf::from("../shared/data/poses"),
        model: PathBuf::from("models/body/anny_notoes_collapse10pc.safetensors"),
        out: PathBuf::from("target/prior/poses"),
        limit_files: usize::MAX,
        views: 0,
        motions: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or_else(|| anyhow!("{k} needs a value"));
        match k.as_str() {
            "--data" => a.data = v()?.into(),
            "--model" => a.model = v()?.into(),
            "--out" => a.out = v()?.into(),
            "--limit-files" => a.limit_files = v()?.parse()?,
            "--views" => a.views = v()?.parse()?,
            "--motions" => a.motions = Some(v()?.into()),
            _ => bail!("unknown argument {k} (see the example's documentation)"),
        }
    }
    Ok(a)
}

fn files_with(dir: &Path, suffix: &str, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("{}", dir.display()))?
        .collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.path());
    for e in entries {
        let p = e.path();
        if p.is_dir() {
            files_with(&p, suffix, out)?;
        } else if p.to_string_lossy().ends_with(suffix) {
            out.push(p);
        }
    }
    Ok(())
}

/// Retargets one sequence of mocap frames (already subsampled); returns the fitted rotations (root
/// first, 72 per frame) and
/// the mean direction error.
fn retarget(
    rig: &Rig,
    segs: &[Segment],
    reg: &Reg,
    frames: &[Vec<Vector3<f64>>],
) -> (Vec<Vec<f64>>, Vec<f64>) {
    let mut theta = vec![0.0; 3 * rig.fitted.len()];
    let mut poses = Vec::new();
    let mut errors = Vec::new();
    for (i, src) in frames.iter().enumerate() {
        // Root first on its own (a good start for the whole fit), then everything.
        let iterations = if i == 0 { 60 } else { 15 };
        let err = fit(rig, segs, reg, src, &mut theta, iterations);
        canonical(&mut theta);
        poses.push(theta.clone());
        errors.push(err);
    }
    (poses, errors)
}

fn body_view(rig: &Rig, theta: &[f64]) -> (Vec<[f64; 3]>, Vec<i64>) {
    let kin = rig.kinematics(theta);
    let mut pts = Vec::new();
    let mut parents = Vec::new();
    for b in 0..rig.names.len() {
        let n = &rig.names[b];
        if n.starts_with("finger") || n.starts_with("metacarpal") {
            continue;
        }
        let p = rig
            .joint(n)
            .map(|p| rig.position(&kin, &p))
            .unwrap_or_default();
        pts.push([p.x, p.y, p.z]);
        parents.push(rig.parents[b].map(|q| q as i64).unwrap_or(-1));
    }
    // Indices refer to bone numbers; keep a map from bone to position in `pts`.
    let kept: Vec<usize> = (0..rig.names.len())
        .filter(|&b| !rig.names[b].starts_with("finger") && !rig.names[b].starts_with("metacarpal"))
        .collect();
    let parents = parents
        .into_iter()
        .map(|p| {
            if p < 0 {
                -1
            } else {
                kept.iter()
                    .position(|&k| k == p as usize)
                    .map(|x| x as i64)
                    .unwrap_or(-1)
            }
        })
        .collect();
    (pts, parents)
}

fn main() -> Result<()> {
    let a = args()?;
    let model = BodyModel::load(&a.model)?;
    let rig = Rig::new(&model)?;
    // The rigid-chain kinematics must reproduce the model's joints.
    {
        let mut p = model.neutral_params();
        let mut theta = vec![0.0; 3 * rig.fitted.len()];
        let only: Option<usize> = std::env::var("RIG_ONLY").ok().and_then(|v| v.parse().ok());
        for (i, t) in theta.iter_mut().enumerate() {
            if only.is_none() || only == Some(i / 3) {
                *t = 0.3 * ((i as f64 * 1.7).sin());
            }
        }
        p.global_rotation = [theta[0], theta[1], theta[2]];
        for b in 0..p.body_pose.len() {
            p.body_pose[b] = [theta[3 + 3 * b], theta[4 + 3 * b], theta[5 + 3 * b]];
        }
        let posed = model.pose(&p)?;
        let kin = rig.kinematics(&theta);
        let mut worst: f64 = 0.0;
        for (b, w) in posed.joints.iter().enumerate() {
            let mine = rig.joint(&rig.names[b]).map(|q| rig.position(&kin, &q))?;
            let e = (mine - Vector3::from(*w)).norm();
            if e > 1e-6 && std::env::var("RIG_ONLY").is_ok() {
                eprintln!(
                    "  {} {:.4} mine {:?} model {:?}",
                    rig.names[b],
                    e,
                    mine.as_slice(),
                    w
                );
            }
            worst = worst.max(e);
        }
        let mut worst_kp: f64 = 0.0;
        for (k, w) in posed.keypoints.iter().enumerate() {
            let bone = match rig.kp_names[k].as_str() {
                n if n.contains("toe") || n.contains("heel") => {
                    if n.starts_with("left") {
                        "foot.L"
                    } else {
                        "foot.R"
                    }
                }
                _ => continue,
            };
            let q = rig.keypoints(&[&rig.kp_names[k]], bone)?;
            worst_kp = worst_kp.max((rig.position(&kin, &q) - Vector3::from(*w)).norm());
        }
        eprintln!(
            "rig check: joints {:.2e} m, foot keypoints as rigid points {:.4} m (largest error)",
            worst, worst_kp
        );
        if worst > 1e-6 {
            bail!("the rigid-chain kinematics do not reproduce the model's joints ({worst} m)");
        }
    }
    if std::env::var("RIG_PRINT").is_ok() {
        for (b, n) in rig.names.iter().enumerate() {
            if !n.starts_with("finger") && !n.starts_with("metacarpal") {
                eprintln!("{n} {:.3?}", rig.w0[b].as_slice());
            }
        }
        for (k, n) in rig.kp_names.iter().enumerate() {
            eprintln!("kp {n} {:.3?}", rig.kp0[k].as_slice());
        }
    }
    let reg = regulariser(&rig, 0.05, 1.0)?;
    for (i, h, b) in &reg.1 {
        eprintln!(
            "hinge {}: axis {:.3?}, flexion at the reference {:.1} deg",
            rig.names[rig.fitted[*i]],
            h.as_slice(),
            b.to_degrees()
        );
    }
    if let Some(dir) = &a.motions {
        return write_motions(&a, &model, &rig, &reg, dir);
    }
    let mut poses: Vec<f32> = Vec::new();
    let mut infos = Vec::new();
    let mut views = Vec::new();
    let mut rows = 0usize;

    // CMU expmap set.
    let exp_root = a.data.join("cmu_expmap");
    let sk = expmap_skeleton(&exp_root.join("skeleton.json"))?;
    let exp_segs = expmap_segments(&rig)?;
    let mut exp_files = Vec::new();
    files_with(&exp_root.join("data/cmu_mocap"), ".txt.gz", &mut exp_files)?;
    exp_files.truncate(a.limit_files);
    let mut bvh_files = Vec::new();
    files_with(
        &a.data.join("cmu_bvh/All_BVH/subjects"),
        ".bvh.gz",
        &mut bvh_files,
    )?;
    bvh_files.truncate(a.limit_files);
    let total_files = exp_files.len() + bvh_files.len();
    let view_every = total_files
        .checked_div(a.views)
        .map_or(usize::MAX, |v| v.max(1));
    let mut file_no = 0;
    for f in &exp_files {
        let rel = f
            .strip_prefix(&exp_root)
            .unwrap_or(f)
            .to_string_lossy()
            .to_string();
        let parts: Vec<&str> = rel.split('/').collect();
        // data/cmu_mocap/<split>/<action>/<file> or data/cmu_mocap/<split>/<file>
        let split = parts.get(2).copied().unwrap_or("?").to_string();
        let action = if parts.len() >= 5 {
            parts[3].to_string()
        } else {
            parts
                .last()
                .unwrap_or(&"?")
                .split('_')
                .next()
                .unwrap_or("?")
                .to_string()
        };
        let text = read_gz(f)?;
        let step = 4;
        let mut frames = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if i % step != 0 || line.trim().is_empty() {
                continue;
            }
            let row = expmap_row(line, f, i, &sk)?;
            frames.push(expmap_fk(&sk, &row));
        }
        let (ps, errs) = retarget(&rig, &exp_segs, &reg, &frames);
        if file_no % view_every == 0 && !ps.is_empty() {
            let k = ps.len() / 2;
            let (body_joints, body_parents) = body_view(&rig, &ps[k]);
            let (vertices, faces) = mesh(&model, &ps[k])?;
            views.push(View {
                file: rel.clone(),
                frame: k * step,
                mocap: frames[k].iter().map(|p| [p.x, p.y, p.z]).collect(),
                mocap_parents: sk.parents.clone(),
                body_joints,
                body_parents,
                body_pose: ps[k][3..].to_vec(),
                mean_direction_error_deg: errs[k],
                vertices,
                faces,
            });
        }
        file_no += 1;
        let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
        eprintln!(
            "{rel}: {} frames, mean direction error {mean:.1} deg",
            ps.len()
        );
        infos.push(SequenceInfo {
            set: "cmu_expmap".into(),
            split,
            action,
            file: rel,
            first_row: rows,
            frames: ps.len(),
            source_fps: 120.0,
            step,
            mean_direction_error_deg: mean,
        });
        rows += ps.len();
        for p in ps {
            poses.extend(p[3..].iter().map(|&v| v as f32));
        }
    }

    // CMU BVH set (main chain only; frame 0 is an added T-pose).
    let bvh_root = a.data.join("cmu_bvh");
    let csv = std::fs::read_to_string(bvh_root.join("CMU_data.csv")).unwrap_or_default();
    let mut descriptions = HashMap::new();
    for line in csv.lines().skip(1) {
        let cells: Vec<&str> = line.splitn(4, ',').collect();
        if cells.len() >= 3 {
            let subject: u32 = cells[0].trim_matches('"').parse().unwrap_or(0);
            let trial: u32 = cells[1].trim_matches('"').parse().unwrap_or(0);
            let rest = cells[2..].join(",");
            let desc = rest.split('"').nth(1).unwrap_or("").to_string();
            descriptions.insert(format!("{subject:03}_{trial:02}"), desc);
        }
    }
    for f in &bvh_files {
        let rel = f
            .strip_prefix(&bvh_root)
            .unwrap_or(f)
            .to_string_lossy()
            .to_string();
        let stem = f
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("")
            .trim_end_matches(".bvh.gz")
            .to_string();
        let bvh = parse_bvh(&read_gz(f)?, f)?;
        let segs = bvh_segments(&rig, &bvh)?;
        if std::env::var("RIG_PRINT").is_ok() {
            let p0 = bvh_points(&bvh, &bvh.frames[0]);
            for (i, j) in bvh.joints.iter().enumerate() {
                if !j.name.contains("Twist")
                    && !j.name.contains("Share")
                    && !j.name.contains("Toe")
                    && !j.name.contains('2')
                    && !j.name.contains('3')
                {
                    let p = (p0[i] - p0[0]) / 100.0;
                    eprintln!("{} {:.3?}", j.name, p.as_slice());
                }
            }
        }
        let fps = 1.0 / bvh.frame_time;
        let step = ((fps / 30.0).round() as usize).max(1);
        let frames: Vec<Vec<Vector3<f64>>> = bvh
            .frames
            .iter()
            .enumerate()
            .skip(1)
            .filter(|(i, _)| (i - 1) % step == 0)
            .map(|(_, fr)| bvh_points(&bvh, fr))
            .collect();
        let (ps, errs) = retarget(&rig, &segs, &reg, &frames);
        if file_no % view_every == 0 && !ps.is_empty() {
            let k = ps.len() / 2;
            let (body_joints, body_parents) = body_view(&rig, &ps[k]);
            let (vertices, faces) = mesh(&model, &ps[k])?;
            let keep: Vec<usize> = bvh
                .joints
                .iter()
                .enumerate()
                .filter(|(_, j)| {
                    !j.name.contains("Twist")
                        && !j.name.contains("Share")
                        && !j.name.contains("Toe")
                        || j.name.contains("MidToe")
                })
                .map(|(i, _)| i)
                .collect();
            let parent_kept = |i: usize| -> i64 {
                let mut c = bvh.joints[i].parent;
                while let Some(q) = c {
                    if let Some(k) = keep.iter().position(|&x| x == q) {
                        return k as i64;
                    }
                    c = bvh.joints[q].parent;
                }
                -1
            };
            views.push(View {
                file: rel.clone(),
                frame: 1 + k * step,
                mocap: keep
                    .iter()
                    .map(|&i| [frames[k][i].x, frames[k][i].y, frames[k][i].z])
                    .collect(),
                mocap_parents: keep.iter().map(|&i| parent_kept(i)).collect(),
                body_joints,
                body_parents,
                body_pose: ps[k][3..].to_vec(),
                mean_direction_error_deg: errs[k],
                vertices,
                faces,
            });
        }
        file_no += 1;
        let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
        let action = descriptions
            .get(&stem)
            .cloned()
            .unwrap_or_else(|| "?".into());
        eprintln!(
            "{rel} ({action}): {} frames, mean direction error {mean:.1} deg",
            ps.len()
        );
        infos.push(SequenceInfo {
            set: "cmu_bvh".into(),
            split: "train".into(),
            action,
            file: rel,
            first_row: rows,
            frames: ps.len(),
            source_fps: fps,
            step,
            mean_direction_error_deg: mean,
        });
        rows += ps.len();
        for p in ps {
            poses.extend(p[3..].iter().map(|&v| v as f32));
        }
    }

    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let with = |ext: &str| PathBuf::from(format!("{}{ext}", a.out.display()));
    std::fs::write(with(".f32"), bytemuck::cast_slice(&poses))?;
    let bones: Vec<&str> = model
        .body_bones()
        .iter()
        .map(|&b| model.bone_names()[b].as_str())
        .collect();
    let meta = serde_json::json!({
        "model": a.model.to_string_lossy(),
        "bones": bones,
        "rows": rows,
        "sequences": infos,
    });
    std::fs::write(with(".json"), serde_json::to_string_pretty(&meta)?)?;
    if a.views > 0 {
        std::fs::write(with("_views.json"), serde_json::to_string(&views)?)?;
    }
    eprintln!("{rows} poses written to {}", with(".f32").display());
    Ok(())
}

// ---------------------------------------------------------------- motion clips (`--motions`)

/// One shipped clip: where it comes from and which part of it is kept.
struct ClipSpec {
    name: &'static str,
    /// `bvh` (`cmu_bvh/All_BVH/subjects/...`) or `expmap` (`cmu_expmap/data/cmu_mocap/...`).
    set: &'static str,
    file: &'static str,
    /// `walk`, `turn`, `gesture` or `pick_up`.
    kind: &'static str,
    /// `train` or `test` (the held-out family).
    split: &'static str,
    description: &'static str,
    /// First second kept and the most seconds kept.
    start_s: f64,
    max_s: f64,
}

/// The clips of `assets/motions/cmu_clips.*`: walks, turns, gestures (signals, directing traffic)
/// and one pick-up; test clips are other trials of the same kinds.
const CLIPS: &[ClipSpec] = &[
    ClipSpec {
        name: "walk_02_01",
        set: "bvh",
        file: "002/002_01.bvh.gz",
        kind: "walk",
        split: "train",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_05_01",
        set: "bvh",
        file: "005/005_01.bvh.gz",
        kind: "walk",
        split: "train",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_06_01",
        set: "bvh",
        file: "006/006_01.bvh.gz",
        kind: "walk",
        split: "train",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_07_01",
        set: "bvh",
        file: "007/007_01.bvh.gz",
        kind: "walk",
        split: "train",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_07_04",
        set: "bvh",
        file: "007/007_04.bvh.gz",
        kind: "walk",
        split: "train",
        description: "slow walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_07_06",
        set: "bvh",
        file: "007/007_06.bvh.gz",
        kind: "walk",
        split: "train",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_07_12",
        set: "bvh",
        file: "007/007_12.bvh.gz",
        kind: "walk",
        split: "train",
        description: "brisk walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "turn_06_10",
        set: "bvh",
        file: "006/006_10.bvh.gz",
        kind: "turn",
        split: "train",
        description: "basketball - forward dribble, 90-degree left turns",
        start_s: 1.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "pick_up_02_06",
        set: "bvh",
        file: "002/002_06.bvh.gz",
        kind: "pick_up",
        split: "train",
        description: "bend over, scoop up, rise, lift arm",
        start_s: 2.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "signal_4",
        set: "expmap",
        file: "train/basketball_signal/basketball_signal_4.txt.gz",
        kind: "gesture",
        split: "train",
        description: "basketball signals",
        start_s: 2.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "signal_1",
        set: "expmap",
        file: "train/basketball_signal/basketball_signal_1.txt.gz",
        kind: "gesture",
        split: "train",
        description: "basketball signals",
        start_s: 2.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "signal_2",
        set: "expmap",
        file: "train/basketball_signal/basketball_signal_2.txt.gz",
        kind: "gesture",
        split: "train",
        description: "basketball signals",
        start_s: 2.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_02_02",
        set: "bvh",
        file: "002/002_02.bvh.gz",
        kind: "walk",
        split: "test",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "walk_07_08",
        set: "bvh",
        file: "007/007_08.bvh.gz",
        kind: "walk",
        split: "test",
        description: "walk",
        start_s: 0.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "turn_06_11",
        set: "bvh",
        file: "006/006_11.bvh.gz",
        kind: "turn",
        split: "test",
        description: "basketball - forward dribble, 90-degree right turns",
        start_s: 1.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "traffic_4",
        set: "expmap",
        file: "train/directing_traffic/directing_traffic_4.txt.gz",
        kind: "gesture",
        split: "test",
        description: "directing traffic",
        start_s: 2.0,
        max_s: 4.0,
    },
    ClipSpec {
        name: "signal_3",
        set: "expmap",
        file: "train/basketball_signal/basketball_signal_3.txt.gz",
        kind: "gesture",
        split: "test",
        description: "basketball signals",
        start_s: 2.0,
        max_s: 4.0,
    },
];

/// CMU ASF length unit in metres ((1 / 0.45) inch): the unit of the expmap set's root translation
/// (its joint offsets are in millimetres).
const ASF_UNIT_M: f64 = 0.0254 / 0.45;
/// Frame rate of the shipped clips.
const MOTION_FPS: f64 = 30.0;

#[derive(serde::Serialize)]
struct ClipInfo {
    name: String,
    kind: String,
    split: String,
    description: String,
    source: String,
    source_fps: f64,
    start_s: f64,
    first_row: usize,
    frames: usize,
    /// Hip to knee to ankle of the mocap subject (metres, first kept frame): for scaling the
    /// root's path to another body.
    leg_length_m: f64,
    mean_direction_error_deg: f64,
}

/// Line `i` (0-based) of an expmap file: root translation and one rotation per joint of `sk`.
fn expmap_row(line: &str, path: &Path, i: usize, sk: &ExpmapSkeleton) -> Result<Vec<f64>> {
    let row: Vec<f64> = line
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{}: line {}", path.display(), i + 1))?;
    let want = 3 + 3 * sk.parents.len();
    if row.len() != want {
        bail!(
            "{}: line {} has {} values, expected {want}",
            path.display(),
            i + 1,
            row.len()
        );
    }
    Ok(row)
}

fn write_motions(a: &Args, model: &BodyModel, rig: &Rig, reg: &Reg, dir: &Path) -> Result<()> {
    let mut rows: Vec<f32> = Vec::new();
    let mut infos = Vec::new();
    let mut first_row = 0;
    let sk = expmap_skeleton(&a.data.join("cmu_expmap/skeleton.json"))?;
    for c in CLIPS {
        // Per kept frame: mocap points (model axes) for the fit, the root position (metres).
        let frames: Vec<Vec<Vector3<f64>>>;
        let roots: Vec<Vector3<f64>>;
        let (leg, source_fps): (f64, f64);
        let segs;
        match c.set {
            "bvh" => {
                let path = a.data.join("cmu_bvh/All_BVH/subjects").join(c.file);
                let bvh = parse_bvh(&read_gz(&path)?, &path)?;
                source_fps = 1.0 / bvh.frame_time;
                let step = ((source_fps / MOTION_FPS).round() as usize).max(1);
                let first = 1 + (c.start_s * source_fps).round() as usize;
                let count = (c.max_s * MOTION_FPS).round() as usize;
                frames = (first..bvh.frames.len())
                    .step_by(step)
                    .take(count)
                    .map(|i| bvh_points(&bvh, &bvh.frames[i]))
                    .collect();
                let hips = bvh.joints.len() + 1;
                roots = frames.iter().map(|p| p[hips] / 100.0).collect();
                let idx = |n: &str| {
                    bvh.joints
                        .iter()
                        .position(|j| j.name == n)
                        .ok_or_else(|| anyhow!("{}: no joint {n}", path.display()))
                };
                let (t, k, f) = (
                    idx("CC_Base_L_Thigh")?,
                    idx("CC_Base_L_Calf")?,
                    idx("CC_Base_L_Foot")?,
                );
                let p = &frames[0];
                leg = ((p[t] - p[k]).norm() + (p[k] - p[f]).norm()) / 100.0;
                segs = bvh_segments(rig, &bvh)?;
            }
            _ => {
                let path = a.data.join("cmu_expmap/data/cmu_mocap").join(c.file);
                source_fps = 120.0;
                let step = (source_fps / MOTION_FPS).round() as usize;
                let first = (c.start_s * source_fps).round() as usize;
                let count = (c.max_s * MOTION_FPS).round() as usize;
                let text = read_gz(&path)?;
                let mut fr = Vec::new();
                let mut ro = Vec::new();
                for (i, line) in text
                    .lines()
                    .enumerate()
                    .skip(first)
                    .step_by(step)
                    .take(count)
                {
                    let row = expmap_row(line, &path, i, &sk)?;
                    let p = expmap_fk(&sk, &row);
                    // The translation is in ASF units, the offsets below it in millimetres.
                    let t = to_model_axes(Vector3::new(row[0], row[1], row[2]));
                    ro.push(t * ASF_UNIT_M + (p[38] - p[0]) / 1000.0);
                    fr.push(p);
                }
                let p = &fr[0];
                leg = ((p[2] - p[3]).norm() + (p[3] - p[4]).norm()) / 1000.0;
                frames = fr;
                roots = ro;
                segs = expmap_segments(rig)?;
            }
        }
        if frames.is_empty() {
            bail!("{}: no frames kept", c.file);
        }
        let (ps, errs) = retarget(rig, &segs, reg, &frames);
        for (p, r) in ps.iter().zip(&roots) {
            rows.extend(p.iter().map(|&v| v as f32));
            rows.extend(r.iter().map(|&v| v as f32));
        }
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        eprintln!(
            "{} ({}, {}): {} frames, leg {:.3} m, path {:.2} m, mean direction error {mean:.1} deg",
            c.name,
            c.kind,
            c.split,
            ps.len(),
            leg,
            (roots[roots.len() - 1] - roots[0]).xy().norm()
        );
        infos.push(ClipInfo {
            name: c.name.into(),
            kind: c.kind.into(),
            split: c.split.into(),
            description: c.description.into(),
            source: format!(
                "{}/{}",
                if c.set == "bvh" {
                    "cmu_bvh/All_BVH/subjects"
                } else {
                    "cmu_expmap/data/cmu_mocap"
                },
                c.file
            ),
            source_fps,
            start_s: c.start_s,
            first_row,
            frames: ps.len(),
            leg_length_m: leg,
            mean_direction_error_deg: mean,
        });
        first_row += ps.len();
    }
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join("cmu_clips.f32"), bytemuck::cast_slice(&rows))?;
    let bones: Vec<&str> = model
        .body_bones()
        .iter()
        .map(|&b| model.bone_names()[b].as_str())
        .collect();
    let meta = serde_json::json!({
        "format": "troupe-motions",
        "format_version": 1,
        "fps": MOTION_FPS,
        "data": "cmu_clips.f32",
        "row": "75 little-endian float32: global_rotation (3, axis-angle), body_pose (23 x 3, axis-angle, in the order of `bones`), root position (3, metres); body model axes: Z up, the body's front -Y at rotation 0",
        "columns": 75,
        "rows": first_row,
        "model": a.model.file_name().map(|f| f.to_string_lossy().to_string()),
        "bones": bones,
        "clips": infos,
    });
    std::fs::write(
        dir.join("cmu_clips.json"),
        serde_json::to_string_pretty(&meta)? + "\n",
    )?;
    eprintln!(
        "{first_row} frames of {} clips written to {}",
        CLIPS.len(),
        dir.display()
    );
    Ok(())
}
