//! People tracked across the frames of a stream: each person found in a frame is given the id of
//! the track it continues, so that `person_id` is a track id; a track keeps its stature and its body's
//! girth (the median of its frames' own), its last fit warm-starts the next frame's, and its root
//! translation (and, when asked, its pose) is smoothed over time.
//!
//! Matching is on MoveNet's boxes and keypoints and the people's colours, before any fitting (so
//! that the fit can use the track's stature): a track's box is moved by its velocity to the frame;
//! a person may continue a track whose predicted box they overlap, or whose keypoints lie close to
//! their own, or, for a track lost or moved fast, whose predicted box is near at a similar size;
//! each such pair costs its overlap's or distance's miss plus its colours' distance, and the
//! assignment continuing the most tracks at the least total cost is taken (the Hungarian
//! algorithm; a greedy best-pair-first choice gave one person the track that two could share
//! out). A track not seen for a while keeps its id for `max_lost_frames`, so that someone walking
//! behind another person comes back as themselves, and is not taken by someone dressed otherwise.
//!
//! Smoothing is a one-euro filter (Casiez et al., CHI 2012) on the root translation: a low-pass
//! filter whose cutoff rises with speed, so that a still person stops jittering while a moving one
//! lags by little. It is causal (no look-ahead): live input gets no extra latency. It runs on the
//! root's direction from the camera (x/z, y/z) and its log depth, each with its own settings: a
//! single image places a person's direction to a fraction of a pixel but their depth only to a few
//! per cent (from their stature and apparent size), so depth is smoothed harder. The pose's
//! rotations get the same filter on the rotation group (`pose_min_cutoff_hz`: at rest it lags by
//! about 1.6 frames at 30 frames/s, less when moving).

use troupe_body::BodyParams;
use troupe_nn::perception::{BoundingBox, Person};

/// How people are tracked (the preprocess config's `tracking` table).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingOptions {
    /// Frames a track is kept after it was last seen (about 1.5 s at 30 frames/s).
    pub max_lost_frames: u64,
    /// MoveNet looks for people on every `detect_every`-th frame only; in between, each person seen
    /// in the frame before is followed by BlazePose alone, in a box around their previous landmarks
    /// (BlazePose's own tracking mode), and their 17 keypoints are BlazePose's. A person BlazePose
    /// loses (presence below `min_presence`) makes the next frame a detection frame. 1: MoveNet on
    /// every frame. New people are found on detection frames only.
    pub detect_every: u64,
    pub min_presence: f32,
    /// A person continues a track seen in the previous frame when their boxes overlap by at least
    /// this IoU (after moving the track's box by its velocity).
    pub min_iou: f32,
    /// ... or when their keypoints are this close on average, a share of the person's box height.
    pub max_keypoint_distance: f32,
    /// A lost track is found again by a person whose box centre is within this share of its height
    /// of where the track is predicted, and whose box height differs by less than `max_size_change`.
    pub max_lost_distance: f32,
    pub max_size_change: f32,
    /// The track's stature (the median of its last `stature_frames` fitted statures) becomes its
    /// stature prior once it has been seen `min_stature_frames` times; `stature_sd` is that prior's
    /// spread, a share of it (the still-image prior's is `stature_sd` of the preprocess config).
    pub stature_frames: usize,
    pub min_stature_frames: usize,
    pub stature_sd: f64,
    /// One-euro filter of the root's direction (x/z, y/z): cutoff at rest (Hz) and its rise with
    /// angular speed (Hz per rad/s); `min_cutoff_hz` = 0: no smoothing at all.
    pub min_cutoff_hz: f64,
    pub beta: f64,
    /// ... of the root's log depth: cutoff at rest (Hz) and its rise with the rate of log depth
    /// (Hz per 1/s: 1.5 m/s towards the camera from 6 m away is 0.25/s).
    pub depth_min_cutoff_hz: f64,
    pub depth_beta: f64,
    /// Cutoff of the speed estimates (Hz).
    pub speed_cutoff_hz: f64,
    /// The track's shape: with `fixed_shape`, the body's girth phenotypes (gender, muscle, weight,
    /// proportions) are, once the track has been seen `min_shape_frames` times, the median (each
    /// phenotype's) of the inverse kinematics' own girth over its last `shape_frames` frames,
    /// instead of each frame's own (the height phenotype follows the track's stature, above).
    pub fixed_shape: bool,
    pub shape_frames: usize,
    pub min_shape_frames: usize,
    /// Warm start: with `warm_start`, a person whose track was fitted at most
    /// [`WARM_START_MAX_GAP`] frames before has the inverse kinematics start from that frame's
    /// result (body pose and shape; the global rotation still from this frame's torso), and both
    /// fits run at most `warm_ik_iterations` / `warm_fit_iterations` Levenberg-Marquardt
    /// iterations instead of `ik_iterations` / `fit_iterations`.
    pub warm_start: bool,
    pub warm_ik_iterations: usize,
    pub warm_fit_iterations: usize,
    /// One-euro filter of the body's rotations (the global rotation and each bone's, on the
    /// rotation group: each step taken as a rotation vector from the filtered rotation): cutoff
    /// at rest (Hz; 3 Hz: a time constant of 53 ms, 1.6 frames at 30 frames/s) and its rise with
    /// angular speed (Hz per rad/s); `pose_min_cutoff_hz` = 0: the pose is not smoothed.
    pub pose_min_cutoff_hz: f64,
    pub pose_beta: f64,
    /// Appearance: each track keeps colour histograms of its person's masked pixels, one of the
    /// upper body (shoulders to hips) and one of the lower body (hips down), learnt from the
    /// frames where no other person's box overlaps theirs. A person's appearance distance to a
    /// track (1 − the Bhattacharyya coefficient of the histograms, mean over the parts both have:
    /// 0 the same colours, 1 none in common) adds `appearance_weight` times itself to the cost of
    /// every match; a person seen clear of others further than `max_appearance_distance` from a
    /// track's colours does not continue it but by overlapping its box or keypoints (a track
    /// lost, or moved fast, is not found again by someone dressed otherwise).
    /// `appearance_weight` = 0: colours are not used.
    pub appearance_weight: f32,
    pub max_appearance_distance: f32,
}

/// A person's colours are learnt by their track when no other person's box covers more than this
/// share of theirs; at a rate of 1 / frames learnt, at least `APPEARANCE_RATE` (the mean of the
/// first frames, then a running average of about the last 10).
const CLEAR_OVERLAP: f32 = 0.1;
const APPEARANCE_RATE: f32 = 0.1;

fn intersection(a: &BoundingBox, b: &BoundingBox) -> f32 {
    let w = (a.x1.min(b.x1) - a.x0.max(b.x0)).max(0.0);
    let h = (a.y1.min(b.y1) - a.y0.max(b.y0)).max(0.0);
    w * h
}

/// A track fitted at most this many frames before a frame warm-starts its fit.
pub const WARM_START_MAX_GAP: u64 = 3;

impl Default for TrackingOptions {
    fn default() -> Self {
        Self {
            max_lost_frames: 45,
            detect_every: 1,
            min_presence: 0.5,
            min_iou: 0.3,
            max_keypoint_distance: 0.15,
            max_lost_distance: 0.6,
            max_size_change: 0.35,
            stature_frames: 30,
            min_stature_frames: 3,
            stature_sd: 0.01,
            min_cutoff_hz: 1.5,
            beta: 4.0,
            depth_min_cutoff_hz: 0.5,
            depth_beta: 2.0,
            speed_cutoff_hz: 1.0,
            fixed_shape: true,
            shape_frames: 120,
            min_shape_frames: 3,
            warm_start: true,
            warm_ik_iterations: 4,
            warm_fit_iterations: 5,
            pose_min_cutoff_hz: 3.0,
            pose_beta: 1.0,
            appearance_weight: 1.0,
            max_appearance_distance: 0.6,
        }
    }
}

impl TrackingOptions {
    pub fn check(&self) -> Result<(), String> {
        let shares = [
            ("min_iou", self.min_iou as f64),
            ("max_keypoint_distance", self.max_keypoint_distance as f64),
            ("max_lost_distance", self.max_lost_distance as f64),
            ("max_size_change", self.max_size_change as f64),
            ("stature_sd", self.stature_sd),
        ];
        for (name, v) in shares {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("tracking.{name} = {v} must be a positive number"));
            }
        }
        if self.detect_every == 0 {
            return Err(
                "tracking.detect_every must be at least 1 (1: MoveNet on every frame)".into(),
            );
        }
        if self.stature_frames == 0 || self.min_stature_frames == 0 {
            return Err("tracking.stature_frames and min_stature_frames must be at least 1".into());
        }
        if self.shape_frames == 0 || self.min_shape_frames == 0 {
            return Err("tracking.shape_frames and min_shape_frames must be at least 1".into());
        }
        if self.warm_ik_iterations == 0 || self.warm_fit_iterations == 0 {
            return Err(
                "tracking.warm_ik_iterations and warm_fit_iterations must be at least 1".into(),
            );
        }
        for (name, v) in [
            ("min_cutoff_hz", self.min_cutoff_hz),
            ("beta", self.beta),
            ("depth_min_cutoff_hz", self.depth_min_cutoff_hz),
            ("depth_beta", self.depth_beta),
            ("speed_cutoff_hz", self.speed_cutoff_hz),
            ("pose_min_cutoff_hz", self.pose_min_cutoff_hz),
            ("pose_beta", self.pose_beta),
            ("appearance_weight", self.appearance_weight as f64),
            (
                "max_appearance_distance",
                self.max_appearance_distance as f64,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("tracking.{name} = {v} must be 0 or more"));
            }
        }
        Ok(())
    }
}

/// Where a frame is in its stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamPosition {
    pub stream_id: u32,
    pub frame_index: u64,
    /// The frame's time in the stream, seconds.
    pub time_s: f64,
}

#[derive(Debug, Clone)]
struct Track {
    id: u32,
    bbox: BoundingBox,
    keypoints: [[f32; 3]; 17],
    /// Box centre motion, pixels per frame.
    velocity: [f32; 2],
    last_frame: u64,
    /// Fitted statures of the last frames, metres (at most `stature_frames`).
    statures: Vec<f64>,
    /// The inverse kinematics' own girth phenotypes of the last frames (at most `shape_frames`).
    shapes: Vec<[f64; 4]>,
    /// The frame the track was last fitted in and that fit's inverse kinematics' result.
    warm: Option<(u64, BodyParams)>,
    filter: Option<OneEuro3>,
    pose_filter: Option<PoseFilter>,
    /// BlazePose's landmarks (image pixels: x, y, visibility) and the person's score when last
    /// seen, for following them without MoveNet.
    landmarks: Option<[[f32; 3]; 33]>,
    score: f32,
    /// The person's colours, and how many frames they were learnt from.
    appearance: Option<Appearance>,
    appearance_frames: u32,
}

impl Track {
    fn predicted(&self, frame: u64) -> BoundingBox {
        let dt = frame.saturating_sub(self.last_frame) as f32;
        let (dx, dy) = (self.velocity[0] * dt, self.velocity[1] * dt);
        BoundingBox {
            x0: self.bbox.x0 + dx,
            y0: self.bbox.y0 + dy,
            x1: self.bbox.x1 + dx,
            y1: self.bbox.y1 + dy,
        }
    }
}

/// The tracks of one stream.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    options: TrackingOptions,
    tracks: Vec<Track>,
    next_id: u32,
    min_keypoint_score: f32,
    /// The last frame MoveNet ran on, the last frame processed, and whether the next one must be
    /// a detection frame.
    last_detection: Option<u64>,
    last_frame: Option<u64>,
    detect_next: bool,
}

/// BlazePose's landmark for each COCO-17 keypoint (nose, eyes, ears, shoulders, elbows, wrists,
/// hips, knees, ankles).
pub const COCO_FROM_BLAZEPOSE: [usize; 17] = [
    0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28,
];

/// A person made of BlazePose landmarks (image pixels: x, y, visibility): their COCO-17 keypoints,
/// and the box of the visible landmarks grown by a tenth of its height on every side (about
/// MoveNet's box). `None` with fewer than 4 visible landmarks.
pub fn landmark_person(landmarks: &[[f32; 3]; 33], score: f32) -> Option<Person> {
    let visible: Vec<&[f32; 3]> = landmarks.iter().filter(|l| l[2] >= 0.5).collect();
    if visible.len() < 4 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for l in visible {
        (x0, y0, x1, y1) = (x0.min(l[0]), y0.min(l[1]), x1.max(l[0]), y1.max(l[1]));
    }
    let pad = 0.1 * (y1 - y0).max(x1 - x0);
    let keypoints = COCO_FROM_BLAZEPOSE.map(|i| troupe_nn::perception::Keypoint {
        x: landmarks[i][0],
        y: landmarks[i][1],
        score: landmarks[i][2],
    });
    Some(Person {
        bbox: BoundingBox {
            x0: x0 - pad,
            y0: y0 - pad,
            x1: x1 + pad,
            y1: y1 + pad,
        },
        keypoints,
        score,
    })
}

/// Hue bins of an appearance histogram, and grey bins (by brightness) for the pixels with little
/// colour.
const HUE_BINS: usize = 12;
const GREY_BINS: usize = 3;
const APPEARANCE_BINS: usize = GREY_BINS + HUE_BINS;
/// A body part's histogram needs at least this many mask pixels.
const MIN_PART_PIXELS: usize = 40;

/// A person's colours: normalised colour histograms of their mask's pixels on the upper body
/// (shoulders to hips) and the lower body (hips down), `None` where too few pixels were seen.
/// Hue for coloured pixels, brightness for greys, each soft-binned between neighbouring bins: a
/// change of light moves the brightness, not the hue, so only the greys feel it.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    parts: [Option<[f32; APPEARANCE_BINS]>; 2],
}

impl Appearance {
    /// 1 − the Bhattacharyya coefficient of the histograms, mean over the parts both have; `None`
    /// without one in common.
    pub fn distance(&self, other: &Appearance) -> Option<f32> {
        let (mut sum, mut n) = (0.0f32, 0);
        for (a, b) in self.parts.iter().zip(&other.parts) {
            if let (Some(a), Some(b)) = (a, b) {
                let bc: f32 = a.iter().zip(b).map(|(x, y)| (x * y).sqrt()).sum();
                sum += 1.0 - bc.min(1.0);
                n += 1;
            }
        }
        (n > 0).then(|| sum / n as f32)
    }

    /// Moves this appearance towards `seen` by `rate` (0..1), part by part; a part seen for the
    /// first time is taken as it is.
    fn learn(&mut self, seen: &Appearance, rate: f32) {
        for (mine, new) in self.parts.iter_mut().zip(&seen.parts) {
            match (mine.as_mut(), new) {
                (Some(m), Some(n)) => {
                    for (x, y) in m.iter_mut().zip(n) {
                        *x += rate * (y - *x);
                    }
                }
                (None, Some(n)) => *mine = Some(*n),
                _ => {}
            }
        }
    }
}

fn add_colour(hist: &mut [f32; APPEARANCE_BINS], rgb: &[u8]) {
    let [r, g, b] = [rgb[0], rgb[1], rgb[2]].map(|c| c as f32 / 255.0);
    let (max, min) = (r.max(g).max(b), r.min(g).min(b));
    let chroma = max - min;
    if max < 0.15 || chroma < 0.2 * max {
        // bin centres at 0, 0.5 and 1
        let f = max * (GREY_BINS - 1) as f32;
        let lo = (f.floor() as usize).min(GREY_BINS - 2);
        let w = (f - lo as f32).clamp(0.0, 1.0);
        hist[lo] += 1.0 - w;
        hist[lo + 1] += w;
        return;
    }
    // hue in [0, 6)
    let h = if max == r {
        ((g - b) / chroma).rem_euclid(6.0)
    } else if max == g {
        (b - r) / chroma + 2.0
    } else {
        (r - g) / chroma + 4.0
    };
    let f = h * HUE_BINS as f32 / 6.0 - 0.5;
    let lo = f.floor();
    let w = f - lo;
    let bin = |k: f32| GREY_BINS + (k as i64).rem_euclid(HUE_BINS as i64) as usize;
    hist[bin(lo)] += 1.0 - w;
    hist[bin(lo + 1.0)] += w;
}

/// The appearance of `person` in an RGB `image` (`width x height`) from their `mask` (the frame's,
/// non-zero where they are seen): the upper body between their shoulders' and hips' height (from
/// keypoints with at least `min_keypoint_score`, else 20 % and 50 % down the box), the lower body
/// below. `None` when neither part has enough pixels.
pub fn appearance(
    image: &[u8],
    width: usize,
    height: usize,
    mask: &[u8],
    person: &Person,
    min_keypoint_score: f32,
) -> Option<Appearance> {
    if mask.len() != width * height || image.len() != 3 * width * height {
        return None;
    }
    let b = &person.bbox;
    let mean_y = |a: usize, c: usize| {
        let (ka, kc) = (&person.keypoints[a], &person.keypoints[c]);
        (ka.score >= min_keypoint_score && kc.score >= min_keypoint_score)
            .then_some(0.5 * (ka.y + kc.y))
    };
    let (shoulders, hips) = match (mean_y(5, 6), mean_y(11, 12)) {
        (Some(s), Some(h)) if h > s + 0.1 * b.height() => (s, h),
        _ => (b.y0 + 0.2 * b.height(), b.y0 + 0.5 * b.height()),
    };
    let clampi = |v: f32, n: usize| (v.max(0.0) as usize).min(n);
    let (x0, x1) = (clampi(b.x0, width), clampi(b.x1.ceil(), width));
    let (y0, y1) = (clampi(shoulders, height), clampi(b.y1.ceil(), height));
    let mut hists = [[0.0f32; APPEARANCE_BINS]; 2];
    let mut counts = [0usize; 2];
    for y in y0..y1 {
        let part = usize::from(y as f32 >= hips);
        for x in x0..x1 {
            let i = y * width + x;
            if mask[i] != 0 {
                add_colour(&mut hists[part], &image[3 * i..3 * i + 3]);
                counts[part] += 1;
            }
        }
    }
    let parts = [0, 1].map(|k| {
        (counts[k] >= MIN_PART_PIXELS).then(|| {
            let total: f32 = hists[k].iter().sum();
            hists[k].map(|v| v / total.max(1e-9))
        })
    });
    parts
        .iter()
        .any(Option::is_some)
        .then_some(Appearance { parts })
}

/// Each person's appearance (`masks[i]` person i's), `None` where it cannot be told.
pub fn appearances(
    image: &[u8],
    width: usize,
    height: usize,
    masks: &[Vec<u8>],
    people: &[Person],
    min_keypoint_score: f32,
) -> Vec<Option<Appearance>> {
    people
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mask = masks.get(i)?;
            appearance(image, width, height, mask, p, min_keypoint_score)
        })
        .collect()
}

/// The cost of a person starting a new track: above any pair's, so that as many people as can be
/// continue tracks, and among such assignments the cheapest is taken.
const NEW_TRACK_COST: f64 = 10.0;

/// The assignment of `people` persons to `tracks` tracks (each at most once) that continues the
/// most tracks and, among those, has the least total cost; `pairs` are the allowed (cost, track,
/// person). `result[person]` is its track. The Hungarian algorithm (Kuhn-Munkres, with
/// potentials), each person also offered a new track of its own at [`NEW_TRACK_COST`].
fn best_assignment(
    people: usize,
    tracks: usize,
    pairs: &[(f32, usize, usize)],
) -> Vec<Option<usize>> {
    let n = people;
    if n == 0 {
        return Vec::new();
    }
    // columns: the tracks, then one new track per person
    let m = tracks + n;
    let forbidden = 1e3 * NEW_TRACK_COST;
    let mut cost = vec![vec![forbidden; m]; n];
    for row in cost.iter_mut() {
        for c in row[tracks..].iter_mut() {
            *c = NEW_TRACK_COST;
        }
    }
    for &(c, ti, pi) in pairs {
        cost[pi][ti] = cost[pi][ti].min(c as f64);
    }
    // 1-based potentials u (rows), v (columns); way[j]: the column before j on the path;
    // row_of[j]: the row assigned to column j (0: none)
    let (mut u, mut v) = (vec![0.0f64; n + 1], vec![0.0f64; m + 1]);
    let (mut row_of, mut way) = (vec![0usize; m + 1], vec![0usize; m + 1]);
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0;
        let mut min_to = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let (mut delta, mut j1) = (f64::INFINITY, 0);
            for j in 1..=m {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < min_to[j] {
                        min_to[j] = cur;
                        way[j] = j0;
                    }
                    if min_to[j] < delta {
                        delta = min_to[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_to[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; n];
    for j in 1..=tracks {
        let i = row_of[j];
        if i > 0 && cost[i - 1][j - 1] < forbidden {
            out[i - 1] = Some(j - 1);
        }
    }
    out
}

fn centre(b: &BoundingBox) -> [f32; 2] {
    [(b.x0 + b.x1) * 0.5, (b.y0 + b.y1) * 0.5]
}

impl Tracker {
    pub fn new(options: TrackingOptions, min_keypoint_score: f32) -> Self {
        Self {
            options,
            tracks: Vec::new(),
            next_id: 0,
            min_keypoint_score,
            last_detection: None,
            last_frame: None,
            detect_next: true,
        }
    }

    /// The people to follow in `frame` without MoveNet (track id, and a person in a box around
    /// their last landmarks with those landmarks as keypoints), or `None` when `frame` is a
    /// detection frame.
    pub fn follow(&self, frame: u64) -> Option<Vec<(u32, Person)>> {
        let (last_detection, last_frame) = (self.last_detection?, self.last_frame?);
        if self.detect_next || frame.saturating_sub(last_detection) >= self.options.detect_every {
            return None;
        }
        let seen: Vec<&Track> = self
            .tracks
            .iter()
            .filter(|t| t.last_frame == last_frame)
            .collect();
        if seen.is_empty() {
            return None;
        }
        let mut people = Vec::with_capacity(seen.len());
        for t in seen {
            people.push((t.id, landmark_person(t.landmarks.as_ref()?, t.score)?));
        }
        Some(people)
    }

    /// Records a frame followed without MoveNet: `people[i]` (with keypoints and box from this
    /// frame's landmarks) continues track `ids[i]`; `lost` people were not found again.
    pub fn followed(&mut self, frame: u64, ids: &[u32], people: &[Person], lost: bool) {
        for (&id, p) in ids.iter().zip(people) {
            self.update(id, frame, p);
        }
        self.last_frame = Some(frame);
        self.detect_next |= lost;
    }

    /// Records the landmarks (image pixels: x, y, visibility) and score track `id` had in the frame.
    pub fn observe_pose(&mut self, id: u32, landmarks: [[f32; 3]; 33], score: f32) {
        if let Some(t) = self.track_mut(id) {
            t.landmarks = Some(landmarks);
            t.score = score;
        }
    }

    fn update(&mut self, id: u32, frame: u64, p: &Person) {
        let Some(t) = self.tracks.iter_mut().find(|t| t.id == id) else {
            return;
        };
        let dt = frame.saturating_sub(t.last_frame).max(1) as f32;
        let (c0, c1) = (centre(&t.bbox), centre(&p.bbox));
        for a in 0..2 {
            let v = (c1[a] - c0[a]) / dt;
            t.velocity[a] = 0.5 * t.velocity[a] + 0.5 * v;
        }
        t.bbox = p.bbox;
        t.keypoints = p.keypoints.map(|k| [k.x, k.y, k.score]);
        t.last_frame = frame;
    }

    /// Tracks alive (seen within `max_lost_frames`).
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Mean distance of the keypoints both have confidently, a share of `height`; `None` with
    /// fewer than 4 in common.
    fn keypoint_distance(&self, a: &[[f32; 3]; 17], b: &Person, height: f32) -> Option<f32> {
        let s = self.min_keypoint_score;
        let (mut sum, mut n) = (0.0f32, 0);
        for (ka, kb) in a.iter().zip(&b.keypoints) {
            if ka[2] >= s && kb.score >= s {
                sum += ((ka[0] - kb.x).powi(2) + (ka[1] - kb.y).powi(2)).sqrt();
                n += 1;
            }
        }
        (n >= 4).then(|| sum / n as f32 / height.max(1.0))
    }

    /// The cost of `person` (of appearance `seen`) continuing `track` in `frame` (lower is
    /// better), `None` when it may not.
    fn cost(
        &self,
        track: &Track,
        person: &Person,
        seen: Option<&Appearance>,
        clear: bool,
        frame: u64,
    ) -> Option<f32> {
        let o = &self.options;
        let lost = frame.saturating_sub(track.last_frame);
        let predicted = track.predicted(frame);
        let iou = predicted.iou(&person.bbox);
        let h = person.bbox.height().max(1.0);
        let looks = match (&track.appearance, seen) {
            (Some(a), Some(b)) if o.appearance_weight > 0.0 => a.distance(b),
            _ => None,
        };
        let extra = looks.map_or(0.0, |d| o.appearance_weight * d);
        if lost <= 1 {
            if iou >= o.min_iou {
                return Some(1.0 - iou + extra);
            }
            if let Some(d) = self.keypoint_distance(&track.keypoints, person, h) {
                if d <= o.max_keypoint_distance {
                    return Some(1.0 - o.min_iou + d + extra);
                }
            }
        }
        if clear && looks.is_some_and(|d| d > o.max_appearance_distance) {
            // not where it was just seen, and, seen clear of others, dressed otherwise: someone
            // else (a person partly behind another shows a sliver of themselves, or some of the
            // other: their colours only weigh)
            return None;
        }
        // found again, or moved fast: near where the track is predicted, at a similar size
        let (pc, tc) = (centre(&person.bbox), centre(&predicted));
        let th = track.bbox.height().max(1.0);
        let distance = ((pc[0] - tc[0]).powi(2) + (pc[1] - tc[1]).powi(2)).sqrt() / th.max(h);
        let size_change = (h / th).ln().abs();
        // above every match of a track just seen (so that, colours aside, those are preferred)
        let lost_offset = 1.0 - o.min_iou + o.max_keypoint_distance;
        (distance <= o.max_lost_distance && size_change <= o.max_size_change.ln_1p())
            .then_some(lost_offset + distance + extra)
    }

    /// Gives each of `people` (found in frame `frame`) a track id: the track it continues, or a new
    /// one. Tracks not seen for more than `max_lost_frames` are forgotten.
    pub fn assign(&mut self, frame: u64, people: &[Person]) -> Vec<u32> {
        self.assign_seen(frame, people, &[])
    }

    /// [`Self::assign`] with each person's appearance (`appearances[i]` person i's, `None` or
    /// missing: not known), which the matching weighs and the tracks learn.
    pub fn assign_seen(
        &mut self,
        frame: u64,
        people: &[Person],
        appearances: &[Option<Appearance>],
    ) -> Vec<u32> {
        let max_lost = self.options.max_lost_frames;
        self.tracks
            .retain(|t| frame.saturating_sub(t.last_frame) <= max_lost && t.last_frame <= frame);
        let seen = |pi: usize| appearances.get(pi).and_then(Option::as_ref);
        // people no other person's box overlaps: their colours are their own
        let clear: Vec<bool> = people
            .iter()
            .enumerate()
            .map(|(pi, p)| {
                let area = p.bbox.area().max(1.0);
                people.iter().enumerate().all(|(qi, q)| {
                    qi == pi || intersection(&p.bbox, &q.bbox) < CLEAR_OVERLAP * area
                })
            })
            .collect();
        let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (pi, p) in people.iter().enumerate() {
                if let Some(c) = self.cost(t, p, seen(pi), clear[pi], frame) {
                    pairs.push((c, ti, pi));
                }
            }
        }
        let track_of = best_assignment(people.len(), self.tracks.len(), &pairs);
        let mut ids = Vec::with_capacity(people.len());
        for (pi, p) in people.iter().enumerate() {
            match track_of[pi] {
                Some(ti) => {
                    let id = self.tracks[ti].id;
                    self.update(id, frame, p);
                    ids.push(id);
                }
                None => {
                    let id = self.next_id;
                    self.next_id += 1;
                    self.tracks.push(Track {
                        id,
                        bbox: p.bbox,
                        keypoints: p.keypoints.map(|k| [k.x, k.y, k.score]),
                        velocity: [0.0; 2],
                        last_frame: frame,
                        statures: Vec::new(),
                        shapes: Vec::new(),
                        warm: None,
                        filter: None,
                        pose_filter: None,
                        landmarks: None,
                        score: p.score,
                        appearance: None,
                        appearance_frames: 0,
                    });
                    ids.push(id);
                }
            }
        }
        // the tracks learn the colours of the people nobody overlaps (a person partly behind
        // another shows some of the other's)
        for pi in 0..people.len() {
            let Some(a) = seen(pi) else {
                continue;
            };
            if let (true, Some(t)) = (clear[pi], self.track_mut(ids[pi])) {
                let rate = (1.0 / (t.appearance_frames + 1) as f32).max(APPEARANCE_RATE);
                match &mut t.appearance {
                    Some(mine) => mine.learn(a, rate),
                    None => t.appearance = Some(a.clone()),
                }
                t.appearance_frames += 1;
            }
        }
        self.last_detection = Some(frame);
        self.last_frame = Some(frame);
        self.detect_next = false;
        ids
    }

    fn track_mut(&mut self, id: u32) -> Option<&mut Track> {
        self.tracks.iter_mut().find(|t| t.id == id)
    }

    /// The stature prior of track `id` (metres, and its spread as a share), once it has been seen
    /// often enough.
    pub fn stature_prior(&self, id: u32) -> Option<(f64, f64)> {
        let t = self.tracks.iter().find(|t| t.id == id)?;
        if t.statures.len() < self.options.min_stature_frames {
            return None;
        }
        let mut s = t.statures.clone();
        s.sort_by(f64::total_cmp);
        Some((s[s.len() / 2], self.options.stature_sd))
    }

    /// Records the stature track `id` was given in a frame.
    pub fn observe_stature(&mut self, id: u32, stature_m: f64) {
        let keep = self.options.stature_frames;
        if let Some(t) = self.track_mut(id) {
            if stature_m.is_finite() && stature_m > 0.0 {
                t.statures.push(stature_m);
                if t.statures.len() > keep {
                    t.statures.remove(0);
                }
            }
        }
    }

    /// The girth phenotypes track `id`'s body takes (gender, muscle, weight, proportions), once it
    /// has been seen `min_shape_frames` times: each one's median over its last frames.
    pub fn shape_prior(&self, id: u32) -> Option<[f64; 4]> {
        let o = &self.options;
        let t = self.tracks.iter().find(|t| t.id == id)?;
        if !o.fixed_shape || t.shapes.len() < o.min_shape_frames {
            return None;
        }
        Some(std::array::from_fn(|q| {
            let mut v: Vec<f64> = t.shapes.iter().map(|s| s[q]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        }))
    }

    /// Records the girth phenotypes the inverse kinematics gave track `id` in a frame, by itself.
    pub fn observe_shape(&mut self, id: u32, girth: [f64; 4]) {
        let keep = self.options.shape_frames;
        if let Some(t) = self.track_mut(id) {
            if girth.iter().all(|g| g.is_finite()) {
                t.shapes.push(girth);
                if t.shapes.len() > keep {
                    t.shapes.remove(0);
                }
            }
        }
    }

    /// The inverse kinematics' result to warm-start track `id`'s fit in `frame` from (with
    /// `warm_start`, when it was fitted at most [`WARM_START_MAX_GAP`] frames before).
    pub fn warm_start(&self, id: u32, frame: u64) -> Option<&BodyParams> {
        if !self.options.warm_start {
            return None;
        }
        let t = self.tracks.iter().find(|t| t.id == id)?;
        let (at, params) = t.warm.as_ref()?;
        (*at < frame && frame - at <= WARM_START_MAX_GAP).then_some(params)
    }

    /// Records track `id`'s inverse kinematics' result in `frame`.
    pub fn observe_fit(&mut self, id: u32, frame: u64, ik_params: &BodyParams) {
        if let Some(t) = self.track_mut(id) {
            t.warm = Some((frame, ik_params.clone()));
        }
    }

    /// Track `id`'s body rotations (global rotation and bone rotations, rotation vectors) at
    /// `time_s`, smoothed by the one-euro filter on the rotation group; unchanged when pose
    /// smoothing is off or the track is new.
    pub fn smooth_pose(&mut self, id: u32, time_s: f64, params: &mut BodyParams) {
        let (cutoff, beta, speed_cutoff) = (
            self.options.pose_min_cutoff_hz,
            self.options.pose_beta,
            self.options.speed_cutoff_hz,
        );
        if cutoff <= 0.0 {
            return;
        }
        let Some(t) = self.track_mut(id) else {
            return;
        };
        let mut rotations = Vec::with_capacity(1 + params.body_pose.len());
        rotations.push(params.global_rotation);
        rotations.extend_from_slice(&params.body_pose);
        let out = match &mut t.pose_filter {
            Some(f) if f.value.len() == rotations.len() => {
                f.filter(time_s, &rotations, cutoff, beta, speed_cutoff)
            }
            slot => {
                *slot = Some(PoseFilter::new(time_s, &rotations));
                rotations
            }
        };
        params.global_rotation = out[0];
        params.body_pose.copy_from_slice(&out[1..]);
    }

    /// Track `id`'s root translation (camera frame, metres) at `time_s`, smoothed; `translation`
    /// as it is when smoothing is off, the track is new or the root is not in front of the camera.
    pub fn smooth_translation(&mut self, id: u32, time_s: f64, translation: [f64; 3]) -> [f64; 3] {
        let o = &self.options;
        let settings = [
            (o.min_cutoff_hz, o.beta),
            (o.min_cutoff_hz, o.beta),
            (o.depth_min_cutoff_hz, o.depth_beta),
        ];
        let speed_cutoff = o.speed_cutoff_hz;
        let [x, y, z] = translation;
        if o.min_cutoff_hz <= 0.0 || z <= 0.05 {
            return translation;
        }
        let Some(t) = self.track_mut(id) else {
            return translation;
        };
        let c = [x / z, y / z, z.ln()];
        let s = match &mut t.filter {
            None => {
                t.filter = Some(OneEuro3::new(time_s, c));
                c
            }
            Some(f) => f.filter(time_s, c, &settings, speed_cutoff),
        };
        let z = s[2].exp();
        [s[0] * z, s[1] * z, z]
    }
}

/// One-euro filters of three channels, each with its own (cutoff at rest, rise with speed).
#[derive(Debug, Clone)]
struct OneEuro3 {
    time_s: f64,
    value: [f64; 3],
    speed: [f64; 3],
}

impl OneEuro3 {
    fn new(time_s: f64, value: [f64; 3]) -> Self {
        Self {
            time_s,
            value,
            speed: [0.0; 3],
        }
    }

    fn filter(
        &mut self,
        time_s: f64,
        x: [f64; 3],
        settings: &[(f64, f64); 3],
        speed_cutoff_hz: f64,
    ) -> [f64; 3] {
        let dt = time_s - self.time_s;
        if !(dt > 0.0 && dt.is_finite()) {
            // no time passed (or it went back): take the new value
            *self = Self::new(time_s, x);
            return x;
        }
        let alpha = |cutoff_hz: f64| {
            let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz.max(1e-9));
            1.0 / (1.0 + tau / dt)
        };
        let a_speed = alpha(speed_cutoff_hz);
        for (i, &xi) in x.iter().enumerate() {
            let raw_speed = (xi - self.value[i]) / dt;
            self.speed[i] += a_speed * (raw_speed - self.speed[i]);
            let (min_cutoff, beta) = settings[i];
            let a = alpha(min_cutoff + beta * self.speed[i].abs());
            self.value[i] += a * (xi - self.value[i]);
        }
        self.time_s = time_s;
        self.value
    }
}

/// One-euro filters of rotations (rotation vectors), each step of the input taken on the rotation
/// group: the filtered rotation moves towards the input by a share of the rotation between them,
/// that share set by the cutoff, which rises with the filtered angular speed.
#[derive(Debug, Clone)]
struct PoseFilter {
    time_s: f64,
    value: Vec<[f64; 3]>,
    /// Angular speed, rad/s.
    speed: Vec<f64>,
}

fn rotation(r: &[f64; 3]) -> nalgebra::Rotation3<f64> {
    nalgebra::Rotation3::new(nalgebra::Vector3::new(r[0], r[1], r[2]))
}

impl PoseFilter {
    fn new(time_s: f64, value: &[[f64; 3]]) -> Self {
        Self {
            time_s,
            value: value.to_vec(),
            speed: vec![0.0; value.len()],
        }
    }

    fn filter(
        &mut self,
        time_s: f64,
        x: &[[f64; 3]],
        min_cutoff_hz: f64,
        beta: f64,
        speed_cutoff_hz: f64,
    ) -> Vec<[f64; 3]> {
        let dt = time_s - self.time_s;
        if !(dt > 0.0 && dt.is_finite()) {
            *self = Self::new(time_s, x);
            return x.to_vec();
        }
        let alpha = |cutoff_hz: f64| {
            let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz.max(1e-9));
            1.0 / (1.0 + tau / dt)
        };
        let a_speed = alpha(speed_cutoff_hz);
        for (i, xi) in x.iter().enumerate() {
            let current = rotation(&self.value[i]);
            // the step from the filtered rotation to the input, in the filtered one's frame
            let step = (current.inverse() * rotation(xi)).scaled_axis();
            let raw_speed = step.norm() / dt;
            self.speed[i] += a_speed * (raw_speed - self.speed[i]);
            let a = alpha(min_cutoff_hz + beta * self.speed[i]);
            let next = current * nalgebra::Rotation3::new(step * a);
            let v = next.scaled_axis();
            self.value[i] = [v.x, v.y, v.z];
        }
        self.time_s = time_s;
        self.value.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use troupe_nn::perception::Keypoint;

    fn person(x: f32, y: f32, h: f32) -> Person {
        let bbox = BoundingBox {
            x0: x - h * 0.2,
            y0: y - h * 0.5,
            x1: x + h * 0.2,
            y1: y + h * 0.5,
        };
        let keypoints = std::array::from_fn(|k| Keypoint {
            x: x + (k as f32 - 8.0) * h * 0.02,
            y: y - h * 0.45 + k as f32 * h * 0.05,
            score: 0.9,
        });
        Person {
            bbox,
            keypoints,
            score: 0.8,
        }
    }

    #[test]
    fn two_people_crossing_keep_their_ids_and_one_hidden_comes_back() {
        let mut t = Tracker::new(TrackingOptions::default(), 0.3);
        // A walks right, B walks left, 6 px a frame; B is hidden by A for frames 20-29
        let mut seen_a = Vec::new();
        let mut seen_b = Vec::new();
        for f in 0..60u64 {
            let a = person(100.0 + 6.0 * f as f32, 200.0, 200.0);
            let b = person(500.0 - 6.0 * f as f32, 205.0, 190.0);
            let mut people = vec![a];
            let hidden = (20..30).contains(&f);
            if !hidden {
                people.push(b);
            }
            let ids = t.assign(f, &people);
            seen_a.push(ids[0]);
            if !hidden {
                seen_b.push(ids[1]);
            }
        }
        assert!(seen_a.iter().all(|&i| i == seen_a[0]), "{seen_a:?}");
        assert!(seen_b.iter().all(|&i| i == seen_b[0]), "{seen_b:?}");
        assert_ne!(seen_a[0], seen_b[0]);
        assert_eq!(t.len(), 2);
    }

    /// Paints `person(x, y, h)`'s box into an RGB image `w` wide, `upper` down to their hips'
    /// keypoints (62.5 % down the box), `lower` below, shaded left to right like a lit body, and
    /// marks it in their mask.
    fn dressed(
        image: &mut [u8],
        mask: &mut [u8],
        w: usize,
        p: &Person,
        upper: [u8; 3],
        lower: [u8; 3],
    ) {
        let b = &p.bbox;
        for y in b.y0 as usize..b.y1 as usize {
            for x in b.x0 as usize..b.x1 as usize {
                let shade = 0.6 + 0.4 * (x as f32 - b.x0) / b.width();
                let c = if (y as f32) < b.y0 + 0.625 * b.height() {
                    upper
                } else {
                    lower
                };
                let i = y * w + x;
                for k in 0..3 {
                    image[3 * i + k] = (c[k] as f32 * shade) as u8;
                }
                mask[i] = 255;
            }
        }
    }

    #[test]
    fn appearance_tells_clothes_apart_but_not_one_person_in_dimmer_light() {
        let (w, h) = (200, 200);
        let p = person(100.0, 100.0, 160.0);
        let look = |upper: [u8; 3], lower: [u8; 3]| {
            let (mut image, mut mask) = (vec![30u8; 3 * w * h], vec![0u8; w * h]);
            dressed(&mut image, &mut mask, w, &p, upper, lower);
            appearance(&image, w, h, &mask, &p, 0.3).expect("seen")
        };
        let red_blue = look([200, 40, 30], [40, 50, 160]);
        let dim = look([140, 28, 21], [28, 35, 112]);
        let green_blue = look([40, 180, 60], [40, 50, 160]);
        let d_light = red_blue.distance(&dim).unwrap();
        let d_clothes = red_blue.distance(&green_blue).unwrap();
        assert!(d_light < 0.1, "{d_light}");
        // one part of two differs entirely: half the distance
        assert!(d_clothes > 0.4, "{d_clothes}");
        // no mask: nothing to tell
        let (image, mask) = (vec![30u8; 3 * w * h], vec![0u8; w * h]);
        assert!(appearance(&image, w, h, &mask, &p, 0.3).is_none());
    }

    #[test]
    fn two_people_of_one_size_hidden_together_keep_their_ids_by_their_clothes() {
        // A (red and blue) and B (green and yellow) stand side by side, both hidden for frames
        // 10-19; they come back having swapped places: by position each would take the other's
        // track
        let (w, h) = (400, 300);
        let frame_of = |ax: f32, bx: f32| {
            let (a, b) = (person(ax, 150.0, 150.0), person(bx, 150.0, 150.0));
            let (mut image, mut mask_a, mut mask_b) =
                (vec![30u8; 3 * w * h], vec![0u8; w * h], vec![0u8; w * h]);
            dressed(&mut image, &mut mask_a, w, &a, [200, 40, 30], [40, 50, 160]);
            dressed(
                &mut image,
                &mut mask_b,
                w,
                &b,
                [40, 180, 60],
                [200, 190, 40],
            );
            let looks = appearances(
                &image,
                w,
                h,
                &[mask_a, mask_b],
                &[a.clone(), b.clone()],
                0.3,
            );
            (vec![a, b], looks)
        };
        let run = |options: TrackingOptions| {
            let mut t = Tracker::new(options, 0.3);
            let mut ids = Vec::new();
            for f in 0..30u64 {
                if (10..20).contains(&f) {
                    t.assign_seen(f, &[], &[]);
                    continue;
                }
                let (people, looks) = if f < 10 {
                    frame_of(180.0, 240.0)
                } else {
                    frame_of(240.0, 180.0)
                };
                ids.push(t.assign_seen(f, &people, &looks));
            }
            ids
        };
        let ids = run(TrackingOptions::default());
        assert!(ids.iter().all(|i| i == &ids[0]), "{ids:?}");
        let blind = run(TrackingOptions {
            appearance_weight: 0.0,
            ..Default::default()
        });
        assert_eq!(blind[0], vec![0, 1]);
        assert_eq!(
            blind[19],
            vec![1, 0],
            "without colours they swap: {blind:?}"
        );
    }

    #[test]
    fn the_assignment_continues_the_most_tracks_at_the_least_cost() {
        // greedy, best pair first, would give person 1 track 1 (0.9) and leave person 2 none
        let pairs = [(0.9, 1, 1), (0.95, 0, 1), (1.0, 1, 2), (0.5, 2, 0)];
        assert_eq!(
            best_assignment(3, 3, &pairs),
            vec![Some(2), Some(0), Some(1)]
        );
        // a person no track may continue gets none; no people, no assignment
        assert_eq!(best_assignment(2, 1, &[(0.2, 0, 1)]), vec![None, Some(0)]);
        assert!(best_assignment(0, 4, &[]).is_empty());
    }

    #[test]
    fn someone_new_gets_a_new_id_and_old_tracks_are_forgotten() {
        let mut t = Tracker::new(TrackingOptions::default(), 0.3);
        assert_eq!(t.assign(0, &[person(100.0, 200.0, 200.0)]), vec![0]);
        // far away and much smaller: not the same person
        assert_eq!(
            t.assign(
                1,
                &[person(100.0, 200.0, 200.0), person(600.0, 100.0, 60.0)]
            ),
            vec![0, 1]
        );
        t.assign(100, &[]);
        assert!(t.is_empty());
        assert_eq!(t.assign(101, &[person(100.0, 200.0, 200.0)]), vec![2]);
    }

    #[test]
    fn between_detection_frames_people_are_followed_by_their_landmarks() {
        let options = TrackingOptions {
            detect_every: 3,
            ..Default::default()
        };
        let mut t = Tracker::new(options, 0.3);
        let p = person(100.0, 200.0, 200.0);
        // nothing to follow before a detection frame
        assert!(t.follow(0).is_none());
        let id = t.assign(0, std::slice::from_ref(&p))[0];
        // landmarks: the keypoints' positions, visible
        let mut landmarks = [[0.0f32; 3]; 33];
        for (k, &i) in COCO_FROM_BLAZEPOSE.iter().enumerate() {
            landmarks[i] = [p.keypoints[k].x, p.keypoints[k].y, 0.9];
        }
        t.observe_pose(id, landmarks, 0.8);
        let follow = t.follow(1).expect("frame 1 is followed");
        assert_eq!(follow.len(), 1);
        assert_eq!(follow[0].0, id);
        assert_eq!(follow[0].1.keypoints[5].x, p.keypoints[5].x);
        t.followed(1, &[id], &[follow[0].1.clone()], false);
        assert!(t.follow(2).is_some());
        t.followed(2, &[id], &[follow[0].1.clone()], false);
        // every third frame is a detection frame
        assert!(t.follow(3).is_none());
        assert_eq!(t.assign(3, std::slice::from_ref(&p)), vec![id]);
        // someone lost while followed: the next frame detects
        t.followed(4, &[], &[], true);
        assert!(t.follow(5).is_none());
    }

    #[test]
    fn the_stature_prior_is_the_median_of_the_track_s_statures() {
        let mut t = Tracker::new(TrackingOptions::default(), 0.3);
        let id = t.assign(0, &[person(100.0, 200.0, 200.0)])[0];
        t.observe_stature(id, 1.70);
        t.observe_stature(id, 1.90);
        assert_eq!(t.stature_prior(id), None);
        t.observe_stature(id, 1.72);
        assert_eq!(t.stature_prior(id), Some((1.72, 0.01)));
    }

    #[test]
    fn smoothing_calms_a_still_person_and_follows_a_walking_one() {
        let mut t = Tracker::new(TrackingOptions::default(), 0.3);
        let id = t.assign(0, &[person(100.0, 200.0, 200.0)])[0];
        // still at 3 m, with +-10 cm of alternating noise in depth and +-1 cm sideways
        let mut spread = [0.0f64; 2];
        for k in 0..90 {
            let noise = if k % 2 == 0 { 1.0 } else { -1.0 };
            let raw = [0.5 + 0.01 * noise, 0.2, 3.0 + 0.1 * noise];
            let v = t.smooth_translation(id, k as f64 / 30.0, raw);
            if k > 30 {
                spread[0] = spread[0].max((v[0] - 0.5).abs());
                spread[1] = spread[1].max((v[2] - 3.0).abs());
            }
        }
        assert!(spread[0] < 0.005 && spread[1] < 0.02, "{spread:?}");
        // walking across at 1.5 m/s, 3 m away: it lags by less than 10 cm
        let id = t.assign(200, &[person(300.0, 200.0, 200.0)])[0];
        let mut lag = 0.0;
        for k in 0..60 {
            let x = 1.5 * k as f64 / 30.0;
            lag = x - t.smooth_translation(id, k as f64 / 30.0, [x, 0.0, 3.0])[0];
        }
        assert!(lag > 0.0 && lag < 0.1, "{lag}");
    }

    #[test]
    fn a_track_s_shape_is_the_median_of_its_frames_and_only_when_on() {
        let mut t = Tracker::new(TrackingOptions::default(), 0.3);
        let id = t.assign(0, &[person(100.0, 200.0, 200.0)])[0];
        t.observe_shape(id, [0.2, 0.5, 0.5, 0.5]);
        t.observe_shape(id, [0.9, 0.6, 0.1, 0.5]);
        assert_eq!(t.shape_prior(id), None);
        t.observe_shape(id, [0.3, 0.4, 0.6, 0.5]);
        assert_eq!(t.shape_prior(id), Some([0.3, 0.5, 0.5, 0.5]));
        // a frame far off moves it by little: the median of the last 120 frames
        for _ in 0..40 {
            t.observe_shape(id, [0.3, 0.4, 0.6, 0.5]);
        }
        t.observe_shape(id, [1.0, 1.0, 0.0, 0.0]);
        assert_eq!(t.shape_prior(id), Some([0.3, 0.4, 0.6, 0.5]));
        let options = TrackingOptions {
            fixed_shape: false,
            ..Default::default()
        };
        let mut off = Tracker::new(options, 0.3);
        let id = off.assign(0, &[person(100.0, 200.0, 200.0)])[0];
        for _ in 0..5 {
            off.observe_shape(id, [0.3, 0.4, 0.6, 0.5]);
        }
        assert_eq!(off.shape_prior(id), None);
    }

    #[test]
    fn a_fit_warm_starts_the_track_s_next_frames_only() {
        let mut t = Tracker::new(TrackingOptions::default(), 0.3);
        let id = t.assign(10, &[person(100.0, 200.0, 200.0)])[0];
        assert!(t.warm_start(id, 10).is_none());
        let params = BodyParams {
            shape: vec![0.5; 6],
            global_rotation: [1.0, 0.0, 0.0],
            body_pose: vec![[0.1, 0.0, 0.0]; 3],
            translation: [0.0; 3],
        };
        t.observe_fit(id, 10, &params);
        assert_eq!(t.warm_start(id, 11), Some(&params));
        assert_eq!(t.warm_start(id, 13), Some(&params));
        assert!(t.warm_start(id, 10).is_none());
        assert!(t.warm_start(id, 14).is_none());
        let options = TrackingOptions {
            warm_start: false,
            ..Default::default()
        };
        let mut off = Tracker::new(options, 0.3);
        let id = off.assign(10, &[person(100.0, 200.0, 200.0)])[0];
        off.observe_fit(id, 10, &params);
        assert!(off.warm_start(id, 11).is_none());
    }

    #[test]
    fn pose_smoothing_calms_a_still_bone_and_follows_a_turning_one() {
        let options = TrackingOptions {
            pose_min_cutoff_hz: 1.5,
            pose_beta: 0.5,
            ..Default::default()
        };
        let mut t = Tracker::new(options, 0.3);
        let id = t.assign(0, &[person(100.0, 200.0, 200.0)])[0];
        let angle_to =
            |r: [f64; 3], truth: [f64; 3]| (rotation(&r).inverse() * rotation(&truth)).angle();
        // a still bone near a half turn (where rotation vectors wrap), +-0.1 rad of noise about
        // another axis
        let still = [0.0, 0.0, 3.1];
        let mut worst = 0.0f64;
        for k in 0..90 {
            let noise = if k % 2 == 0 { 0.1 } else { -0.1 };
            let r = (rotation(&still) * rotation(&[noise, 0.0, 0.0])).scaled_axis();
            let mut p = BodyParams {
                shape: vec![0.5; 6],
                global_rotation: [0.0; 3],
                body_pose: vec![[r.x, r.y, r.z]],
                translation: [0.0; 3],
            };
            t.smooth_pose(id, k as f64 / 30.0, &mut p);
            if k > 30 {
                worst = worst.max(angle_to(p.body_pose[0], still));
            }
        }
        assert!(worst < 0.03, "{worst} rad from the still bone");
        // turning at 2 rad/s about y (through the half turn): it lags by less than 0.15 rad
        let id = t.assign(200, &[person(400.0, 200.0, 200.0)])[0];
        let mut lag = 0.0;
        for k in 0..60 {
            let truth = [0.0, 2.0 * k as f64 / 30.0, 0.0];
            let mut p = BodyParams {
                shape: vec![0.5; 6],
                global_rotation: truth,
                body_pose: vec![],
                translation: [0.0; 3],
            };
            t.smooth_pose(id, k as f64 / 30.0, &mut p);
            lag = angle_to(p.global_rotation, truth);
        }
        assert!(lag > 0.0 && lag < 0.15, "{lag} rad behind");
    }
}
