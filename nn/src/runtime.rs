//! The one place that finds the ONNX Runtime library, creates the `ort` environment and loads models.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::session::Session;

/// The command that makes the project venv holding the ONNX Runtime library (run at the repository root).
pub const RUNTIME_SETUP_COMMAND: &str =
    "python3 -m venv .venv && .venv/bin/pip install onnxruntime==1.31.1 rerun-sdk==0.36.3";

/// Environment variable naming the ONNX Runtime shared library (`libonnxruntime.so.*`).
pub const DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Finding or loading the ONNX Runtime library, or loading a model, failed.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// `ORT_DYLIB_PATH` is set but names no file.
    #[error(
        "ONNX Runtime library not found: {DYLIB_ENV}={} names no file. Fix: point {DYLIB_ENV} at \
         libonnxruntime.so (export {DYLIB_ENV}=\"$(tools/ort-dylib-path)\"), or unset it and create the \
         project venv at the repository root: {RUNTIME_SETUP_COMMAND}", path.display()
    )]
    RuntimeEnvMissing { path: PathBuf },
    /// No `ORT_DYLIB_PATH` and no `.venv` with onnxruntime in the searched folders.
    #[error(
        "ONNX Runtime library not found: {DYLIB_ENV} is not set and no .venv holding onnxruntime was found \
         in {} or their parent folders. Fix: at the repository root run `{RUNTIME_SETUP_COMMAND}`, or set \
         {DYLIB_ENV} to the path of libonnxruntime.so", display_paths(searched)
    )]
    RuntimeMissing { searched: Vec<PathBuf> },
    /// The library file exists but could not be loaded (not a library, wrong version, ...).
    #[error(
        "could not load the ONNX Runtime library {}: {message}. Fix: use onnxruntime 1.31 \
         (`{RUNTIME_SETUP_COMMAND}` at the repository root) or set {DYLIB_ENV} to a working libonnxruntime.so",
        path.display()
    )]
    RuntimeLoad { path: PathBuf, message: String },
    /// Creating the ONNX Runtime environment failed.
    #[error("could not create the ONNX Runtime environment: {message}")]
    Environment { message: String },
    /// The model file is not there.
    #[error("model file {} not found. Fix: make it with `{made_by}` (from the repository root)", path.display())]
    ModelMissing { path: PathBuf, made_by: String },
    /// ONNX Runtime refused the model file.
    #[error("could not load the model {}: {message}. Fix: remake it with `{made_by}` (from the repository root)", path.display())]
    Session {
        path: PathBuf,
        message: String,
        made_by: String,
    },
}

/// Running a model failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The input does not fit the model.
    #[error("{model}: bad input: {message}")]
    Input { model: String, message: String },
    /// ONNX Runtime failed while running.
    #[error("{model}: inference failed: {message}")]
    Inference { model: String, message: String },
    /// An output is missing or has an unexpected type or shape.
    #[error("{model}: unexpected output: {message}")]
    Output { model: String, message: String },
}

fn display_paths(paths: &[PathBuf]) -> String {
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    names.join(", ")
}

/// Session options: one session per model, created once and reused for every call.
#[derive(Debug, Clone, Default)]
pub struct SessionOptions {
    /// Threads inside one operator; `None` lets ONNX Runtime choose (one per physical core).
    pub intra_threads: Option<usize>,
}

impl SessionOptions {
    /// Options with a fixed number of threads.
    pub fn with_threads(threads: usize) -> Self {
        Self {
            intra_threads: Some(threads),
        }
    }
}

/// Where the ONNX Runtime library is: `ORT_DYLIB_PATH` if set, else the first
/// `.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*` found in `roots` or one of
/// their ancestors. `env_value` is the value of `ORT_DYLIB_PATH` (passed in so that tests can give it).
pub fn find_runtime_library(
    env_value: Option<OsString>,
    roots: &[PathBuf],
) -> Result<PathBuf, LoadError> {
    if let Some(value) = env_value.filter(|v| !v.is_empty()) {
        let path = PathBuf::from(value);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(LoadError::RuntimeEnvMissing { path })
        };
    }
    let mut searched = Vec::new();
    for root in roots {
        for dir in root.ancestors() {
            if searched.iter().any(|s: &PathBuf| s == dir) {
                continue;
            }
            searched.push(dir.to_path_buf());
            if let Some(lib) = venv_library(&dir.join(".venv")) {
                return Ok(lib);
            }
        }
    }
    Err(LoadError::RuntimeMissing {
        searched: roots.to_vec(),
    })
}

/// The ONNX Runtime library inside one venv, if it has one.
fn venv_library(venv: &Path) -> Option<PathBuf> {
    let lib = venv.join("lib");
    let mut pythons: Vec<PathBuf> = std::fs::read_dir(&lib)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("python3"))
        })
        .collect();
    pythons.sort();
    for python in pythons {
        let capi = python
            .join("site-packages")
            .join("onnxruntime")
            .join("capi");
        let Ok(entries) = std::fs::read_dir(&capi) else {
            continue;
        };
        let mut libs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    (n.starts_with("libonnxruntime.so")
                        || (n.starts_with("libonnxruntime") && n.ends_with(".dylib")))
                        && !n.contains("providers")
                })
            })
            .filter(|p| p.is_file())
            .collect();
        libs.sort();
        if let Some(lib) = libs.pop() {
            return Some(lib);
        }
    }
    None
}

/// The folders searched for `.venv`: the installation's home (`troupe_schemas::home`), the current
/// folder and the executable's folder (each with its ancestors).
fn default_roots() -> Vec<PathBuf> {
    let mut roots = Vec::new();
    if let Ok(home) = troupe_schemas::home::home() {
        roots.push(home.to_path_buf());
    }
    if let Ok(dir) = std::env::current_dir() {
        roots.push(dir);
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_path_buf))
    {
        roots.push(dir);
    }
    roots
}

static ENVIRONMENT: OnceLock<ort::environment::Environment> = OnceLock::new();
static INIT: Mutex<()> = Mutex::new(());

/// The process-wide ONNX Runtime environment, loading the library on first use. A failure is not
/// remembered: a later call tries again.
pub fn environment() -> Result<&'static ort::environment::Environment, LoadError> {
    if let Some(env) = ENVIRONMENT.get() {
        return Ok(env);
    }
    let _guard = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(env) = ENVIRONMENT.get() {
        return Ok(env);
    }
    let path = find_runtime_library(std::env::var_os(DYLIB_ENV), &default_roots())?;
    let builder = ort::init_from(&path).map_err(|e| LoadError::RuntimeLoad {
        path: path.clone(),
        message: e.to_string(),
    })?;
    let env = builder
        .with_name("troupe")
        .build()
        .map_err(|e| LoadError::Environment {
            message: e.to_string(),
        })?;
    Ok(ENVIRONMENT.get_or_init(|| env))
}

/// A loaded ONNX model: one ONNX Runtime session, created once and reused.
pub struct OnnxModel {
    session: Session,
    path: PathBuf,
    name: String,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

/// The element data of one input tensor.
#[derive(Debug, Clone, Copy)]
pub enum TensorData<'a> {
    F32(&'a [f32]),
    U8(&'a [u8]),
}

/// One input tensor: shape and row-major data.
#[derive(Debug, Clone, Copy)]
pub struct TensorInput<'a> {
    pub shape: &'a [usize],
    pub data: TensorData<'a>,
}

/// One float32 output tensor, copied out of ONNX Runtime.
#[derive(Debug, Clone)]
pub struct TensorOutput {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl OnnxModel {
    /// Loads the model at `path`. `made_by` is the command that makes the file, quoted in the error when
    /// it is missing. Loads the ONNX Runtime library on first use (see [`find_runtime_library`]).
    pub fn load(
        path: impl AsRef<Path>,
        made_by: &str,
        options: &SessionOptions,
    ) -> Result<Self, LoadError> {
        let path = path.as_ref().to_path_buf();
        if !path.is_file() {
            return Err(LoadError::ModelMissing {
                path,
                made_by: made_by.to_string(),
            });
        }
        let env = environment()?;
        let session_error = |message: String| LoadError::Session {
            path: path.clone(),
            message,
            made_by: made_by.to_string(),
        };
        let mut builder = Session::builder(env).map_err(|e| session_error(e.to_string()))?;
        if let Some(threads) = options.intra_threads {
            builder = builder
                .with_intra_threads(threads)
                .map_err(|e| session_error(e.to_string()))?
                .with_inter_threads(1)
                .map_err(|e| session_error(e.to_string()))?;
        }
        let session = builder
            .commit_from_file(&path)
            .map_err(|e| session_error(e.to_string()))?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        Ok(Self {
            session,
            path,
            name,
        })
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The model's file name, used in error messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Names of the model's inputs, in order.
    pub fn input_names(&self) -> Vec<String> {
        self.session
            .inputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect()
    }

    /// Names of the model's outputs, in order.
    pub fn output_names(&self) -> Vec<String> {
        self.session
            .outputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect()
    }

    /// Runs the model on `inputs` (in the model's input order) and returns every output as float32.
    pub fn run(&mut self, inputs: &[TensorInput<'_>]) -> Result<Vec<TensorOutput>, RunError> {
        let expected = self.session.inputs().len();
        if inputs.len() != expected {
            return Err(self.input_error(format!(
                "{} input tensors given, the model takes {expected}",
                inputs.len()
            )));
        }
        let mut values: Vec<ort::session::SessionInputValue<'_>> = Vec::with_capacity(inputs.len());
        for input in inputs {
            let count: usize = input.shape.iter().product();
            let shape = input.shape.to_vec();
            let len = match input.data {
                TensorData::F32(data) => data.len(),
                TensorData::U8(data) => data.len(),
            };
            if len != count {
                return Err(
                    self.input_error(format!("shape {shape:?} needs {count} values, got {len}"))
                );
            }
            let value = match input.data {
                TensorData::F32(data) => ort::value::TensorRef::from_array_view((shape, data))
                    .map(ort::session::SessionInputValue::from),
                TensorData::U8(data) => ort::value::TensorRef::from_array_view((shape, data))
                    .map(ort::session::SessionInputValue::from),
            };
            values.push(value.map_err(|e| self.input_error(e.to_string()))?);
        }
        let names = self.output_names();
        let model = self.name.clone();
        let outputs = self
            .session
            .run(values.as_slice())
            .map_err(|e| RunError::Inference {
                model: model.clone(),
                message: e.to_string(),
            })?;
        let mut result = Vec::with_capacity(names.len());
        for name in names {
            let value = outputs.get(&name).ok_or_else(|| RunError::Output {
                model: model.clone(),
                message: format!("output {name} missing"),
            })?;
            let (shape, data) =
                value
                    .try_extract_tensor::<f32>()
                    .map_err(|e| RunError::Output {
                        model: model.clone(),
                        message: format!("output {name}: {e}"),
                    })?;
            let shape = shape
                .iter()
                .map(|&d| usize::try_from(d).unwrap_or(0))
                .collect();
            result.push(TensorOutput {
                name,
                shape,
                data: data.to_vec(),
            });
        }
        Ok(result)
    }

    fn input_error(&self, message: String) -> RunError {
        RunError::Input {
            model: self.name.clone(),
            message,
        }
    }
}
