//! The perception models on real images: `examples/basketball1.png` (two men passing a ball, the right
//! one cut off at the thighs by the frame) and frames of the Sports2D demo video (`tests/fixtures/`).
//! Needs the committed model files and the ONNX Runtime library (`.venv` at the repository root, or
//! `ORT_DYLIB_PATH`); without the library the tests fail with the set-up command in the message.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};

use troupe_nn::perception::{
    BlazePose, MoveNet, MoveNetOptions, MoveNetSize, Person, RgbImage, SelfieSegmentation,
    BLAZEPOSE_FILE, MOVENET_FILE, SELFIE_FILE,
};
use troupe_nn::{LoadError, OnnxModel, SessionOptions};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn model(file: &str) -> PathBuf {
    repo().join("models/perception").join(file)
}

struct Rgb {
    data: Vec<u8>,
    width: usize,
    height: usize,
}

impl Rgb {
    fn open(path: &Path) -> Self {
        let img = image::open(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgb8();
        let (width, height) = (img.width() as usize, img.height() as usize);
        Self {
            data: img.into_raw(),
            width,
            height,
        }
    }

    fn view(&self) -> RgbImage<'_> {
        RgbImage::new(&self.data, self.width, self.height).expect("valid image")
    }
}

fn basketball() -> &'static Rgb {
    static IMAGE: OnceLock<Rgb> = OnceLock::new();
    IMAGE.get_or_init(|| Rgb::open(&repo().join("examples/basketball1.png")))
}

fn session() -> SessionOptions {
    SessionOptions::with_threads(2)
}

fn fail(e: LoadError) -> ! {
    panic!("{e}")
}

/// One model of each kind for all tests (sessions are created once and reused, as in the stages).
fn movenet(size: MoveNetSize) -> MutexGuard<'static, MoveNet> {
    static S256: OnceLock<Mutex<MoveNet>> = OnceLock::new();
    static S512: OnceLock<Mutex<MoveNet>> = OnceLock::new();
    let cell = if size == MoveNetSize::S256 {
        &S256
    } else {
        &S512
    };
    cell.get_or_init(|| {
        Mutex::new(MoveNet::load(model(MOVENET_FILE), size, &session()).unwrap_or_else(|e| fail(e)))
    })
    .lock()
    .unwrap_or_else(|p| p.into_inner())
}

fn blazepose() -> MutexGuard<'static, BlazePose> {
    static MODEL: OnceLock<Mutex<BlazePose>> = OnceLock::new();
    MODEL
        .get_or_init(|| {
            Mutex::new(
                BlazePose::load(model(BLAZEPOSE_FILE), &session()).unwrap_or_else(|e| fail(e)),
            )
        })
        .lock()
        .unwrap_or_else(|p| p.into_inner())
}

fn people_256() -> Vec<Person> {
    movenet(MoveNetSize::S256)
        .detect(basketball().view())
        .expect("MoveNet runs")
}

fn describe(people: &[Person]) -> String {
    people
        .iter()
        .map(|p| format!("score {:.3} box {:?}", p.score, p.bbox))
        .collect::<Vec<_>>()
        .join("; ")
}

/// People sorted left to right.
fn left_to_right(mut people: Vec<Person>) -> Vec<Person> {
    people.sort_by(|a, b| a.bbox.x0.total_cmp(&b.bbox.x0));
    people
}

#[test]
fn movenet_256_finds_the_two_people() {
    let people = left_to_right(people_256());
    assert_eq!(people.len(), 2, "{}", describe(&people));
    let (left, right) = (&people[0], &people[1]);
    // the man on the left stands in x 30..170, the one on the right fills x 430..640
    assert!(
        left.bbox.x1 < 320.0 && right.bbox.x0 > 320.0,
        "{}",
        describe(&people)
    );
    // the left man is seen whole: his keypoints are confident and inside his box
    let confident = left.keypoints.iter().filter(|k| k.score > 0.3).count();
    assert!(confident >= 15, "{confident} confident keypoints of 17");
    for k in left.keypoints.iter().filter(|k| k.score > 0.3) {
        assert!(
            left.bbox.contains(k.x, k.y, 10.0),
            "keypoint {k:?} outside {:?}",
            left.bbox
        );
    }
    // head above hips above ankles
    let (nose, hip, ankle) = (left.keypoints[0], left.keypoints[11], left.keypoints[15]);
    assert!(
        nose.y < hip.y && hip.y < ankle.y,
        "{nose:?} {hip:?} {ankle:?}"
    );
}

#[test]
fn movenet_512_finds_the_two_people() {
    let people = left_to_right(
        movenet(MoveNetSize::S512)
            .detect(basketball().view())
            .expect("MoveNet runs"),
    );
    assert_eq!(people.len(), 2, "{}", describe(&people));
    assert!(
        people[0].bbox.x1 < 320.0 && people[1].bbox.x0 > 320.0,
        "{}",
        describe(&people)
    );
}

#[test]
fn movenet_threshold_and_overlap_are_options() {
    let mut strict = MoveNet::with_options(
        model(MOVENET_FILE),
        MoveNetOptions {
            min_person_score: 0.9,
            ..MoveNetOptions::default()
        },
        &session(),
    )
    .unwrap_or_else(|e| fail(e));
    let people = strict.detect(basketball().view()).expect("MoveNet runs");
    assert!(
        people.iter().all(|p| p.score >= 0.9),
        "{}",
        describe(&people)
    );
    let all = movenet(MoveNetSize::S256)
        .detect(basketball().view())
        .expect("runs");
    assert!(people.len() < all.len());
}

#[test]
fn blazepose_gives_plausible_landmarks_on_each_person() {
    let people = left_to_right(people_256());
    assert_eq!(people.len(), 2, "{}", describe(&people));
    let image = basketball();
    for (i, person) in people.iter().enumerate() {
        let (crop, pose) = blazepose()
            .estimate_in_image(image.view(), &person.bbox)
            .expect("BlazePose runs");
        assert!(
            pose.presence > 0.9,
            "person {i}: presence {}",
            pose.presence
        );
        let in_image = pose.to_image(&crop);
        // visible landmarks lie in the person's box (a margin of 10% of the box height)
        let margin = 0.1 * person.bbox.height();
        let visible: Vec<_> = in_image.iter().filter(|l| l.visibility > 0.5).collect();
        assert!(
            visible.len() >= 15,
            "person {i}: {} visible landmarks",
            visible.len()
        );
        let inside = visible
            .iter()
            .filter(|l| person.bbox.contains(l.x, l.y, margin))
            .count();
        assert!(
            inside * 10 >= visible.len() * 9,
            "person {i}: {inside} of {} visible landmarks in {:?}",
            visible.len(),
            person.bbox
        );
        // metric world landmarks: a human torso and shoulders
        let w = &pose.world;
        let mid = |a: [f32; 3], b: [f32; 3]| {
            [
                (a[0] + b[0]) / 2.0,
                (a[1] + b[1]) / 2.0,
                (a[2] + b[2]) / 2.0,
            ]
        };
        let dist = |a: [f32; 3], b: [f32; 3]| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        let torso = dist(mid(w[11], w[12]), mid(w[23], w[24]));
        let shoulders = dist(w[11], w[12]);
        assert!((0.35..0.75).contains(&torso), "person {i}: torso {torso} m");
        assert!(
            (0.2..0.55).contains(&shoulders),
            "person {i}: shoulder width {shoulders} m"
        );
        // the mask is this person's: high on his torso (between shoulders and hips), low in the crop's corner
        let (cx, cy) = crop.from_image(
            (person.keypoints[5].x
                + person.keypoints[6].x
                + person.keypoints[11].x
                + person.keypoints[12].x)
                / 4.0,
            (person.keypoints[5].y
                + person.keypoints[6].y
                + person.keypoints[11].y
                + person.keypoints[12].y)
                / 4.0,
        );
        let at = |x: f32, y: f32| pose.mask[(y as usize).min(255) * 256 + (x as usize).min(255)];
        assert!(
            at(cx, cy) > 0.5,
            "person {i}: mask {} on the torso",
            at(cx, cy)
        );
        assert!(
            at(2.0, 2.0) < 0.5,
            "person {i}: mask {} in the corner",
            at(2.0, 2.0)
        );
    }
    // the left man is seen whole: his world landmarks span a standing person's height (nose to heels)
    let (_, pose) = blazepose()
        .estimate_in_image(image.view(), &people[0].bbox)
        .expect("runs");
    let ys = pose.world.iter().map(|p| p[1]);
    let span = ys.clone().fold(f32::MIN, f32::max) - ys.fold(f32::MAX, f32::min);
    assert!((1.2..2.2).contains(&span), "height span {span} m");
}

#[test]
fn selfie_mask_covers_the_people() {
    let image = basketball();
    let mut selfie =
        SelfieSegmentation::load(model(SELFIE_FILE), &session()).unwrap_or_else(|e| fail(e));
    let mask = selfie
        .segment(image.view())
        .expect("selfie segmentation runs");
    assert_eq!((mask.width, mask.height), (image.width, image.height));
    let people = people_256();
    let mut inside = (0.0f64, 0usize);
    for person in &people {
        // torso keypoints (shoulders, hips) that MoveNet is sure of lie on the mask
        for k in [5, 6, 11, 12]
            .map(|i| person.keypoints[i])
            .iter()
            .filter(|k| k.score > 0.3)
        {
            let p = mask.at(k.x, k.y);
            assert!(p > 0.5, "mask {p} at {k:?}");
        }
        let b = person.bbox;
        for y in b.y0 as usize..b.y1 as usize {
            for x in b.x0 as usize..b.x1 as usize {
                inside.0 += f64::from(mask.get(x, y).unwrap_or(0.0));
                inside.1 += 1;
            }
        }
    }
    // far from the people (the wall between them and the floor) the mask is low
    let mut outside = (0.0f64, 0usize);
    for y in 0..image.height {
        for x in 0..image.width {
            if people
                .iter()
                .all(|p| !p.bbox.contains(x as f32, y as f32, 20.0))
            {
                outside.0 += f64::from(mask.get(x, y).unwrap_or(0.0));
                outside.1 += 1;
            }
        }
    }
    let (mean_in, mean_out) = (inside.0 / inside.1 as f64, outside.0 / outside.1 as f64);
    assert!(
        mean_in > 0.4 && mean_out < 0.1,
        "mean probability in boxes {mean_in}, outside {mean_out}"
    );
}

#[test]
fn movenet_counts_the_people_on_video_frames() {
    // frames of the Sports2D demo; the counts were looked at (tests/fixtures/README.md)
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    // the people are small in these frames: MoveNet's 512 input
    for (file, expected) in [
        ("sports2d_frame010.jpg", 1),
        ("sports2d_frame080.jpg", 2),
        ("sports2d_frame100.jpg", 2),
        ("sports2d_frame220.jpg", 1),
    ] {
        let image = Rgb::open(&dir.join(file));
        let people = movenet(MoveNetSize::S512)
            .detect(image.view())
            .expect("MoveNet runs");
        assert_eq!(people.len(), expected, "{file}: {}", describe(&people));
    }
}

#[test]
fn a_missing_model_file_names_the_file_and_the_command() {
    let path = repo().join("models/perception/no_such_model.onnx");
    let err = OnnxModel::load(&path, "python3 tools/convert_models.py", &session())
        .expect_err("must fail");
    assert!(matches!(err, LoadError::ModelMissing { .. }), "{err:?}");
    let message = err.to_string();
    assert!(
        message.contains("no_such_model.onnx")
            && message.contains("python3 tools/convert_models.py"),
        "{message}"
    );
    let err = MoveNet::load(
        repo().join("models/perception/gone.onnx"),
        MoveNetSize::S256,
        &session(),
    )
    .expect_err("must fail");
    assert!(
        err.to_string().contains("gone.onnx")
            && err.to_string().contains("tools/convert_models.py"),
        "{err}"
    );
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let err = RgbImage::new(&[0u8; 10], 2, 2).expect_err("10 bytes are not 2x2 RGB");
    assert!(err.to_string().contains("12 bytes"), "{err}");
    let err = blazepose()
        .estimate(&[0.0; 12])
        .expect_err("wrong crop size");
    assert!(err.to_string().contains("bad input"), "{err}");
}
