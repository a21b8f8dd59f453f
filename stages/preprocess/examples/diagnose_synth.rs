//! Where preprocess's placement error comes from, on `troupe synth` scenes: per matched person, the
//! depth and stature ratios (predicted / true), and how MoveNet's keypoints sit against the truth
//! body's projected COCO keypoints (vertical span from the shoulders to the ankles, and each
//! keypoint's mean offset in units of the box height).
//!
//! Run (release, from the repository root):
//! `target/release/examples/diagnose_synth DATASET_DIR [KEY=VALUE ...]`, where the pairs set
//! [`PreprocessConfig`] keys given as JSON values (e.g. `movenet_size=512`).

// run by hand on known data: a panic with its message is the report, a NaN shows in the output
#![allow(clippy::unwrap_used, clippy::disallowed_methods)]

use std::path::{Path, PathBuf};

use troupe_body::BodyModel;
use troupe_preprocess::{PreprocessConfig, Preprocessor};
use troupe_synth::truth::SceneTruth;

fn project(cam: &troupe_schemas::PinholeCamera, p: [f64; 3]) -> [f64; 2] {
    let z = p[2].max(0.05);
    [
        cam.fx as f64 * p[0] / z + cam.cx as f64,
        cam.fy as f64 * p[1] / z + cam.cy as f64,
    ]
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dataset = PathBuf::from(
        args.next()
            .ok_or("usage: diagnose_synth DATASET [KEY=VALUE ...]")?,
    );
    let mut config = serde_json::to_value(PreprocessConfig::default())?;
    for kv in args {
        let (k, v) = kv.split_once('=').ok_or("settings are KEY=VALUE")?;
        config[k] = serde_json::from_str(v)?;
    }
    let config: PreprocessConfig = serde_json::from_value(config)?;
    let root = Path::new(".");
    let model = BodyModel::load(root.join("models/body/anny_notoes.safetensors"))?;
    let fit_model = BodyModel::load(root.join(&config.fit_body))?;
    let mut pre = Preprocessor::load(config, root)?;
    let fitter = troupe_preprocess::fit::Fitter::new(&fit_model)?;
    let mut rest_ratio = Vec::new();
    let mut ik_ratio = Vec::new();
    let mut root_err = Vec::new();
    let (mut torso_lm, mut torso_level, mut torso_fit) = (Vec::new(), Vec::new(), Vec::new());
    let mut level_err = Vec::new();
    let (mut up_err, mut reproj) = (Vec::new(), Vec::new());
    let mut along = vec![Vec::new(); 17];
    let (mut torso_ratio, mut leg_ratio) = (Vec::new(), Vec::new());
    let (mut span3d_ratio, mut tilt_deg, mut model_kp_ratio) = (Vec::new(), Vec::new(), Vec::new());
    // root-relative COCO joint errors of the final fit and of the inverse kinematics, per axis of
    // the camera (x, y in the image plane, z depth), cm, each scaled to the true stature
    let (mut joint_fit, mut joint_ik) = (vec![Vec::new(); 3], vec![Vec::new(); 3]);
    let mut joint_rot = vec![Vec::new(); 3];
    let mut joint_z = vec![Vec::new(); 17];
    let mut pair_err = Vec::new();
    let dirs = troupe_synth::truth::scene_dirs(&dataset)?;
    let (mut depth_ratio, mut height_ratio, mut span_ratio, mut fit_span_ratio) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut offsets = vec![[Vec::new(), Vec::new()]; 17];
    let (mut found, mut total) = (0, 0);
    for dir in &dirs {
        let truth = SceneTruth::load(dir)?;
        let img = image::open(dir.join("rgb.png"))?.to_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let cam = truth.camera;
        let result = pre.process(img.as_raw(), w, h, cam)?;
        total += truth.people.len();
        let truths: Vec<(Vec<[f64; 3]>, f64)> = truth
            .people
            .iter()
            .map(|p| {
                Ok((
                    model.keypoints(&p.params_camera)?,
                    model.standing_height(&p.params_camera.shape)?,
                ))
            })
            .collect::<Result<_, troupe_body::ParamsError>>()?;
        let mut line = format!("{}:", dir.file_name().unwrap_or_default().to_string_lossy());
        let instance = image::open(dir.join("instance.png"))?.to_luma8();
        let mut visible = vec![0usize; truth.people.len()];
        for v in instance.pixels() {
            if v[0] > 0 && (v[0] as usize) <= visible.len() {
                visible[v[0] as usize - 1] += 1;
            }
        }
        let mut matched_truth = vec![false; truth.people.len()];
        // (predicted, true) root of every matched person, for the pairwise distances
        let mut roots: Vec<([f64; 3], [f64; 3])> = Vec::new();
        for p in &result.persons {
            // the truth person whose projected keypoints are nearest to the detected ones
            let mut best = (f64::INFINITY, 0);
            for (t, (kp, _)) in truths.iter().enumerate() {
                let mut d = Vec::new();
                for (seen, &truth) in p.keypoints_2d.iter().zip(kp.iter()) {
                    if seen[2] >= 0.3 {
                        let q = project(&cam, truth);
                        d.push(
                            ((q[0] - seen[0] as f64).powi(2) + (q[1] - seen[1] as f64).powi(2))
                                .sqrt(),
                        );
                    }
                }
                let m = median(d);
                if m < best.0 {
                    best = (m, t);
                }
            }
            let bh = p.bbox.height() as f64;
            if best.0 > 0.2 * bh {
                line += &format!(" [unmatched person {}]", p.person_id);
                continue;
            }
            found += 1;
            if matched_truth[best.1] {
                line += &format!(" [p{} duplicates t{}]", p.person_id, best.1);
            }
            matched_truth[best.1] = true;
            roots.push((p.fit.root, truth.people[best.1].params_camera.translation));
            let (kp, true_h) = &truths[best.1];
            let tp = &truth.people[best.1].params_camera;
            let dr = p.fit.root[2] / tp.translation[2];
            let hr = p.fit.height_m / true_h;
            depth_ratio.push(dr);
            root_err.push(
                (nalgebra::Vector3::from(p.fit.root) - nalgebra::Vector3::from(tp.translation))
                    .norm()
                    * 100.0,
            );
            height_ratio.push(hr);
            // 3D shoulder-mid to ankle-mid length of the fitted and the true body, per metre of stature
            let len = |kp: &[[f64; 3]]| {
                let m = |a: usize, b: usize| {
                    nalgebra::Vector3::from(kp[a]) * 0.5 + nalgebra::Vector3::from(kp[b]) * 0.5
                };
                (m(5, 6) - m(15, 16)).norm()
            };
            let fit_kp = fit_model.keypoints(&p.fit.params)?;
            let seg = |kp: &[[f64; 3]], a: usize, b: usize, c: usize, d: usize| {
                let m = |a: usize, b: usize| {
                    nalgebra::Vector3::from(kp[a]) * 0.5 + nalgebra::Vector3::from(kp[b]) * 0.5
                };
                (m(a, b) - m(c, d)).norm()
            };
            torso_ratio.push(
                (seg(&fit_kp, 5, 6, 11, 12) / p.fit.height_m) / (seg(kp, 5, 6, 11, 12) / true_h),
            );
            leg_ratio.push(
                (seg(&fit_kp, 11, 12, 15, 16) / p.fit.height_m)
                    / (seg(kp, 11, 12, 15, 16) / true_h),
            );
            {
                let l = &p.landmarks_3d;
                let v = |i: usize| {
                    nalgebra::Vector3::new(l[i][0] as f64, l[i][1] as f64, l[i][2] as f64)
                };
                let lm_up = (v(11) + v(12) - v(23) - v(24)).normalize();
                let t = |i: usize| nalgebra::Vector3::from(kp[i]);
                let true_up = (t(5) + t(6) - t(11) - t(12)).normalize();
                let fit_t = |i: usize| nalgebra::Vector3::from(fit_kp[i]);
                let fit_up = (fit_t(5) + fit_t(6) - fit_t(11) - fit_t(12)).normalize();
                torso_lm.push(lm_up.angle(&true_up).to_degrees());
                torso_level.push(
                    nalgebra::Vector3::new(0.0, -1.0, 0.0)
                        .angle(&true_up)
                        .to_degrees(),
                );
                torso_fit.push(fit_up.angle(&true_up).to_degrees());
            }
            let ik_kp = fit_model.keypoints(&p.fit.ik_params)?;
            {
                let t_root = nalgebra::Vector3::from(tp.translation);
                let f_root = nalgebra::Vector3::from(p.fit.root);
                let ik_root = nalgebra::Vector3::from(fitter.root(&p.fit.ik_params));
                let k = true_h / p.fit.height_m;
                let mut turned = p.fit.params.clone();
                turned.global_rotation = tp.global_rotation;
                let turned_kp = fit_model.keypoints(&turned)?;
                let turned_root = nalgebra::Vector3::from(fitter.root(&turned));
                for j in 0..17 {
                    let t = nalgebra::Vector3::from(kp[j]) - t_root;
                    let f = (nalgebra::Vector3::from(fit_kp[j]) - f_root) * k;
                    let i = (nalgebra::Vector3::from(ik_kp[j]) - ik_root) * k;
                    let r = (nalgebra::Vector3::from(turned_kp[j]) - turned_root) * k;
                    for d in 0..3 {
                        joint_rot[d].push((r[d] - t[d]).abs() * 100.0);
                        if d == 2 {
                            joint_z[j].push((f[d] - t[d]) * 100.0);
                        }
                        joint_fit[d].push((f[d] - t[d]).abs() * 100.0);
                        joint_ik[d].push((i[d] - t[d]).abs() * 100.0);
                    }
                }
            }
            ik_ratio.push((len(&ik_kp) / p.fit.height_m) / (len(kp) / true_h));
            span3d_ratio.push((len(&fit_kp) / p.fit.height_m) / (len(kp) / true_h));
            // the same true body through the fitting model: its keypoints' length against the mesh model's
            let rest = |shape: &[f64]| -> Result<f64, troupe_body::ParamsError> {
                let mut q = fit_model.neutral_params();
                q.shape = shape.to_vec();
                Ok(len(&fit_model.keypoints(&q)?) / fit_model.standing_height(shape)?)
            };
            rest_ratio.push(rest(&p.fit.params.shape)? / rest(&tp.shape)?);
            model_kp_ratio.push(len(&fit_model.keypoints(tp)?) / len(kp));
            let up = |r: [f64; 3]| {
                nalgebra::Rotation3::new(nalgebra::Vector3::from(r)) * nalgebra::Vector3::z()
            };
            tilt_deg.push(
                up(p.fit.params.global_rotation)
                    .angle(&up(tp.global_rotation))
                    .to_degrees(),
            );
            let proj: Vec<[f64; 2]> = kp.iter().map(|&x| project(&cam, x)).collect();
            for k in 0..17 {
                if p.keypoints_2d[k][2] >= 0.3 {
                    offsets[k][0].push((p.keypoints_2d[k][0] as f64 - proj[k][0]) / bh);
                    offsets[k][1].push((p.keypoints_2d[k][1] as f64 - proj[k][1]) / bh);
                }
            }
            // offsets along the truth's image torso axis (shoulder-mid to hip-mid), in torso lengths
            {
                let mid = |a: usize, b: usize| {
                    [
                        0.5 * (proj[a][0] + proj[b][0]),
                        0.5 * (proj[a][1] + proj[b][1]),
                    ]
                };
                let (s, h) = (mid(5, 6), mid(11, 12));
                let axis = [h[0] - s[0], h[1] - s[1]];
                let l = axis[0].hypot(axis[1]);
                if l > 10.0 {
                    for k in 0..17 {
                        if p.keypoints_2d[k][2] >= 0.3 {
                            let d = [
                                p.keypoints_2d[k][0] as f64 - proj[k][0],
                                p.keypoints_2d[k][1] as f64 - proj[k][1],
                            ];
                            along[k].push((d[0] * axis[0] + d[1] * axis[1]) / (l * l));
                        }
                    }
                }
            }
            // shoulders to ankles, vertical, where all four are confident
            if [5, 6, 15, 16].iter().all(|&k| p.keypoints_2d[k][2] >= 0.3) {
                let det = 0.5 * (p.keypoints_2d[15][1] + p.keypoints_2d[16][1]) as f64
                    - 0.5 * (p.keypoints_2d[5][1] + p.keypoints_2d[6][1]) as f64;
                let tru = 0.5 * (proj[15][1] + proj[16][1]) - 0.5 * (proj[5][1] + proj[6][1]);
                let fit = 0.5 * (p.fit.projected[15][1] + p.fit.projected[16][1])
                    - 0.5 * (p.fit.projected[5][1] + p.fit.projected[6][1]);
                if tru.abs() > 10.0 {
                    span_ratio.push(det / tru);
                    fit_span_ratio.push(fit / tru);
                }
            }
            line += &format!(
                " p{}->t{} depth {:.3} height {:.3} (true z {:.2} m, h {:.2} m)",
                p.person_id, best.1, dr, hr, tp.translation[2], true_h
            );
        }
        for a in 0..roots.len() {
            for b in a + 1..roots.len() {
                let d = |p: [f64; 3], q: [f64; 3]| {
                    (nalgebra::Vector3::from(p) - nalgebra::Vector3::from(q)).norm()
                };
                let (pd, td) = (d(roots[a].0, roots[b].0), d(roots[a].1, roots[b].1));
                let dz = (roots[a].0[2] - roots[b].0[2], roots[a].1[2] - roots[b].1[2]);
                line += &format!(
                    " | pair {a}-{b}: distance {pd:.2} m (true {td:.2}), depth difference {:+.2} m (true {:+.2})",
                    dz.0, dz.1
                );
                pair_err.push((pd - td).abs() / td * 100.0);
            }
        }
        for (t, m) in matched_truth.iter().enumerate() {
            if !m {
                line += &format!(" [MISSED t{t}: {} px visible of {}]", visible[t], w * h);
            }
        }
        if let Some(sc) = &result.scene {
            let up_true = truth.camera_from_world.rotation * nalgebra::Vector3::z();
            up_err.push(sc.up.angle(&up_true).to_degrees());
            level_err.push(
                nalgebra::Vector3::new(0.0, -1.0, 0.0)
                    .angle(&up_true)
                    .to_degrees(),
            );
            line += &format!(
                " | scene up error {:.1} deg, pitch {:.1}",
                up_err.last().unwrap_or(&0.0),
                sc.pitch.to_degrees()
            );
        }
        for p in &result.persons {
            if p.fit.median_error_px.is_finite() {
                reproj.push(p.fit.median_error_px / p.bbox.height() as f64 * 100.0);
            }
        }
        println!("{line}");
    }
    println!(
        "found {found} of {total}; root error mean {:.1} cm median {:.1} cm",
        mean(&root_err),
        median(root_err.clone())
    );
    println!(
        "pairwise root distance error: median {:.1} % over {} pairs",
        median(pair_err.clone()),
        pair_err.len()
    );
    println!(
        "depth ratio mean {:.3} median {:.3}; height ratio mean {:.3} median {:.3}",
        mean(&depth_ratio),
        median(depth_ratio.clone()),
        mean(&height_ratio),
        median(height_ratio.clone())
    );
    println!(
        "shoulder-ankle vertical span, MoveNet / truth: mean {:.3} median {:.3} (n {}); fit / truth: mean {:.3}",
        mean(&span_ratio),
        median(span_ratio.clone()),
        span_ratio.len(),
        mean(&fit_span_ratio)
    );
    println!(
        "3D shoulder-ankle length per stature, fit / truth: mean {:.3}; truth through the fit model / mesh model: {:.3}; \
         body up-axis angle fit vs truth: mean {:.1} deg",
        mean(&span3d_ratio),
        mean(&model_kp_ratio),
        mean(&tilt_deg)
    );
    println!(
        "per stature, fit / truth: shoulders-hips {:.3}, hips-ankles {:.3}",
        mean(&torso_ratio),
        mean(&leg_ratio)
    );
    println!("torso direction error: BlazePose world landmarks {:.1} deg, camera -y {:.1} deg, fit {:.1} deg", mean(&torso_lm), mean(&torso_level), mean(&torso_fit));
    println!(
        "a level camera's up error: mean {:.1} deg",
        mean(&level_err)
    );
    println!("scene up error mean {:.1} deg median {:.1}; median keypoint reprojection, % of the box height: mean {:.2}", mean(&up_err), median(up_err.clone()), mean(&reproj));
    println!(
        "root-relative joint error at the true stature, mean |x|, |y|, |z| cm: fit {:.1} {:.1} {:.1}; inverse kinematics {:.1} {:.1} {:.1}; fit with the true global rotation {:.1} {:.1} {:.1}",
        mean(&joint_fit[0]), mean(&joint_fit[1]), mean(&joint_fit[2]),
        mean(&joint_ik[0]), mean(&joint_ik[1]), mean(&joint_ik[2]),
        mean(&joint_rot[0]), mean(&joint_rot[1]), mean(&joint_rot[2])
    );
    println!(
        "inverse kinematics alone, fit / truth: {:.3}",
        mean(&ik_ratio)
    );
    println!(
        "the same in the neutral pose (shape only), fit / truth: {:.3}",
        mean(&rest_ratio)
    );
    const NAMES: [&str; 17] = [
        "nose",
        "l_eye",
        "r_eye",
        "l_ear",
        "r_ear",
        "l_shoulder",
        "r_shoulder",
        "l_elbow",
        "r_elbow",
        "l_wrist",
        "r_wrist",
        "l_hip",
        "r_hip",
        "l_knee",
        "r_knee",
        "l_ankle",
        "r_ankle",
    ];
    println!("fit - truth root-relative depth per keypoint, cm (mean, mean |.|):");
    for k in 0..17 {
        let a: Vec<f64> = joint_z[k].iter().map(|v| v.abs()).collect();
        println!(
            "  {:11} {:+.1} {:.1}",
            NAMES[k],
            mean(&joint_z[k]),
            mean(&a)
        );
    }
    println!("MoveNet - truth keypoint, mean offset in box heights (x, y), along the torso axis in torso lengths (mean, median), n:");
    for k in 0..17 {
        println!(
            "  {:11} {:+.4} {:+.4}  {:+.4} {:+.4} {}",
            NAMES[k],
            mean(&offsets[k][0]),
            mean(&offsets[k][1]),
            mean(&along[k]),
            median(along[k].clone()),
            offsets[k][0].len()
        );
    }
    Ok(())
}
