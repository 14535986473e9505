"""``skinlearn doctor``: check a rig before a session, one device at a time.

Each check says what it found and, when something is wrong, how to fix it. The checks run in
the order a person would debug a rig: ports, boards and firmware, the skin stream, the valve
watchdog, the NatNet handshake, the rigid bodies and their tracking. A failed check skips the
ones that depend on it.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from skinlearn.frames import MocapFrame
from skinlearn.kinematics import frame_segment_curvatures
from skinlearn.rig.base import DeviceLost, RigError
from skinlearn.rig.config import RigConfig
from skinlearn.rig.hardware import IDENTIFY_TIMEOUT_S, HardwareRig
from skinlearn.rig.natnet.client import NatNetClient
from skinlearn.rig.serial.link import BoardPort, SkinLink, ValveLink
from skinlearn.rig.serial.protocol import (
    PROTOCOL_VERSION,
    Identify,
    Message,
    SkinData,
    SkinIdentity,
    ValveIdentity,
    encode,
)

OK, WARN, FAIL = "ok", "warn", "fail"


@dataclass
class Check:
    name: str
    status: str
    detail: str
    fix: str = ""


PORT_FIX = (
    "check the USB cable and that the board shows up (`ls /dev/ttyACM* /dev/ttyUSB*`; on "
    "Windows, Device Manager → Ports); on Linux add yourself to the serial group "
    "(`sudo usermod -aG dialout $USER`, then log in again); close the Arduino serial monitor"
)
FIRMWARE_FIX = "flash the firmware: `make firmware`, then upload (see docs/protocol.md)"
OTHER_BOARD_GRACE_S = 0.5  # once the other board has answered, how long to wait for this one

BoardKind = Literal["skin", "valve"]

MOVE_DUTY = 0.35
"""The duty of the doctor's step on each compartment (a fraction of the PWM period; the rig's
``max_duty`` lowers it): about 20° on the twin's segment, well short of its limits."""
MOVE_S = 0.8
"""How long each step lasts, and the vented pause after it (s): the segment's time constant
D/K is about 0.2 s, the compartment's fill about 0.1 s."""
MOVE_MIN_DEG = 2.0
"""A step must bend its segment by at least this much (degrees) to count as a response."""
SKIN_MIN_COUNTS = 4.0
"""A skin must swing by at least this many ADC counts while its segment steps to be alive (the
twin's skins give 2–3 counts per degree)."""


def _probe(port: BoardPort, want: BoardKind) -> dict[str, object]:
    """Ask the board on ``port`` what it is (``I``, resent every 0.25 s) until the ``want``
    board answers, the other kind of board has answered (and ``want`` did not within
    :data:`OTHER_BOARD_GRACE_S`), or :data:`~skinlearn.rig.hardware.IDENTIFY_TIMEOUT_S` passes.

    Returns what answered, by kind: ``"skin"`` / ``"valve"`` → its identity, ``"frames"`` →
    True when skin frames arrived (a skin board streams from boot). Raises :class:`RigError`
    if the port is lost meanwhile."""
    seen: dict[str, object] = {}
    other_since: list[float] = []  # when the other kind of board was first seen

    def listen(msg: Message, host_time_ns: int) -> None:
        if isinstance(msg, SkinIdentity | ValveIdentity):
            seen.setdefault("skin" if isinstance(msg, SkinIdentity) else "valve", msg)
        elif isinstance(msg, SkinData):
            seen["frames"] = True

    def done() -> bool:
        if want in seen:
            return True
        if not (set(seen) - {want, "frames"} or (want != "skin" and "frames" in seen)):
            return False
        other_since[:] = other_since or [time.monotonic()]
        return time.monotonic() - other_since[0] >= OTHER_BOARD_GRACE_S

    port.add_listener(listen)
    try:
        port.request(encode(Identify()), done, timeout_s=IDENTIFY_TIMEOUT_S, what="identify")
    except DeviceLost:
        raise
    except RigError:
        pass  # no answer in time: what did answer is in ``seen``
    finally:
        port.remove_listener(listen)
    return dict(seen)


class Doctor:
    """Runs the checks of a hardware rig config; :attr:`checks` collects the results."""

    def __init__(self, cfg: RigConfig, listen_s: float = 1.0, move: bool = True) -> None:
        self.cfg = cfg
        self.listen_s = listen_s
        self.move = move
        self.combined = cfg.skin.port == cfg.valves.port  # one board doing both
        self.checks: list[Check] = []
        self._answered: dict[str, dict[str, object]] = {}  # port role → what answered there

    def add(self, name: str, status: str | bool, detail: str, fix: str = "") -> None:
        """Record a check; ``status`` True / False stands for OK / FAIL, and a check that
        passed keeps no ``fix``."""
        if isinstance(status, bool):
            status = OK if status else FAIL
        self.checks.append(Check(name, status, detail, "" if status == OK else fix))

    def _open(self, role: BoardKind, note: str = "") -> BoardPort | None:
        c = self.cfg.skin if role == "skin" else self.cfg.valves
        try:
            port = BoardPort(c.port, baudrate=c.baud)
        except RigError as e:
            self.add(f"{role} port", FAIL, str(e), PORT_FIX)
            return None
        self.add(f"{role} port", OK, f"{c.port} open at {c.baud} baud{note}")
        return port

    def run(self) -> list[Check]:
        with contextlib.ExitStack() as opened:  # closed newest first, whatever happens
            port = self._open("skin", " (combined board)" if self.combined else "")
            if port is not None:
                opened.callback(port.close)
                self._skin(opened.enter_context(SkinLink(port)))
            vport = port if self.combined else self._open("valve")
            if vport is not None:
                with contextlib.ExitStack() as valve_side:  # done with the valves: vent
                    if not self.combined:
                        valve_side.callback(vport.close)
                    valves = self._valves(vport)
                    if valves is not None:
                        valve_side.enter_context(valves)
            self._mocap()
        if self.move and all(c.status != FAIL for c in self.checks):
            self._segments()
        return self.checks

    def _identify(self, port: BoardPort, want: BoardKind) -> SkinIdentity | ValveIdentity | None:
        """The ``want`` board's identity on ``port`` if it answers and speaks this protocol;
        else None, with the failed check (no answer, the other board, an old protocol)."""
        check = f"{want} board"
        try:
            seen = _probe(port, want)
        except RigError as e:
            self.add(check, FAIL, f"no answer to identify: {e}", PORT_FIX)
            return None
        self._answered[want] = seen
        ident = seen.get(want)
        other: BoardKind = "valve" if want == "skin" else "skin"
        if isinstance(ident, SkinIdentity | ValveIdentity):
            if ident.protocol == PROTOCOL_VERSION:
                return ident
            self.add(
                check, FAIL, f"protocol {ident.protocol}, expected {PROTOCOL_VERSION}", FIRMWARE_FIX
            )
        elif other in seen or (want == "valve" and "frames" in seen):
            self._wrong_board(want, other, seen)
        else:
            self.add(
                check,
                FAIL,
                f"no answer to identify on {port.name} within {IDENTIFY_TIMEOUT_S:g} s",
                FIRMWARE_FIX + "; check the baud rate (115200)",
            )
        return None

    def _skin(self, skin: SkinLink) -> None:
        cfg = self.cfg.skin
        ident = self._identify(skin.port, "skin")
        if not isinstance(ident, SkinIdentity):
            return
        good = ident.channels == len(cfg.channels)
        self.add(
            "skin board",
            good,
            f"firmware {ident.firmware}, {ident.channels} channels, {ident.rate_hz} Hz",
            f"the rig config maps {len(cfg.channels)} channels ({', '.join(cfg.channels)}): "
            "fix [skin] channels or the firmware's SKIN_CHANNELS",
        )
        if not good:
            return
        if ident.rate_hz != round(cfg.rate_hz):
            skin.set_rate(round(cfg.rate_hz))
        if not ident.streaming:
            skin.start()
        skin.read()
        since = time.monotonic()
        time.sleep(self.listen_s)
        frames = skin.read()
        rate = len(frames) / (time.monotonic() - since)  # a loaded host oversleeps
        gaps = skin.stats.gaps
        self.add(
            "skin stream",
            abs(rate - cfg.rate_hz) <= 0.05 * cfg.rate_hz and gaps == 0,
            f"{rate:.0f} frames/s (configured {cfg.rate_hz:g}), {gaps} sequence gaps",
            "frames are lost: check the cable, use a shorter USB lead, lower [skin] rate_hz",
        )
        if not frames:
            return
        adc = np.array([f.adc for f in frames])
        lo, hi = adc.min(axis=0), adc.max(axis=0)
        stuck = [ch for ch, a, b in zip(cfg.channels, lo, hi, strict=True) if b <= 5 or a >= 1018]
        if stuck:
            self.add(
                "skin signals",
                WARN,
                f"skin {', '.join(stuck)} reads at a rail (min {lo.tolist()}, max {hi.tolist()})",
                "a divider is open or shorted: check the skin's leads and the fixed "
                "resistor (docs: wiring)",
            )
        else:
            means = zip(cfg.channels, adc.mean(axis=0), strict=True)
            self.add(
                "skin signals", OK, "mean counts " + ", ".join(f"{c} {v:.0f}" for c, v in means)
            )

    def _wrong_board(self, want: BoardKind, found: BoardKind, seen: dict[str, object]) -> None:
        """The ``found`` board answered where the ``want`` board was expected; when both ports
        hold the other board, the ports are swapped and both checks say so."""
        cfg, check = self.cfg, f"{want} board"
        ident = seen.get(found)
        firmware = (
            f" (firmware {ident.firmware})"
            if isinstance(ident, SkinIdentity | ValveIdentity)
            else " (its frames)"
        )
        port = (cfg.skin if want == "skin" else cfg.valves).port
        key = "[skin] port" if want == "skin" else "[valves] port"
        detail = f"the {found} board answers on {port}{firmware}, not the {check}"
        if self.combined:
            fix = (
                f"this board is only the {found} board: flash the combined build "
                "(`make -C firmware/valve_board COMBINED=1`), or give the other board its "
                "own port in [skin] port / [valves] port"
            )
        else:
            flag = f"--{want}-port"
            fix = f"{port} is the {found} board's port: set {key} (or {flag}) to the {check}'s port"
        self.add(check, FAIL, detail, fix)
        if not self.combined and want == "valve" and "valve" in self._answered.get("skin", {}):
            swapped = (
                f"the ports look swapped: the skin board is on {cfg.valves.port} and the "
                f"valve board on {cfg.skin.port}; exchange [skin] port and [valves] port "
                "(or --skin-port and --valve-port), or swap the USB cables"
            )
            for c in self.checks:
                if c.name in ("skin board", "valve board") and c.status == FAIL:
                    c.fix = swapped

    def _valves(self, port: BoardPort) -> ValveLink | None:
        """The valve checks on ``port``; the link to the board if one answered (the caller
        closes it, which vents)."""
        probed = self._identify(port, "valve")
        if not isinstance(probed, ValveIdentity):
            return None
        names = self.cfg.valves.compartments
        if probed.compartments != len(names):
            self.add(
                "valve board",
                FAIL,
                f"firmware {probed.firmware}, {probed.compartments} compartments",
                f"the rig config maps {len(names)} ({', '.join(names)}): fix "
                "[valves] compartments ([[segments]]) or rebuild the valve firmware with "
                f"VALVE_COUNT={len(names)} (docs/protocol.md §4)",
            )
            return None
        self.add(
            "valve board",
            OK,
            f"firmware {probed.firmware}, {probed.compartments} "
            f"compartments, clamps at {probed.max_duty_permille / 10:.0f} %",
        )
        valves = ValveLink(
            port, compartments=len(names), max_duty=self.cfg.max_duty, keepalive_s=0.0
        )
        # The watchdog: one vent command, then silence; the board must trip on its own. The
        # trip is what this check waits for, so the link does not warn about it.
        valves.expect_trips = True
        before = valves.stats.watchdog_trips
        try:
            valves.vent(timeout_s=1.0)
        except RigError as e:
            self.add("valve watchdog", FAIL, str(e), FIRMWARE_FIX)
            return valves
        sent = time.monotonic()
        while valves.stats.watchdog_trips == before and time.monotonic() < sent + 0.6:
            time.sleep(0.005)
        after_ms = 1e3 * (time.monotonic() - sent)
        tripped = valves.stats.watchdog_trips > before
        valves.expect_trips = False
        self.add(
            "valve watchdog",
            tripped,
            f"tripped on purpose, as expected: vented on its own {after_ms:.0f} ms after the "
            "last command (the firmware's watchdog: 200 ms)"
            if tripped
            else "the board did not report a watchdog trip within 0.6 s",
            "reflash the valve firmware; do not run the robot until this passes",
        )
        return valves

    def _mocap(self) -> None:
        m = self.cfg.mocap
        try:
            client = NatNetClient(m.client(max(m.timeout_s, 1.5 * self.listen_s))).connect()
        except RigError as e:
            self.add(
                "NatNet",
                FAIL,
                str(e),
                "in Motive: View → Data Streaming, enable Broadcast Frame Data, set Local "
                "Interface to the address in [mocap] server; check the firewall lets UDP "
                "1510/1511 in; with two network cards set [mocap] local to the card on "
                "Motive's network",
            )
            return
        with contextlib.closing(client):
            self._stream(client)

    def _stream(self, client: NatNetClient) -> None:
        m = self.cfg.mocap
        info = client.server_info
        assert info is not None
        v = info.natnet_version
        supported = (3, 0) <= (v.major, v.minor) <= (4, 1)
        self.add(
            "NatNet",
            OK if supported else WARN,
            f"{info.app_name} {'.'.join(map(str, info.app_version[:2]))}, NatNet "
            f"{v.major}.{v.minor}, {client.frame_rate_hz or 0:g} Hz, "
            f"{'multicast' if m.multicast else 'unicast'}",
            "tested with NatNet 3.0–4.1: set Motive's streaming 'Bitstream Version' to 3.0 or 4.1",
        )
        names = set(client.body_names.values())
        missing = [b for b in m.bodies if b not in names]
        if missing:
            self.add(
                "rigid bodies",
                FAIL,
                f"missing {', '.join(missing)}; Motive streams "
                f"{', '.join(sorted(names)) or 'none'}",
                "name the rigid bodies on the base and tip rings (and every ring between "
                "segments) in Motive, or set [mocap] base_body and tip_body (ring_bodies) "
                "to their names",
            )
            return
        try:
            client.read()
            time.sleep(self.listen_s)
            frames = client.read()
        except RigError as e:
            self.add("mocap stream", FAIL, str(e), self._silent_fix())
            return
        self._tracking(frames)

    def _silent_fix(self) -> str:
        """How to fix a NatNet server that answers commands but whose frames never arrive."""
        m = self.cfg.mocap
        if not m.multicast:
            return (
                "Motive answers but streams nothing here: unpause live mode and check "
                "Broadcast Frame Data; set Motive's Transmission Type to Unicast (as "
                "[mocap] multicast = false says); check the firewall lets UDP in from Motive"
            )
        local = "the OS's choice" if m.local == "0.0.0.0" else m.local
        return (
            "the handshake works, so the multicast frames are not reaching this PC: set "
            f"[mocap] local (now {local}) to this PC's address on Motive's network, the "
            "interface the group is joined on; check multicast routing (on Linux "
            f"`ip route get {m.multicast_group}` must leave through that interface; a switch "
            "with IGMP snooping must see the join, most Wi-Fi drops multicast) and that "
            f"Motive multicasts to {m.multicast_group}:{m.data_port}; or use Unicast "
            "([mocap] multicast = false and Motive's Transmission Type); also check Motive "
            "is live and streaming"
        )

    def _tracking(self, frames: list[MocapFrame]) -> None:
        m = self.cfg.mocap
        if not frames:
            self.add(
                "mocap stream",
                FAIL,
                f"no frames in {self.listen_s:g} s "
                + (
                    f"on multicast group {m.multicast_group}:{m.data_port}"
                    if m.multicast
                    else "(unicast)"
                )
                + " although Motive answered the handshake",
                self._silent_fix(),
            )
            return

        def tracked(bodies: tuple[str, ...]) -> list[MocapFrame]:
            return [f for f in frames if all((b := f.body(name)) and b.valid for name in bodies)]

        both = tracked(m.bodies)
        share = len(both) / len(frames)
        lat = [f.latency_s for f in frames if math.isfinite(f.latency_s)]
        latency = f", Motive latency {1e3 * float(np.median(lat)):.1f} ms" if lat else ""
        which = "base and tip" if len(m.bodies) == 2 else f"all {len(m.bodies)} ring bodies"
        self.add(
            "tracking",
            share >= 0.95,
            f"{len(frames)} frames, {which} tracked in {share:.1%}{latency}",
            "markers are occluded: check camera coverage of both rings, "
            "marker cleanliness, and Motive's rigid-body definitions",
        )
        segments = self.cfg.segment_map
        for k, seg in enumerate(segments if len(segments) > 1 else (), start=1):
            share = len(tracked(seg.bodies)) / len(frames)
            self.add(
                f"segment {k} tracking",
                share >= 0.95,
                f"{' and '.join(seg.bodies)} tracked in {share:.1%}",
                f"markers are occluded on the rings of segment {k}: check the cameras' "
                "view of them and Motive's rigid-body definitions",
            )
        if both:  # each segment's curvature (one: base to tip), each near 0 when vented
            # the median over the window: one frame carries Motive's orientation noise
            n = m.normal_in_base
            per_frame = [
                q for f in both if (q := frame_segment_curvatures(f, m.bodies, n)) is not None
            ]
            qs = np.degrees(np.median(per_frame, axis=0)).tolist()
            deg = [f"{round(q, 1) + 0.0:.1f}°" for q in qs]  # + 0.0: no "-0.0°" when straight
            now = (
                deg[0]
                if len(deg) == 1
                else ", ".join(f"segment {i} {d}" for i, d in enumerate(deg, start=1))
            )
            self.add(
                "curvature",
                OK if all(abs(q) < 10 for q in qs) else WARN,
                f"{now} now (the median of {len(both)} frames)",
                "a vented robot should be near 0°: redefine the "
                "rigid bodies with the robot straight, or check [mocap] normal_in_base",
            )

    def _segments(self) -> None:
        """Each segment in turn: a step of :data:`MOVE_DUTY` on each of its compartments for
        :data:`MOVE_S`, the others vented, then a vented pause. Compartment A must bend its
        segment positive, B negative, each by :data:`MOVE_MIN_DEG` or more and more than any
        other segment; each of its skins must swing by :data:`SKIN_MIN_COUNTS` or more."""
        segments = self.cfg.segment_map
        many = len(segments) > 1
        rig = HardwareRig(self.cfg)
        try:
            rig.connect()
            comps = rig.info.compartments
            normal = rig.info.normal_in_base
            bodies = rig.info.ring_bodies
            duty = min(MOVE_DUTY, rig.info.max_duty)

            def listen(seconds: float, command: list[float]) -> tuple[np.ndarray, np.ndarray]:
                """Hold ``command`` for ``seconds``: every segment's curvature (rad, one row a
                mocap frame with every ring tracked) and the skin counts (one row a frame)."""
                qs, adc = [], []
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    rig.set_pwm(command)
                    time.sleep(0.02)
                    adc += [f.adc for f in rig.read_skin()]
                    for f in rig.read_mocap():
                        if (q := frame_segment_curvatures(f, bodies, normal)) is not None:
                            qs.append(q)
                return (
                    np.array(qs, dtype=float).reshape(-1, len(bodies) - 1),
                    np.array(adc, dtype=float).reshape(-1, len(rig.info.skin_channels)),
                )

            vented = [0.0] * len(comps)
            rest, _ = listen(MOVE_S, vented)
            swings: list[np.ndarray] = []  # each segment's skin counts while it stepped
            for k, seg in enumerate(segments, start=1):
                name = f"segment {k} " if many else ""
                found: list[str] = []
                fix = ""
                swing: list[np.ndarray] = []
                for side, comp in zip((1, -1), seg.compartments, strict=True):
                    command = list(vented)
                    command[comps.index(comp)] = duty
                    q, adc = listen(MOVE_S, command)
                    back, adc_back = listen(MOVE_S, vented)
                    swing += [adc, adc_back]
                    if len(q) == 0 or len(rest) == 0:
                        found.append(f"{comp}: no tracked frame")
                        fix = fix or "the ring bodies were lost during the step: check tracking"
                        continue
                    dq = np.degrees(q[-max(1, len(q) // 8) :].mean(axis=0) - rest.mean(axis=0))
                    rest = back if len(back) else rest
                    found.append(f"{comp} {dq[k - 1]:+.1f}°")
                    biggest = int(np.argmax(np.abs(dq))) + 1
                    if abs(dq[biggest - 1]) < MOVE_MIN_DEG:
                        fix = fix or (
                            f"{comp} does not bend segment {k}: check the supply pressure, its "
                            f"tube and valve driver (valve channel "
                            f"{self.cfg.valves.compartments.index(comp)})"
                        )
                    elif biggest != k:
                        fix = fix or (
                            f"{comp} bends segment {biggest} ({dq[biggest - 1]:+.1f}°), not "
                            f"segment {k}: its tube goes to another segment; fix the tubing or "
                            "[[segments]] compartments"
                        )
                    elif side * dq[k - 1] < 0:
                        fix = fix or (
                            f"{comp} bends segment {k} the wrong way: list its compartments "
                            "A (bending positive) first in [[segments]] compartments, or check "
                            "[mocap] normal_in_base"
                        )
                self.add(
                    f"{name}compartments", not fix, ", ".join(found) + f" at {duty:.0%} duty", fix
                )
                swings.append(np.concatenate(swing))
            for k, seg in enumerate(segments, start=1):
                self._skins(k, seg.skins, swings)
        except RigError as e:
            self.add("segments" if many else "compartments", FAIL, str(e), PORT_FIX)
        finally:
            with contextlib.suppress(RigError):
                rig.close()

    def _skins(self, k: int, skins: tuple[str, ...], swings: list[np.ndarray]) -> None:
        """Segment ``k``'s skins (from 1) must each have swung by :data:`SKIN_MIN_COUNTS` or
        more while it stepped, and more than while any other segment stepped (``swings``: the
        counts during each segment's steps, one entry a segment)."""
        name = f"segment {k} skins" if len(swings) > 1 else "skins"
        if not skins:
            self.add(name, OK, "none on this segment ([[segments]] skins)")
            return
        if any(len(a) == 0 for a in swings):
            self.add(name, FAIL, "no skin frame while the segments stepped", PORT_FIX)
            return
        found, fix = [], ""
        for c in skins:
            col = self.cfg.skin.channels.index(c)
            spans = [float(np.ptp(a[:, col])) for a in swings]
            own = spans[k - 1]
            found.append(f"{c} swung {own:.0f} counts")
            most = int(np.argmax(spans)) + 1
            if own < SKIN_MIN_COUNTS:
                fix = fix or (
                    f"skin {c} did not follow segment {k}: check its leads and divider "
                    "(docs/hardware.md, wiring)"
                )
            elif most != k:
                fix = fix or (
                    f"skin {c} follows segment {most} ({spans[most - 1]:.0f} counts), not "
                    f"segment {k}: name it in that segment's [[segments]] skins"
                )
        self.add(name, not fix, ", ".join(found), fix)


def check_rig(cfg: RigConfig, listen_s: float = 1.0, move: bool = True) -> list[Check]:
    """Every check of ``cfg`` (a hardware rig; the twin needs none); ``move``: step each
    segment's compartments (the robot moves)."""
    if cfg.kind != "hardware":
        return [Check("rig", OK, "the digital twin: nothing to check")]
    return Doctor(cfg, listen_s, move).run()
