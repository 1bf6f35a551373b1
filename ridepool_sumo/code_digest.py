"""The code digest of a run: a hash of the code that run executes, so that a study reuses a run
exactly while nothing it ran has changed.

*Which code*: the modules of the package reachable by imports (module- or function-level) from the
run's entry (:data:`ENTRY`), except the other backends' packages (:data:`BACKEND_PACKAGES`): a
static run never loads the SUMO backend, so editing it keeps a study's static runs; the
applications (``ridepool_sumo/apps``) are not reachable from the entry at all, and this module is
left out too (how digests are computed is not what a run computes). *Of what*: each
module's syntax tree without docstrings (comments never reach it), so a doc edit or a reformat
keeps the digest and any change to what runs changes it. Python's ``ast`` may differ between
Python versions; the manifest records the version.
"""

from __future__ import annotations

import ast
import hashlib
import os
import sys
from functools import lru_cache
from pathlib import Path

from ridepool_sumo.paths import cache_dir

PACKAGE = "ridepool_sumo"
ENTRY = "ridepool_sumo.sim.simulation"
BACKEND_PACKAGES = {"static": "ridepool_sumo.sim.static_backend", "sumo": "ridepool_sumo.sim.sumo"}


def module_file(name: str, root: Path) -> Path | None:
    """The file of package module ``name`` under ``root`` (the folder holding the package)."""
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imported(tree: ast.AST, name: str, is_package: bool) -> set[str]:
    """Package modules a module's code imports anywhere in it (and the packages they sit in)."""
    found: set[str] = set()
    here = name if is_package else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = here.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # "from pkg import module"
    out = set()
    for mod in found:
        if mod == PACKAGE or mod.startswith(PACKAGE + "."):
            parts = mod.split(".")
            out.update(".".join(parts[:k]) for k in range(1, len(parts) + 1))
    return out


def run_modules(backend: str, root: Path) -> dict[str, Path]:
    """The package modules a run of ``backend`` may execute, by name."""
    others = tuple(p for b, p in BACKEND_PACKAGES.items() if b != backend)
    todo, seen = [ENTRY, BACKEND_PACKAGES[backend]], {}
    while todo:
        name = todo.pop()
        if name in seen or name == __name__ or any(name == o or name.startswith(o + ".") for o in others):
            continue
        path = module_file(name, root)
        if path is None:  # a name imported from a module, not a module
            continue
        seen[name] = path
        todo.extend(_imports_in(path.read_bytes(), name, path.name == "__init__.py"))
    return seen


@lru_cache(maxsize=1024)
def _imports_in(source: bytes, name: str, is_package: bool) -> frozenset[str]:
    """:func:`_imported` of a module's source, parsed once per content (a study asks for every
    run; a copy of the package shares the parse of every file it did not edit)."""
    return frozenset(_imported(ast.parse(source), name, is_package))


class _StripStrings(ast.NodeTransformer):
    """Drops statements that are a bare string: docstrings, and the attribute docstrings that
    follow a constant or a field (no-ops at run time)."""

    def visit_Expr(self, node: ast.Expr) -> ast.AST | None:
        if isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            return None
        return node

    def generic_visit(self, node: ast.AST) -> ast.AST:
        super().generic_visit(node)
        if getattr(node, "body", None) == []:  # a body that was only a docstring
            node.body = [ast.Pass()]
        return node


def _without_docstrings(tree: ast.AST) -> ast.AST:
    return _StripStrings().visit(tree)


@lru_cache(maxsize=1024)
def _code_digest_of(source: bytes) -> bytes:
    tree = _without_docstrings(ast.parse(source))
    return hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).digest()


def source_digest(path: Path) -> bytes:
    """Hash of a Python file's code: its syntax tree without docstrings (parsed once per content)."""
    return _code_digest_of(path.read_bytes())


def _code_record(backend: str, root: Path) -> bytes:
    """What the digest hashes of the package's modules a run of ``backend`` executes: each one's
    name and :func:`source_digest`, in name order."""
    return b"".join(
        name.encode() + b"\0" + source_digest(path) for name, path in sorted(run_modules(backend, root).items())
    )


def _stored_code_record(backend: str, root: Path) -> bytes:
    """:func:`_code_record`, kept on disk (the cache folder) under the size and modification time
    of every file of the package and the Python version: parsing them takes a second, which every
    run process and every command would otherwise spend before its first step."""
    package = root / PACKAGE
    stats = sorted(
        (str(p.relative_to(root)), st.st_mtime_ns, st.st_size) for p in package.rglob("*.py") if (st := p.stat())
    )
    key = hashlib.sha256(repr((backend, str(root), sys.version, stats)).encode()).hexdigest()[:24]
    stored = cache_dir() / "code-digest" / f"{key}.bin"
    try:
        return stored.read_bytes()
    except OSError:
        pass
    record = _code_record(backend, root)
    try:
        stored.parent.mkdir(parents=True, exist_ok=True)
        tmp = stored.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(record)
        tmp.replace(stored)
    except OSError:  # a read-only cache: computed every time
        pass
    return record


def engine_digest(backend: str, root: Path, files: dict[str, Path] | None = None) -> str:
    """The digest of the code a run of ``backend`` executes, and of ``files`` (name: path; its
    scenario's, as bytes: SUMO reads them)."""
    h = hashlib.sha256()
    h.update(_stored_code_record(backend, root))
    for name, path in (files or {}).items():
        h.update(b"\0" + name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]
