//! The wire format of the stage pipeline (ARCHITECTURE.md "Transports"): a fixed
//! `#[repr(C)]` [`SampleHeader`] (kind, sequence, stamps, plane layout, small scalars)
//! followed by the raw planes of the message, back to back at 16-byte aligned offsets. No
//! serialisation: a publisher writes its planes straight into a loaned shared-memory sample
//! and a subscriber copies them out once (or borrows them in place through [`WireView`]).
//!
//! Every decoder validates the whole header against the payload (checked arithmetic,
//! sizes, a configurable limit) before it allocates or copies anything, so a corrupt or
//! hostile sample gives a [`WireError`], never a panic (the header is a fuzz target of
//! issue 9: see `messages::decode_any`). Floating-point values travel as their bits, so a
//! pose or a NaN residual arrives bit-identical whichever transport carried it
//! (ARCHITECTURE.md "Determinism"). The messages themselves are in [`super::messages`].

use core::mem::MaybeUninit;

use bytemuck::{Pod, Zeroable};
use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use thiserror::Error;

use crate::camera::Se3;
use crate::frame::Plane;

/// `b"RFLW"` read as a little-endian `u32`: the first field of every sample.
pub const MAGIC: u32 = u32::from_le_bytes(*b"RFLW");
/// Version of this layout; bumped whenever a field or a message's plane order changes.
pub const VERSION: u16 = 1;
/// Planes a sample can describe.
pub const MAX_PLANES: usize = 8;
/// `f64` scalars a sample can carry (intrinsics, poses, residuals).
pub const MAX_SCALARS: usize = 24;
/// `u64` integers a sample can carry (counts, booleans).
pub const MAX_INTEGERS: usize = 8;
/// Alignment of every plane's offset in the payload, bytes (enough for SIMD loads).
pub const PLANE_ALIGN: usize = 16;
/// Default for [`WireLimits::max_payload_bytes`]: 1 GiB, above a 4K pair message.
pub const DEFAULT_MAX_PAYLOAD_BYTES: usize = 1 << 30;

/// [`SampleHeader::flags`] bit: the publisher finished; the sample carries no message.
pub const FLAG_END_OF_STREAM: u32 = 1;
/// [`SampleHeader::flags`] bit, with [`FLAG_END_OF_STREAM`]: the stream ended because
/// its publisher failed (everything before the marker is valid).
pub const FLAG_PUBLISHER_FAILED: u32 = 2;
/// Every flag bit this version knows.
const KNOWN_FLAGS: u32 = FLAG_END_OF_STREAM | FLAG_PUBLISHER_FAILED;

/// [`PlaneDesc::elem`] of a plane that is absent (an `Option` that is `None`).
pub const ELEM_ABSENT: u32 = 0;
/// [`PlaneDesc::elem`] of `u8` channels.
pub const ELEM_U8: u32 = 1;
/// [`PlaneDesc::elem`] of `f32` channels.
pub const ELEM_F32: u32 = 2;

/// Where one plane lies in the payload and what its pixels are.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct PlaneDesc {
    /// Byte offset from the start of the payload, a multiple of [`PLANE_ALIGN`].
    pub offset: u64,
    /// Bytes of pixel data: `width * height * channels * size_of(elem)`.
    pub len_bytes: u64,
    /// [`ELEM_U8`], [`ELEM_F32`] or [`ELEM_ABSENT`].
    pub elem: u32,
    /// Channels per pixel (1 to 4).
    pub channels: u32,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

/// The fixed header in front of every sample (iceoryx2's user header; the local
/// transport keeps it beside the payload). 576 bytes, no pointers, no padding.
///
/// Field order differs slightly from the first sketch in issue 7 (plane_count sits beside
/// flags, and each plane carries its own width and height) so that the struct has no
/// implicit padding (required by `Pod`) and every plane is self-describing: an encoder
/// can never produce a header whose sizes contradict its planes.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct SampleHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`VERSION`].
    pub version: u16,
    /// Which message ([`Wire::KIND`]).
    pub kind: u16,
    /// [`FLAG_END_OF_STREAM`] or 0.
    pub flags: u32,
    /// Planes in use, at most [`MAX_PLANES`]; the others are all zero.
    pub plane_count: u32,
    /// The message's own sequence number (frame seq, pair index).
    pub sequence: u64,
    /// Written by the transport: samples this publisher sent before this one. A
    /// subscriber that sees a gap knows that samples were dropped (live mode).
    pub publish_count: u64,
    /// Stamp of the message (frame t), nanoseconds, from the input log.
    pub stamp_ns: u64,
    /// Stamp of frame t+1 for pair messages, else 0.
    pub stamp_next_ns: u64,
    /// Width of the message's first plane (informational; checked against it).
    pub width: u32,
    /// Height of the message's first plane.
    pub height: u32,
    /// Bytes of payload after the header, padding included.
    pub payload_len: u64,
    /// Plane layout.
    pub planes: [PlaneDesc; MAX_PLANES],
    /// Message-specific floating-point values, carried bit for bit.
    pub scalars: [f64; MAX_SCALARS],
    /// Message-specific integers.
    pub integers: [u64; MAX_INTEGERS],
}

impl Default for SampleHeader {
    /// All zero (not a valid sample until a message or the transport fills it).
    fn default() -> Self {
        Zeroable::zeroed()
    }
}

impl SampleHeader {
    /// A header of `kind` with every other field zero, ready for a message's fields.
    pub fn new(kind: u16) -> Self {
        Self {
            magic: MAGIC,
            version: VERSION,
            kind,
            ..Zeroable::zeroed()
        }
    }

    /// The end-of-stream marker of `kind`: no planes, no payload.
    pub fn end_of_stream(kind: u16) -> Self {
        Self {
            flags: FLAG_END_OF_STREAM,
            ..Self::new(kind)
        }
    }

    /// The end-of-stream marker of a publisher that failed.
    pub fn end_after_failure(kind: u16) -> Self {
        Self {
            flags: FLAG_END_OF_STREAM | FLAG_PUBLISHER_FAILED,
            ..Self::new(kind)
        }
    }

    /// True when this sample marks the end of the stream.
    pub fn is_end_of_stream(&self) -> bool {
        self.flags & FLAG_END_OF_STREAM != 0
    }

    /// True when this sample marks the end of a stream whose publisher failed.
    pub fn is_end_after_failure(&self) -> bool {
        self.is_end_of_stream() && self.flags & FLAG_PUBLISHER_FAILED != 0
    }
}

/// Limits a decoder enforces before it allocates anything.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WireLimits {
    /// Largest payload accepted, bytes.
    pub max_payload_bytes: usize,
}

impl Default for WireLimits {
    fn default() -> Self {
        Self {
            max_payload_bytes: DEFAULT_MAX_PAYLOAD_BYTES,
        }
    }
}

/// Why a sample could not be encoded or decoded.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum WireError {
    /// The header bytes are not a header of this size.
    #[error("sample header is {found} bytes, expected {expected}")]
    HeaderSize {
        /// `size_of::<SampleHeader>()`.
        expected: usize,
        /// Bytes given.
        found: usize,
    },
    /// The first four bytes are not `RFLW`.
    #[error("not a rigidflow sample: magic {found:#010x}, expected {MAGIC:#010x} (\"RFLW\")")]
    BadMagic {
        /// The magic found.
        found: u32,
    },
    /// Written by another version of this layout.
    #[error("sample layout version {found}, this build reads version {VERSION}")]
    BadVersion {
        /// The version found.
        found: u16,
    },
    /// A sample of another message on this channel.
    #[error("sample is message kind {found}, expected kind {expected} ({name})")]
    WrongKind {
        /// The kind this decoder reads.
        expected: u16,
        /// Its name.
        name: &'static str,
        /// The kind found.
        found: u16,
    },
    /// A kind no message of this version has.
    #[error("unknown message kind {0}")]
    UnknownKind(u16),
    /// Flag bits this version does not know.
    #[error("unknown flag bits {0:#x}")]
    UnknownFlags(u32),
    /// An end-of-stream marker given to a message decoder.
    #[error("end-of-stream marker, not a message")]
    EndOfStream,
    /// The header lists another number of planes than the message has.
    #[error("{plane_count} planes declared, message kind {kind} has {expected}")]
    PlaneCount {
        /// Kind.
        kind: u16,
        /// Planes the message has.
        expected: usize,
        /// Planes declared.
        plane_count: u32,
    },
    /// The payload length declared differs from the payload given.
    #[error("header declares {declared} payload bytes, the sample holds {found}")]
    PayloadLength {
        /// `payload_len` of the header.
        declared: u64,
        /// Bytes present.
        found: usize,
    },
    /// The payload is larger than the configured limit.
    #[error("payload of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// Declared length.
        len: u64,
        /// [`WireLimits::max_payload_bytes`].
        max: usize,
    },
    /// A plane's fields are inconsistent or point outside the payload.
    #[error("plane {index}: {reason}")]
    BadPlane {
        /// Plane index.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A plane holds other pixels than the message expects at that position.
    #[error("plane {index} ({name}): {found}, expected {expected}")]
    PlaneType {
        /// Plane index.
        index: usize,
        /// What the plane is.
        name: &'static str,
        /// What the message expects.
        expected: String,
        /// What the header declares.
        found: String,
    },
    /// A plane that must be present is absent.
    #[error("plane {index} ({name}) is required but absent")]
    MissingPlane {
        /// Plane index.
        index: usize,
        /// What the plane is.
        name: &'static str,
    },
    /// A field outside the planes has a value the message cannot hold.
    #[error("{field}: {reason}")]
    BadField {
        /// Which field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The header's width/height differ from its first plane's.
    #[error("header says {header:?} pixels, first plane is {plane:?}")]
    SizeMismatch {
        /// `(width, height)` of the header.
        header: (u32, u32),
        /// `(width, height)` of plane 0.
        plane: (u32, u32),
    },
    /// A plane too large for the wire's 32-bit sizes.
    #[error("plane {index} of {width}x{height} pixels does not fit the wire format")]
    PlaneTooLarge {
        /// Plane index.
        index: usize,
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// The buffer an encoder was given is not the message's payload length.
    #[error("payload buffer is {found} bytes, the message needs {needed}")]
    BufferSize {
        /// [`Wire::payload_len`].
        needed: usize,
        /// Buffer length.
        found: usize,
    },
}

/// A pixel type a plane can hold on the wire.
pub trait PlaneElem: Pod {
    /// [`ELEM_U8`] or [`ELEM_F32`].
    const ELEM: u32;
    /// Channels per pixel.
    const CHANNELS: u32;
}

impl PlaneElem for u8 {
    const ELEM: u32 = ELEM_U8;
    const CHANNELS: u32 = 1;
}
impl PlaneElem for [u8; 3] {
    const ELEM: u32 = ELEM_U8;
    const CHANNELS: u32 = 3;
}
impl PlaneElem for f32 {
    const ELEM: u32 = ELEM_F32;
    const CHANNELS: u32 = 1;
}
impl PlaneElem for [f32; 2] {
    const ELEM: u32 = ELEM_F32;
    const CHANNELS: u32 = 2;
}
impl PlaneElem for [f32; 3] {
    const ELEM: u32 = ELEM_F32;
    const CHANNELS: u32 = 3;
}

fn elem_size(elem: u32) -> Option<u64> {
    match elem {
        ELEM_U8 => Some(1),
        ELEM_F32 => Some(4),
        _ => None,
    }
}

fn elem_name(elem: u32, channels: u32) -> String {
    match elem {
        ELEM_U8 => format!("u8 x{channels}"),
        ELEM_F32 => format!("f32 x{channels}"),
        ELEM_ABSENT => "absent".to_string(),
        other => format!("element code {other}"),
    }
}

/// One plane of a message to be encoded: its raw bytes and what they are.
#[derive(Clone, Copy, Debug)]
pub struct PlaneSrc<'a> {
    elem: u32,
    channels: u32,
    width: usize,
    height: usize,
    bytes: &'a [u8],
}

impl<'a> PlaneSrc<'a> {
    /// The bytes of `plane`, borrowed.
    pub fn of<T: PlaneElem>(plane: &'a Plane<T>) -> Self {
        Self {
            elem: T::ELEM,
            channels: T::CHANNELS,
            width: plane.width,
            height: plane.height,
            bytes: bytemuck::cast_slice(&plane.data),
        }
    }

    /// A byte string as a `len × 1` `u8` plane.
    pub fn bytes(bytes: &'a [u8]) -> Self {
        Self {
            elem: ELEM_U8,
            channels: 1,
            width: bytes.len(),
            height: 1,
            bytes,
        }
    }
}

/// The planes of a message in wire order; `None` = an absent optional plane.
#[derive(Clone, Copy, Debug, Default)]
pub struct PlaneList<'a> {
    planes: [Option<PlaneSrc<'a>>; MAX_PLANES],
    count: usize,
}

impl<'a> PlaneList<'a> {
    /// No planes.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a plane (`None`: absent). Panics beyond [`MAX_PLANES`], which only a
    /// programming error in a [`Wire`] impl can reach (each has a fixed plane count).
    pub fn with(mut self, plane: Option<PlaneSrc<'a>>) -> Self {
        assert!(self.count < MAX_PLANES, "more than {MAX_PLANES} planes");
        self.planes[self.count] = plane;
        self.count += 1;
        self
    }

    /// Number of planes.
    pub fn len(&self) -> usize {
        self.count
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn iter(&self) -> impl Iterator<Item = &Option<PlaneSrc<'a>>> {
        self.planes[..self.count].iter()
    }
}

fn align_up(n: usize) -> usize {
    n.div_ceil(PLANE_ALIGN) * PLANE_ALIGN
}

/// A message that travels between stages as a [`SampleHeader`] plus raw planes.
///
/// Implementors say which planes they have ([`Wire::planes`]), fill their own header
/// fields ([`Wire::fill_header`]) and rebuild themselves from a validated
/// [`WireView`] ([`Wire::from_view`]); the layout, the writing of the bytes and the
/// validation are shared ([`encode`], [`decode`]), so no message can get them wrong.
pub trait Wire: Sized + Send + 'static {
    /// Message kind in [`SampleHeader::kind`].
    const KIND: u16;
    /// Service suffix, e.g. `"frame"`.
    const NAME: &'static str;
    /// Planes of this message; every sample of it declares exactly this many.
    const PLANE_COUNT: usize;

    /// The planes, in wire order ([`Self::PLANE_COUNT`] of them).
    fn planes(&self) -> PlaneList<'_>;

    /// Writes sequence, stamps, scalars and integers into a header made by
    /// [`SampleHeader::new`] (magic, kind and planes are written by [`encode`]).
    fn fill_header(&self, header: &mut SampleHeader);

    /// Rebuilds the message from a view whose layout [`WireView::new`] checked.
    fn from_view(view: &WireView<'_>) -> Result<Self, WireError>;

    /// Exact payload bytes this message needs (planes plus alignment padding).
    fn payload_len(&self) -> usize {
        layout_len(&self.planes())
    }

    /// Validates `header` and `payload` and copies the message out (one copy per plane).
    fn decode(
        header: &SampleHeader,
        payload: &[u8],
        limits: &WireLimits,
    ) -> Result<Self, WireError> {
        decode(header, payload, limits)
    }
}

fn layout_len(planes: &PlaneList<'_>) -> usize {
    planes.iter().fold(0, |end, p| match p {
        Some(p) => align_up(end) + p.bytes.len(),
        None => end,
    })
}

/// Writes `msg` into `header` and `payload`, which must be exactly
/// [`Wire::payload_len`] bytes. On `Ok` every byte of `payload` has been written
/// (planes and zeroed padding), which is what lets the transports treat a loaned,
/// uninitialised sample as initialised afterwards.
pub fn encode<M: Wire>(
    msg: &M,
    header: &mut SampleHeader,
    payload: &mut [MaybeUninit<u8>],
) -> Result<(), WireError> {
    let planes = msg.planes();
    let needed = layout_len(&planes);
    if payload.len() != needed || planes.len() != M::PLANE_COUNT {
        return Err(WireError::BufferSize {
            needed,
            found: payload.len(),
        });
    }
    let mut h = SampleHeader::new(M::KIND);
    msg.fill_header(&mut h);
    // The message may not overwrite what the layout owns.
    h.magic = MAGIC;
    h.version = VERSION;
    h.kind = M::KIND;
    h.flags = 0;
    h.plane_count = planes.len() as u32;
    h.payload_len = needed as u64;
    h.planes = [PlaneDesc::default(); MAX_PLANES];
    let mut cursor = 0usize;
    for (index, plane) in planes.iter().enumerate() {
        let Some(p) = plane else { continue };
        let (Ok(width), Ok(height)) = (u32::try_from(p.width), u32::try_from(p.height)) else {
            return Err(WireError::PlaneTooLarge {
                index,
                width: p.width,
                height: p.height,
            });
        };
        let offset = align_up(cursor);
        write_zeros(&mut payload[cursor..offset]);
        write_bytes(&mut payload[offset..offset + p.bytes.len()], p.bytes);
        h.planes[index] = PlaneDesc {
            offset: offset as u64,
            len_bytes: p.bytes.len() as u64,
            elem: p.elem,
            channels: p.channels,
            width,
            height,
        };
        cursor = offset + p.bytes.len();
    }
    debug_assert_eq!(cursor, needed);
    let first = h.planes[0];
    (h.width, h.height) = (first.width, first.height);
    *header = h;
    Ok(())
}

/// Copies `src` into `dst` (same length); compiles to a `memcpy`.
fn write_bytes(dst: &mut [MaybeUninit<u8>], src: &[u8]) {
    for (d, s) in dst.iter_mut().zip(src) {
        d.write(*s);
    }
}

fn write_zeros(dst: &mut [MaybeUninit<u8>]) {
    for d in dst {
        d.write(0);
    }
}

/// Encodes `msg` into a fresh header and byte vector (the local transport's sample,
/// and tests).
pub fn encode_to_vec<M: Wire>(msg: &M) -> Result<(SampleHeader, Vec<u8>), WireError> {
    let len = msg.payload_len();
    let mut payload = Vec::<u8>::with_capacity(len);
    let mut header = SampleHeader::new(M::KIND);
    encode(msg, &mut header, &mut payload.spare_capacity_mut()[..len])?;
    // SAFETY: `encode` returned Ok, so it initialised all `len` bytes of the spare
    // capacity (its documented contract: planes and the padding between them cover the
    // whole buffer), and `len <= capacity`.
    unsafe { payload.set_len(len) };
    Ok((header, payload))
}

/// Validates `header` and `payload` as a sample of `M` and rebuilds it.
pub fn decode<M: Wire>(
    header: &SampleHeader,
    payload: &[u8],
    limits: &WireLimits,
) -> Result<M, WireError> {
    if header.magic != MAGIC {
        return Err(WireError::BadMagic {
            found: header.magic,
        });
    }
    if header.kind != M::KIND {
        return Err(WireError::WrongKind {
            expected: M::KIND,
            name: M::NAME,
            found: header.kind,
        });
    }
    let view = WireView::new(header, payload, limits)?;
    if view.is_end_of_stream() {
        return Err(WireError::EndOfStream);
    }
    if header.plane_count as usize != M::PLANE_COUNT {
        return Err(WireError::PlaneCount {
            kind: M::KIND,
            expected: M::PLANE_COUNT,
            plane_count: header.plane_count,
        });
    }
    M::from_view(&view)
}

/// A sample whose header has been validated against its payload: planes can be
/// borrowed in place ([`WireView::plane_ref`]) or copied out ([`WireView::plane`]).
#[derive(Clone, Copy, Debug)]
pub struct WireView<'a> {
    header: &'a SampleHeader,
    payload: &'a [u8],
}

/// A plane borrowed from a sample without copying.
#[derive(Clone, Copy, Debug)]
pub struct PlaneRef<'a, T> {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` pixels, borrowed from the sample.
    pub data: &'a [T],
}

impl<'a> WireView<'a> {
    /// Validates the generic layout: magic, version, flags, plane count, every plane's
    /// element type, size arithmetic (checked), alignment, order and bounds, the payload
    /// length and the size limit. Message-specific checks follow in [`Wire::from_view`].
    pub fn new(
        header: &'a SampleHeader,
        payload: &'a [u8],
        limits: &WireLimits,
    ) -> Result<Self, WireError> {
        if header.magic != MAGIC {
            return Err(WireError::BadMagic {
                found: header.magic,
            });
        }
        if header.version != VERSION {
            return Err(WireError::BadVersion {
                found: header.version,
            });
        }
        if header.flags & !KNOWN_FLAGS != 0 {
            return Err(WireError::UnknownFlags(header.flags & !KNOWN_FLAGS));
        }
        if header.payload_len > limits.max_payload_bytes as u64 {
            return Err(WireError::TooLarge {
                len: header.payload_len,
                max: limits.max_payload_bytes,
            });
        }
        if header.payload_len != payload.len() as u64 {
            return Err(WireError::PayloadLength {
                declared: header.payload_len,
                found: payload.len(),
            });
        }
        if header.plane_count as usize > MAX_PLANES
            || (header.is_end_of_stream() && header.plane_count != 0)
        {
            return Err(WireError::PlaneCount {
                kind: header.kind,
                expected: if header.is_end_of_stream() {
                    0
                } else {
                    MAX_PLANES
                },
                plane_count: header.plane_count,
            });
        }
        let count = header.plane_count as usize;
        let mut end = 0u64;
        for (index, p) in header.planes.iter().enumerate() {
            let bad = |reason: String| WireError::BadPlane { index, reason };
            if index >= count || p.elem == ELEM_ABSENT {
                if *p != PlaneDesc::default() {
                    return Err(bad(if index >= count {
                        "unused plane slot is not zero".into()
                    } else {
                        "absent plane has non-zero fields".into()
                    }));
                }
                continue;
            }
            let size =
                elem_size(p.elem).ok_or_else(|| bad(format!("unknown element code {}", p.elem)))?;
            if !(1..=4).contains(&p.channels) {
                return Err(bad(format!("{} channels (1 to 4 allowed)", p.channels)));
            }
            let expected = (p.width as u64)
                .checked_mul(p.height as u64)
                .and_then(|n| n.checked_mul(p.channels as u64))
                .and_then(|n| n.checked_mul(size))
                .ok_or_else(|| bad(format!("{}x{} pixels overflow", p.width, p.height)))?;
            if expected != p.len_bytes {
                return Err(bad(format!(
                    "{} bytes declared, {}x{} {} needs {expected}",
                    p.len_bytes,
                    p.width,
                    p.height,
                    elem_name(p.elem, p.channels)
                )));
            }
            if p.offset % PLANE_ALIGN as u64 != 0 {
                return Err(bad(format!(
                    "offset {} is not {PLANE_ALIGN}-aligned",
                    p.offset
                )));
            }
            if p.offset < end {
                return Err(bad(format!(
                    "offset {} overlaps the previous plane (ends at {end})",
                    p.offset
                )));
            }
            let plane_end = p
                .offset
                .checked_add(p.len_bytes)
                .ok_or_else(|| bad("offset + length overflows".into()))?;
            if plane_end > header.payload_len {
                return Err(bad(format!(
                    "bytes {}..{plane_end} lie beyond the payload of {} bytes",
                    p.offset, header.payload_len
                )));
            }
            end = plane_end;
        }
        let first = header.planes[0];
        if (header.width, header.height) != (first.width, first.height) {
            return Err(WireError::SizeMismatch {
                header: (header.width, header.height),
                plane: (first.width, first.height),
            });
        }
        Ok(Self { header, payload })
    }

    /// The validated header.
    pub fn header(&self) -> &'a SampleHeader {
        self.header
    }

    /// True for an end-of-stream marker.
    pub fn is_end_of_stream(&self) -> bool {
        self.header.is_end_of_stream()
    }

    fn desc<T: PlaneElem>(
        &self,
        index: usize,
        name: &'static str,
    ) -> Result<Option<PlaneDesc>, WireError> {
        if index >= self.header.plane_count as usize {
            return Err(WireError::MissingPlane { index, name });
        }
        let p = self.header.planes[index];
        if p.elem == ELEM_ABSENT {
            return Ok(None);
        }
        if p.elem != T::ELEM || p.channels != T::CHANNELS {
            return Err(WireError::PlaneType {
                index,
                name,
                expected: elem_name(T::ELEM, T::CHANNELS),
                found: elem_name(p.elem, p.channels),
            });
        }
        Ok(Some(p))
    }

    /// The raw bytes of plane `index` (in bounds: checked by [`WireView::new`]).
    fn bytes_of(&self, p: &PlaneDesc) -> &'a [u8] {
        // Bounds were checked in `new` (offset + len <= payload_len == payload.len()).
        &self.payload[p.offset as usize..(p.offset + p.len_bytes) as usize]
    }

    /// Plane `index` copied into an owned [`Plane`] (the one copy of the transport);
    /// `None` when the plane is absent.
    pub fn optional_plane<T: PlaneElem>(
        &self,
        index: usize,
        name: &'static str,
    ) -> Result<Option<Plane<T>>, WireError> {
        let Some(p) = self.desc::<T>(index, name)? else {
            return Ok(None);
        };
        let bytes = self.bytes_of(&p);
        let pixels = p.width as usize * p.height as usize; // fits: checked against len
        let data = match bytemuck::try_cast_slice::<u8, T>(bytes) {
            // Aligned (shared memory is): one copy, no zero-filling first.
            Ok(pixels) => pixels.to_vec(),
            // A copy through the destination's bytes works at any source alignment.
            Err(_) => {
                let mut data = vec![T::zeroed(); pixels];
                bytemuck::cast_slice_mut::<T, u8>(&mut data).copy_from_slice(bytes);
                data
            }
        };
        Ok(Some(Plane {
            width: p.width as usize,
            height: p.height as usize,
            data,
        }))
    }

    /// Plane `index`, which must be present, copied out.
    pub fn plane<T: PlaneElem>(
        &self,
        index: usize,
        name: &'static str,
    ) -> Result<Plane<T>, WireError> {
        self.optional_plane(index, name)?
            .ok_or(WireError::MissingPlane { index, name })
    }

    /// Plane `index` borrowed in place, without copying. Fails with
    /// [`WireError::BadPlane`] if the payload is not aligned for `T` (shared-memory
    /// payloads are 16-aligned; a `Vec<u8>` payload need not be).
    pub fn plane_ref<T: PlaneElem>(
        &self,
        index: usize,
        name: &'static str,
    ) -> Result<Option<PlaneRef<'a, T>>, WireError> {
        let Some(p) = self.desc::<T>(index, name)? else {
            return Ok(None);
        };
        let data =
            bytemuck::try_cast_slice(self.bytes_of(&p)).map_err(|e| WireError::BadPlane {
                index,
                reason: format!("cannot borrow in place: {e}"),
            })?;
        Ok(Some(PlaneRef {
            width: p.width as usize,
            height: p.height as usize,
            data,
        }))
    }

    /// Scalar `i` (bits as sent).
    pub fn scalar(&self, i: usize) -> f64 {
        self.header.scalars[i]
    }

    /// Integer `i` as a `usize`.
    pub fn count(&self, i: usize, field: &'static str) -> Result<usize, WireError> {
        usize::try_from(self.header.integers[i]).map_err(|_| WireError::BadField {
            field,
            reason: format!("{} does not fit a usize", self.header.integers[i]),
        })
    }

    /// Integer `i` as a boolean (0 or 1).
    pub fn flag(&self, i: usize, field: &'static str) -> Result<bool, WireError> {
        match self.header.integers[i] {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(WireError::BadField {
                field,
                reason: format!("{v} is not a boolean (0 or 1)"),
            }),
        }
    }

    /// The pose stored at scalars `at..at + 7` by [`put_pose`].
    pub fn pose(&self, at: usize) -> Se3 {
        let s = &self.header.scalars[at..at + 7];
        Se3::from_parts(
            Translation3::new(s[0], s[1], s[2]),
            // Carried bit for bit from a unit quaternion: no renormalisation, so the
            // receiver has exactly the sender's pose.
            UnitQuaternion::new_unchecked(Quaternion::new(s[6], s[3], s[4], s[5])),
        )
    }
}

/// Stores `pose` at scalars `at..at + 7` as translation (x, y, z) and the unit
/// quaternion (x, y, z, w), bit for bit.
pub fn put_pose(header: &mut SampleHeader, at: usize, pose: &Se3) {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion().coords; // (i, j, k, w)
    header.scalars[at..at + 7].copy_from_slice(&[t.x, t.y, t.z, q.x, q.y, q.z, q.w]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_layout_is_fixed() {
        // The header is part of the inter-process contract: its size may only change with
        // VERSION (and the iceoryx2 type name in shm.rs).
        assert_eq!(core::mem::size_of::<SampleHeader>(), 576);
        assert_eq!(core::mem::size_of::<PlaneDesc>(), 32);
        assert_eq!(VERSION, 1);
        assert_eq!(&MAGIC.to_le_bytes(), b"RFLW");
    }
}
