r"""The live view: a session served over the Foxglove WebSocket protocol as it happens.

``--live [HOST:PORT]`` (``record``, ``run``, ``calibrate-pwm``, ``rig emulate``) starts a
:class:`LiveServer` (the ``foxglove-sdk`` package; ``pip install 'skinlearn[live]'``) on
127.0.0.1:8765 unless the user names another address. It advertises the session file's own
channels — the same topic names, JSON Schemas (:mod:`skinlearn.record.schema`, defined once) and
channel metadata — and forwards the very bytes the file gets, with the file's log times. So
``docs/foxglove/skinlearn-layout.json`` (:func:`layout`) shows a live session and a recorded
file alike. One topic is live only: :data:`SCENE_TOPIC`, the robot's shape in 3D
(``foxglove.SceneUpdate``), derived from the other messages (:class:`ShapeView`).

The live path never slows the loop and never costs a record. The session's log thread hands
each message to :meth:`LiveServer.put` *after* writing it to the file: one append to a bounded
deque (drop-oldest, counted in :attr:`LiveStats.dropped`). A thread of its own takes them from
there into foxglove's server, which keeps at most ``backlog`` messages per client and drops the
oldest for a client that does not keep up. A slow, stalled or vanished viewer therefore loses
live messages, never ticks or file records.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from skinlearn.config import ConfigError
from skinlearn.frames import Quat, Vec3
from skinlearn.kinematics import frame_curvature, quat_conj, quat_from_axis_angle, rotate
from skinlearn.record import schema
from skinlearn.rig.base import RigError, RigInfo

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
SCENE_TOPIC = "/scene"
"""The robot's shape in the mocap frame (``foxglove.SceneUpdate``, protobuf): live only."""
SCENE_RATE_HZ = 30.0
"""At most this many scene updates a second (a screen needs no more; mocap runs at 120 Hz)."""
QUEUE_SIZE = 8192
"""Messages waiting between the log's thread and the live thread (~10 s of a session)."""
BACKLOG = 1024
"""Messages foxglove's server buffers per client before it drops that client's oldest."""
FRAME_ID = "mocap"
"""The frame of every pose and scene entity: the motion-capture world."""
INSTALL_HINT = "pip install 'skinlearn[live]'"

_ADDRESS = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


# -- the address --------------------------------------------------------------------------------
def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) → (host, port); port 0 picks a free one.
    Raises :class:`ConfigError` naming the text."""
    m = _ADDRESS.match(text.strip())
    if m is None:
        raise ConfigError(f"--live {text!r}: expected HOST:PORT, e.g. {DEFAULT_ADDRESS}")
    host, port = m.group(1).strip("[]"), int(m.group(2))
    if port > 65535:
        raise ConfigError(f"--live {text!r}: port {port} is outside [0, 65535]")
    return host, port


def looks_like_address(text: str) -> bool:
    """Whether a command-line word is a ``HOST:PORT`` (and not a file or the next option)."""
    return _ADDRESS.match(text.strip()) is not None


# -- the robot's shape ---------------------------------------------------------------------------
def pcc_backbone(
    base: Vec3,
    tangent: Vec3,
    bend: Vec3,
    angles_rad: Sequence[float],
    lengths_m: Sequence[float],
    points_per_segment: int = 16,
) -> list[Vec3]:
    r"""Points along a planar chain of constant-curvature segments.

    Segment i bends by :math:`\theta_i` (rad) over :math:`\ell_i` (m); its heading starts at
    :math:`\varphi_{i-1} = \sum_{j<i}\theta_j` from ``tangent`` toward ``bend`` (unit vectors,
    orthogonal: the base tangent, and the direction of positive bending). At arc length
    :math:`u\ell_i` into the segment the point is

    .. math:: p = p_{i-1} + \frac{\ell_i}{\theta_i}\big[(\sin(\varphi_{i-1} + \theta_i u)
              - \sin\varphi_{i-1})\,t + (\cos\varphi_{i-1} - \cos(\varphi_{i-1} + \theta_i u))
              \,b\big]

    (the straight line :math:`p_{i-1} + u\ell_i(\cos\varphi\,t + \sin\varphi\,b)` as
    :math:`\theta_i \to 0`). One segment ends at ``kinematics.pcc_tip_position``. Returns the
    base and ``points_per_segment`` points per segment.
    """
    pts = [base]
    p, phi = base, 0.0
    for theta, length in zip(angles_rad, lengths_m, strict=True):
        for i in range(1, points_per_segment + 1):
            u = i / points_per_segment
            if abs(theta) < 1e-6:  # the chord of a nearly straight arc
                a = u * length * math.cos(phi + 0.5 * theta * u)
                c = u * length * math.sin(phi + 0.5 * theta * u)
            else:
                r = length / theta
                a = r * (math.sin(phi + theta * u) - math.sin(phi))
                c = r * (math.cos(phi) - math.cos(phi + theta * u))
            pts.append((
                p[0] + a * tangent[0] + c * bend[0],
                p[1] + a * tangent[1] + c * bend[1],
                p[2] + a * tangent[2] + c * bend[2],
            ))  # fmt: skip
        p, phi = pts[-1], phi + theta
    return pts


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(v: Sequence[float]) -> Vec3:
    n = math.sqrt(sum(x * x for x in v))
    return (v[0] / n, v[1] / n, v[2] / n)


def tangent_and_length(
    base_p: Vec3, tip_p: Vec3, normal_w: Vec3, theta_rad: float
) -> tuple[Vec3, float]:
    r"""The base tangent (world, unit) and the arc length of one constant-curvature segment
    from its end positions and bending angle. The chord :math:`c` = tip − base makes the angle
    :math:`\theta/2` with the base tangent about the plane normal :math:`n`, and
    :math:`|c| = \ell\,\sin(\theta/2)/(\theta/2)` (sources §7), so
    :math:`t = R_n(-\theta/2)\,\hat c` and :math:`\ell = |c|\,(\theta/2)/\sin(\theta/2)`."""
    chord = (tip_p[0] - base_p[0], tip_p[1] - base_p[1], tip_p[2] - base_p[2])
    dist = math.sqrt(sum(x * x for x in chord))
    half = 0.5 * theta_rad
    t = rotate(quat_from_axis_angle(normal_w, -half), _unit(chord))
    return t, dist * (half / math.sin(half) if abs(half) > 1e-9 else 1.0)


ARCS: dict[str, tuple[float, float, float]] = {
    "mocap": (0.15, 0.75, 0.3),  # from the base and tip rigid bodies (/curvature)
    "estimate": (1.0, 0.55, 0.0),  # the controller's estimate q̂ (/control)
    "reference": (0.6, 0.6, 0.6),  # the trajectory's q_d (/control)
    "truth": (0.25, 0.5, 1.0),  # the twin's true curvature (/twin/truth)
}
"""The arcs drawn, and their colours (r, g, b)."""


class ShapeView:
    """The robot's shape from the latest messages of a session, as arcs in the mocap frame.

    :meth:`feed` keeps the newest bytes of the topics it needs (cheap: no decoding);
    :meth:`arcs` decodes them when a picture is wanted. The base pose, the base tangent and the
    segment's length come from the mocap bodies (:func:`tangent_and_length`, kept from the
    newest frame in which both were tracked, in the base body's frame so that they follow its
    pose); each arc bends the robot by one source's curvature: mocap, the controller's
    estimate and reference, the twin's truth. The length is split into ``segments`` equal
    constant-curvature segments (default: the rig's, one per pair of consecutive ring bodies);
    the controller and the twin give one angle per segment (``/control``'s lists,
    ``/twin/truth``'s ``curvatures_rad``), the mocap's base-to-tip ``/curvature`` is shared
    equally among them.
    """

    def __init__(self, info: RigInfo, segments: int | None = None) -> None:
        self.base_topic = schema.pose_topic(info.base_body).name
        self.tip_topic = schema.pose_topic(info.tip_body).name
        self.normal_in_base: Vec3 = _unit(info.normal_in_base)
        self.segments = segments if segments is not None else len(info.ring_bodies) - 1
        self._latest: dict[str, bytes] = {}
        self._wanted = {
            self.base_topic, self.tip_topic, schema.CURVATURE.name, schema.TRUTH.name, "/control"
        }  # fmt: skip
        self._tangent_in_base: Vec3 | None = None
        self._length = math.nan
        self.changed = False

    def feed(self, topic: str, data: bytes) -> None:
        if topic in self._wanted:
            self._latest[topic] = data
            self.changed = True

    def _pose(self, topic: str) -> tuple[Vec3, Quat] | None:
        data = self._latest.get(topic)
        if data is None:
            return None
        pose = json.loads(data)["pose"]
        p, q = pose["position"], pose["orientation"]
        return (p["x"], p["y"], p["z"]), (q["x"], q["y"], q["z"], q["w"])

    def segment_angles(self) -> dict[str, list[float]]:
        """Each source's newest curvature of every segment (rad), where it has them all."""
        n = self.segments
        out: dict[str, list[float | None]] = {}
        if (d := self._latest.get(schema.CURVATURE.name)) is not None:
            q = json.loads(d)["curvature_rad"]
            out["mocap"] = [None if q is None else q / n] * n
        if (d := self._latest.get("/control")) is not None:
            c = json.loads(d)
            out["estimate"] = c["q_hat_rad"]
            if c["phase"] == "track":
                out["reference"] = c["q_ref_rad"]
        if (d := self._latest.get(schema.TRUTH.name)) is not None:
            out["truth"] = json.loads(d)["curvatures_rad"]
        finite = {k: [x for x in v if x is not None and math.isfinite(x)] for k, v in out.items()}
        return {k: qs for k, qs in finite.items() if len(out[k]) == len(qs) == n}

    def angles(self) -> dict[str, float]:
        """Each source's newest base-to-tip curvature (rad: the segments' sum), where it has
        one."""
        return {k: math.fsum(v) for k, v in self.segment_angles().items()}

    def arcs(self) -> dict[str, list[Vec3]]:
        """Each source's arc as points in the mocap frame (empty before the first base pose
        and the first frame with both bodies tracked)."""
        self.changed = False
        base, tip = self._pose(self.base_topic), self._pose(self.tip_topic)
        if base is None:
            return {}
        base_p, base_q = base
        normal_w = rotate(base_q, self.normal_in_base)
        segment_angles = self.segment_angles()
        curvature = self._latest.get(schema.CURVATURE.name)
        tracked = curvature is not None and json.loads(curvature)["valid"]
        if tip is not None and tracked and "mocap" in segment_angles:
            q = math.fsum(segment_angles["mocap"])
            t_w, length = tangent_and_length(base_p, tip[0], normal_w, q)
            if math.isfinite(length) and length > 0:
                self._tangent_in_base, self._length = rotate(quat_conj(base_q), t_w), length
        if self._tangent_in_base is None:
            return {}
        t_w = rotate(base_q, self._tangent_in_base)
        bend = _cross(normal_w, t_w)
        n = self.segments
        lengths = [self._length / n] * n
        return {
            name: pcc_backbone(base_p, t_w, bend, q, lengths) for name, q in segment_angles.items()
        }


def scene_update(arcs: dict[str, list[Vec3]], t_ns: int) -> Any:
    """A ``foxglove.SceneUpdate`` with one line strip per arc (entity id = the arc's name)."""
    from foxglove.messages import (
        Color,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
        SceneUpdate,
        Timestamp,
    )

    stamp = Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)
    entities = []
    for name, points in arcs.items():
        time.sleep(0)  # one arc at a time: the session's threads get the GIL in between
        r, g, b = ARCS[name]
        line = LinePrimitive(
            type=LinePrimitiveLineType.LineStrip,
            thickness=4.0,
            scale_invariant=True,
            points=[Point3(x=p[0], y=p[1], z=p[2]) for p in points],
            color=Color(r=r, g=g, b=b, a=1.0),
        )
        entities.append(SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id=name, lines=[line]))
    return SceneUpdate(entities=entities)


# -- the server ----------------------------------------------------------------------------------
@dataclass
class LiveStats:
    """What the live path did: messages handed over (``queued``), sent to the server
    (``sent``; the server itself drops the oldest for a client that lags by more than its
    backlog), dropped from the full queue (``dropped``), scene updates sent (``scenes``)."""

    queued: int = 0
    sent: int = 0
    dropped: int = 0
    scenes: int = 0


class _Counts:
    """The live path's counters, each written by one thread only (no lock on the hot path)."""

    def __init__(self) -> None:
        self.queued = self.taken = self.sent = self.scenes = 0


class LiveServer:
    """A Foxglove WebSocket server for one command's sessions; use it as a context manager.

    :meth:`advertise` registers a session's channels (``run_session`` does it with the file's
    topics); :meth:`put` is the one call the session makes per message (any thread, never
    blocks). ``url`` is where a viewer connects (``port`` the bound one: 0 picks a free port).
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        queue_size: int = QUEUE_SIZE,
        backlog: int = BACKLOG,
    ) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError(f"--live needs the foxglove-sdk package: {INSTALL_HINT}") from None
        self._foxglove = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="skinlearn",
                host=host,
                port=port,
                context=self.context,
                message_backlog_size=backlog,
            )
        except Exception as e:  # the SDK raises its own error for a busy port or a bad host
            raise RigError(f"--live {host}:{port}", f"cannot serve the live view ({e})") from e
        self.host, self.port = host, int(self.server.port)
        shown = f"[{host}]" if ":" in host else host
        self.url = f"ws://{shown}:{self.port}"
        self._counts = _Counts()
        self._queue: deque[tuple[str, int, bytes]] = deque(maxlen=queue_size)
        self._channels: dict[str, Any] = {}
        self._scene_channel: Any = None
        self._shape: ShapeView | None = None
        self._scene_period_ns = round(1e9 / SCENE_RATE_HZ)
        self._last_scene_wall = 0
        self._last_t_ns = 0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._lock = threading.Lock()  # between advertise (the session) and the live thread
        self._thread = threading.Thread(target=self._run, name="skinlearn-live", daemon=True)
        self._thread.start()

    # -- what a session calls ------------------------------------------------------------------
    def advertise(self, topics: Iterable[schema.Topic], info: RigInfo) -> None:
        """Advertise ``topics`` (JSON, their JSON Schemas, the file's channel metadata of
        ``info``'s rig) and the scene of that rig."""
        fx = self._foxglove
        metadata = schema.channel_metadata(info)
        with self._lock:
            for t in topics:
                if t.name in self._channels:
                    continue
                self._channels[t.name] = fx.Channel(
                    t.name,
                    schema=fx.Schema(
                        name=t.schema_name,
                        encoding="jsonschema",
                        data=json.dumps(t.schema).encode(),
                    ),
                    message_encoding="json",
                    context=self.context,
                    metadata=metadata.get(t.name, {}),
                )
            if self._scene_channel is None:
                from foxglove.channels import SceneUpdateChannel

                self._scene_channel = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
            self._shape = ShapeView(info)

    def put(
        self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Hand a message to the live view: one append; the oldest waiting message makes room
        when the queue is full (counted in :attr:`stats` ``.dropped``)."""
        q = self._queue
        q.append((topic, log_time_ns, data))
        self._counts.queued += 1
        if len(q) == 1:  # it was empty: wake the live thread (right after the tick's log)
            self._wake.set()

    @property
    def stats(self) -> LiveStats:
        """The figures so far (what the full queue dropped: handed over, neither taken nor
        waiting)."""
        c = self._counts
        waiting = len(self._queue)
        return LiveStats(c.queued, c.sent, max(0, c.queued - c.taken - waiting), c.scenes)

    # -- the live thread -------------------------------------------------------------------------
    def _run(self) -> None:
        """Wake when the session hands over messages — right after a tick's log, so that this
        thread's work lands between ticks, as the log's own does — or every 0.1 s."""
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            if not self._stop.is_set():
                self._drain()

    def _drain(self) -> None:
        q, st = self._queue, self._counts
        while True:
            try:
                topic, t, data = q.popleft()
            except IndexError:
                break
            st.taken += 1
            with self._lock:
                channel, shape = self._channels.get(topic), self._shape
            if channel is not None:
                channel.log(data, log_time=t)
                st.sent += 1
            if shape is not None:
                shape.feed(topic, data)
            self._last_t_ns = t
            time.sleep(0)  # hand the GIL over: the session's threads come first
        self._maybe_scene()

    def _maybe_scene(self) -> None:
        shape, channel = self._shape, self._scene_channel
        now = time.monotonic_ns()
        if shape is None or channel is None or not shape.changed:
            return
        if now - self._last_scene_wall < self._scene_period_ns:
            return
        self._last_scene_wall = now
        arcs = shape.arcs()
        if arcs:
            channel.log(scene_update(arcs, self._last_t_ns), log_time=self._last_t_ns)
            self._counts.scenes += 1

    def close(self) -> None:
        """Send what is still queued, then stop the server."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        with contextlib.suppress(Exception):
            self._drain()
        with contextlib.suppress(Exception):
            self.server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DeviceFeed:
    """What an emulated rig's devices send, as the session file's messages, into ``live``
    (``rig emulate --live``; set as ``EmulatedRig.tap``). Skin frames, mocap frames with their
    poses and curvature (encoded as the session engine encodes them), the valve board's duty on
    each change (``/pwm``, numbered from 0) and the twin's truth at each mocap frame. No
    ``/tick``: the emulator has no ticks."""

    TOPICS = (schema.SKIN, schema.PWM, schema.MOCAP, schema.CURVATURE, schema.TRUTH)

    def __init__(self, live: LiveServer, info: RigInfo) -> None:
        from skinlearn.record.session import TickLog, _messages  # the engine's one encoding

        self._expand, self._record = _messages, TickLog
        self.live, self.info = live, info
        self.bodies = (info.base_body, info.tip_body)
        self._curvature = math.nan
        self._duties = 0
        topics = (*self.TOPICS, *(schema.pose_topic(b) for b in self.bodies))
        live.advertise(topics, info)

    def __call__(self, kind: str, t_ns: int, what: Any) -> None:
        put = self.live.put
        if kind == "skin":
            put(schema.SKIN.name, what.host_time_ns, schema.encode_skin(what))
        elif kind == "mocap":
            (base, tip), normal = self.bodies, self.info.normal_in_base
            self._curvature, valid = frame_curvature(what, base, tip, normal, self._curvature)
            mocaps = [(what, self._curvature, valid)]
            for topic, t, data, _ in self._expand(self._record(-1, t_ns, [], mocaps, self.bodies)):
                put(topic, t, data)
        elif kind == "duty":
            put(schema.PWM.name, t_ns, schema.encode_pwm(self._duties, what))
            self._duties += 1
        elif kind == "truth":
            put(schema.TRUTH.name, t_ns, schema.encode_truth(what))
