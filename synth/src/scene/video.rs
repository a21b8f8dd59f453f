//! Synthetic video (`troupe synth --video`): sequences of 1-3 people playing the shipped CMU motion
//! clips (`assets/motions/`), walking across the view on separate lanes (entering, leaving and
//! passing in front of each other) or gesturing in place, seen by a fixed or slowly moving camera.
//!
//! A sequence is planned once from `(seed, index)` ([`Generator::video_plan`]); each frame is then
//! made from the plan alone ([`Generator::video_frame`]), so frames can be made in any order and
//! on any number of threads with the same result. Every frame is a [`Scene`] of category
//! `video` written by the still scenes' writer; its people are the actors in view, in actor
//! order, each with its stable `actor` id.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use troupe_body::{BodyModel, RestBody};
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions, NO_LABEL};
use troupe_geometry::TriMesh;

use super::{bounds, make_background, Category, Generator, Placed, Scene, Solid};
use crate::rng::Rng;
use crate::SynthError;

/// Random streams of the video planner (far from the still categories' `category + 1 + 64 k`).
const PLAN_STREAM: u64 = 10_001;
const DRESS_STREAM: u64 = 10_002;
const BACKGROUND_STREAM: u64 = 10_003;
/// An actor is in view in a frame (and in that frame's truth) when at least this share of the
/// image's pixels shows it.
pub const MIN_VISIBLE_SHARE: f64 = 0.003;
/// Half the width of the strip of floor an actor's body may sweep about its root's path
/// (metres): lanes are at least twice this apart, so bodies never meet.
const BODY_RADIUS: f64 = 0.45;

/// One retargeted clip (`assets/motions/cmu_clips.json`).
#[derive(Debug, Clone)]
pub struct Clip {
    pub name: String,
    /// `walk`, `turn`, `gesture`, `pick_up`.
    pub kind: String,
    /// `train` or `test`.
    pub split: String,
    /// Per frame: root rotation, body pose (the model's body-bone order), root position (m).
    pub frames: Vec<ClipFrame>,
    /// The mocap subject's leg length (m): the root's path is scaled by the actor's over this.
    pub leg_length_m: f64,
}

/// One frame of a [`Clip`].
#[derive(Debug, Clone)]
pub struct ClipFrame {
    pub global_rotation: [f64; 3],
    pub body_pose: Vec<[f64; 3]>,
    pub root: [f64; 3],
}

/// The shipped motions.
#[derive(Debug, Clone)]
pub struct Motions {
    pub fps: f64,
    pub clips: Vec<Clip>,
}

impl Motions {
    /// Reads `dir/cmu_clips.json` and its data file, mapping the clips' bones onto `model`'s.
    pub fn load(dir: &Path, model: &BodyModel) -> Result<Self, SynthError> {
        let index = dir.join("cmu_clips.json");
        let io = |p: &Path, m: String| SynthError::Io {
            path: p.to_path_buf(),
            message: m,
        };
        let bad = |m: String| SynthError::Asset {
            path: index.clone(),
            what: m,
        };
        let text = std::fs::read_to_string(&index).map_err(|e| io(&index, e.to_string()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
        let columns = v["columns"].as_u64().unwrap_or(0) as usize;
        let bones: Vec<String> =
            serde_json::from_value(v["bones"].clone()).map_err(|e| bad(format!("bones: {e}")))?;
        if columns != 6 + 3 * bones.len() {
            return Err(bad(format!("{columns} columns for {} bones", bones.len())));
        }
        let names = model.bone_names();
        let order: Vec<usize> = model
            .body_bones()
            .iter()
            .map(|&b| {
                bones
                    .iter()
                    .position(|n| n == &names[b])
                    .ok_or_else(|| bad(format!("no bone {} of the body model", names[b])))
            })
            .collect::<Result<_, _>>()?;
        let data_path = dir.join(v["data"].as_str().unwrap_or("cmu_clips.f32"));
        let bytes = std::fs::read(&data_path).map_err(|e| io(&data_path, e.to_string()))?;
        let values: Vec<f64> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
            .collect();
        let row = |r: usize| -> Option<&[f64]> { values.get(r * columns..(r + 1) * columns) };
        let mut clips = Vec::new();
        for c in v["clips"].as_array().into_iter().flatten() {
            let first = c["first_row"].as_u64().unwrap_or(0) as usize;
            let count = c["frames"].as_u64().unwrap_or(0) as usize;
            let mut frames = Vec::with_capacity(count);
            for r in first..first + count {
                let x = row(r).ok_or_else(|| bad(format!("row {r} past the data's end")))?;
                let b = |i: usize| [x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]];
                let k = 3 + 3 * bones.len();
                frames.push(ClipFrame {
                    global_rotation: [x[0], x[1], x[2]],
                    body_pose: order.iter().map(|&i| b(i)).collect(),
                    root: [x[k], x[k + 1], x[k + 2]],
                });
            }
            if frames.len() < 2 {
                return Err(bad("a clip with fewer than 2 frames".into()));
            }
            clips.push(Clip {
                name: c["name"].as_str().unwrap_or("").into(),
                kind: c["kind"].as_str().unwrap_or("").into(),
                split: c["split"].as_str().unwrap_or("").into(),
                frames,
                leg_length_m: c["leg_length_m"].as_f64().unwrap_or(1.0),
            });
        }
        Ok(Self {
            fps: v["fps"].as_f64().unwrap_or(30.0),
            clips,
        })
    }
}

/// Settings of a sequence.
#[derive(Debug, Clone)]
pub struct VideoOptions {
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    /// Frames per second of the sequence (clips are resampled to it).
    pub fps: f64,
    /// Which clips play: `train` or `test`.
    pub split: String,
}

/// One person of a sequence.
#[derive(Clone)]
pub struct Actor {
    /// Stable id (0, 1, 2): the `actor` of every frame's truth.
    pub id: usize,
    /// Index into [`Motions::clips`].
    pub clip: usize,
    shape: Vec<f64>,
    rest: RestBody,
    /// Clip time (s) at the sequence's frame 0.
    start_s: f64,
    /// Turn (about Z) and horizontal shift of the clip's root path, and its scale.
    yaw: f64,
    origin: [f64; 2],
    scale: f64,
}

/// A planned sequence: everything its frames are made from.
#[derive(Clone)]
pub struct VideoPlan {
    pub seed: u64,
    pub index: u64,
    pub options: VideoOptions,
    pub actors: Vec<Actor>,
    /// Whether the camera moves.
    pub moving_camera: bool,
    camera: PinholeCamera,
    eye: [Vector3<f64>; 2],
    target: [Vector3<f64>; 2],
    light: [f32; 3],
    ambient: f32,
    background: Vec<[u8; 3]>,
}

/// One made frame: its scene (people in view, actor order) and their actor ids.
pub struct VideoFrame {
    pub scene: Scene,
    pub actors: Vec<usize>,
}

fn rot_z(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), a)
}

impl Actor {
    /// The clip frame (rotation, pose) and the root's horizontal position (world) at time `t`
    /// (s) of the sequence; a clip shorter than the sequence loops, its path continued.
    fn at(&self, clip: &Clip, fps: f64, t: f64) -> (ClipFrame, [f64; 2]) {
        let n = clip.frames.len();
        // Clip frames are at `fps` of the motions file; the nearest earlier frame, blended.
        let x = (self.start_s + t) * fps;
        let span = (n - 1) as f64;
        let laps = (x / span).floor();
        let local = x - laps * span;
        let i = (local.floor() as usize).min(n - 2);
        let w = local - i as f64;
        let (a, b) = (&clip.frames[i], &clip.frames[i + 1]);
        let lerp = |p: [f64; 3], q: [f64; 3]| [0, 1, 2].map(|k| p[k] + w * (q[k] - p[k]));
        let slerp = |p: [f64; 3], q: [f64; 3]| -> [f64; 3] {
            let rp = UnitQuaternion::from_scaled_axis(Vector3::from(p));
            let mut rq = UnitQuaternion::from_scaled_axis(Vector3::from(q));
            // the short way round: q and -q are one rotation (axis-angle vectors near pi flip)
            if rp.coords.dot(&rq.coords) < 0.0 {
                rq = UnitQuaternion::new_unchecked(-rq.into_inner());
            }
            let r = rp.slerp(&rq, w).scaled_axis();
            [r.x, r.y, r.z]
        };
        let first = clip.frames[0].root;
        let last = clip.frames[n - 1].root;
        let root = lerp(a.root, b.root);
        let d = [
            root[0] - first[0] + laps * (last[0] - first[0]),
            root[1] - first[1] + laps * (last[1] - first[1]),
        ];
        let r = rot_z(self.yaw);
        let p = r * Vector3::new(d[0] * self.scale, d[1] * self.scale, 0.0);
        let g = r * Rotation3::from_scaled_axis(Vector3::from(slerp(
            a.global_rotation,
            b.global_rotation,
        )));
        let g = g.scaled_axis();
        (
            ClipFrame {
                global_rotation: [g.x, g.y, g.z],
                body_pose: a
                    .body_pose
                    .iter()
                    .zip(&b.body_pose)
                    .map(|(&p, &q)| slerp(p, q))
                    .collect(),
                root,
            },
            [self.origin[0] + p.x, self.origin[1] + p.y],
        )
    }
}

/// Heading of a clip: the direction of its root's path, or, for a clip that stays in place, the
/// way the body faces at its first frame (front is -Y at rotation 0).
fn clip_heading(clip: &Clip) -> (f64, f64) {
    let a = clip.frames[0].root;
    let b = clip.frames[clip.frames.len() - 1].root;
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let path = (dx * dx + dy * dy).sqrt();
    if path > 0.5 {
        (dy.atan2(dx), path)
    } else {
        let f = Rotation3::from_scaled_axis(Vector3::from(clip.frames[0].global_rotation))
            * Vector3::new(0.0, -1.0, 0.0);
        (f.y.atan2(f.x), path)
    }
}

impl Generator {
    /// Plans sequence `index` of `seed`: actors (clip, shape, path), camera, light, background.
    pub fn video_plan(
        &self,
        motions: &Motions,
        seed: u64,
        index: u64,
        options: &VideoOptions,
    ) -> Result<VideoPlan, SynthError> {
        let mut rng = Rng::derive(seed, PLAN_STREAM, index);
        let pool: Vec<usize> = (0..motions.clips.len())
            .filter(|&c| motions.clips[c].split == options.split)
            .collect();
        if pool.is_empty() {
            return Err(SynthError::Usage(format!(
                "no motion clip of split {:?}",
                options.split
            )));
        }
        let walkers: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|&c| motions.clips[c].kind == "walk")
            .collect();
        let n = match rng.unit() {
            u if u < 0.25 => 1,
            u if u < 0.7 => 2,
            _ => 3,
        };
        let duration = options.frames as f64 / options.fps;
        let names = self.model.bone_names();
        let bone = |n: &str| names.iter().position(|b| b == n);
        let mut actors = Vec::with_capacity(n);
        // Per actor: the extent of its swept strip across its lane (metres, about the lane).
        let mut extents = Vec::with_capacity(n);
        for id in 0..n {
            // Most actors walk across the view; the others play any clip of the split in place.
            let clip = if !walkers.is_empty() && rng.chance(0.6) {
                walkers[rng.below(walkers.len())]
            } else {
                pool[rng.below(pool.len())]
            };
            let c = &motions.clips[clip];
            let shape = self.random_shape(&mut rng)?;
            let rest = self
                .model
                .rest(&shape)
                .map_err(|e| SynthError::Body(e.to_string()))?;
            let j = rest.joints();
            let leg = match (bone("upperleg01.L"), bone("lowerleg01.L"), bone("foot.L")) {
                (Some(h), Some(k), Some(f)) => {
                    let d = |a: usize, b: usize| {
                        ((j[a][0] - j[b][0]).powi(2)
                            + (j[a][1] - j[b][1]).powi(2)
                            + (j[a][2] - j[b][2]).powi(2))
                        .sqrt()
                    };
                    d(h, k) + d(k, f)
                }
                _ => c.leg_length_m,
            };
            let clip_s = (c.frames.len() - 1) as f64 / motions.fps;
            // Start somewhere in the clip, so that most of it falls in the sequence.
            let start_s = rng.range(0.0, (clip_s - duration).max(0.0) + 1e-9);
            let (heading, path) = clip_heading(c);
            let walking = path > 0.5;
            // Walkers go along +-X (across the view), the others face the camera (-Y) more or less.
            let want = if walking {
                if rng.chance(0.5) {
                    0.0
                } else {
                    std::f64::consts::PI
                }
            } else {
                -std::f64::consts::FRAC_PI_2 + rng.normal(0.6)
            };
            let mut actor = Actor {
                id,
                clip,
                shape,
                rest,
                start_s,
                yaw: want - heading,
                origin: [0.0, 0.0],
                scale: leg / c.leg_length_m.max(0.1),
            };
            // The root's path over the sequence, at the origin.
            let steps = options.frames.max(2);
            let path: Vec<[f64; 2]> = (0..steps)
                .map(|k| actor.at(c, motions.fps, k as f64 / options.fps).1)
                .collect();
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            for p in &path {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            // Walkers cross the view near a drawn frame; the others stand near the middle.
            let x = if walking {
                let k = rng.below(steps);
                rng.range(-1.5, 1.5) - path[k][0]
            } else {
                rng.range(-1.3, 1.3) - 0.5 * (lo[0] + hi[0])
            };
            actor.origin = [x, 0.0];
            extents.push((lo[1] - BODY_RADIUS, hi[1] + BODY_RADIUS));
            actors.push(actor);
        }
        // Lanes one behind the other (in Y, away from the camera), each actor's strip clear of
        // the next one's by 0.1-0.6 m; then the lanes centred on y = 0.
        let mut y = 0.0;
        let mut lanes = Vec::with_capacity(n);
        for (k, e) in extents.iter().enumerate() {
            if k > 0 {
                y += extents[k - 1].1 - e.0 + rng.range(0.1, 0.6);
            }
            lanes.push(y);
        }
        let mid = 0.5 * (lanes[0] + extents[0].0 + lanes[n - 1] + extents[n - 1].1);
        for (a, l) in actors.iter_mut().zip(&lanes) {
            a.origin[1] = l - mid;
        }
        // Camera: in front (-Y), azimuth +-0.4 rad, at a distance that shows about 3-5 m of floor
        // at the front lane (walkers enter and leave).
        let fov = rng.range(45f64, 65.0).to_radians();
        let (w, h) = (options.width, options.height);
        let f = 0.5 * w.min(h) as f64 / (0.5 * fov).tan();
        let depth = extents.iter().map(|e| e.1 - e.0).sum::<f64>();
        let dist = rng.range(3.0, 4.5) + 0.5 * depth;
        let az = -std::f64::consts::FRAC_PI_2 + rng.range(-0.4, 0.4);
        let height = rng.range(0.9, 1.9);
        let target = Vector3::new(rng.normal(0.2), rng.normal(0.2), rng.range(0.8, 1.1));
        let eye = Vector3::new(dist * az.cos(), dist * az.sin(), height);
        let moving_camera = rng.chance(0.4);
        let (eye1, target1) = if moving_camera {
            // A slow pan and dolly: at most about 0.3 m/s.
            let s = rng.range(0.15, 0.3) * duration;
            let a = rng.range(0.0, std::f64::consts::TAU);
            let d = Vector3::new(s * a.cos(), 0.5 * s * a.sin(), 0.0);
            (eye + d, target + 0.5 * d)
        } else {
            (eye, target)
        };
        let light = [
            rng.range(-0.6, 0.6) as f32,
            rng.range(-1.0, -0.2) as f32,
            -1.0,
        ];
        let ambient = rng.range(0.25, 0.45) as f32;
        let mut bg = Rng::derive(seed, BACKGROUND_STREAM, index);
        let background = make_background(&mut bg, w, h);
        Ok(VideoPlan {
            seed,
            index,
            options: options.clone(),
            actors,
            moving_camera,
            camera: PinholeCamera {
                fx: f as f32,
                fy: f as f32,
                cx: 0.5 * w as f32,
                cy: 0.5 * h as f32,
                width: w,
                height: h,
            },
            eye: [eye, eye1],
            target: [target, target1],
            light,
            ambient,
            background,
        })
    }

    /// Makes frame `k` of a planned sequence.
    pub fn video_frame(
        &self,
        motions: &Motions,
        plan: &VideoPlan,
        k: usize,
    ) -> Result<VideoFrame, SynthError> {
        let o = &plan.options;
        let t = k as f64 / o.fps;
        // Every actor posed, feet on the floor, and dressed (the same outfit in every frame).
        let mut placed: Vec<Placed> = Vec::with_capacity(plan.actors.len());
        let mut people = Vec::with_capacity(plan.actors.len());
        for a in &plan.actors {
            let (frame, xy) = a.at(&motions.clips[a.clip], motions.fps, t);
            let mut params = self.model.neutral_params();
            params.shape = a.shape.clone();
            params.global_rotation = frame.global_rotation;
            params.body_pose = frame.body_pose;
            let mut p = self.pose_with_rest(a.rest.clone(), params)?;
            p.offset = [xy[0] as f32, xy[1] as f32, 0.0];
            let mut rng = Rng::derive(plan.seed, DRESS_STREAM, plan.index * 16 + a.id as u64);
            people.push(self.dress(&mut rng, &p, None)?);
            placed.push(p);
        }
        // The camera along its path.
        let s = if o.frames > 1 {
            k as f64 / (o.frames - 1) as f64
        } else {
            0.0
        };
        let eye = plan.eye[0] + s * (plan.eye[1] - plan.eye[0]);
        let target = plan.target[0] + s * (plan.target[1] - plan.target[0]);
        let camera_from_world = look_at(eye, target);
        let meshes: Vec<&TriMesh> = people.iter().map(|p| &p.clothed).collect();
        let r = render(
            &plan.camera,
            &camera_from_world,
            &meshes,
            &RenderOptions {
                light_in_camera: plan.light,
                ambient: plan.ambient,
                ..RenderOptions::default()
            },
        )
        .map_err(|e| SynthError::Render(e.to_string()))?;
        // Who is in view.
        let mut pixels = vec![0usize; people.len() + 1];
        for &i in &r.instance {
            if (i as usize) < pixels.len() {
                pixels[i as usize] += 1;
            }
        }
        let min = (MIN_VISIBLE_SHARE * r.instance.len() as f64).ceil() as usize;
        let in_view: Vec<usize> = (0..people.len())
            .filter(|&a| pixels[a + 1] >= min.max(1))
            .collect();
        let mut slot = vec![0u8; people.len() + 1];
        for (s, &a) in in_view.iter().enumerate() {
            slot[a + 1] = s as u8 + 1;
        }
        let mut rgb = r.rgb;
        let mut instance = vec![0u8; r.instance.len()];
        let mut parts = vec![0u8; r.instance.len()];
        for i in 0..rgb.len() {
            let id = r.instance[i] as usize;
            if id == 0 || id >= slot.len() {
                rgb[i] = plan.background[i];
            } else if slot[id] > 0 {
                instance[i] = slot[id];
                if r.label[i] != NO_LABEL {
                    parts[i] = (r.label[i] + 1) as u8;
                }
            }
        }
        // Truth of the people in view: contacts and interpenetration on their bodies.
        let mut kept: Vec<_> = Vec::with_capacity(in_view.len());
        let mut kept_placed = Vec::with_capacity(in_view.len());
        for (a, (p, pl)) in people.into_iter().zip(placed).enumerate() {
            if in_view.contains(&a) {
                let mut p = p;
                p.actor = Some(a);
                kept.push(p);
                kept_placed.push(pl);
            }
        }
        let sdfs: Vec<Solid> = kept_placed
            .iter()
            .map(|p| Solid::new(TriMesh::new(p.local.clone(), self.faces.clone())))
            .collect();
        let offsets: Vec<[f32; 3]> = kept_placed.iter().map(|p| p.offset).collect();
        let mut max_penetration = 0f32;
        for a in 0..kept.len() {
            for b in a + 1..kept.len() {
                let (la, ha) = bounds(&kept[a].body);
                let (lb, hb) = bounds(&kept[b].body);
                if (0..3).all(|i| la[i] <= hb[i] && lb[i] <= ha[i]) {
                    let shift = [0, 1, 2].map(|i| offsets[b][i] - offsets[a][i]);
                    max_penetration = max_penetration.max(self.penetration(
                        &kept_placed[a].local,
                        &sdfs[a],
                        &kept_placed[b].local,
                        &sdfs[b],
                        shift,
                        1,
                    ));
                }
            }
        }
        let bodies: Vec<&[[f32; 3]]> = kept.iter().map(|p| p.body.as_slice()).collect();
        let (contacts, contact_regions, contact_vertices) = self.contacts(&bodies, &sdfs, &offsets);
        Ok(VideoFrame {
            scene: Scene {
                category: Category::Video,
                template: "",
                people: kept,
                occluder: None,
                camera: plan.camera,
                camera_from_world,
                contacts,
                contact_regions,
                contact_vertices,
                max_penetration,
                rgb,
                instance,
                depth: r.depth,
                normal: r.normal,
                parts,
                interaction: None,
                video: Some(serde_json::json!({
                    "frame": k,
                    "time_s": t,
                    "fps": o.fps,
                    "frames": o.frames,
                })),
            },
            actors: in_view,
        })
    }
}

/// The camera at `eye` looking at `target` (OpenCV axes, world Z up), as the still scenes' camera.
fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Isometry3<f32> {
    let eye = eye.map(|x| x as f32);
    let target = target.map(|x| x as f32);
    let z = (target - eye).try_normalize(0.0).unwrap_or(Vector3::y());
    let x = z
        .cross(&Vector3::z())
        .try_normalize(0.0)
        .unwrap_or(Vector3::x());
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = -(rot * Point3::from(eye)).coords;
    Isometry3::from_parts(Translation3::from(t), rot)
}
