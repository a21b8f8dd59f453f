//! The shipped pose prior (`models/prior/pose_gmm.safetensors`): loading, bones, energy and its
//! derivatives, residual form, plausible against implausible poses, bad files.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use std::collections::HashMap;
use std::path::Path;

use common::{model, repo_path, TOPOLOGIES};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use troupe_body::prior::{LoadError, PosePrior};

fn prior() -> PosePrior {
    PosePrior::load(repo_path("models/prior/pose_gmm.safetensors")).expect("shipped prior loads")
}

/// Held-out poses (the CMU expmap `test` split, retargeted by `body/examples/retarget_cmu.rs`;
/// not used in the fit), rounded to 4 decimals: walking, running, basketball.
const HELD_OUT: &[(&str, [f64; 69])] = &[
    (
        "walking_1 frame 180",
        [
            0.0133, 0.0076, -0.0124, 0.0767, 0.0060, -0.0116, 0.1412, 0.0052, -0.0118, 0.2112,
            0.0051, -0.0118, -0.5564, -0.0037, -0.0106, 0.0421, -0.0075, 0.0068, 0.5418, -0.0240,
            0.0000, 0.1437, 0.2985, 0.2700, 0.0612, -0.4385, -0.2201, 0.1182, 0.0635, -0.0345,
            0.0698, -0.1332, -0.1078, 0.2346, 0.0009, 0.2104, 0.2248, -0.0001, -0.2024, -0.1050,
            -0.4272, 0.5516, -0.3475, 0.0564, 0.2068, 0.0981, 0.1572, -0.0186, -0.1042, -0.1419,
            -0.0596, 0.3618, 0.0002, -0.0000, 1.1558, 0.0001, -0.0006, -0.2904, 0.0043, -0.0808,
            0.0432, 0.0396, -0.1336, 0.1799, 0.1682, 0.0868, 0.0720, -0.1168, -0.1087,
        ],
    ),
    (
        "running_1 frame 80",
        [
            0.0653, -0.0212, -0.0189, 0.1047, -0.0363, -0.0117, 0.1457, -0.0510, -0.0145, 0.1903,
            -0.0662, -0.0149, -0.7062, 0.1018, -0.0372, -0.1022, -0.0859, -0.0113, 0.5184, -0.0523,
            -0.0000, 0.3236, 0.2076, 0.2110, 0.2655, -0.6542, -0.0208, 0.3019, 0.0750, 0.1191,
            0.2856, -0.1115, 0.0230, -0.7804, 0.0000, -0.7024, -1.0632, -0.0000, 0.9573, 0.0530,
            -0.1894, 0.3280, -0.4066, 0.0525, 0.2622, -0.4858, 0.0049, 0.1088, 0.4252, -0.2222,
            -0.0464, 1.2421, 0.0003, 0.0005, 0.2217, -0.0004, -0.0000, -0.1355, 0.0111, -0.0662,
            0.0613, -0.0122, 0.0239, 0.3295, 0.2975, 0.2036, 0.2598, -0.0475, 0.0771,
        ],
    ),
    (
        "basketball_1 frame 288",
        [
            0.1273, 0.0293, -0.0309, 0.1977, -0.0113, -0.0114, 0.2762, -0.0514, -0.0191, 0.3588,
            -0.0930, -0.0201, -0.5464, -0.2070, -0.0050, -0.2688, 0.1696, 0.0435, 0.4330, 0.0534,
            0.0000, 0.1823, 0.4260, 0.1867, -0.0609, -0.3409, -0.2849, 0.2183, 0.1119, 0.1951,
            -0.0380, 0.1993, -0.3727, 0.0012, -0.0001, 0.0011, -0.8607, 0.0002, 0.7734, 0.5028,
            -0.2323, 0.7694, 0.0052, 0.1819, -0.2767, 0.2344, 0.3965, 0.1552, -0.3525, -0.0266,
            -0.1061, 0.5820, 0.0016, -0.0000, 0.5689, -0.0004, -0.0003, -0.0847, 0.0877, -0.2935,
            0.0929, 0.0041, -0.0344, 0.1804, 0.1122, 0.1318, -0.0862, -0.0154, -0.3291,
        ],
    ),
];

fn index(prior: &PosePrior, bone: &str) -> usize {
    3 * prior
        .bone_names()
        .iter()
        .position(|b| b == bone)
        .expect("bone in the prior")
}

/// A deterministic pseudo-random sequence in [-1, 1).
fn noise(seed: u64, n: usize) -> Vec<f64> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

#[test]
fn loads_with_the_body_models_bones() {
    let p = prior();
    assert_eq!(p.dim(), 69);
    assert_eq!(p.bone_names().len(), 23);
    assert_eq!(p.components(), 8);
    assert!((p.weights().iter().sum::<f64>() - 1.0).abs() < 1e-5);
    for t in TOPOLOGIES {
        let m = model(t);
        p.check_bones(&m).expect("prior bones match the body model");
        let names: Vec<&str> = m
            .body_bones()
            .iter()
            .map(|&b| m.bone_names()[b].as_str())
            .collect();
        assert_eq!(p.bone_names(), names.as_slice());
    }
    for key in ["fitted_on", "command", "acknowledgement", "terms", "report"] {
        assert!(
            p.metadata(key).is_some_and(|v| !v.is_empty()),
            "metadata {key}"
        );
    }
    assert!(p
        .metadata("acknowledgement")
        .unwrap()
        .contains("mocap.cs.cmu.edu"));
}

#[test]
fn gradient_matches_central_differences() {
    let p = prior();
    let mut poses: Vec<Vec<f64>> = HELD_OUT.iter().map(|(_, x)| x.to_vec()).collect();
    poses.push(vec![0.0; p.dim()]);
    poses.push(noise(7, p.dim()).iter().map(|v| 0.5 * v).collect());
    for x in &poses {
        let (e, g) = p.energy(x);
        assert!(e.is_finite() && e >= 0.0);
        let k = p.best_component(x).unwrap();
        let h = 1e-6;
        for j in 0..p.dim() {
            let mut a = x.clone();
            let mut b = x.clone();
            a[j] += h;
            b[j] -= h;
            // Stay on the same component (the energy is a minimum of smooth pieces).
            assert_eq!(p.best_component(&a).unwrap(), k);
            assert_eq!(p.best_component(&b).unwrap(), k);
            let fd = (p.energy(&a).0 - p.energy(&b).0) / (2.0 * h);
            let tol = 1e-5 * (1.0 + g[j].abs());
            assert!(
                (fd - g[j]).abs() < tol,
                "d/dx{j}: analytic {} numeric {fd}",
                g[j]
            );
        }
    }
}

#[test]
fn residual_form_matches_the_energy() {
    let p = prior();
    let d = p.dim();
    for (name, x) in HELD_OUT {
        let (e, g) = p.energy(x);
        let (r, jac) = p.residuals(x);
        assert_eq!(r.len(), d);
        assert_eq!(jac.len(), d * d);
        let k = p.best_component(x).unwrap();
        let half: f64 = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
        assert!(
            (half + p.offset(k).unwrap() - e).abs() < 1e-9 * (1.0 + e),
            "{name}"
        );
        // J^T r is the gradient of 0.5 |r|^2, i.e. of the energy.
        for j in 0..d {
            let jtr: f64 = (0..d).map(|i| jac[i * d + j] * r[i]).sum();
            assert!(
                (jtr - g[j]).abs() < 1e-9 * (1.0 + g[j].abs()),
                "{name} column {j}"
            );
        }
        // The Jacobian against finite differences of r.
        let h = 1e-6;
        for j in (0..d).step_by(5) {
            let mut a = x.to_vec();
            a[j] += h;
            let (ra, _) = p.residuals(&a);
            for i in 0..d {
                let fd = (ra[i] - r[i]) / h;
                assert!(
                    (fd - jac[i * d + j]).abs() < 1e-4 * (1.0 + fd.abs()),
                    "{name} dr{i}/dx{j}"
                );
            }
        }
    }
}

#[test]
fn mocap_poses_score_better_than_implausible_ones() {
    let p = prior();
    let knee = index(&p, "lowerleg01.L");
    let elbow = index(&p, "lowerarm01.R");
    let head = index(&p, "head");
    // The right elbow's flexion axis at the reference pose (tools/fit_pose_prior.py, docs/prior.md).
    let elbow_axis = [-0.743, 0.0, 0.669];
    let rest = p.energy(&vec![0.0; p.dim()]).0;
    let mut worst_held: f64 = 0.0;
    for (name, x) in HELD_OUT {
        let e = p.energy(x).0;
        worst_held = worst_held.max(e);
        // The same pose with the left knee bent 90 degrees backwards (flexion is +X), the right
        // elbow bent 90 degrees backwards, the head turned 150 degrees.
        let mut knee_back = x.to_vec();
        knee_back[knee..knee + 3].copy_from_slice(&[-std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        let mut elbow_back = x.to_vec();
        for k in 0..3 {
            elbow_back[elbow + k] = -std::f64::consts::FRAC_PI_2 * elbow_axis[k];
        }
        let mut head_turned = x.to_vec();
        head_turned[head..head + 3].copy_from_slice(&[0.0, 0.0, 150f64.to_radians()]);
        let (k, el, h) = (
            p.energy(&knee_back).0,
            p.energy(&elbow_back).0,
            p.energy(&head_turned).0,
        );
        eprintln!(
            "{name}: {e:.1}; knee backwards {k:.1}, elbow backwards {el:.1}, head turned {h:.1}"
        );
        assert!(k > e + 20.0, "{name}: knee backwards {k} vs {e}");
        assert!(el > e + 10.0, "{name}: elbow backwards {el} vs {e}");
        assert!(h > e + 100.0, "{name}: head turned {h} vs {e}");
    }
    let mut uniform = Vec::new();
    for seed in 0..20 {
        let x: Vec<f64> = noise(seed, p.dim())
            .iter()
            .map(|v| v * std::f64::consts::FRAC_PI_2)
            .collect();
        uniform.push(p.energy(&x).0);
    }
    let least_uniform = uniform.iter().cloned().fold(f64::INFINITY, f64::min);
    eprintln!(
        "rest pose {rest:.1}; uniform angles in +-90 degrees: lowest of 20 {least_uniform:.1}"
    );
    assert!(
        least_uniform > 10.0 * worst_held,
        "uniform {least_uniform} vs held out {worst_held}"
    );
    assert!(rest < worst_held + 30.0);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let p = prior();
    assert!(p.try_energy(&[0.0; 3]).is_err());
    assert!(p.try_residuals(&vec![f64::NAN; p.dim()]).is_err());
    let (e, g) = p.energy(&[0.0; 5]);
    assert!(e.is_nan() && g.len() == p.dim());
    let msg = p.try_energy(&[0.0; 5]).unwrap_err().to_string();
    assert!(msg.contains("69"), "{msg}");
}

/// The shipped file with some metadata entries replaced, written to a temporary file.
fn modified(
    dir: &Path,
    name: &str,
    change: &[(&str, &str)],
    drop_tensor: Option<&str>,
) -> std::path::PathBuf {
    let bytes = std::fs::read(repo_path("models/prior/pose_gmm.safetensors")).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
    for (k, v) in change {
        meta.insert(k.to_string(), v.to_string());
    }
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut views = Vec::new();
    for (n, v) in st.tensors() {
        if Some(n.as_str()) == drop_tensor {
            continue;
        }
        views.push((
            n,
            TensorView::new(Dtype::F32, v.shape().to_vec(), v.data()).unwrap(),
        ));
    }
    let out = safetensors::serialize(views, Some(meta)).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, out).unwrap();
    path
}

#[test]
fn bad_files_fail_with_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Missing.
    let missing = dir.path().join("nope.safetensors");
    let e = PosePrior::load(&missing).unwrap_err();
    assert!(matches!(e, LoadError::Io { .. }));
    assert!(e.to_string().contains("nope.safetensors"), "{e}");
    // Truncated.
    let bytes = std::fs::read(repo_path("models/prior/pose_gmm.safetensors")).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = PosePrior::load(&cut).unwrap_err();
    assert!(matches!(e, LoadError::Corrupt { .. }), "{e}");
    assert!(
        e.to_string().contains("cut.safetensors") && e.to_string().contains("truncated"),
        "{e}"
    );
    // Another kind of file: the body model.
    let e = PosePrior::load(repo_path(
        "models/body/anny_notoes_collapse10pc.safetensors",
    ))
    .unwrap_err();
    assert!(matches!(e, LoadError::WrongFormat { .. }), "{e}");
    assert!(
        e.to_string().contains("not a Troupe pose prior file"),
        "{e}"
    );
    // Wrong version.
    let v = modified(
        dir.path(),
        "v9.safetensors",
        &[("format_version", "9")],
        None,
    );
    let e = PosePrior::load(&v).unwrap_err();
    assert!(matches!(e, LoadError::WrongVersion { .. }), "{e}");
    assert!(e.to_string().contains("version 9"), "{e}");
    // A missing tensor.
    let t = modified(dir.path(), "nomeans.safetensors", &[], Some("means"));
    let e = PosePrior::load(&t).unwrap_err();
    assert!(e.to_string().contains("\"means\" is missing"), "{e}");
    // Bones of another rig: loads, but check_bones says which bone differs.
    let p = prior();
    let mut bones: Vec<String> = p.bone_names().to_vec();
    bones.swap(0, 1);
    let json = serde_json::to_string(&bones).unwrap();
    let b = modified(dir.path(), "bones.safetensors", &[("bones", &json)], None);
    let other = PosePrior::load(&b).unwrap();
    let e = other
        .check_bones(&model("notoes_collapse10pc"))
        .unwrap_err();
    assert!(matches!(e, LoadError::BoneMismatch { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("bones.safetensors") && msg.contains("bone 0"),
        "{msg}"
    );
    // Bone count that does not match the tensors.
    let json = serde_json::to_string(&bones[..22]).unwrap();
    let b = modified(dir.path(), "short.safetensors", &[("bones", &json)], None);
    let e = PosePrior::load(&b).unwrap_err();
    assert!(e.to_string().contains("shape"), "{e}");
}

#[test]
fn hinges_catch_backwards_knees_and_elbows() {
    use troupe_body::prior::Hinge;
    let p = prior();
    let m = model("notoes_collapse10pc");
    let hinges = Hinge::of_model(&m).unwrap();
    let names: Vec<&str> = hinges.iter().map(|h| h.bone.as_str()).collect();
    assert_eq!(names.len(), 4, "{names:?}");
    for h in &hinges {
        assert_eq!(h.index, index(&p, &h.bone));
        // The reference pose bends knees and elbows a little: straight is a negative flexion.
        assert!(h.straight < 0.0 && h.straight > -1.0, "{h:?}");
        eprintln!("{h:?}");
    }
    // Held-out mocap poses are not hyperextended by more than the retargeting allowed (5 degrees).
    for (name, x) in HELD_OUT {
        for h in &hinges {
            let (r, _) = h.hyperextension(x);
            assert!(r < 0.0873 + 1e-3, "{name} {}: {r}", h.bone);
        }
    }
    // A knee bent 90 degrees backwards: r = 90 degrees + the reference bend, derivative -axis.
    let knee = hinges.iter().find(|h| h.bone == "lowerleg01.L").unwrap();
    let mut x = vec![0.0; p.dim()];
    x[knee.index] = -std::f64::consts::FRAC_PI_2;
    let (r, g) = knee.hyperextension(&x);
    assert!((r - (knee.straight + std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
    assert_eq!(g, [-1.0, 0.0, 0.0]);
    // Flexed forwards: no penalty.
    x[knee.index] = 1.0;
    assert_eq!(knee.hyperextension(&x).0, 0.0);
    // Derivative against a finite difference at a hyperextended elbow.
    let elbow = hinges.iter().find(|h| h.bone == "lowerarm01.R").unwrap();
    let mut x = vec![0.0; p.dim()];
    for k in 0..3 {
        x[elbow.index + k] = -1.2 * elbow.axis[k];
    }
    let (r0, g) = elbow.hyperextension(&x);
    for k in 0..3 {
        let mut y = x.clone();
        y[elbow.index + k] += 1e-7;
        let fd = (elbow.hyperextension(&y).0 - r0) / 1e-7;
        assert!((fd - g[k]).abs() < 1e-6);
    }
    assert_eq!(elbow.hyperextension(&[0.0; 3]).0, 0.0);
}
