"""Master algorithms: how a validated system structure is stepped, behind one interface.

* :mod:`.graph`: feedthrough graph, algebraic loops, stepping order, coupling groups (structure only);
* :mod:`.plan`: the plan vocabulary (:class:`Step`, :class:`Exchange`) and its compiled operations;
* :mod:`.base`: :class:`Algorithm`, the contract every master follows (its docstring), and its counters;
* :mod:`.hold`: what an input holds over a step (zero-order, mid-step);
* :mod:`.fixed_step`: Jacobi and Gauss-Seidel with either hold;
* :mod:`.coupling` and :mod:`.iterative`: the iterated masters (coupling groups, IQN-ILS);
* :mod:`.registry`: the master names and the check of their options.
"""

from .base import NS_PER_S, Algorithm, Counters, Profile, to_ns
from .coupling import IterationError
from .fixed_step import GaussSeidel, GaussSeidelExtrapolated, Jacobi, JacobiExtrapolated
from .graph import (
    algebraic_loops,
    check_algebraic_loops,
    component_graph,
    coupling_groups,
    extrapolated_connections,
    feedthrough_graph,
    gauss_seidel_order,
    sampled_components,
    unit_order,
)
from .iterative import GaussSeidelIterative, JacobiIterative
from .plan import Exchange, Step
from .registry import ALGORITHMS, option_problems, options_of

__all__ = [
    "ALGORITHMS",
    "NS_PER_S",
    "Algorithm",
    "Counters",
    "Exchange",
    "GaussSeidel",
    "GaussSeidelExtrapolated",
    "GaussSeidelIterative",
    "IterationError",
    "Jacobi",
    "JacobiExtrapolated",
    "JacobiIterative",
    "Profile",
    "Step",
    "algebraic_loops",
    "check_algebraic_loops",
    "component_graph",
    "coupling_groups",
    "extrapolated_connections",
    "feedthrough_graph",
    "gauss_seidel_order",
    "option_problems",
    "options_of",
    "sampled_components",
    "to_ns",
    "unit_order",
]
