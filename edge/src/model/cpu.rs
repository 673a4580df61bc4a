//! Storage access shared by the model's hand-written CPU ops (sampler, convolution, pooling,
//! bias + ReLU): the contiguous slice a layout describes, checked, with the op named in errors.

use candle_core::{backend::BackendStorage, CpuStorage, Layout, Result, WithDType};

/// The elements of `s` that the contiguous layout `l` covers; an error naming `op` if the
/// layout is strided or reaches past the storage.
pub(crate) fn contiguous<'a, F: WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &str,
) -> Result<&'a [F]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        candle_core::bail!("{op}: inputs must be contiguous");
    };
    let all = s.as_slice::<F>()?;
    all.get(start..end).ok_or_else(|| {
        candle_core::Error::Msg(format!("{op}: layout out of bounds ({:?})", s.dtype()))
    })
}
