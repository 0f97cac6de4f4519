//! The messages between the stages (ARCHITECTURE.md "The pipeline"), each in the wire
//! format of [`super::wire`]: the source's [`RgbdFrame`], the flow stage's
//! [`FlowPairMsg`], the rigidity stage's [`RigidityMsg`] and the pose stage's [`PairMsg`]
//! for the sinks. Each says which planes it has and where its scalars go; the layout, the
//! writing and the validation are the wire format's, so no message can get them wrong.
//! [`decode_any`] decodes a sample of any of them (a fuzz target of issue 9).

use super::wire::{
    decode, put_pose, PlaneList, PlaneSrc, SampleHeader, Wire, WireError, WireLimits, WireView,
};
use crate::camera::{Intrinsics, Se3};
use crate::frame::{FlowField, Mask, RgbdFrame};
use crate::motion::MotionFields;
use crate::refine::pair::PairResult;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;
    use crate::pipeline::wire::*;
    use bytemuck::Pod;
    use core::mem::MaybeUninit;
    use nalgebra::Translation3;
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
