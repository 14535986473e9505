"""Every parameter of the digital twin, with its default and where the default comes from.

One :class:`TwinConfig` (seedable, loadable from TOML with ``[plant]``, ``[segment]``,
``[pneumatics]``, ``[skin_a]``, ``[skin_b]``, ``[skin_board]``, ``[mocap]`` tables) describes
the whole twin.
``skinlearn sim config`` prints the defaults as TOML. References: ``docs/twin.md`` and
``docs/sources.md`` (§1 the paper, §3 the PCC model, §4 the skins, §5 the pneumatics, §6–7 the
motion capture). SI units throughout; angles in radians, pressures in kPa (gauge).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Literal

from skinlearn.config import bounded, check_ranges

PSI_TO_KPA = 6.894757


@dataclass(frozen=True)
class SegmentConfig:
    """The soft segment: :math:`mL^2 f(q)\\ddot q + \\tfrac12 mL^2 f'\\dot q^2 + D\\dot q + Kq
    + \\tau_f = \\tau`.

    Attributes:
        length_m: 0.124 — the paper's inextensible middle layer, L1 = 124 mm.
        mass_kg: 0.130 — the paper measured 0.110 kg *before* the skins, rings and markers were
            added; the true mass is higher and unknown to the controller (its nominal is 0.110).
        stiffness_nm_per_rad: 1.05 — near the paper's nominal K = 1 Nm/rad, but not equal, so
            that calibration has something to identify.
        damping_nms_per_rad: 0.21 — near the paper's identified D = 0.2 Nms/rad; D/K ≈ 0.2 s,
            the motion's time constant.
        friction_nm: 0.004 — Coulomb friction of the ball transfers under the tip (rolling
            friction ~0.02 of a ~0.5 N load at ~0.1 m lever arm); holds ≈ 0.2° of deadband.
        step_s: 0.001 — the implicit Euler step (see ``Chain.step``): 0.25 % error in the
            slow time constant, stable for any step.
    """

    length_m: float = bounded(0.124, 0.0, 10.0, "m", open_lo=True)
    mass_kg: float = bounded(0.130, 0.0, 100.0, "kg", open_lo=True)
    stiffness_nm_per_rad: float = bounded(1.05, 0.0, 1e4, "Nm/rad", open_lo=True)
    damping_nms_per_rad: float = bounded(0.21, 0.0, 1e4, "Nms/rad")
    friction_nm: float = bounded(0.004, 0.0, 100.0, "Nm")
    step_s: float = bounded(0.001, 0.0, 1.0, "s", open_lo=True)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class PneumaticsConfig:
    """Two compartments fed by PWM-driven solenoid valves from one supply (sources §5); the
    duty → pressure → torque model and its equations are :mod:`skinlearn.sim.pneumatics`'.

    Attributes:
        supply_kpa: 20 psi, the paper's supply.
        pwm_hz: 100 — the paper's PWM carrier; the model uses cycle-averaged pressure (the
            ripple at 100 Hz is filtered by τ ≥ 0.08 s to well under 1 %).
        dead_zone_duty: 0.06; saturation_duty: 0.92.
        fill_exponent: γ = 1.6, a concave duty→pressure curve.
        tau_fill_s: 0.12; tau_vent_s: 0.08 — within sources §5's 0.05–0.5 s.
        torque_max_nm: (1.15, 1.00) — torque at full supply for A and B; with K ≈ 1 this bends
            the segment to ≈ 60°, the range of the paper's trajectories; A and B differ as
            hand-made chambers do.
        torque_linear_fraction: a = 0.6.
    """

    supply_kpa: float = 20 * PSI_TO_KPA
    pwm_hz: float = 100.0
    dead_zone_duty: float = 0.06
    saturation_duty: float = 0.92
    fill_exponent: float = 1.6
    tau_fill_s: float = bounded(0.12, 0.0, 100.0, "s", open_lo=True)
    tau_vent_s: float = bounded(0.08, 0.0, 100.0, "s", open_lo=True)
    torque_max_nm: tuple[float, float] = (1.15, 1.00)
    torque_linear_fraction: float = 0.6

    def __post_init__(self) -> None:
        check_ranges(self)
        if not 0 <= self.dead_zone_duty < self.saturation_duty <= 1:
            raise ValueError("need 0 <= dead_zone_duty < saturation_duty <= 1")


@dataclass(frozen=True)
class SkinConfig:
    """One stretchable piezoresistive skin strip (sources §4), read through a voltage divider;
    the strain → resistance model (slack, relaxation, creep, hysteresis, first-cycle effect,
    drift) and its equations are :mod:`skinlearn.sim.skin`'s.

    Attributes (defaults and why):
        bend_sign: +1 for skin A, −1 for skin B.
        chamber: the compartment whose inflation strains it; "" (default): A for
            ``bend_sign`` > 0, else B — the chamber the skin lies over. ``skin_a`` and
            ``skin_b`` lie on every segment and take A or B (their segment's chamber); an
            extra skin names a compartment of the twin: A or B with one segment, A1, B1, A2, …
            with n (which segment it sits on, too).
        offset_m: 0.010 — skin surface above the inextensible layer; ε = 0.08 at 1 rad.
        prestrain: 0.015 — strips are mounted slightly stretched.
        inflation_strain: 0.010 at full supply pressure.
        slack_width: 0.002 — softplus width below zero strain.
        gauge_factor: 10 (paper: ~10); quadratic: 4.
        r0_ohm: 10 kΩ; divider_ohm: 15 kΩ (≈ R at mid range, for sensitivity).
        full_scale_strain: 0.10, for scaling hysteresis widths and cycle counts.
        relax_fraction: 0.10, relax_tau_s: 1.0; creep_fraction: 0.04, creep_tau_s: 100.
        hysteresis_widths: (0.05, 0.15, 0.30) × full scale; hysteresis_weights:
            (0.10, 0.10, 0.05) → a loop ≈ 7 % of full scale.
        first_cycle_gain: 0.08; first_cycle_cycles: 0.4 (after the two warm-up
            cycles, e^-5: under 0.1 % of gain left).
        drift_per_sqrt_hour: 0.002 — base-resistance random walk (0.2 % rms per hour).
    """

    bend_sign: float = 1.0
    chamber: str = ""
    offset_m: float = 0.010
    prestrain: float = 0.015
    inflation_strain: float = 0.010
    slack_width: float = 0.002
    gauge_factor: float = 10.0
    quadratic: float = 4.0
    r0_ohm: float = 10_000.0
    divider_ohm: float = 15_000.0
    full_scale_strain: float = 0.10
    relax_fraction: float = 0.10
    relax_tau_s: float = bounded(1.0, 0.0, 1e6, "s", open_lo=True)
    creep_fraction: float = 0.04
    creep_tau_s: float = bounded(100.0, 0.0, 1e6, "s", open_lo=True)
    hysteresis_widths: tuple[float, ...] = (0.05, 0.15, 0.30)
    hysteresis_weights: tuple[float, ...] = (0.10, 0.10, 0.05)
    first_cycle_gain: float = 0.08
    first_cycle_cycles: float = 0.4
    drift_per_sqrt_hour: float = 0.002

    def __post_init__(self) -> None:
        check_ranges(self)
        if len(self.hysteresis_widths) != len(self.hysteresis_weights):
            raise ValueError("hysteresis_widths and hysteresis_weights need the same length")
        if self.chamber and not re.fullmatch(r"[AB][1-9]?", self.chamber):
            raise ValueError(
                f"chamber must be A or B (A1, B1, … with n segments), got {self.chamber!r}"
            )

    @property
    def over_chamber(self) -> str:
        """The compartment whose pressure inflates this skin."""
        return self.chamber or ("A" if self.bend_sign > 0 else "B")


#: The skin board reads at most this many channels (the firmware's limit).
MAX_SKINS = 8


def compartment_names(segments: int) -> tuple[str, ...]:
    """A, B for one segment; A1, B1, A2, B2, … for n (the compartments and the skins on
    them)."""
    if segments == 1:
        return ("A", "B")
    return tuple(f"{c}{i + 1}" for i in range(segments) for c in "AB")


def skin_names(extra: int, segments: int = 1) -> tuple[str, ...]:
    """The twin's skin names: each segment's two (:func:`compartment_names`), then C, D, …
    for ``extra`` more."""
    return compartment_names(segments) + tuple(chr(ord("C") + i) for i in range(extra))


@dataclass(frozen=True)
class SkinBoardConfig:
    """The Arduino that reads both dividers into its 10-bit ADC and streams frames.

    Attributes:
        rate_hz: 250 — frames per second (the protocol's minimum goal; ≥ 3× the control rate).
        adc_noise_counts: 0.6 — rms noise before quantisation (Uno ADC, long leads).
        latency_s / latency_jitter_s: 0.003 / 0.0005 — a ~25-byte line at 115200 baud plus
            USB-serial latency, from sample to host.
        clock_ppm: 30 — the board's crystal error; device time runs fast by this much.
        device_clock_start_us: the board's µs clock at twin time 0; -1 draws it from the seed
            anywhere in the u32 range (so runs cross the 71.6-min wrap now and then).
        channels: the skin each ADC channel reads (1–8 of the twin's skins: A, B, and C, D …
            for ``TwinConfig.extra_skins``).
    """

    rate_hz: float = bounded(250.0, 0.0, 1e6, "Hz", open_lo=True)
    adc_noise_counts: float = 0.6
    latency_s: float = 0.003
    latency_jitter_s: float = 0.0005
    clock_ppm: float = 30.0
    device_clock_start_us: int = -1
    channels: tuple[str, ...] = ("A", "B")

    def __post_init__(self) -> None:
        check_ranges(self)
        n = len(self.channels)
        if not 1 <= n <= MAX_SKINS or len(set(self.channels)) != n:
            raise ValueError(f"channels name 1 to {MAX_SKINS} different skins")


@dataclass(frozen=True)
class MocapConfig:
    """OptiTrack-like motion capture of two rigid bodies on the segment's end rings.

    Attributes:
        rate_hz: 120 — Motive's usual rate (the real capture in tests/fixtures runs at 120).
        position_noise_m: 0.0002 — sub-millimetre, as for small rigid bodies.
        orientation_noise_rad: 0.0015 (~0.09°) per axis.
        latency_s: 0.0055 — mid-exposure to transmit (sources §6: ≈ 4.6 + 0.9 ms).
        network_s: 0.0003 — transmit to host receipt.
        loss_interval_s: 60 — mean time between tracking losses of a body.
        loss_duration_s: 0.15 — mean duration of a loss (exponential); the last pose repeats
            with tracking-valid false, as Motive does.
        mount_position_m: base ring position in the mocap world (Motive is y-up).
        mount_yaw_rad: 0.6 — the robot's heading on the table; mount_tilt_rad: 0.02 — the table
            is not quite level in the mocap frame.
        base_body / tip_body: rigid-body names; base_id / tip_id: their streaming ids.
        ring_body: with n > 1 segments the rings between them carry bodies named
            ``ring1`` … ``ring{n-1}`` (this prefix), ids after ``tip_id``.
    """

    rate_hz: float = bounded(120.0, 0.0, 1e6, "Hz", open_lo=True)
    position_noise_m: float = 0.0002
    orientation_noise_rad: float = 0.0015
    latency_s: float = 0.0055
    network_s: float = 0.0003
    loss_interval_s: float = 60.0
    loss_duration_s: float = 0.15
    mount_position_m: tuple[float, float, float] = (0.35, 0.78, -0.20)
    mount_yaw_rad: float = 0.6
    mount_tilt_rad: float = 0.02
    base_body: str = "base"
    tip_body: str = "tip"
    base_id: int = 1
    tip_id: int = 2
    ring_body: str = "ring"

    def __post_init__(self) -> None:
        check_ranges(self)


def _check_finite(name: str, values: tuple[float, ...], limit: float) -> None:
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{name} must hold finite numbers, got {values!r}")
        if abs(v) > limit:
            raise ValueError(f"{name} values must lie within ±{limit:g}, got {values!r}")


@dataclass(frozen=True)
class PlantConfig:
    """Which plant the twin simulates: the PCC segment (``kind = "pcc"``, the default) or a
    slender elastic rod on MuJoCo (``kind = "rod"``, :mod:`skinlearn.sim.rod`; needs the
    ``rod`` extra). The rod takes its magnitudes from ``[segment]`` so that both plants agree
    where PCC holds: :math:`EI = K L` (the same tip angle :math:`\\tau/K` under a uniform
    moment), :math:`\\rho A = m/L`, Kelvin–Voigt retardation :math:`\\tau_d = D/K` (the same
    slow time constant), Coulomb friction :math:`F` on :math:`\\dot q` (the same dead band),
    the same step. Everything below applies to the rod only.

    Gravity comes from the robot's mounting in ``[mocap]`` (Motive is y-up, so gravity is
    world −y): ``mount_tilt_rad`` ≈ 0 is lying on the table (today: the plane normal is
    vertical, gravity only presses the rod on its ball transfers), ``mount_yaw_rad = -π/2`` with
    ``mount_tilt_rad = π/2`` is hanging (the base tangent points down), anything between is a
    tilt. The friction scales with the share of the weight the table carries,
    :math:`|\\cos|` of the plane's inclination.

    Attributes:
        kind: "pcc" or "rod".
        elements: 20 — hinges per segment (the issue's minimum; self-weight deflection 0.1 %
            and first frequency 0.4 % from Euler–Bernoulli at 20, tested).
        chamber_profile: (0.5, 1.0, 1.2, 1.0, 0.5) — the chamber's width from base to tip
            (linear in between; the moment at each section grows with it). Assumed, not
            measured: a moulded chamber narrows toward its end caps. Normalised so that its
            mean is 1 (steady tip angle unchanged).
        skin_a_span / skin_b_span: (0.08, 0.92) — each skin's footprint as fractions of L from
            the base: the strips run between the end rings (~10 mm each, assumed); each skin
            reads the mean curvature under it.
        gravity_m_s2: 9.81 (0: weightless).
        thickness_m: 0.02 — the body's contact thickness, for the obstacle (the paper's
            segment is ~20 mm across its chambers).
        obstacle: False — a round post normal to the plane that the rod can touch.
        obstacle_position_m: (0.09, 0.05) — its centre in the base frame (x along the base
            tangent, y toward compartment A): inside the tip's path past ~50° toward A.
        obstacle_radius_m: 0.01; obstacle_friction: 0.5 (μ of silicone on a post).
        tip_load_n: (0, 0) — a constant force on the tip in the base frame (N).
        step_s: 0.002 — the rod's MuJoCo step, which the pneumatics and sensors then share
            (implicit damping: stable below 2τ_d = 0.4 s; the slow time constant comes out
            Δt/2 = 0.5 % long; twice the PCC step because the rod's step costs ~4× the PCC's).
    """

    kind: Literal["pcc", "rod"] = "pcc"
    elements: int = bounded(20, 20, 400)
    chamber_profile: tuple[float, ...] = (0.5, 1.0, 1.2, 1.0, 0.5)
    skin_a_span: tuple[float, float] = (0.08, 0.92)
    skin_b_span: tuple[float, float] = (0.08, 0.92)
    gravity_m_s2: float = bounded(9.81, 0.0, 100.0, "m/s²")
    thickness_m: float = bounded(0.02, 0.0, 0.2, "m", open_lo=True)
    obstacle: bool = False
    obstacle_position_m: tuple[float, float] = (0.09, 0.05)
    obstacle_radius_m: float = bounded(0.01, 0.0, 0.5, "m", open_lo=True)
    obstacle_friction: float = bounded(0.5, 0.0, 10.0)
    tip_load_n: tuple[float, float] = (0.0, 0.0)
    step_s: float = bounded(0.002, 0.0, 0.05, "s", open_lo=True)

    def __post_init__(self) -> None:
        check_ranges(self)
        p = self.chamber_profile
        _check_finite("chamber_profile", p, 1e3)
        if not 1 <= len(p) <= 64 or min(p) < 0 or sum(p) <= 0:
            raise ValueError("chamber_profile needs 1–64 widths >= 0, not all zero")
        for name in ("skin_a_span", "skin_b_span"):
            a, b = getattr(self, name)
            _check_finite(name, (a, b), 1.0)
            if not 0 <= a < b <= 1:
                raise ValueError(f"{name} must be fractions 0 <= start < end <= 1, got {(a, b)}")
        _check_finite("obstacle_position_m", self.obstacle_position_m, 10.0)
        _check_finite("tip_load_n", self.tip_load_n, 100.0)


def _skin_b() -> SkinConfig:
    # Skin B is cut from another batch: a little less sensitive, higher base resistance.
    return SkinConfig(bend_sign=-1.0, gauge_factor=9.0, r0_ohm=11_000.0, prestrain=0.012)


@dataclass(frozen=True)
class TwinConfig:
    """The whole twin. ``seed`` fixes every random draw: one seed gives bit-identical runs.

    ``initial_cycles`` is how many full-scale strain cycles the skins have been through when
    the twin starts (0: a skin fresh from storage, showing its first-cycle effect).
    n segments (docs/twin.md, "n segments"):
        segments: 1 — how many segments in series, each a copy of ``segment`` with its own
            two compartments (``pneumatics``) and two skins (``skin_a``, ``skin_b``; their own
            noise). With n > 1 the compartments are A1, B1, A2, B2, … and the skin channels
            the same names; n = 1 keeps A and B.
        skin_coupling: 0.05 — each skin also sees this fraction of its neighbouring segments'
            bending strain (the strip is glued across the ring; a 5 % crosstalk).
        mounting: "table" — "table" (bending plane horizontal, ball transfers under the tip:
            friction, no gravity in the plane), "hanging" (base tangent straight down; no
            friction) or "tilt" (plane vertical, base tangent ``tilt_rad`` from straight down;
            π stands upright). The mocap world follows (Motive's y up).
        tilt_rad: 0.0.

    ``extra_skins`` are skins C, D, … beside each segment's two (several over one chamber, or
    cut from other batches: each with its own parameters and noise), each over the
    compartment its ``chamber`` names. The skin board reads those its ``channels`` name.
    """

    seed: int = 0
    initial_cycles: float = 0.0
    plant: PlantConfig = field(default_factory=PlantConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    pneumatics: PneumaticsConfig = field(default_factory=PneumaticsConfig)
    skin_a: SkinConfig = field(default_factory=SkinConfig)
    skin_b: SkinConfig = field(default_factory=_skin_b)
    skin_board: SkinBoardConfig = field(default_factory=SkinBoardConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    segments: int = bounded(1, 1, 4)
    skin_coupling: float = bounded(0.05, 0.0, 0.5)
    mounting: Literal["table", "hanging", "tilt"] = "table"
    tilt_rad: float = bounded(0.0, -2 * math.pi, 2 * math.pi, "rad")
    extra_skins: tuple[SkinConfig, ...] = ()

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.mounting not in ("table", "hanging", "tilt"):
            raise ValueError("mounting must be 'table', 'hanging' or 'tilt'")
        if self.segments > 1 and tuple(self.skin_board.channels) == ("A", "B"):
            object.__setattr__(
                self, "skin_board", dataclasses.replace(self.skin_board, channels=self.compartments)
            )
        names = skin_names(len(self.extra_skins), self.segments)
        if len(names) > MAX_SKINS:
            raise ValueError(
                f"at most {MAX_SKINS} skins ({2 * self.segments} on {self.segments} segment(s) "
                f"and {MAX_SKINS - 2 * self.segments} extra), got {len(names)}"
            )
        for key, skin in (("skin_a", self.skin_a), ("skin_b", self.skin_b)):
            if skin.chamber not in ("", "A", "B"):
                raise ValueError(
                    f"{key}.chamber is {skin.chamber!r}: the segment skins take A or B "
                    "(their own segment's chamber)"
                )
        for i, skin in enumerate(self.extra_skins):
            if skin.over_chamber not in self.compartments:
                raise ValueError(
                    f"extra_skins[{i}].chamber is {skin.chamber!r}, but the twin's compartments "
                    f"are {', '.join(self.compartments)}"
                )
        unknown = [c for c in self.skin_board.channels if c not in names]
        if unknown:
            raise ValueError(
                f"skin_board.channels name {', '.join(unknown)}, but the twin's skins are "
                f"{', '.join(names)} (add extra_skins for more)"
            )
        retardation = self.segment.damping_nms_per_rad / self.segment.stiffness_nm_per_rad
        if self.plant.kind == "rod" and self.plant.step_s >= 2 * retardation:
            raise ValueError(
                f"plant.step_s {self.plant.step_s:g} s must be below 2 × segment D/K = "
                f"{2 * retardation:g} s (the rod's implicit damping is unstable beyond)"
            )

    @property
    def compartments(self) -> tuple[str, ...]:
        """A, B for one segment; A1, B1, A2, B2, … for n."""
        return compartment_names(self.segments)

    @property
    def skins(self) -> dict[str, SkinConfig]:
        """Every skin by name: each segment's A and B (``skin_a``, ``skin_b``), then the
        extra ones."""
        names = skin_names(len(self.extra_skins), self.segments)
        configs = (self.skin_a, self.skin_b) * self.segments + self.extra_skins
        return dict(zip(names, configs, strict=True))

    @property
    def skin_chambers(self) -> dict[str, tuple[int, int]]:
        """Every skin by name → (segment index from 0, side: 0 for A, 1 for B) of the
        compartment it sits over, whose bending and inflation strain it."""
        out = {}
        for name, skin in self.skins.items():
            own = name in self.compartments  # a segment's own: its segment, its side
            k = self.compartments.index(name if own else skin.over_chamber)
            out[name] = (k // 2, "AB".index(skin.over_chamber) if own else k % 2)
        return out
