"""The Foxglove layout of a session: ``docs/foxglove/skinlearn-layout.json``, built here.

Every panel names its topics and fields through the topic definitions
(:mod:`skinlearn.record.schema`, :mod:`skinlearn.control.schema`, the live scene), so a renamed
field fails here rather than leaving an empty plot. The same topic names are in a session file,
so the layout shows a live session (``--live``) and a recorded file alike; ``docs/live.md``
says what each panel shows. ``make docs`` rewrites the JSON; ``tests/test_live.py`` checks it
is up to date.

    python -m skinlearn.cli.layout > docs/foxglove/skinlearn-layout.json
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from skinlearn.control.schema import CONTROL
from skinlearn.record import schema
from skinlearn.record.live import ARCS, FRAME_ID, SCENE_TOPIC

LAYOUT_PATH = Path("docs/foxglove/skinlearn-layout.json")
POSE_BODIES = ("base", "tip")  # the rig TOML's default rigid-body names (mocap.base_body, …)


def _path(topic: schema.Topic, field: str, index: int | None = None) -> str:
    """``/topic.field[index]`` for a field the topic's message has (else a KeyError)."""
    if field not in topic.fields:
        raise KeyError(f"{topic.name} has no field {field!r} (fields: {', '.join(topic.fields)})")
    return f"{topic.name}.{field}" + (f"[{index}]" if index is not None else "")


def _hex(rgb: tuple[float, float, float]) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


def layout() -> Any:
    """The layout (a ``foxglove.layouts.Layout``): the 3D shape on the left, the plots on the
    right — strain, PWM, curvature (estimate, mocap, reference, truth), Θ̂, tick lateness."""
    import foxglove.layouts as fl

    def plot(title: str, y_label: str, series: list[tuple[str, str, str | None]]) -> Any:
        paths = [fl.PlotSeries(value=v, label=label, color=color) for v, label, color in series]
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(paths=paths, show_legend=True, y_axis_label=y_label),
        )

    strain = plot("skin strain (raw ADC)", "ADC counts", [
        (_path(schema.SKIN, "adc", i), f"skin {c}", None) for i, c in enumerate("AB")
    ])  # fmt: skip
    pwm = plot("PWM duty sent", "duty", [
        (_path(schema.PWM, "duty", i), f"compartment {c}", None) for i, c in enumerate("AB")
    ])  # fmt: skip
    curvature = plot("degree of curvature", "rad", [
        (_path(CONTROL, "q_hat_rad", 0), "estimate q̂", _hex(ARCS["estimate"])),
        (_path(schema.CURVATURE, "curvature_rad"), "mocap", _hex(ARCS["mocap"])),
        (_path(CONTROL, "q_ref_rad", 0), "reference q_d", _hex(ARCS["reference"])),
        (_path(schema.TRUTH, "curvature_rad"), "twin truth", _hex(ARCS["truth"])),
    ])  # fmt: skip
    theta = plot("Θ̂ = [m·L², K, D]", "Θ̂", [
        (_path(CONTROL, "theta", i), name, None)
        for i, name in enumerate(("m·L² (kg·m²)", "K (N·m/rad)", "D (N·m·s/rad)"))
    ])  # fmt: skip
    lateness = plot("tick lateness", "ns", [
        (_path(schema.TICK, "late_ns"), "late (start − scheduled)", None),
    ])  # fmt: skip
    topics: dict[str, Any] = {
        SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        **{
            schema.pose_topic(b).name: fl.BaseRendererPoseTopicSettings(
                visible=True, type="axis", axis_scale=0.5
            )
            for b in POSE_BODIES
        },
    }
    shape = fl.ThreeDeePanel(
        title="shape in the mocap frame",
        config=fl.ThreeDeeConfig(follow_tf=FRAME_ID, topics=topics),
    )

    def column(*panels: Any) -> Any:
        return fl.SplitContainer(
            direction="column", items=[fl.SplitItem(proportion=1, content=p) for p in panels]
        )

    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=1, content=column(shape, lateness)),
                fl.SplitItem(proportion=1, content=column(strain, pwm)),
                fl.SplitItem(proportion=1, content=column(curvature, theta)),
            ],
        )
    )


def layout_json() -> str:
    """The layout file's text (indented, one trailing newline)."""
    import json

    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"


def layout_topics(text: str) -> set[str]:
    """The topics a layout file's panels read: plot series paths and the 3D panel's topics."""
    import json

    topics: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if node.get("panelType") == "Plot":
                for p in node["config"]["paths"]:
                    topics.add(p["value"].split(".")[0])
            elif node.get("panelType") == "ThreeDee":
                topics.update(node["config"]["topics"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(json.loads(text))
    return topics


if __name__ == "__main__":
    sys.stdout.write(layout_json())
