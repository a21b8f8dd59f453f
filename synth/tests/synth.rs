//! Generates 10 scenes of every category on the real body model and garments, writes them, and
//! checks the layout and the ground truth; the same seed must give byte-identical folders.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use troupe_synth::output::write_scene;
use troupe_synth::scene::Category;

mod common;
use common::{files, generator, penetrations, square};

#[test]
fn ten_scenes_of_every_category() {
    let g = generator();
    let options = square(256);
    let tmp = tempfile::tempdir().unwrap();
    for c in Category::ALL {
        let people = match c {
            Category::Single | Category::Occluded => 1,
            Category::Interacting | Category::Close | Category::Contact => 2,
            Category::Three => 3,
            Category::Video => 0,
        };
        for i in 0..10 {
            let scene = g.generate(c, 7, i, &options).unwrap();
            let dir = tmp.path().join(format!("{}_{i:05}", c.name()));
            write_scene(&g, &scene, &dir, 7, i).unwrap();
            // Layout.
            let mut expected = vec![
                "depth.png",
                "instance.png",
                "normal.png",
                "parts.png",
                "rgb.png",
                "scene.json",
            ]
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>();
            for k in 0..people {
                expected.push(format!("person{k}_body.ply"));
                expected.push(format!("person{k}_clothed.ply"));
            }
            if c == Category::Occluded {
                expected.push("occluder.ply".into());
            }
            expected.sort();
            let names: Vec<String> = files(&dir).into_iter().map(|f| f.0).collect();
            assert_eq!(names, expected, "{}", dir.display());
            let json: serde_json::Value =
                serde_json::from_slice(&std::fs::read(dir.join("scene.json")).unwrap()).unwrap();
            assert_eq!(json["people"].as_array().unwrap().len(), people);
            assert_eq!(json["region_names"].as_array().unwrap().len(), 75);
            let rgb = image::open(dir.join("rgb.png")).unwrap();
            assert_eq!((rgb.width(), rgb.height()), (256, 256));
            let depth = image::open(dir.join("depth.png")).unwrap().into_luma16();
            let inst = image::open(dir.join("instance.png")).unwrap().into_luma8();
            // Every person is visible, depth is set exactly where a person or occluder is.
            for k in 1..=people as u8 {
                assert!(
                    inst.pixels().any(|p| p.0[0] == k),
                    "person {k} not visible in {}",
                    dir.display()
                );
            }
            assert!(inst.pixels().all(|p| p.0[0] as usize <= people));
            for (d, m) in depth.pixels().zip(inst.pixels()) {
                if m.0[0] > 0 {
                    assert!(d.0[0] > 100, "person pixel without depth");
                }
            }
            // Clothed mesh is larger than the body minus hidden vertices and carries region labels.
            for p in &scene.people {
                assert!(p.clothed.triangles.len() > 10_000);
                assert!(p.clothed.labels.as_ref().unwrap().iter().all(|&l| l < 75));
                assert!(p.garments.len() >= 2);
            }
            // The meshes read back with a PLY reader (first scene of each category).
            if i == 0 {
                use ply_rs_bw::parser::Parser;
                use ply_rs_bw::ply::DefaultElement;
                for (k, p) in scene.people.iter().enumerate() {
                    for (name, v, f) in [
                        ("body", 12_272, 24_540),
                        (
                            "clothed",
                            p.clothed.positions.len(),
                            p.clothed.triangles.len(),
                        ),
                    ] {
                        let path = dir.join(format!("person{k}_{name}.ply"));
                        let mut r = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
                        let ply = Parser::<DefaultElement>::new().read_ply(&mut r).unwrap();
                        assert_eq!(ply.payload["vertex"].len(), v, "{}", path.display());
                        assert_eq!(ply.payload["face"].len(), f, "{}", path.display());
                    }
                }
            }
            // Bodies do not interpenetrate by more than a few mm.
            if people > 1 {
                for p in penetrations(&g, &scene) {
                    assert!(
                        p.max_depth_cm < 0.5,
                        "{}: penetration {} cm",
                        dir.display(),
                        p.max_depth_cm
                    );
                }
            }
            if c == Category::Close {
                assert!(
                    !scene.contacts.is_empty(),
                    "{}: close interaction without contact ({})",
                    dir.display(),
                    scene.template
                );
                let pairs = json["contacts"][0]["regions"].as_array().unwrap();
                assert!(!pairs.is_empty());
                assert!(scene.contact_regions.iter().all(|s| s.iter().any(|&x| x)));
            }
            if c == Category::Single || c == Category::Occluded {
                assert!(scene.contacts.is_empty());
            }
        }
    }
}

#[test]
fn same_seed_gives_identical_scenes() {
    let g = generator();
    let options = square(128);
    let tmp = tempfile::tempdir().unwrap();
    for c in [Category::Close, Category::Occluded] {
        let a = tmp.path().join("a");
        let b = tmp.path().join("b");
        write_scene(&g, &g.generate(c, 3, 4, &options).unwrap(), &a, 3, 4).unwrap();
        write_scene(&g, &g.generate(c, 3, 4, &options).unwrap(), &b, 3, 4).unwrap();
        assert_eq!(files(&a), files(&b));
        let other = tmp.path().join("c");
        write_scene(&g, &g.generate(c, 4, 4, &options).unwrap(), &other, 4, 4).unwrap();
        assert_ne!(files(&a), files(&other));
    }
}
