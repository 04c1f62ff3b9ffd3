//! Region sizes shared by the f32 workspace layout ([`super::workspace`]) and the q8 one
//! ([`super::q8`]): both import from here, and neither from the other's sizing.

use crate::model::{ConvStack, ResNetArch};

/// `max` in a `const fn` (shared by the f32 and q8 layouts).
pub(crate) const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

/// The largest regions a conv stack needs, in elements, folded into `r`: `[even, odd,
/// patches, wide]` (outputs of even- and odd-numbered layers, the im2col patches of one output
/// row, and `wide_rows` rows of one layer's weights). Shared by the f32 and q8 layouts, and by
/// the observation and the context encoders, which use the same regions one after the other.
pub(crate) const fn conv_regions(
    convs: ConvStack,
    obs_size: usize,
    wide_rows: usize,
    mut r: [usize; 4],
) -> [usize; 4] {
    let mut side = obs_size;
    let mut i = 0;
    while i < convs.num_layers() {
        let l = convs.layer(i);
        let os = l.out_size(side);
        let out = l.out_channels * os * os;
        let patch = l.in_channels * l.kernel * l.kernel;
        r[i % 2] = max(r[i % 2], out);
        r[2] = max(r[2], os * patch);
        r[3] = max(r[3], wide_rows * patch);
        side = os;
        i += 1;
    }
    r
}

/// A ResNet-18's regions (`nn::resnet::regions`) folded into `r`: its scratch in the even
/// region, its block-input map in the odd one, its patches in the patches region, which holds
/// `patches_per_element` patch values per element (f32: 1, and room to widen f16 weight rows
/// after the patches; q8: 2, bytes in an `i16` scratch).
pub(crate) const fn resnet_regions(
    resnet: &ResNetArch,
    obs_size: usize,
    patches_per_element: usize,
    mut r: [usize; 4],
) -> [usize; 4] {
    let [scratch, map, patches, widened] = crate::nn::resnet::regions(resnet, obs_size);
    r[0] = max(r[0], scratch);
    r[1] = max(r[1], map);
    let patches = if patches_per_element == 1 {
        patches + widened
    } else {
        patches.div_ceil(patches_per_element)
    };
    r[2] = max(r[2], patches);
    r
}
