r"""Reference trajectories :math:`q_d(t)` with :math:`\dot q_d` and :math:`\ddot q_d` (rad, s).

Three kinds, chosen by :func:`parse_trajectory`:

- the paper's four **presets** (sources §1), with analytic derivatives:

  ==========  =========================================
  uni-low     :math:`\pi/8 - (\pi/9)\cos(\pi t/12)`
  uni-high    :math:`\pi/8 - (\pi/9)\cos(\pi t/3)`
  bi-low      :math:`(\pi/6)\sin(\pi t/6)`
  bi-high     :math:`(\pi/6)\sin(\pi t/4)`
  ==========  =========================================

- a **CSV file** with a header, a ``t_s`` column and one of ``q_deg`` / ``q_rad``, interpolated
  by scipy's natural cubic spline (continuous :math:`\ddot q_d`; :math:`\ddot q_d = 0` at the
  ends), which also gives the derivatives;

- an **expression** of ``t`` in radians, e.g. ``0.3*sin(pi*t/5) + 10*deg``. The grammar is
  numbers, ``t``, ``pi``, ``deg`` (= π/180), ``+ - * / **``, unary ``-``/``+``, parentheses and
  the functions ``sin cos tan exp sqrt abs`` of one argument. It is parsed with :mod:`ast` and
  checked against that allow-list; nothing is ever evaluated by Python — the tree is turned into
  numpy operations on an array of times. The expression is sampled every
  :data:`GRID_STEP_S` over the times asked for and takes the CSV's path: a cubic spline
  (not-a-knot ends, since the expression is known there) gives :math:`\dot q_d` and
  :math:`\ddot q_d`. For ``pi/6*sin(pi*t/4)`` tabulated at 85 Hz over 30 s the largest errors
  are 3e-15 rad in :math:`q_d`, 1.2e-11 rad/s in :math:`\dot q_d` and 1.8e-8 rad/s² in
  :math:`\ddot q_d` (``tests/test_control_trajectory.py`` measures them).

n segments (:class:`Segments`, ``parse_trajectory(spec, segments=n)``): a preset runs on every
segment, segment i delayed by i quarter periods; the shape preset ``s-bend`` bends the
segments alternately (segment i: :math:`(-1)^i(\pi/9)(1 - \cos(\pi t/6))`, an S for n = 2);
expressions are one per segment separated by ``;``; a CSV has one column per segment,
``q1_deg`` … ``qn_deg`` (or ``_rad``).

Every kind evaluates on arrays of times (:meth:`Trajectory.sample`): the runner tabulates the
reference at its tick times before it starts. A non-finite value (a CSV cell, an expression
outside its domain) is refused with the row or the time where it occurs.
"""

from __future__ import annotations

import ast
import csv
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from skinlearn.config import ConfigError
from skinlearn.control.adaptive import Reference

Array = np.ndarray


class TrajectoryError(ConfigError):
    """A trajectory spec, expression or CSV file is unusable; the message says where."""


class Trajectory(ABC):
    """A reference :math:`q_d(t)`; ``default_duration_s`` is how long a run lasts by default."""

    name: str
    default_duration_s: float | None

    @abstractmethod
    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        """(q_d, q̇_d, q̈_d) at the times ``t_s`` (rad, rad/s, rad/s²)."""

    def at(self, t_s: float) -> Reference:
        """The reference at one time, as one segment's."""
        return as_segments(self).at(t_s)


@dataclass(frozen=True, eq=False)
class Shifted(Trajectory):
    """``base`` delayed by ``delay_s``: :math:`q_d(t - \\Delta)`."""

    name: str
    base: Trajectory
    delay_s: float
    default_duration_s: float | None = None

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        return self.base.sample(np.asarray(t_s, dtype=float) - self.delay_s)


@dataclass(frozen=True, eq=False)
class Segments:
    """One reference per segment; :meth:`sample` gives (time × segment) arrays."""

    name: str
    parts: tuple[Trajectory, ...]
    default_duration_s: float | None = None

    @property
    def n(self) -> int:
        return len(self.parts)

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        """(q_d, q̇_d, q̈_d), each of shape (len(t_s), n)."""
        cols = [p.sample(np.asarray(t_s, dtype=float)) for p in self.parts]
        q, qd, qdd = (np.stack([c[i] for c in cols], axis=1) for i in range(3))
        return q, qd, qdd

    def at(self, t_s: float) -> Reference:
        q, qd, qdd = self.sample(np.array([t_s], dtype=float))
        return Reference(tuple(q[0].tolist()), tuple(qd[0].tolist()), tuple(qdd[0].tolist()))


def as_segments(traj: Trajectory | Segments) -> Segments:
    """A single trajectory as the reference of one segment."""
    if isinstance(traj, Segments):
        return traj
    return Segments(traj.name, (traj,), traj.default_duration_s)


def on_every_segment(traj: Trajectory, n: int) -> Segments:
    """``traj`` on each of ``n`` segments, segment i delayed by i quarter periods (a
    sinusoid's; other kinds are not shifted)."""
    quarter = 0.5 * math.pi / traj.omega if isinstance(traj, Sinusoid) else 0.0
    parts = tuple(
        traj if i == 0 or quarter == 0.0 else Shifted(f"{traj.name}+{i}/4", traj, i * quarter)
        for i in range(n)
    )
    return Segments(traj.name, parts, traj.default_duration_s)


def s_bend(n: int) -> Segments:
    """The shape preset: segments bent alternately, (−1)^i (π/9)(1 − cos(πt/6)), from straight
    to an S of ±40° (n = 2) and back every 12 s."""
    up = Sinusoid("s-bend", PI / 9, -PI / 9, 0.0, PI / 6, formula="(π/9)(1 − cos(πt/6))")
    down = Sinusoid("s-bend−", -PI / 9, PI / 9, 0.0, PI / 6, formula="−(π/9)(1 − cos(πt/6))")
    return Segments("s-bend", tuple(up if i % 2 == 0 else down for i in range(n)), 60.0)


# -- presets ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sinusoid(Trajectory):
    """:math:`q_d = c + a\\cos\\omega t + b\\sin\\omega t` with analytic derivatives."""

    name: str
    offset: float
    cos_amp: float
    sin_amp: float
    omega: float
    default_duration_s: float | None = 60.0
    formula: str = ""

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        w = self.omega
        c, s = np.cos(w * t_s), np.sin(w * t_s)
        osc = self.cos_amp * c + self.sin_amp * s
        return (
            self.offset + osc,
            w * (self.sin_amp * c - self.cos_amp * s),
            -w * w * osc,
        )


PI = math.pi
PRESETS: dict[str, Sinusoid] = {
    "uni-low": Sinusoid("uni-low", PI / 8, -PI / 9, 0.0, PI / 12, formula="π/8 − (π/9)·cos(πt/12)"),
    "uni-high": Sinusoid("uni-high", PI / 8, -PI / 9, 0.0, PI / 3, formula="π/8 − (π/9)·cos(πt/3)"),
    "bi-low": Sinusoid("bi-low", 0.0, 0.0, PI / 6, PI / 6, formula="(π/6)·sin(πt/6)"),
    "bi-high": Sinusoid("bi-high", 0.0, 0.0, PI / 6, PI / 4, formula="(π/6)·sin(πt/4)"),
}
"""The paper's trajectories (sources §1)."""

PAPER_RMSE_DEG: dict[str, tuple[float, float]] = {
    "uni-low": (4.35, 2.78),
    "uni-high": (4.09, 2.27),
    "bi-low": (5.05, 3.79),
    "bi-high": (5.10, 3.73),
}
"""The paper's (tracking RMSE, estimation RMSE) in degrees, against motion capture."""


# -- splines: CSV files, and sampled expressions -----------------------------------------------
@dataclass(frozen=True, eq=False)
class Spline(Trajectory):
    """A cubic spline through samples ``(t, q)`` (scipy's ``CubicSpline``), held at its ends."""

    name: str
    spline: CubicSpline
    default_duration_s: float | None = None

    @property
    def end_s(self) -> float:
        return float(self.spline.x[-1])

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        s = self.spline
        x = np.clip(np.asarray(t_s, dtype=float), s.x[0], s.x[-1])
        return s(x), s(x, 1), s(x, 2)


def load_csv(path: str | Path, segments: int = 1) -> Spline | Segments:
    """A natural cubic spline through a CSV file's ``t_s`` and ``q_deg`` or ``q_rad`` columns
    (``q1_deg`` … ``qn_deg`` or ``_rad`` for n segments: :class:`Segments`).

    Times must start at or before 0 and increase strictly; values must be finite numbers."""
    path = Path(path)
    stems = ["q"] if segments == 1 else [f"q{i + 1}" for i in range(segments)]
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            cols = [c.strip() for c in (reader.fieldnames or [])]
            found = [u for u in ("deg", "rad") if all(f"{q}_{u}" in cols for q in stems)]
            if "t_s" not in cols or len(found) != 1:  # none, or both: which one is meant?
                want = (
                    "'q_deg' or 'q_rad'"
                    if segments == 1
                    else f"'q1_deg' … 'q{segments}_deg' or the same in _rad"
                )
                raise TrajectoryError(
                    f"{path}: need a 't_s' column and exactly one of {want} "
                    f"(found: {', '.join(cols) or 'no header'})"
                )
            (unit,) = found
            units = [f"{q}_{unit}" for q in stems]
            reader.fieldnames = cols
            rows: list[tuple[float, ...]] = []
            for line, row in enumerate(reader, start=2):
                values = []
                for col in ("t_s", *units):
                    try:
                        values.append(float(row[col]))
                    except (TypeError, ValueError):
                        raise TrajectoryError(
                            f"{path}:{line}: {col} {row[col]!r} is not a number"
                        ) from None
                    if not math.isfinite(values[-1]):
                        raise TrajectoryError(f"{path}:{line}: {col} {row[col]!r} is not finite")
                if rows and values[0] <= rows[-1][0]:
                    raise TrajectoryError(f"{path}:{line}: t_s must increase strictly")
                rows.append(tuple(values))
    except FileNotFoundError as e:
        raise TrajectoryError(f"{path}: no such file") from e
    except (UnicodeDecodeError, csv.Error) as e:
        raise TrajectoryError(f"{path}: not a CSV text file ({e})") from e
    if len(rows) < 2:
        raise TrajectoryError(f"{path}: need at least two rows")
    t, *qs = np.asarray(rows).T
    if t[0] > 0:
        raise TrajectoryError(f"{path}: t_s must start at 0 (or before); it starts at {t[0]:g}")
    if unit == "deg":
        qs = [np.radians(q) for q in qs]
    splines = [
        Spline(
            f"{path}:{col}" if segments > 1 else str(path),
            CubicSpline(t, q, bc_type="natural"),
            default_duration_s=float(t[-1]),
        )
        for col, q in zip(units, qs, strict=True)
    ]
    return splines[0] if segments == 1 else Segments(str(path), tuple(splines), float(t[-1]))


# -- expressions ---------------------------------------------------------------------------------
FUNCTIONS: dict[str, Callable[[Array], Array]] = {
    name: getattr(np, name) for name in ("sin", "cos", "tan", "exp", "sqrt", "abs")
}
"""The functions an expression may call."""
NAMES = {"pi": math.pi, "deg": math.pi / 180}
"""The constants an expression may use besides ``t`` (time in s); ``deg`` converts to rad."""
_OPERATORS: dict[type[ast.AST], Callable[..., Array]] = {
    ast.Add: np.add,
    ast.Sub: np.subtract,
    ast.Mult: np.multiply,
    ast.Div: np.divide,
    ast.Pow: np.power,
    ast.USub: np.negative,
    ast.UAdd: np.positive,
}
_WHAT = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscripts",
    ast.Compare: "comparisons",
    ast.BoolOp: "and/or",
    ast.IfExp: "if-else",
    ast.NamedExpr: "assignment",
    ast.Lambda: "lambda",
}
MAX_EXPRESSION_CHARS = 500
MAX_EXPONENT = 100.0
"""A constant exponent larger than this in magnitude is refused (no reference needs one)."""
GRID_STEP_S = 1e-3
"""An expression is sampled this often (or coarser, to stay within ``MAX_GRID`` samples)."""
MAX_GRID = 200_001

Value = float | Callable[[Array], Array]
"""A compiled sub-expression: a constant, or a function of the array of times."""


def _finite(where: str, value: float) -> float:
    if not math.isfinite(value):
        raise TrajectoryError(f"{where}: a constant part is not a finite number")
    return value


def _apply(where: str, op: Callable[..., Array], *args: Value) -> Value:
    """``op`` of the arguments; folded to a constant when every argument is one."""
    if all(isinstance(a, float) for a in args):
        with np.errstate(all="ignore"):
            return _finite(where, float(op(*args)))
    return lambda t: op(*(a if isinstance(a, float) else a(t) for a in args))


def compile_expression(text: str) -> Callable[[Array], Array]:
    """Parse the restricted grammar (module docstring) into a function of an array of times."""
    where = f"expression {text!r}"
    if len(text) > MAX_EXPRESSION_CHARS:
        raise TrajectoryError(f"expression: longer than {MAX_EXPRESSION_CHARS} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as e:
        raise TrajectoryError(f"{where}: syntax error at column {e.offset} ({e.msg})") from e
    except (RecursionError, MemoryError, ValueError) as e:
        raise TrajectoryError(f"{where}: cannot be parsed ({type(e).__name__})") from e

    def build(node: ast.AST, depth: int = 0) -> Value:
        if depth > 100:
            raise TrajectoryError(f"{where}: nested too deeply")
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise TrajectoryError(f"{where}: only numbers are allowed, not {v!r}")
            return _finite(where, float(v))
        if isinstance(node, ast.Name):
            if node.id == "t":
                return lambda t: t
            if node.id in NAMES:
                return NAMES[node.id]
            raise TrajectoryError(
                f"{where}: unknown name {node.id!r} (allowed: t, {', '.join(NAMES)})"
            )
        if isinstance(node, ast.UnaryOp | ast.BinOp):
            op = _OPERATORS.get(type(node.op))
            if op is None:
                raise TrajectoryError(
                    f"{where}: operator {type(node.op).__name__} not allowed (use + - * / **)"
                )
            if isinstance(node, ast.UnaryOp):
                return _apply(where, op, build(node.operand, depth + 1))
            a, b = build(node.left, depth + 1), build(node.right, depth + 1)
            if op is np.power and isinstance(b, float) and abs(b) > MAX_EXPONENT:
                raise TrajectoryError(
                    f"{where}: exponent {b:g} too large (at most {MAX_EXPONENT:g} in magnitude)"
                )
            return _apply(where, op, a, b)
        if isinstance(node, ast.Call):
            fn = node.func
            if not isinstance(fn, ast.Name) or fn.id not in FUNCTIONS:
                shown = fn.id if isinstance(fn, ast.Name) else ast.unparse(fn)
                raise TrajectoryError(
                    f"{where}: call of {shown!r} not allowed (functions: {', '.join(FUNCTIONS)})"
                )
            if len(node.args) != 1 or node.keywords:
                raise TrajectoryError(f"{where}: {fn.id}() takes exactly one argument")
            return _apply(where, FUNCTIONS[fn.id], build(node.args[0], depth + 1))
        what = _WHAT.get(type(node), type(node).__name__)
        raise TrajectoryError(f"{where}: {what} not allowed")

    f = build(tree.body)
    if isinstance(f, float):
        value = f
        return lambda t: np.full_like(t, value)
    return f


@dataclass(frozen=True, eq=False)
class Expression(Trajectory):
    """:math:`q_d(t)` given as an expression; sampled finely and splined (module docstring)."""

    name: str
    f: Callable[[Array], Array]
    default_duration_s: float | None = None

    @classmethod
    def parse(cls, text: str) -> Expression:
        return cls(name=text, f=compile_expression(text))

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        t = np.asarray(t_s, dtype=float)
        lo = float(t.min())
        span = max(float(t.max()) - lo, 8 * GRID_STEP_S)
        step = max(GRID_STEP_S, span / (MAX_GRID - 1))
        grid = lo + step * np.arange(math.ceil(span / step) + 1)
        with np.errstate(all="ignore"):
            q = self.f(grid)
        bad = ~np.isfinite(q)
        if bad.any():
            raise TrajectoryError(
                f"expression {self.name!r}: q_d is not finite at t = {grid[bad.argmax()]:g} s"
            )
        return Spline(self.name, CubicSpline(grid, q)).sample(t)


SHAPES = ("s-bend",)
"""Shape presets: one reference per segment, not a preset repeated."""


def parse_trajectory(spec: str, segments: int = 1) -> Trajectory | Segments:
    """A preset name, a ``.csv`` file, or an expression of ``t`` (see the module docstring);
    with ``segments`` > 1 a :class:`Segments` (a preset on every segment, phase-shifted; a
    shape; a CSV column or an expression per segment)."""
    spec = spec.strip()
    if spec == "s-bend":
        return s_bend(segments)
    if spec in PRESETS:
        return PRESETS[spec] if segments == 1 else on_every_segment(PRESETS[spec], segments)
    if spec.lower().endswith(".csv"):
        return load_csv(spec, segments)
    if segments == 1:
        if not spec:
            raise TrajectoryError(f"empty trajectory (presets: {', '.join(PRESETS)})")
        return Expression.parse(spec)
    parts = [p.strip() for p in spec.split(";")]
    if len(parts) != segments or not all(parts):
        raise TrajectoryError(
            f"{spec!r}: need {segments} expressions separated by ';' (one per segment), or a "
            f"preset ({', '.join((*PRESETS, *SHAPES))}) or a CSV file"
        )
    return Segments(spec, tuple(Expression.parse(p) for p in parts))


def tabulate(
    traj: Trajectory | Segments, rate_hz: float, duration_s: float, limit_rad: float
) -> tuple[Array, Array, Array, Array]:
    """The reference at the tick times ``k / rate_hz`` for ``k`` in ``[0, duration·rate)``:
    ``t`` and (time × segment) arrays of q_d, q̇_d, q̈_d.

    Raises :class:`TrajectoryError` where a CSV is too short or the reference leaves
    ``±limit_rad``."""
    segs = as_segments(traj)
    n = max(1, round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    for part in segs.parts:
        if isinstance(part, Spline) and duration_s > part.end_s + 1e-9:
            raise TrajectoryError(
                f"{part.name}: covers {part.end_s:g} s, shorter than the requested {duration_s:g} s"
            )
    q, qd, qdd = segs.sample(t)
    over = np.abs(q) > limit_rad
    if over.any():
        k, i = np.unravel_index(int(over.argmax()), q.shape)
        where = f" (segment {i + 1})" if segs.n > 1 else ""
        raise TrajectoryError(
            f"trajectory {traj.name!r}: asks for {math.degrees(q[k, i]):.1f}°{where} at "
            f"t = {t[k]:g} s, beyond the curvature limit ±{math.degrees(limit_rad):.1f}°"
        )
    return t, q, qd, qdd
