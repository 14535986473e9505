"""A deployment bundle: the folder ``skinlearn deploy`` writes and ``skinlearn run`` reads.

::

    BUNDLE/
      model.onnx        single-step stateful estimator (see skinlearn.control.estimator)
      calibration.json  torque → PWM map (skinlearn.calibrate.pwm_map.Calibration): the
                        robot's, or segment 1's of an n-segment robot
      calibration-2.json … calibration-n.json   segments 2 … n's own (n segments, when each
                        segment has its own calibration)
      controller.toml   ControllerConfig (skinlearn.control.config)

:func:`load_bundle` checks them all and names the file at fault in every error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from skinlearn.calibrate.pwm_map import Calibration
from skinlearn.config import ConfigError
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import OnnxEstimator

MODEL_FILE = "model.onnx"
CALIBRATION_FILE = "calibration.json"
CONTROLLER_FILE = "controller.toml"


def calibration_file(segment: int) -> str:
    """The bundle's (and a run's attachment's) name of segment ``segment``'s calibration,
    counted from 1: ``calibration.json`` for the first (or the only one), then
    ``calibration-2.json`` …"""
    return CALIBRATION_FILE if segment == 1 else f"calibration-{segment}.json"


class BundleError(ConfigError):
    """A bundle folder is missing a file or holds a bad one; the message names it."""


@dataclass
class Bundle:
    path: Path
    estimator: OnnxEstimator
    calibrations: tuple[Calibration, ...]
    """One for every segment, or one per segment base to tip."""
    controller: ControllerConfig

    @property
    def calibration(self) -> Calibration:
        """The first (the only one, on a robot of one segment or with one calibration)."""
        return self.calibrations[0]

    @property
    def rate_hz(self) -> float:
        return self.estimator.rate_hz

    @property
    def features(self) -> tuple[str, ...]:
        return self.estimator.features


def load_bundle(folder: str | Path) -> Bundle:
    folder = Path(folder)
    if not folder.is_dir():
        raise BundleError(f"{folder}: not a bundle folder (expected a directory)")
    missing = [
        n for n in (MODEL_FILE, CALIBRATION_FILE, CONTROLLER_FILE) if not (folder / n).is_file()
    ]
    if missing:
        raise BundleError(
            f"{folder}: missing {', '.join(missing)} (a bundle holds {MODEL_FILE}, "
            f"{CALIBRATION_FILE} and {CONTROLLER_FILE}; 'skinlearn deploy' writes one)"
        )
    try:
        controller = ControllerConfig.load(folder / CONTROLLER_FILE)
        calibrations = [Calibration.load(folder / CALIBRATION_FILE)]
        while (folder / (name := calibration_file(len(calibrations) + 1))).is_file():
            calibrations.append(Calibration.load(folder / name))
        estimator = OnnxEstimator(folder / MODEL_FILE)
    except BundleError:
        raise
    except ConfigError as e:
        raise BundleError(str(e)) from e
    if not 1.0 <= estimator.rate_hz <= 1000.0:
        raise BundleError(f"{folder / MODEL_FILE}: rate_hz {estimator.rate_hz} is not a tick rate")
    if controller.rate_hz is not None and abs(controller.rate_hz - estimator.rate_hz) > 1e-6:
        raise BundleError(
            f"{folder / CONTROLLER_FILE}: rate_hz = {controller.rate_hz:g} differs from the "
            f"model's {estimator.rate_hz:g} Hz (the estimator only works at its own rate)"
        )
    n = estimator.outputs
    if len(calibrations) not in (1, n):
        raise BundleError(
            f"{folder}: {len(calibrations)} calibrations for a model of {n} segment(s): "
            f"hold one for every segment or one per segment ({calibration_file(1)} … "
            f"{calibration_file(n)})"
        )
    return Bundle(folder, estimator, tuple(calibrations), controller)
