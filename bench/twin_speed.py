"""Speed of the digital twin: simulated seconds per wall second.

Runs of the same bi-directional pattern in one process, so the ratios hold on a noisy
machine:

- ``full rig``: the twin behind the Rig boundary at an 85 Hz control loop, all sensors on
  (skin board at 250 Hz, mocap at 120 Hz with noise and tracking loss);
- ``full rig, rod``: the same with the MuJoCo rod plant (``[plant] kind = "rod"``, default
  resolution, on the table) in place of the PCC segment;
- ``physics only``: the same duties straight into the segment and pneumatics, no sensors;
- real time, the 1× baseline the hardware runs at.

Goals: the full rig at ≥ 50× real time on the 2-core machine (issue 2); the rod's full rig at
≥ 20× (issue 15).
"""

from __future__ import annotations

import argparse
import time

from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.rig.sim import SimRig
from skinlearn.sim.chain import Chain
from skinlearn.sim.config import PlantConfig, TwinConfig
from skinlearn.sim.pneumatics import Pneumatics


def full_rig(seconds: float, cfg: TwinConfig, rate_hz: float = 85.0) -> float:
    schedule = generate(PatternConfig(kind="bi", duration_s=seconds, warmup=False))
    rig = SimRig(cfg)
    period = round(1e9 / rate_hz)
    t0 = time.perf_counter()
    with rig:
        t = 0
        while t < seconds * 1e9:
            t += period
            rig.wait_until(t)
            rig.read_skin()
            rig.read_mocap()
            rig.set_pwm(schedule.at(t * 1e-9))
    return time.perf_counter() - t0


def physics_only(seconds: float) -> float:
    cfg = TwinConfig()
    seg = cfg.segment
    schedule = generate(PatternConfig(kind="bi", duration_s=seconds, warmup=False))
    pneu = Pneumatics(cfg.pneumatics, seg.step_s)
    m_l2 = seg.mass_kg * seg.length_m**2
    q, qd = [0.0], [0.0]
    chain = Chain((seg.length_m,))
    params = ([m_l2], [seg.stiffness_nm_per_rad], [seg.damping_nms_per_rad], [seg.friction_nm])
    n = round(seconds / seg.step_s)
    t0 = time.perf_counter()
    for i in range(n):
        pneu.set_duty(*schedule.at(i * seg.step_s))
        tau = pneu.step()
        q, qd = chain.step(q, qd, [tau], seg.step_s, *params)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=300.0, help="simulated seconds per run")
    args = parser.parse_args()
    s = args.seconds
    wall_full = full_rig(s, TwinConfig())
    wall_phys = physics_only(s)
    wall_rod = full_rig(s, TwinConfig(plant=PlantConfig(kind="rod")))
    print(f"twin speed over {s:.0f} simulated seconds (bi pattern, 85 Hz loop)")
    print(f"{'run':<16}{'wall [s]':>10}{'× real time':>14}")
    print(f"{'real time':<16}{s:>10.2f}{1.0:>14.1f}")
    print(f"{'physics only':<16}{wall_phys:>10.2f}{s / wall_phys:>14.1f}")
    print(f"{'full rig':<16}{wall_full:>10.2f}{s / wall_full:>14.1f}")
    print(f"{'full rig, rod':<16}{wall_rod:>10.2f}{s / wall_rod:>14.1f}")
    print(
        f"sensors cost {wall_full / wall_phys:.2f}× the physics alone; "
        f"goal ≥ 50× real time: {'met' if s / wall_full >= 50 else 'NOT met'}"
    )
    print(
        f"the rod plant costs {wall_rod / wall_full:.2f}× the PCC twin; "
        f"goal ≥ 20× real time: {'met' if s / wall_rod >= 20 else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
