"""The documentation cannot drift: the CLI reference is generated from the Typer app, the rig
TOML reference names every field of the rig config with its default, its examples load, and
the README's links point at files that exist."""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from skinlearn.rig.config import RigConfig
from skinlearn.rig.open import load_rig_config

ROOT = Path(__file__).resolve().parents[1]
CLI_DOC = ROOT / "docs" / "cli.md"
RIG_DOC = ROOT / "docs" / "rig.md"


# --- docs/cli.md ------------------------------------------------------------------------------


def _typer_command() -> list[str]:
    """The typer CLI of this interpreter's environment (the binary beside sys.executable)."""
    exe = Path(sys.executable).with_name("typer.exe" if os.name == "nt" else "typer")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "typer"]


def test_cli_reference_is_generated_from_the_app(tmp_path: Path) -> None:
    out = tmp_path / "cli.md"
    env = {k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "TTY_COMPATIBLE")}
    env.update(COLUMNS="100", TERM="dumb", NO_COLOR="1")  # as `make docs` runs it
    cmd = [*_typer_command(), "--app", "app", "skinlearn.cli", "utils", "docs"]
    subprocess.run(
        [*cmd, "--name", "skinlearn", "--output", str(out)],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    fresh, stored = out.read_text(), CLI_DOC.read_text()
    if fresh != stored:
        diff = "".join(
            list(
                difflib.unified_diff(
                    stored.splitlines(keepends=True),
                    fresh.splitlines(keepends=True),
                    "docs/cli.md",
                    "generated",
                )
            )[:60]
        )
        pytest.fail(f"docs/cli.md is out of date with the CLI: run `make docs`\n{diff}")


# --- docs/rig.md ------------------------------------------------------------------------------


def _tables(obj: Any, path: str = "") -> dict[str, Any]:
    """Every TOML table of a config dataclass instance, by dotted path ('' is the top level)."""
    out = {path: obj}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.update(_tables(value, f"{path}.{f.name}" if path else f.name))
    return out


def _keys(obj: Any) -> dict[str, Any]:
    """The table's own keys (not its sub-tables) and their defaults."""
    return {
        f.name: getattr(obj, f.name)
        for f in dataclasses.fields(obj)
        if not dataclasses.is_dataclass(getattr(obj, f.name))
    }


def _sections(text: str) -> dict[str, list[list[str]]]:
    """Table path → the rows of the reference table(s) under its heading. A heading names its
    tables as `[path]` (several for tables sharing keys); "Top level" is the path ''."""
    sections: dict[str, list[list[str]]] = {}
    current: list[str] = []
    for line in text.splitlines():
        if line.startswith("#"):
            current = re.findall(r"`\[([a-z0-9_.]+)\]`", line)
            if line.lstrip("#").strip().lower() == "top level":
                current = [""]
            for path in current:
                sections.setdefault(path, [])
        elif current and line.startswith("| `"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            for i, path in enumerate(current):
                # key, type, one default per table of the heading, unit, meaning
                sections[path].append([cells[0], cells[2 + i]])
    return sections


def _typed(value: Any) -> Any:
    """A value with its type attached, lists for tuples, so that 1 ≠ 1.0 ≠ true."""
    if isinstance(value, list | tuple):
        return ["list", [_typed(v) for v in value]]
    return [type(value).__name__, value]


def test_rig_reference_lists_every_field_with_its_default() -> None:
    sections = _sections(RIG_DOC.read_text())
    problems = []
    for path, obj in _tables(RigConfig()).items():
        name = f"[{path}]" if path else "the top level"
        if path not in sections:
            problems.append(f"no section for {name}")
            continue
        rows = {cells[0].strip("`"): cells[1] for cells in sections[path]}
        keys = _keys(obj)
        for key, default in keys.items():
            if key not in rows:
                problems.append(f"{name}: `{key}` is not documented")
                continue
            cell = rows[key].strip("`")
            try:
                documented = tomllib.loads(f"v = {cell}")["v"]
            except tomllib.TOMLDecodeError:
                problems.append(f"{name}: `{key}` default {cell!r} is not a TOML value")
                continue
            if _typed(documented) != _typed(default):
                problems.append(f"{name}: `{key}` documented as {cell}, the default is {default!r}")
        for key in sorted(set(rows) - set(keys)):
            problems.append(f"{name}: `{key}` is documented but is not a key of the table")
    if problems:
        pytest.fail("docs/rig.md is out of date with the rig config:\n" + "\n".join(problems))


def test_rig_reference_examples_load(tmp_path: Path) -> None:
    blocks = re.findall(r"^```toml\n(.*?)^```", RIG_DOC.read_text(), re.S | re.M)
    assert len(blocks) >= 2
    kinds = []
    for i, block in enumerate(blocks):
        path = tmp_path / f"example{i}.toml"
        path.write_text(block)
        kinds.append(load_rig_config(path).kind)  # raises ConfigError naming the key
    assert "hardware" in kinds and "sim" in kinds


def test_the_rig_config_template_is_what_the_reference_documents() -> None:
    """`skinlearn rig config` prints the defaults the reference states (same source)."""
    from typer.testing import CliRunner

    from skinlearn.cli import app

    result = CliRunner().invoke(app, ["rig", "config"])
    assert result.exit_code == 0, result.output
    template = tomllib.loads(result.output)
    sections = _sections(RIG_DOC.read_text())
    for table in ("", "skin", "valves", "mocap"):
        values = template if not table else template[table]
        documented = {cells[0].strip("`") for cells in sections[table]}
        assert {k for k, v in values.items() if not isinstance(v, dict)} == documented


# --- links ------------------------------------------------------------------------------------


def _anchors(markdown: str) -> set[str]:
    """GitHub's anchors for a page's headings ("## 8. Building and flashing" →
    "8-building-and-flashing")."""
    headings = re.findall(r"^#+ (.+)$", markdown, re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("doc", ["README.md", "docs/rig.md", "docs/hardware.md"])
def test_relative_links_resolve(doc: str) -> None:
    path = ROOT / doc
    broken = []
    for target, anchor in re.findall(r"\]\(([^)#\s]+)(?:#([^)\s]*))?\)", path.read_text()):
        if "://" in target:
            continue
        linked = path.parent / target
        if not linked.exists():
            broken.append(target)
        elif anchor and linked.suffix == ".md" and anchor not in _anchors(linked.read_text()):
            broken.append(f"{target}#{anchor}")
    assert not broken, f"{doc} links to missing files or headings: {broken}"
