//! `troupe synth --video`: the real binary on the shipped motions, small and short.

#![allow(clippy::unwrap_used)] // tests: a failed unwrap fails the test

use std::path::Path;

/// Every file under `dir`, by relative path, with its bytes.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn synth(out: &Path, threads: &str, seed: &str) {
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_troupe-synth"))
        .args(["--video", "--count", "2", "--frames", "5", "--size", "96"])
        .args(["--seed", seed, "--threads", threads, "--out"])
        .arg(out)
        .status()
        .unwrap();
    assert!(status.success());
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn video_is_deterministic_and_consistent() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    synth(&a, "1", "11");
    synth(&b, "2", "11");
    synth(&c, "2", "12");
    let (ta, tb) = (tree(&a), tree(&b));
    assert!(!ta.is_empty());
    assert!(ta == tb, "same seed, 1 and 2 threads: files differ");
    assert!(ta != tree(&c), "another seed gave the same files");

    for q in 0..2 {
        let seq_dir = a.join(format!("video_{q:05}"));
        let seq = json(&seq_dir.join("sequence.json"));
        assert_eq!(seq["format"], "troupe-synth-sequence");
        assert_eq!(seq["frames"], 5);
        assert_eq!(seq["fps"], 30.0);
        let actors = seq["actors"].as_array().unwrap();
        assert!((1..=3).contains(&actors.len()));
        let in_view = seq["in_view"].as_array().unwrap();
        assert_eq!(in_view.len(), 5);
        // Per actor: its shape in the first frame it is seen (must not change).
        let mut shapes: Vec<Option<serde_json::Value>> = vec![None; actors.len()];
        for (k, listed) in in_view.iter().enumerate() {
            let dir = seq_dir.join(format!("frame_{k:05}"));
            let scene = json(&dir.join("scene.json"));
            assert_eq!(scene["category"], "video");
            assert_eq!(scene["index"], q);
            assert_eq!(scene["video"]["frame"], k);
            assert!(scene["max_penetration_m"].as_f64().unwrap() <= 0.005);
            for f in [
                "rgb.png",
                "instance.png",
                "parts.png",
                "depth.png",
                "normal.png",
            ] {
                assert!(dir.join(f).is_file(), "{f} missing in {}", dir.display());
            }
            let people = scene["people"].as_array().unwrap();
            let ids: Vec<u64> = people
                .iter()
                .map(|p| p["actor"].as_u64().unwrap())
                .collect();
            // people in actor order, as sequence.json says
            let listed: Vec<u64> = listed
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect();
            assert_eq!(ids, listed, "frame {k}");
            assert!(ids.windows(2).all(|w| w[0] < w[1]));
            for (j, p) in people.iter().enumerate() {
                assert!(dir.join(format!("person{j}_body.ply")).is_file());
                assert!(dir.join(format!("person{j}_clothed.ply")).is_file());
                let id = ids[j] as usize;
                let shape = p["params"]["shape"].clone();
                match &shapes[id] {
                    None => shapes[id] = Some(shape),
                    Some(s) => assert_eq!(s, &shape, "actor {id} changed shape"),
                }
            }
            assert!(!dir
                .join(format!("person{}_body.ply", people.len()))
                .exists());
        }
        for (id, a) in actors.iter().enumerate() {
            assert_eq!(a["id"], id);
            let seen: Vec<usize> = (0..5)
                .filter(|&k| {
                    in_view[k]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|v| v.as_u64() == Some(id as u64))
                })
                .collect();
            assert_eq!(a["frames_in_view"], seen.len());
            assert_eq!(
                a["first_frame_in_view"].as_u64(),
                seen.first().map(|&x| x as u64)
            );
            assert_eq!(
                a["last_frame_in_view"].as_u64(),
                seen.last().map(|&x| x as u64)
            );
            assert!(a["clip"].as_str().is_some_and(|c| !c.is_empty()));
            assert_eq!(a["split"], "train");
        }
    }
}
