//! [`Weights`]: a weight file checked once against its architecture, tensors borrowed zero-copy.

use super::efficientnet::EfficientNetTensors;
use super::header::{DType, Header, Shape, TensorInfo};
use super::metadata::{self, Precision};
use super::q8::{FC_OUT_MAX, Q8Kind, SHIFT_RANGE, for_each_q8_tensor};
use super::{Unsupported, WeightsError};
use crate::model::{
    ContextArch, ContextEncoderArch, ConvLayer, ConvStack, EncoderArch, MAX_CONV_LAYERS,
    MAX_RESNET_BLOCKS, ModelArch, ResNetArch, TensorName,
};

/// A tensor's bytes in the caller's buffer (little-endian, row-major), with its element type.
/// Checked at load: the length is `len * dtype.size()` and every element is finite.
#[derive(Clone, Copy, Debug)]
pub struct Tensor<'a> {
    dtype: DType,
    bytes: &'a [u8],
}

impl<'a> Tensor<'a> {
    /// A tensor with no elements.
    pub const EMPTY: Tensor<'static> = Tensor {
        dtype: DType::F32,
        bytes: &[],
    };

    /// A view of raw bytes (for kernel tests).
    #[cfg(test)]
    pub(crate) fn test_new(dtype: DType, bytes: &'a [u8]) -> Tensor<'a> {
        Tensor { dtype, bytes }
    }

    /// Element type (`F32` or `F16`).
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// The raw bytes, borrowed from the file.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self.dtype.size() {
            0 => 0,
            s => self.bytes.len() / s,
        }
    }

    /// Whether the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` as f32 (`None` past the end). Slow (one element); the kernels in `nn` read
    /// whole rows.
    pub fn get(&self, i: usize) -> Option<f32> {
        let s = self.dtype.size();
        let b = self
            .bytes
            .get(i.checked_mul(s)?..i.checked_mul(s)?.checked_add(s)?)?;
        match self.dtype {
            DType::F32 => Some(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            DType::F16 => Some(half::f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32()),
            _ => None,
        }
    }
}

/// A convolution's weight `[out, in, k, k]` and bias `[out]`, and in a q8 file of a ResNet-18
/// its requantization (`Tensor::EMPTY` otherwise: conv stacks keep theirs in [`Q8Tensors`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvTensors<'a> {
    pub(crate) w: Tensor<'a>,
    pub(crate) b: Tensor<'a>,
    pub(crate) rq: Tensor<'a>,
}

impl ConvTensors<'_> {
    /// No convolution (a layer the architecture does not have).
    pub(crate) const EMPTY: ConvTensors<'static> = ConvTensors {
        w: Tensor::EMPTY,
        b: Tensor::EMPTY,
        rq: Tensor::EMPTY,
    };
}

/// The convolutions of one ResNet BasicBlock (`down` empty where the shortcut is the identity).
#[derive(Clone, Copy, Debug)]
pub(crate) struct BlockTensors<'a> {
    pub(crate) conv1: ConvTensors<'a>,
    pub(crate) conv2: ConvTensors<'a>,
    pub(crate) down: ConvTensors<'a>,
}

/// A ResNet-18's convolutions under one prefix (`encoder`, `context.encoder`), BatchNorm folded.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ResNetTensors<'a> {
    pub(crate) stem: ConvTensors<'a>,
    /// `layer{stage + 1}.{block}`.
    pub(crate) blocks: [[BlockTensors<'a>; MAX_RESNET_BLOCKS]; 4],
}

impl ResNetTensors<'_> {
    const EMPTY: ResNetTensors<'static> = ResNetTensors {
        stem: ConvTensors::EMPTY,
        blocks: [[BlockTensors {
            conv1: ConvTensors::EMPTY,
            conv2: ConvTensors::EMPTY,
            down: ConvTensors::EMPTY,
        }; MAX_RESNET_BLOCKS]; 4],
    };
}

/// The extra tensors of a q8 file's decision path (empty for f32 and f16 files): see
/// [`crate::weights::q8`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct Q8Tensors<'a> {
    /// `encoder.conv{i}.requant`.
    pub(crate) conv_rq: [Tensor<'a>; MAX_CONV_LAYERS],
    pub(crate) fc_rq: Tensor<'a>,
    pub(crate) norm_eps: Tensor<'a>,
    /// `encoder.pool.requant` (ResNet-18 encoder): pooled sums to `z`.
    pub(crate) pool_rq: Tensor<'a>,
    pub(crate) x_scale: Tensor<'a>,
    pub(crate) lstm_rq: Tensor<'a>,
    pub(crate) actor_rq: Tensor<'a>,
    /// `context.encoder.conv{i}.requant` (`cawm`).
    pub(crate) ctx_conv_rq: [Tensor<'a>; MAX_CONV_LAYERS],
    /// `context.norm.{w,b,eps}` (`cawm`): the integer norm that gives `c_task`.
    pub(crate) ctx_norm_w: Tensor<'a>,
    pub(crate) ctx_norm_b: Tensor<'a>,
    pub(crate) ctx_norm_eps: Tensor<'a>,
}

impl Q8Tensors<'_> {
    const EMPTY: Q8Tensors<'static> = Q8Tensors {
        conv_rq: [Tensor::EMPTY; MAX_CONV_LAYERS],
        fc_rq: Tensor::EMPTY,
        norm_eps: Tensor::EMPTY,
        pool_rq: Tensor::EMPTY,
        x_scale: Tensor::EMPTY,
        lstm_rq: Tensor::EMPTY,
        actor_rq: Tensor::EMPTY,
        ctx_conv_rq: [Tensor::EMPTY; MAX_CONV_LAYERS],
        ctx_norm_w: Tensor::EMPTY,
        ctx_norm_b: Tensor::EMPTY,
        ctx_norm_eps: Tensor::EMPTY,
    };
}

/// A validated weight file: the architecture and precision from its metadata, and the tensors
/// of the decision path borrowed from the file's bytes.
///
/// ```
/// use cawm_core::weights::{Weights, WeightsError};
/// // Eight bytes saying the header is 100 bytes long, and nothing else.
/// let file = 100u64.to_le_bytes();
/// assert!(matches!(Weights::from_bytes(&file), Err(WeightsError::HeaderLength { .. })));
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Weights<'a> {
    arch: ModelArch,
    precision: Precision,
    header: Header<'a>,
    pub(crate) convs: [ConvTensors<'a>; MAX_CONV_LAYERS],
    pub(crate) fc_w: Tensor<'a>,
    pub(crate) fc_b: Tensor<'a>,
    pub(crate) norm_w: Tensor<'a>,
    pub(crate) norm_b: Tensor<'a>,
    pub(crate) embed: Tensor<'a>,
    pub(crate) w_ih: Tensor<'a>,
    pub(crate) w_hh: Tensor<'a>,
    pub(crate) lstm_b: Tensor<'a>,
    pub(crate) actor_w: Tensor<'a>,
    pub(crate) actor_b: Tensor<'a>,
    /// `context.encoder.conv{i}` (`cawm`, pooled conv context encoder).
    pub(crate) ctx_convs: [ConvTensors<'a>; MAX_CONV_LAYERS],
    /// `context.oracle.w` (`oracle`).
    pub(crate) ctx_oracle: Tensor<'a>,
    /// `encoder.stem`, `encoder.layer{l}.{j}.*` (ResNet-18 encoder).
    pub(crate) resnet: ResNetTensors<'a>,
    /// `context.encoder.stem`, `context.encoder.layer{l}.{j}.*` (`cawm` with ResNet-18).
    pub(crate) ctx_resnet: ResNetTensors<'a>,
    /// `context.encoder.{stem, blocks, head}` (`cawm` with EfficientNet-Lite0).
    pub(crate) ctx_efficientnet: EfficientNetTensors<'a>,
    /// `context.encoder.adapter.{w,b}` (`cawm` with EfficientNet-Lite0).
    pub(crate) ctx_adapter_w: Tensor<'a>,
    pub(crate) ctx_adapter_b: Tensor<'a>,
    pub(crate) q8: Q8Tensors<'a>,
}

impl<'a> Weights<'a> {
    /// Load a file whose metadata names its preset and variant: the architecture comes from the
    /// file, and everything else is checked against it.
    pub fn from_bytes(file: &'a [u8]) -> Result<Weights<'a>, WeightsError> {
        Weights::load(file, None)
    }

    /// Load a file that must hold `arch` (preset and variant included).
    pub fn from_bytes_for(file: &'a [u8], arch: &ModelArch) -> Result<Weights<'a>, WeightsError> {
        Weights::load(file, Some(arch))
    }

    fn load(file: &'a [u8], expected: Option<&ModelArch>) -> Result<Weights<'a>, WeightsError> {
        let header = Header::parse(file)?;
        if !header.has_metadata() {
            return Err(WeightsError::MissingMetadata {
                key: metadata::KEY_FORMAT_VERSION,
            });
        }
        let (arch, precision) = metadata::check(&header, expected)?;
        match precision.dtype() {
            Some(dtype) => check_tensors(&header, &|f| {
                arch.for_each_tensor(|s| {
                    f(&FileSpec {
                        name: s.name,
                        shape: s.shape(),
                        dtype,
                        kind: None,
                    })
                })
            })?,
            None => {
                if matches!(
                    arch.context(),
                    Some(ContextArch {
                        encoder: ContextEncoderArch::EfficientNet { .. },
                        ..
                    })
                ) {
                    return Err(WeightsError::Unsupported(Unsupported::Q8Depthwise));
                }
                if !q8_fits(&arch) {
                    return Err(WeightsError::Unsupported(Unsupported::Q8Precision));
                }
                check_tensors(&header, &|f| {
                    for_each_q8_tensor(&arch, |s| {
                        f(&FileSpec {
                            name: s.name,
                            shape: s.shape(),
                            dtype: s.dtype,
                            kind: Some(s.kind),
                        })
                    })
                })?
            }
        }
        let get = |name: TensorName| lookup(&header, name.as_str()).unwrap_or(Tensor::EMPTY);
        let conv_tensors = |prefix: &str, stack: Option<ConvStack>| {
            let mut convs = [ConvTensors::EMPTY; MAX_CONV_LAYERS];
            if let Some(stack) = stack {
                for (i, c) in convs.iter_mut().take(stack.num_layers()).enumerate() {
                    let base = TensorName::new(prefix).join("conv").index(i);
                    c.w = get(base.join("w"));
                    c.b = get(base.join("b"));
                }
            }
            convs
        };
        let resnet_tensors = |prefix: &str, resnet: Option<ResNetArch>| {
            let mut t = ResNetTensors::EMPTY;
            let Some(resnet) = resnet else {
                return t;
            };
            let conv = |base: TensorName| ConvTensors {
                w: get(base.join("w")),
                b: get(base.join("b")),
                rq: get(base.join("requant")),
            };
            let prefix = TensorName::new(prefix);
            t.stem = conv(prefix.join("stem"));
            for (stage, blocks) in t.blocks.iter_mut().enumerate() {
                for (block, b) in blocks.iter_mut().take(resnet.blocks[stage]).enumerate() {
                    let base = prefix.join("layer").index(stage + 1).join("").index(block);
                    b.conv1 = conv(base.join("conv1"));
                    b.conv2 = conv(base.join("conv2"));
                    if resnet.block(stage, block).down.is_some() {
                        b.down = conv(base.join("down"));
                    }
                }
            }
            t
        };
        let resnet = resnet_tensors(
            "encoder",
            match arch.encoder {
                EncoderArch::ResNet18(r) => Some(r),
                EncoderArch::Conv { .. } => None,
            },
        );
        let ctx_resnet = resnet_tensors(
            "context.encoder",
            match arch.context() {
                Some(ContextArch {
                    encoder: ContextEncoderArch::ResNet18(r),
                    ..
                }) => Some(r),
                _ => None,
            },
        );
        let convs = conv_tensors("encoder", encoder_convs(&arch));
        let ctx_convs = conv_tensors("context.encoder", arch.context_convs());
        let named = |s: &str| get(TensorName::new(s));
        let mut q8 = Q8Tensors::EMPTY;
        if precision == Precision::Q8 {
            if let EncoderArch::Conv { convs: stack, .. } = arch.encoder {
                for (i, t) in q8.conv_rq.iter_mut().take(stack.num_layers()).enumerate() {
                    *t = get(TensorName::new("encoder")
                        .join("conv")
                        .index(i)
                        .join("requant"));
                }
            }
            q8.fc_rq = named("encoder.fc.requant");
            q8.norm_eps = named("encoder.norm.eps");
            q8.pool_rq = named("encoder.pool.requant");
            q8.x_scale = named("wm.lstm.x_scale");
            q8.lstm_rq = named("wm.lstm.requant");
            q8.actor_rq = named("policy.actor.requant");
            if let Some(stack) = arch.context_convs() {
                for (i, t) in q8
                    .ctx_conv_rq
                    .iter_mut()
                    .take(stack.num_layers())
                    .enumerate()
                {
                    *t = get(TensorName::new("context.encoder")
                        .join("conv")
                        .index(i)
                        .join("requant"));
                }
            }
            q8.ctx_norm_w = named("context.norm.w");
            q8.ctx_norm_b = named("context.norm.b");
            q8.ctx_norm_eps = named("context.norm.eps");
        }
        Ok(Weights {
            arch,
            precision,
            header,
            convs,
            fc_w: named("encoder.fc.w"),
            fc_b: named("encoder.fc.b"),
            norm_w: named("encoder.norm.w"),
            norm_b: named("encoder.norm.b"),
            embed: named("wm.action_embed.w"),
            w_ih: named("wm.lstm.w_ih"),
            w_hh: named("wm.lstm.w_hh"),
            lstm_b: named("wm.lstm.b"),
            actor_w: named("policy.actor.w"),
            actor_b: named("policy.actor.b"),
            ctx_convs,
            ctx_oracle: named("context.oracle.w"),
            resnet,
            ctx_resnet,
            ctx_efficientnet: match arch.context() {
                Some(ContextArch {
                    encoder: ContextEncoderArch::EfficientNet { net, .. },
                    ..
                }) => EfficientNetTensors::from_header(
                    &header,
                    &net,
                    TensorName::new("context.encoder"),
                ),
                _ => EfficientNetTensors::EMPTY,
            },
            ctx_adapter_w: named("context.encoder.adapter.w"),
            ctx_adapter_b: named("context.encoder.adapter.b"),
            q8,
        })
    }

    /// The architecture the file holds.
    pub fn arch(&self) -> &ModelArch {
        &self.arch
    }

    /// The precision the file holds.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Any tensor by name (all were checked at load), e.g. `policy.critic.w`.
    pub fn tensor(&self, name: &str) -> Option<Tensor<'a>> {
        lookup(&self.header, name)
    }

    /// A `__metadata__` value, raw (escapes undecoded), including keys this core ignores.
    pub fn metadata(&self, key: &str) -> Option<&'a str> {
        self.header.metadata(key)
    }
}

/// The observation encoder's convolutions (conv encoders only).
fn encoder_convs(arch: &ModelArch) -> Option<ConvStack> {
    match arch.encoder {
        EncoderArch::Conv { convs, .. } => Some(convs),
        EncoderArch::ResNet18(_) => None,
    }
}

/// The bytes of the (already validated) tensor `name`.
pub(super) fn lookup<'a>(header: &Header<'a>, name: &str) -> Option<Tensor<'a>> {
    let t = header.entries().find(|t| t.name == name)?;
    let bytes = header
        .data()
        .get(usize::try_from(t.start).ok()?..usize::try_from(t.end).ok()?)?;
    Some(Tensor {
        dtype: t.dtype,
        bytes,
    })
}

/// What the loader expects of one tensor: from [`ModelArch::for_each_tensor`] with the
/// precision's dtype, or from [`for_each_q8_tensor`].
pub(super) struct FileSpec<'s> {
    pub(super) name: TensorName,
    pub(super) shape: &'s [usize],
    pub(super) dtype: DType,
    /// The value checks of a q8 tensor.
    pub(super) kind: Option<Q8Kind>,
}

/// Calls its argument once per expected tensor, in file order.
pub(super) type Specs<'f> = dyn Fn(&mut dyn FnMut(&FileSpec<'_>)) + 'f;

fn spec_of<R>(specs: &Specs<'_>, name: &str, f: impl FnOnce(&FileSpec<'_>) -> R) -> Option<R> {
    let mut f = Some(f);
    let mut out = None;
    specs(&mut |s| {
        if s.name.as_str() == name
            && let Some(f) = f.take()
        {
            out = Some(f(s));
        }
    });
    out
}

/// Every entry is an expected tensor of the right dtype, shape and length, inside the data
/// section, overlapping no other, finite (and, in a q8 file, in its kind's range); and none is
/// missing.
pub(super) fn check_tensors(header: &Header<'_>, specs: &Specs<'_>) -> Result<(), WeightsError> {
    let data = header.data();
    let mut count = 0usize;
    for (i, t) in header.entries().enumerate() {
        let name = TensorName::truncated(t.name);
        // Names are known and distinct up to here, so `i` stays below the architecture's
        // tensor count: the scan of earlier entries is bounded by it, whatever the file holds.
        let kind = spec_of(specs, t.name, |spec| {
            check_one(&t, spec, data.len()).map(|()| spec.kind)
        })
        .ok_or(WeightsError::UnexpectedTensor { name })?;
        for u in header.entries().take(i) {
            if u.name == t.name {
                return Err(WeightsError::DuplicateTensor { name });
            }
        }
        let kind = kind?;
        for u in header.entries().take(i) {
            if t.start < t.end && u.start < u.end && t.start < u.end && u.start < t.end {
                return Err(WeightsError::Overlap {
                    name,
                    other: TensorName::truncated(u.name),
                });
            }
        }
        // In bounds (checked above), so the conversions and the slice succeed.
        let bytes = usize::try_from(t.start)
            .ok()
            .zip(usize::try_from(t.end).ok())
            .and_then(|(s, e)| data.get(s..e))
            .unwrap_or(&[]);
        if let Some(index) = first_non_finite(t.dtype, bytes) {
            return Err(WeightsError::NonFinite { name, index });
        }
        if let Some(kind) = kind
            && let Some((index, what)) = first_out_of_range(kind, t.shape, bytes)
        {
            return Err(WeightsError::Q8Value { name, index, what });
        }
        count += 1;
    }
    let mut missing = None;
    specs(&mut |s| {
        if missing.is_none() && !header.entries().any(|t| t.name == s.name.as_str()) {
            missing = Some(s.name);
        }
    });
    match missing {
        Some(name) => Err(WeightsError::MissingTensor { name }),
        None => {
            let mut expected = 0;
            specs(&mut |_| expected += 1);
            debug_assert_eq!(count, expected);
            Ok(())
        }
    }
}

/// Whether a ResNet-18's integer accumulators provably fit `i32` on `side x side` input, and
/// its pooled sums the norm's input range (`FC_OUT_MAX`).
const fn resnet_q8_fits(r: &ResNetArch, side: usize) -> bool {
    const fn fits(l: ConvLayer) -> bool {
        (l.in_channels * l.kernel * l.kernel) as u64 * 255 * 127 <= i32::MAX as u64
    }
    if !fits(r.stem) {
        return false;
    }
    let mut side = ResNetArch::pool_out_size(r.stem.out_size(side));
    let mut stage = 0;
    while stage < 4 {
        let mut j = 0;
        while j < r.blocks[stage] {
            let b = r.block(stage, j);
            if !fits(b.conv1) || !fits(b.conv2) {
                return false;
            }
            side = b.conv1.out_size(side);
            j += 1;
        }
        stage += 1;
    }
    (side * side) as u64 * 255 <= FC_OUT_MAX as u64 && r.feature_dim() <= 512
}

/// Whether the integer kernels' accumulators provably fit `i32` for `arch` (see
/// [`crate::weights::q8`]): every preset does.
const fn q8_fits(arch: &ModelArch) -> bool {
    const I32: u64 = i32::MAX as u64;
    let h = arch.lstm.hidden as u64;
    let lstm_fits = arch.lstm.input_dim as u64 * 127 * 127 <= I32 && h * 127 * 32767 <= I32;
    if let Some(r) = arch.context_resnet()
        && !resnet_q8_fits(&r, arch.obs_size)
    {
        return false;
    }
    let (convs, feature_dim) = match arch.encoder {
        EncoderArch::Conv { convs, feature_dim } => (convs, feature_dim),
        EncoderArch::ResNet18(r) => return lstm_fits && resnet_q8_fits(&r, arch.obs_size),
    };
    let mut i = 0;
    while i < convs.num_layers() {
        let l = convs.layer(i);
        if (l.in_channels * l.kernel * l.kernel) as u64 * 255 * 127 > I32 {
            return false;
        }
        i += 1;
    }
    // The context: the same bound per convolution, pooled sums within the norm's input range
    // (`FC_OUT_MAX`) and at most 512 of them.
    if let Some(ctx) = arch.context_convs() {
        let mut i = 0;
        while i < ctx.num_layers() {
            let l = ctx.layer(i);
            if (l.in_channels * l.kernel * l.kernel) as u64 * 255 * 127 > I32 {
                return false;
            }
            i += 1;
        }
        let side = ctx.out_size(arch.obs_size) as u64;
        if side * side * 255 > FC_OUT_MAX as u64 || ctx.out_channels() > 512 {
            return false;
        }
    }
    convs.flat_dim(arch.obs_size) as u64 * 255 * 127 <= I32 && lstm_fits && feature_dim <= 512
}

/// The first element of a q8 tensor outside its kind's range, with what the range is.
fn first_out_of_range(kind: Q8Kind, shape: Shape, bytes: &[u8]) -> Option<(usize, &'static str)> {
    let i32s = || {
        bytes
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    match kind {
        Q8Kind::Weight => bytes
            .iter()
            .position(|&b| b as i8 == i8::MIN)
            .map(|i| (i, "i8 weight -128 (the range is -127..=127)")),
        Q8Kind::Bias => None,
        Q8Kind::Requant => {
            let width = shape.dims().get(1).copied().unwrap_or(2) as usize;
            i32s().enumerate().find_map(|(i, v)| {
                let shift = i % width == width - 1;
                if shift && !(SHIFT_RANGE.0..=SHIFT_RANGE.1).contains(&v) {
                    Some((i, "requant shift outside 1..=62"))
                } else if !shift && v < 0 {
                    Some((i, "negative requant multiplier"))
                } else {
                    None
                }
            })
        }
        Q8Kind::Eps => bytes
            .chunks_exact(8)
            .position(|b| {
                let v = i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
                !(0..=1i64 << 62).contains(&v)
            })
            .map(|i| (i, "layer-norm eps outside 0..=2^62")),
        Q8Kind::Scale => bytes
            .chunks_exact(4)
            .position(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) <= 0.0)
            .map(|i| (i, "scale not positive")),
    }
}

fn check_one(t: &TensorInfo<'_>, spec: &FileSpec<'_>, data_len: usize) -> Result<(), WeightsError> {
    let (name, dtype) = (spec.name, spec.dtype);
    if t.dtype != dtype {
        return Err(WeightsError::Dtype {
            name,
            found: t.dtype,
            expected: dtype,
        });
    }
    let expected_shape = Shape::new(spec.shape);
    if t.shape != expected_shape {
        return Err(WeightsError::Shape {
            name,
            found: t.shape,
            expected: expected_shape,
        });
    }
    // The shape equals the architecture's, so this product is small and exact.
    let elements: usize = spec.shape.iter().product();
    let expected = (elements as u64).saturating_mul(dtype.size() as u64);
    let bytes = t.end.saturating_sub(t.start);
    if t.end < t.start || bytes != expected {
        return Err(WeightsError::DataLength {
            name,
            bytes,
            expected,
        });
    }
    if t.end > data_len as u64 {
        return Err(WeightsError::OutOfBounds {
            name,
            start: t.start,
            end: t.end,
            data_len,
        });
    }
    Ok(())
}

fn first_non_finite(dtype: DType, bytes: &[u8]) -> Option<usize> {
    match dtype {
        DType::F32 => bytes
            .chunks_exact(4)
            .position(|b| !f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite()),
        // Exponent bits all set: infinity or NaN.
        DType::F16 => bytes
            .chunks_exact(2)
            .position(|b| u16::from_le_bytes([b[0], b[1]]) & 0x7c00 == 0x7c00),
        _ => None,
    }
}
