"""The NatNet wire format: real Motive 2.1 packets, the official SampleClient's printout of the
same session, builder→parser round trips (3.0, 4.1 and 2.x) and malformed input."""

from __future__ import annotations

import contextlib
import math
import re
import struct
import time
import tracemalloc
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skinlearn.rig.natnet.packets import (
    AssetData,
    AssetDescription,
    CameraDescription,
    ChannelData,
    Connect,
    DeviceDescription,
    EchoRequest,
    EchoResponse,
    Empty,
    ForcePlateDescription,
    FrameOfData,
    LabeledMarker,
    MarkerDescription,
    MarkerSetData,
    MarkerSetDescription,
    Message,
    MessageId,
    MessageString,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    Request,
    Response,
    RigidBodyData,
    RigidBodyDescription,
    RigidBodyMarker,
    RigidBodyMarkerDescription,
    ServerInfo,
    SkeletonData,
    SkeletonDescription,
    UnknownDescription,
    UnknownMessageError,
    build_frame,
    build_modeldef,
    build_packet,
    decode_packet,
    encode_packet,
    parse_frame,
    split_packet,
    to_mocap_frame,
)
from skinlearn.rig.natnet.pcap import read_udp

FIXTURES = Path(__file__).parent / "fixtures" / "natnet-motive-2.1"
V3 = NatNetVersion(3, 0)
V41 = NatNetVersion(4, 1)
CLOCK_HZ = 3312787


def fixture(name: str) -> bytes:
    return (FIXTURES / name).read_bytes()


# --- known vectors (values from the fixture README) -------------------------------------------


def test_header_ids_are_the_natnet_ones() -> None:
    assert [int(m) for m in MessageId] == [*range(15), 100]
    # the byte count is unsigned: a payload above 32767 bytes keeps its size
    packet = build_packet(MessageId.MESSAGESTRING, b"x" * 40000)
    assert split_packet(packet) == (MessageId.MESSAGESTRING, b"x" * 40000)


def test_serverinfo_v3() -> None:
    info = decode_packet(fixture("serverinfo_packet_v3.bin"))
    assert info == ServerInfo(
        app_name="Motive",
        app_version=NatNetVersion(2, 1, 0, 0),
        natnet_version=NatNetVersion(3, 0, 0, 0),
        clock_hz=CLOCK_HZ,
        data_port=1511,
        multicast=True,
        multicast_group="239.255.42.99",
    )


def test_connect_and_discovery_v3() -> None:
    connect = decode_packet(fixture("connect_packet_v3.bin"))
    discovery = decode_packet(fixture("discovery_packet_v3.bin"))
    expected = Connect("NatNetLib", NatNetVersion(3, 0), NatNetVersion(3, 0))
    assert connect == expected
    assert discovery == replace(expected, discovery=True)
    # the client's own packets are byte-identical when rebuilt
    assert encode_packet(connect) == fixture("connect_packet_v3.bin")
    assert encode_packet(discovery) == fixture("discovery_packet_v3.bin")


def test_echo_request_and_response_v3() -> None:
    req = decode_packet(fixture("echorequest_packet_v3.bin"))
    resp = decode_packet(fixture("echoresponse_packet_v3.bin"))
    assert req == EchoRequest(278554190)
    assert resp == EchoResponse(278554190, 1416498545924)
    assert encode_packet(req) == fixture("echorequest_packet_v3.bin")
    assert encode_packet(resp) == fixture("echoresponse_packet_v3.bin")


def test_request_modeldef_v3() -> None:
    msg = decode_packet(fixture("requestmodeldef_packet_v3.bin"))
    assert msg == Empty(MessageId.REQUEST_MODELDEF)
    assert encode_packet(msg) == fixture("requestmodeldef_packet_v3.bin")


def test_modeldef_v3() -> None:
    model = decode_packet(fixture("modeldef_packet_v3.bin"), V3)
    assert isinstance(model, ModelDef)
    rb, quad, everything = model.descriptions
    assert isinstance(rb, RigidBodyDescription)
    assert (rb.name, rb.id, rb.parent_id, rb.offset_m) == ("RaceQuad", 2, -1, (0.0, 0.0, 0.0))
    # the SampleClient prints the marker offsets to 2 decimals
    printed = [(0.16, 0.04, -0.03), (-0.03, 0.04, -0.02), (0.19, -0.03, 0.15)]
    printed += [(-0.07, 0.00, 0.03), (-0.06, -0.03, -0.14)]
    assert len(rb.markers) == 5
    for m, p in zip(rb.markers, printed, strict=True):
        assert m.offset_m == pytest.approx(p, abs=0.0051)
        assert m.active_label == 0 and m.name == ""
    assert quad == MarkerSetDescription("RaceQuad", tuple(f"Marker{i}" for i in range(1, 6)))
    assert everything == MarkerSetDescription("all", tuple(f"RaceQuad_{i}" for i in range(1, 6)))
    assert model.rigid_body_names() == {2: "RaceQuad"}
    assert encode_packet(model, V3) == fixture("modeldef_packet_v3.bin")


def test_first_frame_v3() -> None:
    frame = decode_packet(fixture("mocapframe_packet_v3.bin"), V3)
    assert isinstance(frame, FrameOfData)
    assert frame.frame_number == 162734
    (rb,) = frame.rigid_bodies
    assert rb.id == 2
    assert rb.position_m == pytest.approx((0.1744466, 1.4471314, -0.7343040), rel=1e-6)
    assert rb.orientation == pytest.approx(
        (-0.05459423, 0.5099482, 0.04370357, -0.8573577), rel=1e-6
    )
    assert rb.mean_error_m == pytest.approx(0.0005152203, rel=1e-6)
    assert rb.tracking_valid and rb.markers == ()
    assert len(frame.other_markers) == 5
    assert len(frame.labeled_markers) == 6
    m0 = frame.labeled_markers[0]
    assert (m0.model_id, m0.marker_id, m0.params) == (2, 1, 10)
    assert m0.position_m == pytest.approx((0.1272162, 1.5050275, -0.8858284), rel=1e-6)
    assert m0.size_m == pytest.approx(0.02143982, rel=1e-6)
    assert m0.residual == pytest.approx(0.0002074828, rel=1e-6)
    unlabeled = frame.labeled_markers[-1]
    assert (unlabeled.model_id, unlabeled.marker_id) == (0, 50007)
    assert unlabeled.unlabeled and unlabeled.point_cloud_solved
    assert frame.timestamp_s == pytest.approx(1356.117, abs=5e-4)
    assert frame.mid_exposure_ticks == 1416497730518
    assert frame.camera_data_received_ticks == 1416497745808
    assert frame.transmit_ticks == 1416497748722
    assert frame.skeletons == frame.assets == frame.force_plates == frame.devices == ()
    assert (frame.timecode, frame.timecode_subframe, frame.params) == (0, 0, 0)
    assert encode_packet(frame, V3) == fixture("mocapframe_packet_v3.bin")


def test_to_mocap_frame_latency_and_names() -> None:
    frame = decode_packet(fixture("mocapframe_packet_v3.bin"), V3)
    assert isinstance(frame, FrameOfData)
    mocap = to_mocap_frame(frame, host_time_ns=123, names={2: "RaceQuad"}, clock_hz=CLOCK_HZ)
    assert mocap.frame_number == 162734 and mocap.host_time_ns == 123
    assert mocap.latency_s == pytest.approx((1416497748722 - 1416497730518) / CLOCK_HZ)
    assert mocap.latency_s == pytest.approx(5.495e-3, abs=1e-6)  # SampleClient: 5.50 ms
    body = mocap.body("RaceQuad")
    assert body is not None and body.id == 2 and body.valid
    assert body.position_m == frame.rigid_bodies[0].position_m
    assert [m.id for m in mocap.markers] == [m.id for m in frame.labeled_markers]
    assert math.isnan(to_mocap_frame(frame, 0).latency_s)  # clock unknown
    lost = replace(frame, rigid_bodies=(replace(frame.rigid_bodies[0], params=0),))
    assert not to_mocap_frame(lost, 0).bodies[0].valid


def test_every_udp_payload_in_the_capture_decodes() -> None:
    kinds: dict[MessageId, int] = {}
    for d in read_udp(FIXTURES / "traffic.pcapng"):
        msg = decode_packet(d.payload, V3)
        mid = MessageId(split_packet(d.payload)[0])
        kinds[mid] = kinds.get(mid, 0) + 1
        if isinstance(msg, Response) and len(msg.payload) == 4 and mid == MessageId.RESPONSE:
            assert msg.as_int() == 0 or msg.as_float() == 120.0  # "FrameRate" → 120.0
    assert kinds[MessageId.FRAMEOFDATA] == 518
    assert kinds[MessageId.ECHOREQUEST] == kinds[MessageId.ECHORESPONSE] == 9
    assert sum(kinds.values()) == 550


def test_frame_rate_response_in_the_capture() -> None:
    datagrams = list(read_udp(FIXTURES / "traffic.pcapng"))
    for i, d in enumerate(datagrams):
        msg = decode_packet(d.payload)
        if isinstance(msg, Request) and msg.command == "FrameRate":
            answer = next(
                decode_packet(x.payload)
                for x in datagrams[i + 1 :]
                if x.dst == d.src and split_packet(x.payload)[0] == MessageId.RESPONSE
            )
            assert isinstance(answer, Response) and answer.as_float() == 120.0
            return
    pytest.fail("no FrameRate request in the capture")


# --- the SampleClient printout ----------------------------------------------------------------


@dataclass
class PrintedFrame:
    frame_id: int
    timestamp: float = math.nan
    software_latency_ms: float = math.nan
    system_latency_ms: float = math.nan
    other: list[tuple[float, float, float]] = field(default_factory=list)
    bodies: list[tuple[int, float, int, tuple[float, ...]]] = field(default_factory=list)
    labeled: list[tuple[int, int, int, int, int, float, tuple[float, ...]]] = field(
        default_factory=list
    )


_NUM = r"(-?\d+(?:\.\d+)?)"
_RE_FRAME = re.compile(r"^FrameID : (\d+)$")
_RE_TS = re.compile(rf"^Timestamp : {_NUM}$")
_RE_SOFT = re.compile(rf"^Software latency : {_NUM} milliseconds$")
_RE_SYS = re.compile(rf"^System latency : {_NUM} milliseconds$")
_RE_OTHER = re.compile(rf"^Other Marker \d+ : {_NUM}\t{_NUM}\t{_NUM}$")
_RE_RB = re.compile(rf"^Rigid Body \[ID=(\d+)\s+Error={_NUM}\s+Valid=(\d)\]$")
_RE_POSE = re.compile(r"^\t" + r"\t".join([_NUM] * 7) + "$")
_RE_LM = re.compile(
    r"^Labeled Marker \[ModelID=(\d+), MarkerID=(\d+), Occluded=(\d), PCSolved=(\d), "
    rf"ModelSolved=(\d)\] \[size={_NUM}\] \[pos={_NUM},{_NUM},{_NUM}\]$"
)


def parse_sample_client(text: str) -> list[PrintedFrame]:
    """The SampleClient's frames; lines of other threads interleaved with them are skipped."""
    frames: list[PrintedFrame] = []
    pending_body: tuple[int, float, int] | None = None
    for line in text.splitlines():
        line = line.rstrip("\r")
        if m := _RE_FRAME.match(line):
            frames.append(PrintedFrame(int(m[1])))
            continue
        if not frames:
            continue
        f = frames[-1]
        if m := _RE_TS.match(line):
            f.timestamp = float(m[1])
        elif m := _RE_SOFT.match(line):
            f.software_latency_ms = float(m[1])
        elif m := _RE_SYS.match(line):
            f.system_latency_ms = float(m[1])
        elif m := _RE_OTHER.match(line):
            f.other.append((float(m[1]), float(m[2]), float(m[3])))
        elif m := _RE_RB.match(line):
            pending_body = (int(m[1]), float(m[2]), int(m[3]))
        elif (m := _RE_POSE.match(line)) and pending_body is not None:
            f.bodies.append((*pending_body, tuple(float(v) for v in m.groups())))
            pending_body = None
        elif m := _RE_LM.match(line):
            model, marker, occ, pc, ms = (int(v) for v in m.groups()[:5])
            size = float(m[6])
            f.labeled.append(
                (model, marker, occ, pc, ms, size, tuple(float(v) for v in m.groups()[6:]))
            )
    return frames


def close2(value: float, printed: float) -> bool:
    """``printed`` is ``value`` printed with 2 decimals."""
    return abs(value - printed) <= 0.005 + 1e-9


def test_capture_agrees_with_the_sample_client_printout() -> None:
    printed = parse_sample_client((FIXTURES / "SampleClient_output.txt").read_text("utf-8"))
    # The printout covers the first 251 of the capture's 518 frames, consecutively.
    assert len(printed) == 251
    ids = [p.frame_id for p in printed]
    assert ids == list(range(162734, 162734 + 251))
    frames = {}
    for d in read_udp(FIXTURES / "traffic.pcapng"):
        msg = decode_packet(d.payload, V3)
        if isinstance(msg, FrameOfData):
            frames[msg.frame_number] = msg
    assert sorted(frames) == list(range(162734, 163252))  # 518 consecutive frames
    for p in printed:
        f = frames[p.frame_id]
        assert close2(f.timestamp_s, p.timestamp), p.frame_id
        mocap = to_mocap_frame(f, 0, clock_hz=CLOCK_HZ)
        assert close2(mocap.latency_s * 1e3, p.system_latency_ms), p.frame_id
        software_ms = (f.transmit_ticks - f.camera_data_received_ticks) / CLOCK_HZ * 1e3
        assert close2(software_ms, p.software_latency_ms), p.frame_id
        assert len(f.other_markers) == len(p.other) == 5
        for got, want in zip(f.other_markers, p.other, strict=True):
            assert all(close2(g, w) for g, w in zip(got, want, strict=True)), p.frame_id
        assert len(f.rigid_bodies) == len(p.bodies) == 1
        for rb, (rb_id, err, valid, pose) in zip(f.rigid_bodies, p.bodies, strict=True):
            assert rb.id == rb_id and close2(rb.mean_error_m, err)
            assert int(rb.tracking_valid) == valid
            values = (*rb.position_m, *rb.orientation)
            assert all(close2(g, w) for g, w in zip(values, pose, strict=True)), p.frame_id
        assert len(f.labeled_markers) == len(p.labeled) == 6
        for lm, (model, marker, occ, pc, ms, size, pos) in zip(
            f.labeled_markers, p.labeled, strict=True
        ):
            assert (lm.model_id, lm.marker_id) == (model, marker)
            assert (int(lm.occluded), int(lm.point_cloud_solved), int(lm.model_solved)) == (
                occ,
                pc,
                ms,
            )
            assert close2(lm.size_m, size)
            assert all(close2(g, w) for g, w in zip(lm.position_m, pos, strict=True))


# --- malformed input --------------------------------------------------------------------------


def test_truncated_and_impossible_packets_raise_decode_error() -> None:
    frame = fixture("mocapframe_packet_v3.bin")
    with pytest.raises(NatNetDecodeError, match="header"):
        decode_packet(b"\x07\x00", V3)
    with pytest.raises(NatNetDecodeError, match="truncated packet"):
        decode_packet(frame[:-1], V3)  # datagram shorter than its header says
    # rigid-body count 0x7fffffff: far more than the bytes left
    corrupt = bytearray(frame)
    struct.pack_into("<i", corrupt, 0x4C, 0x7FFFFFFF)
    with pytest.raises(NatNetDecodeError, match="rigid body count"):
        decode_packet(bytes(corrupt), V3)
    negative = bytearray(frame)
    struct.pack_into("<i", negative, 0x0C, -1)
    with pytest.raises(NatNetDecodeError, match="negative"):
        decode_packet(bytes(negative), V3)
    # a 3.0 frame read as 4.1 (size fields expected) or as 2.x fails rather than misreads
    for wrong in (V41, NatNetVersion(2, 10)):
        with pytest.raises(NatNetDecodeError):
            decode_packet(frame, wrong)
    with pytest.raises(NatNetDecodeError, match="version"):
        decode_packet(frame)  # no version at all
    with pytest.raises(NatNetDecodeError, match="not supported"):
        parse_frame(split_packet(frame)[1], NatNetVersion(1, 4))


def test_unknown_message_id() -> None:
    with pytest.raises(UnknownMessageError) as info:
        decode_packet(build_packet(42, b"abc"), V3)
    assert info.value.message_id == 42
    assert isinstance(info.value, NatNetDecodeError)


def test_sized_section_must_match_its_contents() -> None:
    frame = FrameOfData(1, rigid_bodies=(RigidBodyData(3, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),))
    packet = bytearray(build_frame(frame, V41))
    # payload: frame number, marker sets (count, size), others (count, size), bodies (count, size)
    size_at = 4 + 4 + 8 + 8 + 4
    assert struct.unpack_from("<i", packet, size_at)[0] == 38
    struct.pack_into("<i", packet, size_at, 40)
    with pytest.raises(NatNetDecodeError, match="size"):
        decode_packet(bytes(packet), V41)


def test_short_server_info_and_responses() -> None:
    info = fixture("serverinfo_packet_v3.bin")
    with pytest.raises(NatNetDecodeError):
        decode_packet(build_packet(MessageId.SERVERINFO, split_packet(info)[1][:270]))
    two_x = ServerInfo("Motive", NatNetVersion(1, 10), NatNetVersion(2, 10))
    assert decode_packet(encode_packet(two_x)) == two_x  # 2.x: no clock, port, group
    with pytest.raises(NatNetDecodeError):
        Response(b"\x00\x00").as_float()
    assert Response.of_text("OK").as_text() == "OK"
    assert decode_packet(encode_packet(MessageString("hello"))) == MessageString("hello")


# --- round trips ------------------------------------------------------------------------------

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
f64 = st.floats(allow_nan=False, allow_infinity=False)
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 2**16 - 1)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
vec3 = st.tuples(f32, f32, f32)
quat = st.tuples(f32, f32, f32, f32)
names = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=10)


def small(elements: st.SearchStrategy[Any], n: int = 3) -> st.SearchStrategy[tuple[Any, ...]]:
    return st.lists(elements, max_size=n).map(tuple)


ALL_VERSIONS = [
    NatNetVersion(2, 0),
    NatNetVersion(2, 5),
    NatNetVersion(2, 6),
    NatNetVersion(2, 7),
    NatNetVersion(2, 9),
    NatNetVersion(2, 11),
    V3,
    NatNetVersion(3, 1),
    NatNetVersion(4, 0),
    V41,
]


def frames_for(v: NatNetVersion) -> st.SearchStrategy[FrameOfData]:
    """Random frames carrying exactly what NatNet ``v`` can carry."""
    v26, v3 = v >= (2, 6), v >= (3, 0)
    body = st.builds(
        RigidBodyData,
        id=i32,
        position_m=vec3,
        orientation=quat,
        mean_error_m=f32,
        params=u16 if v26 else st.just(1),
        markers=st.just(()) if v3 else small(st.builds(RigidBodyMarker, vec3, i32, f32)),
    )
    marker = st.builds(
        LabeledMarker,
        id=i32,
        position_m=vec3,
        size_m=f32,
        params=u16 if v26 else st.just(0),
        residual=f32 if v3 else st.just(0.0),
    )
    v3_body = st.builds(RigidBodyData, i32, vec3, quat, f32, u16)
    v3_marker = st.builds(LabeledMarker, i32, vec3, f32, u16, f32)
    channels = small(st.builds(ChannelData, i32, small(small(f32, 4))))
    empty: st.SearchStrategy[tuple[()]] = st.just(())
    return st.builds(
        FrameOfData,
        frame_number=u32,
        marker_sets=small(st.builds(MarkerSetData, names, small(vec3))),
        other_markers=small(vec3),
        rigid_bodies=small(body),
        skeletons=small(st.builds(SkeletonData, i32, small(body))) if v >= (2, 1) else empty,
        assets=small(st.builds(AssetData, i32, small(v3_body), small(v3_marker)))
        if v >= (4, 1)
        else empty,
        labeled_markers=small(marker) if v >= (2, 3) else empty,
        force_plates=channels if v >= (2, 9) else empty,
        devices=channels if v >= (2, 11) else empty,
        latency=st.just(0.0) if v3 else f32,
        timecode=u32,
        timecode_subframe=u32,
        # no timestamp field before 2.6; f32 in 2.6, f64 from 2.7
        timestamp_s=f64 if v >= (2, 7) else f32 if v26 else st.none(),
        mid_exposure_ticks=u64 if v3 else st.just(0),
        camera_data_received_ticks=u64 if v3 else st.just(0),
        transmit_ticks=u64 if v3 else st.just(0),
        precision_timestamp_s=u32 if v >= (4, 1) else st.just(0),
        precision_timestamp_frac=u32 if v >= (4, 1) else st.just(0),
        params=u16 if v26 else st.just(0),
    )


def modeldefs_for(v: NatNetVersion) -> st.SearchStrategy[ModelDef]:
    v3, v4 = v >= (3, 0), v >= (4, 0)
    rb_marker = st.builds(RigidBodyMarkerDescription, vec3, i32, names if v4 else st.just(""))
    rb = st.builds(
        RigidBodyDescription,
        names,
        i32,
        i32,
        vec3,
        small(rb_marker) if v3 else st.just(()),
    )
    kinds = [
        st.builds(MarkerSetDescription, names, small(names)),
        rb,
        st.builds(SkeletonDescription, names, i32, small(rb)),
        st.builds(
            ForcePlateDescription,
            i32,
            names,
            f32,
            f32,
            vec3,
            st.lists(f32, min_size=144, max_size=144).map(tuple),
            st.tuples(vec3, vec3, vec3, vec3),
            i32,
            i32,
            small(names),
        ),
        st.builds(DeviceDescription, i32, names, names, i32, i32, small(names)),
        st.builds(CameraDescription, names, vec3, quat),
    ]
    if v >= (4, 1):
        marker = st.builds(MarkerDescription, names, i32, vec3, f32, u16)
        kinds.append(st.builds(AssetDescription, names, i32, i32, small(rb), small(marker)))
        kinds.append(st.builds(UnknownDescription, st.integers(7, 1000), st.binary(max_size=20)))
    return st.builds(ModelDef, small(st.one_of(kinds), 4))


@pytest.mark.parametrize("version", [V3, V41], ids=str)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_frames_round_trip(version: NatNetVersion, data: st.DataObject) -> None:
    frame = data.draw(frames_for(version))
    packet = build_frame(frame, version)
    assert decode_packet(packet, version) == frame


@pytest.mark.parametrize("version", [v for v in ALL_VERSIONS if v not in (V3, V41)], ids=str)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_frames_round_trip_other_versions(
    version: NatNetVersion, data: st.DataObject
) -> None:
    frame = data.draw(frames_for(version))
    assert decode_packet(build_frame(frame, version), version) == frame


@pytest.mark.parametrize("version", [V3, NatNetVersion(4, 0), V41], ids=str)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_modeldefs_round_trip(version: NatNetVersion, data: st.DataObject) -> None:
    model = data.draw(modeldefs_for(version))
    assert decode_packet(build_modeldef(model, version), version) == model


def test_round_trip_example_frames_3_0_and_4_1() -> None:
    body = RigidBodyData(7, (0.125, -0.25, 1.5), (0.0, 0.0, 0.7071067690849304, 0.7071067690849304))
    frame = FrameOfData(
        frame_number=42,
        marker_sets=(MarkerSetData("tip", ((0.5, 0.25, 0.125),)),),
        rigid_bodies=(body,),
        skeletons=(SkeletonData(1, (body,)),),
        assets=(AssetData(5, (body,), (LabeledMarker(65537, (1.0, 2.0, 3.0), 0.015625, 8, 0.5),)),),
        labeled_markers=(LabeledMarker(0x00070003, (0.5, 0.5, 0.5), 0.015625, 0x0A, 0.25),),
        timestamp_s=12.5,
        mid_exposure_ticks=1000,
        camera_data_received_ticks=1500,
        transmit_ticks=1600,
        precision_timestamp_s=7,
        precision_timestamp_frac=9,
        params=3,
    )
    v41 = build_frame(frame, V41)
    assert decode_packet(v41, V41) == frame
    # 3.0 cannot carry assets or the precision timestamp: they are left out
    v3 = decode_packet(build_frame(frame, V3), V3)
    assert v3 == replace(frame, assets=(), precision_timestamp_s=0, precision_timestamp_frac=0)
    # 4.1 adds 8 section sizes, the asset section (count + one asset) and the PTP timestamp
    asset_bytes = 4 + 4 + 38 + 4 + 26
    assert len(v41) - len(build_frame(frame, V3)) == 8 * 4 + 4 + asset_bytes + 8


def test_round_trip_2x_per_body_markers() -> None:
    body = RigidBodyData(
        1,
        (1.0, 2.0, 3.0),
        (0.0, 0.0, 0.0, 1.0),
        0.25,
        1,
        (RigidBodyMarker((1.0, 1.0, 1.0), 5, 0.5),),
    )
    frame = FrameOfData(9, rigid_bodies=(body,), latency=2.5, timestamp_s=2.5)
    v25, v210 = NatNetVersion(2, 5), NatNetVersion(2, 10)
    assert decode_packet(build_frame(frame, v210), v210) == frame
    # 2.5 has no timestamp field: the builder leaves it out, the parser reports None
    assert decode_packet(build_frame(frame, v25), v25) == replace(frame, timestamp_s=None)
    # 2.10 adds: the f64 timestamp, body params, the force plate count, frame params
    assert len(build_frame(frame, v210)) - len(build_frame(frame, v25)) == 8 + 2 + 4 + 2
    with pytest.raises(ValueError, match="timestamp"):
        build_frame(replace(frame, timestamp_s=None), v210)


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=400), version=st.sampled_from(ALL_VERSIONS))
def test_random_bytes_only_raise_decode_errors(data: bytes, version: NatNetVersion) -> None:
    for packet in (data, build_packet(MessageId.FRAMEOFDATA, data), build_packet(5, data)):
        with contextlib.suppress(NatNetDecodeError):
            decode_packet(packet, version)


@pytest.mark.parametrize("version", [V3, V41], ids=str)
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_truncations_and_corruptions_only_raise_decode_errors(
    version: NatNetVersion, data: st.DataObject
) -> None:
    frame = data.draw(frames_for(version))
    payload = split_packet(build_frame(frame, version))[1]
    # every strict prefix, with a consistent header, is a truncated frame
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(NatNetDecodeError):
        decode_packet(build_packet(MessageId.FRAMEOFDATA, payload[:cut]), version)
    # an overwritten 4-byte word (often a count or a size) decodes or fails cleanly
    corrupt = bytearray(payload)
    at = data.draw(st.integers(0, max(0, len(payload) - 4)))
    corrupt[at : at + 4] = struct.pack("<i", data.draw(i32))
    with contextlib.suppress(NatNetDecodeError):
        decode_packet(build_packet(MessageId.FRAMEOFDATA, bytes(corrupt)), version)
    model = data.draw(modeldefs_for(version))
    mpayload = split_packet(build_modeldef(model, version))[1]
    cut = data.draw(st.integers(0, len(mpayload) - 1))
    with pytest.raises(NatNetDecodeError):
        decode_packet(build_packet(MessageId.MODELDEF, mpayload[:cut]), version)


# --- malformed real packets --------------------------------------------------------------------


def real_packets() -> list[bytes]:
    """Every single-packet fixture and, from the capture, every datagram of a kind not yet
    seen plus the first 20 frames (the capture holds 518 near-identical frames)."""
    packets = [p.read_bytes() for p in sorted(FIXTURES.glob("*.bin"))]
    frames = 0
    for d in read_udp(FIXTURES / "traffic.pcapng"):
        is_frame = split_packet(d.payload)[0] == MessageId.FRAMEOFDATA
        if (is_frame and frames < 20) or (not is_frame and d.payload not in packets):
            packets.append(d.payload)
            frames += is_frame
    return packets


REAL_PACKETS = real_packets()
FUZZ_VERSIONS = [*ALL_VERSIONS, NatNetVersion(4, 2), NatNetVersion(1, 5)]


def decode_or_refuse(packet: bytes, version: NatNetVersion) -> Message | None:
    """Decode ``packet``; a NatNetDecodeError is the one accepted failure. A frame that decodes
    must convert to a MocapFrame in which no body with a NaN/inf number counts as tracked."""
    try:
        msg = decode_packet(packet, version)
    except NatNetDecodeError:
        return None
    if isinstance(msg, FrameOfData):
        mocap = to_mocap_frame(msg, 0, {}, CLOCK_HZ)
        for b in mocap.bodies:
            finite = all(math.isfinite(v) for v in (*b.position_m, *b.orientation))
            assert b.valid <= (finite and math.isfinite(b.mean_error_m))
        assert not math.isinf(mocap.latency_s) and not math.isinf(mocap.timestamp_s)
    return msg


@settings(max_examples=300, deadline=None)
@given(
    which=st.integers(0, len(REAL_PACKETS) - 1),
    cut=st.integers(0, 2000),
    fix_header=st.booleans(),
    flips=st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 255)), max_size=4),
    version=st.sampled_from(FUZZ_VERSIONS),
)
def test_cut_and_flipped_real_packets_only_raise_decode_errors(
    which: int,
    cut: int,
    fix_header: bool,
    flips: list[tuple[int, int]],
    version: NatNetVersion,
) -> None:
    packet = bytearray(REAL_PACKETS[which][: max(0, len(REAL_PACKETS[which]) - cut)])
    for at, value in flips:
        if packet:
            packet[at % len(packet)] = value
    if fix_header and len(packet) >= 4:  # a consistent header: the payload itself is short
        struct.pack_into("<H", packet, 2, len(packet) - 4)
    decode_or_refuse(bytes(packet), version)


@pytest.mark.parametrize("name", ["mocapframe_packet_v3.bin", "modeldef_packet_v3.bin"])
def test_every_strict_prefix_of_a_real_frame_or_modeldef_is_refused(name: str) -> None:
    packet = fixture(name)
    mid, payload = split_packet(packet)
    for cut in range(len(payload)):
        with pytest.raises(NatNetDecodeError):
            decode_packet(build_packet(mid, payload[:cut]), V3)


def _count_fuzz_packets() -> list[Any]:
    """The real frame and MODELDEF (3.0), and rich frames in the 2.5, 2.10 and 4.1 layouts."""
    body = RigidBodyData(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0.25, 1)
    marker = LabeledMarker(65537, (1.0, 2.0, 3.0), 0.015625, 8, 0.5)
    channels = (ChannelData(3, ((1.0, 2.0), (3.0,))),)
    rich = FrameOfData(
        frame_number=42,
        marker_sets=(MarkerSetData("tip", ((0.5, 0.25, 0.125),)),),
        other_markers=((1.0, 1.0, 1.0),),
        rigid_bodies=(body,),
        skeletons=(SkeletonData(1, (body,)),),
        assets=(AssetData(5, (body,), (marker,)),),
        labeled_markers=(marker,),
        force_plates=channels,
        devices=channels,
        timestamp_s=12.5,
    )
    with_markers = replace(
        rich, rigid_bodies=(replace(body, markers=(RigidBodyMarker((1.0,) * 3, 2, 0.5),)),)
    )
    out = [
        pytest.param(fixture("mocapframe_packet_v3.bin"), V3, id="real frame"),
        pytest.param(fixture("modeldef_packet_v3.bin"), V3, id="real modeldef"),
        pytest.param(build_frame(rich, V41), V41, id="4.1 frame"),
    ]
    for v in (NatNetVersion(2, 5), NatNetVersion(2, 10)):
        out.append(pytest.param(build_frame(with_markers, v), v, id=f"{v} frame"))
    return out


@pytest.mark.parametrize(("packet", "version"), _count_fuzz_packets())
def test_huge_counts_anywhere_are_refused_quickly(packet: bytes, version: NatNetVersion) -> None:
    """Every 4-byte word of the payload, in turn, set to 2^31 − 1, −2^31 and −1 (as counts: far
    more items than bytes, or negative): refused or decoded, fast, without allocating. Time is
    this thread's CPU time, so a busy machine descheduling the test does not count."""
    mid, payload = split_packet(packet)
    worst_s = 0.0
    tracemalloc.start()
    try:
        for at in range(len(payload) - 3):
            for word in (0x7FFFFFFF, 0x80000000, 0xFFFFFFFF):
                corrupt = bytearray(payload)
                struct.pack_into("<I", corrupt, at, word)
                t0 = time.thread_time()
                decode_or_refuse(build_packet(mid, bytes(corrupt)), version)
                worst_s = max(worst_s, time.thread_time() - t0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # far from the seconds a loop over 2^31 items would take (timing goals live in bench/)
    assert worst_s < 1.0, f"slowest decode {worst_s * 1e3:.1f} ms"
    assert peak < 4 << 20, f"{peak} bytes allocated at the peak"


def test_every_message_round_trips() -> None:
    messages: list[Message] = [
        Connect("skinlearn", NatNetVersion(0, 1), NatNetVersion(4, 1), False, NatNetVersion(4, 1)),
        ServerInfo("Motive", NatNetVersion(3, 1), V41, 10_000_000, 1511, False, "239.1.2.3"),
        Request("FrameRate"),
        Response.of_float(240.0),
        MessageString("hi"),
        EchoRequest(2**63),
        EchoResponse(1, 2),
        *(
            Empty(m)
            for m in (MessageId.KEEPALIVE, MessageId.DISCONNECT, MessageId.REQUEST_MODELDEF)
        ),
    ]
    for msg in messages:
        assert decode_packet(encode_packet(msg)) == msg


def test_parser_is_fast_enough_for_120_hz() -> None:
    """Decoding the real frame costs far less than a 120 Hz frame period (8.3 ms). This
    thread's CPU time, with a wide margin: the figure itself is a benchmark's business."""
    packet = fixture("mocapframe_packet_v3.bin")
    n = 2000
    t0 = time.thread_time()
    for _ in range(n):
        decode_packet(packet, V3)
    per_frame_s = (time.thread_time() - t0) / n
    assert per_frame_s < 1e-3
