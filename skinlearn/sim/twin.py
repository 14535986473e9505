"""The digital twin of the rig: segment, pneumatics, skins (A, B and any extra), skin board and
motion capture.

:class:`Twin` advances in its own time (integer nanoseconds from 0) in fixed physics steps and
emits what the devices would send, stamped with the time the host would receive it:

- :class:`~skinlearn.frames.SkinFrame` at the skin board's rate (ADC counts per channel,
  u16 sequence number, the board's drifting and wrapping µs clock);
- :class:`~skinlearn.frames.MocapFrame` at the mocap rate (base and tip rigid bodies).

Events between physics steps see the state linearly interpolated to their exact time. The
twin never sleeps: :class:`skinlearn.rig.sim.SimRig` runs it in virtual time behind the Rig
boundary, and the emulated rig paces it against the wall clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from skinlearn.frames import U32, MocapFrame, SkinFrame
from skinlearn.sim import segment
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.mocap import SimMocap
from skinlearn.sim.noise import streams
from skinlearn.sim.pneumatics import Pneumatics
from skinlearn.sim.skin import Skin, adc_counts

NOISE_STREAMS = ("skin_a", "skin_b", "adc", "board", "mocap", "latency")


@dataclass(frozen=True, slots=True)
class TwinState:
    """The twin's true state at ``t_ns``: curvature (rad), rate (rad/s), pressures (kPa),
    the net actuation torque (Nm) and the applied duties."""

    t_ns: int
    q_rad: float
    qd_rad_s: float
    pressure_kpa: tuple[float, float]
    torque_nm: float
    duty: tuple[float, float]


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
        seg = cfg.segment
        extra = tuple(f"skin_{n.lower()}" for n in list(cfg.skins)[2:])
        self._noise = noise = streams(cfg.seed, NOISE_STREAMS + extra)  # A, B's unchanged
        self.dt_ns = round(seg.step_s * 1e9)
        self.dt_s = self.dt_ns * 1e-9
        self.m_l2 = seg.mass_kg * seg.length_m**2
        self.pneumatics = Pneumatics(cfg.pneumatics, self.dt_s)
        supply = cfg.pneumatics.supply_kpa
        self.skins = {
            name: Skin(c, seg.length_m, supply, cfg.initial_cycles, noise[f"skin_{name.lower()}"])
            for name, c in cfg.skins.items()
        }
        board = cfg.skin_board
        self._chamber = {name: "AB".index(c.over_chamber) for name, c in cfg.skins.items()}
        start_us = board.device_clock_start_us
        self._device_start_us = noise["board"].integers(U32) if start_us < 0 else start_us % U32
        self._skin_seq = noise["board"].integers(1 << 16)
        self.mocap = SimMocap(
            cfg.mocap,
            seg.length_m,
            noise["mocap"],
            start_frame=noise["mocap"].integers(1 << 20),
            clock_offset_s=100.0 + 1000.0 * noise["mocap"].uniform(),
        )
        self.t_ns = 0
        self.q = 0.0
        self.qd = 0.0
        self._torque_override: float | None = None
        self.torque_nm = 0.0
        self._skin_period_ns = 1e9 / board.rate_hz
        self._mocap_period_ns = 1e9 / cfg.mocap.rate_hz
        self._skin_k = 0
        self._skin_epoch_ns = 0
        self._mocap_k = 0
        self._last_skin_host_ns = 0
        self._last_mocap_host_ns = 0
        self.skin_out: deque[SkinFrame] = deque()
        self.mocap_out: deque[MocapFrame] = deque()

    # -- inputs ---------------------------------------------------------------------------
    def set_duty(self, duty_a: float, duty_b: float) -> None:
        """PWM duty in [0, 1] of compartments A and B (applied from the next step)."""
        self.pneumatics.set_duty(duty_a, duty_b)

    def set_torque(self, torque_nm: float | None) -> None:
        """Bypass the pneumatics and apply ``torque_nm`` directly (None: back to pneumatics).

        For identification and tests of the segment alone."""
        self._torque_override = torque_nm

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
        p = self.pneumatics.pressure_kpa
        return TwinState(
            self.t_ns, self.q, self.qd, (p[0], p[1]), self.torque_nm, self.pneumatics.duty
        )

    @property
    def normal_in_base(self) -> tuple[float, float, float]:
        return self.mocap.normal_in_base

    # -- time -----------------------------------------------------------------------------
    def advance(self, until_ns: int) -> None:
        """Step the physics up to ``until_ns`` (to the last whole step), emitting device
        output for every sample time passed."""
        seg = self.cfg.segment
        dt_ns, dt_s, m_l2 = self.dt_ns, self.dt_s, self.m_l2
        k, d, f = seg.stiffness_nm_per_rad, seg.damping_nms_per_rad, seg.friction_nm
        next_skin, next_mocap = self._next_skin_ns(), self._next_mocap_ns()
        n_skins = len(self.skins)
        step = segment.step
        while self.t_ns + dt_ns <= until_ns:
            q_prev, t_prev = self.q, self.t_ns
            torque = self.pneumatics.step()
            if self._torque_override is not None:
                torque = self._torque_override
            self.torque_nm = torque
            self.q, self.qd = step(self.q, self.qd, torque, dt_s, m_l2, k, d, f)
            self.t_ns = t_now = t_prev + dt_ns
            while next_skin <= t_now:
                q = q_prev + (self.q - q_prev) * (next_skin - t_prev) / dt_ns
                self._emit_skin(next_skin, (q,) * n_skins)
                self._skin_k += 1
                next_skin = self._next_skin_ns()
            while next_mocap <= t_now:
                self._emit_mocap(
                    next_mocap, q_prev + (self.q - q_prev) * (next_mocap - t_prev) / dt_ns
                )
                self._mocap_k += 1
                next_mocap = self._next_mocap_ns()

    def _next_skin_ns(self) -> int:
        """Twin time of the skin board's next sample."""
        return self._skin_epoch_ns + round(self._skin_k * self._skin_period_ns)

    def _next_mocap_ns(self) -> int:
        """Twin time of the next mocap frame's mid-exposure."""
        return round(self._mocap_k * self._mocap_period_ns)

    def _emit_skin(self, t_ns: int, bend: tuple[float, ...]) -> None:
        """A skin frame at ``t_ns``; ``bend`` is the bending angle (rad) under each skin, in
        :attr:`skins` order (q for all on the PCC segment; on the rod L × the mean curvature
        under A's and B's footprints, q under the extra skins)."""
        board = self.cfg.skin_board
        t_s = t_ns * 1e-9
        pressure = self.pneumatics.pressure_kpa
        resistance = {
            name: skin.sample(t_s, bend[i], pressure[self._chamber[name]])
            for i, (name, skin) in enumerate(self.skins.items())
        }
        adc_noise = self._noise["adc"].normal
        adc = tuple(
            adc_counts(
                resistance[ch],
                self.skins[ch].cfg.divider_ohm,
                board.adc_noise_counts * adc_noise(),
            )
            for ch in board.channels
        )
        device_us = (self._device_start_us + int(t_ns * (1 + board.clock_ppm * 1e-6)) // 1000) % U32
        latency = board.latency_s + board.latency_jitter_s * self._noise["latency"].normal()
        host = max(t_ns + round(max(latency, 0.0) * 1e9), self._last_skin_host_ns)
        self._last_skin_host_ns = host
        self.skin_out.append(SkinFrame(self._skin_seq, device_us, adc, host))
        self._skin_seq = (self._skin_seq + 1) & 0xFFFF

    def _emit_mocap(self, t_ns: int, q: float, tip_xy: tuple[float, float] | None = None) -> None:
        """A mocap frame at ``t_ns`` with the tip at angle ``q`` and, off the arc, at
        ``tip_xy`` in the base frame (m)."""
        cfg = self.cfg.mocap
        jitter = abs(self._noise["latency"].normal()) * 0.0002
        latency_s = cfg.latency_s + jitter
        host = t_ns + round((latency_s + cfg.network_s) * 1e9)
        host = max(host, self._last_mocap_host_ns)
        self._last_mocap_host_ns = host
        self.mocap_out.append(self.mocap.frame(t_ns * 1e-9, q, host, latency_s, tip_xy))
