//! Stored element types: how a weight is read from little-endian bytes into an f32.

/// A stored element type.
pub(crate) trait Elem {
    /// Bytes per element.
    const SIZE: usize;
    /// The element at the start of `b` (`b` holds at least `SIZE` bytes).
    fn load(b: &[u8]) -> f32;
    /// `L` consecutive elements from `b` (`b` holds `L * SIZE` bytes), written so that the
    /// compiler turns it into vector loads (and, for `F16`, vector conversion). Used by the
    /// portable kernel only.
    fn load_block<const L: usize>(b: &[u8]) -> [f32; L];
}

/// `F32` storage.
pub(crate) struct F32;
/// `F16` storage (converted on use).
pub(crate) struct F16;

impl Elem for F32 {
    const SIZE: usize = 4;
    #[inline(always)]
    fn load(b: &[u8]) -> f32 {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    #[inline(always)]
    fn load_block<const L: usize>(b: &[u8]) -> [f32; L] {
        let mut out = [0.0; L];
        for (v, c) in out.iter_mut().zip(b.chunks_exact(4)) {
            *v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
        out
    }
}

impl Elem for F16 {
    const SIZE: usize = 2;
    #[inline(always)]
    fn load(b: &[u8]) -> f32 {
        f16_to_f32(u16::from_le_bytes([b[0], b[1]]))
    }
    #[inline(always)]
    fn load_block<const L: usize>(b: &[u8]) -> [f32; L] {
        let mut out = [0.0; L];
        for (v, c) in out.iter_mut().zip(b.chunks_exact(2)) {
            *v = f16_to_f32(u16::from_le_bytes([c[0], c[1]]));
        }
        out
    }
}

/// A finite binary16 as f32, exactly, without branches (so it vectorizes): move exponent and
/// mantissa into place and rescale by 2^112, which also turns subnormal halves into the right
/// normal floats; then the sign. Infinities and NaNs (refused at load) come out wrong.
#[inline(always)]
pub(crate) fn f16_to_f32(h: u16) -> f32 {
    const TWO_POW_112: f32 = f32::from_bits(0x7780_0000);
    let magnitude = f32::from_bits(u32::from(h & 0x7fff) << 13) * TWO_POW_112;
    f32::from_bits(magnitude.to_bits() | (u32::from(h & 0x8000) << 16))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_conversion_matches_half_on_every_finite_value() {
        for h in 0..=u16::MAX {
            let reference = half::f16::from_bits(h);
            if reference.is_finite() {
                assert_eq!(
                    f16_to_f32(h).to_bits(),
                    reference.to_f32().to_bits(),
                    "{h:#06x}"
                );
            }
        }
    }
}
