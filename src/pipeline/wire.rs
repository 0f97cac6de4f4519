//! The wire format of the stage pipeline (ARCHITECTURE.md "Transports"): a fixed
//! `#[repr(C)]` [`SampleHeader`] (kind, sequence, stamps, plane layout, small scalars)
//! followed by the raw planes of the message, back to back at 16-byte aligned offsets. No
//! serialisation: a publisher writes its planes straight into a loaned shared-memory sample
//! and a subscriber copies them out once (or borrows them in place through [`WireView`]).
//!
//! Every decoder validates the whole header against the payload (checked arithmetic,
//! sizes, a configurable limit) before it allocates or copies anything, so a corrupt or
//! hostile sample gives a [`WireError`], never a panic (the header is a fuzz target of
//! issue 9: see [`decode_any`]). Floating-point values travel as their bits, so a pose or
//! a NaN residual arrives bit-identical whichever transport carried it (ARCHITECTURE.md
//! "Determinism").

use core::mem::MaybeUninit;

use bytemuck::{Pod, Zeroable};
use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use thiserror::Error;

use crate::camera::{Intrinsics, Se3};
use crate::frame::{FlowField, Mask, Plane, RgbdFrame};
use crate::motion::MotionFields;
use crate::refine::pair::PairResult;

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

/// What [`decode_any`] found in a valid sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleKind {
    /// An end-of-stream marker of the message kind given.
    EndOfStream(u16),
    /// A complete message of this kind, decoded successfully.
    Message(u16),
}

/// Checks a raw header (its bytes, any alignment) and payload as a sample of any known
/// message and decodes it fully: the entry point for fuzzing (issue 9). Never panics.
pub fn decode_any(
    header_bytes: &[u8],
    payload: &[u8],
    limits: &WireLimits,
) -> Result<SampleKind, WireError> {
    let expected = core::mem::size_of::<SampleHeader>();
    if header_bytes.len() != expected {
        return Err(WireError::HeaderSize {
            expected,
            found: header_bytes.len(),
        });
    }
    let header: SampleHeader = bytemuck::pod_read_unaligned(header_bytes);
    let view = WireView::new(&header, payload, limits)?;
    if view.is_end_of_stream() {
        return Ok(SampleKind::EndOfStream(header.kind));
    }
    match header.kind {
        RgbdFrame::KIND => decode::<RgbdFrame>(&header, payload, limits).map(|_| ()),
        FlowPairMsg::KIND => decode::<FlowPairMsg>(&header, payload, limits).map(|_| ()),
        RigidityMsg::KIND => decode::<RigidityMsg>(&header, payload, limits).map(|_| ()),
        PairMsg::KIND => decode::<PairMsg>(&header, payload, limits).map(|_| ()),
        other => Err(WireError::UnknownKind(other)),
    }?;
    Ok(SampleKind::Message(header.kind))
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

/// Scalars of an [`RgbdFrame`]: intrinsics fx, fy, cx, cy.
const FRAME_INTRINSICS: usize = 0;

impl Wire for RgbdFrame {
    const KIND: u16 = 1;
    const NAME: &'static str = "frame";
    const PLANE_COUNT: usize = 2;

    fn planes(&self) -> PlaneList<'_> {
        PlaneList::new()
            .with(Some(PlaneSrc::of(&self.color)))
            .with(Some(PlaneSrc::of(&self.depth_m)))
    }

    fn fill_header(&self, h: &mut SampleHeader) {
        h.sequence = self.seq;
        h.stamp_ns = self.stamp_ns;
        let k = &self.intrinsics;
        h.scalars[FRAME_INTRINSICS..FRAME_INTRINSICS + 4]
            .copy_from_slice(&[k.fx, k.fy, k.cx, k.cy]);
    }

    fn from_view(v: &WireView<'_>) -> Result<Self, WireError> {
        let h = v.header();
        let k = &h.scalars[FRAME_INTRINSICS..FRAME_INTRINSICS + 4];
        Ok(Self {
            stamp_ns: h.stamp_ns,
            seq: h.sequence,
            color: v.plane(0, "color")?,
            depth_m: v.plane(1, "depth_m")?,
            intrinsics: Intrinsics::new(k[0], k[1], k[2], k[3]),
        })
    }
}

/// Forward and backward optical flow of pair `seq` (frames `seq` and `seq + 1`).
#[derive(Clone, Debug, PartialEq)]
pub struct FlowPairMsg {
    /// Pair index (= sequence number of frame t).
    pub seq: u64,
    /// Stamp of frame t, nanoseconds.
    pub stamp_ns: u64,
    /// Flow t → t+1.
    pub forward: FlowField,
    /// Flow t+1 → t.
    pub backward: FlowField,
    /// Wall-clock milliseconds the flow stage spent on the pair (for the recording only,
    /// never written to the output log; NaN when unknown).
    pub flow_ms: f64,
}

/// Scalar of a [`FlowPairMsg`]: the stage's milliseconds.
const FLOW_MS: usize = 0;

impl Wire for FlowPairMsg {
    const KIND: u16 = 2;
    const NAME: &'static str = "flow";
    const PLANE_COUNT: usize = 2;

    fn planes(&self) -> PlaneList<'_> {
        PlaneList::new()
            .with(Some(PlaneSrc::of(&self.forward)))
            .with(Some(PlaneSrc::of(&self.backward)))
    }

    fn fill_header(&self, h: &mut SampleHeader) {
        h.sequence = self.seq;
        h.stamp_ns = self.stamp_ns;
        h.scalars[FLOW_MS] = self.flow_ms;
    }

    fn from_view(v: &WireView<'_>) -> Result<Self, WireError> {
        Ok(Self {
            seq: v.header().sequence,
            stamp_ns: v.header().stamp_ns,
            forward: v.plane(0, "forward")?,
            backward: v.plane(1, "backward")?,
            flow_ms: v.scalar(FLOW_MS),
        })
    }
}

/// The rigidity stage's output for pair `seq`: both frames' rigidity (≥ 128 rigid, frame
/// t's graded; see `rtn::model::RtnOutput`) and the initial camera motion, or no masks
/// ("refine only").
#[derive(Clone, Debug, PartialEq)]
pub struct RigidityMsg {
    /// Pair index.
    pub seq: u64,
    /// Stamp of frame t, nanoseconds.
    pub stamp_ns: u64,
    /// Rigidity of frame t, or `None`.
    pub rigidity0: Option<Mask>,
    /// Rigidity of frame t+1, or `None`.
    pub rigidity1: Option<Mask>,
    /// Frame t's rigidity for the output mask from the RTN's larger-input pass, or `None`
    /// (see `rtn::model::RtnOutput::output_rigidity0`).
    pub output_rigidity0: Option<Mask>,
    /// Initial camera motion cam1_from_cam0 (the RTN pose, or identity).
    pub init: Se3,
    /// Wall-clock milliseconds the rigidity stage spent on the pair (recording only).
    pub rigidity_ms: f64,
}

/// Scalars of a [`RigidityMsg`]: the initial pose at 0..7, the stage's milliseconds at 7.
const RIGIDITY_MS: usize = 7;

impl Wire for RigidityMsg {
    const KIND: u16 = 3;
    const NAME: &'static str = "rigidity";
    const PLANE_COUNT: usize = 3;

    fn planes(&self) -> PlaneList<'_> {
        PlaneList::new()
            .with(self.rigidity0.as_ref().map(PlaneSrc::of))
            .with(self.rigidity1.as_ref().map(PlaneSrc::of))
            .with(self.output_rigidity0.as_ref().map(PlaneSrc::of))
    }

    fn fill_header(&self, h: &mut SampleHeader) {
        h.sequence = self.seq;
        h.stamp_ns = self.stamp_ns;
        put_pose(h, 0, &self.init);
        h.scalars[RIGIDITY_MS] = self.rigidity_ms;
    }

    fn from_view(v: &WireView<'_>) -> Result<Self, WireError> {
        Ok(Self {
            seq: v.header().sequence,
            stamp_ns: v.header().stamp_ns,
            rigidity0: v.optional_plane(0, "rigidity0")?,
            rigidity1: v.optional_plane(1, "rigidity1")?,
            output_rigidity0: v.optional_plane(2, "output_rigidity0")?,
            init: v.pose(0),
            rigidity_ms: v.scalar(RIGIDITY_MS),
        })
    }
}

/// The result of one pair as the compose stage sends it to the sinks.
#[derive(Clone, Debug)]
pub struct PairMsg {
    /// Pair index (sequence number of frame t).
    pub pair_index: u64,
    /// Stamp of frame t, nanoseconds.
    pub stamp_ns: u64,
    /// Stamp of frame t+1, nanoseconds.
    pub stamp_next_ns: u64,
    /// Forward optical flow of frame t.
    pub optical_flow: FlowField,
    /// Camera motion, motion fields, rigidity and statistics.
    pub result: PairResult,
    /// Wall-clock time of each stage on this pair. Travels with the pair so that the
    /// recording can show it whatever the transport; never written to the output log
    /// (which stays byte-identical across transports and thread counts).
    pub stage_ms: StageMs,
}

/// Wall-clock milliseconds the stages spent on one pair (NaN: unknown).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageMs {
    /// The optical flow, both directions.
    pub flow: f64,
    /// The rigidity (RTN both ways, ground truth or none) and the initial pose.
    pub rigidity: f64,
    /// The refinement of the camera motion and the composition of eqs. 3-5.
    pub pose_compose: f64,
}

impl Default for StageMs {
    /// All unknown.
    fn default() -> Self {
        Self {
            flow: f64::NAN,
            rigidity: f64::NAN,
            pose_compose: f64::NAN,
        }
    }
}

/// Scalars of a [`PairMsg`]: pose at 0..7, residual at 7, stage milliseconds at 8..11.
const PAIR_POSE: usize = 0;
const PAIR_RESIDUAL: usize = 7;
const PAIR_FLOW_MS: usize = 8;
const PAIR_RIGIDITY_MS: usize = 9;
const PAIR_POSE_MS: usize = 10;
/// Integers of a [`PairMsg`].
const PAIR_POINTS_USED: usize = 0;
const PAIR_INLIERS: usize = 1;
const PAIR_ITERATIONS: usize = 2;
const PAIR_REFINED: usize = 3;
const PAIR_ALIGNED: usize = 4;

impl Wire for PairMsg {
    const KIND: u16 = 4;
    const NAME: &'static str = "pair";
    const PLANE_COUNT: usize = 6;

    fn planes(&self) -> PlaneList<'_> {
        let r = &self.result;
        PlaneList::new()
            .with(Some(PlaneSrc::of(&self.optical_flow)))
            .with(Some(PlaneSrc::of(&r.motion.ego_motion_flow)))
            .with(Some(PlaneSrc::of(&r.motion.projected_scene_flow)))
            .with(Some(PlaneSrc::of(&r.motion.scene_flow_m)))
            .with(Some(PlaneSrc::of(&r.rigidity)))
            .with(r.failure.as_ref().map(|s| PlaneSrc::bytes(s.as_bytes())))
    }

    fn fill_header(&self, h: &mut SampleHeader) {
        let r = &self.result;
        h.sequence = self.pair_index;
        h.stamp_ns = self.stamp_ns;
        h.stamp_next_ns = self.stamp_next_ns;
        put_pose(h, PAIR_POSE, &r.cam1_from_cam0);
        h.scalars[PAIR_RESIDUAL] = r.residual_px;
        h.scalars[PAIR_FLOW_MS] = self.stage_ms.flow;
        h.scalars[PAIR_RIGIDITY_MS] = self.stage_ms.rigidity;
        h.scalars[PAIR_POSE_MS] = self.stage_ms.pose_compose;
        h.integers[PAIR_POINTS_USED] = r.points_used as u64;
        h.integers[PAIR_INLIERS] = r.inliers as u64;
        h.integers[PAIR_ITERATIONS] = r.iterations as u64;
        h.integers[PAIR_REFINED] = u64::from(r.refined);
        h.integers[PAIR_ALIGNED] = u64::from(r.aligned);
    }

    fn from_view(v: &WireView<'_>) -> Result<Self, WireError> {
        let h = v.header();
        let failure = match v.optional_plane::<u8>(5, "failure")? {
            None => None,
            Some(p) if p.height == 1 => {
                Some(String::from_utf8(p.data).map_err(|e| WireError::BadField {
                    field: "failure",
                    reason: format!("not UTF-8: {e}"),
                })?)
            }
            Some(p) => {
                return Err(WireError::BadPlane {
                    index: 5,
                    reason: format!("failure text must be one row, is {} rows", p.height),
                })
            }
        };
        Ok(Self {
            pair_index: h.sequence,
            stamp_ns: h.stamp_ns,
            stamp_next_ns: h.stamp_next_ns,
            optical_flow: v.plane(0, "optical_flow")?,
            result: PairResult {
                cam1_from_cam0: v.pose(PAIR_POSE),
                motion: MotionFields {
                    ego_motion_flow: v.plane(1, "ego_motion_flow")?,
                    projected_scene_flow: v.plane(2, "projected_scene_flow")?,
                    scene_flow_m: v.plane(3, "scene_flow_m")?,
                },
                rigidity: v.plane(4, "rigidity")?,
                points_used: v.count(PAIR_POINTS_USED, "points_used")?,
                inliers: v.count(PAIR_INLIERS, "inliers")?,
                residual_px: v.scalar(PAIR_RESIDUAL),
                iterations: v.count(PAIR_ITERATIONS, "iterations")?,
                refined: v.flag(PAIR_REFINED, "refined")?,
                aligned: v.flag(PAIR_ALIGNED, "aligned")?,
                failure,
            },
            stage_ms: StageMs {
                flow: v.scalar(PAIR_FLOW_MS),
                rigidity: v.scalar(PAIR_RIGIDITY_MS),
                pose_compose: v.scalar(PAIR_POSE_MS),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};
    use rand_chacha::rand_core::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn bits<T: Pod>(data: &[T]) -> &[u8] {
        bytemuck::cast_slice(data)
    }

    fn plane<T: Clone>(w: usize, h: usize, f: impl Fn(usize) -> T) -> Plane<T> {
        Plane {
            width: w,
            height: h,
            data: (0..w * h).map(f).collect(),
        }
    }

    fn pose() -> Se3 {
        Se3::from_parts(
            Translation3::new(0.1, -0.2, 0.3 + 1e-17),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.02, 0.03)),
        )
    }

    fn same_pose(a: &Se3, b: &Se3) -> bool {
        let ta = a.translation.vector;
        let tb = b.translation.vector;
        let qa = a.rotation.quaternion().coords;
        let qb = b.rotation.quaternion().coords;
        (0..3).all(|i| ta[i].to_bits() == tb[i].to_bits())
            && (0..4).all(|i| qa[i].to_bits() == qb[i].to_bits())
    }

    pub(crate) fn frame(w: usize, h: usize, seq: u64) -> RgbdFrame {
        RgbdFrame {
            stamp_ns: 1_700_000_000_123_456_789 + seq,
            seq,
            color: plane(w, h, |i| [i as u8, (i * 7) as u8, (i * 13) as u8]),
            depth_m: plane(w, h, |i| {
                if i % 5 == 0 {
                    0.0
                } else {
                    0.5 + i as f32 * 1e-3
                }
            }),
            intrinsics: Intrinsics::new(525.0, 525.5, 319.5, 239.5 + 1e-13),
        }
    }

    fn pair_msg(failure: Option<String>) -> PairMsg {
        let (w, h) = (7, 5);
        let flow = |s: f32| plane(w, h, move |i| [i as f32 * s, -(i as f32) * s]);
        PairMsg {
            pair_index: 42,
            stamp_ns: 10,
            stamp_next_ns: 33_000_010,
            optical_flow: flow(0.25),
            result: PairResult {
                cam1_from_cam0: pose(),
                motion: MotionFields {
                    ego_motion_flow: flow(0.5),
                    projected_scene_flow: plane(w, h, |i| {
                        if i % 3 == 0 {
                            [f32::NAN, f32::NAN]
                        } else {
                            [i as f32, 1.0]
                        }
                    }),
                    scene_flow_m: plane(w, h, |i| [i as f32, f32::NAN, -0.0]),
                },
                rigidity: plane(w, h, |i| if i % 4 == 0 { 0 } else { 255 }),
                points_used: 1234,
                inliers: 1000,
                residual_px: f64::NAN,
                iterations: 7,
                refined: false,
                aligned: true,
                failure,
            },
            stage_ms: StageMs {
                flow: 12.5,
                rigidity: f64::NAN,
                pose_compose: 3.25,
            },
        }
    }

    fn round_trip<M: Wire>(msg: &M) -> M {
        let (header, payload) = encode_to_vec(msg).expect("encode");
        assert_eq!(payload.len(), msg.payload_len());
        assert_eq!(
            decode_any(
                bytemuck::bytes_of(&header),
                &payload,
                &WireLimits::default()
            ),
            Ok(SampleKind::Message(M::KIND))
        );
        decode(&header, &payload, &WireLimits::default()).expect("decode")
    }

    #[test]
    fn header_layout_is_fixed() {
        // The header is part of the inter-process contract: its size may only change with
        // VERSION (and the iceoryx2 type name in shm.rs).
        assert_eq!(core::mem::size_of::<SampleHeader>(), 576);
        assert_eq!(core::mem::size_of::<PlaneDesc>(), 32);
        assert_eq!(VERSION, 1);
        assert_eq!(&MAGIC.to_le_bytes(), b"RFLW");
    }

    #[test]
    fn frame_round_trips_bit_exact() {
        // Colour, depth (with invalid zeros), intrinsics and stamps come back identical,
        // and every plane offset is 16-aligned.
        let f = frame(9, 4, 3);
        let (header, _) = encode_to_vec(&f).unwrap();
        assert!(header.planes[..2].iter().all(|p| p.offset % 16 == 0));
        assert_eq!(header.planes[1].offset, 112); // 9*4*3 = 108 bytes of colour, padded
        let back = round_trip(&f);
        assert_eq!(back, f);
        assert_eq!(back.intrinsics.cy.to_bits(), f.intrinsics.cy.to_bits());
    }

    #[test]
    fn flow_and_rigidity_round_trip() {
        // Flow pairs and rigidity messages, with absent and present masks and a pose,
        // come back bit for bit.
        let flow = FlowPairMsg {
            seq: 5,
            stamp_ns: 99,
            forward: plane(3, 2, |i| [i as f32, f32::NAN]),
            backward: plane(3, 2, |i| [-(i as f32), 0.5]),
            flow_ms: 4.75,
        };
        let back = round_trip(&flow);
        assert_eq!(back.flow_ms, 4.75);
        assert_eq!(bits(&back.forward.data), bits(&flow.forward.data));
        assert_eq!(back.backward, flow.backward);
        assert_eq!((back.seq, back.stamp_ns), (5, 99));
        for (m0, m1, out0) in [
            (None, None, None),
            (Some(plane(4, 3, |i| i as u8)), None, None),
            (None, Some(Mask::filled(0, 0, 0)), None),
            (
                Some(plane(4, 3, |i| i as u8)),
                Some(plane(4, 3, |i| 3 * i as u8)),
                Some(plane(4, 3, |i| 200 - i as u8)),
            ),
        ] {
            let msg = RigidityMsg {
                seq: 1,
                stamp_ns: 2,
                rigidity0: m0,
                rigidity1: m1,
                output_rigidity0: out0,
                init: pose(),
                rigidity_ms: 8.5,
            };
            let back = round_trip(&msg);
            assert_eq!(back.rigidity_ms, 8.5);
            assert_eq!(back.rigidity0, msg.rigidity0);
            assert_eq!(back.rigidity1, msg.rigidity1);
            assert_eq!(back.output_rigidity0, msg.output_rigidity0);
            assert!(same_pose(&back.init, &msg.init));
        }
    }

    #[test]
    fn pair_round_trips_bit_exact() {
        // Every field of a pair result, NaN residual and NaN fields included, and the
        // failure text (absent, empty, non-ASCII) survive unchanged.
        for failure in [
            None,
            Some(String::new()),
            Some("too few points: 3 < 6 (ü)".into()),
        ] {
            let msg = pair_msg(failure);
            let back = round_trip(&msg);
            let (r, b) = (&msg.result, &back.result);
            assert_eq!(
                (back.pair_index, back.stamp_ns, back.stamp_next_ns),
                (42, 10, 33_000_010)
            );
            assert_eq!(bits(&back.optical_flow.data), bits(&msg.optical_flow.data));
            assert_eq!(
                bits(&b.motion.ego_motion_flow.data),
                bits(&r.motion.ego_motion_flow.data)
            );
            assert_eq!(
                bits(&b.motion.projected_scene_flow.data),
                bits(&r.motion.projected_scene_flow.data)
            );
            assert_eq!(
                bits(&b.motion.scene_flow_m.data),
                bits(&r.motion.scene_flow_m.data)
            );
            assert_eq!(b.motion.scene_flow_m.width, 7);
            assert_eq!(b.rigidity, r.rigidity);
            assert!(same_pose(&b.cam1_from_cam0, &r.cam1_from_cam0));
            assert_eq!(b.residual_px.to_bits(), r.residual_px.to_bits());
            assert_eq!(
                (b.points_used, b.inliers, b.iterations, b.refined, b.aligned),
                (1234, 1000, 7, false, true)
            );
            assert_eq!(b.failure, r.failure);
            // The stage times travel too (NaN: unknown), bit for bit.
            assert_eq!(back.stage_ms.flow, 12.5);
            assert!(back.stage_ms.rigidity.is_nan());
            assert_eq!(back.stage_ms.pose_compose, 3.25);
        }
    }

    fn encoded_frame() -> (SampleHeader, Vec<u8>) {
        encode_to_vec(&frame(4, 3, 0)).unwrap()
    }

    fn decode_frame(h: &SampleHeader, p: &[u8]) -> Result<RgbdFrame, WireError> {
        decode(h, p, &WireLimits::default())
    }

    #[test]
    fn decode_rejects_each_kind_of_corruption() {
        // Each corruption gives its own error (no panic, nothing allocated first).
        let (h, p) = encoded_frame();
        let mut bad = h;
        bad.magic = 0x1234;
        assert!(matches!(
            decode_frame(&bad, &p),
            Err(WireError::BadMagic { found: 0x1234 })
        ));
        let mut bad = h;
        bad.version = 9;
        assert!(matches!(
            decode_frame(&bad, &p),
            Err(WireError::BadVersion { found: 9 })
        ));
        let mut bad = h;
        bad.kind = FlowPairMsg::KIND;
        assert!(matches!(
            decode_frame(&bad, &p),
            Err(WireError::WrongKind { found: 2, .. })
        ));
        let mut bad = h;
        bad.planes[1].offset = 1 << 40;
        let e = decode_frame(&bad, &p).unwrap_err();
        assert!(matches!(e, WireError::BadPlane { index: 1, .. }));
        assert!(e.to_string().contains("beyond the payload"), "{e}");
        let mut bad = h;
        bad.planes[1].width += 1; // len no longer width*height*channels*4
        let e = decode_frame(&bad, &p).unwrap_err();
        assert!(e.to_string().contains("needs"), "{e}");
        let mut bad = h;
        bad.planes[0].width = u32::MAX;
        bad.planes[0].height = u32::MAX;
        bad.planes[0].elem = ELEM_F32;
        bad.planes[0].channels = 4;
        let e = decode_frame(&bad, &p).unwrap_err();
        assert!(e.to_string().contains("overflow"), "{e}");
        let mut bad = h;
        bad.planes[1].offset += 4;
        assert!(decode_frame(&bad, &p)
            .unwrap_err()
            .to_string()
            .contains("aligned"));
        let mut bad = h;
        bad.planes[1].offset = 0;
        assert!(decode_frame(&bad, &p)
            .unwrap_err()
            .to_string()
            .contains("overlaps"));
        let mut bad = h;
        bad.plane_count = 200;
        assert!(matches!(
            decode_frame(&bad, &p),
            Err(WireError::PlaneCount { .. })
        ));
        let mut bad = h;
        bad.planes[5].len_bytes = 1;
        assert!(decode_frame(&bad, &p)
            .unwrap_err()
            .to_string()
            .contains("unused"));
        let mut bad = h;
        bad.flags = 0x80;
        assert!(matches!(
            decode_frame(&bad, &p),
            Err(WireError::UnknownFlags(0x80))
        ));
        assert!(matches!(
            decode_frame(&h, &p[..p.len() - 1]),
            Err(WireError::PayloadLength { .. })
        ));
        let small = WireLimits {
            max_payload_bytes: p.len() - 1,
        };
        assert!(matches!(
            decode::<RgbdFrame>(&h, &p, &small),
            Err(WireError::TooLarge { .. })
        ));
        let end = SampleHeader::end_of_stream(RgbdFrame::KIND);
        assert!(matches!(
            decode_frame(&end, &[]),
            Err(WireError::EndOfStream)
        ));
        assert_eq!(
            decode_any(bytemuck::bytes_of(&end), &[], &WireLimits::default()),
            Ok(SampleKind::EndOfStream(1))
        );
        assert!(matches!(
            decode_any(&[0u8; 10], &[], &WireLimits::default()),
            Err(WireError::HeaderSize { .. })
        ));
        let mut unknown = h;
        unknown.kind = 77;
        assert_eq!(
            decode_any(bytemuck::bytes_of(&unknown), &p, &WireLimits::default()),
            Err(WireError::UnknownKind(77))
        );
    }

    #[test]
    fn decode_rejects_bad_types_and_fields() {
        // Message-level checks: element types per plane, booleans, UTF-8 failure text.
        let (h, p) = encoded_frame();
        let mut bad = h;
        (bad.planes[0].elem, bad.planes[0].channels) = (ELEM_F32, 1);
        bad.planes[0].width = 9; // 36 bytes as 9x1 f32 wide... keep len consistent
        bad.planes[0].height = 1;
        bad.width = 9;
        bad.height = 1;
        let e = decode_frame(&bad, &p).unwrap_err();
        assert!(matches!(e, WireError::PlaneType { index: 0, .. }), "{e}");
        let msg = pair_msg(Some("ok".into()));
        let (h, mut p) = encode_to_vec(&msg).unwrap();
        let mut bad = h;
        bad.integers[3] = 2;
        assert!(decode::<PairMsg>(&bad, &p, &WireLimits::default())
            .unwrap_err()
            .to_string()
            .contains("boolean"));
        let at = h.planes[5].offset as usize;
        p[at] = 0xff;
        assert!(decode::<PairMsg>(&h, &p, &WireLimits::default())
            .unwrap_err()
            .to_string()
            .contains("UTF-8"));
    }

    #[test]
    fn random_corruption_never_panics() {
        // 3000 seeded random bit flips in header and payload, plus random headers: every
        // outcome is Ok or a WireError, and flips of the magic are always rejected.
        let msg = pair_msg(Some("fail".into()));
        let (h, p) = encode_to_vec(&msg).unwrap();
        let hb = bytemuck::bytes_of(&h).to_vec();
        let limits = WireLimits::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut rejected = 0;
        for i in 0..3000 {
            let (mut hb, mut p) = (hb.clone(), p.clone());
            for _ in 0..1 + rng.next_u64() % 4 {
                let r = rng.next_u64() as usize;
                if i % 2 == 0 {
                    let n = hb.len();
                    hb[r % n] ^= 1 << (r / 7 % 8);
                } else {
                    let n = p.len();
                    p[r % n] ^= 1 << (r / 7 % 8);
                }
            }
            rejected += decode_any(&hb, &p, &limits).is_err() as usize;
            let mut magic = bytemuck::bytes_of(&h).to_vec();
            magic[(rng.next_u64() % 4) as usize] ^= 0x10;
            assert!(matches!(
                decode_any(&magic, &p, &limits),
                Err(WireError::BadMagic { .. })
            ));
        }
        assert!(rejected > 500, "only {rejected} corrupt headers rejected");
        for _ in 0..500 {
            let mut hb = vec![0u8; hb.len()];
            hb.iter_mut().for_each(|b| *b = rng.next_u64() as u8);
            hb[..4].copy_from_slice(b"RFLW");
            hb[4..6].copy_from_slice(&VERSION.to_le_bytes());
            assert!(decode_any(&hb, &p, &limits).is_err());
        }
    }

    #[test]
    fn plane_ref_borrows_in_place_when_aligned() {
        // In-place access gives the same pixels as the copy, and refuses a misaligned
        // buffer instead of panicking.
        let f = frame(5, 4, 1);
        let (h, p) = encode_to_vec(&f).unwrap();
        // A 16-aligned copy of the payload (what iceoryx2 hands out).
        let mut aligned = vec![0u128; p.len().div_ceil(16) + 1];
        let buf: &mut [u8] = bytemuck::cast_slice_mut(&mut aligned);
        buf[..p.len()].copy_from_slice(&p);
        let view = WireView::new(&h, &buf[..p.len()], &WireLimits::default()).unwrap();
        let depth = view.plane_ref::<f32>(1, "depth_m").unwrap().unwrap();
        assert_eq!(depth.data, &f.depth_m.data[..]);
        buf.copy_within(0..p.len(), 1);
        let view = WireView::new(&h, &buf[1..p.len() + 1], &WireLimits::default()).unwrap();
        assert!(view.plane_ref::<f32>(1, "depth_m").is_err());
        // ...while the copying decoder accepts any alignment.
        assert_eq!(view.plane::<f32>(1, "depth_m").unwrap(), f.depth_m);
    }

    #[test]
    fn encode_checks_the_buffer() {
        // A buffer of the wrong size is an error, not a partial write.
        let f = frame(2, 2, 0);
        let mut buf = vec![MaybeUninit::<u8>::uninit(); f.payload_len() + 1];
        let mut h = SampleHeader::default();
        assert!(matches!(
            encode(&f, &mut h, &mut buf),
            Err(WireError::BufferSize { .. })
        ));
    }
}
