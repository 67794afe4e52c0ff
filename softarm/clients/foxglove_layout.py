"""The Foxglove layout shipped as ``config/foxglove/softarm.layout.json``, built with the SDK's layout types
so it stays a valid layout: the 3-D scene, the C-obstacle slice, the supervisor log, and plots of F_R,
stiffness, distance and contact. ``softarm foxglove --write-layout FILE`` writes it; a test checks that the
shipped file is what this code builds and that every topic it names is one the converter produces."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from softarm.clients.foxglove_topics import POINTS, SAFETY, SCENE, SLICE, SUPERVISOR

SHIPPED = Path(__file__).resolve().parents[2] / "config" / "foxglove" / "softarm.layout.json"


def build_layout() -> dict[str, Any]:
    """The layout as a JSON-able dict (needs foxglove-sdk)."""
    import foxglove.layouts as fl

    def plot(title: str, series: list[tuple[str, str]], ylabel: str) -> Any:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"{SAFETY}.{path}", label=label, enabled=True, show_line=True)
                   for path, label in series],
            show_legend=True, legend_display="top", y_axis_label=ylabel, x_axis_val="timestamp",
            following_view_width=30.0))

    scene = fl.ThreeDeePanel(title="arm, reference (ghost), bodies and seen points", config=fl.ThreeDeeConfig(
        fixed_frame="world", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=2.2, perspective=True, phi=75.0, theta_offset=0.0,
                                            target=(0.25, 0.0, 0.35)),
        topics={SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                POINTS: fl.BaseRendererPointCloudTopicSettings(
                    visible=True, point_size=3.0, color_mode="colormap", color_field="distance",
                    color_map="turbo")}))
    image = fl.ImagePanel(title="C-obstacle, q1 (up) x q2 (right) at the current q3: red occupied, grey hidden, "
                                "cyan q, green q_ref",
                          config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=SLICE)))
    log = fl.LogPanel(title="supervisor", config=fl.LogConfig(topic_to_render=SUPERVISOR, show_level=True,
                                                              show_time=True))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=plot("repulsive C-Force F_R (Nm)", [("f_r_norm_nm", "|F_R| (Nm)"),
                                                                 ("f_r[0]", "F_R joint 1"), ("f_r[1]", "F_R joint 2"),
                                                                 ("f_r[2]", "F_R joint 3")], "Nm")),
        fl.SplitItem(content=plot("stiffness (% of MAX)", [("stiffness_pct[0]", "joint 1"),
                                                          ("stiffness_pct[1]", "joint 2"),
                                                          ("stiffness_pct[2]", "joint 3")], "%")),
        fl.SplitItem(content=plot("distance to obstacles (m)", [("min_distance_m", "perceived min distance"),
                                                               ("separation_m", "separation from the nearest body"),
                                                               ("dynamic_distance_m", "nearest moving obstacle"),
                                                               ("truth_clearance_m", "true clearance (sim)")],
                                  "m")),
        fl.SplitItem(content=plot("approach speed of the nearest body (m/s, > 0 closing)",
                                  [("approach_mps", "approach speed")], "m/s")),
        fl.SplitItem(content=plot("contact (sim truth, N)", [("truth_contact_force_n", "peak contact force")],
                                  "N")),
    ])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2.0, content=scene),
        fl.SplitItem(proportion=1.0, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1.2, content=image), fl.SplitItem(proportion=1.0, content=log)])),
        fl.SplitItem(proportion=1.4, content=plots),
    ]))
    doc: dict[str, Any] = json.loads(layout.to_json())
    return doc


def layout_json() -> str:
    return json.dumps(build_layout(), indent=2, sort_keys=True) + "\n"


def topics_in(doc: Any) -> set[str]:
    """Every topic a layout refers to (image, log, 3-D topics and the topic part of plot paths)."""
    out: set[str] = set()

    def walk(x: Any, key: str = "") -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                if k == "topics" and isinstance(v, dict):
                    out.update(v)
                walk(v, k)
        elif isinstance(x, list):
            for v in x:
                walk(v, key)
        elif isinstance(x, str) and key in ("imageTopic", "topicToRender"):
            out.add(x)
        elif isinstance(x, str) and key == "value" and x.startswith("/"):
            out.add(x.split(".", 1)[0])

    walk(doc)
    return out
