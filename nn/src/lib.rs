//! Troupe's neural networks: the one place that loads ONNX models with `ort` ([`OnnxModel`]), and typed
//! wrappers of the perception models ([`perception`]).
//!
//! ONNX Runtime is loaded at run time (`ort`'s `load-dynamic`): from `ORT_DYLIB_PATH`, or else from the
//! project venv `.venv` (PyPI `onnxruntime==1.31.1`) in the current folder, the executable's folder or
//! one of their ancestors. A missing library or model file is a [`LoadError`] that names the fix.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use troupe_nn::perception::{MoveNet, MoveNetSize, RgbImage};
//! use troupe_nn::SessionOptions;
//!
//! let mut movenet = MoveNet::load("models/perception/movenet_multipose.onnx", MoveNetSize::S256,
//!     &SessionOptions::with_threads(2))?;
//! # let (pixels, width, height) = (vec![0u8; 640 * 480 * 3], 640, 480);
//! let people = movenet.detect(RgbImage::new(&pixels, width, height)?)?;
//! println!("{} people", people.len());
//! # Ok(())
//! # }
//! ```

pub mod perception;
mod runtime;

pub use runtime::{
    environment, find_runtime_library, LoadError, OnnxModel, RunError, SessionOptions, TensorData,
    TensorInput, TensorOutput, DYLIB_ENV, RUNTIME_SETUP_COMMAND,
};
