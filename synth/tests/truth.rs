//! `troupe_synth::truth` on real generated scenes: the camera-frame parameters re-pose the
//! written body meshes, and `region_contacts` reproduces the generator's contacts.

use std::path::{Path, PathBuf};

use troupe_body::BodyModel;
use troupe_schemas::REGION_COUNT;
use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, SynthOptions};
use troupe_synth::truth::{body_mesh, region_contacts, SceneTruth};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn camera_frame_truth_matches_the_written_meshes_and_contacts() {
    let g = Generator::load(
        &root().join("models/body/anny_notoes.safetensors"),
        &root().join("assets/makehuman"),
    )
    .expect("load");
    let model = BodyModel::load(root().join("models/body/anny_notoes.safetensors")).unwrap();
    let options = SynthOptions {
        width: 128,
        height: 128,
    };
    let tmp = tempfile::tempdir().unwrap();
    let mut pairs_with_contact = 0;
    for (c, i) in [
        (Category::Close, 0),
        (Category::Close, 1),
        (Category::Close, 2),
        (Category::Three, 0),
        (Category::Single, 0),
    ] {
        let scene = g.generate(c, 11, i, &options).unwrap();
        let dir = tmp.path().join(format!("{}_{i:05}", c.name()));
        write_scene(&g, &scene, &dir, 11, i).unwrap();
        let truth = SceneTruth::load(&dir).unwrap();
        assert_eq!(truth.category, c.name());
        assert_eq!(truth.index, i);
        assert_eq!(truth.people.len(), scene.people.len());
        assert_eq!(truth.camera.width, 128);
        assert_eq!(truth.region_names.len(), REGION_COUNT);
        let mut meshes = Vec::new();
        for k in 0..truth.people.len() {
            // Posing the camera-frame parameters gives the written body moved into the camera.
            let posed = model.pose(&truth.people[k].params_camera).unwrap();
            let file = truth.body_mesh_camera(k, Some(&model)).unwrap();
            let worst = posed
                .vertices
                .iter()
                .zip(&file.positions)
                .map(|(a, b)| {
                    (0..3)
                        .map(|j| (a[j] - b[j] as f64).abs())
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            assert!(worst < 1e-4, "{}: person {k}: {worst} m", dir.display());
            // The root joint is the translation.
            let root_joint = posed.joints[0];
            let t = truth.people[k].params_camera.translation;
            assert!((0..3).all(|j| (root_joint[j] - t[j]).abs() < 1e-9));
            // People are in front of the camera.
            assert!(t[2] > 0.5, "{t:?}");
            let labelled = body_mesh(&model, &posed.vertices);
            assert_eq!(labelled.labels, file.labels);
            meshes.push(file);
        }
        // The contact definition on the camera-frame meshes reproduces the generator's.
        let refs: Vec<_> = meshes.iter().collect();
        let found = region_contacts(&refs, truth.contact_distance_m).unwrap();
        assert_eq!(found, truth.contacts, "{}", dir.display());
        for p in &truth.contacts {
            let [a, b] = p.people;
            pairs_with_contact += 1;
            let sig = truth.signature(a, b);
            assert_eq!(sig.iter().sum::<f32>() as usize, p.regions.len());
            let [sa, sb] = truth.segmentation(a, b);
            for r in 0..REGION_COUNT {
                if sa[r] > 0.0 {
                    assert!(truth.contact_regions[a].contains(&(r as u16)));
                }
                if sb[r] > 0.0 {
                    assert!(truth.contact_regions[b].contains(&(r as u16)));
                }
            }
        }
    }
    assert!(pairs_with_contact >= 3, "close scenes have contacts");
}

#[test]
fn load_errors_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let err = SceneTruth::load(tmp.path()).unwrap_err().to_string();
    assert!(err.contains("scene.json"), "{err}");
    std::fs::write(tmp.path().join("scene.json"), "{\"format\": 3}").unwrap();
    let err = SceneTruth::load(tmp.path()).unwrap_err().to_string();
    assert!(
        err.contains("scene.json") && err.contains("not a troupe-synth"),
        "{err}"
    );
}
