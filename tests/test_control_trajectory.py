"""Reference trajectories: the paper's presets, safe expressions, CSV files (scipy splines)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skinlearn.control.trajectory import (
    PRESETS,
    Expression,
    Spline,
    TrajectoryError,
    load_csv,
    parse_trajectory,
    tabulate,
)

T = np.linspace(0.0, 30.0, 3001)
PI = math.pi
LN_HALF = math.log(0.5)
F = Callable[[np.ndarray], np.ndarray]


@pytest.mark.parametrize(
    ("name", "q", "qd", "qdd"),
    [
        (
            "uni-low",
            lambda t: PI / 8 - PI / 9 * np.cos(PI * t / 12),
            lambda t: PI**2 / 108 * np.sin(PI * t / 12),
            lambda t: PI**3 / 1296 * np.cos(PI * t / 12),
        ),
        (
            "uni-high",
            lambda t: PI / 8 - PI / 9 * np.cos(PI * t / 3),
            lambda t: PI**2 / 27 * np.sin(PI * t / 3),
            lambda t: PI**3 / 81 * np.cos(PI * t / 3),
        ),
        (
            "bi-low",
            lambda t: PI / 6 * np.sin(PI * t / 6),
            lambda t: PI**2 / 36 * np.cos(PI * t / 6),
            lambda t: -(PI**3) / 216 * np.sin(PI * t / 6),
        ),
        (
            "bi-high",
            lambda t: PI / 6 * np.sin(PI * t / 4),
            lambda t: PI**2 / 24 * np.cos(PI * t / 4),
            lambda t: -(PI**3) / 96 * np.sin(PI * t / 4),
        ),
    ],
)
def test_presets_are_the_papers_with_exact_derivatives(name: str, q: F, qd: F, qdd: F) -> None:
    got = PRESETS[name].sample(T)
    for value, exact in zip(got, (q, qd, qdd), strict=True):
        np.testing.assert_allclose(value, exact(T), rtol=0, atol=1e-14)  # rounding
    assert parse_trajectory(name) is PRESETS[name]


def test_preset_ranges() -> None:
    q, _, _ = PRESETS["uni-low"].sample(np.linspace(0, 24, 2401))
    assert math.degrees(q.min()) == pytest.approx(2.5, abs=1e-9)
    assert math.degrees(q.max()) == pytest.approx(42.5, abs=1e-6)
    q, _, _ = PRESETS["bi-high"].sample(np.linspace(0, 8, 801))
    assert math.degrees(q.max()) == pytest.approx(30.0, abs=1e-6)
    assert math.degrees(q.min()) == pytest.approx(-30.0, abs=1e-6)


# -- expressions: sampled every millisecond, differentiated by the spline ----------------------
# (q, q̇, q̈) in closed form. Measured largest errors at 85 Hz over 30 s (ticks 0 … 29.99 s, the
# ends included): q ≤ 3e-15 rad, q̇ ≤ 5e-11 rad/s, q̈ ≤ 1.7e-7 rad/s² (1.8e-8 for bi-high's
# sine); the tolerances below are those with a margin of ~5×.
CLOSED_FORMS = [
    (
        "pi/6*sin(pi*t/4)",
        lambda t: PI / 6 * np.sin(PI * t / 4),
        lambda t: PI**2 / 24 * np.cos(PI * t / 4),
        lambda t: -(PI**3) / 96 * np.sin(PI * t / 4),
    ),
    (
        "10*deg + 0.2*cos(t/2)**2",
        lambda t: math.radians(10) + 0.2 * np.cos(t / 2) ** 2,
        lambda t: -0.1 * np.sin(t),
        lambda t: -0.1 * np.cos(t),
    ),
    (
        "-(0.1*t)**2/(1 + t)",
        lambda t: -0.01 * t * t / (1 + t),
        lambda t: -0.01 * (t * t + 2 * t) / (1 + t) ** 2,
        lambda t: -0.02 / (1 + t) ** 3,
    ),
    (
        "sqrt(1 + t)/10 - 0.1",
        lambda t: np.sqrt(1 + t) / 10 - 0.1,
        lambda t: 1 / (20 * np.sqrt(1 + t)),
        lambda t: -1 / (40 * (1 + t) ** 1.5),
    ),
    (
        "0.3*0.5**(t/10)",
        lambda t: 0.3 * 0.5 ** (t / 10),
        lambda t: 0.03 * LN_HALF * 0.5 ** (t / 10),
        lambda t: 0.003 * LN_HALF**2 * 0.5 ** (t / 10),
    ),
    (
        "0.1*exp(-t/4)*sin(t) + abs(-0.1)",
        lambda t: 0.1 * np.exp(-t / 4) * np.sin(t) + 0.1,
        lambda t: 0.1 * np.exp(-t / 4) * (np.cos(t) - np.sin(t) / 4),
        lambda t: 0.1 * np.exp(-t / 4) * (-15 / 16 * np.sin(t) - np.cos(t) / 2),
    ),
    ("+0.25", lambda t: 0.25 + 0 * t, lambda t: 0 * t, lambda t: 0 * t),
]


@pytest.mark.parametrize(("text", "q", "qd", "qdd"), CLOSED_FORMS)
def test_expression_matches_its_closed_form_derivatives(text: str, q: F, qd: F, qdd: F) -> None:
    traj = parse_trajectory(text)
    assert isinstance(traj, Expression)
    t, *got = tabulate(traj, 85.0, 30.0, 1.5)
    assert len(t) == 2550 and t[-1] == pytest.approx(2549 / 85)
    for value, exact, tol in zip(got, (q, qd, qdd), (2e-14, 3e-10, 1e-6), strict=True):
        np.testing.assert_allclose(value[:, 0], exact(t), rtol=0, atol=tol)


def test_expression_at_a_single_time_and_on_a_long_run() -> None:
    ref = Expression.parse("pi/6*sin(pi*t/4)").at(1.0)
    assert ref.q[0] == pytest.approx(PI / 6 * math.sin(PI / 4), abs=1e-15)
    assert ref.qd[0] == pytest.approx(PI**2 / 24 * math.cos(PI / 4), abs=1e-9)
    assert ref.qdd[0] == pytest.approx(-(PI**3) / 96 * math.sin(PI / 4), abs=1e-6)
    # 10 min: the grid coarsens to stay within 200,001 samples (3 ms); still tight
    t, q, qd, qdd = (
        x[:, 0] if x.ndim == 2 else x
        for x in tabulate(parse_trajectory("pi/6*sin(pi*t/4)"), 85.0, 600.0, 1.0)
    )
    np.testing.assert_allclose(q, PI / 6 * np.sin(PI * t / 4), rtol=0, atol=1e-13)
    np.testing.assert_allclose(qd, PI**2 / 24 * np.cos(PI * t / 4), rtol=0, atol=1e-9)
    np.testing.assert_allclose(qdd, -(PI**3) / 96 * np.sin(PI * t / 4), rtol=0, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    a=st.floats(-1, 1),
    b=st.floats(0.1, 3),
    c=st.floats(-1, 1),
    fn=st.sampled_from(["sin", "cos", "exp"]),
)
def test_generated_expressions_differentiate_correctly(
    a: float, b: float, c: float, fn: str
) -> None:
    """q = a·g(w t) + c·t/10 with w = b/10, for g in sin, cos, exp: closed-form q̇, q̈."""
    w = b / 10
    funcs: dict[str, tuple[F, F, F]] = {
        "sin": (np.sin, np.cos, lambda x: -np.sin(x)),
        "cos": (np.cos, lambda x: -np.sin(x), lambda x: -np.cos(x)),
        "exp": (np.exp, np.exp, np.exp),
    }
    g, dg, ddg = funcs[fn]
    traj = Expression.parse(f"{a!r}*{fn}({b!r}*t/10) + {c!r}*t/10")
    t = np.linspace(0, 10, 101)
    q, qd, qdd = traj.sample(t)
    np.testing.assert_allclose(q, a * g(w * t) + c * t / 10, rtol=0, atol=1e-13)
    np.testing.assert_allclose(qd, a * w * dg(w * t) + c / 10, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qdd, a * w * w * ddg(w * t), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("__import__('os')", "call of '__import__' not allowed"),
        ("__import__('os').system('true')", "call of \"__import__('os').system\" not allowed"),
        ("t.real", "attribute access not allowed"),
        ("(1).__class__", "attribute access not allowed"),
        ("x * t", "unknown name 'x'"),
        ("open", "unknown name 'open'"),
        ("sin", "unknown name 'sin'"),
        ("np", "unknown name 'np'"),
        ("lambda: 1", "lambda not allowed"),
        ("[t][0]", "subscripts not allowed"),
        ("'0.1'", "only numbers are allowed"),
        ("True", "only numbers are allowed"),
        ("1j * t", "only numbers are allowed"),
        ("t if t else 1", "if-else not allowed"),
        ("t < 1", "comparisons not allowed"),
        ("t // 2", "operator FloorDiv not allowed"),
        ("t % 2", "operator Mod not allowed"),
        ("~1", "operator Invert not allowed"),
        ("sin(t, 1)", "takes exactly one argument"),
        ("sin(x=t)", "takes exactly one argument"),
        ("log(t)", "call of 'log' not allowed"),
        ("(t := 1)", "assignment not allowed"),
        ("1 +", "syntax error"),
        ("9.0**9**9", "exponent 3.8742e+08 too large"),
        ("9**9**9**9", "exponent 3.8742e+08 too large"),
        ("t**-101", "exponent -101 too large"),
        ("1/0 + t", "a constant part is not a finite number"),
        ("exp(1000) * t", "a constant part is not a finite number"),
        ("1e999 * t", "a constant part is not a finite number"),
        ("(-8)**(1/3)", "a constant part is not a finite number"),
        ("sin(t)" + " + sin(t)" * 100, "longer than"),
        ("-" * 200 + "t", "nested too deeply"),
    ],
)
def test_expression_rejects_everything_else(text: str, message: str) -> None:
    with pytest.raises(TrajectoryError, match=re.escape(message)):
        parse_trajectory(text)


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("0.1*sqrt(1 - t)", "t = 1.001 s"),  # NaN past t = 1 (the first sample there)
        ("t / 0", "t = 0 s"),  # inf
        ("0.1*exp(800*t)", "t = 0.888 s"),  # overflows to inf: e^(800 t) > 1.8e308
        ("0.1/(t - 1)", "t = 1 s"),  # a pole
    ],
)
def test_non_finite_expression_values_are_refused_with_the_time(text: str, where: str) -> None:
    message = f"expression {text!r}: q_d is not finite at {where}"
    with pytest.raises(TrajectoryError, match=re.escape(message)):
        tabulate(parse_trajectory(text), 100.0, 2.0, 1.2)


def test_tabulate_refuses_references_beyond_the_limit() -> None:
    with pytest.raises(TrajectoryError, match=r"beyond the curvature limit ±70\.0°"):
        tabulate(parse_trajectory("80*deg*sin(t)"), 85.0, 5.0, math.radians(70))
    t, q, _, _ = tabulate(PRESETS["bi-low"], 60.0, 2.0, math.radians(70))
    assert len(t) == 120 and t[1] == pytest.approx(1 / 60) and q.shape == (120, 1)
    assert q[0, 0] == 0.0


# -- CSV ---------------------------------------------------------------------------------
def test_csv_spline_interpolates_with_smooth_derivatives(tmp_path: Path) -> None:
    t = np.linspace(0, 20, 201)
    path = tmp_path / "traj.csv"
    rows = "\n".join(f"{a:.6f},{math.degrees(0.4 * math.sin(0.5 * a)):.9f}" for a in t)
    path.write_text("t_s,q_deg\n" + rows + "\n")
    traj = parse_trajectory(str(path))
    assert isinstance(traj, Spline) and traj.default_duration_s == 20.0
    x = np.linspace(1, 19, 577)
    q, qd, qdd = traj.sample(x)
    np.testing.assert_allclose(q, 0.4 * np.sin(0.5 * x), atol=1e-6)
    np.testing.assert_allclose(qd, 0.2 * np.cos(0.5 * x), atol=2e-5)
    np.testing.assert_allclose(qdd, -0.1 * np.sin(0.5 * x), atol=2e-3)
    # exact at the knots, C² between them, natural (q̈ = 0) at the ends
    qk, _, qddk = traj.sample(t)
    np.testing.assert_allclose(qk, 0.4 * np.sin(0.5 * t), atol=1e-9)
    assert qddk[0] == pytest.approx(0, abs=1e-12) and qddk[-1] == pytest.approx(0, abs=1e-12)
    eps = 1e-9
    for knot in t[1:-1:17]:
        a = traj.sample(np.array([knot - eps, knot + eps]))
        assert abs(a[1][0] - a[1][1]) < 1e-6 and abs(a[2][0] - a[2][1]) < 1e-5


def test_csv_in_radians_and_two_rows(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text("q_rad,t_s\n0.0,0\n0.5,2\n")
    q, qd, qdd = load_csv(path).sample(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(q, [0.0, 0.25, 0.5])
    np.testing.assert_allclose(qd, [0.25] * 3)
    np.testing.assert_allclose(qdd, [0.0] * 3, atol=1e-15)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("time,q_deg\n0,1\n1,2\n", r"need a 't_s' column .*found: time, q_deg"),
        ("t_s,angle\n0,1\n1,2\n", "exactly one of 'q_deg' or 'q_rad'"),
        ("t_s,q_deg,q_rad\n0,1,0\n1,2,0\n", "exactly one of"),
        ("t_s,q_deg\n0,1\n1,abc\n", r":3: q_deg 'abc' is not a number"),
        ("t_s,q_deg\n0,1\n1,nan\n", r":3: q_deg 'nan' is not finite"),
        ("t_s,q_deg\n0,1\n1,-inf\n", r":3: q_deg '-inf' is not finite"),
        ("t_s,q_deg\n0,1\ninf,1\n", r":3: t_s 'inf' is not finite"),
        ("t_s,q_deg\n0,1\n1\n", r":3: q_deg None is not a number"),
        ("t_s,q_deg\n0,1\n1,2\n1,3\n", r":4: t_s must increase strictly"),
        ("t_s,q_deg\n0,1\n", "need at least two rows"),
        ("t_s,q_deg\n0.5,1\n1,2\n", "t_s must start at 0"),
        ("", "no header"),
    ],
)
def test_csv_errors_name_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=message) as e:
        load_csv(path)
    assert str(e.value).startswith(str(path))


def test_csv_missing_file_and_too_short_for_the_run(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryError, match="no such file"):
        parse_trajectory(str(tmp_path / "nope.csv"))
    path = tmp_path / "short.csv"
    path.write_text("t_s,q_deg\n0,0\n5,10\n")
    with pytest.raises(TrajectoryError, match="covers 5 s, shorter than the requested 10 s"):
        tabulate(load_csv(path), 85.0, 10.0, 1.2)
