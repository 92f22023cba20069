"""Code generation of the derivation: components/body_equations.py printed from the sympy expressions."""

from __future__ import annotations

import textwrap
from pathlib import Path

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from .derive_body import (
    APPENDIX_A,
    DEFAULT_OUTPUT,
    DISCREPANCIES,
    FORCE_VECTOR_ARGS,
    GENERATOR_COMMAND,
    MASS_MATRIX_ARGS,
    SLED_VELOCITY_ARGS,
    UPPER_TRIANGLE,
    Derivation,
    classification,
    compare,
    compare_eq29,
    derive,
)

# ---------------------------------------------------------------------------------------------
# Code generation


class _MathPrinter(PythonCodePrinter):
    """Prints math.sin etc. and exact rationals as float literals (no runtime division)."""

    def _print_Rational(self, expr):
        return repr(float(expr))

    def _print_Half(self, expr):
        return "0.5"


def _function_source(name: str, args: tuple[str, ...], exprs: list[sp.Expr], doc: str, S: dict[str, sp.Symbol]) -> str:
    allowed = {S[a] for a in args}
    for e in exprs:
        extra = e.free_symbols - allowed
        if extra:
            raise RuntimeError(f"{name}: expression depends on {sorted(map(str, extra))}, not in its arguments")
    printer = _MathPrinter({"fully_qualified_modules": True, "standard": "python3"})
    replacements, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("x"), order="canonical")
    body = [f"def {name}({', '.join(args)}):", f'    """{doc}"""']
    for sym, value in replacements:
        body.append(f"    {sym} = {printer.doprint(value)}")
    body.append("    return (")
    for e in reduced:
        # A constant entry (M12 = 0) would otherwise be returned as an int.
        text = repr(float(e)) if e.is_Number else printer.doprint(e)
        body.append(f"        {text},")
    body.append("    )")
    return "\n".join(body) + "\n"


def _docstring(d: Derivation) -> str:
    verified = classification(d)
    if verified != {label: kind for label, (kind, _) in DISCREPANCIES.items()}:
        raise RuntimeError(f"DISCREPANCIES disagree with the derivation: derivation gives {verified}")
    diffs = {row.label: row for row in compare(d) if not row.matches}
    lines = [
        "Body dynamics of the tractor-drawbar-sled system: M(phi, psi) a = B (paper eqs. 1-21).",
        "",
        "Generated from a sympy Lagrange derivation; see components/derivation/derive_body.py for the",
        "model, frames and sign conventions. a = [vxd, vyd, thdd, phidd, psidd] (body accelerations of",
        "the tractor in frame 1 and the rates of the drawbar and sled angles relative to frame 1).",
        "Forces: F_L, F_R traction along +i1; R_L, R_R compaction resistance along -i1; R_lLF, R_lLR,",
        "R_lRF, R_lRR signed lateral resistances along +j1 at +/-x_lat on the left (+b/2) and right",
        "(-b/2) tracks; R_SDx, R_SDy sled resistance on i3, j3 at the sled CG.",
        "",
        "The driver rows decouple and are not generated: J_S omegaLd = tau_L - F_L r - zeta omegaL and",
        "J_S omegaRd = tau_R - F_R r - zeta omegaR (A.22-A.23, A.16 corrected).",
        "",
        "mass_matrix() returns the upper triangle of the symmetric 5x5 body block row by row",
        "(M11, M12, M13, M14, M15, M22, M23, M24, M25, M33, M34, M35, M44, M45, M55); M11 = M22 =",
        "m_T + m_SD and M12 = 0. force_vector() returns B1..B5. sled_velocity_frame3() returns the",
        "exact sled CG velocity on i3 and j3 (paper-notes item 12).",
        "",
        "Discrepancies with Appendix A and eq. 29 (checked symbolically by the generator and by",
        'tests/test_body_equations.py; "derived - printed" with x_lat = l/4):',
        "",
    ]
    for label, (kind, text) in DISCREPANCIES.items():
        entry = f"* {label} [{kind}]: {text}"
        if label in diffs:
            entry += f" derived - printed = {diffs[label].difference}."
        if label == "eq. 29":
            dx, dy = compare_eq29(d)
            entry += f" derived - printed: v.i3 by {dx}; v.j3 by {dy}."
        lines.extend(_wrap(entry))
    agreeing = [label for label in APPENDIX_A if label not in DISCREPANCIES]
    lines.append("")
    lines.extend(
        _wrap(f"All other Appendix A entries ({', '.join(_label_ranges(agreeing))}) equal the derivation as printed.")
    )
    return "\n".join(lines)


def _label_ranges(labels: list[str]) -> list[str]:
    """["A.1", "A.2", "A.3", "A.5"] -> ["A.1-A.3", "A.5"]."""
    numbers = [int(label.split(".")[1]) for label in labels]
    ranges, start = [], None
    for k, n in enumerate(numbers):
        if start is None:
            start = n
        if k + 1 == len(numbers) or numbers[k + 1] != n + 1:
            ranges.append(f"A.{start}" if start == n else f"A.{start}-A.{n}")
            start = None
    return ranges


def _wrap(text: str, width: int = 96) -> list[str]:
    return textwrap.wrap(text, width=width, subsequent_indent="  ", break_long_words=False, break_on_hyphens=False)


def generate_source(d: Derivation) -> str:
    S = d.symbols
    doc = _docstring(d)
    typos = tuple(label for label, (kind, _) in DISCREPANCIES.items() if kind == "typo")
    readings = tuple(label for label, (kind, _) in DISCREPANCIES.items() if kind == "reading")
    parts = [
        "# GENERATED FILE - do not edit by hand.",
        f"# Written by `{GENERATOR_COMMAND}` (components/derivation/derive_body.py);",
        "# regenerate after changing the derivation.",
        f'"""{doc}\n"""',
        "import math",
        "",
        f"APPENDIX_A_TYPOS = {typos!r}",
        f"APPENDIX_A_READINGS = {readings!r}",
        "",
        "",
        _function_source(
            "mass_matrix",
            MASS_MATRIX_ARGS,
            [d.M[i, j] for i, j in UPPER_TRIANGLE],
            "Upper triangle of the 5x5 body mass matrix, row by row (15 floats).",
            S,
        ),
        "",
        _function_source("force_vector", FORCE_VECTOR_ARGS, list(d.B), "Body force vector B1..B5 (5 floats).", S),
        "",
        _function_source(
            "sled_velocity_frame3", SLED_VELOCITY_ARGS, list(d.v3), "Sled CG velocity components (v . i3, v . j3).", S
        ),
    ]
    return "\n".join(parts)


def write_module(path: Path | str = DEFAULT_OUTPUT, derivation: Derivation | None = None) -> Path:
    d = derivation if derivation is not None else derive()
    path = Path(path)
    path.write_text(generate_source(d), encoding="utf-8")
    return path
