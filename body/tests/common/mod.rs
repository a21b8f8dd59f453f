#![allow(dead_code)]
use std::path::PathBuf;

use safetensors::SafeTensors;
use troupe_body::BodyModel;

pub fn repo_path(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(relative)
}

pub const TOPOLOGIES: [&str; 2] = ["notoes", "notoes_collapse10pc"];

pub fn model(topology: &str) -> BodyModel {
    BodyModel::load(repo_path(&format!(
        "models/body/anny_{topology}.safetensors"
    )))
    .expect("shipped body model loads")
}

pub struct Case {
    pub phenotypes: Vec<f64>,
    pub rotations: Vec<[f64; 3]>,
    pub translation: [f64; 3],
    pub vertices: Vec<[f64; 3]>,
    pub joints: Vec<[f64; 3]>,
    pub keypoints: Vec<[f64; 3]>,
    pub keypoints_anny_topology: Vec<[f64; 3]>,
}

fn values(st: &SafeTensors, name: &str) -> (Vec<f64>, Vec<usize>) {
    let t = st.tensor(name).expect("fixture tensor");
    let data = match t.dtype() {
        safetensors::Dtype::F64 => t
            .data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect(),
        safetensors::Dtype::F32 => t
            .data()
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
            .collect(),
        other => panic!("unexpected dtype {other:?}"),
    };
    (data, t.shape().to_vec())
}

fn points(data: &[f64]) -> Vec<[f64; 3]> {
    data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

pub fn cases(topology: &str) -> Vec<Case> {
    let bytes = std::fs::read(repo_path(&format!(
        "body/tests/fixtures/anny_{topology}_fixtures.safetensors"
    )))
    .expect("fixture file");
    let st = SafeTensors::deserialize(&bytes).expect("fixture parses");
    let (phen, shape) = values(&st, "phenotypes");
    let n = shape[0];
    let (rot, rshape) = values(&st, "rotations");
    let (trans, _) = values(&st, "translations");
    let (verts, vshape) = values(&st, "vertices");
    let (joints, jshape) = values(&st, "joints");
    let (kps, kshape) = values(&st, "keypoints");
    let (kps_a, _) = values(&st, "keypoints_anny_topology");
    let per = |d: &[f64], s: &[usize], i: usize| {
        let len: usize = s[1..].iter().product();
        points(&d[i * len..(i + 1) * len])
    };
    (0..n)
        .map(|i| Case {
            phenotypes: phen[i * 6..(i + 1) * 6].to_vec(),
            rotations: per(&rot, &rshape, i),
            translation: [trans[3 * i], trans[3 * i + 1], trans[3 * i + 2]],
            vertices: per(&verts, &vshape, i),
            joints: per(&joints, &jshape, i),
            keypoints: per(&kps, &kshape, i),
            keypoints_anny_topology: per(&kps_a, &kshape, i),
        })
        .collect()
}

pub fn max_distance(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}
