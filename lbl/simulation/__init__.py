"""Simulation of drives from an HD map: routes, motion sources, sensors, procedural worlds.

There is no public log with landmark detections, so tests, benchmarks, the demo and the
acceptance runs use simulated drives whose truth is known. The simulator is meant to be honest:
it models the error sources of spec §4 and of the dissertation — a 2 cm reference; single-point
GNSS with slowly correlated error, multipath jumps and outages; odometry that is too slow and
whose yaw rate is biased; sensors with latency, distance-dependent detection, error-model
noise, a systematic bias and mounting error per sensor, clutter, persistent ghosts, worn
markings, occlusion by parked cars, and weather that hurts the front camera most.

Modules, in the order a drive is made:

* :mod:`~lbl.simulation.params` — :class:`SimParams`, every parameter and its default;
* :mod:`~lbl.simulation.world` — a procedural German road as a map and a route;
* :mod:`~lbl.simulation.lanes`, :mod:`~lbl.simulation.roads` — lane graphs and routing;
* :mod:`~lbl.simulation.route`, :mod:`~lbl.simulation.plan` — route paths;
* :mod:`~lbl.simulation.trajectory` — the driver model (lane keeping, speed profile, stops);
* :mod:`~lbl.simulation.motion` — reference, GNSS, ego-motion;
* :mod:`~lbl.simulation.sensors`, :mod:`~lbl.simulation.occlusion`,
  :mod:`~lbl.simulation.clutter` — detections;
* :mod:`~lbl.simulation.drive` — :func:`simulate` / :func:`simulate_drive`, and
  :func:`seen_map` (the ground truth the sensors could have mapped).
"""

from __future__ import annotations

from lbl.simulation.drive import SimResult, seen_map, simulate, simulate_drive
from lbl.simulation.lanes import LaneGraph, LaneRoute
from lbl.simulation.params import SimParams, WorldParams, params_from_dict, params_to_dict
from lbl.simulation.route import RoutePath
from lbl.simulation.trajectory import Trajectory
from lbl.simulation.world import World, generate_world

__all__ = [
    "LaneGraph",
    "LaneRoute",
    "RoutePath",
    "SimParams",
    "SimResult",
    "Trajectory",
    "World",
    "WorldParams",
    "generate_world",
    "params_from_dict",
    "params_to_dict",
    "seen_map",
    "simulate",
    "simulate_drive",
]
