"""The train/deploy contract: which inputs a tick's estimate is made from.

A tick k of any session reads the newest skin frame that has arrived (its ``seq`` is logged
in ``/tick`` as ``skin_seq``) and sends a command (logged in ``/pwm``). The duty *in force*
during tick k is tick k−1's command: the valves act on it while the skins are read. So the
estimator's features at tick k are

    x_k = [duty in force (tick k−1's /pwm) for each pwm_<compartment> feature,
           ADC counts of frame skin_seq_k for each skin_<channel> feature]

in the order of the model's feature names. The dataset build aligns its rows by this rule and
the controller feeds its model by it; both call the functions here.
"""

from __future__ import annotations

from collections.abc import Sequence

from skinlearn.config import ConfigError


class ContractError(ConfigError):
    """A feature name the rig cannot provide."""


def feature_sources(
    names: Sequence[str], compartments: Sequence[str], skin_channels: Sequence[str]
) -> list[tuple[str, int]]:
    """Where each feature comes from: ``("pwm", i)`` — the duty in force of compartment i —
    or ``("skin", j)`` — ADC channel j of the newest skin frame.

    Names are ``pwm_<compartment>`` and ``skin_<skin>`` (case-insensitive), as in the dataset
    table (``skinlearn.data.schema``)."""
    comp = [c.lower() for c in compartments]
    skins = [c.lower() for c in skin_channels]
    out: list[tuple[str, int]] = []
    for f in names:
        kind, _, name = f.lower().partition("_")
        if kind == "pwm" and name in comp:
            out.append(("pwm", comp.index(name)))
        elif kind == "skin" and name in skins:
            out.append(("skin", skins.index(name)))
        else:
            raise ContractError(
                f"feature {f!r} is not one this rig provides (compartments "
                f"{', '.join(compartments)}; skin channels {', '.join(skin_channels)})"
            )
    return out


def features(
    sources: Sequence[tuple[str, int]], duty_in_force: Sequence[float], adc: Sequence[int]
) -> list[float]:
    """The feature vector of one tick (see the module docstring)."""
    return [duty_in_force[i] if kind == "pwm" else float(adc[i]) for kind, i in sources]
