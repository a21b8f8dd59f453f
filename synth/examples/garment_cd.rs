//! How far the clothed truth is from the body truth, per person of `troupe synth` scene folders:
//! `cargo run --release -p troupe-synth --example garment_cd -- DIR [SAMPLES 10000]`.
//!
//! Per person: Chamfer distance (cm, `troupe_geometry::metrics::chamfer_cm`, body as
//! "predicted", clothed as truth) between `person<k>_body.ply` and `person<k>_clothed.ply`; its
//! loose designs (`scene.json`); whether every closed component of the clothed mesh (the loose
//! garments' shells) is closed. Per scene with several people: vertices of each clothed mesh
//! deeper than 5 mm inside another person's body or loose garment shells. Prints the
//! distribution per category and per loose kind, and the share of people at 2 cm or more.

use std::collections::BTreeMap;

use troupe_geometry::metrics::{chamfer_cm, SamplingOptions};
use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;

/// The closed connected components of `mesh` (by shared vertices) as meshes.
fn closed_components(mesh: &TriMesh) -> Vec<TriMesh> {
    let n = mesh.positions.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for t in &mesh.triangles {
        let a = find(&mut parent, t[0] as usize);
        for &v in &t[1..] {
            let b = find(&mut parent, v as usize);
            if a != b {
                parent[b] = a;
            }
        }
    }
    let mut groups: BTreeMap<usize, Vec<[u32; 3]>> = BTreeMap::new();
    for t in &mesh.triangles {
        let r = find(&mut parent, t[0] as usize);
        groups.entry(r).or_default().push(*t);
    }
    let mut out = Vec::new();
    for tris in groups.values() {
        let mut map = BTreeMap::new();
        let mut pos = Vec::new();
        let local: Vec<[u32; 3]> = tris
            .iter()
            .map(|t| {
                t.map(|v| {
                    *map.entry(v).or_insert_with(|| {
                        pos.push(mesh.positions[v as usize]);
                        (pos.len() - 1) as u32
                    })
                })
            })
            .collect();
        let m = TriMesh::new(pos, local);
        if m.is_closed() {
            out.push(m);
        }
    }
    out
}

fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

fn summary(name: &str, v: &[f64]) {
    let at2 = v.iter().filter(|&&x| x >= 2.0).count();
    println!(
        "{name:<16} {:>4} people  mean {:5.2}  median {:5.2}  p10 {:5.2}  p90 {:5.2}  max {:5.2} cm  >= 2 cm: {at2} ({:.0} %)",
        v.len(),
        v.iter().sum::<f64>() / v.len().max(1) as f64,
        percentile(v, 0.5),
        percentile(v, 0.1),
        percentile(v, 0.9),
        v.iter().copied().fold(0.0, f64::max),
        100.0 * at2 as f64 / v.len().max(1) as f64
    );
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 2, "usage: garment_cd DIR [SAMPLES 10000]");
    let samples: usize = args
        .get(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(10_000);
    let options = SamplingOptions { samples, seed: 0 };
    let mut dirs: Vec<_> = std::fs::read_dir(&args[1])?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("scene.json").exists())
        .collect();
    dirs.sort();
    let mut by_cat: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut by_kind: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut all = Vec::new();
    let (mut shells, mut open_shells) = (0usize, 0usize);
    let (mut checked, mut deep, mut worst) = (0usize, 0usize, 0f32);
    // The same, inside bodies only.
    let (mut deep_body, mut worst_body) = (0usize, 0f32);
    for d in &dirs {
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join("scene.json"))?)?;
        let cat = json["category"].as_str().unwrap_or("?").to_string();
        let people = json["people"].as_array().cloned().unwrap_or_default();
        let mut clothed = Vec::new();
        let mut bodies = Vec::new();
        for (k, p) in people.iter().enumerate() {
            let body = troupe_geometry::io::read_ply(d.join(format!("person{k}_body.ply")))?;
            let cl = troupe_geometry::io::read_ply(d.join(format!("person{k}_clothed.ply")))?;
            let cd = chamfer_cm(&body, &cl, &options)?.chamfer_cm;
            let kinds: Vec<String> = p["loose"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|x| x["kind"].as_str().map(String::from))
                        .collect()
                })
                .unwrap_or_default();
            let kind = if kinds.is_empty() {
                "suit only".to_string()
            } else {
                kinds.join("+")
            };
            by_kind.entry(kind).or_default().push(cd);
            by_cat.entry(cat.clone()).or_default().push(cd);
            all.push(cd);
            clothed.push(cl);
            bodies.push(body);
        }
        // Closed shells and penetration between people.
        let comps: Vec<Vec<TriMesh>> = clothed.iter().map(closed_components).collect();
        for c in &comps {
            shells += c.len();
        }
        let expected: usize = people
            .iter()
            .map(|p| p["loose"].as_array().map(|a| a.len()).unwrap_or(0))
            .sum();
        let found: usize = comps.iter().map(|c| c.len()).sum();
        if found < expected {
            open_shells += expected - found;
        }
        if people.len() > 1 {
            let mut solids: Vec<Vec<MeshSdf>> = Vec::new();
            for (b, c) in bodies.iter().zip(&comps) {
                let mut s = vec![MeshSdf::new(b)?];
                for m in c {
                    s.push(MeshSdf::new(m)?);
                }
                solids.push(s);
            }
            for (i, cl) in clothed.iter().enumerate() {
                let used: std::collections::BTreeSet<u32> =
                    cl.triangles.iter().flatten().copied().collect();
                let pts: Vec<[f32; 3]> = used.iter().map(|&v| cl.positions[v as usize]).collect();
                let mut depth = vec![0f32; pts.len()];
                let mut depth_body = vec![0f32; pts.len()];
                for (j, s) in solids.iter().enumerate() {
                    if j == i {
                        continue;
                    }
                    for (m, sdf) in s.iter().enumerate() {
                        for (v, dd) in sdf.points_inside(&pts) {
                            depth[v] = depth[v].max(dd);
                            if m == 0 {
                                depth_body[v] = depth_body[v].max(dd);
                            }
                        }
                    }
                }
                deep_body += depth_body.iter().filter(|&&x| x > 0.005).count();
                worst_body = worst_body.max(depth_body.iter().copied().fold(0.0, f32::max));
                checked += pts.len();
                deep += depth.iter().filter(|&&x| x > 0.005).count();
                worst = worst.max(depth.iter().copied().fold(0.0, f32::max));
            }
        }
    }
    println!(
        "{} scenes of {}, {} people; body vs clothed truth Chamfer distance (cm, {samples} samples each way)",
        dirs.len(),
        args[1],
        all.len()
    );
    for (c, v) in &by_cat {
        summary(c, v);
    }
    summary("all", &all);
    println!("by loose garment:");
    for (k, v) in &by_kind {
        summary(k, v);
    }
    println!(
        "closed loose shells found: {shells} ({open_shells} loose garments without a closed shell)"
    );
    println!(
        "clothed vertices (scenes of 2-3 people) deeper than 5 mm inside another person's body or loose shells: {deep} of {checked} ({:.3} %), deepest {:.2} cm",
        100.0 * deep as f64 / checked.max(1) as f64,
        100.0 * worst
    );
    println!(
        "  of which inside another person's body: {deep_body} ({:.3} %), deepest {:.2} cm",
        100.0 * deep_body as f64 / checked.max(1) as f64,
        100.0 * worst_body
    );
    Ok(())
}
