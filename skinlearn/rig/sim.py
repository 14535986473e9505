"""The twin behind the Rig boundary, in virtual time.

:class:`SimRig` runs the twin as fast as the CPU allows: :meth:`wait_until` advances the
simulation instead of sleeping, and frames become readable once their modelled arrival time
has passed. A loop written against :class:`~skinlearn.rig.base.Rig` runs unchanged here, on the
emulated rig and on the hardware.
"""

from __future__ import annotations

import time

from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.base import Rig, RigInfo
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.twin import Twin, make_twin


def twin_truth(twin: Twin) -> dict[str, float | list[float]]:
    """The twin's true state (what ``/twin/truth`` logs): segment 1's curvature, rate and
    torque, every compartment's pressure, and every segment's (``curvatures_rad``, …)."""
    st = twin.state
    return {
        "curvature_rad": st.q_rad,
        "rate_rad_s": st.qd_rad_s,
        "pressure_kpa": list(st.pressure_kpa),
        "torque_nm": st.torque_nm,
        "curvatures_rad": list(st.q_seg),
        "rates_rad_s": list(st.qd_seg),
        "torques_nm": list(st.torque_seg),
    }


class SimRig(Rig):
    """The digital twin as a rig. ``twin`` stays reachable for ground truth in sim-only tools.

    ``realtime=True`` paces the twin against the wall clock (``wait_until`` sleeps), for
    watching a session live or testing what a crash of a real-time recorder leaves behind.
    """

    def __init__(
        self, cfg: TwinConfig | None = None, max_duty: float = 1.0, realtime: bool = False
    ) -> None:
        self.twin = make_twin(cfg)
        self.realtime = realtime
        self._wall0_ns = time.monotonic_ns()
        c = self.twin.cfg
        self.info = RigInfo(
            kind="sim",
            compartments=c.compartments,
            skin_channels=tuple(c.skin_board.channels),
            base_body=c.mocap.base_body,
            tip_body=c.mocap.tip_body,
            bodies=self.twin.mocap.names,
            normal_in_base=self.twin.normal_in_base,
            skin_rate_hz=c.skin_board.rate_hz,
            mocap_rate_hz=c.mocap.rate_hz,
            max_duty=max_duty,
            description=f"digital twin, {c.plant.kind} plant, {c.segments} segment(s), "
            f"seed {c.seed}",
        )
        self._now_ns = 0
        self.duty: tuple[float, ...] = (0.0,) * len(c.compartments)

    def connect(self) -> None:
        self._wall0_ns = time.monotonic_ns() - self._now_ns
        self.vent()

    def close(self) -> None:
        self.vent()

    def now_ns(self) -> int:
        return self._now_ns

    def wait_until(self, t_ns: int) -> None:
        if self.realtime:
            delay = (self._wall0_ns + t_ns - time.monotonic_ns()) * 1e-9
            if delay > 0:
                time.sleep(delay)
        if t_ns > self._now_ns:
            self.twin.advance(t_ns)
            self._now_ns = t_ns

    def spin_until(self, t_ns: int) -> None:
        if self.realtime:
            clock, wall = time.monotonic_ns, self._wall0_ns + t_ns
            while clock() < wall:
                time.sleep(0)  # lets the other threads (and the GIL) go for a moment
        self.wait_until(t_ns)

    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        self.duty = duty
        self.twin.set_duty(*duty)
        return duty

    def ground_truth(self) -> dict[str, float | list[float]]:
        return twin_truth(self.twin)

    def _read_skin(self) -> list[SkinFrame]:
        out, now, queue = [], self._now_ns, self.twin.skin_out
        while queue and queue[0].host_time_ns <= now:
            out.append(queue.popleft())
        return out

    def _read_mocap(self) -> list[MocapFrame]:
        out, now, queue = [], self._now_ns, self.twin.mocap_out
        while queue and queue[0].host_time_ns <= now:
            out.append(queue.popleft())
        return out
