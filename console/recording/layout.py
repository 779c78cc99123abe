"""The Foxglove layout of docs/foxglove-layout.json (issue 21 item 7): a recording (or the
live ``serve --foxglove`` stream) opens with the map, the scan, the path, the DW fan, the
tracks and the hull in a north-up 3D panel, and plots of speed, heading, cross-track error and
the chosen DW candidate's score terms beside it, the log below.

Built with foxglove-sdk's layout types (``foxglove.layouts``, extra ``foxglove``); rewrite the
file after a change with ``python -m console.recording.layout > docs/foxglove-layout.json``
(tests/test_foxglove.py checks that the file is what this builds, and that every topic and
field it plots is in a recording).
"""

from __future__ import annotations

import json
from typing import Any

__all__ = ["PLOTS", "SCENE_TOPICS", "foxglove_layout"]

SCENE_TOPICS = ("/map", "/scan", "/path", "/scene", "/pose/fused", "/pose/truth")
"""Shown in the 3D panel, in the ``viewer`` frame (x east, y north, z up)."""

PLOTS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("speed [m/s]", (("/velocity.speed", "speed"), ("/cmd/velocity.speed", "commanded"))),
    ("heading [rad]", (("/velocity.course", "course"), ("/cmd/velocity.heading_d", "ψ_d"))),
    ("cross-track error [m]", (("/cmd/velocity.los.cross_track_m", "cross-track"),)),
    ("DW: chosen candidate", (("/dw.chosen.score", "score"),
                              ("/dw.chosen.heading_term", "α·heading"),
                              ("/dw.chosen.dist_term", "β·dist"),
                              ("/dw.chosen.speed_term", "γ·speed"),
                              ("/dw.chosen.colregs_term", "COLREGS"))),
)
"""(title, ((message path, label), ...)) of each plot."""


def foxglove_layout() -> dict[str, Any]:
    """The layout as a JSON-ready dict (needs foxglove-sdk)."""
    import foxglove.layouts as fl

    topics: dict[str, Any] = {
        "/map": fl.BaseRendererGridTopicSettings(visible=True, color_mode="colormap",
                                                 color_field="occupancy", color_map="turbo",
                                                 min_value=-1, max_value=100,
                                                 explicit_alpha=0.6, draw_behind=True),
        "/scan": fl.BaseRendererLaserScanTopicSettings(visible=True, point_size=4,
                                                       color_mode="flat",
                                                       flat_color="#ff3030"),
        "/path": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/pose/fused": fl.BaseRendererPoseTopicSettings(visible=True, type="arrow",
                                                        color="#2060ff"),
        "/pose/truth": fl.BaseRendererPoseTopicSettings(visible=False, type="arrow",
                                                        color="#20c040"),
    }
    map3d = fl.ThreeDeePanel(title="basin (north up)", config=fl.ThreeDeeConfig(
        follow_tf="viewer", fixed_frame="viewer", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=12.0, phi=0.0,
                                            theta_offset=0.0, target=(3.0, 4.0, 0.0)),
        topics=topics))
    plots = [fl.SplitItem(content=fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=p, label=label, enabled=True) for p, label in series],
        show_legend=True, show_plot_values_in_legend=True, is_synced=True,
        y_axis_label=title)))
        for title, series in PLOTS]
    log = fl.SplitItem(content=fl.LogPanel(title="events", config=fl.LogConfig(
        topic_to_render="/log")))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=map3d),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column",
                                                             items=plots + [log])),
    ]))
    return json.loads(layout.to_json())


if __name__ == "__main__":  # pragma: no cover - writes the docs file
    print(json.dumps(foxglove_layout(), indent=1, ensure_ascii=False))
