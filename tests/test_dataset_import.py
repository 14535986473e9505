"""``skinlearn dataset import``: CSV, Parquet and MATLAB tables with a column mapping."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io
from installed_cli import error_line, skinlearn

from skinlearn.data.importer import ImportSettings, ImportTableError, import_tables, parse_map
from skinlearn.data.schema import FEATURES_BI, FEATURES_UNI
from skinlearn.data.table import read_dataset

RATE = 50.0
N = 200


def lab_table(n: int = N, seed: int = 0) -> pd.DataFrame:
    """A lab's own recording: time in s, PWM in %, strain in counts, angle in degrees."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    return pd.DataFrame(
        {
            "Time": t,
            "PWM1": np.round(rng.uniform(0, 100, n), 2),
            "Strain1": rng.integers(400, 700, n),
            "Angle": 30 * np.sin(t),
        }
    )


UNI_MAP = {"t_s": "Time", "pwm_a": "PWM1", "skin_a": "Strain1", "curvature_deg": "Angle"}


def settings(**kw: object) -> ImportSettings:
    args: dict[str, object] = {"mapping": UNI_MAP, "rate_hz": RATE, "pwm_scale": 100.0}
    args.update(kw)
    return ImportSettings(**args)  # type: ignore[arg-type]


def check_values(folder: Path, src: pd.DataFrame) -> None:
    table, manifest = read_dataset(folder)
    assert len(table) == len(src)
    np.testing.assert_allclose(table["t_s"], src["Time"] - src["Time"].iloc[0])
    np.testing.assert_allclose(table["pwm_a"], src["PWM1"] / 100, rtol=1e-6)
    np.testing.assert_array_equal(table["skin_a"], src["Strain1"].astype(np.float32))
    np.testing.assert_allclose(table["curvature_rad"], np.radians(src["Angle"]), rtol=1e-12)
    assert "pwm_b" not in table and "skin_b" not in table  # only what was mapped
    assert manifest.features == FEATURES_UNI and manifest.rate_hz == RATE
    # split like a build: 200 → 140 / 30 / 30, contiguous
    assert table["split"].tolist() == ["train"] * 140 + ["alpha"] * 30 + ["beta"] * 30
    assert manifest.counts == {"train": 140, "alpha": 30, "beta": 30, "test": 0}


def test_import_csv(tmp_path: Path) -> None:
    src = lab_table()
    src.to_csv(tmp_path / "run1.csv", index=False)
    r = import_tables([tmp_path / "run1.csv"], tmp_path / "ds", settings())
    check_values(tmp_path / "ds", src)
    assert r.manifest.sources[0].session == "run1"
    assert r.manifest.settings["map"] == UNI_MAP


def test_import_semicolon_csv_without_time(tmp_path: Path) -> None:
    src = lab_table(20)
    src.to_csv(tmp_path / "eu.csv", index=False, sep=";")
    mapping = {"pwm_a": "PWM1", "skin_a": "Strain1", "curvature_deg": "Angle"}
    import_tables([tmp_path / "eu.csv"], tmp_path / "ds", settings(mapping=mapping))
    table, _ = read_dataset(tmp_path / "ds")
    np.testing.assert_allclose(table["t_s"], np.arange(20) / RATE)  # row / rate
    np.testing.assert_allclose(table["pwm_a"], src["PWM1"] / 100, rtol=1e-6)


def test_import_parquet_with_sessions_and_test(tmp_path: Path) -> None:
    a, b = lab_table(100, 1), lab_table(60, 2)
    both = pd.concat([a.assign(Run="a"), b.assign(Run="b")], ignore_index=True)
    both["Angle"] = np.radians(both["Angle"])
    both.loc[5, "Angle"] = np.nan  # mocap lost at one row
    both.to_parquet(tmp_path / "lab.parquet")
    mapping = {**UNI_MAP, "curvature_rad": "Angle", "session": "Run"}
    del mapping["curvature_deg"]
    r = import_tables(
        [tmp_path / "lab.parquet"], tmp_path / "ds", settings(mapping=mapping, test=("lab-b",))
    )
    table, manifest = read_dataset(tmp_path / "ds")
    assert [s.session for s in manifest.sources] == ["lab-a", "lab-b"]
    assert manifest.counts == {"train": 70, "alpha": 15, "beta": 15, "test": 60}
    assert table.loc[5, "valid"] == False  # noqa: E712
    assert math.isnan(table.loc[5, "curvature_rad"])
    assert manifest.invalid == 1
    # each session's time restarts at 0
    assert table.loc[table["session"] == "lab-b", "t_s"].iloc[0] == 0.0
    assert r.manifest.settings["test_sessions"] == ["lab-b"]


def test_import_mat_struct_vectors_and_matrix_columns(tmp_path: Path) -> None:
    src = lab_table()
    scipy.io.savemat(
        tmp_path / "old.mat",
        {
            "exp": {"Time": src["Time"].to_numpy(), "Angle": src["Angle"].to_numpy()},
            "PWM": np.column_stack([src["PWM1"], np.zeros(N)]),  # A and B in one matrix
            "Strain1": src["Strain1"].to_numpy()[:, None],  # a column vector
        },
    )
    # curvature: a field of the file's only struct, by its bare name
    mapping = parse_map(
        ["t_s=exp.Time", "pwm_a=PWM(:,1),pwm_b=PWM(:,2)", "skin_a=Strain1", "curvature_deg=Angle"]
    )
    assert mapping["pwm_b"] == "PWM(:,2)"
    import_tables([tmp_path / "old.mat"], tmp_path / "ds", settings(mapping=mapping))
    table, manifest = read_dataset(tmp_path / "ds")
    np.testing.assert_allclose(table["pwm_a"], src["PWM1"] / 100, rtol=1e-6)
    assert (table["pwm_b"] == 0).all()
    np.testing.assert_allclose(table["curvature_rad"], np.radians(src["Angle"]))
    assert manifest.features == FEATURES_UNI  # B never commanded


def test_import_mat_struct_array_bi(tmp_path: Path) -> None:
    src = lab_table(30)
    rows = [
        {"PWM1": p / 100, "PWM2": 0.5, "S1": s, "S2": 500.0, "Angle": q}
        for p, s, q in zip(src["PWM1"], src["Strain1"], src["Angle"], strict=True)
    ]
    records = np.empty(len(rows), dtype=object)  # what table2struct(T) saves
    records[:] = rows
    scipy.io.savemat(tmp_path / "rows.mat", {"T": records})
    mapping = parse_map(["pwm_a=T.PWM1,pwm_b=T.PWM2,skin_a=T.S1,skin_b=T.S2,curvature_deg=T.Angle"])
    import_tables([tmp_path / "rows.mat"], tmp_path / "ds", settings(mapping=mapping, pwm_scale=1))
    table, manifest = read_dataset(tmp_path / "ds")
    assert manifest.features == FEATURES_BI
    np.testing.assert_allclose(table["skin_a"], src["Strain1"])
    assert (table["skin_b"] == 500).all()


def test_mistyped_and_missing_fields_are_named(tmp_path: Path) -> None:
    lab_table().to_csv(tmp_path / "run.csv", index=False)
    bad = {**UNI_MAP, "skin_a": "Strian1"}
    with pytest.raises(ImportTableError) as e:
        import_tables([tmp_path / "run.csv"], tmp_path / "ds", settings(mapping=bad))
    message = str(e.value)
    assert "no field 'Strian1' for skin_a (did you mean 'Strain1'?)" in message
    assert "fields: Time, PWM1, Strain1, Angle" in message
    with pytest.raises(ImportTableError, match=r"nothing mapped to a sensor \(--sensor"):
        settings(mapping=parse_map(["pwm_a=PWM1", "curvature_deg=Angle"]))
    with pytest.raises(ImportTableError, match=r"nothing mapped to a target \(--target"):
        settings(mapping=parse_map(["pwm_a=PWM1", "skin_a=Strain1"]))
    # any skin name is a sensor channel now (issue 14: a seven-sensor recording)
    assert parse_map(["pwm_a=PWM1,skin_a=S,curvature_rad=Q,skin_c=X"])["skin_c"] == "X"
    with pytest.raises(ImportTableError, match=r"unknown column 'skn_c' \(did you mean 'skin_a'"):
        parse_map(["pwm_a=PWM1,skin_a=S,curvature_rad=Q,skn_c=X"])
    with pytest.raises(ImportTableError, match="expected COLUMN=FIELD"):
        parse_map(["pwm_a:PWM1"])
    with pytest.raises(ImportTableError, match="not both"):
        parse_map(["pwm_a=P,skin_a=S,curvature_rad=Q,curvature_deg=D"])
    scipy.io.savemat(tmp_path / "m.mat", {"M": np.ones((N, 2))})
    with pytest.raises(ImportTableError, match=r"M has shape \(200, 2\): no column 3 for skin_a"):
        mapping = {"pwm_a": "M(:,1)", "skin_a": "M(:,3)", "curvature_rad": "M(:,2)"}
        import_tables([tmp_path / "m.mat"], tmp_path / "ds", settings(mapping=mapping))


def test_bad_values_are_named(tmp_path: Path) -> None:
    src = lab_table(10).astype({"Strain1": object})
    src.loc[3, "Strain1"] = "n/a?"
    src.to_csv(tmp_path / "text.csv", index=False)
    with pytest.raises(ImportTableError, match=r"'Strain1' \(skin_a\) is not numeric: row 4"):
        import_tables([tmp_path / "text.csv"], tmp_path / "ds", settings())
    src = lab_table(10)
    src.loc[2, "PWM1"] = np.nan
    src.to_csv(tmp_path / "gap.csv", index=False)
    with pytest.raises(ImportTableError, match=r"'PWM1' \(pwm_a\) is NaN at row 3"):
        import_tables([tmp_path / "gap.csv"], tmp_path / "ds", settings())
    lab_table(10).to_csv(tmp_path / "pct.csv", index=False)
    with pytest.raises(ImportTableError, match=r"within \[0, 1\]; pass --pwm-scale 100"):
        import_tables([tmp_path / "pct.csv"], tmp_path / "ds", settings(pwm_scale=1.0))
    with pytest.raises(ImportTableError, match=r"i\.e\. 50 Hz, not --rate 85 Hz"):
        import_tables([tmp_path / "pct.csv"], tmp_path / "ds", settings(rate_hz=85.0))


def test_unreadable_files(tmp_path: Path) -> None:
    (tmp_path / "x.xlsx").write_bytes(b"PK")
    with pytest.raises(ImportTableError, match=r"unsupported file type \.xlsx"):
        import_tables([tmp_path / "x.xlsx"], tmp_path / "ds", settings())
    (tmp_path / "e.csv").touch()
    with pytest.raises(ImportTableError, match="empty file"):
        import_tables([tmp_path / "e.csv"], tmp_path / "ds", settings())
    # a v7.3 file's 128-byte header: text, subsystem offset, version 0x0200, endian mark
    header = b"MATLAB 7.3 MAT-file, HDF5 schema 1.00 .".ljust(116) + bytes(8) + b"\x00\x02IM"
    (tmp_path / "h5.mat").write_bytes(header + bytes(512))
    with pytest.raises(ImportTableError, match=r"h5\.mat: a MATLAB v7\.3 \(HDF5\) file"):
        import_tables([tmp_path / "h5.mat"], tmp_path / "ds", settings())
    (tmp_path / "junk.mat").write_bytes(b"hello" * 50)
    with pytest.raises(ImportTableError, match=r"junk\.mat: not a readable MATLAB \.mat file"):
        import_tables([tmp_path / "junk.mat"], tmp_path / "ds", settings())
    (tmp_path / "p.parquet").write_bytes(b"not parquet")
    with pytest.raises(ImportTableError, match="not a readable Parquet file"):
        import_tables([tmp_path / "p.parquet"], tmp_path / "ds", settings())
    with pytest.raises(ImportTableError, match="no such file"):
        import_tables([tmp_path / "none.csv"], tmp_path / "ds", settings())


# -- through the installed command (issue 13: defects 7 and 10) ------------------------------

CLI_MAP = ["--map", "t_s=Time,pwm_a=PWM1,skin_a=Strain1,curvature_deg=Angle", "--rate", "50",
           "--pwm-scale", "100"]  # fmt: skip


def test_cli_refuses_an_infinite_skin_value_by_name(tmp_path: Path) -> None:
    src = lab_table()
    src["Strain1"] = src["Strain1"].astype(float)
    src.loc[5, "Strain1"] = np.inf
    src.to_csv(tmp_path / "run1.csv", index=False)
    proc = skinlearn("dataset", "import", tmp_path / "run1.csv", *CLI_MAP, "--out", tmp_path / "d")
    line = error_line(proc)
    assert "run1.csv" in line and "'Strain1' (skin_a) is inf at row 6" in line, line
    assert "np.float64" not in line  # the value as the file has it, not numpy's repr
    assert not (tmp_path / "d").exists()


def test_cli_bi_features_need_pwm_b(tmp_path: Path) -> None:
    src = lab_table()
    src["Strain2"] = src["Strain1"] + 10
    src.to_csv(tmp_path / "run1.csv", index=False)
    proc = skinlearn(
        "dataset", "import", tmp_path / "run1.csv", *CLI_MAP, "--map", "skin_b=Strain2",
        "--features", "bi", "--out", tmp_path / "d",
    )  # fmt: skip
    line = error_line(proc)
    assert "--features bi needs pwm_b" in line and "--map pwm_b=FIELD" in line
    assert not (tmp_path / "d").exists()


def test_cli_warns_once_when_a_mapped_skin_b_is_not_a_feature(tmp_path: Path) -> None:
    src = lab_table()
    src["Strain2"] = src["Strain1"] + 10
    src.to_csv(tmp_path / "run1.csv", index=False)
    proc = skinlearn(
        "dataset", "import", tmp_path / "run1.csv", *CLI_MAP, "--map", "skin_b=Strain2",
        "--features", "uni", "--out", tmp_path / "d",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1, proc.stderr
    assert "skin_b (Strain2)" in warnings[0] and "--features uni" in warnings[0]
    table, manifest = read_dataset(tmp_path / "d")
    assert manifest.features == FEATURES_UNI
    np.testing.assert_array_equal(table["skin_b"], (src["Strain2"]).astype(np.float32))
    assert manifest.settings["warnings"] == [warnings[0].split("warning: ", 1)[1]]
