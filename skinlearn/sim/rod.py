r"""A planar slender elastic rod on MuJoCo: the twin's plant that is not constant-curvature.

Discretisation (a rigid-finite-element chain). A segment of length :math:`L` is cut into
:math:`N` elements of length :math:`\Delta s = L/N`; element :math:`j` keeps its bending in one
hinge at its midpoint :math:`s_j = (j - \tfrac12)\Delta s` (axis: the bending-plane normal
:math:`z`), and the rigid links between hinges carry the element masses. The hinge angle is the
element's curvature times its length, :math:`\theta_j = \kappa(s_j)\,\Delta s`, so

.. math::

    k_j = \frac{EI}{\Delta s}\ \mathrm{[Nm/rad]}, \qquad
    c_j = \tau_d\,k_j\ \mathrm{[Nms/rad]}, \qquad
    \tau_j = w_j\,\tau\ \mathrm{[Nm]}

(Kelvin–Voigt material damping with retardation time :math:`\tau_d`; the chamber's active
bending moment :math:`\tau` from :mod:`skinlearn.sim.pneumatics`, weighted by the chamber's
width profile :math:`w` normalised to :math:`\sum_j w_j \Delta s = L`). Midpoint hinges make
the chain's static deflections a midpoint-rule integral of the Euler–Bernoulli ones (error
:math:`O(N^{-2})`, e.g. 0.1 % in the self-weight tip deflection at :math:`N = 20`) and a uniform
end moment exact: :math:`\theta_j = M\Delta s/EI`, tip angle :math:`ML/EI`.

The degree of curvature is the tip's angle relative to the base, :math:`q = \sum_j \theta_j`
(what the lab's motion capture measures); on a uniform rod with a uniform profile the steady
state :math:`q = \tau L / EI` equals the PCC segment's :math:`\tau/K` with :math:`EI = K L`.

Forces on the chain, besides the hinges: gravity in the base frame (its in-plane part bends
the rod; the normal part presses it on the table), Coulomb friction :math:`F` on each
segment's :math:`\dot q` (the ball transfers under the tip; a set-valued force through a motor
on the fixed tendon :math:`q = \sum_j \theta_j`, see :meth:`Rod._friction_step`), an optional
round obstacle normal to the plane (MuJoCo
contact with Coulomb friction :math:`\mu`) and an optional constant tip force. Several segments
chain into one rod, each with its own stiffness, damping, chamber and profile.

Integration: MuJoCo's ``implicitfast`` integrator (damping implicit, stiffness explicit) at the
plant's step. With :math:`c_j = \tau_d k_j` every mode is overdamped and the step is stable for
:math:`\Delta t < 2\tau_d`; the slow time constant :math:`\tau_d` comes out :math:`\Delta t/2`
long, as for the PCC segment. Tests of conservative behaviour use ``RK4`` and a short step.

Units: m, kg, s, rad, N, Nm. The module needs the optional ``rod`` extra
(``pip install 'skinlearn[rod]'``: ``mujoco-core``, the engine without viewer or OpenGL).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from skinlearn.config import ConfigError, Range
from skinlearn.kinematics import quat_conj, rotate
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.twin import Twin

try:
    import mujoco
except ImportError:  # pragma: no cover - exercised only without the extra
    mujoco = None

# Contact groups: rod geoms touch obstacles, never each other.
_ROD_TYPE, _OBSTACLE_TYPE = 1, 2
_TIP_MASS_KG = 1e-6  # the massless frame the tip load acts on


def require_mujoco() -> None:
    """Raise a one-line error when the ``rod`` extra is missing."""
    if mujoco is None:
        raise ConfigError(
            "[plant] kind = \"rod\" needs MuJoCo: pip install 'skinlearn[rod]' (mujoco-core)"
        )


@dataclass(frozen=True)
class RodSegment:
    """One segment of the rod.

    Attributes:
        length_m: :math:`L`.
        mass_kg: its mass, spread uniformly (:math:`\\rho A = m/L`).
        bending_stiffness_nm2: :math:`EI` (N·m²).
        retardation_s: :math:`\\tau_d` of the Kelvin–Voigt damping (s); 0: undamped.
        elements: :math:`N` hinges.
        chamber_profile: chamber width at evenly spaced points from base to tip (linear in
            between); the chamber's moment at :math:`s` is proportional to it. One value:
            uniform.
        friction_nm: Coulomb friction :math:`F` on the segment's bending rate (Nm).
    """

    length_m: float
    mass_kg: float
    bending_stiffness_nm2: float
    retardation_s: float
    elements: int = 20
    chamber_profile: tuple[float, ...] = (1.0,)
    friction_nm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("length_m", "mass_kg", "bending_stiffness_nm2"):
            Range(0.0, math.inf, open_lo=True).check(name, getattr(self, name))
        for name in ("retardation_s", "friction_nm"):
            Range(0.0, math.inf).check(name, getattr(self, name))
        if self.elements < 2:
            raise ValueError(f"elements must be >= 2, got {self.elements}")
        p = self.chamber_profile
        if not p or not all(math.isfinite(w) and w >= 0 for w in p) or sum(p) <= 0:
            raise ValueError(f"chamber_profile needs finite widths >= 0, not all 0; got {p!r}")

    def weights(self) -> np.ndarray:
        """:math:`w_j` at the hinges, normalised to :math:`\\sum_j w_j \\Delta s = L`."""
        n = self.elements
        u = (np.arange(n) + 0.5) / n
        p = np.asarray(self.chamber_profile, dtype=float)
        w = np.full(n, p[0]) if p.size == 1 else np.interp(u, np.linspace(0, 1, p.size), p)
        if w.sum() <= 0:
            raise ValueError(f"chamber_profile {self.chamber_profile!r} is zero at every hinge")
        return w * (n / w.sum())


@dataclass(frozen=True)
class Obstacle:
    """A round post normal to the bending plane at ``(x, y)`` in the base frame (m), radius
    ``radius_m``, Coulomb friction ``friction`` (μ) against the rod."""

    x_m: float
    y_m: float
    radius_m: float
    friction: float


def _fmt(v: float) -> str:
    return repr(float(v))


class Rod:
    """The MuJoCo model and state of a chain of :class:`RodSegment`.

    Args:
        segments: base to tip.
        step_s: MuJoCo's time step (s).
        gravity_m_s2: gravity in the base frame (x along the base tangent, y toward positive
            bending, z the plane normal); the z part only loads the table.
        thickness_m: the rod's contact thickness (for the obstacle).
        obstacle: optional post the rod can touch.
        tip_load_n: constant force on the tip in the base frame (x, y).
        skins: footprints ``(start_m, end_m)`` in arc length from the base; :meth:`skin_curvatures`
            returns the mean curvature under each.
        integrator: ``"implicitfast"`` (default, stiff-stable) or ``"RK4"`` (for energy tests).
    """

    def __init__(
        self,
        segments: Sequence[RodSegment],
        step_s: float,
        gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
        thickness_m: float = 0.02,
        obstacle: Obstacle | None = None,
        tip_load_n: tuple[float, float] = (0.0, 0.0),
        skins: Sequence[tuple[float, float]] = (),
        integrator: str = "implicitfast",
    ) -> None:
        require_mujoco()
        if not segments:
            raise ValueError("a rod needs at least one segment")
        self.segments = tuple(segments)
        if integrator != "RK4":
            for k, seg in enumerate(self.segments):
                if 0 < seg.retardation_s <= 0.5 * step_s:
                    raise ValueError(
                        f"segment {k}: step_s {step_s:g} s must be below twice its damping's "
                        f"retardation time {seg.retardation_s:g} s (implicit damping, explicit "
                        "stiffness: unstable beyond)"
                    )
        self.length_m = sum(s.length_m for s in segments)
        self._starts = np.cumsum([0.0] + [s.length_m for s in segments])  # segment k's base
        # Hinge positions, element lengths and segment index, per hinge.
        s_j, ds_j, seg_j = [], [], []
        for k, seg in enumerate(segments):
            ds = seg.length_m / seg.elements
            s_j += [self._starts[k] + (j + 0.5) * ds for j in range(seg.elements)]
            ds_j += [ds] * seg.elements
            seg_j += [k] * seg.elements
        self.hinge_s = np.array(s_j)
        self.element_s = np.array(ds_j)
        self._segment_of = np.array(seg_j)
        ends = np.cumsum([0] + [seg.elements for seg in segments]).tolist()
        self._bounds = list(itertools.pairwise(ends))  # each segment's hinges [a, b)
        self.skin_spans = tuple((float(a), float(b)) for a, b in skins)
        for a, b in self.skin_spans:
            if not 0 <= a < b <= self.length_m + 1e-12:
                raise ValueError(f"skin footprint ({a}, {b}) m must lie within the rod's length")
        xml = self._xml(step_s, gravity_m_s2, thickness_m, obstacle, tip_load_n, integrator)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._tip_site = self.model.site("tip").id
        # Rings 1 … n: the sites between segments, then the tip.
        ring_sites = [self.model.site(f"ring{k}").id for k in range(1, len(segments))]
        ring_sites.append(self._tip_site)
        if ring_sites != list(range(len(segments))):  # the only sites, in tree order
            raise AssertionError(f"ring sites {ring_sites} are not 0 … n − 1")
        self._n_seg = len(segments)
        self._friction_base = np.array([seg.friction_nm for seg in self.segments])
        self.set_friction_scale(1.0)
        self._stiffness = [s.bending_stiffness_nm2 / s.length_m for s in self.segments]
        self._hinge_bodies = [self.model.body(f"e{j}").id for j in range(len(self.hinge_s))]
        self._tip_force = np.zeros(2)
        # What the sensors read, linear in the hinge angles: q_k per segment, then the mean
        # curvature under each skin (element j holds θ_j over [s_j − Δs/2, s_j + Δs/2]).
        lo, hi = self.hinge_s - 0.5 * self.element_s, self.hinge_s + 0.5 * self.element_s
        rows = [(self._segment_of == k).astype(float) for k in range(self._n_seg)]
        for a, b in self.skin_spans:
            overlap = np.clip(np.minimum(hi, b) - np.maximum(lo, a), 0.0, None)
            rows.append(overlap / (self.element_s * (b - a)))
        self.sense_matrix = np.array(rows).reshape(len(rows), len(self.hinge_s))
        if obstacle is None:  # nothing to touch: no collision pass, no constraint solver
            self.model.opt.disableflags |= (
                mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
            )
        # Views into MjData, kept: each attribute access builds a new array.
        d = self.data
        self._ten, self._ctrl, self._bias = d.ten_length, d.ctrl, d.qfrc_bias
        self._contact = d.qfrc_constraint if obstacle is not None else None
        self.tip_xpos = d.site_xpos[self._tip_site]
        self._ring_xy = d.site_xpos[: self._n_seg, :2]  # rings 1 … n (a view)
        self.set_tip_force(*tip_load_n)
        mujoco.mj_forward(self.model, self.data)

    # -- the model ------------------------------------------------------------------------
    def _density(self, s: float) -> float:
        k = min(int(np.searchsorted(self._starts, s, side="right")) - 1, len(self.segments) - 1)
        seg = self.segments[k]
        return seg.mass_kg / seg.length_m

    def _link_inertia(self, a: float, b: float) -> tuple[float, float, float]:
        """Mass, centre (from ``a``) and z inertia about the centre of the rod piece [a, b]."""
        cuts = sorted({a, b, *(x for x in self._starts if a < x < b)})
        pieces = []
        for lo, hi in itertools.pairwise(cuts):
            rho = self._density(0.5 * (lo + hi))
            pieces.append((rho * (hi - lo), 0.5 * (lo + hi) - a, (hi - lo)))
        m = sum(p[0] for p in pieces)
        c = sum(p[0] * p[1] for p in pieces) / m
        izz = sum(p[0] * (p[2] ** 2 / 12 + (p[1] - c) ** 2) for p in pieces)
        return m, c, izz

    def _xml(
        self,
        step_s: float,
        gravity: tuple[float, float, float],
        thickness_m: float,
        obstacle: Obstacle | None,
        tip_load: tuple[float, float],
        integrator: str,
    ) -> str:
        if not (math.isfinite(step_s) and step_s > 0):
            raise ValueError(f"step_s must be a finite number > 0, got {step_s!r}")
        for v in (*gravity, *tip_load, thickness_m):
            if not math.isfinite(v):
                raise ValueError("gravity, tip load and thickness must be finite")
        r = 0.5 * thickness_m
        g = " ".join(_fmt(v) for v in gravity)
        lines = [
            '<mujoco model="skinlearn rod">',
            f'  <option timestep="{_fmt(step_s)}" gravity="{g}" integrator="{integrator}"/>',
            "  <worldbody>",
        ]
        if obstacle is not None:
            lines.append(
                f'    <geom name="obstacle" type="capsule" size="{_fmt(obstacle.radius_m)} 0.1"'
                f' pos="{_fmt(obstacle.x_m)} {_fmt(obstacle.y_m)} 0"'
                f' friction="{_fmt(obstacle.friction)} 0 0" condim="3"'
                f' contype="{_OBSTACLE_TYPE}" conaffinity="{_ROD_TYPE}"/>'
            )
        s, ends = self.hinge_s, [*self.hinge_s[1:], self.length_m]
        prev = 0.0
        indent = "    "
        for j, (sj, end) in enumerate(zip(s, ends, strict=True)):
            seg = self.segments[self._segment_of[j]]
            k = seg.bending_stiffness_nm2 / self.element_s[j]
            m, c, izz = self._link_inertia(sj, end)
            lines += [
                f'{indent}<body name="e{j}" pos="{_fmt(sj - prev)} 0 0">',
                f'{indent}  <joint name="h{j}" type="hinge" axis="0 0 1"'
                f' stiffness="{_fmt(k)}" damping="{_fmt(seg.retardation_s * k)}"/>',
                f'{indent}  <inertial pos="{_fmt(c)} 0 0" mass="{_fmt(m)}"'
                f' diaginertia="{_fmt(izz)} {_fmt(izz)} {_fmt(izz)}"/>',
                f'{indent}  <geom type="capsule" fromto="0 0 0 {_fmt(end - sj)} 0 0"'
                f' size="{_fmt(r)}" mass="0" contype="{_ROD_TYPE}"'
                f' conaffinity="{_OBSTACLE_TYPE}" condim="3"/>',
            ]
            k_seg = self._segment_of[j]
            if j + 1 < len(s) and self._segment_of[j + 1] != k_seg:
                # the ring between segments k and k + 1, on this element's link
                ring = self._starts[k_seg + 1] - sj
                lines.append(f'{indent}  <site name="ring{k_seg + 1}" pos="{_fmt(ring)} 0 0"/>')
            prev = sj
            indent += "  "
        lines += [
            f'{indent}<body name="tip" pos="{_fmt(self.length_m - prev)} 0 0">',
            f'{indent}  <inertial pos="0 0 0" mass="{_TIP_MASS_KG}"'
            f' diaginertia="{_TIP_MASS_KG * 1e-6} {_TIP_MASS_KG * 1e-6} {_TIP_MASS_KG * 1e-6}"/>',
            f'{indent}  <site name="tip"/>',
            f"{indent}</body>",
        ]
        for _ in s:
            indent = indent[:-2]
            lines.append(f"{indent}</body>")
        lines += ["  </worldbody>", "  <tendon>"]
        # Tendons: per segment its bend q_k (the friction's gear) and chamber (the chamber's).
        for k, seg in enumerate(self.segments):
            idx = np.flatnonzero(self._segment_of == k)
            lines.append(f'    <fixed name="bend{k}">')
            lines += [f'      <joint joint="h{j}" coef="1"/>' for j in idx]
            lines.append("    </fixed>")
            lines.append(f'    <fixed name="chamber{k}">')
            lines += [
                f'      <joint joint="h{j}" coef="{_fmt(w)}"/>'
                for j, w in zip(idx, seg.weights(), strict=True)
            ]
            lines.append("    </fixed>")
        lines += ["  </tendon>", "  <actuator>"]
        lines += [  # ctrl: the chamber moments 0 … n − 1, then the friction forces
            f'    <motor name="{motor}{k}" tendon="{tendon}{k}" gear="1"/>'
            for motor, tendon in (("chamber", "chamber"), ("friction", "bend"))
            for k in range(len(self.segments))
        ]
        lines += ["  </actuator>", "</mujoco>"]
        return "\n".join(lines)

    # -- inputs ---------------------------------------------------------------------------
    def set_moments(self, moments_nm: Sequence[float]) -> None:
        """The chamber moment :math:`\tau` of each segment (Nm, positive bends toward +y)."""
        self.data.ctrl[: self._n_seg] = moments_nm

    def set_tip_force(self, fx_n: float, fy_n: float) -> None:
        """A constant force on the tip, in the base frame (N)."""
        self.data.xfrc_applied[self.model.body("tip").id, :2] = (fx_n, fy_n)
        self._tip_force[:] = (fx_n, fy_n)

    def set_end_moment(self, moment_nm: float) -> None:
        """A constant moment about the plane normal on the tip (Nm)."""
        self.data.xfrc_applied[self.model.body("tip").id, 5] = moment_nm

    def set_friction_scale(self, scale: float) -> None:
        """Scale every segment's Coulomb friction (the table's share of the normal load)."""
        self._friction = self._friction_base * scale
        self._has_friction = bool(self._friction.any())

    # -- time -----------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` MuJoCo steps (with Coulomb friction: see :meth:`_friction_step`)."""
        if not self._has_friction:
            mujoco.mj_step(self.model, self.data, n)
            return
        for _ in range(n):
            self._friction_step()

    def _friction_step(self) -> None:
        r"""One step with Coulomb friction :math:`f_k \in [-F_k, F_k]` on each segment's
        :math:`\dot q_k`, resolved as a set-valued force in the overdamped limit.

        MuJoCo's own friction loss is a soft acceleration-level constraint; on this chain,
        whose velocities are set by damping (:math:`c/M \sim 10^7\ \mathrm{s^{-1}}`), it
        does not hold the rod (it only slows its creep). Here, in the overdamped limit
        (:math:`c_j\dot\theta_j = F_j + f_k`), the force that keeps :math:`q_k` still is minus
        the mean over the segment's hinges of the generalized forces :math:`F_j` other than
        damping and friction (:math:`c_j` is uniform within a segment):

        .. math:: f_k^* = K_k q_k - \tau_k + \overline{b_j} - \overline{F^{c}_j}
            - \overline{(\mathbf r_j \times \mathbf F_{tip})_z}

        with :math:`K_k = EI/L`, the chamber moment :math:`\tau_k` (its weights average to 1),
        the bias (gravity, Coriolis) :math:`b_j`, the contact forces :math:`F^c_j` of the last
        step and the tip load's moment about each hinge. :math:`f_k = f_k^*` if
        :math:`|f_k^*| \le F_k` (sticking: for a uniform rod exactly the PCC segment's dead
        band :math:`|\tau - Kq| \le F`), else :math:`F_k\,\mathrm{sgn}(f_k^*)`.
        """
        m, d = self.model, self.data
        mujoco.mj_step1(m, d)
        ten, ctrl, bias, contact = self._ten, self._ctrl, self._bias, self._contact
        n = self._n_seg
        fx, fy = self._tip_force
        for k, (a, b) in enumerate(self._bounds):
            f = self._stiffness[k] * ten[2 * k] - ctrl[k] + bias[a:b].sum() / (b - a)
            if contact is not None:
                f -= contact[a:b].sum() / (b - a)
            if fx or fy:
                tip_x, tip_y = self.tip_xpos[:2]
                hx, hy = d.xpos[self._hinge_bodies[a:b], :2].mean(axis=0)
                f -= (tip_x - hx) * fy - (tip_y - hy) * fx
            limit = self._friction[k]
            f = limit if f > limit else -limit if f < -limit else f
            ctrl[n + k] = f
        mujoco.mj_step2(m, d)

    # -- state ----------------------------------------------------------------------------
    @property
    def tip_angle(self) -> float:
        """:math:`q`: the tip's angle relative to the base (rad)."""
        return float(self.data.qpos.sum())

    def segment_angles(self) -> np.ndarray:
        """:math:`q_k` of each segment (rad): its tip's angle relative to its base."""
        return self.sense_matrix[: self._n_seg] @ self.data.qpos

    def curvature(self) -> np.ndarray:
        """:math:`\\kappa(s_j) = \theta_j/\\Delta s_j` at the hinges (1/m)."""
        return self.data.qpos / self.element_s

    def skin_curvatures(self) -> np.ndarray:
        """Mean curvature under each skin's footprint (1/m)."""
        return self.sense_matrix[self._n_seg :] @ self.data.qpos

    def tip_position(self) -> tuple[float, float]:
        """Tip position in the base frame (m)."""
        mujoco.mj_kinematics(self.model, self.data)  # MjData's poses are a step old
        p = self.data.site_xpos[self._tip_site]
        return float(p[0]), float(p[1])

    def ring_positions(self) -> np.ndarray:
        """Positions of rings 1 … n (each segment's end; the last is the tip) in the base
        frame, shape (n, 2) (m)."""
        mujoco.mj_kinematics(self.model, self.data)
        return self._ring_xy.copy()

    def shape(self) -> np.ndarray:
        """Centre-line points (base, hinges, tip) in the base frame, shape (N + 2, 2) (m)."""
        mujoco.mj_kinematics(self.model, self.data)
        hinges = self.data.xpos[self._hinge_bodies, :2]
        tip = self.data.site_xpos[self._tip_site, :2]
        return np.vstack([[0.0, 0.0], hinges, tip])

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy (J); potential = hinge springs + gravity."""
        mujoco.mj_energyPos(self.model, self.data)
        mujoco.mj_energyVel(self.model, self.data)
        return float(self.data.energy[1]), float(self.data.energy[0])

    def settle(self, seconds: float) -> None:
        """Run ``seconds`` of simulated time with the inputs held."""
        self.step(max(1, round(seconds / self.model.opt.timestep)))


class RodTwin(Twin):
    r"""The digital twin with the MuJoCo rod as its plant (``[plant] kind = "rod"``).

    Everything but the plant is the PCC twin's: pneumatics, skins, skin board, motion capture,
    noise streams and timing. With ``segments = n`` the rod is n segments in one chain, each a
    copy of ``[segment]`` with its own pneumatics (compartments A1, B1, A2, …) and two skins.
    Per physics step each segment's pneumatic torque becomes its chamber moment
    :math:`\tau_k` (distributed by the width profile). Skin A or B of segment k reads
    :math:`L\,\bar\kappa` under its footprint on that segment (:math:`\bar\kappa` the mean
    curvature, so a uniform bend reads :math:`q_k` as on the PCC segment; an extra skin reads
    its segment's :math:`q_k`), plus ``skin_coupling`` × the neighbouring segments' bends as on
    the PCC chain. The ring bodies sit where the rod's segment ends are, ring k turned by
    :math:`q_1 + … + q_k`. Samples between steps see all of these interpolated linearly.
    """

    def __init__(self, cfg: TwinConfig | None = None) -> None:
        super().__init__(cfg)
        cfg = self.cfg
        p, seg, n = cfg.plant, cfg.segment, cfg.segments
        length = seg.length_m
        gravity = rotate(quat_conj(self.mocap.mount), (0.0, -p.gravity_m_s2, 0.0))
        obstacle = Obstacle(*p.obstacle_position_m, p.obstacle_radius_m, p.obstacle_friction)
        # Skin footprints, in self.skins' order: a segment's A and B over that segment (arc
        # length from the rod's base); extra skins read their segment's q (no footprint).
        spans = {0: p.skin_a_span, 1: p.skin_b_span}
        footprints: list[tuple[float, float]] = []
        skin_rows: list[tuple[int, int | None]] = []  # (segment, footprint index or None)
        for name, (k, side) in self._chamber.items():
            if name in cfg.compartments:
                a, b = spans[side]
                skin_rows.append((k, len(footprints)))
                footprints.append(((k + a) * length, (k + b) * length))
            else:
                skin_rows.append((k, None))
        segment = RodSegment(
            length_m=length,
            mass_kg=seg.mass_kg,
            bending_stiffness_nm2=seg.stiffness_nm_per_rad * length,
            retardation_s=seg.damping_nms_per_rad / seg.stiffness_nm_per_rad,
            elements=p.elements,
            chamber_profile=p.chamber_profile,
            friction_nm=seg.friction_nm,
        )
        self.rod = Rod(
            [segment] * n,
            self.dt_s,
            gravity_m_s2=gravity,
            thickness_m=p.thickness_m,
            obstacle=obstacle if p.obstacle else None,
            tip_load_n=p.tip_load_n,
            skins=footprints,
        )
        # The ball transfers carry the weight's share normal to the plane.
        self.rod.set_friction_scale(abs(gravity[2]) / p.gravity_m_s2 if p.gravity_m_s2 else 1.0)
        # One matrix from the hinge angles to what the sensors read: q_1 … q_n, then the
        # bend under each skin (own footprint or q_k, plus the coupling to its neighbours).
        rows = self.rod.sense_matrix
        q_rows = rows[:n]
        sense = [q_rows]
        for k, f in skin_rows:
            own = q_rows[k] if f is None else length * rows[n + f]
            near = sum((q_rows[j] for j in (k - 1, k + 1) if 0 <= j < n), np.zeros_like(own))
            sense.append((own + cfg.skin_coupling * near)[None, :])
        self._sense = np.vstack(sense)
        self._n_skins = len(skin_rows)
        self._n_sense = n + self._n_skins
        self._n_read = self._n_sense + 2 * n
        self._sensed = self._read()

    def _read(self) -> np.ndarray:
        """(q_1 … q_n, bend under each skin, ring 1 … n x, y) now (rad, m)."""
        rod = self.rod
        out = np.empty(self._n_read)
        out[: self._n_sense] = self._sense @ rod.data.qpos
        mujoco.mj_kinematics(rod.model, rod.data)  # the step left the poses a step old
        out[self._n_sense :] = rod._ring_xy.ravel()
        return out

    def advance(self, until_ns: int) -> None:
        super().advance(until_ns)
        self.q_seg = self._sensed[: self.n].tolist()
        self.qd_seg = (self.rod.sense_matrix[: self.n] @ self.rod.data.qvel).tolist()

    def _plant_step(self, torque: list[float]) -> np.ndarray:
        self.rod.data.ctrl[: self.n] = torque
        self.rod.step()
        return self._read()

    def _skin_bends(self, before: np.ndarray, after: np.ndarray, w: int) -> list[float]:
        skins = slice(self.n, self.n + self._n_skins)
        return (before[skins] + (after[skins] - before[skins]) * (w / self.dt_ns)).tolist()

    def _mocap_pose(self, before: np.ndarray, after: np.ndarray, w: int) -> tuple[Any, ...]:
        now = before + (after - before) * (w / self.dt_ns)
        xy = now[self._n_sense :].tolist()
        return now[: self.n].tolist(), list(zip(xy[::2], xy[1::2], strict=True))
