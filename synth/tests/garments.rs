//! Loose procedural garments: every shell closed, clear of the bodies, recorded in
//! `scene.json`, drawn from the asked-for family only.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;
use troupe_synth::loose::{Split, DESIGNS};
use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, Scene};

mod common;
use common::{generator, square};

/// Per person of `scene`, its loose garments' closed shells (the last vertices and triangles of
/// its clothed mesh, one record each, from `scene.json`).
fn shells(scene: &Scene, json: &serde_json::Value) -> Vec<Vec<TriMesh>> {
    scene
        .people
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let recs = json["people"][k]["loose"].as_array().unwrap();
            let nv: usize = recs
                .iter()
                .map(|r| r["vertices"].as_u64().unwrap() as usize)
                .sum();
            let nt: usize = recs
                .iter()
                .map(|r| r["triangles"].as_u64().unwrap() as usize)
                .sum();
            let m = &p.clothed;
            let (mut v0, mut t0) = (m.positions.len() - nv, m.triangles.len() - nt);
            let mut out = Vec::new();
            for r in recs {
                let (v, t) = (
                    r["vertices"].as_u64().unwrap() as usize,
                    r["triangles"].as_u64().unwrap() as usize,
                );
                let tris: Vec<[u32; 3]> = m.triangles[t0..t0 + t]
                    .iter()
                    .map(|x| x.map(|i| i - v0 as u32))
                    .collect();
                assert!(tris.iter().flatten().all(|&i| (i as usize) < v));
                out.push(TriMesh::new(m.positions[v0..v0 + v].to_vec(), tris));
                v0 += v;
                t0 += t;
            }
            out
        })
        .collect()
}

fn json_of(g: &Generator, scene: &Scene, dir: &std::path::Path, i: u64) -> serde_json::Value {
    write_scene(g, scene, dir, 11, i).unwrap();
    serde_json::from_slice(&std::fs::read(dir.join("scene.json")).unwrap()).unwrap()
}

#[test]
fn loose_garments_are_closed_clear_of_bodies_and_recorded() {
    let g = generator();
    let options = square(96);
    let tmp = tempfile::tempdir().unwrap();
    let (mut people, mut wearing) = (0, 0);
    let mut kinds = std::collections::BTreeSet::new();
    for (c, n) in [(Category::Single, 8), (Category::Close, 3)] {
        for i in 0..n {
            let scene = g.generate(c, 11, i, &options).unwrap();
            let dir = tmp.path().join(format!("{}_{i}", c.name()));
            let json = json_of(&g, &scene, &dir, i);
            assert_eq!(json["garment_split"], "train");
            let bodies: Vec<MeshSdf> = scene
                .people
                .iter()
                .map(|p| {
                    MeshSdf::new(&TriMesh::new(p.body.clone(), g.model.faces().to_vec())).unwrap()
                })
                .collect();
            for (k, person_shells) in shells(&scene, &json).iter().enumerate() {
                people += 1;
                let recs = json["people"][k]["loose"].as_array().unwrap();
                if !recs.is_empty() {
                    wearing += 1;
                }
                let names: Vec<&str> = json["people"][k]["garments"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_str().unwrap())
                    .collect();
                for (r, shell) in recs.iter().zip(person_shells) {
                    let design = r["design"].as_str().unwrap();
                    kinds.insert(r["kind"].as_str().unwrap().to_string());
                    assert_eq!(r["split"], "train", "{design}");
                    assert!(names.contains(&design), "{design} not in {names:?}");
                    assert!(
                        shell.is_closed(),
                        "{}: {design} is not closed",
                        dir.display()
                    );
                    // Outside its own body: the exact push-out leaves 2 mm, but where a gap
                    // between two body parts is narrower (a sleeve in an armpit, a hood under the
                    // chin) its passes can end with a vertex a few mm inside: at most 0.5 % of
                    // the vertices, none deeper than 1 cm ...
                    let d = bodies[k].signed_distances(&shell.positions);
                    let min = d.iter().copied().fold(f32::INFINITY, f32::min);
                    let inside = d.iter().filter(|&&x| x < 0.0).count();
                    assert!(
                        min > -0.01 && inside * 200 <= shell.positions.len(),
                        "{}: {design}: {inside} of {} vertices inside its body, deepest {min} m",
                        dir.display(),
                        shell.positions.len()
                    );
                    // ... and of the other people's bodies in close scenes, but for a few
                    // vertices caught between two touching bodies.
                    for (j, other) in bodies.iter().enumerate() {
                        if j == k {
                            continue;
                        }
                        let deep = other
                            .signed_distances(&shell.positions)
                            .iter()
                            .filter(|&&x| x < -0.005)
                            .count();
                        assert!(
                            deep * 100 <= shell.positions.len(),
                            "{}: {deep} vertices of {design} over 5 mm inside person {j}",
                            dir.display()
                        );
                    }
                }
            }
        }
    }
    // LOOSE_SHARE is 0.7: most people wear one; several kinds occur.
    assert!(
        2 * wearing >= people,
        "{wearing} of {people} wear a loose garment"
    );
    assert!(kinds.len() >= 3, "{kinds:?}");
}

#[test]
fn the_test_split_draws_only_held_out_designs() {
    let mut g = generator();
    let options = square(64);
    let tmp = tempfile::tempdir().unwrap();
    let test_names: Vec<&str> = DESIGNS
        .iter()
        .filter(|d| d.split == Split::Test)
        .map(|d| d.name)
        .collect();
    for split in [Split::Test, Split::Train] {
        g.set_garment_split(split);
        let mut seen = 0;
        for i in 0..6 {
            let scene = g.generate(Category::Single, 11, i, &options).unwrap();
            let json = json_of(
                &g,
                &scene,
                &tmp.path().join(format!("{}_{i}", split.name())),
                i,
            );
            assert_eq!(json["garment_split"], split.name());
            for r in json["people"][0]["loose"].as_array().unwrap() {
                seen += 1;
                assert_eq!(r["split"], split.name());
                let held_out = test_names.contains(&r["design"].as_str().unwrap());
                assert_eq!(held_out, split == Split::Test, "{r}");
            }
        }
        assert!(
            seen > 0,
            "no loose garment in 6 scenes of split {}",
            split.name()
        );
    }
}
