//! `find_hidden`: a woman hugged from behind a man, whom MoveNet misses, is found on the image with
//! his fitted body painted out (a `troupe synth` scene: seed 777, close scene 1, the tuning scene
//! of `README.md`, "People hidden behind others, second version").

mod common;

use common::{open, repo};
use troupe_preprocess::{PreprocessConfig, Preprocessor};
use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, SynthOptions};
use troupe_synth::truth::SceneTruth;

#[test]
fn the_person_hidden_behind_a_hug_is_found_with_find_hidden_and_only_then() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("close_00001");
    let generator = Generator::load(
        &repo().join("models/body/anny_notoes.safetensors"),
        &repo().join("assets/makehuman"),
    )
    .unwrap();
    let options = SynthOptions {
        width: 512,
        height: 512,
    };
    let scene = generator
        .generate(Category::Close, 777, 1, &options)
        .unwrap();
    write_scene(&generator, &scene, &dir, 777, 1).unwrap();
    let truth = SceneTruth::load(&dir).unwrap();
    let img = open(&dir.join("rgb.png"));
    // the instance image: 0 background, i + 1 where person i is seen
    let instance = image::open(dir.join("instance.png")).unwrap().to_luma8();

    let run = |find_hidden: bool| {
        let config = PreprocessConfig {
            find_hidden,
            ..PreprocessConfig::default()
        };
        let mut p = Preprocessor::load(config, &repo()).unwrap();
        p.process(&img.data, img.width, img.height, truth.camera)
            .unwrap()
    };
    // which true person a found one is: the nearest true root (they stand 0.73 m apart)
    let who = |root: [f64; 3]| -> usize {
        let d = |k: usize| {
            let t = truth.people[k].params_camera.translation;
            (0..3).map(|a| (root[a] - t[a]).powi(2)).sum::<f64>()
        };
        (0..truth.people.len())
            .min_by(|&a, &b| d(a).total_cmp(&d(b)))
            .unwrap()
    };
    // how many confident keypoints lie on pixels where true person k is seen
    let on_person = |kps: &[[f32; 3]; 17], k: usize| {
        kps.iter()
            .filter(|p| p[2] >= 0.3)
            .filter(|p| {
                let (x, y) = (p[0] as u32, p[1] as u32);
                x < instance.width()
                    && y < instance.height()
                    && instance.get_pixel(x, y)[0] as usize == k + 1
            })
            .count()
    };

    let off = run(false);
    assert_eq!(off.persons.len(), 1, "MoveNet alone finds the man only");
    let man = who(off.persons[0].fit.root);

    let on = run(true);
    assert_eq!(on.persons.len(), 2, "{:?}", on.warnings);
    let woman = who(on.persons[1].fit.root);
    assert_ne!(
        woman, man,
        "the one added is the other person, not the man again"
    );
    assert!(
        on_person(&on.persons[1].keypoints_2d, woman) >= 3,
        "some of her keypoints on what is seen of her"
    );
    // behind him, as she stands, and not far from her true depth
    let (z_man, z_woman) = (on.persons[0].fit.root[2], on.persons[1].fit.root[2]);
    let true_z = truth.people[woman].params_camera.translation[2];
    assert!(z_woman > z_man, "behind him: {z_woman} vs {z_man}");
    assert!(
        (z_woman - true_z).abs() < 0.25 * true_z,
        "depth {z_woman} m, true {true_z} m"
    );
}
