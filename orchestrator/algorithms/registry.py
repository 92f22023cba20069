"""Master names, as scenario files, SSP annotations and the command line spell them."""

from __future__ import annotations

from .base import Algorithm
from .fixed_step import GaussSeidel, GaussSeidelExtrapolated, Jacobi, JacobiExtrapolated
from .iterative import GaussSeidelIterative, JacobiIterative

ALGORITHMS: dict[str, type[Algorithm]] = {
    cls.name: cls
    for cls in (Jacobi, GaussSeidel, JacobiExtrapolated, GaussSeidelExtrapolated, JacobiIterative, GaussSeidelIterative)
}
