"""A CasADi function of one configuration, evaluated for a whole batch in one compiled C loop.

`BatchFunction(f)` takes f(x, p) -> y, with x, p and y dense columns, and evaluates y for every
row of X (K, nx) with the same p. CasADi writes f as C; a loop over the rows is added to the same
source, the library is compiled once (cached by source hash, `tendonplan.compiled`), and ctypes
calls the loop with the numpy buffers: one foreign call per batch, no per-row Python. Measured on
the paper arm's planning kernel: ~5 µs for one row, ~0.5 µs a row along a 33-state segment,
against ~0.8 ms of numpy calls for the same quantities (`benchmarks/planning.py`).

Without a C compiler, or when the build fails, CasADi's own virtual machine evaluates f over the
columns of Xᵀ (the same expression graph, the same values up to rounding), so every caller
works on any machine; `compiled` says which path runs.
"""

from __future__ import annotations

import ctypes
import platform
from pathlib import Path

import casadi as ca
import numpy as np

from tendonplan.compiled import compiled_library, generated_source

_CFLAGS = "-O2 -fPIC -shared"
_LOOP = """
#include <stdlib.h>
int {name}_rows(int rows, const double* X, const double* P, double* Y) {{
  const casadi_real* arg[{n_arg}];
  casadi_real* res[{n_res}];
  casadi_int* iw = (casadi_int*) malloc(sizeof(casadi_int) * {n_iw});
  casadi_real* w = (casadi_real*) malloc(sizeof(casadi_real) * {n_w});
  int status = 0;
  if (!iw || !w) status = 1;
  arg[1] = P;
  for (int k = 0; k < rows && status == 0; ++k) {{
    arg[0] = X + (long) k * {nx};
    res[0] = Y + (long) k * {ny};
    status = {name}(arg, res, iw, w, 0);
  }}
  free(iw);
  free(w);
  return status;
}}
"""


class BatchFunction:
    """y = f(x, p) for every row x of X, one C call per batch (module docstring)."""

    def __init__(self, function: ca.Function, compile: bool = True) -> None:
        if function.n_in() != 2 or function.n_out() != 1:
            raise ValueError("a BatchFunction takes f(x, p) -> y")
        for size in (function.size_in(0), function.size_in(1), function.size_out(0)):
            if size[1] != 1:
                raise ValueError(f"x, p and y must be columns, got a {size[0]}x{size[1]} argument")
        self.function = function
        self.nx, self.np, self.ny = (function.numel_in(0), function.numel_in(1), function.numel_out(0))
        self._dense = ca.Function("dense", [function.sx_in(0), function.sx_in(1)],
                                  [ca.densify(function(function.sx_in(0), function.sx_in(1)))])
        self._rows = self._load(compile)

    @property
    def compiled(self) -> bool:
        return self._rows is not None

    def _load(self, compile: bool) -> ctypes._CFuncPtr | None:
        if not compile:
            return None
        name = "tp_kernel"
        f = ca.Function(name, [self._dense.sx_in(0), self._dense.sx_in(1)],
                        [self._dense(self._dense.sx_in(0), self._dense.sx_in(1))])
        source = generated_source(f, name) + _LOOP.format(
            name=name, n_arg=max(f.sz_arg(), 2), n_res=max(f.sz_res(), 1), n_iw=max(f.sz_iw(), 1),
            n_w=max(f.sz_w(), 1), nx=self.nx, ny=self.ny)
        library = compiled_library(source, "state_kernel", "kernels", kernel_cflags())
        return None if library is None else _entry(library, f"{name}_rows")

    def __call__(self, X: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(K, ny) for X (K, nx) and p (np,)."""
        return self.bind(p)(X)

    def bind(self, p: np.ndarray) -> BoundBatchFunction:
        """The function with p fixed (a planner's parameters do not change between batches)."""
        return BoundBatchFunction(self, p)


class BoundBatchFunction:
    """A BatchFunction with its parameters fixed: X (K, nx) -> Y (K, ny), nothing else per call."""

    def __init__(self, function: BatchFunction, p: np.ndarray) -> None:
        self.function = function
        self.p = np.array(p, dtype=float).reshape(function.np)  # owned: its address stays valid
        self._p_address = self.p.ctypes.data

    def __call__(self, X: np.ndarray) -> np.ndarray:
        f = self.function
        X = np.ascontiguousarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != f.nx:
            raise ValueError(f"X must be (K, {f.nx}), got {X.shape}")
        Y = np.empty((len(X), f.ny))
        if not len(X):
            return Y
        if f._rows is None:
            return np.asarray(f._dense.map(len(X))(X.T, self.p)).T.reshape(len(X), f.ny)
        if f._rows(len(X), X.ctypes.data, self._p_address, Y.ctypes.data) != 0:
            raise MemoryError("the compiled kernel could not allocate its work arrays")
        return Y


def kernel_cflags() -> str:
    """-O2, and SSE4.1 where this x86-64 CPU has it: floor() becomes one instruction (the
    collision screen's nearest grid nodes take a quarter less time). The flags are part of the
    cache key, so a machine without it builds its own library."""
    if platform.machine() in ("x86_64", "AMD64"):
        try:
            if " sse4_1 " in Path("/proc/cpuinfo").read_text().replace("\n", " "):
                return _CFLAGS + " -msse4.1"
        except OSError:
            pass
    return _CFLAGS


def _entry(library: Path, symbol: str) -> ctypes._CFuncPtr:
    fn = getattr(ctypes.CDLL(str(library)), symbol)
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return fn
