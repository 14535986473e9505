"""The real rig behind the Rig boundary: the skin board and the valve board over serial, the
motion capture over NatNet, all on the host's monotonic clock.

Both links stamp every frame with ``time.monotonic_ns()`` on receipt, which is also
:meth:`HardwareRig.now_ns`, so tick times and frame times compare directly. A combined board
(one Arduino doing both) is a config with the same port for ``[skin]`` and ``[valves]``.
"""

from __future__ import annotations

import time

from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.base import DeviceLost, Rig, RigError, RigInfo
from skinlearn.rig.config import RigConfig
from skinlearn.rig.natnet.client import NatNetClient
from skinlearn.rig.serial.link import BoardPort, SkinLink, ValveLink

IDENTIFY_TIMEOUT_S = 3.0  # opening an Arduino's port resets it; it answers after ~2 s


class HardwareRig(Rig):
    """Serial skin and valve boards plus a NatNet stream, configured by a :class:`RigConfig`."""

    def __init__(self, cfg: RigConfig) -> None:
        self.cfg = cfg
        m = cfg.mocap
        self.info = RigInfo(
            kind="hardware",
            compartments=cfg.compartments,
            skin_channels=tuple(cfg.skin.channels),
            base_body=m.bodies[0],
            tip_body=m.bodies[-1],
            normal_in_base=m.normal_in_base,
            bodies=m.ring_bodies,
            skin_rate_hz=cfg.skin.rate_hz,
            mocap_rate_hz=0.0,  # known after the handshake
            max_duty=cfg.max_duty,
            description=f"skin {cfg.skin.port}, valves {cfg.valves.port}, NatNet {m.server}",
            skin_device=cfg.skin.port,
            mocap_device=f"{m.server}:{m.command_port}",
        )
        self.skin: SkinLink | None = None
        self.valves: ValveLink | None = None
        self.mocap: NatNetClient | None = None
        self._port: BoardPort | None = None
        # the rig's PWM order (segment by segment) → the valve board's channels, where the
        # [[segments]] tables order them differently or leave channels unused (held vented)
        board = len(cfg.valves.compartments)
        channels = cfg.valve_channels
        self._to_board = None if channels == tuple(range(board)) else (channels, board)

    def _board_order(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        if self._to_board is None:
            return duty
        channels, board = self._to_board
        out = [0.0] * board
        for d, ch in zip(duty, channels, strict=True):
            out[ch] = d
        return tuple(out)

    def _rig_order(self, applied: tuple[float, ...]) -> tuple[float, ...]:
        if self._to_board is None:
            return applied
        return tuple(applied[ch] for ch in self._to_board[0])

    def connect(self) -> None:
        cfg = self.cfg
        try:
            if cfg.skin.port == cfg.valves.port:  # a combined board: one port, both links
                self._port = BoardPort(cfg.skin.port, baudrate=cfg.skin.baud)
            self.skin = SkinLink(self._port or cfg.skin.port, baudrate=cfg.skin.baud)
            self.valves = ValveLink(
                self._port or cfg.valves.port,
                baudrate=cfg.valves.baud,
                compartments=len(cfg.valves.compartments),
                max_duty=cfg.max_duty,
            )
            self.valves.identify(timeout_s=IDENTIFY_TIMEOUT_S)
            self.valves.vent()
            ident = self.skin.identify(timeout_s=IDENTIFY_TIMEOUT_S)
            if ident.channels != len(cfg.skin.channels):
                raise RigError(
                    self.skin.name,
                    f"the skin board reads {ident.channels} channels but the rig config maps "
                    f"{len(cfg.skin.channels)} ({', '.join(cfg.skin.channels)})",
                )
            if ident.rate_hz != round(cfg.skin.rate_hz):
                self.skin.set_rate(round(cfg.skin.rate_hz))
            if not ident.streaming:
                self.skin.start()
            m = cfg.mocap
            self.mocap = NatNetClient(m.client()).connect()
            names = set(self.mocap.body_names.values())
            missing = [b for b in m.bodies if b not in names]
            if missing:
                raise RigError(
                    self.mocap.server,
                    f"no rigid body named {', '.join(repr(b) for b in missing)} in Motive's "
                    f"model (it streams: {', '.join(sorted(names)) or 'none'}); set "
                    "[mocap] base_body / tip_body" + (" / ring_bodies" if m.ring_bodies else ""),
                )
            rate = self.mocap.frame_rate_hz or 0.0
            self.info = RigInfo(**{**self.info.__dict__, "mocap_rate_hz": rate})
            self.limit_duty(self.valves.max_duty)  # the board's own ceiling, if lower
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        errors: list[Exception] = []
        parts = (self.valves, self.skin, self.mocap)  # valves first: vent
        for part in [p for p in parts if p is not None]:
            try:
                part.close()
            except Exception as e:  # close every part whatever happens to one
                errors.append(e)
        if self._port is not None:
            self._port.close()
        self.valves = self.skin = self.mocap = None
        self._port = None
        if errors and not isinstance(errors[0], DeviceLost):
            raise errors[0]

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def wait_until(self, t_ns: int) -> None:
        delay = (t_ns - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)

    def spin_until(self, t_ns: int) -> None:
        clock = time.monotonic_ns
        while clock() < t_ns:
            time.sleep(0)  # lets the other threads (and the GIL) go for a moment

    def _need(self) -> tuple[SkinLink, ValveLink, NatNetClient]:
        if self.skin is None or self.valves is None or self.mocap is None:
            raise RigError("rig", "not connected (use the rig as a context manager)")
        return self.skin, self.valves, self.mocap

    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        return self._rig_order(self._need()[1].set_duty(self._board_order(duty)))

    def vent(self) -> tuple[float, ...]:
        """Zero duty, waiting for the valve board's acknowledgement (what it applied)."""
        return self._rig_order(self._need()[1].vent(wait=True))

    def _read_skin(self) -> list[SkinFrame]:
        return self._need()[0].read()

    def _read_mocap(self) -> list[MocapFrame]:
        return self._need()[2].read()
