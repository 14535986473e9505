r"""The torque → PWM map of the calibration, and its JSON file.

The controller computes a torque :math:`\tau` (Nm); the valves take a duty. For each
compartment the calibration fits a cubic :math:`u = p_c(|\tau|)` over the calibrated torque
range :math:`[0, \tau_{max,c}]` (torque in the nominal units of the calibration,
:math:`\tau = K_{nom}\,\theta_{ss}`). The sign picks the compartment — positive torque drives
A, negative drives B — and the other one vents:

.. math::

    \tau > 0:\ (u_A, u_B) = (\mathrm{clip}(p_A(\min(\tau, \tau_{max,A})), 0, u_{max}),\ 0), \qquad
    \tau < 0:\ (0,\ \mathrm{clip}(p_B(\min(-\tau, \tau_{max,B})), 0, u_{max})), \qquad
    \tau = 0:\ (0, 0).

A torque beyond the calibrated range saturates at the range's end and is reported as
saturated. The map never returns a duty outside :math:`[0, u_{max}]`.

Every number the map is made of must be finite and in its range (checked when a map is made
and when a file is read; errors name the file and the field). ``calibration.json`` is plain
JSON: a value that was not identified (K, D or the actuator lag when the session had no
torque step, a level that never settled) is written as ``null``, and NaN or Infinity tokens
are refused.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from numpy.polynomial import Polynomial

from skinlearn.config import ConfigError, Range, json_safe


def _number(name: str, v: Any, unknown_ok: bool = False) -> float:
    """``v`` as a float; NaN only where the value may be unknown; never ±inf."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{name} must be a number, got {v!r}")
    v = float(v)
    if math.isinf(v) or (math.isnan(v) and not unknown_ok):
        raise ValueError(f"{name} must be a finite number, got {v}")
    return v


def compartment_duty(compartment: str, duty: float) -> tuple[float, float]:
    """(duty A, duty B) with ``duty`` on ``compartment`` ("A" or "B") and the other vented."""
    return (duty, 0.0) if compartment == "A" else (0.0, duty)


def _coefficients(name: str, v: Any) -> None:
    if not isinstance(v, tuple) or not 1 <= len(v) <= 4:
        raise ValueError(f"{name} must hold 1 to 4 polynomial coefficients, got {v!r}")
    for i, c in enumerate(v):
        _number(f"{name}[{i}]", c)


@dataclass(frozen=True)
class CompartmentMap:
    """One compartment's fit.

    Attributes:
        torque_to_duty: cubic coefficients (lowest order first) of duty as a function of the
            torque magnitude in Nm, valid on ``[0, torque_max_nm]``.
        duty_to_torque: the inverse fit, torque magnitude as a function of duty, valid on
            ``[dead_zone_duty, duty_at_max]``.
        torque_max_nm: the calibrated range's upper end.
        dead_zone_duty: the duty below which the compartment exerts no torque.
        duty_at_max: the duty that gives ``torque_max_nm``.
        residual_rms_nm / residual_max_fraction: fit residuals (the latter as a fraction of the
            torque range).
        levels: the measured (duty, steady curvature in rad, torque in Nm, settled) points.
    """

    torque_to_duty: tuple[float, ...]
    duty_to_torque: tuple[float, ...]
    torque_max_nm: float
    dead_zone_duty: float
    duty_at_max: float
    residual_rms_nm: float = 0.0
    residual_max_fraction: float = 0.0
    levels: tuple[tuple[float, float, float, bool], ...] = ()

    def __post_init__(self) -> None:
        _coefficients("torque_to_duty", self.torque_to_duty)
        _coefficients("duty_to_torque", self.duty_to_torque)
        Range(0.0, 1.0).check("dead_zone_duty", self.dead_zone_duty)
        if not self.dead_zone_duty <= _number("duty_at_max", self.duty_at_max) <= 1:
            raise ValueError(
                f"duty_at_max must be within [dead_zone_duty, 1], got {self.duty_at_max}"
            )
        for name in ("torque_max_nm", "residual_rms_nm", "residual_max_fraction"):
            Range(0.0, math.inf).check(name, getattr(self, name))
        for i, level in enumerate(self.levels):
            if len(level) != 4 or not isinstance(level[3], bool):
                raise ValueError(
                    f"levels[{i}] must be [duty, curvature rad, torque Nm, settled], got {level}"
                )
            _number(f"levels[{i}][0] (duty)", level[0])
            _number(f"levels[{i}][1] (curvature)", level[1], unknown_ok=True)
            _number(f"levels[{i}][2] (torque)", level[2], unknown_ok=True)

    def duty(self, torque_magnitude_nm: float) -> float:
        """Duty for a torque magnitude (clamped to the calibrated range, never negative)."""
        t = min(max(torque_magnitude_nm, 0.0), self.torque_max_nm)
        return max(0.0, float(Polynomial(self.torque_to_duty)(t)))

    def torque(self, duty: float) -> float:
        """Torque magnitude that a duty gives (0 in the dead zone)."""
        if duty <= self.dead_zone_duty:
            return 0.0
        u = min(duty, self.duty_at_max)
        return max(0.0, float(Polynomial(self.duty_to_torque)(u)))


@dataclass(frozen=True)
class Estimate:
    """An identified parameter and its standard deviation (NaN: not identified)."""

    value: float
    std: float

    def __post_init__(self) -> None:
        _number("value", self.value, unknown_ok=True)
        if not _number("std", self.std, unknown_ok=True) >= 0 and not math.isnan(self.std):
            raise ValueError(f"std must be >= 0, got {self.std}")


@dataclass(frozen=True)
class GravityFit:
    r"""Gravity as the calibration found it (:mod:`skinlearn.calibrate.gravity`), for a robot
    that does not lie on a table.

    Attributes:
        mounting / tilt_rad: as the experiment was told ("hanging", "tilt").
        mgl_nm: per segment, base to tip, :math:`\beta_i = m_i\,|g|\,L_i` (Nm, the
            calibration's torque units); NaN (``null`` in the file) where this session's
            data do not identify it.
        mgl_std_nm: their standard deviations.
    """

    mounting: str
    tilt_rad: float
    mgl_nm: tuple[float, ...]
    mgl_std_nm: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.mounting not in ("hanging", "tilt"):
            raise ValueError(f"gravity.mounting must be hanging or tilt, got {self.mounting!r}")
        _number("gravity.tilt_rad", self.tilt_rad)
        if not 1 <= len(self.mgl_nm) <= 8 or len(self.mgl_std_nm) != len(self.mgl_nm):
            raise ValueError("gravity.mgl_nm and mgl_std_nm need one value per segment (1–8)")
        for i, (v, e) in enumerate(zip(self.mgl_nm, self.mgl_std_nm, strict=True)):
            if not (math.isnan(_number(f"gravity.mgl_nm[{i}]", v, True)) or 0 < v <= 100):
                raise ValueError(f"gravity.mgl_nm[{i}] must be within (0, 100] Nm, got {v}")
            if not (math.isnan(_number(f"gravity.mgl_std_nm[{i}]", e, True)) or e >= 0):
                raise ValueError(f"gravity.mgl_std_nm[{i}] must be >= 0, got {e}")

    def mass_l2(self, segment: int, length_m: float, g: float) -> float:
        r""":math:`m_iL_i^2 = \beta_i L_i/|g|` (kg·m²) of ``segment`` (0-based; NaN where
        not identified): the controller's Θ̂(0) mass term."""
        if segment >= len(self.mgl_nm):
            return math.nan
        return self.mgl_nm[segment] * length_m / g


@dataclass(frozen=True)
class Calibration:
    """``calibration.json``: both compartments' maps, K and D, and where they came from."""

    compartments: dict[str, CompartmentMap]
    stiffness_nm_per_rad: Estimate
    damping_nms_per_rad: Estimate
    k_nominal_nm_per_rad: float = 1.0
    max_duty: float = 1.0
    actuator_tau_s: float = math.nan
    info: dict[str, Any] = field(default_factory=dict)
    version: int = 1
    gravity: GravityFit | None = None

    def __post_init__(self) -> None:
        if set(self.compartments) != {"A", "B"}:
            raise ValueError(f"compartments must be A and B, got {sorted(self.compartments)}")
        if not _number("k_nominal_nm_per_rad", self.k_nominal_nm_per_rad) > 0:
            raise ValueError(f"k_nominal_nm_per_rad must be > 0, got {self.k_nominal_nm_per_rad}")
        if not 0 < _number("max_duty", self.max_duty) <= 1:
            raise ValueError(f"max_duty must be within (0, 1], got {self.max_duty}")
        tau = _number("actuator_tau_s", self.actuator_tau_s, unknown_ok=True)
        if not (math.isnan(tau) or tau > 0):
            raise ValueError(f"actuator_tau_s must be > 0, got {tau}")

    def duty_for_torque(self, torque_nm: float) -> tuple[tuple[float, float], bool]:
        """(duty A, duty B) for a signed torque, and whether it saturated the range."""
        if not math.isfinite(torque_nm) or torque_nm == 0.0:
            return (0.0, 0.0), False
        name = "A" if torque_nm > 0 else "B"
        m = self.compartments[name]
        mag = abs(torque_nm)
        duty = min(m.duty(mag), self.max_duty)
        return compartment_duty(name, duty), mag > m.torque_max_nm

    @property
    def torque_range_nm(self) -> tuple[float, float]:
        return (-self.compartments["B"].torque_max_nm, self.compartments["A"].torque_max_nm)

    # -- file ---------------------------------------------------------------------------------
    def to_json(self) -> str:
        """Plain JSON; a value that is not identified (NaN) is written as null."""
        return json.dumps(json_safe(asdict(self)), indent=2, sort_keys=True, allow_nan=False)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_json() + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read ``calibration.json``; every error names the file and the field."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(), parse_constant=_Token)
        except FileNotFoundError as e:
            raise ConfigError(f"{path}: no such file") from e
        except OSError as e:
            raise ConfigError(f"{path}: cannot be read ({e.strerror})") from e
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: not JSON ({e})") from e
        where = str(path)
        try:
            if not isinstance(data, dict):
                raise ValueError(f"expected a JSON object, got {type(data).__name__}")
            comps = data["compartments"]
            if not isinstance(comps, dict):
                raise ValueError("compartments must be an object with A and B")
            maps = {}
            for name, v in comps.items():
                where = f"{path}: compartments.{name}"
                if not isinstance(v, dict):
                    raise ValueError(f"expected an object, got {v!r}")
                levels = _tuple(v.get("levels", ()), "levels")
                maps[name] = CompartmentMap(
                    **{
                        **v,
                        "torque_to_duty": _tuple(v["torque_to_duty"], "torque_to_duty"),
                        "duty_to_torque": _tuple(v["duty_to_torque"], "duty_to_torque"),
                        "levels": tuple(_floats(lv, f"levels[{i}]") for i, lv in enumerate(levels)),
                    }
                )
            estimates = {}
            for key in ("stiffness_nm_per_rad", "damping_nms_per_rad"):
                where = f"{path}: {key}"
                est = data[key]
                if not isinstance(est, dict):
                    raise ValueError(f"expected an object with value and std, got {est!r}")
                estimates[key] = Estimate(**{k: _null_to_nan(x) for k, x in est.items()})
            where = str(path)
            return cls(
                compartments=maps,
                **estimates,
                k_nominal_nm_per_rad=data.get("k_nominal_nm_per_rad", 1.0),
                max_duty=data.get("max_duty", 1.0),
                actuator_tau_s=_null_to_nan(data.get("actuator_tau_s")),
                info=data.get("info", {}),
                version=data.get("version", 1),
                gravity=_gravity(data.get("gravity")),
            )
        except KeyError as e:
            raise ConfigError(f"{where}: not a skinlearn calibration (missing {e})") from e
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{where}: {e}") from e


def _gravity(v: Any) -> GravityFit | None:
    if v is None:
        return None
    if not isinstance(v, dict):
        raise ValueError(f"gravity must be an object, got {v!r}")
    try:
        return GravityFit(
            mounting=v["mounting"],
            tilt_rad=v.get("tilt_rad", 0.0),
            mgl_nm=_floats(v["mgl_nm"], "gravity.mgl_nm"),
            mgl_std_nm=_floats(v["mgl_std_nm"], "gravity.mgl_std_nm"),
        )
    except KeyError as e:
        raise ValueError(f"gravity is missing {e}") from e


class _Token(str):
    """A NaN, Infinity or -Infinity token: kept as text, so that the field's check names it."""

    def __repr__(self) -> str:
        return str(self)


def _tuple(v: Any, name: str) -> tuple[Any, ...]:
    if not isinstance(v, list | tuple):
        raise ValueError(f"{name} must be a list, got {v!r}")
    return tuple(v)


def _null_to_nan(v: Any) -> Any:
    return math.nan if v is None else v


def _floats(v: Any, name: str) -> tuple[Any, ...]:
    """The list ``v`` with its nulls (values not identified) read back as NaN."""
    return tuple(_null_to_nan(x) for x in _tuple(v, name))
