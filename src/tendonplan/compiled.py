"""CasADi functions as C, compiled once into shared libraries cached on disk by source hash.

The IK compiles its NLP (IPOPT loads the library); the planner's state kernel compiles a batch
loop around a generated function and calls it through ctypes. Both fall back to CasADi's own
(interpreted) evaluation when no C compiler is found or a build fails, so a machine without gcc
gets the same answers, only slower.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from tendonplan.config import atomic_path

COMPILE_TIMEOUT_S = 300


def cache_dir(kind: str) -> Path:
    """$TENDONPLAN_CACHE (or $XDG_CACHE_HOME, or ~/.cache)/tendonplan/<kind>."""
    root = os.environ.get("TENDONPLAN_CACHE") or os.environ.get("XDG_CACHE_HOME")
    return (Path(root) if root else Path.home() / ".cache") / "tendonplan" / kind


def c_compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def generated_source(function: ca.Function, name: str, dependencies: bool = False) -> str:
    """The C source CasADi writes for `function` (with its dependencies for an nlpsol)."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):  # casadi writes here
        options = {"with_header": False}
        written = (function.generate_dependencies(f"{name}.c", options) if dependencies
                   else function.generate(f"{name}.c", options))
        return (Path(tmp) / written).read_text()


def compiled_library(source: str, stem: str, kind: str, flags: str) -> Path | None:
    """The shared library built from `source` with `flags`, from the cache when it is there;
    None without a compiler or when the build fails (the caller then evaluates in CasADi)."""
    compiler = c_compiler()
    if compiler is None:
        return None
    digest = hashlib.sha256(source.encode() + flags.encode()).hexdigest()[:20]
    target = cache_dir(kind) / f"{stem}_{digest}.so"
    if target.is_file():
        return target
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{stem}.c"
        path.write_text(source)
        try:
            with atomic_path(target) as out:
                subprocess.run([compiler, *flags.split(), str(path), "-o", str(out), "-lm"],
                               check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
        except (OSError, subprocess.SubprocessError):
            return None
    return target
