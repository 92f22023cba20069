"""Shared fixtures of the physics tests."""
from __future__ import annotations

import numpy as np
import pytest

from components.parameters import load_parameters

# Absolute tolerances per state of one tractor (15 states: 12 body, omega_e, P_h, d), as in the reference.
TRACTOR_ATOL = np.array((1e-6, 1e-6, 1e-8, 1e-8, 1e-8, 1e-7, 1e-7, 1e-8, 1e-8, 1e-8, 1e-7, 1e-7, 1e-6, 1.0, 1e-3))


@pytest.fixture()
def params():
    """A fresh copy of the project's parameter set (components/parameters.toml)."""
    return load_parameters()


def tractor_ode(tractor):
    """f(t, y) of one Tractor for scipy's solve_ivp (the clutch state is held: no events)."""

    def f(t, y):
        dx = [0.0] * 15
        tractor.rhs(y.tolist(), 0, dx)
        return dx

    return f
