//! The 75 contact regions: non-empty, covering every vertex and face once, mirror-symmetric,
//! the same names on both topologies.

mod common;
use common::*;

#[test]
fn regions_partition_both_topologies_symmetrically() {
    let names: Vec<Vec<String>> = TOPOLOGIES
        .iter()
        .map(|t| model(t).regions().iter().map(|r| r.name.clone()).collect())
        .collect();
    assert_eq!(names[0], names[1], "same labels on both topologies");
    for topology in TOPOLOGIES {
        let model = model(topology);
        let regions = model.regions();
        assert_eq!(regions.len(), 75);
        let mut vertex_seen = vec![0u32; model.vertex_count()];
        let mut face_seen = vec![0u32; model.faces().len()];
        for (i, r) in regions.iter().enumerate() {
            assert!(
                !r.vertices.is_empty() && !r.faces.is_empty(),
                "{topology}: {} empty",
                r.name
            );
            assert_eq!(regions[r.mirror].mirror, i, "mirror is an involution");
            let expected = if r.name.contains(".L.") {
                r.name.replace(".L.", ".R.")
            } else {
                r.name.replace(".R.", ".L.")
            };
            assert_eq!(regions[r.mirror].name, expected);
            for &v in &r.vertices {
                vertex_seen[v as usize] += 1;
            }
            for &f in &r.faces {
                face_seen[f as usize] += 1;
            }
        }
        assert!(
            vertex_seen.iter().all(|&c| c == 1),
            "{topology}: every vertex once"
        );
        assert!(
            face_seen.iter().all(|&c| c == 1),
            "{topology}: every face once"
        );
        // Symmetry: the mirror vertex carries the mirror region.
        let labels = model.vertex_regions();
        let mirror = model.vertex_mirror();
        for v in 0..model.vertex_count() {
            let m = mirror[v] as usize;
            assert_eq!(mirror[m] as usize, v);
            assert_eq!(
                regions[labels[v] as usize].mirror, labels[m] as usize,
                "{topology}: vertex {v}"
            );
        }
        // The mirror map really mirrors the rest mesh (x -> -x).
        let rest = model.rest(&[0.5; 6]).expect("valid").vertices();
        let worst = (0..rest.len())
            .map(|v| {
                let m = rest[mirror[v] as usize];
                ((rest[v][0] + m[0]).abs())
                    .max((rest[v][1] - m[1]).abs())
                    .max((rest[v][2] - m[2]).abs())
            })
            .fold(0.0, f64::max);
        assert!(worst < 1e-4, "{topology}: mirror map off by {worst} m");
        let counts: Vec<usize> = regions.iter().map(|r| r.vertices.len()).collect();
        println!(
            "{topology}: vertices per region min {} max {}",
            counts.iter().min().unwrap_or(&0),
            counts.iter().max().unwrap_or(&0)
        );
    }
}

#[test]
fn region_face_centres_lie_on_the_body() {
    let model = model("notoes_collapse10pc");
    let posed = model.pose(&model.neutral_params()).expect("valid");
    let all = model.face_centres(&posed.vertices);
    assert_eq!(all.len(), model.faces().len());
    let r = 7;
    let centres = model.region_face_centres(&posed.vertices, r);
    for (c, &f) in centres.iter().zip(&model.regions()[r].faces) {
        assert_eq!(*c, all[f as usize]);
    }
}
