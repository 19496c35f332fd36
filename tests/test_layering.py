"""Layering of the source tree, from its imports (parsed with ``ast``, nothing is imported).

Every import counts: top-level, inside functions (lazy), under ``TYPE_CHECKING``, relative ones
(resolved against the importing module), ``from X import name`` (as X and as X.name, since the
name may be a submodule) and ``importlib.import_module("X")`` / ``__import__("X")`` with a
literal name. The rules are the table :data:`RULES` plus one generated rule per backend; adding
a package to the model side is one line in :data:`CLIENTS`.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = ("renderers", "vmr", "vmr_bench", "benchmarks")


def _under(name: str, prefix: str) -> bool:
    """Whether dotted ``name`` is ``prefix`` or inside it ("vmr_bench" is not inside "vmr")."""
    return name == prefix or name.startswith(prefix + ".")


def public_renderers(name: str) -> bool:
    """``renderers`` and its modules whose names have no leading underscore, backends excluded."""
    parts = name.split(".")
    return parts[0] == "renderers" and (len(parts) == 1 or not (parts[1].startswith("_") or parts[1] == "backends"))


@dataclass(frozen=True)
class Rule:
    """Modules in ``source`` must not import anything in ``forbid``; where ``only`` is given, every
    first-party import of theirs must be inside ``source`` itself, inside one of ``only``, or
    accepted by one of ``only_if`` (predicates of the dotted name)."""

    source: str
    forbid: tuple[str, ...] = ()
    only: tuple[str, ...] | None = None
    only_if: tuple = ()
    why: str = ""

    def broken_by(self, target: str) -> bool:
        if any(_under(target, f) for f in self.forbid):
            return True
        if self.only is None or target.split(".")[0] not in FIRST_PARTY or _under(target, self.source):
            return False
        return not (any(_under(target, o) for o in self.only) or any(ok(target) for ok in self.only_if))


# The shared vmr infrastructure a model-side package may use besides the public renderers API.
SHARED = ("vmr.data", "vmr.checkpoint", "vmr.meshreg", "vmr.io", "vmr.errors", "vmr.runtime")
# Model-side packages -> the other model-side packages each may build on (one line per package).
CLIENTS = {
    "vmr.model": ("vmr.eval",),
    "vmr.adapt": ("vmr.model", "vmr.eval", "vmr.segment"),
    "vmr.eval": (),
    "vmr.segment": (),
}

RULES = [
    Rule("vmr", forbid=("renderers.backends",), why="vmr reaches a backend by its name through the public API"),
    Rule("vmr", forbid=("vmr_bench", "benchmarks"), why="`vmr bench` is found through the vmr.commands entry point"),
    Rule("renderers", forbid=("vmr", "vmr_bench", "benchmarks"), why="renderers stands alone"),
] + [
    Rule(pkg, only=SHARED + others, only_if=(public_renderers,),
         why="model-side code uses only the public renderers modules and vmr.data (plus shared infrastructure)")
    for pkg, others in CLIENTS.items()
]  # fmt: skip


def backend_rules(root: Path) -> list[Rule]:
    """One rule per backend folder: it imports no other backend; the Mitsuba reference imports none."""
    folder = root / "renderers" / "backends"
    names = sorted(p.name for p in folder.iterdir() if (p / "__init__.py").is_file()) if folder.is_dir() else []
    backends = tuple(f"renderers.backends.{n}" for n in names)
    rules = [Rule(b, forbid=tuple(o for o in backends if o != b), why="a backend never imports another") for b in backends]
    rules.append(Rule("renderers.reference", forbid=backends, why="the reference sits beside the backends"))
    return rules


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(root: Path, path: Path) -> list[tuple[int, str]]:
    """(line, dotted target) of every import in the file at ``path``."""
    module = module_name(root, path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            found.append((node.lineno, target))
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names if alias.name != "*"]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            fn = node.func
            called = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", None)
            if called in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def violations(root: Path) -> list[str]:
    """Every import under ``root`` that breaks a rule, as "module:line imports target (why)"."""
    rules = RULES + backend_rules(root)
    out = []
    for top in FIRST_PARTY:
        for path in sorted((root / top).rglob("*.py")) if (root / top).is_dir() else []:
            module = module_name(root, path)
            for line, target in imports_of(root, path):
                for rule in rules:
                    if _under(module, rule.source) and rule.broken_by(target):
                        out.append(f"{module}:{line} imports {target} ({rule.why})")
    return out


def test_source_tree_keeps_its_layers():
    found = violations(ROOT)
    assert not found, "layering broken:\n" + "\n".join(found)


def test_the_checker_reads_the_real_tree():
    """The walk sees the real packages and their imports (an empty walk would pass vacuously)."""
    names = {module_name(ROOT, p) for p in (ROOT / "renderers").rglob("*.py")}
    assert {"renderers.api", "renderers.backends.torch", "renderers.backends.warp.backend"} <= names
    targets = {t for _, t in imports_of(ROOT, ROOT / "renderers" / "backends" / "torch" / "raster.py")}
    assert "renderers.binning" in targets  # a relative import, resolved
    assert len(backend_rules(ROOT)) >= 4  # torch, warp, drjit and the reference


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_checker_catches_planted_bad_imports(tmp_path):
    clean = {
        "renderers/__init__.py": "from . import api\n",
        "renderers/api.py": "import torch\n",
        "renderers/_private.py": "",
        "renderers/backends/__init__.py": "from . import torch as _torch\n",
        "renderers/backends/torch/__init__.py": "from ...registry import register\n",
        "renderers/backends/torch/terms.py": "from ...constants import AREA_EPS\n",
        "renderers/backends/warp/__init__.py": "",
        "renderers/reference/__init__.py": "from .. import backends\n",
        "vmr/__init__.py": "",
        "vmr/data/__init__.py": "",
        "vmr/model/__init__.py": "import renderers\nfrom renderers.api import rasterize\nfrom vmr.data import x\n",
        "vmr_bench/__init__.py": "from renderers.backends.torch import terms\nimport vmr\n",
    }
    _write(tmp_path, clean)
    assert violations(tmp_path) == []
    planted = {
        "vmr/bad.py": "from renderers.backends.torch import terms\n",
        "vmr/lazy.py": "def f():\n    import importlib\n    return importlib.import_module('vmr_bench.driver')\n",
        "renderers/backends/warp/kern.py": "from ..torch import terms\n",
        "renderers/cams.py": "def f():\n    from vmr import fit\n",
        "renderers/reference/ref.py": "from ..backends.warp import kern\n",
        "vmr/model/m.py": "from vmr.fit import fit\nfrom renderers import _private\n",
    }
    _write(tmp_path, planted)
    found = violations(tmp_path)
    expected = {
        "vmr.bad:1 imports renderers.backends.torch",
        "vmr.lazy:3 imports vmr_bench.driver",
        "renderers.backends.warp.kern:1 imports renderers.backends.torch",
        "renderers.cams:2 imports vmr",
        "renderers.reference.ref:1 imports renderers.backends.warp",
        "vmr.model.m:1 imports vmr.fit",
        "vmr.model.m:2 imports renderers._private",
    }
    heads = {f.split(" (")[0] for f in found}
    assert expected <= heads, f"missed: {expected - heads}"
    assert {h.split(":")[0] for h in heads} == {e.split(":")[0] for e in expected}  # no false alarms elsewhere
