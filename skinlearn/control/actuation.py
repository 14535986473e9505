r"""Torque → PWM at tick speed: the calibration's map with its cubics precomputed.

:meth:`skinlearn.calibrate.pwm_map.Calibration.duty_for_torque` builds a numpy ``Polynomial``
on every call (20–100 µs). :class:`TorqueToDuty` evaluates the same cubics by Horner's rule on
plain floats, with exactly the same rules (sources §1; ``docs/calibration.md``):

.. math::

    \tau > 0:\ (\min(\max(0, p_A(\min(\tau, \tau_{max,A}))), u_{max}),\ 0), \qquad
    \tau < 0:\ (0,\ \min(\max(0, p_B(\min(-\tau, \tau_{max,B}))), u_{max})),

zero or a non-finite torque vents both; saturated when :math:`|\tau|` exceeds the range. The
tests check it against ``Calibration.duty_for_torque`` over the whole torque range.
"""

from __future__ import annotations

import math

from skinlearn.calibrate.pwm_map import Calibration


def _horner(coef: tuple[float, ...], x: float) -> float:
    y = 0.0
    for c in reversed(coef):
        y = y * x + c
    return y


class TorqueToDuty:
    """``calibration.duty_for_torque`` without numpy on the hot path."""

    def __init__(self, calibration: Calibration) -> None:
        a, b = calibration.compartments["A"], calibration.compartments["B"]
        self._a = (tuple(float(c) for c in a.torque_to_duty), float(a.torque_max_nm))
        self._b = (tuple(float(c) for c in b.torque_to_duty), float(b.torque_max_nm))
        self.max_duty = float(calibration.max_duty)

    def __call__(self, torque_nm: float) -> tuple[tuple[float, float], bool]:
        if not math.isfinite(torque_nm) or torque_nm == 0.0:
            return (0.0, 0.0), False
        coef, t_max = self._a if torque_nm > 0 else self._b
        mag = abs(torque_nm)
        duty = min(max(0.0, _horner(coef, min(mag, t_max))), self.max_duty)
        saturated = mag > t_max
        return ((duty, 0.0) if torque_nm > 0 else (0.0, duty)), saturated
