"""The Foxglove layout of ``redlink view``, built with the Foxglove SDK's layout model
(``foxglove.layouts``), and shipped as ``docs/foxglove/redlink-layout.json``.

    python -m redlink_nodes.foxglove_layout [-o docs/foxglove/redlink-layout.json]

A 3D panel (the scene ``/redlink/scene`` seen from above, following the ``world`` frame)
beside plots of the view's JSON channels: w and w_p, τ, the tracking error, the joint
torques and the resolver's status (the fields are docs/interfaces.md, "Foxglove view").
tests/unit/test_foxglove_layout.py keeps the shipped file equal to :func:`layout_json`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

SHIPPED = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "redlink-layout.json"

#: (panel title, [(message path, label), ...]) of each plot.
PLOTS = (
    ("Manipulability", [("/redlink/resolver.w", "w (m²)"), ("/redlink/resolver.w_p", "w_p")]),
    ("Transmission index", [("/redlink/resolver.tau", "τ")]),
    ("Tracking error", [("/redlink/tracking.position_error", "|x - x_d| (m)"),
                        ("/redlink/torques.joint_error_max", "max |q_d - q| (rad)")]),
    ("Joint torques (N·m)", [("/redlink/torques.torque[:]", "τ_i")]),
    ("Resolver status", [("/redlink/resolver.status", "status (0 ok)"),
                         ("/redlink/resolver.condition_number", "condition number")]),
)


def layout():
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(title="Arm", config=fl.ThreeDeeConfig(
        follow_tf="world",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=1.5, phi=0.0, theta_offset=0.0,
                                            target=(0.0, 0.0, 0.0)),
        topics={"/redlink/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    plots = [fl.SplitItem(content=fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, enabled=True, timestamp_method="receiveTime")
               for path, label in series],
        show_legend=True, legend_display="floating", x_axis_val="timestamp", is_synced=True)))
        for title, series in PLOTS]
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=plots))]))


def layout_json() -> str:
    """The layout as the shipped file holds it (indented, one trailing newline)."""
    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default=str(SHIPPED), help="where to write (default: %(default)s)")
    args = parser.parse_args(argv)
    Path(args.output).write_text(layout_json(), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
