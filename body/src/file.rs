//! Typed reads of tensors and metadata from a safetensors buffer, with errors naming the file.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};

use crate::error::LoadError;

/// The bytes of the file at `path`, or an error naming it.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, LoadError> {
    std::fs::read(path).map_err(|source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) struct Reader<'a> {
    pub path: PathBuf,
    pub tensors: SafeTensors<'a>,
    pub metadata: HashMap<String, String>,
}

fn invalid(path: &Path, what: String) -> LoadError {
    LoadError::Invalid {
        path: path.to_path_buf(),
        what,
    }
}

impl<'a> Reader<'a> {
    pub fn new(path: &Path, buffer: &'a [u8]) -> Result<Self, LoadError> {
        let corrupt = |e: safetensors::SafeTensorError| LoadError::Corrupt {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let (_, header) = SafeTensors::read_metadata(buffer).map_err(corrupt)?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let tensors = SafeTensors::deserialize(buffer).map_err(corrupt)?;
        Ok(Self {
            path: path.to_path_buf(),
            tensors,
            metadata,
        })
    }

    pub fn meta(&self, key: &str) -> Result<&str, LoadError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| invalid(&self.path, format!("metadata entry {key:?} is missing")))
    }

    pub fn meta_json<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<T, LoadError> {
        serde_json::from_str(self.meta(key)?).map_err(|e| {
            invalid(
                &self.path,
                format!("metadata entry {key:?} is not valid: {e}"),
            )
        })
    }

    fn raw(&self, name: &str, dtype: Dtype, shape: &[usize]) -> Result<&'a [u8], LoadError> {
        let view = self
            .tensors
            .tensor(name)
            .map_err(|_| invalid(&self.path, format!("tensor {name:?} is missing")))?;
        if view.dtype() != dtype {
            return Err(invalid(
                &self.path,
                format!(
                    "tensor {name:?} has type {:?}, expected {dtype:?}",
                    view.dtype()
                ),
            ));
        }
        // usize::MAX in `shape` accepts any extent on that axis.
        let ok = view.shape().len() == shape.len()
            && view
                .shape()
                .iter()
                .zip(shape)
                .all(|(a, b)| *b == usize::MAX || a == b);
        if !ok {
            return Err(invalid(
                &self.path,
                format!(
                    "tensor {name:?} has shape {:?}, expected {shape:?}",
                    view.shape()
                ),
            ));
        }
        Ok(view.data())
    }

    pub fn shape(&self, name: &str) -> Result<Vec<usize>, LoadError> {
        self.tensors
            .tensor(name)
            .map(|v| v.shape().to_vec())
            .map_err(|_| invalid(&self.path, format!("tensor {name:?} is missing")))
    }

    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, LoadError> {
        Ok(self
            .raw(name, Dtype::F32, shape)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    pub fn f32_as_f64(&self, name: &str, shape: &[usize]) -> Result<Vec<f64>, LoadError> {
        Ok(self.f32(name, shape)?.into_iter().map(f64::from).collect())
    }

    pub fn f64(&self, name: &str, shape: &[usize]) -> Result<Vec<f64>, LoadError> {
        Ok(self
            .raw(name, Dtype::F64, shape)?
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect())
    }

    pub fn u32(&self, name: &str, shape: &[usize]) -> Result<Vec<u32>, LoadError> {
        Ok(self
            .raw(name, Dtype::U32, shape)?
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    pub fn i32(&self, name: &str, shape: &[usize]) -> Result<Vec<i32>, LoadError> {
        Ok(self
            .raw(name, Dtype::I32, shape)?
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    pub fn u16(&self, name: &str, shape: &[usize]) -> Result<Vec<u16>, LoadError> {
        Ok(self
            .raw(name, Dtype::U16, shape)?
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect())
    }

    pub fn u8(&self, name: &str, shape: &[usize]) -> Result<Vec<u8>, LoadError> {
        Ok(self.raw(name, Dtype::U8, shape)?.to_vec())
    }

    pub fn fail(&self, what: String) -> LoadError {
        invalid(&self.path, what)
    }
}
