"""Ball sorting in Rerun: ramps, bins and stations from the side, balls in their colours."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr

from world_sim.tasks.ballsort import world as bs
from world_sim.world import Changed

__all__ = ["BallSortDrawing"]

BALL_COLOURS = {
    "red": (220, 50, 47),
    "yellow": (232, 196, 32),
    "blue": (38, 100, 220),
    "green": (50, 160, 70),
    "purple": (140, 60, 170),
}
UNKNOWN_COLOUR = (160, 160, 160)
RAMP_COLOUR = (200, 200, 200)
BIN_COLOUR = (150, 150, 170)


def _rgba(rgb: tuple[int, int, int]) -> int:
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


_PACKED = {name: _rgba(rgb) for name, rgb in BALL_COLOURS.items()}
_PACKED_UNKNOWN = _rgba(UNKNOWN_COLOUR)


def _packed(name: Any) -> int:
    """0xRRGGBBAA of a ball colour name (numpy arrays of these log fastest)."""
    return _PACKED.get(name, _PACKED_UNKNOWN) if isinstance(name, str) else _PACKED_UNKNOWN


def _xy(p: Any) -> tuple[float, float]:
    """A world point (y up) in the 2D view's coordinates (y down)."""
    return (float(p[0]), -float(p[1]))


class BallSortDrawing:
    """Draws ball-sorting snapshots (world_sim.world.Drawing)."""

    def __init__(self, robot_ids: Sequence[str], params: Mapping[str, Any]) -> None:
        self.robot_ids = tuple(robot_ids)

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        right = (len(self.robot_ids) - 1) * bs.STATION_SPACING + bs.RAMP_LENGTH
        top = bs.RAMP_LOW_Y + bs.RAMP_LENGTH * math.sin(bs.RAMP_SLOPE) + 0.2
        return (-0.45, right + 0.4), (-top, -0.12)

    def draw(
        self, data: Mapping[str, Any], episode: int, rec: rr.RecordingStream, changed: Changed
    ) -> None:
        """Ramps, bins and robots are logged when they change, the balls every time."""
        stations = data["stations"]
        radius = float(data.get("ball_radius", 0.03))
        w, h = 3.3 * radius, 9 * radius
        geometry = [(s["ramp"], s["bin_positions"]) for s in stations]
        if changed("world/ramps", geometry):
            bins = [
                [_xy((x - w, y + h)), _xy((x - w, y)), _xy((x + w, y)), _xy((x + w, y + h))]
                for s in stations
                for x, y in (map(float, pos) for pos in s["bin_positions"].values())
            ]
            ramps = [[_xy(p) for p in s["ramp"]] for s in stations]
            rec.log("world/ramps", rr.LineStrips2D(ramps, colors=RAMP_COLOUR, radii=0.006))
            rec.log("world/bins", rr.LineStrips2D(bins, colors=BIN_COLOUR, radii=0.004))
        labels = [
            " ".join(f"{c[0]}{n}" for c, n in s["bins"].get(side, {}).items())
            for s in stations
            for side in s["bin_positions"]
        ]
        if changed("world/bins/counts", (geometry, labels)):
            centres = [
                _xy((float(pos[0]), float(pos[1]) - radius))
                for s in stations
                for pos in s["bin_positions"].values()
            ]
            rec.log(
                "world/bins/counts",
                rr.Points2D(
                    centres, radii=0.001, labels=labels, colors=BIN_COLOUR, show_labels=True
                ),
            )
        robots = [
            (
                f"{s['robot_id']}: {s.get('action') or 'idle'}"
                + (" (left)" if s.get("left") else ""),
                bool(s.get("busy")),
                tuple(s["head_slot"]),
            )
            for s in stations
        ]
        if changed("world/stations", robots):
            rec.log(
                "world/stations",
                rr.Points2D(  # the robot stands beside its stopper
                    [_xy((slot[0] + 5 * radius, slot[1])) for _, _, slot in robots],
                    radii=radius * 1.6,
                    colors=[(120, 120, 135) if busy else (80, 80, 90) for _, busy, _ in robots],
                    labels=[label for label, _, _ in robots],
                    show_labels=True,
                    draw_order=1.0,
                ),
            )
        balls = data.get("balls", [])
        positions = np.array([(b["x"], -b["y"]) for b in balls], dtype=np.float32).reshape(-1, 2)
        colours = np.array([_packed(b.get("colour")) for b in balls], dtype=np.uint32)
        rec.log("world/balls", rr.Points2D(positions, radii=radius, colors=colours, draw_order=2.0))
        on_ramp = sum(b.get("where") == "ramp" for b in balls)
        binned = sum(b.get("where") == "bin" for b in balls)
        if changed("world/info", (episode, len(balls), on_ramp, binned)):
            rec.log(
                "world/info",
                rr.TextDocument(
                    f"episode {episode} · {len(balls)} balls: {on_ramp} on ramps, {binned} in bins"
                ),
            )


#: The task package's drawing (world_sim.world.Drawing).
Drawing = BallSortDrawing
