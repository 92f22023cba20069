"""Shared fixtures of the physics tests."""
from __future__ import annotations

import pytest

from components.parameters import load_parameters


@pytest.fixture()
def params():
    """A fresh copy of the project's parameter set (components/parameters.toml)."""
    return load_parameters()
