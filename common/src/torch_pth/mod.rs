//! PyTorch's `.pth` files: the state dicts `torch.save` writes, read (both the zip layout of PyTorch ≥ 1.6 and
//! the legacy stream of earlier versions, in which Monodepth2's published models were saved) and written (the
//! zip layout), so that weights cross between this project and PyTorch tools.
//!
//! A state dict here is an ordered list of named [`PthValue`]s: float32/int64 tensors and the plain integers and
//! booleans Monodepth2 stores beside them (`height`, `width`, `use_stereo`). Pickles are parsed with candle's
//! pickle reader ([`candle_core::pickle::Stack`]); [`pickle_writer`] is the writing side.

mod error;
pub mod pickle_writer;
mod read;
mod storage;
mod write;

pub use error::PthError;
pub use read::read_state_dict;
pub use write::{state_dict_bytes, write_state_dict};

use candle_core::Tensor;

/// One value of a state dict.
#[derive(Clone, Debug)]
pub enum PthValue {
    /// A tensor (written as float32 or int64; read in the file's dtype).
    Tensor(Tensor),
    /// A Python `int`.
    Int(i64),
    /// A Python `bool`.
    Bool(bool),
}

/// A state dict in its key order (`collections.OrderedDict` in the file).
#[derive(Clone, Debug, Default)]
pub struct StateDict {
    pub entries: Vec<(String, PthValue)>,
}

impl StateDict {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, name: impl Into<String>, value: PthValue) {
        self.entries.push((name.into(), value));
    }

    /// The value of `name`, if present.
    pub fn get(&self, name: &str) -> Option<&PthValue> {
        self.entries.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }

    /// The tensor `name`, if present and a tensor.
    pub fn tensor(&self, name: &str) -> Option<&Tensor> {
        match self.get(name) {
            Some(PthValue::Tensor(t)) => Some(t),
            _ => None,
        }
    }

    /// Every tensor with its name, in order.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.entries.iter().filter_map(|(n, v)| match v {
            PthValue::Tensor(t) => Some((n.as_str(), t)),
            _ => None,
        })
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}
