//! Bad input: no person, many people, a missing model file; Sports2D frames with one or two people.

mod common;

use common::{camera, open, preprocessor, process, repo, Rgb};
use troupe_preprocess::{PreprocessConfig, Preprocessor};

#[test]
fn an_image_without_people_gives_no_people_and_a_warning() {
    // a smooth grey gradient
    let (w, h) = (320usize, 240usize);
    let data: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let v = (60 + (i % w) * 100 / w + (i / w) * 40 / h) as u8;
            [v, v, v]
        })
        .collect();
    let r = process(
        &Rgb {
            data,
            width: w,
            height: h,
        },
        256,
    );
    assert!(r.persons.is_empty());
    assert!(
        r.warnings.iter().any(|w| w.contains("no person")),
        "{:?}",
        r.warnings
    );
    let buf = r.people(23);
    assert_eq!(buf.view().info.person_count, 0);
    assert!(buf.persons.is_empty() && buf.masks.is_empty());
    assert!(r.meshes(&preprocessor(256).mesh_body).meshes.is_empty());
}

#[test]
fn sports2d_frames_have_the_right_number_of_people() {
    // the fixtures of nn/tests/fixtures (README there: people counted by eye; MoveNet at 512)
    for (file, expected) in [
        ("sports2d_frame010.jpg", 1),
        ("sports2d_frame080.jpg", 2),
        ("sports2d_frame100.jpg", 2),
        ("sports2d_frame220.jpg", 1),
    ] {
        let img = open(&repo().join("nn/tests/fixtures").join(file));
        let r = process(&img, 512);
        eprintln!(
            "{file}: {} people, median keypoint reprojection {:?} px, warnings {:?}",
            r.persons.len(),
            r.persons
                .iter()
                .map(|p| format!("{:.2}", p.fit.median_error_px))
                .collect::<Vec<_>>(),
            r.warnings
        );
        assert_eq!(r.persons.len(), expected, "{file}: {:?}", r.warnings);
        for p in &r.persons {
            assert!(
                (1.4..=2.1).contains(&p.fit.height_m),
                "{file}: {} m",
                p.fit.height_m
            );
            assert!(
                p.fit.median_error_px.is_nan() || p.fit.median_error_px < 8.0,
                "{file}: {} px",
                p.fit.median_error_px
            );
        }
    }
}

/// Eight copies of the whole man of basketball1.png in a 4 x 2 grid.
fn crowd() -> Rgb {
    let src = open(&repo().join("examples/basketball1.png"));
    let (x0, y0, cw, ch) = (10usize, 60usize, 180usize, 420usize);
    let (w, h) = (4 * cw, 2 * ch);
    let mut data = vec![0u8; w * h * 3];
    for gy in 0..2 {
        for gx in 0..4 {
            for y in 0..ch {
                let s = ((y0 + y) * src.width + x0) * 3;
                let d = ((gy * ch + y) * w + gx * cw) * 3;
                data[d..d + cw * 3].copy_from_slice(&src.data[s..s + cw * 3]);
            }
        }
    }
    Rgb {
        data,
        width: w,
        height: h,
    }
}

#[test]
fn more_than_six_people_keeps_the_six_most_confident_with_a_warning() {
    let img = crowd();
    let r = process(&img, 512);
    eprintln!(
        "crowd: {} people, warnings {:?}",
        r.persons.len(),
        r.warnings
    );
    assert_eq!(r.persons.len(), 6);
    assert!(
        r.warnings.iter().any(|w| w.contains("most confident")),
        "{:?}",
        r.warnings
    );
    let scores: Vec<f32> = r.persons.iter().map(|p| p.score).collect();
    assert!(scores.windows(2).all(|s| s[0] >= s[1]), "{scores:?}");
}

#[test]
fn a_person_under_the_height_limit_is_skipped_with_a_reason() {
    // basketball1.png with the limit raised to 420 px: the left man's box is 397 px tall, the right
    // man's 453 px (the default limit of 32 px is tested on synthetic detections in the library)
    let img = open(&repo().join("examples/basketball1.png"));
    let config = PreprocessConfig {
        min_person_height_px: 420.0,
        ..PreprocessConfig::default()
    };
    let mut pre = Preprocessor::load(config, &repo()).unwrap_or_else(|e| panic!("{e}"));
    let r = pre
        .process(&img.data, img.width, img.height, camera(&img))
        .unwrap();
    eprintln!("{} people, warnings {:?}", r.persons.len(), r.warnings);
    assert_eq!(r.persons.len(), 1);
    assert!(r.persons[0].bbox.x0 > 320.0);
    assert!(
        r.warnings
            .iter()
            .any(|w| w.contains("px tall, under min_person_height_px = 420")),
        "{:?}",
        r.warnings
    );
}

/// The error of loading a preprocessor with `config`, which must fail.
fn load_error(config: PreprocessConfig) -> String {
    Preprocessor::load(config, &repo())
        .err()
        .expect("must fail")
        .to_string()
}

#[test]
fn a_missing_model_file_names_the_file_and_the_command() {
    // each config, and what its error must say
    let cases: [(PreprocessConfig, &[&str]); 3] = [
        (
            PreprocessConfig {
                blazepose: "models/perception/no_such_blazepose.onnx".into(),
                ..PreprocessConfig::default()
            },
            &["no_such_blazepose.onnx", "python3 tools/convert_models.py"],
        ),
        (
            PreprocessConfig {
                mesh_body: "models/body/missing.safetensors".into(),
                ..PreprocessConfig::default()
            },
            &["missing.safetensors", "python3 tools/export_body_model.py"],
        ),
        (
            PreprocessConfig {
                movenet_size: 300,
                ..PreprocessConfig::default()
            },
            &["256 or 512"],
        ),
    ];
    for (config, says) in cases {
        let e = load_error(config);
        assert!(says.iter().all(|s| e.contains(s)), "{e}");
    }
}

#[test]
fn the_second_movenet_pass_adds_no_duplicate_on_basketball1() {
    // MoveNet at 512 finds the same two men as at 256: the second pass must recognise both
    let img = open(&repo().join("examples/basketball1.png"));
    let first = process(&img, 256);
    let config = PreprocessConfig {
        second_pass: true,
        ..PreprocessConfig::default()
    };
    let mut pre = Preprocessor::load(config, &repo()).unwrap_or_else(|e| panic!("{e}"));
    let r = pre
        .process(&img.data, img.width, img.height, camera(&img))
        .unwrap();
    assert_eq!(first.persons.len(), 2);
    assert_eq!(r.persons.len(), 2, "warnings {:?}", r.warnings);
    for (a, b) in first.persons.iter().zip(&r.persons) {
        assert_eq!(a.bbox, b.bbox);
    }
}

#[test]
fn a_person_seen_from_behind_and_cut_by_the_border_is_found() {
    // `troupe synth` seed 777, three_00009 as the generator made it before the loose garments
    // (commit d6eb1a3; since then the same seed draws garments and another camera), kept as a file:
    // the nearest man, seen from behind and cut by the bottom border, gets MoveNet score 0.127
    // (below `min_person_score` 0.15) with 12 of 17 keypoints confident; the weak-person rule keeps
    // him, the other two are found either way
    let img = open(&repo().join("stages/preprocess/tests/data/synth_777_three_00009.png"));
    let r = process(&img, 256);
    assert_eq!(r.persons.len(), 3, "warnings {:?}", r.warnings);
    let off = PreprocessConfig {
        weak_person_keypoints: 0,
        ..PreprocessConfig::default()
    };
    let mut pre = Preprocessor::load(off, &repo()).unwrap_or_else(|e| panic!("{e}"));
    let without = pre
        .process(&img.data, img.width, img.height, camera(&img))
        .unwrap();
    assert_eq!(without.persons.len(), 2, "without the rule he is missed");
    // his box is the large one at the right, reaching the bottom border
    let new = r
        .persons
        .iter()
        .find(|p| !without.persons.iter().any(|d| d.bbox == p.bbox))
        .expect("one person more");
    assert!(new.bbox.x0 > 250.0 && new.bbox.y1 > 500.0, "{:?}", new.bbox);
}
