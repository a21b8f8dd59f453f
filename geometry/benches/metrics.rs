//! Metric speed: `cargo bench -p troupe-geometry --bench metrics` (release).
//!
//! Two 12,252-vertex geodesic spheres of radius 0.3 m, 0.5 m apart (so they interpenetrate);
//! prints the time of each metric and its value.

use std::time::Instant;

use troupe_geometry::metrics::{self, SamplingOptions};
use troupe_geometry::sdf::MeshSdf;
use troupe_geometry::TriMesh;

fn main() {
    println!(
        "threads available: {}",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let a = TriMesh::icosphere(0.3, 35);
    let b = a.translated([0.5, 0.02, 0.01]);
    println!(
        "meshes: {} vertices, {} triangles each",
        a.positions.len(),
        a.triangles.len()
    );
    let options = SamplingOptions::default();

    macro_rules! timed {
        ($name:expr, $e:expr) => {{
            let runs = 5;
            let mut best = f64::INFINITY;
            let mut value = None;
            for _ in 0..runs {
                let t = Instant::now();
                let v = $e;
                best = best.min(t.elapsed().as_secs_f64() * 1e3);
                value = Some(v);
            }
            println!(
                "{:<44} best of {runs}: {best:>9.3} ms   {:?}",
                $name,
                value.expect("ran")
            );
        }};
    }

    timed!(
        "sample_surface (10,000 points)",
        metrics::sample_surface(&a, 10_000, 0)
            .expect("sample")
            .len()
    );
    timed!(
        "MeshSdf::new (BVH + pseudo-normals)",
        format!("{:?}", MeshSdf::new(&a).expect("sdf"))
    );
    timed!(
        "p2s_cm (10,000 samples)",
        metrics::p2s_cm(&a, &b, &options).expect("p2s")
    );
    timed!(
        "chamfer_cm (2 x 10,000 samples)",
        metrics::chamfer_cm(&a, &b, &options).expect("cd")
    );
    timed!(
        "penetration (2 people, all vertices)",
        metrics::penetration(&[&a, &b]).expect("pen")
    );
    let mut ps = vec![false; 75 * 75];
    let mut gs = vec![false; 75 * 75];
    for i in 0..75 {
        ps[i * 75 + (i * 7) % 75] = true;
        gs[i * 75 + (i * 7 + i % 2) % 75] = true;
    }
    timed!(
        "contact_signature_scores (75x75)",
        metrics::contact_signature_scores(&ps, &gs).expect("sig")
    );
    timed!(
        "root errors + depth order (3 people)",
        (
            metrics::root_position_errors_cm(&[[0.0, 0.0, 3.0]; 3], &[[0.01, 0.0, 3.0]; 3])
                .expect("root"),
            metrics::depth_order_accuracy(&[2.0, 3.0, 4.0], &[2.1, 3.2, 3.9]).expect("order")
        )
    );
}
