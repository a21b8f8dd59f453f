//! Rasteriser speed: `cargo bench -p troupe-geometry --bench raster` (release).
//!
//! Renders a 12,252-vertex / 24,500-triangle geodesic sphere (and a two-mesh scene) at 512² and
//! 1024² and prints the median and best time per render over several runs.

use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use troupe_geometry::raster::{render, PinholeCamera, RenderOptions};
use troupe_geometry::TriMesh;

fn time<F: FnMut()>(runs: usize, mut f: F) -> (Duration, Duration) {
    f(); // warm-up
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    times.sort();
    (times[times.len() / 2], times[0])
}

fn main() {
    println!(
        "threads available: {}",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let sphere = TriMesh::icosphere(0.5, 35).translated([0.0, 0.0, 2.0]);
    let colors = vec![[180, 120, 90, 255]; sphere.positions.len()];
    let labels = (0..sphere.positions.len())
        .map(|i| (i % 75) as u16)
        .collect();
    let sphere = sphere.with_colors(colors).with_labels(labels);
    let second = sphere.translated([0.45, 0.1, 0.6]);
    println!(
        "mesh: {} vertices, {} triangles",
        sphere.positions.len(),
        sphere.triangles.len()
    );
    for side in [512u32, 1024] {
        // Focal length scaled with the image so that the sphere covers the same share of it
        // (diameter about 40% of the width).
        let f = side as f32 * 0.8;
        let camera = PinholeCamera {
            fx: f,
            fy: f,
            cx: side as f32 / 2.0,
            cy: side as f32 / 2.0,
            width: side,
            height: side,
        };
        for (what, meshes, cull) in [
            ("no mesh (fixed cost)      ", vec![], false),
            ("1 mesh, back faces drawn ", vec![&sphere], false),
            ("1 mesh, back faces culled", vec![&sphere], true),
            ("2 meshes, back faces drawn", vec![&sphere, &second], false),
        ] {
            let options = RenderOptions {
                cull_back_faces: cull,
                ..Default::default()
            };
            let mut covered = 0;
            let (median, best) = time(30, || {
                let r = render(&camera, &Isometry3::identity(), &meshes, &options).expect("render");
                covered = r.instance.iter().filter(|&&i| i != 0).count();
            });
            println!(
                "{side}x{side} {what}: median {:.2} ms, best {:.2} ms ({covered} pixels covered)",
                median.as_secs_f64() * 1e3,
                best.as_secs_f64() * 1e3
            );
        }
    }
}
