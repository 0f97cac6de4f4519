//! Middlebury `.flo` optical-flow files (Baker et al., "A Database and Evaluation
//! Methodology for Optical Flow", IJCV 2011; the format of the Middlebury and Sintel
//! benchmarks): the float tag 202021.25 ("PIEH"), width and height as 32-bit integers,
//! then `(u, v)` float pairs row by row, all little-endian.

use std::io::{Read, Write};

use super::FlowError;
use crate::frame::FlowField;

/// The tag every `.flo` file starts with.
pub const FLO_TAG: f32 = 202_021.25;

/// Largest flow field [`read_flo`] accepts, pixels (2^26: 512 MiB of flow), so a
/// corrupt header cannot make it allocate without bound.
pub const MAX_FLO_PIXELS: usize = 1 << 26;

/// Writes `flow` as a Middlebury `.flo` stream.
pub fn write_flo<W: Write>(mut writer: W, flow: &FlowField) -> Result<(), FlowError> {
    let (w, h) = (flow.width, flow.height);
    if w.checked_mul(h) != Some(flow.data.len()) {
        return Err(FlowError::MalformedImage {
            width: w,
            height: h,
            len: flow.data.len(),
        });
    }
    if flow.is_empty() {
        return Err(FlowError::EmptyImage {
            width: w,
            height: h,
        });
    }
    let (wi, hi) = match (i32::try_from(w), i32::try_from(h)) {
        (Ok(wi), Ok(hi)) => (wi, hi),
        _ => {
            return Err(FlowError::InvalidFlo(format!(
                "{w}x{h} does not fit the 32-bit size fields"
            )))
        }
    };
    let mut bytes = Vec::with_capacity(12 + 8 * flow.len());
    bytes.extend_from_slice(&FLO_TAG.to_le_bytes());
    bytes.extend_from_slice(&wi.to_le_bytes());
    bytes.extend_from_slice(&hi.to_le_bytes());
    for [u, v] in &flow.data {
        bytes.extend_from_slice(&u.to_le_bytes());
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    writer.write_all(&bytes)?;
    Ok(())
}

/// Reads a Middlebury `.flo` stream; checks the tag and the sizes (positive, at most
/// [`MAX_FLO_PIXELS`]) before allocating, and that the data is complete.
pub fn read_flo<R: Read>(mut reader: R) -> Result<FlowField, FlowError> {
    let mut header = [0u8; 12];
    reader.read_exact(&mut header)?;
    let word = |i: usize| [header[i], header[i + 1], header[i + 2], header[i + 3]];
    let tag = f32::from_le_bytes(word(0));
    if tag != FLO_TAG {
        return Err(FlowError::InvalidFlo(format!(
            "tag {tag} is not {FLO_TAG} (not a .flo file, or big-endian)"
        )));
    }
    let (wi, hi) = (i32::from_le_bytes(word(4)), i32::from_le_bytes(word(8)));
    let too_big = || FlowError::InvalidFlo(format!("size {wi}x{hi} is out of range"));
    let (w, h) = match (usize::try_from(wi), usize::try_from(hi)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => (w, h),
        _ => return Err(too_big()),
    };
    let pixels = w
        .checked_mul(h)
        .filter(|&n| n <= MAX_FLO_PIXELS)
        .ok_or_else(too_big)?;
    // Read through `take` so a truncated stream allocates only what it holds.
    let want = 8 * pixels as u64;
    let mut bytes = Vec::new();
    reader.by_ref().take(want).read_to_end(&mut bytes)?;
    if bytes.len() as u64 != want {
        return Err(FlowError::InvalidFlo(format!(
            "{} bytes of flow data, {want} expected for {w}x{h}",
            bytes.len()
        )));
    }
    let data = bytes
        .chunks_exact(8)
        .map(|c| {
            [
                f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
                f32::from_le_bytes([c[4], c[5], c[6], c[7]]),
            ]
        })
        .collect();
    Ok(FlowField {
        width: w,
        height: h,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_flow() -> FlowField {
        let data = (0..12)
            .map(|i| [i as f32 * 0.5 - 2.0, -(i as f32) * 1.25])
            .collect();
        FlowField::from_vec(4, 3, data).unwrap()
    }

    #[test]
    fn write_then_read_is_the_identity() {
        // Proves the round trip is bit-exact, NaN (unknown flow) included.
        let mut flow = sample_flow();
        flow.data[5] = [f32::NAN, 1e10];
        let mut bytes = Vec::new();
        write_flo(&mut bytes, &flow).unwrap();
        assert_eq!(bytes.len(), 12 + 8 * 12);
        let back = read_flo(bytes.as_slice()).unwrap();
        assert_eq!((back.width, back.height), (4, 3));
        for (a, b) in back.data.iter().zip(&flow.data) {
            assert_eq!(a[0].to_bits(), b[0].to_bits());
            assert_eq!(a[1].to_bits(), b[1].to_bits());
        }
    }

    #[test]
    fn the_header_is_middleburys() {
        // Proves the byte layout: "PIEH" tag, then little-endian width and height.
        let mut bytes = Vec::new();
        write_flo(&mut bytes, &sample_flow()).unwrap();
        assert_eq!(&bytes[..4], b"PIEH");
        assert_eq!(&bytes[4..12], &[4, 0, 0, 0, 3, 0, 0, 0]);
        assert_eq!(&bytes[12..16], &(-2.0f32).to_le_bytes());
    }

    #[test]
    fn invalid_streams_are_rejected() {
        // Proves a wrong tag, absurd or non-positive sizes, and truncated data are
        // errors; the huge header is rejected before any allocation of its size.
        let mut good = Vec::new();
        write_flo(&mut good, &sample_flow()).unwrap();
        let mut bad_tag = good.clone();
        bad_tag[0] ^= 1;
        assert!(matches!(
            read_flo(bad_tag.as_slice()),
            Err(FlowError::InvalidFlo(_))
        ));
        for (w, h) in [(0i32, 3i32), (-4, 3), (1 << 20, 1 << 20), (i32::MAX, 2)] {
            let mut b = good.clone();
            b[4..8].copy_from_slice(&w.to_le_bytes());
            b[8..12].copy_from_slice(&h.to_le_bytes());
            assert!(
                matches!(read_flo(b.as_slice()), Err(FlowError::InvalidFlo(_))),
                "{w}x{h}"
            );
        }
        let truncated = &good[..good.len() - 1];
        assert!(matches!(read_flo(truncated), Err(FlowError::InvalidFlo(_))));
        assert!(matches!(read_flo(&good[..7]), Err(FlowError::Io(_))));
    }

    #[test]
    fn malformed_or_empty_fields_are_not_written() {
        // Proves write_flo refuses planes it could not describe correctly.
        let mut broken = sample_flow();
        broken.data.pop();
        assert!(matches!(
            write_flo(Vec::new(), &broken),
            Err(FlowError::MalformedImage { .. })
        ));
        let empty = FlowField::filled(0, 5, [0.0, 0.0]);
        assert!(matches!(
            write_flo(Vec::new(), &empty),
            Err(FlowError::EmptyImage { .. })
        ));
    }
}
