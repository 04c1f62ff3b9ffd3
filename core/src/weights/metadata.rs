//! The `__metadata__` of a weight file: format version, precision, and the architecture.
//!
//! [`for_each_metadata`] is the one list of required keys and their values: the export tool
//! writes exactly what it yields, the loader checks exactly that (extra keys are allowed and
//! ignored, e.g. a training run's name).

use super::WeightsError;
use super::header::{DType, Header};
use super::text::Text;
use crate::model::{ContextEncoderKind, EncoderArch, ModelArch, Preset, Variant};
use core::fmt::{self, Write};

/// Version of the weight-file format this core reads (metadata key `format_version`).
pub const FORMAT_VERSION: u32 = 1;

/// Numeric precision of the stored weights (metadata key `precision`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Precision {
    /// Every tensor `F32`.
    F32,
    /// Every tensor `F16` (half storage, f32 arithmetic).
    F16,
    /// Integer fixed point: `i8` weights, integer activations (see [`crate::weights::q8`]).
    Q8,
}

impl Precision {
    /// Every precision.
    pub const ALL: [Precision; 3] = [Precision::F32, Precision::F16, Precision::Q8];

    /// The name in metadata (`f32`, `f16`, `q8`).
    pub const fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F16 => "f16",
            Precision::Q8 => "q8",
        }
    }

    /// The precision of that name, if any.
    pub fn from_name(name: &str) -> Option<Precision> {
        Precision::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The dtype every tensor has at this precision (`None` for `q8`, which mixes them).
    pub const fn dtype(self) -> Option<DType> {
        match self {
            Precision::F32 => Some(DType::F32),
            Precision::F16 => Some(DType::F16),
            Precision::Q8 => None,
        }
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Key of the format version.
pub const KEY_FORMAT_VERSION: &str = "format_version";
/// Key of the precision.
pub const KEY_PRECISION: &str = "precision";
/// Key of the preset name.
pub const KEY_PRESET: &str = "preset";
/// Key of the variant name.
pub const KEY_VARIANT: &str = "variant";

fn number(n: usize) -> Text {
    let mut t = Text::EMPTY;
    let _ = write!(t, "{n}");
    t
}

/// The encoder as one string: `conv:32k8s4p0,64k4s2p0` (out channels, kernel, stride, padding
/// per layer; the input has `obs_channels`) or `resnet18`.
pub fn encoder_description(arch: &ModelArch) -> Text {
    let mut t = Text::EMPTY;
    match arch.encoder {
        EncoderArch::Conv { convs, .. } => {
            let _ = t.write_str("conv:");
            for (i, l) in convs.layers().iter().enumerate() {
                let sep = if i > 0 { "," } else { "" };
                let _ = write!(
                    t,
                    "{sep}{}k{}s{}p{}",
                    l.out_channels, l.kernel, l.stride, l.padding
                );
            }
        }
        EncoderArch::ResNet18(_) => {
            let _ = t.write_str("resnet18");
        }
    }
    t
}

/// Every required metadata key with its value for `arch` at `precision`, in a fixed order:
/// `format_version`, `precision`, `preset`, `variant`, `encoder`, `context_encoder` (only for a
/// `cawm` agent whose context encoder is not its preset's), then the dimensions
/// (`obs_channels`, `obs_size`, `feature_dim`, `action_embed_dim`, `context_dim`,
/// `num_actions`, `hidden`, `predictor_hidden`, `horizon`), all as decimal strings.
pub fn for_each_metadata(
    arch: &ModelArch,
    precision: Precision,
    mut f: impl FnMut(&'static str, &str),
) {
    f(KEY_FORMAT_VERSION, number(FORMAT_VERSION as usize).as_str());
    f(KEY_PRECISION, precision.name());
    f(KEY_PRESET, arch.preset.name());
    f(KEY_VARIANT, arch.variant.name());
    f("encoder", encoder_description(arch).as_str());
    if arch.variant == Variant::Cawm && arch.context_encoder != ContextEncoderKind::Preset {
        f(
            ContextEncoderKind::METADATA_KEY,
            arch.context_encoder.name(),
        );
    }
    for (key, value) in [
        ("obs_channels", arch.obs_channels),
        ("obs_size", arch.obs_size),
        ("feature_dim", arch.feature_dim()),
        ("action_embed_dim", arch.action_embed_dim),
        ("context_dim", arch.context_dim),
        ("num_actions", arch.num_actions),
        ("hidden", arch.lstm.hidden),
        ("predictor_hidden", arch.predictor_hidden),
        ("horizon", arch.horizon),
    ] {
        f(key, number(value).as_str());
    }
}

fn required<'a>(header: &Header<'a>, key: &'static str) -> Result<&'a str, WeightsError> {
    header
        .metadata(key)
        .ok_or(WeightsError::MissingMetadata { key })
}

fn mismatch(key: &'static str, found: &str, expected: &str) -> WeightsError {
    WeightsError::Metadata {
        key,
        found: Text::new(found),
        expected: Text::new(expected),
    }
}

/// Read the version, precision, preset and variant; check them against `expected` when given,
/// then every other key against the architecture they imply.
pub(crate) fn check(
    header: &Header<'_>,
    expected: Option<&ModelArch>,
) -> Result<(ModelArch, Precision), WeightsError> {
    let version = required(header, KEY_FORMAT_VERSION)?;
    let want = number(FORMAT_VERSION as usize);
    if version != want.as_str() {
        return Err(mismatch(KEY_FORMAT_VERSION, version, want.as_str()));
    }
    let p = required(header, KEY_PRECISION)?;
    let precision = Precision::from_name(p).ok_or(mismatch(KEY_PRECISION, p, "f32 | f16 | q8"))?;
    let p = required(header, KEY_PRESET)?;
    let v = required(header, KEY_VARIANT)?;
    let arch = match expected {
        Some(arch) => {
            if p != arch.preset.name() {
                return Err(mismatch(KEY_PRESET, p, arch.preset.name()));
            }
            if v != arch.variant.name() {
                return Err(mismatch(KEY_VARIANT, v, arch.variant.name()));
            }
            *arch
        }
        None => {
            let preset =
                Preset::from_name(p).ok_or(mismatch(KEY_PRESET, p, "tiny | small | paper"))?;
            let variant = Variant::from_name(v).ok_or(mismatch(
                KEY_VARIANT,
                v,
                "cawm | byol | oracle | noise",
            ))?;
            let kind = match header.metadata(ContextEncoderKind::METADATA_KEY) {
                None => ContextEncoderKind::Preset,
                Some(name) => ContextEncoderKind::parse(name).ok_or(mismatch(
                    ContextEncoderKind::METADATA_KEY,
                    name,
                    "preset | efficientnet-lite0 | efficientnet-lite0@224",
                ))?,
            };
            ModelArch::new(preset, variant).with_context_encoder(kind)
        }
    };
    // Absent means the preset's; a variant without a context encoder names none.
    let found = header
        .metadata(ContextEncoderKind::METADATA_KEY)
        .unwrap_or(ContextEncoderKind::Preset.name());
    let want = match arch.variant {
        Variant::Cawm => arch.context_encoder.name(),
        _ => ContextEncoderKind::Preset.name(),
    };
    if found != want {
        return Err(mismatch(ContextEncoderKind::METADATA_KEY, found, want));
    }
    let mut result = Ok(());
    for_each_metadata(&arch, precision, |key, want| {
        if result.is_err() {
            return;
        }
        result = match header.metadata(key) {
            None => Err(WeightsError::MissingMetadata { key }),
            Some(found) if found != want => Err(mismatch(key, found, want)),
            Some(_) => Ok(()),
        };
    });
    result.map(|()| (arch, precision))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_encoder_is_described_layer_by_layer() {
        let arch = ModelArch::new(Preset::Small, Variant::Byol);
        assert_eq!(
            encoder_description(&arch).as_str(),
            "conv:32k8s4p0,64k4s2p0,64k3s1p0"
        );
        let mut n = 0;
        for_each_metadata(&arch, Precision::F16, |k, v| {
            n += 1;
            if k == "hidden" {
                assert_eq!(v, "256");
            }
            if k == KEY_PRECISION {
                assert_eq!(v, "f16");
            }
        });
        assert_eq!(n, 14);
    }
}
