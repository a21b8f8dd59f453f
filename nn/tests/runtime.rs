//! Finding and loading the ONNX Runtime library: clear errors, never a panic. This file has a single
//! test because it changes `ORT_DYLIB_PATH` of its process.

use std::path::{Path, PathBuf};

use troupe_nn::{
    find_runtime_library, LoadError, OnnxModel, SessionOptions, DYLIB_ENV, RUNTIME_SETUP_COMMAND,
};

fn movenet() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/perception/movenet_multipose.onnx")
}

/// Loads MoveNet with the default session options through the real loading path.
fn load_movenet() -> Result<OnnxModel, LoadError> {
    OnnxModel::load(
        movenet(),
        "python3 tools/convert_models.py",
        &SessionOptions::default(),
    )
}

#[test]
fn missing_or_broken_runtime_library_gives_the_fix() {
    // no ORT_DYLIB_PATH, no .venv anywhere above an empty folder
    let empty = tempfile::tempdir().expect("temp dir");
    let err =
        find_runtime_library(None, &[empty.path().to_path_buf()]).expect_err("nothing to find");
    assert!(matches!(err, LoadError::RuntimeMissing { .. }), "{err:?}");
    let message = err.to_string();
    assert!(
        message.contains(RUNTIME_SETUP_COMMAND) && message.contains(DYLIB_ENV),
        "{message}"
    );

    // a .venv laid out as pip lays out onnxruntime is found from a folder below it
    let venv_lib = empty
        .path()
        .join(".venv/lib/python3.11/site-packages/onnxruntime/capi");
    std::fs::create_dir_all(&venv_lib).expect("mkdir");
    std::fs::write(venv_lib.join("libonnxruntime_providers_shared.so"), b"").expect("write");
    std::fs::write(venv_lib.join("libonnxruntime.so.1.31.1"), b"").expect("write");
    let below = empty.path().join("stages/preprocess");
    std::fs::create_dir_all(&below).expect("mkdir");
    let found = find_runtime_library(None, &[below]).expect("found through the ancestors");
    assert_eq!(found, venv_lib.join("libonnxruntime.so.1.31.1"));

    // ORT_DYLIB_PATH naming no file: the error names it, through the real loading path
    let gone = empty.path().join("libonnxruntime.so.404");
    std::env::set_var(DYLIB_ENV, &gone);
    let err = load_movenet().expect_err("no library");
    assert!(
        matches!(err, LoadError::RuntimeEnvMissing { .. }),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("libonnxruntime.so.404")
            && err.to_string().contains(RUNTIME_SETUP_COMMAND),
        "{err}"
    );

    // ORT_DYLIB_PATH naming a file that is no library: an error from dlopen, not a panic
    let junk = empty.path().join("libonnxruntime.so.junk");
    std::fs::write(&junk, b"not a shared library").expect("write");
    std::env::set_var(DYLIB_ENV, &junk);
    let err = load_movenet().expect_err("bad library");
    assert!(matches!(err, LoadError::RuntimeLoad { .. }), "{err:?}");
    assert!(err.to_string().contains("libonnxruntime.so.junk"), "{err}");

    // failures are not remembered: without the variable the project's .venv is found and the model loads
    std::env::remove_var(DYLIB_ENV);
    let model = load_movenet().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(model.output_names().len(), 1);
}
