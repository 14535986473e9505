"""FRAMEOFDATA against known vectors: byte layouts written out here field by field with struct,
from the published format (docs/natnet.md), not produced by our builder — for NatNet 2.5, 2.6,
2.7, 3.0 and 4.1. Then what a MocapFrame says about those frames' timestamp and latency, and
rigid bodies carrying NaN or infinity.

The version differences the vectors pin down: before 2.6 a frame ends "latency" float,
timecode, subframe, end-of-data tag (no timestamp, no frame params); 2.6 adds the f32 timestamp,
rigid-body, labeled-marker and frame params; 2.7 makes the timestamp f64; 3.0 drops per-body
markers and the latency float and adds the residual and the three high-resolution ticks; 4.1
adds a byte size after every section count, the assets section and the precision timestamp.
"""

from __future__ import annotations

import math
import struct

import pytest

from skinlearn.frames import MocapFrame
from skinlearn.rig.natnet.packets import (
    AssetData,
    ChannelData,
    FrameOfData,
    LabeledMarker,
    MarkerSetData,
    NatNetVersion,
    RigidBodyData,
    RigidBodyMarker,
    build_frame,
    decode_packet,
    to_mocap_frame,
)

V25, V26, V27, V30, V41 = (NatNetVersion(*v) for v in ((2, 5), (2, 6), (2, 7), (3, 0), (4, 1)))
CLOCK_HZ = 3312787


# --- little-endian fields ----------------------------------------------------------------------


def i16(v: int) -> bytes:
    return struct.pack("<h", v)


def i32(*v: int) -> bytes:
    return struct.pack(f"<{len(v)}i", *v)


def u32(*v: int) -> bytes:
    return struct.pack(f"<{len(v)}I", *v)


def u64(*v: int) -> bytes:
    return struct.pack(f"<{len(v)}Q", *v)


def f32(*v: float) -> bytes:
    return struct.pack(f"<{len(v)}f", *v)


def f64(v: float) -> bytes:
    return struct.pack("<d", v)


def cstr(text: str) -> bytes:
    return text.encode() + b"\x00"


def frame_packet(payload: bytes) -> bytes:
    """Header: message id 7 (FRAMEOFDATA), u16 payload byte count."""
    return struct.pack("<HH", 7, len(payload)) + payload


def sized(count: int, body: bytes) -> bytes:
    """A NatNet 4.1 section: count, byte size of what follows, the items."""
    return i32(count, len(body)) + body


# --- the values (exact in f32, so decoded values compare equal) -------------------------------

FRAME_NO = 1234
SET_MARKER = (0.5, 0.25, 0.125)
OTHER = (1.0, 2.0, 3.0)
POS = (0.125, -0.25, 1.5)
QUAT = (0.5, -0.5, 0.5, 0.5)
ERR = 2.0**-10
BODY_MARKER = RigidBodyMarker((0.0625, 0.125, 0.25), 3, 0.015625)
LM_ID, LM_POS, LM_SIZE, LM_PARAMS, LM_RESIDUAL = 0x00070003, (0.5, 0.5, 0.5), 0.015625, 0x0A, 2**-11
TIMECODE, SUBFRAME = 0x01020304, 5
MID, RX, TX = 1416497730518, 1416497745808, 1416497748722  # ticks (the real capture's first frame)


def test_2_5_frame_has_no_timestamp() -> None:
    """Motive ≤ 1.5: the frame ends latency, timecode, subframe, end-of-data tag."""
    payload = b"".join(
        [
            u32(FRAME_NO),  # frame number
            i32(1),  # marker sets: count
            cstr("tip"),  # . name
            i32(1),  # . marker count
            f32(*SET_MARKER),  # . xyz
            i32(1),  # other markers: count
            f32(*OTHER),  # . xyz
            i32(1),  # rigid bodies: count
            i32(7),  # . id
            f32(*POS),  # . x y z
            f32(*QUAT),  # . qx qy qz qw
            i32(1),  # . marker count
            f32(*BODY_MARKER.position_m),  # . marker positions
            i32(BODY_MARKER.id),  # . marker ids
            f32(BODY_MARKER.size_m),  # . marker sizes
            f32(ERR),  # . mean error (no params before 2.6)
            i32(0),  # skeletons: count (2.1+)
            i32(1),  # labeled markers (2.3+): count
            i32(LM_ID),  # . id
            f32(*LM_POS),  # . xyz
            f32(LM_SIZE),  # . size (no params before 2.6)
            f32(8.25),  # "latency"
            u32(TIMECODE, SUBFRAME),  # timecode, subframe
            i32(0),  # end-of-data tag
        ]
    )
    expected = FrameOfData(
        frame_number=FRAME_NO,
        marker_sets=(MarkerSetData("tip", (SET_MARKER,)),),
        other_markers=(OTHER,),
        rigid_bodies=(RigidBodyData(7, POS, QUAT, ERR, 1, (BODY_MARKER,)),),
        labeled_markers=(LabeledMarker(LM_ID, LM_POS, LM_SIZE),),
        latency=8.25,
        timecode=TIMECODE,
        timecode_subframe=SUBFRAME,
        timestamp_s=None,
    )
    packet = frame_packet(payload)
    assert decode_packet(packet, V25) == expected
    assert build_frame(expected, V25) == packet

    mocap = to_mocap_frame(expected, host_time_ns=99, clock_hz=CLOCK_HZ)
    assert math.isnan(mocap.timestamp_s) and mocap.timestamp_ns is None  # not on the wire
    assert math.isnan(mocap.latency_s)  # the float is not a measured latency
    assert mocap.bodies[0].valid  # no params before 2.6: reported as tracked


def _v26_v27_payload(timestamp: bytes, latency: float) -> bytes:
    return b"".join(
        [
            u32(FRAME_NO),  # frame number
            i32(1),  # marker sets: count
            cstr("tip"),
            i32(1),
            f32(*SET_MARKER),
            i32(1),  # other markers: count
            f32(*OTHER),
            i32(1),  # rigid bodies: count
            i32(7),  # . id
            f32(*POS),  # . x y z
            f32(*QUAT),  # . qx qy qz qw
            i32(1),  # . marker count
            f32(*BODY_MARKER.position_m),  # . marker positions
            i32(BODY_MARKER.id),  # . marker ids
            f32(BODY_MARKER.size_m),  # . marker sizes
            f32(ERR),  # . mean error
            i16(0x01),  # . params (2.6+): tracking valid
            i32(0),  # skeletons: count
            i32(1),  # labeled markers: count
            i32(LM_ID),  # . id
            f32(*LM_POS),  # . xyz
            f32(LM_SIZE),  # . size
            i16(LM_PARAMS),  # . params (2.6+)
            f32(latency),  # "latency": Motive 1.6–1.9 put the frame timestamp here
            u32(TIMECODE, SUBFRAME),  # timecode, subframe
            timestamp,  # timestamp (2.6+)
            i16(0x01),  # frame params (2.6+): recording
            i32(0),  # end-of-data tag
        ]
    )


def _v26_v27_expected(timestamp_s: float, latency: float) -> FrameOfData:
    return FrameOfData(
        frame_number=FRAME_NO,
        marker_sets=(MarkerSetData("tip", (SET_MARKER,)),),
        other_markers=(OTHER,),
        rigid_bodies=(RigidBodyData(7, POS, QUAT, ERR, 1, (BODY_MARKER,)),),
        labeled_markers=(LabeledMarker(LM_ID, LM_POS, LM_SIZE, LM_PARAMS),),
        latency=latency,
        timecode=TIMECODE,
        timecode_subframe=SUBFRAME,
        timestamp_s=timestamp_s,
        params=0x01,
    )


def test_2_6_frame_has_an_f32_timestamp() -> None:
    packet = frame_packet(_v26_v27_payload(f32(1356.125), latency=1356.125))
    expected = _v26_v27_expected(1356.125, latency=1356.125)
    assert decode_packet(packet, V26) == expected
    assert build_frame(expected, V26) == packet
    mocap = to_mocap_frame(expected, host_time_ns=99, clock_hz=CLOCK_HZ)
    assert mocap.timestamp_s == 1356.125 and mocap.timestamp_ns == 1_356_125_000_000
    # the "latency" float holds the timestamp (1356 s), not a delay: never reported as latency
    assert math.isnan(mocap.latency_s)


def test_2_7_frame_has_an_f64_timestamp() -> None:
    ts = 1356.117  # not representable in f32: only an f64 read gives it back exactly
    latency_f32 = struct.unpack("<f", f32(ts))[0]
    packet = frame_packet(_v26_v27_payload(f64(ts), latency=ts))
    expected = _v26_v27_expected(ts, latency=latency_f32)
    assert decode_packet(packet, V27) == expected
    assert build_frame(expected, V27) == packet
    mocap = to_mocap_frame(expected, host_time_ns=99, clock_hz=CLOCK_HZ)
    assert mocap.timestamp_s == ts and math.isnan(mocap.latency_s)
    # the same bytes read as 2.6 (f32 timestamp) leave 4 bytes over: refused, not misread
    with pytest.raises(ValueError, match="after the end-of-data tag"):
        decode_packet(packet, V26)


def _v30_body(body_id: int, pose: tuple[float, ...], err: float, params: int) -> bytes:
    """A 3.0+ rigid body: id, x y z, qx qy qz qw, mean error, params (38 bytes)."""
    return i32(body_id) + f32(*pose) + f32(err) + i16(params)


def _v30_marker() -> bytes:
    """A 3.0+ labeled marker: id, x y z, size, params, residual (26 bytes)."""
    return i32(LM_ID) + f32(*LM_POS) + f32(LM_SIZE) + i16(LM_PARAMS) + f32(LM_RESIDUAL)


def test_3_0_frame() -> None:
    payload = b"".join(
        [
            u32(FRAME_NO),  # frame number
            i32(1),  # marker sets
            cstr("tip"),
            i32(1),
            f32(*SET_MARKER),
            i32(1),  # other markers
            f32(*OTHER),
            i32(1),  # rigid bodies (no per-body markers from 3.0)
            _v30_body(7, (*POS, *QUAT), ERR, 0x01),
            i32(0),  # skeletons
            i32(1),  # labeled markers
            _v30_marker(),
            i32(0),  # force plates (2.9+)
            i32(0),  # devices (2.11+)
            u32(TIMECODE, SUBFRAME),  # timecode, subframe (no latency float from 3.0)
            f64(1356.117),  # timestamp
            u64(MID, RX, TX),  # mid-exposure, camera data received, transmit ticks
            i16(0x01),  # frame params
            i32(0),  # end-of-data tag
        ]
    )
    expected = FrameOfData(
        frame_number=FRAME_NO,
        marker_sets=(MarkerSetData("tip", (SET_MARKER,)),),
        other_markers=(OTHER,),
        rigid_bodies=(RigidBodyData(7, POS, QUAT, ERR, 1),),
        labeled_markers=(LabeledMarker(LM_ID, LM_POS, LM_SIZE, LM_PARAMS, LM_RESIDUAL),),
        timecode=TIMECODE,
        timecode_subframe=SUBFRAME,
        timestamp_s=1356.117,
        mid_exposure_ticks=MID,
        camera_data_received_ticks=RX,
        transmit_ticks=TX,
        params=0x01,
    )
    packet = frame_packet(payload)
    assert decode_packet(packet, V30) == expected
    assert build_frame(expected, V30) == packet
    mocap = to_mocap_frame(expected, host_time_ns=99, clock_hz=CLOCK_HZ)
    assert mocap.timestamp_s == 1356.117
    assert mocap.latency_s == (TX - MID) / CLOCK_HZ
    assert mocap.latency_s == pytest.approx(5.495e-3, abs=1e-6)


def test_4_1_frame() -> None:
    asset = b"".join(
        [
            i32(5),  # asset id
            i32(1),  # rigid body count
            _v30_body(70, (*POS, *QUAT), ERR, 0x01),
            i32(1),  # marker count
            _v30_marker(),
        ]
    )
    device = i32(9) + i32(1) + i32(2) + f32(0.5, -0.5)  # id, channel count, samples, values
    payload = b"".join(
        [
            u32(FRAME_NO),
            sized(1, cstr("tip") + i32(1) + f32(*SET_MARKER)),  # marker sets
            sized(1, f32(*OTHER)),  # other markers
            sized(1, _v30_body(7, (*POS, *QUAT), ERR, 0x01)),  # rigid bodies
            sized(0, b""),  # skeletons
            sized(1, asset),  # assets (4.1+), between skeletons and labeled markers
            sized(1, _v30_marker()),  # labeled markers
            sized(0, b""),  # force plates
            sized(1, device),  # devices
            u32(TIMECODE, SUBFRAME),
            f64(1356.117),  # timestamp
            u64(MID, RX, TX),  # high-resolution ticks
            u32(1700000000, 123456),  # precision (PTP) timestamp: seconds, fraction (4.1+)
            i16(0x03),  # frame params: recording, models changed
            i32(0),  # end-of-data tag
        ]
    )
    marker = LabeledMarker(LM_ID, LM_POS, LM_SIZE, LM_PARAMS, LM_RESIDUAL)
    expected = FrameOfData(
        frame_number=FRAME_NO,
        marker_sets=(MarkerSetData("tip", (SET_MARKER,)),),
        other_markers=(OTHER,),
        rigid_bodies=(RigidBodyData(7, POS, QUAT, ERR, 1),),
        assets=(AssetData(5, (RigidBodyData(70, POS, QUAT, ERR, 1),), (marker,)),),
        labeled_markers=(marker,),
        devices=(ChannelData(9, ((0.5, -0.5),)),),
        timecode=TIMECODE,
        timecode_subframe=SUBFRAME,
        timestamp_s=1356.117,
        mid_exposure_ticks=MID,
        camera_data_received_ticks=RX,
        transmit_ticks=TX,
        precision_timestamp_s=1700000000,
        precision_timestamp_frac=123456,
        params=0x03,
    )
    packet = frame_packet(payload)
    assert decode_packet(packet, V41) == expected
    assert build_frame(expected, V41) == packet
    mocap = to_mocap_frame(expected, host_time_ns=99, clock_hz=CLOCK_HZ)
    assert [b.id for b in mocap.bodies] == [7]  # asset bodies are not top-level bodies
    assert mocap.latency_s == (TX - MID) / CLOCK_HZ


# --- NaN and infinity --------------------------------------------------------------------------

BAD = [math.nan, math.inf, -math.inf]
FIELDS = ["x", "y", "z", "qx", "qy", "qz", "qw", "mean error"]


def _v30_two_bodies(bad_field: int, bad: float, timestamp: float = 12.5) -> bytes:
    """A 3.0 frame with body 1 fine and body 2 carrying ``bad`` in one of its 8 floats."""
    values = [*POS, *QUAT, ERR]
    values[bad_field] = bad
    payload = b"".join(
        [
            u32(FRAME_NO),
            i32(0),  # marker sets
            i32(0),  # other markers
            i32(2),  # rigid bodies
            _v30_body(1, (*POS, *QUAT), ERR, 0x01),
            i32(2) + f32(*values) + i16(0x01),  # says "tracking valid", but has a NaN/inf
            i32(0),  # skeletons
            i32(0),  # labeled markers
            i32(0),  # force plates
            i32(0),  # devices
            u32(0, 0),
            f64(timestamp),
            u64(MID, RX, TX),
            i16(0),
            i32(0),
        ]
    )
    return frame_packet(payload)


@pytest.mark.parametrize("bad", BAD, ids=str)
@pytest.mark.parametrize("field", range(8), ids=FIELDS)
def test_a_body_with_a_non_finite_value_is_untracked(field: int, bad: float) -> None:
    frame = decode_packet(_v30_two_bodies(field, bad), V30)
    assert isinstance(frame, FrameOfData)
    raw = frame.rigid_bodies[1]
    assert raw.tracking_valid  # the server said "valid" ...
    mocap = to_mocap_frame(frame, host_time_ns=5, names={1: "base", 2: "tip"}, clock_hz=CLOCK_HZ)
    base, tip = mocap.body("base"), mocap.body("tip")
    assert base is not None and tip is not None
    assert not tip.valid  # ... but a NaN/inf pose or error is not a tracked pose
    assert base.valid and base.position_m == POS and base.orientation == QUAT  # the other body
    # the frame itself goes on: number, timing and latency are intact
    assert (mocap.frame_number, mocap.timestamp_s, mocap.host_time_ns) == (FRAME_NO, 12.5, 5)
    assert mocap.latency_s == pytest.approx((TX - MID) / CLOCK_HZ)
    # nothing is hidden: the numbers as received stay visible
    values = (*tip.position_m, *tip.orientation, tip.mean_error_m)
    got = values[field]
    assert got == bad or (math.isnan(got) and math.isnan(bad))


def test_a_pre_2_6_body_with_nan_is_untracked() -> None:
    """Before 2.6 there are no params: every body counts as tracked unless it carries NaN."""
    body = RigidBodyData(2, (math.nan, 0.0, 0.0), QUAT, ERR)
    frame = decode_packet(build_frame(FrameOfData(1, rigid_bodies=(body,)), V25), V25)
    assert isinstance(frame, FrameOfData)
    assert not to_mocap_frame(frame, 0).bodies[0].valid


@pytest.mark.parametrize("bad", BAD, ids=str)
def test_a_non_finite_timestamp_is_not_a_timestamp(bad: float) -> None:
    frame = decode_packet(_v30_two_bodies(0, 0.125, timestamp=bad), V30)
    assert isinstance(frame, FrameOfData)
    mocap = to_mocap_frame(frame, host_time_ns=5, clock_hz=CLOCK_HZ)
    assert math.isnan(mocap.timestamp_s) and mocap.timestamp_ns is None
    assert all(b.valid for b in mocap.bodies)  # the poses are fine
    assert math.isfinite(mocap.latency_s)


@pytest.mark.parametrize("clock_hz", [math.nan, math.inf, 0.0, -1.0, 5e-324])
def test_latency_is_never_infinite(clock_hz: float) -> None:
    frame = decode_packet(_v30_two_bodies(0, 0.125), V30)
    assert isinstance(frame, FrameOfData)
    assert math.isnan(to_mocap_frame(frame, 0, clock_hz=clock_hz).latency_s)


@pytest.mark.parametrize(
    ("timestamp_s", "ns"),
    [
        (0.0, 0),
        (1356.117, 1_356_117_000_000),
        (17.9e9, 17_900_000_000 * 10**9),  # still inside a u64 of ns
        (-0.5, None),
        (1e300, None),
        (math.nan, None),
        (math.inf, None),
    ],
)
def test_timestamp_ns_only_for_a_representable_timestamp(
    timestamp_s: float, ns: int | None
) -> None:
    frame = MocapFrame(1, timestamp_s, math.nan, (), host_time_ns=0)
    assert frame.timestamp_ns == ns
