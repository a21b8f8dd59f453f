//! Loading: clear errors for a missing, truncated, foreign or wrong-version file.

mod common;
use common::*;
use troupe_body::{BodyModel, LoadError};

fn shipped() -> Vec<u8> {
    std::fs::read(repo_path(
        "models/body/anny_notoes_collapse10pc.safetensors",
    ))
    .expect("model")
}

/// Rewrites the header's metadata entry `key` from `from` to `to` (same length keeps offsets).
fn patch_header(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).expect("utf-8 header");
    assert!(header.contains(from), "header has {from}");
    let patched = header.replacen(from, to, 1);
    assert_eq!(patched.len(), header.len());
    let mut out = bytes[..8].to_vec();
    out.extend_from_slice(patched.as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

/// Loads the shipped model with its header's `from` patched to `to`, written as `name` in a
/// temporary folder; the load must fail.
fn load_patched(name: &str, from: &str, to: &str) -> LoadError {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join(name);
    std::fs::write(&path, patch_header(&shipped(), from, to)).expect("write");
    BodyModel::load(&path).expect_err("a patched model must not load")
}

#[test]
fn missing_file_names_the_file() {
    let err = BodyModel::load("models/body/does_not_exist.safetensors").unwrap_err();
    assert!(matches!(err, LoadError::Io { .. }));
    let msg = err.to_string();
    assert!(msg.contains("does_not_exist.safetensors"), "{msg}");
}

#[test]
fn truncated_file_is_reported_as_corrupt() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bytes = shipped();
    for keep in [4, 1000, bytes.len() / 2, bytes.len() - 1] {
        let path = dir.path().join("truncated.safetensors");
        std::fs::write(&path, &bytes[..keep]).expect("write");
        let err = BodyModel::load(&path).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, LoadError::Corrupt { .. }), "{keep}: {msg}");
        assert!(
            msg.contains("truncated.safetensors") && msg.contains("corrupt or truncated"),
            "{msg}"
        );
        assert!(
            msg.contains("tools/export_body_model.py"),
            "names the fix: {msg}"
        );
    }
}

#[test]
fn wrong_version_is_reported() {
    let err = load_patched(
        "future.safetensors",
        "\"format_version\":\"1\"",
        "\"format_version\":\"7\"",
    );
    let msg = err.to_string();
    assert!(matches!(err, LoadError::WrongVersion { .. }), "{msg}");
    assert!(
        msg.contains("future.safetensors")
            && msg.contains("version 7")
            && msg.contains("version 1"),
        "{msg}"
    );
}

#[test]
fn foreign_safetensors_is_reported() {
    let err = load_patched(
        "other.safetensors",
        "\"troupe-body-model\"",
        "\"troupe-body-modex\"",
    );
    assert!(matches!(err, LoadError::WrongFormat { .. }), "{err}");
    assert!(err.to_string().contains("other.safetensors"));
}

#[test]
fn bad_parameters_are_errors_not_panics() {
    let model = model("notoes_collapse10pc");
    let mut p = model.neutral_params();
    p.shape.pop();
    assert!(model.pose(&p).is_err());
    let mut p = model.neutral_params();
    p.body_pose.push([0.0; 3]);
    assert!(model.keypoint_jacobian(&p).is_err());
    let mut p = model.neutral_params();
    p.translation[1] = f64::NAN;
    assert!(model.pose(&p).is_err());
    let rest = model.rest(&[0.2; 6]).expect("valid");
    assert!(model.pose_rest(&rest, &model.neutral_params()).is_err());
}

#[test]
fn shipped_models_describe_themselves() {
    for topology in TOPOLOGIES {
        let m = model(topology);
        assert_eq!(m.topology(), topology);
        assert_eq!(m.bone_names().len(), 76);
        assert_eq!(m.body_bones().len(), 23);
        assert_eq!(m.parameter_count(), 3 * 24 + 6 + 3);
        assert_eq!(m.keypoint_names().len(), 23);
        assert!(m.licences().contains("Apache") && m.licences().contains("CC0"));
    }
    assert_eq!(model("notoes").vertex_count(), 12_272);
    assert_eq!(model("notoes").faces().len(), 24_540);
    assert_eq!(model("notoes_collapse10pc").vertex_count(), 1_229);
}
