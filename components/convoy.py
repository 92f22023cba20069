"""Where a convoy starts: its vehicles as the models need them, their controllers' order, and the
straight-line trim every tractor starts from (the co-simulation and the monolithic reference alike).

Kept apart from :mod:`components.monolithic` so that a co-simulation run does not import the reference's
solver (scipy.integrate: half a second of every ``traverse run``'s start-up).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .controllers import LeaderDriver
from .errors import ConvoyError
from .tractor import trim


@dataclass
class VehicleSpec:
    """One tractor of the convoy, as the reference needs it (the scenario loader builds these)."""

    name: str
    params: dict
    controller: str  # "leader_driver" or "follower"
    position: tuple[float, float]
    heading: float = 0.0
    leader: str | None = None
    driver: dict = field(default_factory=dict)  # LeaderDriver keyword overrides (schedule, way points)


def _controller_order(vehicles: Sequence[VehicleSpec]) -> list[int]:
    """Indices of the vehicles with every leader before its followers; cycles and unknown leaders raise."""
    index = {v.name: i for i, v in enumerate(vehicles)}
    problems = []
    for v in vehicles:
        if v.controller == "follower":
            if v.leader is None:
                problems.append(f"vehicle {v.name!r}: a follower needs a 'leader'")
            elif v.leader not in index:
                problems.append(
                    f"vehicle {v.name!r}: leader {v.leader!r} is not a vehicle of the scenario ({sorted(index)})"
                )
        elif v.controller != "leader_driver":
            problems.append(f"vehicle {v.name!r}: controller {v.controller!r}; expected 'leader_driver' or 'follower'")
    if problems:
        raise ConvoyError("\n".join(problems), problems=problems)
    order: list[int] = []
    state: dict[int, int] = {}

    def visit(i: int, chain: list[str]) -> None:
        if state.get(i) == 2:
            return
        if state.get(i) == 1:
            raise ConvoyError(f"leader chain is a cycle: {' -> '.join(chain + [vehicles[i].name])}")
        state[i] = 1
        v = vehicles[i]
        if v.controller == "follower":
            visit(index[str(v.leader)], chain + [v.name])
        state[i] = 2
        order.append(i)

    for i in range(len(vehicles)):
        visit(i, [])
    return order


def initial_trims(vehicles: Sequence[VehicleSpec]) -> list[tuple[int, np.ndarray]]:
    """(gear, 15-state vector) per vehicle: the straight-line steady state of the gear and throttle its
    convoy starts with (a leader's first commands; a follower takes its leader's), at its position and
    heading (paper-notes item 32). The co-simulation starts from the same states."""
    index = {v.name: i for i, v in enumerate(vehicles)}
    first: dict[int, tuple[int, float]] = {}
    for i in _controller_order(vehicles):
        v = vehicles[i]
        if v.controller == "leader_driver":
            out = LeaderDriver(v.params, **v.driver).update(0.0, *v.position, v.heading, 0.0)
            first[i] = (out.gear_command, out.throttle)
        else:
            first[i] = first[index[str(v.leader)]]
    return [
        (
            first[i][0],
            trim(
                v.params, gear=first[i][0], throttle=first[i][1], x0=v.position[0], y0=v.position[1], heading=v.heading
            ),
        )
        for i, v in enumerate(vehicles)
    ]
