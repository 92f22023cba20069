"""The tractor template: a vehicle of the scenario short form expanded into five FMU instances and their wiring.

A vehicle ``<v>`` becomes the instances ``<v>.engine``, ``<v>.clutch_transmission``, ``<v>.steering``,
``<v>.body`` and ``<v>.controller`` (so result columns read ``<v>.<slot>.<variable>``, as the monolithic
reference's do). Each slot takes the project FMU of that name from the FMU directory unless the vehicle
names another FMU for it (``[vehicles.<v>.fmus]``, a project key or a path). A follower's controller is
wired to its leader's body and controller.

Parameter overrides use the parameter file's names (``"terrain.phi_deg"``, lists as whole lists); each is
set on every instance of the vehicle whose FMU has that parameter (``engine.J_e`` reaches the engine and
the clutch, whose eq. 47 uses it), so the components of one tractor stay consistent. An override that no
instance of the vehicle has is an error, with a suggestion.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

SLOTS = ("engine", "clutch_transmission", "steering", "body", "controller")
CONTROLLER_FMUS = {"leader_driver": "leader_driver", "follower": "follower"}

# (source slot, source variable, target slot, target variable): one tractor's internal wiring.
INTERNAL_WIRING = (
    ("engine", "speed", "clutch_transmission", "engine_speed"),
    ("engine", "torque", "clutch_transmission", "engine_torque"),
    ("engine", "speed", "steering", "engine_speed"),
    ("clutch_transmission", "clutch_torque", "engine", "clutch_torque"),
    ("clutch_transmission", "locked", "engine", "clutch_locked"),
    ("clutch_transmission", "input_speed", "engine", "transmission_input_speed"),
    ("clutch_transmission", "output_torque", "steering", "transmission_torque"),
    ("steering", "pump_torque", "engine", "pump_torque"),
    ("steering", "pump_torque", "clutch_transmission", "pump_torque"),
    ("steering", "sprocket_torque_left", "body", "sprocket_torque_left"),
    ("steering", "sprocket_torque_right", "body", "sprocket_torque_right"),
    ("body", "sprocket_speed_left", "clutch_transmission", "sprocket_speed_left"),
    ("body", "sprocket_speed_right", "clutch_transmission", "sprocket_speed_right"),
    ("body", "sprocket_speed_left", "steering", "sprocket_speed_left"),
    ("body", "sprocket_speed_right", "steering", "sprocket_speed_right"),
    ("body", "traction_force_left", "clutch_transmission", "traction_force_left"),
    ("body", "traction_force_right", "clutch_transmission", "traction_force_right"),
    ("body", "x", "controller", "x"),
    ("body", "y", "controller", "y"),
    ("body", "heading", "controller", "heading"),
    ("body", "speed", "controller", "speed"),
    ("controller", "throttle", "engine", "throttle"),
    ("controller", "gear_command", "clutch_transmission", "gear_command"),
    ("controller", "steering_angle", "steering", "steering_angle"),
    ("controller", "clutch_command", "clutch_transmission", "clutch_command"),
)

# (leader slot, leader variable, follower controller input): what a follower hears from its leader.
LEADER_WIRING = (
    ("body", "x", "leader_x"),
    ("body", "y", "leader_y"),
    ("body", "heading", "leader_heading"),
    ("body", "speed", "leader_speed"),
    ("controller", "throttle", "leader_throttle"),
    ("controller", "gear_command", "leader_gear"),
)


def format_table(rows) -> str:
    """The compact String-table format of the leader driver's parameters ('a b c; d e f')."""
    return "; ".join(" ".join(repr(float(v)) for v in row) for row in rows)


def driver_parameters(driver: Mapping[str, Any]) -> dict[str, str]:
    """A scenario's leader schedule and way points as the leader-driver FMU's String parameters."""
    out = {}
    if "schedule_t" in driver:
        out["driver.schedule"] = format_table(
            zip(driver["schedule_t"], driver["schedule_throttle"], driver["schedule_gear"])
        )
    if "waypoints" in driver:
        wps = driver["waypoints"]
        sw = list(driver.get("switch_times", []))
        starts = [0.0] + sw if len(sw) == len(wps) - 1 else sw
        out["driver.waypoints"] = format_table([t, *p] for t, p in zip(starts, wps))
    return out


def flat_overrides(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Parameter-file overrides as FMU parameter names: lists become 1-based ``name[i]`` entries."""
    flat = {}
    for key, value in _walk(overrides):
        if isinstance(value, list):
            for i, v in enumerate(value, 1):
                flat[f"{key}[{i}]"] = v
        else:
            flat[key] = value
    return flat


def _walk(mapping: Mapping[str, Any], prefix: str = ""):
    for k, v in mapping.items():
        if isinstance(v, Mapping):
            yield from _walk(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def resolve_fmu(ref: str, fmu_dir: Path, base_dir: Path) -> Path:
    """A project FMU key (``engine``) or a path relative to the scenario file."""
    if ref.endswith(".fmu"):
        p = Path(ref)
        return p if p.is_absolute() else (base_dir / p)
    return fmu_dir / f"{ref}.fmu"


def controller_step_multiple(sample_time: float, base_step: float) -> int:
    """The controllers step every base step (multiple 1), although they sample only every Ts.

    A controller FMU samples at the start of the step that contains t_k and publishes its commands at the
    end of that step; a master reads a decimated component's outputs only at its own communication points
    (see orchestrator.algorithms), so with multiple Ts/h the plant would act on every command one whole
    sample period late. Stepping every base step delays the commands by one base step h, which vanishes as
    h shrinks (the monolithic reference applies them at t_k). The extra calls cost little: between samples
    a controller step only compares its sample counter.
    """
    return 1


def trim_parameters(state: Mapping[str, float], gear: int) -> dict[str, dict[str, Any]]:
    """Initial-state FMU parameters of one tractor from its straight-line steady state."""
    body = {
        f"initial.{k}": float(v) for k, v in state.items() if k not in ("engine_speed", "pressure", "shift_deviation")
    }
    return {
        "body": body,
        "engine": {"initial.speed": float(state["engine_speed"])},
        "steering": {"initial.pressure": float(state.get("pressure", 0.0))},
        "clutch_transmission": {
            "initial.gear": int(gear),
            "initial.locked": True,
            "initial.shift_deviation": float(state.get("shift_deviation", 0.0)),
        },
    }
