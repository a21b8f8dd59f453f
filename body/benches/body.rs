//! Timings of posing and Jacobians on one core. Run with
//! `cargo bench -p troupe-body --bench body` (release profile).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use troupe_body::BodyModel;

fn time<T>(label: &str, iterations: usize, mut f: impl FnMut() -> T) {
    for _ in 0..iterations.div_ceil(10) {
        black_box(f());
    }
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    for _ in 0..iterations {
        let start = Instant::now();
        black_box(f());
        let t = start.elapsed().as_secs_f64();
        best = best.min(t);
        total += t;
    }
    println!(
        "{label:<58} mean {:>9.3} ms   best {:>9.3} ms   ({iterations} runs)",
        total / iterations as f64 * 1e3,
        best * 1e3
    );
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    for topology in ["notoes", "notoes_collapse10pc"] {
        let path = root.join(format!("models/body/anny_{topology}.safetensors"));
        let start = Instant::now();
        let model = match BodyModel::load(&path) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        };
        println!(
            "{topology}: {} vertices, {} parameters; load {:.1} ms",
            model.vertex_count(),
            model.parameter_count(),
            start.elapsed().as_secs_f64() * 1e3
        );
        let mut params = model.neutral_params();
        params.shape = vec![0.3, 0.6, 0.45, 0.7, 0.2, 0.55];
        for (i, r) in params.body_pose.iter_mut().enumerate() {
            *r = [0.1 * (i % 3) as f64, -0.05 * (i % 4) as f64, 0.07];
        }
        params.global_rotation = [0.2, -0.4, 1.0];
        params.translation = [0.1, 0.2, 3.0];
        let rest = model.rest(&params.shape).expect("valid shape");
        let n = if topology == "notoes" { 200 } else { 1000 };
        time(
            "pose, shape given as a RestBody (vertices, joints, keypoints)",
            n,
            || model.pose_rest(&rest, &params).expect("valid"),
        );
        time("pose including the shape evaluation", n, || {
            model.pose(&params).expect("valid")
        });
        time("rest shape only (BodyModel::rest)", n, || {
            model.rest(&params.shape).expect("valid")
        });
        time("keypoints only", n * 5, || {
            model.keypoints(&params).expect("valid")
        });
        time(
            "keypoints + Jacobian (24 bones x 3 + 6 shape + 3 translation)",
            n * 5,
            || model.keypoint_jacobian(&params).expect("valid"),
        );
        let subset: Vec<u32> = (0..model.vertex_count() as u32).step_by(10).collect();
        time(
            &format!("vertex Jacobian, {} chosen vertices", subset.len()),
            n / 4,
            || {
                model
                    .vertex_jacobian(&params, Some(&subset))
                    .expect("valid")
            },
        );
        time("vertex Jacobian, all vertices", n / 10, || {
            model.vertex_jacobian(&params, None).expect("valid")
        });
    }
}
