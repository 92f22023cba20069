"""The layout rules later work must keep: small modules, ctypes only in the FMI layer, one-way dependencies."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 600
GENERATED = {"components/body_equations.py"}  # written by components/derivation/derive_body.py


def modules():
    for package in ("components", "orchestrator"):
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), path


def test_no_module_is_over_600_lines():
    over = {}
    for rel, path in modules():
        if rel in GENERATED:
            continue
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_LINES:
            over[rel] = n
    assert not over, f"modules over {MAX_LINES} lines (split them): {over}"


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_only_the_fmi_layer_imports_ctypes():
    users = [
        rel
        for rel, path in modules()
        if rel.startswith("orchestrator/")
        and not rel.startswith("orchestrator/fmi/")
        and "ctypes" in imported_modules(path)
    ]
    assert users == []


def test_the_physics_does_not_import_the_orchestrator():
    users = [
        rel for rel, path in modules() if rel.startswith("components/") and "orchestrator" in imported_modules(path)
    ]
    assert users == []


def error_classes():
    """(module, class name) of every exception class the project defines (by its name: ...Error)."""
    for rel, path in modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.name.endswith(("Error", "Exception")):
                yield rel[:-3].replace("/", ".").removesuffix(".__init__"), node.name


def raised_names(package: str) -> set[str]:
    """The names ``package`` constructs (``SomeError(...)``) or hands on to be raised
    (``problems.raise_if_any(SomeError, ...)``)."""
    names = set()
    for rel, path in modules():
        if rel.startswith(package + "/"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call):
                    names.add(node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", ""))
                    names.update(a.id for a in node.args if isinstance(a, ast.Name))
    return names


def test_one_error_hierarchy_each_error_defined_in_the_layer_that_raises_it():
    import importlib

    from components.errors import TraverseError

    found = list(error_classes())
    assert len(found) > 10
    # the physics knows models, parameters and convoys; files, structures and FMUs are the orchestrator's
    physics = {n for m, n in found if m.startswith("components.")}
    assert not {n for n in physics if n.startswith(("Scenario", "Structure", "Sweep", "Ssp", "Fmu", "Slot"))}, physics
    raised = {p: raised_names(p) for p in ("components", "orchestrator")}
    for module, name in found:
        cls = getattr(importlib.import_module(module), name)
        assert issubclass(cls, TraverseError), f"{module}.{name} is not a TraverseError"
        layer = module.split(".")[0]
        subclassed = any(cls in getattr(importlib.import_module(m), n).__mro__[1:] for m, n in found)
        assert name in raised[layer] or subclassed or name == "TraverseError", (
            f"{module}.{name} is never raised in {layer}/: define it in the layer that raises it"
        )


# --- repeated blocks ----------------------------------------------------------------------------------------
# A block is six consecutive code lines; two blocks repeat each other when every line has the same shape:
# the same tokens with every name, number and string replaced by a placeholder (comments and blank lines
# skipped). Declarations are not logic and do not count: imports, annotations, signatures (def, class,
# decorators), one item of a bracketed list per line (an argument, `"speed": self.speed,`), and lines that
# name nothing but what they assign or call with literals (`x = 0.0`, `parser.add_argument("--out",
# help="...")`, `_real_in("speed", "m/s", "...")`); a block repeats only if at least four of its lines are
# logic. A shape found in more than eight places is an idiom, not a copy.
BLOCK, LOGIC_LINES, IDIOM_PLACES = 6, 4, 8


def line_shapes(path: Path) -> list[tuple[int, str]]:
    import io
    import keyword
    import tokenize

    skip = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER}
    strings = {
        tokenize.STRING,
        getattr(tokenize, "FSTRING_START", -1),
        getattr(tokenize, "FSTRING_MIDDLE", -1),
        getattr(tokenize, "FSTRING_END", -1),
    }
    lines: dict[int, list[str]] = {}
    first = ""  # the first token of the current statement: an import's continuation lines are the import's
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text(encoding="utf-8")).readline):
        if tok.type == tokenize.NEWLINE:
            first = ""
        if tok.type in skip:
            continue
        first = first or tok.string
        if first in ("import", "from") and tok.start[0] not in lines:
            lines[tok.start[0]] = ["import"]
        if tok.type == tokenize.NAME:
            text = tok.string if keyword.iskeyword(tok.string) else "N"
        else:
            text = "0" if tok.type == tokenize.NUMBER else "S" if tok.type in strings else tok.string
        lines.setdefault(tok.start[0], []).append(text)
    return [(n, " ".join(t)) for n, t in sorted(lines.items())]


def is_declaration(shape: str) -> bool:
    if shape.startswith(("import ", "from ", "N : ", "def ", "class ", "@")):  # and signatures
        return True
    if shape.endswith(","):  # one item of a bracketed list: an argument, a dict entry, an element
        return True
    t = shape.replace("N . N =", "").replace("N =", "").split()
    i = 0
    while i + 2 < len(t) and t[i] == "N" and t[i + 1] == ".":  # a leading callee: obj.method(
        i += 2
    if i + 1 < len(t) and t[i] == "N" and t[i + 1] == "(":
        t = t[i + 2 :]
    return "N" not in t


def repeated_blocks(files=None) -> list[str]:
    """ "a.py:10 ~ b.py:40" for each pair of places whose blocks repeat each other (``files``: (name, path)
    pairs, default every module of the project)."""
    places: dict[tuple[str, ...], list[tuple[str, int, int]]] = {}
    for rel, path in files if files is not None else modules():
        if rel in GENERATED:
            continue
        shapes = line_shapes(path)
        for i in range(len(shapes) - BLOCK + 1):
            block = shapes[i : i + BLOCK]
            key = tuple(s for _, s in block)
            if sum(not is_declaration(s) for s in key) >= LOGIC_LINES:
                places.setdefault(key, []).append((rel, block[0][0], block[-1][0]))
    found = set()
    for where in places.values():
        if not 2 <= len(where) <= IDIOM_PLACES:
            continue
        for a, (fa, sa, ea) in enumerate(where):
            for fb, sb, _ in where[a + 1 :]:
                if fa != fb or sb > ea:  # overlapping windows of one run are not a repeat
                    found.add(f"{fa}:{sa} ~ {fb}:{sb}")
    return sorted(found)


def test_no_repeated_block_of_code():
    assert repeated_blocks() == [], "the same six lines (by shape) in two places: make them one function"


def test_the_block_checker_finds_a_copy_with_other_names_and_passes_declarations(tmp_path):
    logic = """
def f(a, b):
    total = a + b
    if total > 10:
        total = total - limit(a)
    values.append(total)
    return scale * total
"""
    renamed = logic.replace("total", "s").replace("limit", "cap").replace("10", "99")
    declarations = "\n".join(f'p.add_argument("--o{i}", default={i}, help="x")' for i in range(8)) + "\n"
    files = []
    for name, text in (("a.py", logic), ("b.py", "x = 1\n" + renamed), ("c.py", declarations), ("d.py", declarations)):
        (tmp_path / name).write_text(text)
        files.append((name, tmp_path / name))
    assert repeated_blocks(files) == ["a.py:2 ~ b.py:3"]
