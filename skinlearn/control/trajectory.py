r"""Reference trajectories :math:`q_d(t)` with :math:`\dot q_d` and :math:`\ddot q_d` (rad, s).

Three kinds, chosen by :func:`parse_trajectory`:

- the paper's four **presets** (sources §1), with analytic derivatives:

  ==========  =========================================
  uni-low     :math:`\pi/8 - (\pi/9)\cos(\pi t/12)`
  uni-high    :math:`\pi/8 - (\pi/9)\cos(\pi t/3)`
  bi-low      :math:`(\pi/6)\sin(\pi t/6)`
  bi-high     :math:`(\pi/6)\sin(\pi t/4)`
  ==========  =========================================

- an **expression** of ``t`` in radians, e.g. ``0.3*sin(pi*t/5) + 10*deg``. The grammar is
  numbers, ``t``, ``pi``, ``deg`` (= π/180), ``+ - * / **``, unary ``-``/``+``, parentheses and
  the functions ``sin cos tan exp sqrt abs`` of one argument. It is parsed with :mod:`ast`
  into a small expression tree — nothing is ever evaluated by Python — and differentiated
  symbolically, so :math:`\dot q_d` and :math:`\ddot q_d` are exact;

- a **CSV file** with a header, a ``t_s`` column and one of ``q_deg`` / ``q_rad``, interpolated
  by a natural cubic spline (continuous :math:`\ddot q_d`; zero curvature at the ends).

Every kind evaluates on arrays of times (:meth:`Trajectory.sample`): the runner tabulates the
reference at its tick times before it starts, and refuses a reference that is not finite.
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
        q, qd, qdd = self.sample(np.array([t_s], dtype=float))
        return Reference(float(q[0]), float(qd[0]), float(qdd[0]))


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


# -- expressions ---------------------------------------------------------------------------------
class Expr:
    """A node of an expression tree in ``t``."""

    def eval(self, t: Array) -> Array:
        raise NotImplementedError

    def diff(self) -> Expr:
        raise NotImplementedError


@dataclass(frozen=True)
class Const(Expr):
    value: float

    def eval(self, t: Array) -> Array:
        return np.full_like(t, self.value)

    def diff(self) -> Expr:
        return ZERO

    def __str__(self) -> str:
        return repr(self.value)


@dataclass(frozen=True)
class Time(Expr):
    def eval(self, t: Array) -> Array:
        return t

    def diff(self) -> Expr:
        return ONE

    def __str__(self) -> str:
        return "t"


ZERO, ONE, TWO = Const(0.0), Const(1.0), Const(2.0)


def _fold(op: Callable[..., float], *args: float) -> Const:
    try:
        value = op(*args)
    except (OverflowError, ZeroDivisionError, ValueError) as e:
        raise TrajectoryError(f"expression: a constant part cannot be evaluated ({e})") from e
    if isinstance(value, complex) or not math.isfinite(value):
        raise TrajectoryError("expression: a constant part is not a finite real number")
    return Const(float(value))


def add(a: Expr, b: Expr) -> Expr:
    if isinstance(a, Const) and isinstance(b, Const):
        return _fold(lambda x, y: x + y, a.value, b.value)
    if a == ZERO:
        return b
    if b == ZERO:
        return a
    return Bin("+", a, b)


def sub(a: Expr, b: Expr) -> Expr:
    if isinstance(a, Const) and isinstance(b, Const):
        return _fold(lambda x, y: x - y, a.value, b.value)
    if b == ZERO:
        return a
    if a == ZERO:
        return neg(b)
    return Bin("-", a, b)


def mul(a: Expr, b: Expr) -> Expr:
    if isinstance(a, Const) and isinstance(b, Const):
        return _fold(lambda x, y: x * y, a.value, b.value)
    if a == ZERO or b == ZERO:
        return ZERO
    if a == ONE:
        return b
    if b == ONE:
        return a
    return Bin("*", a, b)


def div(a: Expr, b: Expr) -> Expr:
    if b == ZERO:
        raise TrajectoryError("expression: division by zero")
    if isinstance(a, Const) and isinstance(b, Const):
        return _fold(lambda x, y: x / y, a.value, b.value)
    if a == ZERO:
        return ZERO
    if b == ONE:
        return a
    return Bin("/", a, b)


def power(a: Expr, b: Expr) -> Expr:
    if isinstance(a, Const) and isinstance(b, Const):
        return _fold(lambda x, y: x**y, a.value, b.value)
    if b == ZERO:
        return ONE
    if b == ONE:
        return a
    return Bin("**", a, b)


def neg(a: Expr) -> Expr:
    if isinstance(a, Const):
        return Const(-a.value)
    if isinstance(a, Neg):
        return a.arg
    return Neg(a)


@dataclass(frozen=True)
class Neg(Expr):
    arg: Expr

    def eval(self, t: Array) -> Array:
        return -self.arg.eval(t)

    def diff(self) -> Expr:
        return neg(self.arg.diff())

    def __str__(self) -> str:
        return f"(-{self.arg})"


@dataclass(frozen=True)
class Bin(Expr):
    op: str
    a: Expr
    b: Expr

    def eval(self, t: Array) -> Array:
        x, y = self.a.eval(t), self.b.eval(t)
        if self.op == "+":
            return x + y
        if self.op == "-":
            return x - y
        if self.op == "*":
            return x * y
        if self.op == "/":
            return x / y
        return np.power(x, y)

    def diff(self) -> Expr:
        a, b, op = self.a, self.b, self.op
        da, db = a.diff(), b.diff()
        if op == "+":
            return add(da, db)
        if op == "-":
            return sub(da, db)
        if op == "*":
            return add(mul(da, b), mul(a, db))
        if op == "/":
            return div(sub(mul(da, b), mul(a, db)), power(b, TWO))
        # a ** b
        if isinstance(b, Const):
            return mul(mul(b, power(a, Const(b.value - 1.0))), da)
        if isinstance(a, Const):
            if a.value <= 0:
                raise TrajectoryError("expression: c**f(t) needs a positive base c")
            return mul(mul(self, Const(math.log(a.value))), db)
        return mul(self, add(mul(db, call("log", a)), div(mul(b, da), a)))

    def __str__(self) -> str:
        return f"({self.a} {self.op} {self.b})"


_NUMPY_FUNCS: dict[str, Callable[[Array], Array]] = {
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "exp": np.exp,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "log": np.log,  # only in derivatives
    "sign": np.sign,  # only in derivatives
}
FUNCTIONS = ("sin", "cos", "tan", "exp", "sqrt", "abs")
"""The functions an expression may call."""
NAMES = {"t": None, "pi": math.pi, "deg": math.pi / 180}
"""The names an expression may use (``t`` is time in s; ``deg`` converts degrees to rad)."""


def _sign(x: float) -> float:
    return math.copysign(1.0, x) if x else 0.0


_MATH_FUNCS: dict[str, Callable[[float], float]] = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "exp": math.exp,
    "sqrt": math.sqrt,
    "abs": abs,
    "log": math.log,
    "sign": _sign,
}


def call(fn: str, arg: Expr) -> Expr:
    if isinstance(arg, Const):
        return _fold(_MATH_FUNCS[fn], arg.value)
    return Call(fn, arg)


@dataclass(frozen=True)
class Call(Expr):
    fn: str
    arg: Expr

    def eval(self, t: Array) -> Array:
        return _NUMPY_FUNCS[self.fn](self.arg.eval(t))

    def diff(self) -> Expr:
        u, du = self.arg, self.arg.diff()
        if du == ZERO:
            return ZERO
        fn = self.fn
        if fn == "sin":
            outer: Expr = call("cos", u)
        elif fn == "cos":
            outer = neg(call("sin", u))
        elif fn == "tan":
            outer = add(ONE, power(self, TWO))
        elif fn == "exp":
            outer = self
        elif fn == "sqrt":
            outer = div(ONE, mul(TWO, self))
        elif fn == "abs":
            outer = call("sign", u)
        elif fn == "log":
            outer = div(ONE, u)
        else:  # sign: piecewise constant
            return ZERO
        return mul(outer, du)

    def __str__(self) -> str:
        return f"{self.fn}({self.arg})"


_BINOPS: dict[type[ast.operator], Callable[[Expr, Expr], Expr]] = {
    ast.Add: add,
    ast.Sub: sub,
    ast.Mult: mul,
    ast.Div: div,
    ast.Pow: power,
}
_WHAT = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscripts",
    ast.Lambda: "lambda",
    ast.Compare: "comparisons",
    ast.BoolOp: "and/or",
    ast.IfExp: "if-else",
    ast.List: "lists",
    ast.Tuple: "tuples",
    ast.Dict: "dicts",
    ast.Set: "sets",
    ast.ListComp: "comprehensions",
    ast.GeneratorExp: "comprehensions",
    ast.JoinedStr: "strings",
    ast.NamedExpr: "assignment",
    ast.Starred: "starred arguments",
}
MAX_EXPRESSION_CHARS = 500


def parse_expression(text: str) -> Expr:
    """Parse the restricted grammar (module docstring) into an :class:`Expr` tree."""
    where = f"expression {text!r}"
    if len(text) > MAX_EXPRESSION_CHARS:
        raise TrajectoryError(f"expression: longer than {MAX_EXPRESSION_CHARS} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as e:
        raise TrajectoryError(f"{where}: syntax error at column {e.offset} ({e.msg})") from e
    except (RecursionError, MemoryError, ValueError) as e:
        raise TrajectoryError(f"{where}: cannot be parsed ({type(e).__name__})") from e

    def build(node: ast.AST, depth: int = 0) -> Expr:
        if depth > 100:
            raise TrajectoryError(f"{where}: nested too deeply")
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise TrajectoryError(f"{where}: only numbers are allowed, not {v!r}")
            return _fold(float, v)
        if isinstance(node, ast.Name):
            if node.id not in NAMES:
                raise TrajectoryError(
                    f"{where}: unknown name {node.id!r} (allowed: {', '.join(NAMES)})"
                )
            value = NAMES[node.id]
            return Time() if value is None else Const(value)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return neg(build(node.operand, depth + 1))
            if isinstance(node.op, ast.UAdd):
                return build(node.operand, depth + 1)
            raise TrajectoryError(f"{where}: operator {type(node.op).__name__} not allowed")
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise TrajectoryError(
                    f"{where}: operator {type(node.op).__name__} not allowed (use + - * / **)"
                )
            return op(build(node.left, depth + 1), build(node.right, depth + 1))
        if isinstance(node, ast.Call):
            fn = node.func
            if not isinstance(fn, ast.Name) or fn.id not in FUNCTIONS:
                shown = fn.id if isinstance(fn, ast.Name) else ast.unparse(fn)
                raise TrajectoryError(
                    f"{where}: call of {shown!r} not allowed (functions: {', '.join(FUNCTIONS)})"
                )
            if len(node.args) != 1 or node.keywords:
                raise TrajectoryError(f"{where}: {fn.id}() takes exactly one argument")
            return call(fn.id, build(node.args[0], depth + 1))
        what = _WHAT.get(type(node), type(node).__name__)
        raise TrajectoryError(f"{where}: {what} not allowed")

    return build(tree.body)


@dataclass(frozen=True)
class Expression(Trajectory):
    """:math:`q_d(t)` given as an expression; derivatives are its symbolic derivatives."""

    name: str
    q: Expr
    qd: Expr
    qdd: Expr
    default_duration_s: float | None = None

    @classmethod
    def parse(cls, text: str) -> Expression:
        q = parse_expression(text)
        qd = q.diff()
        return cls(name=text, q=q, qd=qd, qdd=qd.diff())

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        t = np.asarray(t_s, dtype=float)
        with np.errstate(all="ignore"):
            return self.q.eval(t), self.qd.eval(t), self.qdd.eval(t)


# -- CSV -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CubicSpline(Trajectory):
    """Natural cubic spline through ``(t_s, q_rad)``; ``m`` holds its second derivatives."""

    name: str
    t: Array
    y: Array
    m: Array
    default_duration_s: float | None = None

    @classmethod
    def through(cls, name: str, t: Array, y: Array) -> CubicSpline:
        n = len(t)
        m = np.zeros(n)
        if n > 2:
            h = np.diff(t)
            slope = np.diff(y) / h
            rhs = 6.0 * np.diff(slope)
            diag = 2.0 * (h[:-1] + h[1:])
            off = h[1:-1]
            # Thomas algorithm on the (n-2) interior knots.
            c = np.zeros(n - 2)
            d = np.zeros(n - 2)
            c[0] = off[0] / diag[0] if n > 3 else 0.0
            d[0] = rhs[0] / diag[0]
            for i in range(1, n - 2):
                den = diag[i] - h[i] * c[i - 1]
                c[i] = off[i] / den if i < n - 3 else 0.0
                d[i] = (rhs[i] - h[i] * d[i - 1]) / den
            for i in range(n - 4, -1, -1):
                d[i] -= c[i] * d[i + 1]
            m[1:-1] = d
        return cls(name=name, t=t, y=y, m=m, default_duration_s=float(t[-1]))

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        t, y, m = self.t, self.y, self.m
        x = np.clip(np.asarray(t_s, dtype=float), t[0], t[-1])
        i = np.clip(np.searchsorted(t, x, side="right") - 1, 0, len(t) - 2)
        h = t[i + 1] - t[i]
        a = (t[i + 1] - x) / h
        b = (x - t[i]) / h
        q = a * y[i] + b * y[i + 1] + ((a**3 - a) * m[i] + (b**3 - b) * m[i + 1]) * h * h / 6
        qd = (
            (y[i + 1] - y[i]) / h
            - (3 * a * a - 1) * h * m[i] / 6
            + (3 * b * b - 1) * h * m[i + 1] / 6
        )
        qdd = a * m[i] + b * m[i + 1]
        return q, qd, qdd


def load_csv(path: str | Path) -> CubicSpline:
    """A trajectory from a CSV file with columns ``t_s`` and ``q_deg`` or ``q_rad``.

    Times must start at or before 0 and increase strictly; values must be finite numbers.
    """
    path = Path(path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            cols = [c.strip() for c in (reader.fieldnames or [])]
            if "t_s" not in cols:
                raise TrajectoryError(
                    f"{path}: no 't_s' column in the header (found: {', '.join(cols) or 'none'})"
                )
            units = [c for c in ("q_deg", "q_rad") if c in cols]
            if len(units) != 1:
                raise TrajectoryError(
                    f"{path}: need exactly one of the columns 'q_deg' or 'q_rad' "
                    f"(found: {', '.join(cols)})"
                )
            col = units[0]
            reader.fieldnames = cols
            ts: list[float] = []
            qs: list[float] = []
            for line, row in enumerate(reader, start=2):
                try:
                    t, q = float(row["t_s"]), float(row[col])
                except (TypeError, ValueError) as e:
                    raise TrajectoryError(f"{path}:{line}: not a number ({e})") from e
                if not (math.isfinite(t) and math.isfinite(q)):
                    raise TrajectoryError(f"{path}:{line}: values must be finite")
                if ts and t <= ts[-1]:
                    raise TrajectoryError(f"{path}:{line}: t_s must increase strictly")
                ts.append(t)
                qs.append(q)
    except FileNotFoundError as e:
        raise TrajectoryError(f"{path}: no such file") from e
    except (UnicodeDecodeError, csv.Error) as e:
        raise TrajectoryError(f"{path}: not a CSV text file ({e})") from e
    if len(ts) < 2:
        raise TrajectoryError(f"{path}: need at least two rows")
    if ts[0] > 0:
        raise TrajectoryError(f"{path}: t_s must start at 0 (or before); it starts at {ts[0]}")
    y = np.asarray(qs, dtype=float)
    if col == "q_deg":
        y = np.radians(y)
    return CubicSpline.through(str(path), np.asarray(ts, dtype=float), y)


def parse_trajectory(spec: str) -> Trajectory:
    """A preset name, a ``.csv`` file, or an expression of ``t`` (see the module docstring)."""
    spec = spec.strip()
    if spec in PRESETS:
        return PRESETS[spec]
    if spec.lower().endswith(".csv"):
        return load_csv(spec)
    if not spec:
        raise TrajectoryError(f"empty trajectory (presets: {', '.join(PRESETS)})")
    return Expression.parse(spec)


def tabulate(
    traj: Trajectory, rate_hz: float, duration_s: float, limit_rad: float
) -> tuple[Array, Array, Array, Array]:
    """The reference at the tick times ``k / rate_hz`` for ``k`` in ``[0, duration·rate)``.

    Raises :class:`TrajectoryError` where it is not finite or leaves ``±limit_rad``."""
    n = max(1, round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    if isinstance(traj, CubicSpline) and duration_s > traj.t[-1] + 1e-9:
        raise TrajectoryError(
            f"{traj.name}: covers {traj.t[-1]:g} s, shorter than the requested {duration_s:g} s"
        )
    q, qd, qdd = traj.sample(t)
    for name, v in (("q_d", q), ("dq_d/dt", qd), ("d²q_d/dt²", qdd)):
        bad = ~np.isfinite(v)
        if bad.any():
            raise TrajectoryError(
                f"trajectory {traj.name!r}: {name} is not finite at t = {t[bad.argmax()]:g} s"
            )
    over = np.abs(q) > limit_rad
    if over.any():
        k = int(over.argmax())
        raise TrajectoryError(
            f"trajectory {traj.name!r}: asks for {math.degrees(q[k]):.1f}° at t = {t[k]:g} s, "
            f"beyond the curvature limit ±{math.degrees(limit_rad):.1f}°"
        )
    return t, q, qd, qdd
