"""Discrete-time controllers of the leader-follower convoy (paper sections 3 and 4), as plain Python.

* :class:`TustinPI` - PI controller discretised with the bilinear (Tustin) transform (eqs. 70-74, 79).
* :func:`wrap_angle` - angle wrapped to (-pi, pi].
* :class:`LeaderDriver` - the manned leader of section 4: open-loop throttle/gear schedule and a
  heading PI towards a sequence of way points.
* :class:`WaypointManager` - Algorithm 1 (eqs. 65-68): way points laid at a lateral offset of the
  leader's track, deletion of the points behind the follower, look-ahead selection.
* :class:`Follower` - the autonomous follower: Algorithm 1 and theta_ref (eq. 69) at 1 Hz, heading PI
  and speed PI with leader throttle/gear feed-forward at 10 Hz (eqs. 69-79).

These objects are stepped inside co-simulation steps, so every ``update`` is scalar ``math`` only and
all parameters are read once into float attributes. Every object has ``get_state()`` /
``set_state()`` returning / accepting a JSON-serialisable dict of plain floats, ints and lists, so a
co-simulation master can roll the controllers back together with the plant.

Conventions: SI units and radians, except the heading controllers, whose gains are printed in deg/deg
(paper-notes item 31): their input is the heading error in degrees and their output the steering
angle in degrees. Heading theta is measured counter-clockwise from the X axis; a positive steering
angle turns left (positive yaw rate).
"""

from __future__ import annotations

from .control_law import SCHEDULE_TIME_TOL, ControlOutput, TustinCoefficients, TustinPI, wrap_angle
from .follower import Follower, WaypointManager
from .leader_driver import LeaderDriver

__all__ = [
    "SCHEDULE_TIME_TOL",
    "ControlOutput",
    "TustinCoefficients",
    "TustinPI",
    "wrap_angle",
    "LeaderDriver",
    "WaypointManager",
    "Follower",
]
