"""Units of every parameter and the FMI unit definitions the FMUs declare.

Unit names follow the FMI/Modelica convention ("N.m", "kg.m2"); each is defined by its SI base-unit
exponents, a factor and an offset (value_SI = factor * value + offset), exactly what an FMU's
``UnitDefinitions`` carry, so an orchestrator can convert rpm to rad/s or deg to rad on a connection.
"""

from __future__ import annotations

import math

# name -> (exponents over kg, m, s, A, K, mol, cd, rad; factor; offset). None: no base unit (the
# Bekker moduli, whose unit depends on the sinkage exponent n).
UNIT_DEFINITIONS: dict[str, tuple[dict[str, int], float, float] | None] = {
    "1": ({}, 1.0, 0.0),
    "m": ({"m": 1}, 1.0, 0.0),
    "m2": ({"m": 2}, 1.0, 0.0),
    "m3": ({"m": 3}, 1.0, 0.0),
    "m/s": ({"m": 1, "s": -1}, 1.0, 0.0),
    "m/s2": ({"m": 1, "s": -2}, 1.0, 0.0),
    "s": ({"s": 1}, 1.0, 0.0),
    "1/s": ({"s": -1}, 1.0, 0.0),
    "1/m": ({"m": -1}, 1.0, 0.0),
    "s/m": ({"s": 1, "m": -1}, 1.0, 0.0),
    "kg": ({"kg": 1}, 1.0, 0.0),
    "kg.m2": ({"kg": 1, "m": 2}, 1.0, 0.0),
    "rad": ({"rad": 1}, 1.0, 0.0),
    "deg": ({"rad": 1}, math.pi / 180.0, 0.0),
    "rad/s": ({"rad": 1, "s": -1}, 1.0, 0.0),
    "rpm": ({"rad": 1, "s": -1}, 2.0 * math.pi / 60.0, 0.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0, 0.0),
    "kN": ({"kg": 1, "m": 1, "s": -2}, 1000.0, 0.0),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, 1.0, 0.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0, 0.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0, 0.0),
    "N.m.s/rad": ({"kg": 1, "m": 2, "s": -1, "rad": -1}, 1.0, 0.0),
    "m3/rad": ({"m": 3, "rad": -1}, 1.0, 0.0),
    "deg/deg": ({}, 1.0, 0.0),
    "deg/(deg.s)": ({"s": -1}, 1.0, 0.0),
    "N/m^(n+1)": None,
    "N/m^(n+2)": None,
}

# Unit of every numeric parameter of components/parameters.toml ("section.key"; list entries share it).
PARAMETER_UNITS: dict[str, str] = {
    "body.m_T": "kg",
    "body.m_SD": "kg",
    "body.J_T": "kg.m2",
    "body.J_SD": "kg.m2",
    "body.J_S": "kg.m2",
    "body.zeta": "N.m.s/rad",
    "body.b": "m",
    "body.l": "m",
    "body.A": "m2",
    "body.track_width": "m",
    "body.r": "m",
    "body.L_A": "m",
    "body.L_TA": "m",
    "body.L_SD": "m",
    "body.L_TS": "m",
    "body.g": "m/s2",
    "engine.a": "1",
    "engine.b": "1",
    "engine.c": "1",
    "engine.P_max": "W",
    "engine.Omega_0_rpm": "rpm",
    "engine.Omega_gov_rpm": "rpm",
    "engine.chi": "rad/s",
    "engine.Omega_rated_rpm": "rpm",
    "engine.Omega_min_rpm": "rpm",
    "engine.J_e": "kg.m2",
    "engine.zeta_e": "N.m.s/rad",
    "engine.torque_table_rpm": "rpm",
    "engine.torque_table_Nm": "N.m",
    "clutch.tau_f_max_d": "N.m",
    "clutch.tau_f_max_s": "N.m",
    "clutch.lambda": "rad/s",
    "clutch.Gamma": "1",
    "clutch.arm_slip": "rad/s",
    "clutch.lock_slip": "rad/s",
    "clutch.J_t": "kg.m2",
    "clutch.zeta_t": "N.m.s/rad",
    "transmission.gear_ratios": "1",
    "transmission.g_FD": "1",
    "transmission.delta_t": "s",
    "transmission.shift_window": "s",
    "steering.D_M": "m3/rad",
    "steering.D_P_max": "m3/rad",
    "steering.V_h": "m3",
    "steering.beta": "Pa",
    "steering.g_P": "1",
    "steering.g_ST": "1",
    "steering.alpha_max_deg": "deg",
    "steering.steer_torque_factor": "1",
    "terrain.n": "1",
    "terrain.k_c": "N/m^(n+1)",
    "terrain.k_phi": "N/m^(n+2)",
    "terrain.c": "Pa",
    "terrain.phi_deg": "deg",
    "terrain.K": "m",
    "terrain.mu_z": "1",
    "terrain.m_rho": "1",
    "terrain.h_rho": "1",
    "terrain.rho_min": "m",
    "sled.eta": "1",
    "sled.m_B": "kg",
    "sled.N": "1",
    "regularisation.v_eps_lat": "m/s",
    "regularisation.v_eps_sled": "m/s",
    "regularisation.v_eps_long": "m/s",
    "scenario.t_end": "s",
    "scenario.Ts": "s",
    "scenario.waypoint_period": "s",
    "scenario.leader_start": "m",
    "scenario.follower_start": "m",
    "scenario.theta0": "rad",
    "scenario.leader_wp": "m",
    "scenario.leader_wp_switch": "s",
    "scenario.schedule_t": "s",
    "scenario.schedule_throttle": "1",
    "scenario.schedule_gear": "1",
    "control.Kp_theta": "deg/deg",
    "control.Ki_theta": "deg/(deg.s)",
    "control.k_x": "1/s",
    "control.Kp_v": "s/m",
    "control.Ki_v": "1/m",
    "control.D_LA": "m",
    "control.D_lat": "m",
    "control.D_long": "m",
    "control.throttle_limits": "1",
}


def to_si(value: float, unit: str) -> float:
    """Value in ``unit`` expressed in its SI base units (factor and offset of the definition)."""
    d = UNIT_DEFINITIONS[unit]
    return value if d is None else d[1] * value + d[2]


def conversion(from_unit: str, to_unit: str) -> tuple[float, float] | None:
    """(gain, offset) with value_to = gain * value_from + offset, or None if the units are incompatible."""
    a, b = UNIT_DEFINITIONS.get(from_unit), UNIT_DEFINITIONS.get(to_unit)
    if from_unit == to_unit:
        return 1.0, 0.0
    if a is None or b is None or a[0] != b[0]:
        return None
    return a[1] / b[1], (a[2] - b[2]) / b[1]
