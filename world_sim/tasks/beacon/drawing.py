"""Beacon homing in Rerun, from above: the arena, the beacons and their "at" circles, the
robots coloured by the beacon they are at."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr

from world_sim.world import Changed

__all__ = ["BeaconDrawing"]

BEACON_COLOURS = {
    "red": (220, 50, 47),
    "green": (60, 170, 75),
    "blue": (38, 100, 220),
}
UNKNOWN_COLOUR = (160, 160, 160)
NO_BEACON_COLOUR = (110, 110, 125)  # a robot not at any beacon
ARENA_COLOUR = (200, 200, 200)
ZONE_SEGMENTS = 48  # a beacon's "at" circle is drawn as a polygon with this many sides


def _xy(p: Any) -> tuple[float, float]:
    """A world point (y up) in the 2D view's coordinates (y down)."""
    return (float(p[0]), -float(p[1]))


class BeaconDrawing:
    """Draws beacon-homing snapshots (world_sim.world.Drawing)."""

    def __init__(self, robot_ids: Sequence[str], params: Mapping[str, Any]) -> None:
        self.robot_ids = tuple(robot_ids)

    def bounds(self) -> None:
        return None  # the arena's size is in the snapshot: fit the data

    def draw(
        self, data: Mapping[str, Any], episode: int, rec: rr.RecordingStream, changed: Changed
    ) -> None:
        """Beacon homing from above: the arena and the beacons with their "at" circles are
        logged when they change, the robots (a disc in the colour of the beacon it is at,
        and a heading line) every time."""
        (x0, y0), (x1, y1) = (map(float, data["arena"][k]) for k in ("min", "max"))
        beacons = data["beacons"]
        colour_of = {int(b["id"]): BEACON_COLOURS.get(b["colour"], UNKNOWN_COLOUR) for b in beacons}
        line = (x1 - x0) / 300
        geometry = (x0, y0, x1, y1, [(b["id"], b["x"], b["y"], b["at_distance"]) for b in beacons])
        if changed("world/arena", (geometry, colour_of)):
            corners = [_xy(p) for p in ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))]
            rec.log("world/arena", rr.LineStrips2D([corners], colors=ARENA_COLOUR, radii=line))
            colours = [colour_of[int(b["id"])] for b in beacons]
            rec.log(
                "world/beacons",
                rr.Points2D(
                    [_xy((b["x"], b["y"])) for b in beacons],
                    radii=4 * line,
                    colors=colours,
                    labels=[f"B{b['id']}" for b in beacons],
                    show_labels=True,
                    draw_order=1.0,
                ),
            )
            turn = np.linspace(0.0, 2 * math.pi, ZONE_SEGMENTS + 1)
            zones = [
                np.stack(
                    [
                        float(b["x"]) + float(b["at_distance"]) * np.cos(turn),
                        -(float(b["y"]) + float(b["at_distance"]) * np.sin(turn)),
                    ],
                    axis=1,
                )
                for b in beacons
            ]
            rec.log("world/beacons/zones", rr.LineStrips2D(zones, colors=colours, radii=line / 2))
        robots = data["robots"]
        radius = float(data.get("robot_radius", 100.0))
        centres = np.array(
            [(float(r["x"]), -float(r["y"])) for r in robots.values()], dtype=np.float64
        ).reshape(-1, 2)
        headings = np.array([float(r["heading"]) for r in robots.values()], dtype=np.float64)
        tips = centres + 1.3 * radius * np.stack([np.cos(headings), -np.sin(headings)], axis=1)
        colours = [colour_of.get(int(r["mybeacon"]), NO_BEACON_COLOUR) for r in robots.values()]
        rec.log(
            "world/robots",
            rr.Points2D(
                centres,
                radii=radius,
                colors=colours,
                labels=list(robots),
                show_labels=True,
                draw_order=2.0,
            ),
        )
        rec.log(
            "world/robots/headings",
            rr.LineStrips2D(
                np.stack([centres, tips], axis=1),
                colors=(30, 30, 35),
                radii=radius / 8,
                draw_order=3.0,
            ),
        )
        occupancy = data.get("occupancy", {})
        outcomes = data.get("outcomes", {})
        info = (
            episode,
            len(robots),
            data.get("m"),
            sorted(occupancy.items()),
            outcomes.get("succeeded", 0),
            outcomes.get("timed_out", 0),
        )
        if changed("world/info", info):
            at = ", ".join(f"B{bid} {n}" for bid, n in sorted(occupancy.items()))
            rec.log(
                "world/info",
                rr.TextDocument(
                    f"episode {episode} · {len(robots)} robots, at most "
                    f"{data.get('m', '?')} a beacon · at beacons: {at or '—'} · episodes "
                    f"succeeded {info[4]}, timed out {info[5]}"
                ),
            )


#: The task package's drawing (world_sim.world.Drawing).
Drawing = BeaconDrawing
