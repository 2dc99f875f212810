"""The Foxglove layout of a teleop recording or live view (``configs/foxglove/teleop.json``, docs/foxglove.md).

A 3D panel in the z-up ``world`` frame with the human hand's bones, its points and the robot hand
(``/robot_description`` drawn in the poses of ``/robot/transforms``), beside the colour image, the
pipeline's stage times and the robot bridge's status. Built with foxglove-sdk's ``foxglove.layouts``
so that the file follows Foxglove's own schema; ``python -m teleop.foxglove_layout`` rewrites it and
tests/test_robot_transforms.py checks that the shipped file is what this module builds.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

LAYOUT_PATH = Path(__file__).resolve().parents[1] / "configs" / "foxglove" / "teleop.json"


def layout() -> dict:
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(
        title="hands: human and robot",
        config=fl.ThreeDeeConfig(
            follow_tf="world",
            follow_mode="follow-pose",
            camera_state=fl.ThreeDeeCameraState(distance=0.8, perspective=True, phi=55.0, theta_offset=180.0,
                                                target_offset=(0.5, -0.12, 0.0), fovy=45.0, near=0.01, far=50.0),
            topics={
                "/robot_description": fl.BaseRendererUrdfTopicSettings(visible=True, display_mode="auto",
                                                                       fallback_color="#7f8faa"),
                "/hand/points": fl.BaseRendererPointCloudTopicSettings(visible=True, point_size=2.0,
                                                                       color_mode="flat", flat_color="#e2b796"),
            },
            layers={"grid": fl.BaseRendererGridLayerSettings(frame_id="world", size=2.0, divisions=20)},
        ),
    )
    image = fl.ImagePanel(title="colour", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic="/camera/color", calibration_topic="/camera/calibration")))
    timing = fl.PlotPanel(title="stage times (ms)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/pipeline/timing.total_ms", label="frame → command"),
        fl.PlotSeries(value="/pipeline/timing.track_ms", label="track"),
        fl.PlotSeries(value="/pipeline/timing.retarget_ms", label="retarget"),
    ]))
    status = fl.RawMessagesPanel(title="robot status", config=fl.RawMessagesConfig(topic_path="/robot/status"))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=image), fl.SplitItem(proportion=1, content=timing),
        fl.SplitItem(proportion=1, content=status)])
    content = fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=2, content=three_d),
                                                        fl.SplitItem(proportion=1, content=right)])
    return json.loads(fl.Layout(content=content).to_json())


def layout_text() -> str:
    return json.dumps(layout(), indent=2) + "\n"


def write_layout(path: str | Path = LAYOUT_PATH) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(layout_text())
    return path


if __name__ == "__main__":
    print(write_layout(*sys.argv[1:2]))
