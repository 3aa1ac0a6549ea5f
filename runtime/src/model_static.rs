//! Models without a file: the building blocks of generated source (`cop-codegen rust`) and a
//! checked constructor from separate tensors (the C API's static weights).
//!
//! A generated model is a `static` [`Model`] built by [`Model::from_static_parts`] from
//! `static` tensors with exact dims: no parsing, no CRC, no table walk at boot, and the view
//! itself sits in flash. The `const fn`s here turn the generated literals into the types the
//! runtime reads (the spec's fixed-capacity vectors, little-endian tensor bytes), so the
//! generated source needs no dependency but `runtime`.
//!
//! [`from_parts`] is the checked counterpart for tensors that arrive as separate buffers (a
//! C header's arrays): it applies the spec, table and value rules of `docs/FORMAT.md` to each
//! tensor, skipping only what belongs to the file container (header, CRC, offsets).

use heapless::{String, Vec};

use crate::model::{
    for_each_tensor, tensor_count, ActQuant, DenseView, Model, ModelError, TensorSpec, MAX_SPEC_LEN,
};
use crate::spec::{ActPoint, Layer, MergeEntry, MergeTable, Spec, MAX_MAP_NAME, MAX_MSG_ELEMS};

#[cfg(target_endian = "big")]
compile_error!("model tensors are little-endian; static models assume a little-endian target");

/// The spec's map name from its UTF-8 bytes. Fails to compile (const evaluation panics) if
/// the name is longer than [`MAX_MAP_NAME`] or not UTF-8.
pub const fn map_name<const M: usize>(bytes: [u8; M]) -> String<MAX_MAP_NAME> {
    assert!(M <= MAX_MAP_NAME, "map name too long");
    assert!(
        core::str::from_utf8(&bytes).is_ok(),
        "map name is not UTF-8"
    );
    // SAFETY: the bytes were checked to be UTF-8 just above.
    unsafe { String::from_utf8_unchecked(Vec::from_array(bytes)) }
}

/// The spec's message clip table from an array of exactly `M` clips.
pub const fn clip_table<const M: usize>(clips: [f32; M]) -> Vec<f32, MAX_MSG_ELEMS> {
    Vec::from_array(clips)
}

/// The spec's COP merge table from an array of exactly `S` entries (`S <= MAX_EGO`, checked
/// at compile time).
pub const fn merge_table<const S: usize>(entries: [MergeEntry; S]) -> MergeTable {
    MergeTable::from_array(entries)
}

/// Little-endian bytes of `N` i32 values; `B` must be `4 * N` (checked at compile time when
/// used in a `static`).
pub const fn le_i32<const N: usize, const B: usize>(values: &[i32; N]) -> [u8; B] {
    assert!(B == 4 * N, "byte length must be 4 * N");
    let mut out = [0u8; B];
    let mut i = 0;
    while i < N {
        let b = values[i].to_le_bytes();
        out[4 * i] = b[0];
        out[4 * i + 1] = b[1];
        out[4 * i + 2] = b[2];
        out[4 * i + 3] = b[3];
        i += 1;
    }
    out
}

/// Little-endian bytes of `N` f32 values; `B` must be `4 * N` (checked at compile time when
/// used in a `static`).
pub const fn le_f32<const N: usize, const B: usize>(values: &[f32; N]) -> [u8; B] {
    assert!(B == 4 * N, "byte length must be 4 * N");
    let mut out = [0u8; B];
    let mut i = 0;
    while i < N {
        let b = values[i].to_le_bytes();
        out[4 * i] = b[0];
        out[4 * i + 1] = b[1];
        out[4 * i + 2] = b[2];
        out[4 * i + 3] = b[3];
        i += 1;
    }
    out
}

/// Decodes and validates a spec section (the postcard bytes of a model file's spec): the spec
/// phase of [`Model::new_checked`].
pub fn decode_spec(bytes: &[u8]) -> Result<Spec, ModelError> {
    if bytes.is_empty() || bytes.len() > MAX_SPEC_LEN {
        return Err(ModelError::HeaderField("spec_len"));
    }
    let (spec, rest) =
        postcard::take_from_bytes::<Spec>(bytes).map_err(|_| ModelError::SpecDecode)?;
    if !rest.is_empty() {
        return Err(ModelError::SpecDecode);
    }
    spec.validate().map_err(ModelError::Spec)?;
    Ok(spec)
}

/// Builds a checked model from a spec and its tensors in canonical order
/// ([`for_each_tensor`]; [`tensor_count`] of them, `ModelError::TableCount` otherwise), each
/// the little-endian payload the file would hold. Every tensor's length must match its dims
/// (`ModelError::TableEntry { index }`) and its values must pass the value rules
/// (`ModelError::Value { index }`); the spec is validated first.
pub fn from_parts<'a>(spec: Spec, tensors: &[&'a [u8]]) -> Result<Model<'a>, ModelError> {
    spec.validate().map_err(ModelError::Spec)?;
    let want = tensor_count(&spec);
    if tensors.len() != want {
        return Err(ModelError::TableCount {
            got: tensors.len(),
            want,
        });
    }
    let quant = spec.quant;
    let mut layers = [DenseView::default(); Layer::COUNT];
    let mut act = [ActQuant {
        scale: 1.0,
        zero_point: 0,
    }; ActPoint::COUNT];
    let mut index = 0usize;
    let mut err = None;
    for_each_tensor(&spec, |t| {
        if err.is_none() {
            let data = tensors.get(index).copied().unwrap_or(&[]);
            if let Err(e) = check_part(quant, index, &t, data, &mut layers, &mut act) {
                err = Some(e);
            }
        }
        index += 1;
    });
    if let Some(e) = err {
        return Err(e);
    }
    Ok(Model::from_static_parts(spec, layers, act))
}

fn check_part<'a>(
    quant: crate::spec::QuantScheme,
    index: usize,
    t: &TensorSpec,
    data: &'a [u8],
    layers: &mut [DenseView<'a>; Layer::COUNT],
    act: &mut [ActQuant; ActPoint::COUNT],
) -> Result<(), ModelError> {
    if data.len() != t.byte_len() {
        return Err(ModelError::TableEntry { index });
    }
    crate::model::attach_tensor(quant, index, t, data, layers, act)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{spec_1o_10b, MsgBits};
    use crate::testing::build_random_model;
    use std::vec::Vec as StdVec;

    #[test]
    fn const_helpers() {
        const NAME: String<MAX_MAP_NAME> = map_name(*b"tiny");
        assert_eq!(NAME.as_str(), "tiny");
        const B: [u8; 8] = le_i32::<2, 8>(&[1, -2]);
        assert_eq!(B, [1, 0, 0, 0, 0xFE, 0xFF, 0xFF, 0xFF]);
        const F: [u8; 4] = le_f32::<1, 4>(&[1.0]);
        assert_eq!(F, 1.0f32.to_le_bytes());
        assert_eq!(clip_table([0.5, 2.0]).as_slice(), &[0.5, 2.0]);
    }

    #[test]
    fn from_parts_equals_parsed_and_rejects_bad_values() {
        let spec = spec_1o_10b(8, MsgBits::Eight, 1.0);
        let (bytes, _) = build_random_model(&spec, 7);
        let parsed = Model::new_checked(&bytes).unwrap();
        let parts: StdVec<&[u8]> = parsed.tensors().map(|t| t.bytes).collect();
        let arr: [&[u8]; crate::model::TENSOR_COUNT] = parts.clone().try_into().unwrap();
        let spec_bytes =
            &bytes[32..32 + u32::from_le_bytes(bytes[16..20].try_into().unwrap()) as usize];
        let decoded = decode_spec(spec_bytes).unwrap();
        assert_eq!(&decoded, parsed.spec());
        let m = from_parts(decoded.clone(), &arr).unwrap();
        for l in Layer::ALL {
            let (a, b) = (m.layer(l), parsed.layer(l));
            assert_eq!((a.rows, a.cols, a.weight), (b.rows, b.cols, b.weight));
            assert_eq!((a.bias, a.scale), (b.bias, b.scale));
            assert_eq!((a.multiplier, a.shift), (b.multiplier, b.shift));
        }
        // Short tensor 3, then an out-of-range shift (tensor 3 is LopEnc1's shift).
        let mut bad = arr;
        bad[3] = &parts[3][..4];
        assert_eq!(
            from_parts(decoded.clone(), &bad).err(),
            Some(ModelError::TableEntry { index: 3 })
        );
        let mut shift = parts[3].to_vec();
        shift[..4].copy_from_slice(&40i32.to_le_bytes());
        let mut bad = arr;
        bad[3] = &shift;
        assert_eq!(
            from_parts(decoded, &bad).err(),
            Some(ModelError::Value { index: 3 })
        );
        assert_eq!(
            decode_spec(&[]).err(),
            Some(ModelError::HeaderField("spec_len"))
        );
    }
}
