"""The digital twin of the rig: n segments (one by default), each with its pneumatics and two
skins, any extra skins over its chambers, the skin board and motion capture.

:class:`Twin` advances in its own time (integer nanoseconds from 0) in fixed physics steps and
emits what the devices would send, stamped with the time the host would receive it:

- :class:`~skinlearn.frames.SkinFrame` at the skin board's rate (ADC counts per channel,
  u16 sequence number, the board's drifting and wrapping µs clock);
- :class:`~skinlearn.frames.MocapFrame` at the mocap rate (rigid bodies on the base, every
  ring between segments and the tip).

The segments are :mod:`skinlearn.sim.chain` (coupled inertia, gravity when not on a table);
each skin sees its own segment's bending plus ``skin_coupling`` of its neighbours'.

Events between physics steps see the state linearly interpolated to their exact time. The
twin never sleeps: :class:`skinlearn.rig.sim.SimRig` runs it in virtual time behind the Rig
boundary, and the emulated rig paces it against the wall clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from skinlearn.frames import U32, MocapFrame, SkinFrame
from skinlearn.sim.chain import Chain, gravity_in_base
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.mocap import SimMocap
from skinlearn.sim.noise import streams
from skinlearn.sim.pneumatics import Pneumatics
from skinlearn.sim.skin import Skin, adc_counts

NOISE_STREAMS = ("skin_a", "skin_b", "adc", "board", "mocap", "latency")


def _skin_stream(name: str) -> str:
    """A skin's noise stream: skin_a, skin_b for segment 1's (A1, B1 or A, B), skin_a2, …,
    skin_c, … for the others."""
    return f"skin_{name[0].lower() if name in ('A1', 'B1') else name.lower()}"


def _skin_streams(cfg: TwinConfig) -> tuple[str, ...]:
    # After the fixed ones, in the order of cfg.skins: adding a segment or an extra skin
    # never shifts another's draws.
    return tuple(s for s in map(_skin_stream, cfg.skins) if s not in NOISE_STREAMS)


@dataclass(frozen=True, slots=True)
class TwinState:
    """The twin's true state at ``t_ns``: curvature (rad), rate (rad/s), pressures (kPa, two
    per segment), the net actuation torque (Nm) and the applied duties (two per segment).
    ``q_rad``, ``qd_rad_s`` and ``torque_nm`` are segment 1's; ``q_seg``, ``qd_seg`` and
    ``torque_seg`` every segment's."""

    t_ns: int
    q_rad: float
    qd_rad_s: float
    pressure_kpa: tuple[float, ...]
    torque_nm: float
    duty: tuple[float, ...]
    q_seg: tuple[float, ...] = ()
    qd_seg: tuple[float, ...] = ()
    torque_seg: tuple[float, ...] = ()


def make_twin(cfg: TwinConfig | None = None) -> Twin:
    """The twin of ``cfg``'s plant: the PCC segment (``[plant] kind = "pcc"``, the default) or
    the MuJoCo rod (``"rod"``, :class:`skinlearn.sim.rod.RodTwin`)."""
    cfg = cfg or TwinConfig()
    if cfg.plant.kind == "rod":
        from skinlearn.sim.rod import RodTwin

        return RodTwin(cfg)
    return Twin(cfg)


class Twin:
    """The simulated rig. Drive it with :meth:`set_duty` / :meth:`set_torque` and
    :meth:`advance`; collect device output from :attr:`skin_out` and :attr:`mocap_out`."""

    def __init__(self, cfg: TwinConfig | None = None) -> None:
        self.cfg = cfg = cfg or TwinConfig()
        seg, n = cfg.segment, cfg.segments
        self.n = n
        self._noise = noise = streams(cfg.seed, NOISE_STREAMS + _skin_streams(cfg))
        # the plant's step, which the pneumatics and sensors share
        self.dt_ns = round((cfg.plant.step_s if cfg.plant.kind == "rod" else seg.step_s) * 1e9)
        self.dt_s = self.dt_ns * 1e-9
        self.m_l2 = seg.mass_kg * seg.length_m**2
        self.chain = Chain((seg.length_m,) * n, gravity_in_base(cfg.mounting, cfg.tilt_rad))
        self._params = (
            [self.m_l2] * n,
            [seg.stiffness_nm_per_rad] * n,
            [seg.damping_nms_per_rad] * n,
            [seg.friction_nm if cfg.mounting == "table" else 0.0] * n,  # ball transfers
        )
        self.pneumatics_seg = [Pneumatics(cfg.pneumatics, self.dt_s) for _ in range(n)]
        supply = cfg.pneumatics.supply_kpa
        # Skin name → (segment, chamber under it: 0 A, 1 B); segment 1's A and B keep the
        # single-segment noise streams, so one segment draws as before extras and segments.
        self._chamber = cfg.skin_chambers
        self.skins = {
            name: Skin(c, seg.length_m, supply, cfg.initial_cycles, noise[_skin_stream(name)])
            for name, c in cfg.skins.items()
        }
        board = cfg.skin_board
        start_us = board.device_clock_start_us
        self._device_start_us = noise["board"].integers(U32) if start_us < 0 else start_us % U32
        self._skin_seq = noise["board"].integers(1 << 16)
        self.mocap = SimMocap(
            cfg.mocap,
            self.chain,
            noise["mocap"],
            start_frame=noise["mocap"].integers(1 << 20),
            clock_offset_s=100.0 + 1000.0 * noise["mocap"].uniform(),
            mounting=cfg.mounting,
            tilt_rad=cfg.tilt_rad,
        )
        self.t_ns = 0
        self.q_seg = [0.0] * n
        self.qd_seg = [0.0] * n
        self._sensed: Any = self.q_seg  # what the last plant step returned
        self._skin_segment = [self._chamber[name][0] for name in self.skins]
        self._torque_override: tuple[float, ...] | None = None
        self.torque_seg = [0.0] * n
        self._skin_period_ns = 1e9 / board.rate_hz
        self._mocap_period_ns = 1e9 / cfg.mocap.rate_hz
        self._skin_k = self._skin_epoch_ns = self._mocap_k = 0
        self._last_skin_host_ns = self._last_mocap_host_ns = 0
        self.skin_out: deque[SkinFrame] = deque()
        self.mocap_out: deque[MocapFrame] = deque()

    # -- inputs ---------------------------------------------------------------------------
    def set_duty(self, *duty: float) -> None:
        """PWM duty in [0, 1] of every compartment, A and B of each segment in turn (applied
        from the next step)."""
        if len(duty) != 2 * self.n:
            raise ValueError(f"expected {2 * self.n} duties (A, B per segment), got {len(duty)}")
        for i, p in enumerate(self.pneumatics_seg):
            p.set_duty(duty[2 * i], duty[2 * i + 1])

    def set_torque(self, *torque_nm: float | None) -> None:
        """Bypass the pneumatics and apply ``torque_nm`` (one per segment) directly (None:
        back to pneumatics).

        For identification and tests of the segments alone."""
        if torque_nm in ((), (None,)):
            self._torque_override = None
        elif len(torque_nm) != self.n or any(t is None for t in torque_nm):
            raise ValueError(f"expected {self.n} torques or None")
        else:
            self._torque_override = tuple(float(t) for t in torque_nm)  # type: ignore[arg-type]

    @property
    def q(self) -> float:
        """Segment 1's curvature (rad): the only one with one segment."""
        return self.q_seg[0]

    @property
    def qd(self) -> float:
        return self.qd_seg[0]

    @property
    def torque_nm(self) -> float:
        return self.torque_seg[0]

    @property
    def skin_rate_hz(self) -> float:
        return 1e9 / self._skin_period_ns

    def set_skin_rate(self, rate_hz: float) -> None:
        """Change the skin board's sample rate from the next sample on (the host's ``R``)."""
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self._skin_epoch_ns, self._skin_k = self._next_skin_ns(), 0
        self._skin_period_ns = 1e9 / rate_hz

    # -- state ----------------------------------------------------------------------------
    @property
    def state(self) -> TwinState:
        pressure = tuple(x for p in self.pneumatics_seg for x in p.pressure_kpa)
        duty = tuple(x for p in self.pneumatics_seg for x in p.duty)
        q, qd, torque = tuple(self.q_seg), tuple(self.qd_seg), tuple(self.torque_seg)
        return TwinState(self.t_ns, q[0], qd[0], pressure, torque[0], duty, q, qd, torque)

    @property
    def normal_in_base(self) -> tuple[float, float, float]:
        return self.mocap.normal_in_base

    # -- time -----------------------------------------------------------------------------
    def advance(self, until_ns: int) -> None:
        """Step the plant up to ``until_ns`` (to the last whole step), emitting device output
        for every sample time passed: each sees what the plant step returned interpolated
        linearly to its time."""
        dt_ns, plant_step, pneumatics = self.dt_ns, self._plant_step, self.pneumatics_seg
        next_skin, next_mocap = self._next_skin_ns(), self._next_mocap_ns()
        while self.t_ns + dt_ns <= until_ns:
            before, t_prev = self._sensed, self.t_ns
            torque = [p.step() for p in pneumatics]
            if self._torque_override is not None:
                torque = list(self._torque_override)
            self.torque_seg = torque
            self._sensed = after = plant_step(torque)
            self.t_ns = t_now = t_prev + dt_ns
            while next_skin <= t_now:
                self._emit_skin(next_skin, self._skin_bends(before, after, next_skin - t_prev))
                self._skin_k += 1
                next_skin = self._next_skin_ns()
            while next_mocap <= t_now:
                self._emit_mocap(next_mocap, *self._mocap_pose(before, after, next_mocap - t_prev))
                self._mocap_k += 1
                next_mocap = self._next_mocap_ns()

    # -- the PCC plant: the step returns q, the skins and the mocap see q ----------------------
    def _plant_step(self, torque: list[float]) -> Any:
        self.q_seg, self.qd_seg = self.chain.step(
            self.q_seg, self.qd_seg, torque, self.dt_s, *self._params
        )
        return self.q_seg

    def _q_at(self, before: Any, after: Any, w: int) -> list[float]:
        return [x + (y - x) * w / self.dt_ns for x, y in zip(before, after, strict=True)]

    def _skin_bends(self, before: Any, after: Any, w: int) -> list[float]:
        q = self._q_at(before, after, w)
        return [self.skin_bend(q, i) for i in self._skin_segment]

    def _mocap_pose(self, before: Any, after: Any, w: int) -> tuple[Any, ...]:
        return (self._q_at(before, after, w),)

    def skin_bend(self, q: list[float], segment: int) -> float:
        """The curvature a skin on ``segment`` responds to (rad): its own plus
        ``skin_coupling`` × its neighbours'."""
        if self.n == 1:
            return q[0]
        near = sum(q[j] for j in (segment - 1, segment + 1) if 0 <= j < self.n)
        return q[segment] + self.cfg.skin_coupling * near

    def _next_skin_ns(self) -> int:
        """Twin time of the skin board's next sample."""
        return self._skin_epoch_ns + round(self._skin_k * self._skin_period_ns)

    def _next_mocap_ns(self) -> int:
        """Twin time of the next mocap frame's mid-exposure."""
        return round(self._mocap_k * self._mocap_period_ns)

    def _emit_skin(self, t_ns: int, bend: list[float]) -> None:
        """A skin frame at ``t_ns``; ``bend`` is the bending angle (rad) under each skin, in
        :attr:`skins` order (:meth:`skin_bend`; the rod's: :class:`~skinlearn.sim.rod.RodTwin`)."""
        board = self.cfg.skin_board
        t_s = t_ns * 1e-9
        resistance = {}
        for (name, skin), b in zip(self.skins.items(), bend, strict=True):
            i, side = self._chamber[name]
            resistance[name] = skin.sample(t_s, b, self.pneumatics_seg[i].pressure_kpa[side])
        adc_noise, counts = self._noise["adc"].normal, board.adc_noise_counts
        adc = tuple(
            adc_counts(resistance[ch], self.skins[ch].cfg.divider_ohm, counts * adc_noise())
            for ch in board.channels
        )
        device_us = (self._device_start_us + int(t_ns * (1 + board.clock_ppm * 1e-6)) // 1000) % U32
        latency = board.latency_s + board.latency_jitter_s * self._noise["latency"].normal()
        host = max(t_ns + round(max(latency, 0.0) * 1e9), self._last_skin_host_ns)
        self._last_skin_host_ns = host
        self.skin_out.append(SkinFrame(self._skin_seq, device_us, adc, host))
        self._skin_seq = (self._skin_seq + 1) & 0xFFFF

    def _emit_mocap(
        self, t_ns: int, q: list[float], ring_xy: list[tuple[float, float]] | None = None
    ) -> None:
        """A mocap frame at ``t_ns`` with the segments bent to ``q`` and, off the arcs, rings
        1 … n at ``ring_xy`` in the base frame (m)."""
        cfg = self.cfg.mocap
        latency_s = cfg.latency_s + abs(self._noise["latency"].normal()) * 0.0002
        host = max(t_ns + round((latency_s + cfg.network_s) * 1e9), self._last_mocap_host_ns)
        self._last_mocap_host_ns = host
        self.mocap_out.append(self.mocap.frame(t_ns * 1e-9, q, host, latency_s, ring_xy))
