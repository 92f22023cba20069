"""Wet clutch and 16-speed power-shift transmission (paper section 2.4.2-2.4.3, Table 1, eqs. 38-55).

Clutch (Table 1), two discrete states:

* slip (unlocked): tau_c = Gamma tau_f,max,d tanh((omega_e - omega_t,in) / lambda) (eqs. 38, 46) is the
  torque into the transmission (eq. 48), and the engine integrates its own shaft (eq. 40);
* stick (locked): omega_e = omega_t,in (eq. 41), and the transmission input torque is
  tau_t,in = tau_e - g_P tau_P (eq. 49).

Switching (eqs. 50-51), with the load torque reflected to the clutch
tau_load = (F_L + F_R) r / (g_GR g_FD) (eq. 45 as printed is a force times ratios; paper-notes item 15) and
the locked-clutch torque of eq. 47 as printed (it has no pump term; paper-notes item 19)::

    tau_c47 = (J_t tau_e + J_e tau_load - (J_t zeta_e - J_e zeta_t) omega_e) / (J_e + J_t)

* stick -> slip when |tau_c47| > Gamma tau_f,max,s (eq. 51);
* slip -> stick when |omega_e - omega_t,in| <= lock_slip and |tau_c47| <= Gamma tau_f,max,s (eq. 50).
  The tanh law never reaches omega_e = omega_t,in exactly under load, so eq. 50 needs a band (lock_slip,
  = lambda; paper-notes item 20). The test is armed only once the slip speed has exceeded ``arm_slip``
  (2 rad/s) in the current slip episode: without that, a clutch that has just broken away re-locks at once
  and chatters (Zeno). ``arm_slip`` is a parameter this project adds to [clutch].

``clutch.model = "tanh"`` keeps the slip law throughout (no stick state).

Transmission (eqs. 42-44, 52-55), ``shift_model = "deviation"`` (paper-notes item 24): the output torque is
tau_t,out = g_new tau_t,in + d with a deviation d that starts at (g_old - g_new) tau_t,in, so tau_t,out starts
at g_old tau_t,in as eq. 52's stated initial value, and relaxes as d' = -d / delta_t (eq. 52's time constant).
A shift during a shift adds to d, which keeps tau_t,out continuous. The input speed follows the static
relation omega_t,in = g_new omega_t,out with omega_t,out = 1/2 g_FD (omega_L + omega_R) (eqs. 53 with its
stated initial value, 44, 55). Eqs. 54-55 hold exactly once d has decayed. The ``literal`` shift model of the
parameter file (eqs. 52-53 as states) is not implemented: it puts the 0.25 s lag inside the engine-driver
loop and rings at ~2 Hz (paper-notes item 24); asking for it is a ParameterError.

Inputs: engine_speed [rad/s], engine_torque [N.m], pump_torque [N.m] (at the engine shaft), gear_command
[1..16], clutch_command Gamma [1] in [0, 1], sprocket_speed_left/right [rad/s], traction_force_left/right [N].
Outputs: clutch_torque (= tau_t,in) [N.m], output_torque tau_t,out [N.m], gear [1..16], locked [bool],
input_speed omega_t,in [rad/s], lock_torque tau_c47 [N.m], switch_indicator [1] (positive while no stick/slip
transition is due: see ``switch_indicator``).
States: d [N.m] (continuous); gear, locked, armed (discrete).
"""

from __future__ import annotations

import math

from .errors import InputRangeError, ParameterError, unit_fraction


class ClutchTransmission:
    """Stick/slip wet clutch + power-shift transmission with first-order shift torque deviation."""

    def __init__(self, params: dict, *, gear: int = 1, locked: bool = True):
        c, t, s, b = params["clutch"], params["transmission"], params["steering"], params["body"]
        e = params["engine"]
        self.model = str(c["model"])
        if self.model not in ("stick_slip", "tanh"):
            raise ParameterError(f"clutch.model: expected 'stick_slip' or 'tanh', got {self.model!r}")
        if t["shift_model"] != "deviation":
            raise ParameterError(
                f"transmission.shift_model: only 'deviation' is implemented, got {t['shift_model']!r} "
                "(see components/clutch_transmission.py for why 'literal' is left out)"
            )
        self.tau_fd_max = float(c["tau_f_max_d"])
        self.tau_fs_max = float(c["tau_f_max_s"])
        self.lam = float(c["lambda"])
        self.lock_slip = float(c["lock_slip"])
        self.arm_slip = float(c.get("arm_slip", 2.0))
        self.includes_pump = bool(c["tau_c47_includes_pump"])
        self.J_t, self.zeta_t = float(c["J_t"]), float(c["zeta_t"])
        self.J_e, self.zeta_e = float(e["J_e"]), float(e["zeta_e"])
        self.ratios = [float(g) for g in t["gear_ratios"]]
        self.n_gears = len(self.ratios)
        self.g_FD = float(t["g_FD"])
        self.delta_t = float(t["delta_t"])
        self.g_P = float(s["g_P"])
        self.r = float(b["r"])
        self._w47 = 1.0 / (self.J_e + self.J_t)
        # Discrete state.
        self.gear = self.check_gear(gear)
        self.locked = bool(locked) and self.model == "stick_slip"
        self.armed = False

    # --- inputs -------------------------------------------------------------------------------------
    def check_gear(self, gear_command) -> int:
        g = int(round(gear_command)) if math.isfinite(gear_command) else 0  # NaN, +-inf: no gear
        if not 1 <= g <= self.n_gears or g != gear_command:
            raise InputRangeError(
                f"clutch_transmission input 'gear_command' = {gear_command!r}; expected an integer 1..{self.n_gears}"
            )
        return g

    @staticmethod
    def check_clutch_command(gamma: float) -> float:
        """Gamma is clamped to [0, 1] (documented clamp); NaN is an error naming the input."""
        return unit_fraction(gamma, "clutch_transmission input 'clutch_command'")

    # --- algebraic relations ------------------------------------------------------------------------
    @property
    def ratio(self) -> float:
        return self.ratios[self.gear - 1]

    def input_speed(self, omega_L: float, omega_R: float) -> float:
        """omega_t,in = g_GR * 1/2 g_FD (omega_L + omega_R) [rad/s] (eqs. 42/44, 55)."""
        return self.ratios[self.gear - 1] * 0.5 * self.g_FD * (omega_L + omega_R)

    def slip_torque(self, omega_e: float, omega_in: float, gamma: float) -> float:
        """tau_c of eq. 46 [N.m]."""
        return gamma * self.tau_fd_max * math.tanh((omega_e - omega_in) / self.lam)

    def lock_torque(self, tau_e: float, pump_torque: float, omega_e: float, F_L: float, F_R: float) -> float:
        """tau_c of eq. 47 [N.m], the torque a locked clutch must carry; decides stick -> slip."""
        g = self.ratios[self.gear - 1]
        tau_load = (F_L + F_R) * self.r / (g * self.g_FD)
        drive = tau_e - pump_torque if self.includes_pump else tau_e
        return (
            self.J_t * drive + self.J_e * tau_load - (self.J_t * self.zeta_e - self.J_e * self.zeta_t) * omega_e
        ) * self._w47

    def input_torque(self, tau_e: float, pump_torque: float, omega_e: float, omega_in: float, gamma: float) -> float:
        """tau_t,in [N.m]: eq. 49 when locked, eq. 46/48 when slipping."""
        if self.locked:
            return tau_e - pump_torque
        return gamma * self.tau_fd_max * math.tanh((omega_e - omega_in) / self.lam)

    def output_torque(self, tau_in: float, d: float) -> float:
        """tau_t,out = g_GR tau_t,in + d [N.m]."""
        return self.ratios[self.gear - 1] * tau_in + d

    def deviation_rate(self, d: float) -> float:
        """d' = -d / delta_t [N.m/s]."""
        return -d / self.delta_t

    # --- discrete transitions -----------------------------------------------------------------------
    def shift(self, gear_command, tau_in: float, d: float) -> float:
        """Apply a gear command; returns the new deviation d (unchanged when the gear is unchanged)."""
        new = self.check_gear(gear_command)
        if new == self.gear:
            return d
        d = d + (self.ratios[self.gear - 1] - self.ratios[new - 1]) * tau_in
        self.gear = new
        return d

    def update_mode(self, omega_e: float, omega_in: float, tau_c47: float, gamma: float) -> bool:
        """Apply eqs. 50-51 (and the arming rule); returns True when the stick/slip state changed."""
        if self.model != "stick_slip":
            return False
        capacity = gamma * self.tau_fs_max
        if self.locked:
            if abs(tau_c47) > capacity:
                self.locked = False
                self.armed = False
                return True
            return False
        slip = abs(omega_e - omega_in)
        if not self.armed:
            if slip > self.arm_slip:
                self.armed = True
            return False
        if slip <= self.lock_slip and abs(tau_c47) <= capacity:
            self.locked = True
            self.armed = False
            return True
        return False

    def force_transition(self) -> None:
        """Take the transition the current state waits for (an integrator located its event exactly).

        locked -> slip; slip, not armed -> armed; slip, armed -> locked. At a located event the guard sits
        on its threshold to within the root tolerance, so re-testing it (update_mode) could miss it.
        """
        if self.locked:
            self.locked, self.armed = False, False
        elif not self.armed:
            self.armed = True
        else:
            self.locked, self.armed = True, False

    def event_guard(self, slip: float, tau_c47: float, gamma: float) -> tuple[float, int]:
        """(g, direction): the transition of the current state happens where g crosses 0 in ``direction``."""
        capacity = gamma * self.tau_fs_max
        if self.locked:
            return abs(tau_c47) - capacity, 1
        if not self.armed:
            return abs(slip) - self.arm_slip, 1
        return max(abs(slip) - self.lock_slip, abs(tau_c47) - capacity), -1

    def switch_indicator(self, slip: float, tau_c47: float, gamma: float) -> float:
        """How far the current state is from its next transition, scaled by that transition's threshold [1].

        Positive while none is due; negative (for the re-lock test: zero or negative) where the transition
        of :meth:`update_mode` is taken. It is :meth:`event_guard` with its sign turned so that every
        transition is a fall through zero, scaled to be dimensionless (the states' guards are torques and
        speeds): a master that sees it fall through zero inside a communication step knows the step holds a
        switch it should resolve (slot contract, ``switch_indicator``). ``tanh``: never a transition.
        """
        if self.model != "stick_slip":
            return 1.0
        capacity = gamma * self.tau_fs_max
        if self.locked:
            return (capacity - abs(tau_c47)) / self.tau_fs_max
        if not self.armed:
            return (self.arm_slip - abs(slip)) / self.arm_slip
        return max((abs(slip) - self.lock_slip) / self.lock_slip, (abs(tau_c47) - capacity) / self.tau_fs_max)

    # --- state for FMU get/set ------------------------------------------------------------------------
    def get_state(self) -> dict:
        return {"gear": self.gear, "locked": self.locked, "armed": self.armed}

    def set_state(self, state: dict) -> None:
        self.gear = int(state["gear"])
        self.locked = bool(state["locked"])
        self.armed = bool(state["armed"])
