//! Decoding `sensor_msgs/msg/Image` and `CompressedImage` bodies into frame planes,
//! checking declared sizes against the data before anything is allocated.

use image::ImageFormat;

use super::ros::{CompressedImage, Image};
use crate::frame::{sanitize_depth_m, ColorImage, DepthImage, Plane};

/// Largest width or height rigidflow accepts, pixels (a declared size above it is an
/// error, not an allocation).
pub const MAX_SIDE_PX: u32 = 16_384;

/// Why an image message could not be turned into a plane.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ImageDecodeError {
    /// The encoding is not one rigidflow reads for this kind of image.
    #[error("unsupported {kind} encoding `{encoding}`")]
    UnsupportedEncoding {
        /// "colour" or "depth".
        kind: &'static str,
        /// The encoding the message declares.
        encoding: String,
    },
    /// Declared width/height/step do not fit each other or the data.
    #[error("{0}")]
    BadSize(String),
    /// A compressed payload did not decode.
    #[error("cannot decode {format} payload: {detail}")]
    Compressed {
        /// The message's `format` field.
        format: String,
        /// What the decoder said.
        detail: String,
    },
}

/// Encodings read as colour.
pub const COLOR_ENCODINGS: &[&str] = &["rgb8", "bgr8", "rgba8", "bgra8", "mono8"];
/// Encodings read as depth.
pub const DEPTH_ENCODINGS: &[&str] = &["16UC1", "mono16", "32FC1"];

/// What an `Image` encoding says about the stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageKind {
    /// A colour (or grey) image.
    Color,
    /// A depth image.
    Depth,
    /// Neither (flow, masks, ...).
    Other,
}

/// Classifies an `Image` encoding string.
pub fn kind_of_encoding(encoding: &str) -> ImageKind {
    if COLOR_ENCODINGS.contains(&encoding) {
        ImageKind::Color
    } else if DEPTH_ENCODINGS.contains(&encoding) {
        ImageKind::Depth
    } else {
        ImageKind::Other
    }
}

fn check_layout(
    img: &Image,
    bytes_per_px: usize,
) -> Result<(usize, usize, usize), ImageDecodeError> {
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 {
        return Err(ImageDecodeError::BadSize(format!(
            "image is {w}×{h}: no pixels"
        )));
    }
    if w > MAX_SIDE_PX || h > MAX_SIDE_PX {
        return Err(ImageDecodeError::BadSize(format!(
            "image declares {w}×{h}, above the {MAX_SIDE_PX}-pixel limit per side"
        )));
    }
    let (w, h, step) = (w as usize, h as usize, img.step as usize);
    let row = w * bytes_per_px;
    if step < row {
        return Err(ImageDecodeError::BadSize(format!(
            "step {step} is shorter than a row of {w} pixels × {bytes_per_px} bytes = {row}"
        )));
    }
    // The last row needs only `row` bytes; rosbag2 writers always give step * height.
    let need = step * (h - 1) + row;
    if img.data.len() < need {
        return Err(ImageDecodeError::BadSize(format!(
            "{w}×{h} {} with step {step} needs {need} bytes, the message has {}",
            img.encoding,
            img.data.len()
        )));
    }
    Ok((w, h, step))
}

/// Decodes a colour `Image` (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) into RGB8,
/// honouring `step` padding.
pub fn decode_color(img: &Image) -> Result<ColorImage, ImageDecodeError> {
    let enc = img.encoding.as_ref();
    let (bpp, order): (usize, [usize; 3]) = match enc {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => {
            return Err(ImageDecodeError::UnsupportedEncoding {
                kind: "colour",
                encoding: other.to_string(),
            })
        }
    };
    let (w, h, step) = check_layout(img, bpp)?;
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &img.data[y * step..y * step + w * bpp];
        if enc == "rgb8" {
            // Already the frame layout: one copy of the row.
            data.extend_from_slice(bytemuck::cast_slice::<u8, [u8; 3]>(row));
        } else {
            data.extend(
                row.chunks_exact(bpp)
                    .map(|px| [px[order[0]], px[order[1]], px[order[2]]]),
            );
        }
    }
    Ok(Plane {
        width: w,
        height: h,
        data,
    })
}

/// Decodes a depth `Image`: `16UC1`/`mono16` millimetres or `32FC1` metres, either byte
/// order; NaN, inf, negative and 0 become 0 (invalid).
pub fn decode_depth(img: &Image) -> Result<DepthImage, ImageDecodeError> {
    let big = img.is_bigendian != 0;
    let enc = img.encoding.as_ref();
    let bpp = match enc {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        other => {
            return Err(ImageDecodeError::UnsupportedEncoding {
                kind: "depth",
                encoding: other.to_string(),
            })
        }
    };
    let (w, h, step) = check_layout(img, bpp)?;
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &img.data[y * step..y * step + w * bpp];
        if bpp == 2 {
            data.extend(row.chunks_exact(2).map(|b| {
                let mm = if big {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                };
                f32::from(mm) / 1000.0
            }));
        } else {
            data.extend(row.chunks_exact(4).map(|b| {
                let bytes = [b[0], b[1], b[2], b[3]];
                sanitize_depth_m(if big {
                    f32::from_be_bytes(bytes)
                } else {
                    f32::from_le_bytes(bytes)
                })
            }));
        }
    }
    Ok(Plane {
        width: w,
        height: h,
        data,
    })
}

fn compressed_format(msg: &CompressedImage) -> Result<ImageFormat, ImageDecodeError> {
    let f = msg.format.to_ascii_lowercase();
    if f.contains("png") {
        Ok(ImageFormat::Png)
    } else if f.contains("jpeg") || f.contains("jpg") {
        Ok(ImageFormat::Jpeg)
    } else {
        // An empty format: trust the payload's magic bytes.
        image::guess_format(&msg.data).map_err(|_| ImageDecodeError::UnsupportedEncoding {
            kind: "compressed",
            encoding: msg.format.to_string(),
        })
    }
}

fn decode_compressed(
    msg: &CompressedImage,
    payload: &[u8],
) -> Result<image::DynamicImage, ImageDecodeError> {
    let format = compressed_format(msg)?;
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(payload), format);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE_PX);
    limits.max_image_height = Some(MAX_SIDE_PX);
    limits.max_alloc = Some(super::reader::max_record_bytes() as u64);
    reader.limits(limits);
    reader.decode().map_err(|e| ImageDecodeError::Compressed {
        format: msg.format.to_string(),
        detail: e.to_string(),
    })
}

/// An 8-bit RGB plane from a decoded image of any colour type.
pub fn color_from_dynamic(img: image::DynamicImage) -> ColorImage {
    let rgb = img.into_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    Plane {
        width: w,
        height: h,
        data: bytemuck::cast_slice::<u8, [u8; 3]>(rgb.as_raw()).to_vec(),
    }
}

/// Decodes a JPEG or PNG `CompressedImage` as colour.
pub fn decode_compressed_color(msg: &CompressedImage) -> Result<ColorImage, ImageDecodeError> {
    Ok(color_from_dynamic(decode_compressed(msg, &msg.data)?))
}

/// Decodes a 16-bit PNG `CompressedImage` as depth in millimetres. The
/// `compressedDepth` form of image_transport (a 12-byte header before the PNG) is
/// recognised by its format string.
pub fn decode_compressed_depth(msg: &CompressedImage) -> Result<DepthImage, ImageDecodeError> {
    let payload: &[u8] = if msg.format.contains("compressedDepth") && msg.data.len() > 12 {
        &msg.data[12..]
    } else {
        &msg.data
    };
    let img = decode_compressed(msg, payload)?;
    let luma = match img {
        image::DynamicImage::ImageLuma16(l) => l,
        other => {
            return Err(ImageDecodeError::UnsupportedEncoding {
                kind: "depth",
                encoding: format!("{} holding {:?} pixels", msg.format, other.color()),
            })
        }
    };
    let (w, h) = (luma.width() as usize, luma.height() as usize);
    let data = luma
        .into_raw()
        .into_iter()
        .map(|mm| f32::from(mm) / 1000.0)
        .collect();
    Ok(Plane {
        width: w,
        height: h,
        data,
    })
}

/// Decodes a `32FC{N}` image (flow fields: N = 2, scene flow: N = 3; values kept as
/// they are, NaN included), either byte order.
pub fn decode_f32<const N: usize>(img: &Image) -> Result<Plane<[f32; N]>, ImageDecodeError> {
    let want = format!("32FC{N}");
    if img.encoding != want.as_str() {
        return Err(ImageDecodeError::UnsupportedEncoding {
            kind: "float",
            encoding: format!("{} (expected {want})", img.encoding),
        });
    }
    let (w, h, step) = check_layout(img, 4 * N)?;
    let big = img.is_bigendian != 0;
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &img.data[y * step..y * step + w * 4 * N];
        data.extend(row.chunks_exact(4 * N).map(|px| {
            let mut v = [0f32; N];
            for (c, out) in v.iter_mut().enumerate() {
                let b = [px[4 * c], px[4 * c + 1], px[4 * c + 2], px[4 * c + 3]];
                *out = if big {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                };
            }
            v
        }));
    }
    Ok(Plane {
        width: w,
        height: h,
        data,
    })
}

/// Decodes a `mono8` image as a byte mask.
pub fn decode_mono8(img: &Image) -> Result<Plane<u8>, ImageDecodeError> {
    if img.encoding != "mono8" {
        return Err(ImageDecodeError::UnsupportedEncoding {
            kind: "mask",
            encoding: format!("{} (expected mono8)", img.encoding),
        });
    }
    let (w, h, step) = check_layout(img, 1)?;
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        data.extend_from_slice(&img.data[y * step..y * step + w]);
    }
    Ok(Plane {
        width: w,
        height: h,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::ros::Header;
    use std::borrow::Cow;

    fn img(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>, big: bool) -> Image<'static> {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: Cow::Owned(encoding.to_string()),
            is_bigendian: u8::from(big),
            step,
            data: Cow::Owned(data),
        }
    }

    #[test]
    fn bgr_with_row_padding_decodes_to_rgb() {
        // 2×2 bgr8 with 2 padding bytes per row: padding must be skipped.
        let data = vec![1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99];
        let c = decode_color(&img("bgr8", 2, 2, 8, data, false)).unwrap();
        assert_eq!(c.data, vec![[3, 2, 1], [6, 5, 4], [9, 8, 7], [12, 11, 10]]);
    }

    #[test]
    fn mono_and_alpha_encodings() {
        let c = decode_color(&img("mono8", 2, 1, 2, vec![7, 9], false)).unwrap();
        assert_eq!(c.data, vec![[7, 7, 7], [9, 9, 9]]);
        let c = decode_color(&img("bgra8", 1, 1, 4, vec![1, 2, 3, 255], false)).unwrap();
        assert_eq!(c.data, vec![[3, 2, 1]]);
    }

    #[test]
    fn depth_in_both_byte_orders_and_units() {
        let le = decode_depth(&img("16UC1", 2, 1, 4, vec![0xe8, 0x03, 0, 0], false)).unwrap();
        assert_eq!(le.data, vec![1.0, 0.0]);
        let be = decode_depth(&img("16UC1", 1, 1, 2, vec![0x03, 0xe8], true)).unwrap();
        assert_eq!(be.data, vec![1.0]);
        let mut bytes = Vec::new();
        for v in [2.5f32, f32::NAN, -1.0, f32::INFINITY] {
            bytes.extend(v.to_le_bytes());
        }
        let f = decode_depth(&img("32FC1", 4, 1, 16, bytes, false)).unwrap();
        assert_eq!(
            f.data,
            vec![2.5, 0.0, 0.0, 0.0],
            "invalid readings become 0"
        );
    }

    #[test]
    fn sizes_that_do_not_fit_the_data_are_errors() {
        assert!(matches!(
            decode_color(&img("rgb8", 4, 4, 12, vec![0; 47], false)),
            Err(ImageDecodeError::BadSize(_))
        ));
        assert!(decode_color(&img("rgb8", 4, 4, 11, vec![0; 100], false)).is_err());
        assert!(decode_color(&img("rgb8", 0, 4, 0, vec![], false)).is_err());
        assert!(decode_color(&img("rgb8", 100_000, 1, 300_000, vec![], false)).is_err());
        assert!(matches!(
            decode_depth(&img("8UC3", 1, 1, 3, vec![0; 3], false)),
            Err(ImageDecodeError::UnsupportedEncoding { .. })
        ));
    }

    #[test]
    fn compressed_png_colour_and_depth() {
        let mut png = Vec::new();
        let rgb = image::RgbImage::from_raw(2, 1, vec![10, 20, 30, 40, 50, 60]).unwrap();
        rgb.write_to(&mut std::io::Cursor::new(&mut png), ImageFormat::Png)
            .unwrap();
        let msg = CompressedImage {
            header: Header::default(),
            format: "png".into(),
            data: Cow::Owned(png),
        };
        assert_eq!(
            decode_compressed_color(&msg).unwrap().data,
            vec![[10, 20, 30], [40, 50, 60]]
        );
        let mut png16 = Vec::new();
        let d = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(1, 1, vec![1500u16]).unwrap();
        d.write_to(&mut std::io::Cursor::new(&mut png16), ImageFormat::Png)
            .unwrap();
        let msg = CompressedImage {
            header: Header::default(),
            format: "16UC1; png compressed".into(),
            data: Cow::Owned(png16),
        };
        assert_eq!(decode_compressed_depth(&msg).unwrap().data, vec![1.5]);
        let bad = CompressedImage {
            header: Header::default(),
            format: "jpeg".into(),
            data: Cow::Owned(vec![1, 2, 3]),
        };
        assert!(matches!(
            decode_compressed_color(&bad),
            Err(ImageDecodeError::Compressed { .. })
        ));
    }
}
