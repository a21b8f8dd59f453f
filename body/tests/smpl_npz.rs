//! The SMPL `.npz` loader on a small synthetic file in SMPL's layout (no SMPL data is shipped).

use std::io::Write;

use troupe_body::smpl::SmplModel;
use troupe_body::{LoadError, ParametricBody};

fn npy_f64(shape: &[usize], data: &[f64]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_text}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn npy_i64(shape: &[usize], data: &[i64]) -> Vec<u8> {
    let mut bytes = npy_f64(shape, &[]);
    let pos = bytes.windows(3).position(|w| w == b"<f8").expect("descr");
    bytes[pos..pos + 3].copy_from_slice(b"<i8");
    for v in data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes
}

/// A zip archive as numpy writes it: stored members, or deflated ones (`savez_compressed`).
fn zip(members: &[(&str, Vec<u8>)], deflate: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in members {
        let name = format!("{name}.npy");
        let payload = if deflate {
            let mut e =
                flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::default());
            e.write_all(data).expect("deflate");
            e.finish().expect("deflate")
        } else {
            data.clone()
        };
        let method: u16 = if deflate { 8 } else { 0 };
        let offset = out.len() as u32;
        out.extend_from_slice(&[0x50, 0x4b, 0x03, 0x04, 20, 0, 0, 0]);
        out.extend_from_slice(&method.to_le_bytes());
        out.extend_from_slice(&[0; 8]); // time, date, crc (not checked)
        out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out.extend_from_slice(&(name.len() as u16).to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&payload);
        central.extend_from_slice(&[0x50, 0x4b, 0x01, 0x02, 20, 0, 20, 0, 0, 0]);
        central.extend_from_slice(&method.to_le_bytes());
        central.extend_from_slice(&[0; 8]);
        central.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        central.extend_from_slice(&(data.len() as u32).to_le_bytes());
        central.extend_from_slice(&(name.len() as u16).to_le_bytes());
        central.extend_from_slice(&[0; 12]);
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&[0x50, 0x4b, 0x05, 0x06, 0, 0, 0, 0]);
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&[0, 0]);
    out
}

/// Three joints in a vertical chain (z = 0, 1, 2), nine vertices: three at the joints (the
/// regressor picks them), six beside them; each vertex skinned to the joint at its height,
/// vertex 4 half and half. Shape 0 stretches z, shape 1 stretches x. One pose corrective: vertex
/// 2's x moves by 0.1 (R_1[1][1] - 1).
fn synthetic(deflate: bool) -> Vec<u8> {
    let verts = [
        [1.0, 0.0, 0.0],
        [1.0, 0.0, 1.0],
        [1.0, 0.0, 2.0],
        [0.0, 1.0, 0.0],
        [0.0, 1.0, 1.5],
        [0.0, 1.0, 2.5],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, 2.0],
    ]; // fmt: skip
    let nv = verts.len();
    let template: Vec<f64> = verts.iter().flatten().copied().collect();
    let mut shapedirs = vec![0.0; nv * 3 * 2];
    let mut posedirs = vec![0.0; nv * 3 * 18];
    for (v, p) in verts.iter().enumerate() {
        shapedirs[(v * 3 + 2) * 2] = p[2];
        shapedirs[(v * 3) * 2 + 1] = p[0];
    }
    posedirs[(2 * 3) * 18 + 4] = 0.1;
    let mut jreg = vec![0.0; 3 * nv];
    for j in 0..3 {
        jreg[j * nv + 6 + j] = 1.0;
    }
    let mut weights = vec![0.0; nv * 3];
    for v in 0..nv {
        weights[v * 3 + v % 3] = 1.0;
    }
    weights[4 * 3 + 1] = 0.5;
    weights[4 * 3 + 2] = 0.5;
    zip(
        &[
            ("v_template", npy_f64(&[nv, 3], &template)),
            ("shapedirs", npy_f64(&[nv, 3, 2], &shapedirs)),
            ("posedirs", npy_f64(&[nv, 3, 18], &posedirs)),
            ("J_regressor", npy_f64(&[3, nv], &jreg)),
            ("weights", npy_f64(&[nv, 3], &weights)),
            (
                "kintree_table",
                npy_i64(&[2, 3], &[4294967295, 0, 1, 0, 1, 2]),
            ),
            ("f", npy_i64(&[2, 3], &[0, 1, 3, 1, 4, 3])),
        ],
        deflate,
    )
}

fn close(a: [f64; 3], b: [f64; 3]) -> bool {
    (0..3).all(|d| (a[d] - b[d]).abs() < 1e-12)
}

#[test]
fn synthetic_smpl_poses_as_smpl_does() {
    let dir = tempfile::tempdir().expect("temp dir");
    for deflate in [false, true] {
        let path = dir.path().join(format!("smpl_{deflate}.npz"));
        std::fs::write(&path, synthetic(deflate)).expect("write");
        let model = SmplModel::load(&path).expect("loads");
        let body: &dyn ParametricBody = &model;
        assert_eq!(
            (
                body.vertex_count(),
                body.shape_count(),
                body.body_bone_count()
            ),
            (9, 2, 2)
        );
        assert_eq!(body.faces(), &[[0, 1, 3], [1, 4, 3]]);

        let mut p = body.neutral_params();
        let rest = body.pose(&p).expect("valid");
        assert!(close(rest.vertices[2], [1.0, 0.0, 2.0]));

        p.shape = vec![0.5, 0.0];
        let stretched = body.pose(&p).expect("valid");
        assert!(close(stretched.joints[1], [0.0, 0.0, 1.5]));
        assert!(close(stretched.vertices[2], [1.0, 0.0, 3.0]));

        // A quarter turn of joint 1 about x swings the top; the pose corrective moves vertex 2.
        p.shape = vec![0.0, 0.0];
        p.body_pose[0] = [std::f64::consts::FRAC_PI_2, 0.0, 0.0];
        p.translation = [0.0, 0.0, 5.0];
        let bent = body.pose(&p).expect("valid");
        assert!(
            close(bent.joints[0], [0.0, 0.0, 5.0]),
            "translation places the root"
        );
        assert!(
            close(bent.vertices[2], [0.9, -1.0, 6.0]),
            "{:?}",
            bent.vertices[2]
        );
        assert!(close(bent.vertices[1], [1.0, 0.0, 6.0]));

        let jac = body.vertex_jacobian(&p, Some(&[2])).expect("valid");
        assert_eq!((jac.jacobian.rows, jac.jacobian.cols), (3, 3 + 6 + 2 + 3));
        let tx = jac.jacobian.cols - 3;
        assert!((jac.jacobian.get(0, tx) - 1.0).abs() < 1e-6);
        // d v2.z / d shape 0 = z_2 - z_0 under the stretch, rotated by the bend: moves y.
        assert!(jac.jacobian.get(1, 3 + 6).abs() > 0.5);
    }
}

#[test]
fn broken_smpl_files_name_the_file_and_problem() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("cut.npz");
    let bytes = synthetic(false);
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("write");
    let err = SmplModel::load(&path).unwrap_err();
    assert!(matches!(err, LoadError::Corrupt { .. }));
    assert!(err.to_string().contains("cut.npz"), "{err}");

    let path = dir.path().join("partial.npz");
    std::fs::write(
        &path,
        zip(&[("v_template", npy_f64(&[1, 3], &[0.0; 3]))], false),
    )
    .expect("write");
    let err = SmplModel::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("partial.npz") && err.contains("\"shapedirs\" is missing"),
        "{err}"
    );
}
