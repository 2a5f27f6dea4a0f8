"""Each testbed's floor and robots, and the swarm area every site plays.

Pure module (no rclpy). A site's testbed (``TESTBEDS``) fixes its arena (``ARENA_M``), how
its robots track their commands (``TRACKING_POINT_M``), its safety filter's bodies and
tuning, and its robots' bodies in the analysis (``BODY_FOOTPRINTS``). Every site plays one
swarm area (``SWARM_AREAS``): ``area_map`` maps a testbed's arena onto it, ``start_poses``
places a real-driver testbed's robots in it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from swarm_msgs_py.frame_map import FrameMap
from testbed_drivers.bodies import Circle
from testbed_drivers.profiles import profile

TESTBEDS = ('virtual', 'tracked', 'microcar', 'khepera3')
# Each testbed's floor, arena [0, 0] to [width, height], m: UCLA's micro-car testbed and UC's
# Khepera III testbed as built; the tracked testbed's synthetic camera floor. Virtual sites
# (fleet_sim) have no floor of their own: they play the swarm area at scale 1 (its size).
ARENA_M = {'tracked': (3.0, 3.0), 'microcar': (1.5, 2.0), 'khepera3': (2.0, 2.0)}
REAL_TESTBEDS = ('microcar', 'khepera3')
# A robot testbed plays the swarm area inside its walls less this, m: the robots at the
# area's edge keep a body and the controller's wall margin off the walls (measured: with the
# area on the whole floor, micro-cars at its edge drove 0.14 m past UCLA's x walls).
ARENA_INSET_M = 0.1


@dataclass(frozen=True)
class SwarmArea:
    """The area of the swarm frame, [0, 0] to ``size_m``, that every site plays.

    Each site's arena maps onto it (``FrameMap.fit``: as large as fits, centred), so every
    site plays the whole area at its own scale. The leader circles its centre; the model's
    ``length_scale_m`` (swarm metres per model unit) is chosen with the path so the swarm
    fits the area with room between bodies; ``gains`` (``NAME=VALUE``, model units) are the
    model gains every site's controller plays it with (a site's own ``gains`` win).
    """

    size_m: tuple[float, float]
    leader_radius_m: float
    leader_speed_mps: float
    length_scale_m: float
    gains: tuple[str, ...] = ()

    @property
    def center(self) -> tuple[float, float]:
        """The area's centre (the leader circle's), swarm m."""
        return self.size_m[0] / 2.0, self.size_m[1] / 2.0


# 'paper': the paper's 3 x 3 m area and 1 m circle at 0.2 m/s, the model's own 0.05 m per
# unit (experiments with virtual and tracked sites only: their results stay the paper's).
# 'testbeds': the square UCLA's 1.5 m width holds (at scale 1 but for ARENA_INSET_M); the leader's
# circle, speed and the model scale chosen by closed-loop runs and live runs of experiment 3
# (/work/notes/arena12-results.md): 10 + 10 robots and the leader stay inside with room
# between the bodies. Its gains: the paper's Morse repulsion packs robots closer than their
# bodies (0.05-0.1 m centre to centre in closed loop), so robots stood at the safety
# filter's margins; three times the repulsion (Cr) keeps them 0.14-0.17 m apart, and
# stronger alignment (C0) and leader attraction (Cl) keep the swarm with the leader
# (closed loop and experiment 3, bench/RESULTS.md, cars12 of stop 14).
SWARM_AREAS = {
    'paper': SwarmArea((3.0, 3.0), 1.0, 0.2, 0.05),
    'testbeds': SwarmArea((1.5, 1.5), 0.35, 0.1, 0.05, gains=('Cr=30.0', 'C0=0.05', 'Cl=0.02')),
}
# Start grids of real-driver testbeds in the swarm frame: 0.3 m apart, four to a row, centred
# on the area; micro-cars and Kheperas offset by half a step, so two sites never overlap in
# the model.
GRID_STEP_M = 0.3
GRID_SHIFT_STEPS = {'microcar': -0.25, 'khepera3': 0.25}
# How far ahead of its centre each testbed's robots steer their control point onto the
# command (swarm_msgs_py.kinematics.PointTracking; the drivers' tracking_point_m, the
# controllers' control_point_m), m; 0: the heading law. Chosen by live runs of experiment 3
# and 2 (bench/RESULTS.md): the Khepera III follows at about twice the speed with its point;
# micro-cars (no turning on the spot) and fleet_sim's fast-turning ideal robots move
# further apart in speed and come closer with one, so they keep the heading law.
TRACKING_POINT_M = {'virtual': 0.0, 'tracked': 0.0, 'microcar': 0.0, 'khepera3': 0.05}
# The safety filter's robot_type per testbed with robot bodies (the real drivers). The
# virtual and tracked testbeds (fleet_sim's robots, which it pushes apart itself) run without
# it: they reproduce the paper's idealised swarm, which the filter would hold back
# (bench/RESULTS.md).
SAFETY_BODIES = {'microcar': 'microcar', 'khepera3': 'khepera3'}
# Whether each testbed's drivers back a robot up to a command behind it. Micro-cars do: a car
# that may only brake and drive forward deadlocks against a neighbour ahead of it (the
# safety filter holds it, and a car turns only while moving); backing up frees it.
ALLOW_REVERSE = {'microcar': True, 'khepera3': True}
# The safety filter's margin (m) and barrier gain (1/s) per testbed: room for the states'
# age and the command path's delay on a loaded machine (the filter's defaults are 0.02 m, 5).
SAFETY_TUNING = {'microcar': ('margin_m:=0.04', 'gamma:=3.0'),
                 'khepera3': ('margin_m:=0.04', 'gamma:=3.0')}
# Each testbed's robot bodies for the run's clearances (analyze): the fakes' own footprints
# (testbed_drivers.profiles: fleet_sim's ideal robot, the micro-car's rectangle ahead of its
# rear axle, the Khepera III), and the tracked testbed's 80 mm circle (its robot_radius_m).
BODY_FOOTPRINTS = {'virtual': profile('ideal').footprint, 'tracked': Circle(radius_m=0.08),
                   'microcar': profile('microcar').footprint,
                   'khepera3': profile('khepera3').footprint}


def arena_of(testbed: str, area: SwarmArea) -> tuple[float, float]:
    """Return the floor of ``testbed`` playing ``area``: its own, or the area's (virtual)."""
    return ARENA_M.get(testbed, area.size_m)


def area_map(testbed: str, area: SwarmArea) -> FrameMap:
    """Return the map of ``testbed``'s arena onto ``area`` (as large as fits, centred).

    A robot testbed's arena less ``ARENA_INSET_M`` on every side holds the whole area.
    """
    width, height = arena_of(testbed, area)
    inset = ARENA_INSET_M if testbed in REAL_TESTBEDS else 0.0
    return FrameMap.fit((inset, inset), (width - inset, height - inset), (0.0, 0.0),
                        area.size_m)


def start_poses(ids: Sequence[int], testbed: str,
                area: SwarmArea) -> list[tuple[float, float, float]]:
    """Start poses of a real-driver testbed in its arena, heading +x.

    A grid four to a row, ``GRID_STEP_M`` apart in the swarm frame, centred on the area and
    shifted by ``GRID_SHIFT_STEPS`` of a step, mapped into the arena.
    """
    rows = (len(ids) + 3) // 4
    columns = min(len(ids), 4)
    shift = GRID_SHIFT_STEPS.get(testbed, 0.0) * GRID_STEP_M
    x0 = area.center[0] - GRID_STEP_M * (columns - 1) / 2.0 + shift
    y0 = area.center[1] - GRID_STEP_M * (rows - 1) / 2.0 + shift
    swarm = [(x0 + GRID_STEP_M * (k % 4), y0 + GRID_STEP_M * (k // 4)) for k in range(len(ids))]
    back = area_map(testbed, area).inverse()
    return [(float(x), float(y), 0.0) for x, y in back.positions(swarm).reshape(-1, 2)]
