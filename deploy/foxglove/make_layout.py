"""Builds ``microrig-layout.json`` (next to this file) with foxglove-sdk's typed layout model
(``foxglove.layouts``), so the file is Foxglove's own layout format, not hand-written JSON.

    .venv/bin/python deploy/foxglove/make_layout.py          # rewrite the layout
    .venv/bin/python deploy/foxglove/make_layout.py --check  # exit 1 if the file is stale

Panels: the 3-D scene (``/scene`` in frame ``rig``), the two cameras of the default rig (``i``,
``j``) with the detected ends (``/camera/<name>/ends``) drawn on them, the closest distance with
the repulsion margin, one plot per force (u_a, u_r, u_s, u_d), the mode over time and the events.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

HERE = Path(__file__).resolve().parent
LAYOUT_PATH = HERE / "microrig-layout.json"
CAMERAS = ("i", "j")  # daemon/default_config.toml's [cameras.*]
FORCES = (("u_a", "attraction"), ("u_r", "repulsion"), ("u_s", "stuck"), ("u_d", "detach"))
AXES = (("x", "#4e79a7"), ("y", "#f28e2b"), ("z", "#59a14f"))


def _split(direction: str, *items: tuple[float, object]) -> fl.SplitContainer:
    return fl.SplitContainer(direction=direction,  # type: ignore[arg-type]
                             items=[fl.SplitItem(proportion=p, content=c) for p, c in items])  # type: ignore[arg-type]


def _scene() -> fl.ThreeDeePanel:
    return fl.ThreeDeePanel(title="rig (m)", config=fl.ThreeDeeConfig(
        follow_tf="rig",
        # The parts are ~1 mm: start the view a few cm away, not at Foxglove's default 20 m.
        camera_state=fl.ThreeDeeCameraState(distance=0.015, perspective=True, phi=60.0, theta_offset=45.0,
                                            target=(0.0, 0.0, 0.0), near=1e-4, far=10.0),
        topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True, show_outlines=True)},
    ))


def _camera(name: str) -> fl.ImagePanel:
    mode = fl.ImageModeConfig(
        image_topic=f"/camera/{name}/image",
        annotations={f"/camera/{name}/ends": fl.ImageAnnotationSettings(visible=True)},
    )
    return fl.ImagePanel(title=f"camera {name} (detected ends)", config=fl.ImageConfig(image_mode=mode))


def _distance() -> fl.PlotPanel:
    return fl.PlotPanel(title="closest distance and margin r (m)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/microrig/distance.min_distance_m", label="closest distance", color="#4e79a7"),
        fl.PlotSeries(value="/microrig/distance.margin_m", label="margin r", color="#e15759",
                      line_style="dashed"),
    ], min_y_value=0.0))


def _force(key: str, label: str) -> fl.PlotPanel:
    return fl.PlotPanel(title=f"{key} {label} (m/s)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"/microrig/forces.{key}.{axis}", label=axis, color=color) for axis, color in AXES
    ]))


def _mode() -> fl.StateTransitionsPanel:
    return fl.StateTransitionsPanel(title="mode", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="/microrig/forces.mode", label="mode"),
    ]))


def _events() -> fl.LogPanel:
    return fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/log", show_name=False))


def build() -> fl.Layout:
    views = _split("column", (2.0, _scene()), (1.5, _split("row", *((1.0, _camera(c)) for c in CAMERAS))))
    plots = _split("column", (1.0, _distance()), *((1.0, _force(k, label)) for k, label in FORCES),
                   (0.6, _mode()), (1.0, _events()))
    return fl.Layout(content=_split("row", (3.0, views), (2.0, plots)))


def render() -> str:
    return json.dumps(json.loads(build().to_json()), indent=2, sort_keys=True) + "\n"


def main(argv: list[str]) -> int:
    text = render()
    if "--check" in argv:
        if not LAYOUT_PATH.is_file() or LAYOUT_PATH.read_text() != text:
            print(f"{LAYOUT_PATH} is stale: run {Path(__file__).name} to rewrite it", file=sys.stderr)
            return 1
        return 0
    LAYOUT_PATH.write_text(text)
    print(f"wrote {LAYOUT_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
