//! EfficientNet-Lite0's tensors ([`crate::model::efficientnet`]), and a standalone classifier
//! file: the ImageNet network alone, for the port's classification check and for tools.
//!
//! # The classifier file
//!
//! A safetensors file whose `__metadata__` holds `architecture` = `efficientnet-lite0` and
//! `precision` = `f32` | `f16`, and whose tensors are exactly those of
//! [`EfficientNetArch::for_each_tensor`] under the prefix [`CLASSIFIER_PREFIX`] with the
//! classifier (`efficientnet.stem.w`, ..., `efficientnet.fc.b`: BatchNorm folded), all of the
//! precision's dtype, checked as an agent file's are (shape, length, bounds, overlap, finite).
//! `cawm-export`'s `pretrained` module writes one from the converted checkpoint.

use super::header::{DType, Header};
use super::load::{ConvTensors, FileSpec, check_tensors, lookup};
use super::metadata::Precision;
use super::text::Text;
use super::{Tensor, WeightsError};
use crate::model::efficientnet::{EfficientNetConv, MAX_MBCONV_BLOCKS};
use crate::model::{EfficientNetArch, TensorName};

/// The tensor prefix of a classifier file.
pub const CLASSIFIER_PREFIX: &str = "efficientnet";

/// The `__metadata__` key naming the network of a classifier file.
pub const KEY_ARCHITECTURE: &str = "architecture";

/// The value of [`KEY_ARCHITECTURE`] for EfficientNet-Lite0.
pub const LITE0_NAME: &str = "efficientnet-lite0";

/// The convolutions of one MBConv block (`expand` empty when the ratio is 1).
#[derive(Clone, Copy, Debug)]
pub(crate) struct MbConvTensors<'a> {
    pub(crate) expand: ConvTensors<'a>,
    pub(crate) depthwise: ConvTensors<'a>,
    pub(crate) project: ConvTensors<'a>,
}

/// An EfficientNet's convolutions under one prefix, BatchNorm folded, and its classifier
/// (empty in an agent file).
#[derive(Clone, Copy, Debug)]
pub(crate) struct EfficientNetTensors<'a> {
    pub(crate) stem: ConvTensors<'a>,
    pub(crate) blocks: [MbConvTensors<'a>; MAX_MBCONV_BLOCKS],
    pub(crate) head: ConvTensors<'a>,
    pub(crate) fc: ConvTensors<'a>,
}

impl<'a> EfficientNetTensors<'a> {
    /// No tensors (an architecture without EfficientNet).
    pub(crate) const EMPTY: EfficientNetTensors<'static> = EfficientNetTensors {
        stem: ConvTensors::EMPTY,
        blocks: [MbConvTensors {
            expand: ConvTensors::EMPTY,
            depthwise: ConvTensors::EMPTY,
            project: ConvTensors::EMPTY,
        }; MAX_MBCONV_BLOCKS],
        head: ConvTensors::EMPTY,
        fc: ConvTensors::EMPTY,
    };

    /// The tensors of `arch` under `prefix` in a checked header (absent ones empty).
    pub(crate) fn from_header(
        header: &Header<'a>,
        arch: &EfficientNetArch,
        prefix: TensorName,
    ) -> EfficientNetTensors<'a> {
        let get = |name: TensorName| lookup(header, name.as_str()).unwrap_or(Tensor::EMPTY);
        let conv = |base: TensorName| ConvTensors {
            w: get(base.join("w")),
            b: get(base.join("b")),
            rq: Tensor::EMPTY,
        };
        let mut t = EfficientNetTensors::EMPTY;
        arch.for_each_conv(prefix, |c| {
            let slot = match c.conv {
                EfficientNetConv::Stem => &mut t.stem,
                EfficientNetConv::Expand(i) => &mut t.blocks[i].expand,
                EfficientNetConv::Depthwise(i) => &mut t.blocks[i].depthwise,
                EfficientNetConv::Project(i) => &mut t.blocks[i].project,
                EfficientNetConv::Head => &mut t.head,
            };
            *slot = conv(c.name);
        });
        t.fc = conv(prefix.join("fc"));
        t
    }
}

/// A checked classifier file (see the module docs): EfficientNet-Lite0 with its ImageNet head,
/// tensors borrowed from the caller's bytes. [`crate::agent::efficientnet`] runs it.
#[derive(Clone, Copy, Debug)]
pub struct EfficientNetWeights<'a> {
    arch: EfficientNetArch,
    precision: Precision,
    pub(crate) tensors: EfficientNetTensors<'a>,
}

impl<'a> EfficientNetWeights<'a> {
    /// Check a classifier file once (metadata, every tensor's name, dtype, shape, bounds,
    /// finiteness); any input gives a [`WeightsError`], never a panic.
    pub fn from_bytes(file: &'a [u8]) -> Result<EfficientNetWeights<'a>, WeightsError> {
        let header = Header::parse(file)?;
        let required = |key: &'static str| {
            header
                .metadata(key)
                .ok_or(WeightsError::MissingMetadata { key })
        };
        let name = required(KEY_ARCHITECTURE)?;
        if name != LITE0_NAME {
            return Err(WeightsError::Metadata {
                key: KEY_ARCHITECTURE,
                found: Text::new(name),
                expected: Text::new(LITE0_NAME),
            });
        }
        let p = required(super::metadata::KEY_PRECISION)?;
        let (precision, dtype) = match Precision::from_name(p) {
            Some(Precision::F32) => (Precision::F32, DType::F32),
            Some(Precision::F16) => (Precision::F16, DType::F16),
            _ => {
                return Err(WeightsError::Metadata {
                    key: super::metadata::KEY_PRECISION,
                    found: Text::new(p),
                    expected: Text::new("f32 | f16"),
                });
            }
        };
        let arch = EfficientNetArch::LITE0;
        let prefix = TensorName::new(CLASSIFIER_PREFIX);
        check_tensors(&header, &|f| {
            arch.for_each_tensor(prefix, true, |s| {
                f(&FileSpec {
                    name: s.name,
                    shape: s.shape(),
                    dtype,
                    kind: None,
                })
            })
        })?;
        Ok(EfficientNetWeights {
            arch,
            precision,
            tensors: EfficientNetTensors::from_header(&header, &arch, prefix),
        })
    }

    /// The network.
    pub fn arch(&self) -> &EfficientNetArch {
        &self.arch
    }

    /// The precision of the file (`f32` or `f16`).
    pub fn precision(&self) -> Precision {
        self.precision
    }
}
