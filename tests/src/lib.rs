//! Known content for the test stages: what `troupe-test-emit` sends for frame `i` on each output, and
//! the checks `troupe-test-check` makes on what arrives, so that a test can tell that every message
//! crossed the process boundary intact.

use std::path::{Path, PathBuf};

pub mod netns;
pub mod process;

use troupe_schemas::{
    Contacts, ContactsBuf, Frame, FrameInfo, MeshKind, Meshes, MeshesBuf, PairRecord, People,
    PeopleBuf, PeopleInfo, PersonRecord, PinholeCamera, Scene, SceneInfo, REGION_COUNT,
};

pub const FRAME_W: u32 = 32;
pub const FRAME_H: u32 = 24;

pub fn frame_pixels(i: u64, w: u32, h: u32) -> Vec<u8> {
    (0..(w * h * 3) as u64)
        .map(|k| ((k * 7 + i * 13) % 251) as u8)
        .collect()
}

pub fn frame_info(w: u32, h: u32) -> FrameInfo {
    FrameInfo::rgb8(w, h, PinholeCamera::from_fov(w, h, 60.0))
}

pub fn frame_name(i: u64) -> String {
    format!("frame-{i}.png")
}

pub fn check_frame(i: u64, f: &Frame<'_>) -> Result<(), String> {
    let want = frame_pixels(i, f.info.width, f.info.height);
    if f.pixels != want.as_slice() {
        return Err(format!("frame {i}: pixels differ"));
    }
    if f.name != frame_name(i) {
        return Err(format!("frame {i}: name {:?}", f.name));
    }
    Ok(())
}

/// The People of frame `i` (two people).
pub fn people_for(i: u64) -> PeopleBuf {
    let n = 2usize;
    let (mw, mh, hs, cs, bones) = (8u32, 6u32, 4u32, 4u32, 24u32);
    let f = |k: usize| (k as f32) * 0.5 + i as f32;
    PeopleBuf {
        info: PeopleInfo {
            person_count: n as u32,
            keypoint_2d_count: 17,
            keypoint_3d_count: 33,
            bone_count: bones,
            mask_width: mw,
            mask_height: mh,
            heatmap_size: hs,
            crop_size: cs,
            camera: PinholeCamera::from_fov(FRAME_W, FRAME_H, 60.0),
        },
        persons: (0..n)
            .map(|p| PersonRecord {
                person_id: p as u32,
                score: 0.9,
                bbox: [f(p), 1.0, 2.0, 3.0],
                translation: [0.0, 0.0, 3.0 + i as f32],
                shape: [0.5; 6],
                height_m: 1.75,
                ..Default::default()
            })
            .collect(),
        keypoints_2d: (0..n * 17 * 3).map(f).collect(),
        keypoints_3d: (0..n * 33 * 4).map(f).collect(),
        bone_rotations: (0..n * bones as usize * 3).map(f).collect(),
        masks: (0..n * (mw * mh) as usize)
            .map(|k| (k % 2 * 255) as u8)
            .collect(),
        part_masks: (0..n * (mw * mh) as usize)
            .map(|k| (k % 76) as u8)
            .collect(),
        heatmaps: (0..n * 17 * (hs * hs) as usize).map(f).collect(),
        crops: (0..n * (cs * cs * 3) as usize)
            .map(|k| (k as u64 + i) as u8)
            .collect(),
    }
}

pub fn check_people(i: u64, p: &People<'_>) -> Result<(), String> {
    let want = people_for(i);
    let w = want.view();
    let same = p.info == w.info
        && p.persons == w.persons
        && p.keypoints_2d == w.keypoints_2d
        && p.keypoints_3d == w.keypoints_3d
        && p.bone_rotations == w.bone_rotations
        && p.masks == w.masks
        && p.part_masks == w.part_masks
        && p.heatmaps == w.heatmaps
        && p.crops == w.crops;
    if same {
        Ok(())
    } else {
        Err(format!("people of frame {i} differ"))
    }
}

/// Two tetrahedra, person 0 and 1, shifted by the frame index.
pub fn meshes_for(i: u64) -> MeshesBuf {
    let mut m = MeshesBuf::default();
    for p in 0..2u32 {
        let x = p as f32 + i as f32 * 0.01;
        let pos = [
            [x, 0.0, 3.0],
            [x + 0.3, 0.0, 3.0],
            [x, 0.3, 3.0],
            [x, 0.0, 3.3],
        ];
        let tris = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        let labels = [0u16, 1, 2, 3];
        m.push(
            p,
            MeshKind::Body,
            [200, 100, 50, 255],
            &pos,
            &tris,
            Some(&labels),
            None,
        );
    }
    m
}

pub fn check_meshes(i: u64, m: &Meshes<'_>) -> Result<(), String> {
    let want = meshes_for(i);
    let w = want.view();
    if m.meshes == w.meshes
        && m.positions == w.positions
        && m.triangles == w.triangles
        && m.vertex_labels == w.vertex_labels
        && m.vertex_colors == w.vertex_colors
    {
        Ok(())
    } else {
        Err(format!("meshes of frame {i} differ"))
    }
}

/// The Contacts of frame `i` (one pair).
pub fn contacts_for(i: u64) -> ContactsBuf {
    ContactsBuf {
        pairs: vec![PairRecord {
            person_a: 0,
            person_b: 1,
            probability: 0.75,
            reserved: 0,
        }],
        segmentation: (0..2 * REGION_COUNT)
            .map(|k| (k as f32 + i as f32) / 200.0)
            .collect(),
        signature: (0..REGION_COUNT * REGION_COUNT)
            .map(|k| ((k as u64 + i) % 97) as f32 / 97.0)
            .collect(),
    }
}

pub fn check_contacts(i: u64, c: &Contacts<'_>) -> Result<(), String> {
    let want = contacts_for(i);
    let w = want.view();
    if c.pairs == w.pairs && c.segmentation == w.segmentation && c.signature == w.signature {
        Ok(())
    } else {
        Err(format!("contacts of frame {i} differ"))
    }
}

pub fn scene_info() -> SceneInfo {
    SceneInfo {
        camera: PinholeCamera::from_fov(FRAME_W, FRAME_H, 60.0),
        bone_count: 24,
        reserved: 0,
    }
}

pub fn check_scene(i: u64, s: &Scene<'_>) -> Result<(), String> {
    let people = people_for(i);
    if s.info == scene_info()
        && s.persons == people.persons.as_slice()
        && s.bone_rotations == people.bone_rotations.as_slice()
        && check_meshes(i, &s.meshes).is_ok()
    {
        Ok(())
    } else {
        Err(format!("scene of frame {i} differs"))
    }
}

/// What `troupe-test-check` writes at the end: `<out>/check-<stage id>.json`.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct CheckReport {
    pub frames: Vec<u64>,
    /// Messages per schema that arrived intact.
    pub intact: std::collections::BTreeMap<String, u64>,
    pub errors: Vec<String>,
}

pub fn report_path(out: &Path, stage: &str) -> PathBuf {
    out.join(format!("check-{stage}.json"))
}

/// Writes this process's pid to `<out>/pids/<stage>.pid`, so tests can find and signal it.
pub fn write_pid(out: &Path, stage: &str) -> anyhow::Result<()> {
    let dir = out.join("pids");
    std::fs::create_dir_all(&dir)?;
    std::fs::write(
        dir.join(format!("{stage}.pid")),
        std::process::id().to_string(),
    )?;
    Ok(())
}

/// The budget of the fuzz tests (`graph/tests/fuzz_graph.rs`, `schemas/tests/fuzz_wire.rs`) and the
/// pair of tests [`fuzz_tests!`] makes of each target.
pub mod fuzz {
    /// Inputs per target in the ignored, long run.
    pub const LONG_CASES: u32 = 1_000_000;

    /// `default` inputs per target, unless `TROUPE_FUZZ_CASES` says otherwise.
    pub fn cases(default: u32) -> u32 {
        std::env::var("TROUPE_FUZZ_CASES")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(default)
    }
}

/// Two tests of a fuzz target `$run` (called with the number of inputs to try): `$ci`, with
/// `$ci_cases` inputs, in every test run, and `$long`, ignored, with
/// [`fuzz::LONG_CASES`](crate::fuzz::LONG_CASES) (`cargo test --release ... -- --ignored`); both
/// take `TROUPE_FUZZ_CASES` instead where it is set.
#[macro_export]
macro_rules! fuzz_tests {
    ($run:expr, $ci_cases:expr, $ci:ident, $long:ident) => {
        #[test]
        fn $ci() {
            $run($crate::fuzz::cases($ci_cases))
        }

        #[test]
        #[ignore = "long: 1,000,000 inputs; run with --release -- --ignored"]
        fn $long() {
            $run($crate::fuzz::cases($crate::fuzz::LONG_CASES))
        }
    };
}

/// Defines `fn fuzz(name, strategy, cases, test)` where it is called (a crate that depends on
/// `proptest`, which this crate does not): runs `cases` inputs of `strategy` through `test`
/// without keeping failures on disk, prints how many ran and how long, and panics with proptest's
/// minimal failing input when `test` panics.
#[macro_export]
macro_rules! fuzz_runner {
    () => {
        fn fuzz<S: proptest::strategy::Strategy>(
            name: &str,
            strategy: S,
            cases: u32,
            test: impl Fn(S::Value),
        ) {
            let ran = std::sync::atomic::AtomicU64::new(0);
            let start = std::time::Instant::now();
            let mut runner =
                proptest::test_runner::TestRunner::new(proptest::test_runner::Config {
                    cases,
                    failure_persistence: None,
                    ..proptest::test_runner::Config::default()
                });
            let result = runner.run(&strategy, |input| {
                ran.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                test(input);
                Ok(())
            });
            eprintln!(
                "fuzz {name}: {} inputs in {:.1} s",
                ran.load(std::sync::atomic::Ordering::Relaxed),
                start.elapsed().as_secs_f64()
            );
            if let Err(e) = result {
                panic!("fuzz {name}: {e}");
            }
        }
    };
}
