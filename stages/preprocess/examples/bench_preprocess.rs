//! Per-part timing of the preprocess stage on `examples/basketball1.png`.
//! Run (release, from the repository root): `taskset -c 0,1 cargo run --release -p troupe-preprocess
//! --example bench_preprocess [-- RUNS [THREADS [second_pass|no_pose_prior|silhouette|least_squares|- [WIDTHxHEIGHT]]]]`; WIDTHxHEIGHT scales the
//! image to that size first (e.g. `1920x1088`, the full-HD frame), stretching it. Prints the median over the runs (after one warm-up) of every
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
    let mut img = image::open(root.join("examples/basketball1.png"))?.to_rgb8();
    if let Some((w, h)) = std::env::args().nth(4).and_then(|a| {
        a.split_once('x')
            .map(|(w, h)| (w.parse::<u32>(), h.parse::<u32>()))
    }) {
        img = image::imageops::resize(&img, w?, h?, image::imageops::FilterType::Triangle);
    }
    let (w, h) = (img.width() as usize, img.height() as usize);
    let camera = PinholeCamera::from_fov(w as u32, h as u32, 60.0);
    let threads: usize = std::env::args()
        .nth(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(PreprocessConfig::default().threads);
    // a third argument `second_pass` turns MoveNet's second pass (at 512) on, `no_pose_prior`
    // leaves the fits' pose prior out (the baseline of that term), `silhouette` turns the silhouette
    // terms on (weight 1, girth phenotypes free), `least_squares` leaves the keypoints' robust cost
    // out, `find_hidden` searches for people hidden behind others
    let third = std::env::args().nth(3).unwrap_or_default();
    let second_pass = third == "second_pass";
    let find_hidden = third == "find_hidden";
    let defaults = PreprocessConfig::default();
    let (ik_pose_prior_weight, fit_pose_prior_weight) = if third == "no_pose_prior" {
        (0.0, 0.0)
    } else {
        (
            defaults.ik_pose_prior_weight,
            defaults.fit_pose_prior_weight,
        )
    };
    let (silhouette_weight, silhouette_shape_prior) = if third == "silhouette" {
        (1.0, 1.0)
    } else {
        (defaults.silhouette_weight, defaults.silhouette_shape_prior)
    };
    let keypoint_robust_sigma = if third == "least_squares" {
        0.0
    } else {
        defaults.keypoint_robust_sigma
    };
    let config = PreprocessConfig {
        keypoint_robust_sigma,
        threads,
        second_pass,
        ik_pose_prior_weight,
        fit_pose_prior_weight,
        silhouette_weight,
        silhouette_shape_prior,
        find_hidden,
        ..defaults
    };
    let mut pre = Preprocessor::load(config, &root)?;
    println!(
        "ONNX Runtime threads per session: {threads}; MoveNet second pass: {second_pass}; pose prior weights (inverse kinematics, 2D fit): {ik_pose_prior_weight}, {fit_pose_prior_weight}; silhouette weight {silhouette_weight}; keypoint robust sigma {keypoint_robust_sigma}; hidden-person search: {find_hidden}"
    );
    let warm = pre.process(img.as_raw(), w, h, camera)?;
    println!(
        "basketball1.png {w}x{h}: {} people, {} runs after one warm-up",
        warm.persons.len(),
        runs
    );
    let mut all: Vec<Timings> = Vec::new();
    let before = troupe_preprocess::fit::EVALUATIONS.load(std::sync::atomic::Ordering::Relaxed);
    for _ in 0..runs {
        all.push(pre.process(img.as_raw(), w, h, camera)?.timings);
    }
    let evaluations =
        troupe_preprocess::fit::EVALUATIONS.load(std::sync::atomic::Ordering::Relaxed) - before;
    let col = |f: fn(&Timings) -> f64| median(all.iter().map(f).collect());
    println!("median ms per frame:");
    println!("  MoveNet               {:7.1}", col(|t| t.movenet_ms));
    println!("  BlazePose (all)       {:7.1}", col(|t| t.blazepose_ms));
    println!(
        "  BlazePose per person  {:7.1}",
        col(|t| t.blazepose_per_person_ms)
    );
    println!("  masks (selfie+merge)  {:7.1}", col(|t| t.masks_ms));
    println!("  hidden-person search  {:7.1}", col(|t| t.hidden_ms));
    println!("  fitting (IK+2D+scene) {:7.1}", col(|t| t.fitting_ms));
    println!("  rendering (pose+part) {:7.1}", col(|t| t.rendering_ms));
    println!("  heatmaps + crops      {:7.1}", col(|t| t.heatmaps_ms));
    println!("  total                 {:7.1}", col(|t| t.total_ms));
    // the fit's parts on the warm-up frame's people
    let fitter = troupe_preprocess::fit::Fitter::new(&pre.fit_body)?;
    let options = troupe_preprocess::fit::FitOptions::default();
    let observations: Vec<_> = warm
        .persons
        .iter()
        .map(|p| troupe_preprocess::fit::PersonObservation {
            keypoints_2d: p.keypoints_2d,
            landmarks_3d: p.landmarks_3d,
            landmarks_2d: std::array::from_fn(|i| {
                let l = p.landmarks[i];
                [l.x, l.y, p.landmarks_3d[i][3]]
            }),
            box_height: p.bbox.height(),
        })
        .collect();
    let (mut ik, mut full) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = std::time::Instant::now();
        for o in &observations {
            std::hint::black_box(fitter.inverse_kinematics(&pre.fit_body, o, &options)?);
        }
        ik.push(t.elapsed().as_secs_f64() * 1e3);
        let t = std::time::Instant::now();
        for o in &observations {
            std::hint::black_box(fitter.fit(&pre.fit_body, &camera, o, &options)?);
        }
        full.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "  (fitting alone, all people: IK {:.1} ms, IK + camera + 2D fit {:.1} ms)",
        median(ik),
        median(full)
    );
    // the cost of one evaluation of the fit's residuals: posed keypoints and their Jacobian
    let params = pre.fit_body.neutral_params();
    let t = std::time::Instant::now();
    for _ in 0..100 {
        std::hint::black_box(pre.fit_body.keypoint_jacobian(&params)?);
    }
    println!(
        "  (fit: {:.0} residual evaluations per frame)",
        evaluations as f64 / runs as f64
    );
    println!(
        "  (one keypoint Jacobian of the fit body: {:.3} ms)",
        t.elapsed().as_secs_f64() * 10.0
    );
    Ok(())
}
