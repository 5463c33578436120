//! Tensors by their state-dict key, the form every weight file is read into and written from: the file readers
//! and writers (`torch_ckpt`, `weights`' safetensors I/O) and the SurfEmb mapping (`weights`) all meet here, so
//! none of them imports another for the types.

use std::collections::BTreeMap;

/// A dense float32 tensor (row-major, PyTorch's shape).
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// Tensors by their state-dict key.
pub type StateDict = BTreeMap<String, Tensor>;
