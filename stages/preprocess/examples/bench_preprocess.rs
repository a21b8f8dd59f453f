//! Per-part timing of the preprocess stage on `examples/basketball1.png`.
//! Run (release, from the repository root): `taskset -c 0,1 cargo run --release -p troupe-preprocess
//! --example bench_preprocess [-- RUNS]`. Prints the median over the runs (after one warm-up) of every
//! part and of the total, in milliseconds.

use std::path::Path;

use troupe_preprocess::{PreprocessConfig, Preprocessor, Timings};
use troupe_schemas::PinholeCamera;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(10);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let img = image::open(root.join("examples/basketball1.png"))?.to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let camera = PinholeCamera::from_fov(w as u32, h as u32, 60.0);
    let mut pre = Preprocessor::load(PreprocessConfig::default(), &root)?;
    let warm = pre.process(img.as_raw(), w, h, camera)?;
    println!(
        "basketball1.png {w}x{h}: {} people, {} runs after one warm-up",
        warm.persons.len(),
        runs
    );
    let mut all: Vec<Timings> = Vec::new();
    for _ in 0..runs {
        all.push(pre.process(img.as_raw(), w, h, camera)?.timings);
    }
    let col = |f: fn(&Timings) -> f64| median(all.iter().map(f).collect());
    println!("median ms per frame:");
    println!("  MoveNet               {:7.1}", col(|t| t.movenet_ms));
    println!("  BlazePose (all)       {:7.1}", col(|t| t.blazepose_ms));
    println!(
        "  BlazePose per person  {:7.1}",
        col(|t| t.blazepose_per_person_ms)
    );
    println!("  masks (selfie+merge)  {:7.1}", col(|t| t.masks_ms));
    println!("  fitting (IK+cam+2D)   {:7.1}", col(|t| t.fitting_ms));
    println!("  rendering (pose+part) {:7.1}", col(|t| t.rendering_ms));
    println!("  heatmaps + crops      {:7.1}", col(|t| t.heatmaps_ms));
    println!("  total                 {:7.1}", col(|t| t.total_ms));
    Ok(())
}
