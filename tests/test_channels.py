"""Named channels (issue 14): any number of inputs, sensors and targets, from the recording
through the dataset, training and ONNX to the runner; imports as a lab needs them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import onnx
import pandas as pd
import pytest
import scipy.io
from installed_cli import error_line, skinlearn
from stand_ins import twin_calibration

from skinlearn.data.build import (
    BuildSettings,
    build_dataset,
    chronological_labels,
    parse_split_arg,
)
from skinlearn.data.importer import (
    ImportSettings,
    ImportTableError,
    import_tables,
    parse_channel,
    resample,
)
from skinlearn.data.schema import (
    LEGACY_CHANNELS,
    MANIFEST_FILE,
    TABLE_FILE,
    DatasetError,
    Manifest,
)
from skinlearn.data.table import read_dataset
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import SkinBoardConfig, SkinConfig, TwinConfig
from skinlearn.sim.twin import Twin

REAL = Path("/work/shared/realdata/juneduke-armmodel")

#: The twin with four skins on its one segment: C over chamber A (nearer the neutral layer,
#: another batch), D over chamber B (thicker).
TWIN4_TOML = """kind = "sim"

[twin.skin_board]
channels = ["A", "B", "C", "D"]

[[twin.extra_skins]]
bend_sign = 1.0
chamber = "A"
offset_m = 0.007
gauge_factor = 12.0
r0_ohm = 9000.0
prestrain = 0.02

[[twin.extra_skins]]
bend_sign = -1.0
chamber = "B"
offset_m = 0.012
gauge_factor = 8.0
r0_ohm = 12000.0
"""
TINY_TRAIN = ("--hidden", "8", "--max-epochs", "6", "--val-every", "2", "--window", "64")


# -- the twin with more skins than compartments ------------------------------------------------


def test_twin_extra_skins_read_their_own_strain() -> None:
    extra = (SkinConfig(bend_sign=1.0, offset_m=0.005), SkinConfig(bend_sign=-1.0, chamber="A"))
    cfg = TwinConfig(extra_skins=extra, skin_board=SkinBoardConfig(channels=("A", "C", "D")))
    assert list(cfg.skins) == ["A", "B", "C", "D"]
    twin = Twin(cfg)
    assert twin._chamber == {"A": (0, 0), "B": (0, 1), "C": (0, 0), "D": (0, 0)}
    # the bending strain is σ·t·q/L: C at half of A's offset strains half as much
    a, c = twin.skins["A"], twin.skins["C"]
    assert c.strain(0.5, 0.0) - c.cfg.prestrain == pytest.approx(
        0.5 * (a.strain(0.5, 0.0) - a.cfg.prestrain)
    )
    twin.set_duty(0.8, 0.0)
    twin.advance(3_000_000_000)  # 3 s
    frames = list(twin.skin_out)
    assert frames and all(len(f.adc) == 3 for f in frames)
    # A and C bend with q > 0 (their counts rise); D lies on the concave side yet over A
    first, last = np.array(frames[0].adc), np.array(frames[-1].adc)
    assert twin.q > 0.3 and last[0] > first[0] + 20 and last[1] > first[1] + 5
    # skins A and B keep the noise they had before extra skins existed
    two = Twin(TwinConfig())
    two.set_duty(0.8, 0.0)
    two.advance(3_000_000_000)
    assert two.skins["A"].drift == twin.skins["A"].drift != 0.0
    assert two.skins["B"].drift == twin.skins["B"].drift


def test_extra_skins_on_n_segments_name_their_compartment() -> None:
    # two segments: A1, B1, A2, B2 on the segments, C over A2, D over A1
    extra = (SkinConfig(chamber="A2"), SkinConfig(chamber="A1"))
    board = SkinBoardConfig(channels=("A1", "B1", "A2", "B2", "C", "D"))
    cfg = TwinConfig(segments=2, extra_skins=extra, skin_board=board)
    assert list(cfg.skins) == ["A1", "B1", "A2", "B2", "C", "D"]
    assert cfg.skin_chambers == {
        "A1": (0, 0), "B1": (0, 1), "A2": (1, 0), "B2": (1, 1), "C": (1, 0), "D": (0, 0)
    }  # fmt: skip
    twin = Twin(cfg)
    twin.set_torque(0.0, 0.6)  # bend segment 2 only
    twin.advance(2_000_000_000)
    assert abs(twin.q_seg[0]) < 0.2 and twin.q_seg[1] > 0.3
    first, last = np.array(twin.skin_out[0].adc), np.array(twin.skin_out[-1].adc)
    rise = last - first
    # C (over A2) rises as A2 does; D (over A1) only by the 5 % crosstalk, as A1
    assert rise[4] > 20 and rise[4] == pytest.approx(rise[2], rel=0.15)
    assert abs(rise[5]) < 0.3 * rise[4]
    # the segment skins of a one-segment twin keep their noise with segments and extras
    one = Twin(TwinConfig(extra_skins=(SkinConfig(chamber="A"),)))
    assert one._noise["skin_a"].normal() == Twin(cfg)._noise["skin_a"].normal()
    with pytest.raises(ValueError, match=r"extra_skins\[0\]\.chamber is '', but the twin's "
                       "compartments are A1, B1, A2, B2"):  # fmt: skip
        TwinConfig(segments=2, extra_skins=(SkinConfig(),))
    with pytest.raises(ValueError, match=r"extra_skins\[0\]\.chamber is 'A2', .* are A, B"):
        TwinConfig(extra_skins=(SkinConfig(chamber="A2"),))
    with pytest.raises(ValueError, match=r"skin_a\.chamber is 'A2': the segment skins take A"):
        TwinConfig(segments=2, skin_a=SkinConfig(chamber="A2"))
    with pytest.raises(ValueError, match="at most 8 skins"):
        TwinConfig(segments=4, extra_skins=(SkinConfig(chamber="A1"),))


def test_twin_refuses_a_board_channel_it_has_no_skin_for() -> None:
    with pytest.raises(
        ValueError, match=r"skin_board\.channels name C, but the twin's skins are A, B"
    ):
        TwinConfig(skin_board=SkinBoardConfig(channels=("A", "C")))
    with pytest.raises(ValueError, match="1 to 8 different skins"):
        SkinBoardConfig(channels=("A", "A"))


def _four_skin_pipeline(
    tmp_path: Path, sessions: int, duration: str, train: tuple[str, ...]
) -> Path:
    rig = tmp_path / "twin4.toml"
    rig.write_text(TWIN4_TOML)
    paths = []
    for i in range(sessions):
        paths.append(tmp_path / f"s{i}.mcap")
        proc = skinlearn("record", "--rig", rig, "--pattern", "uni", "--duration", duration,
                         "--no-warmup", "--seed", str(i), "--out", paths[-1])  # fmt: skip
        assert proc.returncode == 0, proc.stderr
    proc = skinlearn("dataset", "build", *paths, "--test", paths[-1].stem, "--out", tmp_path / "ds")
    assert proc.returncode == 0, proc.stderr
    table, manifest = read_dataset(tmp_path / "ds")
    assert manifest.sensors == ("skin_a", "skin_b", "skin_c", "skin_d")
    assert manifest.inputs == ("pwm_a", "pwm_b")
    # auto: the commanded compartment (B never is in a uni pattern) and every skin
    assert manifest.features == ("pwm_a", "skin_a", "skin_b", "skin_c", "skin_d")
    assert manifest.units(manifest.features)["skin_c"] == "ADC counts"
    ok = table["valid"].to_numpy(bool)
    q = table["curvature_rad"].to_numpy()[ok]
    for skin, sign in (("skin_a", 1), ("skin_c", 1)):
        assert sign * np.corrcoef(table[skin].to_numpy()[ok], q)[0, 1] > 0.8, skin
    assert not np.array_equal(table["skin_a"], table["skin_c"])
    proc = skinlearn("train", tmp_path / "ds", "--out", tmp_path / "m", *train)
    assert proc.returncode == 0, proc.stderr
    cal = twin_calibration().save(tmp_path / "calibration.json")
    proc = skinlearn("deploy", tmp_path / "m", "--calibration", cal, "--out", tmp_path / "b")
    assert proc.returncode == 0, proc.stderr
    model = onnx.load(str(tmp_path / "b" / "model.onnx"))
    x = next(i for i in model.graph.input if i.name == "x")
    assert [d.dim_value for d in x.type.tensor_type.shape.dim] == [1, 5]
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["features"] == "pwm_a,skin_a,skin_b,skin_c,skin_d"
    assert json.loads(meta["units"])["skin_d"] == "ADC counts"
    # the default twin has no skin C: the runner refuses by name, before any tick
    line = error_line(
        skinlearn("run", tmp_path / "b", "--duration", "2", "--out", tmp_path / "x.mcap")
    )
    assert "feature 'skin_c' is not one this rig provides" in line
    run = ["--trajectory", "uni-high", "--duration", "4", "--no-plot", "--json"]
    proc = skinlearn("run", tmp_path / "b", "--rig", rig, *run, "--out", tmp_path / "run.mcap")
    assert proc.returncode == 0, proc.stderr
    return tmp_path


def test_four_skin_twin_record_build_train_deploy_run(tmp_path: Path) -> None:
    _four_skin_pipeline(tmp_path, 3, "12", TINY_TRAIN)


@pytest.mark.slow
def test_four_skin_twin_end_to_end_learns(tmp_path: Path) -> None:
    _four_skin_pipeline(tmp_path, 5, "120", ("--hidden", "20", "--max-epochs", "300"))
    metrics = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert metrics["features"] == ["pwm_a", "skin_a", "skin_b", "skin_c", "skin_d"]
    assert metrics["test_rmse_deg"] < 5.0


# -- seven sensors, no actuation: import → train → deploy → evaluate ---------------------------


def seven_sensor_csv(path: Path, duration_s: float = 30.0) -> Path:
    """A lab's sensor-only recording synthesised from the twin: seven skins (A, B and C–G with
    other offsets, gauge factors and chambers) read as volts (5 V over 1024 counts), the angle
    in degrees, the time in s; no actuation column."""
    extra = tuple(
        SkinConfig(bend_sign=s, offset_m=o, gauge_factor=g, chamber=c)
        for s, o, g, c in ((1, 0.006, 11, "A"), (-1, 0.008, 9, "A"), (1, 0.012, 10, "B"),
                           (-1, 0.005, 12, "B"), (1, 0.009, 8, ""))
    )  # fmt: skip
    names = ("A", "B", "C", "D", "E", "F", "G")
    cfg = TwinConfig(seed=3, extra_skins=extra, skin_board=SkinBoardConfig(channels=names))
    pattern = generate(PatternConfig(kind="bi", duration_s=duration_s, seed=3, warmup=False))
    mcap = path.with_suffix(".mcap")
    record(SimRig(cfg), pattern, mcap, SessionConfig(rate_hz=50.0))
    built = build_dataset([mcap], path.parent / "built", BuildSettings(), on_warning=lambda _: None)
    t = built.table
    out = pd.DataFrame({"time": t["t_s"] - t["t_s"].iloc[0]})
    for i, n in enumerate(names):
        out[f"S{i + 1}"] = t[f"skin_{n.lower()}"] * 5.0 / 1024.0
    out["Angle_deg"] = np.degrees(t["curvature_rad"])
    out.to_csv(path, index=False)
    return path


SEVEN = [x for i in range(1, 8) for x in ("--sensor", f"s{i}:V=S{i}")]


def test_seven_sensors_without_actuation_import_train_deploy_evaluate(tmp_path: Path) -> None:
    csv = seven_sensor_csv(tmp_path / "lab.csv")
    proc = skinlearn("dataset", "import", csv, *SEVEN, "--target", "curvature_rad:deg=Angle_deg",
                     "--map", "t_s=time", "--rate", "50", "--split", "70/10/5/15",
                     "--out", tmp_path / "ds")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    table, manifest = read_dataset(tmp_path / "ds")
    assert manifest.inputs == () and manifest.features == tuple(f"s{i}" for i in range(1, 8))
    # chronological hold-out: the last 15 % is test, α and β before it, shares of the whole
    n = len(table)
    assert manifest.counts["test"] == round(0.15 * n) and manifest.counts["beta"] == round(0.05 * n)
    assert (table["split"].iloc[-manifest.counts["test"] :] == "test").all()
    info = skinlearn("dataset", "info", tmp_path / "ds")
    assert info.returncode == 0, info.stderr
    assert "s7 [V]" in info.stdout and "S7 [V]" in info.stdout
    proc = skinlearn("train", tmp_path / "ds", "--out", tmp_path / "m", *TINY_TRAIN)
    assert proc.returncode == 0, proc.stderr
    cal = twin_calibration().save(tmp_path / "calibration.json")
    proc = skinlearn("deploy", tmp_path / "m", "--calibration", cal, "--out", tmp_path / "b")
    assert proc.returncode == 0, proc.stderr
    model = onnx.load(str(tmp_path / "b" / "model.onnx"))
    x = next(i for i in model.graph.input if i.name == "x")
    assert [d.dim_value for d in x.type.tensor_type.shape.dim] == [1, 7]
    meta = {p.key: p.value for p in model.metadata_props}
    assert json.loads(meta["units"]) == {**{f"s{i}": "V" for i in range(1, 8)}, "y": "rad"}
    for context in ("session", "none"):
        proc = skinlearn(
            "evaluate", tmp_path / "m", tmp_path / "ds", "--context", context, "--json"
        )
        assert proc.returncode == 0, proc.stderr
        ev = json.loads(proc.stdout)
        assert ev["split"] == "test" and math.isfinite(ev["rmse_deg"])
        # the test block follows β in the one session: warmed on every earlier row, or cold
        assert ev["context_rows"] == (n - manifest.counts["test"] if context == "session" else 0)
        assert ("warmed on" in ev["context"]) == (context == "session")


# -- the importer's rules ------------------------------------------------------------------------


def test_resample_interpolates_and_never_fills_across_a_gap() -> None:
    t = np.array([0.0, 0.013, 0.031, 0.05, 0.3, 0.32, 0.335])  # a 0.25 s gap after 0.05 s
    x = 2.0 + 10.0 * t  # linear: interpolation must be exact
    q = -1.0 + 4.0 * t
    grid, cols, ok = resample(t, {"x": x, "q": q}, ["q"], np.ones(len(t), bool), 50.0, 0.1)
    np.testing.assert_allclose(grid, np.arange(17) / 50.0)
    inside = (grid <= 0.05 + 1e-12) | (grid >= 0.3 - 1e-12)
    np.testing.assert_array_equal(ok, inside)
    np.testing.assert_allclose(cols["x"][ok], 2.0 + 10.0 * grid[ok], rtol=1e-12)
    np.testing.assert_allclose(cols["q"][ok], -1.0 + 4.0 * grid[ok], rtol=1e-12)
    assert np.isnan(cols["q"][~ok]).all()
    np.testing.assert_array_equal(cols["x"][~ok], x[3])  # held: the last sample before the gap


def test_chronological_split_is_exact_over_the_sessions_in_order() -> None:
    fractions, test = parse_split_arg("70/7.5/7.5/15")
    assert fractions == (0.7, 0.075, 0.075) and test == 0.15
    a, b = chronological_labels([4748, 4522], fractions, test)
    n = 9270
    labels = np.concatenate([a, b])
    assert [(labels == s).sum() for s in ("train", "alpha", "beta", "test")] == [
        n - 1391 - 2 * 695, 695, 695, 1391,
    ]  # fmt: skip
    assert (a == "train").all() and list(dict.fromkeys(b)) == ["train", "alpha", "beta", "test"]
    for bad in ("70/15/15/15", "70/15/15/0", "70/15"):
        with pytest.raises(ValueError):
            parse_split_arg(bad)


def _lab(path: Path, n: int = 300, **cols: object) -> Path:
    t = np.arange(n) / 50.0
    base = {"Time": t, "P1": 20 + 10 * np.sin(t), "V1": 1 + np.sin(t), "V2": 2 + np.cos(t),
            "Angle": 10 * np.sin(t), "Run": np.where(t < t[n // 2], "r1", "r2")}  # fmt: skip
    base.update(cols)  # type: ignore[arg-type]
    pd.DataFrame(base).to_csv(path, index=False)
    return path


def _settings(**kw: object) -> ImportSettings:
    args: dict[str, object] = {
        "mapping": {"t_s": "Time"},
        "rate_hz": 50.0,
        "channels": (
            parse_channel("input", "pressure:kPa=P1"),
            parse_channel("sensor", "fibre1:V=V1"),
            parse_channel("sensor", "fibre2:V=V2"),
            parse_channel("target", "curvature_rad:deg=Angle"),
        ),
    }
    args.update(kw)
    return ImportSettings(**args)  # type: ignore[arg-type]


def test_import_named_channels_with_units(tmp_path: Path) -> None:
    src = _lab(tmp_path / "lab.csv")
    r = import_tables([src], tmp_path / "ds", _settings())
    table, m = read_dataset(tmp_path / "ds")
    assert m.inputs == ("pressure",) and m.sensors == ("fibre1", "fibre2")
    assert m.units() == {"pressure": "kPa", "fibre1": "V", "fibre2": "V", "curvature_rad": "rad"}
    assert m.channel("curvature_rad").source == "Angle [deg]"
    assert m.features == ("pressure", "fibre1", "fibre2")
    np.testing.assert_allclose(table["curvature_rad"], np.radians(10 * np.sin(table["t_s"])))
    assert r.warnings == []


def test_test_by_the_session_columns_value(tmp_path: Path) -> None:
    src = _lab(tmp_path / "lab.csv")
    mapping = {"t_s": "Time", "session": "Run"}
    r = import_tables([src], tmp_path / "ds", _settings(mapping=mapping, test=("r2",)))
    assert r.manifest.settings["test_sessions"] == ["lab-r2"]
    with pytest.raises(DatasetError, match=r"--test r3: no such session \(sessions: lab-r1"):
        import_tables([src], tmp_path / "d2", _settings(mapping=mapping, test=("r3",)))


def test_units_are_checked(tmp_path: Path) -> None:
    src = _lab(tmp_path / "lab.csv", Angle_deg=10 * np.sin(np.arange(300) / 50.0))
    rad = parse_channel("target", "curvature_rad:rad=Angle")
    base = _settings().channels[:3]
    with pytest.raises(ImportTableError, match=r"reaches .* beyond ±2π rad, so not radians"):
        import_tables([src], tmp_path / "a", _settings(channels=(*base, rad)))
    named = parse_channel("target", "curvature_rad:rad=Angle_deg")
    with pytest.raises(ImportTableError, match="mapped as rad but its name says degrees"):
        import_tables([src], tmp_path / "b", _settings(channels=(*base, named)))
    tiny = _lab(tmp_path / "tiny.csv", Angle=0.5 * np.sin(np.arange(300) / 50.0))
    r = import_tables([tiny], tmp_path / "c", _settings())
    assert any("if it is in radians, map it as curvature_rad:rad=Angle" in w for w in r.warnings)
    with pytest.raises(ImportTableError, match="a target is an angle in rad or deg"):
        parse_channel("target", "q:V=Angle")
    with pytest.raises(ImportTableError, match=r"give the unit, e\.g\. fibre1:V=V1"):
        parse_channel("sensor", "fibre1=V1")


def test_rate_must_agree_with_the_timestamps(tmp_path: Path) -> None:
    src = _lab(tmp_path / "lab.csv")
    with pytest.raises(ImportTableError, match=r"i\.e\. 50 Hz, not --rate 85 Hz .*--resample"):
        import_tables([src], tmp_path / "a", _settings(rate_hz=85.0))
    with pytest.raises(ImportTableError, match="more than twice that, resampling would invent"):
        import_tables([src], tmp_path / "b", _settings(rate_hz=200.0, resample=True))
    r = import_tables([src], tmp_path / "c", _settings(rate_hz=25.0, resample=True))
    assert len(r.table) == 150 and "resampled to 150 ticks at 25 Hz" in r.resampled["lab"]


def test_non_finite_and_ambiguous_fields_are_named(tmp_path: Path) -> None:
    v2 = 2 + np.cos(np.arange(300) / 50.0)
    v2[41] = np.nan
    src = _lab(tmp_path / "lab.csv", V2=v2)
    with pytest.raises(ImportTableError, match=r"field 'V2' \(fibre2\) is NaN at row 42"):
        import_tables([src], tmp_path / "a", _settings())
    src = _lab(tmp_path / "ok.csv")
    star = parse_channel("sensor", "fibre1:V=V*")
    with pytest.raises(ImportTableError, match=r"pattern 'V\*' for fibre1 matches V1, V2"):
        import_tables([src], tmp_path / "b", _settings(channels=(star, *_settings().channels[2:])))


def test_version_1_datasets_read_unchanged(tmp_path: Path) -> None:
    """A dataset written before named channels: no ``channels`` in its manifest, the fixed
    five columns in its table (NaN for an absent skin B)."""
    n = 50
    folder = tmp_path / "v1"
    folder.mkdir()
    pd.DataFrame({
        "session": ["s"] * n, "t_s": np.arange(n) / 85.0,
        "pwm_a": np.linspace(0, 1, n, dtype=np.float32), "pwm_b": np.zeros(n, np.float32),
        "skin_a": np.arange(n, dtype=np.float32), "skin_b": np.full(n, np.nan, np.float32),
        "curvature_rad": np.linspace(0, 1, n), "valid": np.ones(n, bool), "split": ["train"] * n,
    }).to_parquet(folder / TABLE_FILE)  # fmt: skip
    (folder / MANIFEST_FILE).write_text(
        json.dumps(
            {
                "name": "v1",
                "rate_hz": 85.0,
                "features": ["pwm_a", "skin_a"],
                "target": "curvature_rad",
                "version": 1,
            }
        )
    )
    _, manifest = read_dataset(folder)
    assert manifest.version == 1 and manifest.channels == LEGACY_CHANNELS
    assert manifest.units(manifest.features) == {"pwm_a": "duty", "skin_a": "ADC counts"}
    assert Manifest.from_json(manifest.to_json()) == manifest


# -- the real recordings (skipped where they are not on this machine) ---------------------------

JUNEDUKE = [
    "--input", "bicep_volume:mL=BicepVolume*", "--input", "tricep_volume:mL=TricepVolume*",
    "--sensor", "bicep_optical:V=BicepOptical*", "--sensor", "tricep_optical:V=TricepOptical*",
    "--target", "curvature_rad:deg=Angle*", "--map", "t_s=Time*",
    "--resample", "--rate", "50", "--max-gap-s", "0.2",
]  # fmt: skip


@pytest.mark.skipif(not REAL.is_dir(), reason="the juneduke recordings are not on this machine")
def test_juneduke_mat_files_import_straight(tmp_path: Path) -> None:
    files = [REAL / "DataSet1.mat", REAL / "DataSet2.mat"]
    proc = skinlearn("dataset", "import", *files, *JUNEDUKE, "--split", "70/7.5/7.5/15",
                     "--out", tmp_path / "chrono")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    table, m = read_dataset(tmp_path / "chrono")
    assert m.counts == {"train": 6489, "alpha": 695, "beta": 695, "test": 1391}
    assert m.settings["fields"][str(files[1])]["curvature_rad"] == "Angle2"
    assert m.units(m.features) == {"bicep_volume": "mL", "tricep_volume": "mL",
                                   "bicep_optical": "V", "tricep_optical": "V"}  # fmt: skip
    deg = np.degrees(table["curvature_rad"].dropna())
    assert -16.3 < deg.min() < -15.5 and 17.0 < deg.max() < 17.8  # the README's ranges
    proc = skinlearn("dataset", "import", *files, *JUNEDUKE, "--split", "70/15/15",
                     "--test", "DataSet2", "--out", tmp_path / "cross")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    _, m = read_dataset(tmp_path / "cross")
    assert m.counts["test"] == 4522 and m.settings["test_sessions"] == ["DataSet2"]
    assert scipy.io.whosmat(files[0])  # a MATLAB v5 file, read by scipy directly


def test_one_default_gap_for_build_and_import() -> None:
    from skinlearn.cli.dataset import MAX_GAP_DEFAULT_S
    from skinlearn.data.importer import MAX_GAP_S

    assert MAX_GAP_DEFAULT_S == MAX_GAP_S == BuildSettings().max_gap_s
