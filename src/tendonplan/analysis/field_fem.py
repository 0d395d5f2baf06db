"""The electrostatic finite-element solve on a `FieldMesh`: ∇·(ε∇φ) = 0, P1 tetrahedra.

Weak form, for φ = g on the Dirichlet faces (electrodes, grounded walls) and test functions v
that vanish there:

    ∫_Ω ε_r ∇φ·∇v dx + ∫_Γopen ε_r (r̂·n / r) φ v ds = 0

Faces with no condition are symmetry planes (∂φ/∂n = 0, the natural condition). An *open*
face stands for space going on to infinity: there φ is taken to fall like a point charge's
potential seen from `open_centre`, ∂φ/∂n = -(r̂·n) φ / r (the first-order Bayliss–Turkel
condition), which is exact for the monopole part of the far field, so a box a few arm lengths
away gives the potential near the arm to well under a percent where a grounded box would
still be off by the ratio of the electrode's size to the box's (tests/test_field.py measures it).

ε_r is constant per region; the vacuum permittivity cancels from a problem without free charge
and is left out. scikit-fem assembles the stiffness and the open-face terms; the reduced system
is solved either directly (SuperLU) or by conjugate gradients preconditioned with a
smoothed-aggregation algebraic multigrid V-cycle (pyamg), which is what keeps a few hundred
thousand unknowns within seconds.

E = -∇φ is constant in each tetrahedron (P1); it is reported per tetrahedron and, at a point,
as the value of the tetrahedron holding it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from tendonplan.analysis.field_mesh import MAX_THREADS, FieldMesh
from tendonplan.config import Checked, checked, ge, gt, le, one_of

SOLVERS = ("auto", "direct", "amg-cg")
Dirichlet = float | Callable[[np.ndarray], np.ndarray]  # volts, or volts at points (n, 3) m


class FieldSolveError(RuntimeError):
    """The linear solve did not converge (a bug or a broken mesh, not bad input)."""


@dataclass(frozen=True)
class SolverParams(Checked):
    """How the linear system is solved; `auto` is direct below `direct_max_unknowns`."""

    solver: str = checked("auto", one_of(*SOLVERS))
    rtol: float = checked(1e-10, gt(0.0), le(1e-3))  # CG: relative residual ‖r‖/‖b‖
    max_iterations: int = checked(1000, ge(1), le(100_000))
    direct_max_unknowns: int = checked(20_000, ge(0), le(10_000_000))


@dataclass
class Potential:
    """A solved field: nodal potential (V), per-tet E = -∇φ (V/m) and how it was solved."""

    mesh: FieldMesh
    phi_v: np.ndarray
    e_tet_v_per_m: np.ndarray
    unknowns: int
    solver: str
    iterations: int
    residual: float
    assemble_s: float
    solve_s: float
    _locator: TetLocator | None = None

    @property
    def e_norm_tet(self) -> np.ndarray:
        """|E| per tet (V/m)."""
        return np.linalg.norm(self.e_tet_v_per_m, axis=1)

    def locator(self) -> TetLocator:
        if self._locator is None:
            self._locator = TetLocator(self.mesh)
        return self._locator

    def at(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """φ (V) and E (V/m) at points (n, 3), and the holding tet (-1: outside the mesh, e.g.
        inside an electrode; φ and E are NaN there)."""
        tet, lam = self.locator().find(points_m)
        phi = np.full(len(points_m), np.nan)
        e = np.full((len(points_m), 3), np.nan)
        ok = tet >= 0
        phi[ok] = np.einsum("ij,ij->i", lam[ok], self.phi_v[self.mesh.tets[tet[ok]]])
        e[ok] = self.e_tet_v_per_m[tet[ok]]
        return phi, e, tet


def solve_potential(mesh: FieldMesh, eps_r: Mapping[str, float], dirichlet: Mapping[str, Dirichlet],
                    open_faces: Mapping[str, np.ndarray] | None = None,
                    params: SolverParams | None = None) -> Potential:
    """Solve ∇·(ε_r∇φ) = 0 (module docstring). `eps_r` per region name (every region of the
    mesh must be given), `dirichlet` per boundary label, `open_faces` per boundary label the
    centre (3,) m the far field is seen from; other faces are symmetry planes."""
    from skfem import Basis, ElementTetP0, ElementTetP1, MeshTet

    params = params or SolverParams()
    missing = [r for r in mesh.regions if r not in eps_r]
    if missing:
        raise ValueError(f"no relative permittivity for region(s) {', '.join(missing)}")
    unknown = sorted(set(dirichlet) - set(mesh.boundary))
    if unknown:
        raise ValueError(f"no boundary faces labelled {', '.join(unknown)}; the mesh has "
                         f"{', '.join(sorted(mesh.boundary))}")
    _check_memory(len(mesh.tets))
    t0 = time.perf_counter()
    skmesh = MeshTet(np.ascontiguousarray(mesh.points_m.T), np.ascontiguousarray(mesh.tets.T),
                     validate=False)
    # One quadrature point: ∇φ of P1 and ε_r are constant on a tet, so the centroid rule is
    # exact, and scikit-fem's default (4 points) took 33 s of a scene pose's 36 s solve.
    basis = Basis(skmesh, ElementTetP1(), intorder=1)
    eps_tet = np.array([eps_r[r] for r in mesh.regions])[mesh.tet_region]
    A = _stiffness(basis, basis.with_element(ElementTetP0()), eps_tet)
    for label, centre in (open_faces or {}).items():
        if label in mesh.boundary:
            A = A + _open_term(mesh, mesh.boundary[label], np.asarray(centre, float), eps_tet)
    x, fixed = _dirichlet_values(mesh, dirichlet)
    assemble_s = time.perf_counter() - t0
    free = np.flatnonzero(~fixed)
    A = A.tocsr()
    A_ff = A[free][:, free].tocsr()
    b_f = -(A[free][:, np.flatnonzero(fixed)] @ x[fixed])
    t1 = time.perf_counter()
    solver = params.solver
    if solver == "auto":
        solver = "direct" if len(free) <= params.direct_max_unknowns else "amg-cg"
    x_f, iterations, residual = _linear_solve(A_ff, b_f, solver, params)
    solve_s = time.perf_counter() - t1
    x[free] = x_f
    return Potential(mesh, x, tet_gradient(mesh, x) * -1.0, len(free), solver, iterations,
                     residual, assemble_s, solve_s)


# Peak memory of the assembly and solve per tetrahedron: 2.27 GiB for the 1.10 M tets of the
# paper arm's default mesh with scikit-fem's 4-point rule (benchmarks/field.py, /usr/bin/time
# -v), rounded up; the 1-point rule now used peaks at 1.64 GiB, so this errs on the safe side.
BYTES_PER_TET = 2400


def _check_memory(tets: int) -> None:
    """Refuse, before assembling, a mesh whose solve would not fit in the available memory (a
    scene's default mesh was killed by the OOM killer at 24 GiB): the user coarsens it instead."""
    from tendonplan.config import memory_complaint
    from tendonplan.errors import UserInputError

    complaint = memory_complaint(tets * BYTES_PER_TET, f"the field's assembly over {tets:,} tetrahedra")
    if complaint is not None:
        raise UserInputError(f"field: {complaint}; coarsen the mesh (--mesh-size-m, --mesh-max-m) or "
                             "narrow the scene window")


def _stiffness(basis, basis0, eps_tet: np.ndarray) -> sp.spmatrix:
    from skfem import BilinearForm
    from skfem.helpers import dot, grad

    @BilinearForm(nthreads=MAX_THREADS)
    def laplace(u, v, w):  # ε_r ∇u·∇v, ε_r constant per tet
        return w["eps"] * dot(grad(u), grad(v))

    # scikit-fem's COO entries summed into CSR by scipy directly: its own `assemble` first
    # scans the 16 entries a tet gives for zeros, 2 s of a million-tet assembly's 13.
    coo = laplace.coo_data(basis, eps=basis0.interpolate(eps_tet))
    return sp.csr_matrix((coo.data, (coo.indices[0], coo.indices[1])), shape=coo.shape)


def _open_term(mesh: FieldMesh, tris: np.ndarray, centre: np.ndarray,
               eps_tet: np.ndarray) -> sp.spmatrix:
    """∫ ε_r (r̂·n / r) φ v ds over the open triangles, P1, the weight at each centroid.

    On a triangle of area a the P1 mass matrix is a/12 · (1 + δij); (r̂·n)/r = ((x-c)·n)/|x-c|².
    """
    p = mesh.points_m[tris]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=1)
    normal /= 2 * area[:, None]
    r_vec = p.mean(axis=1) - centre
    weight = np.abs(np.einsum("ij,ij->i", r_vec, normal)) / np.einsum("ij,ij->i", r_vec, r_vec)
    weight *= _face_eps(mesh, tris, eps_tet)
    local = (np.ones((3, 3)) + np.eye(3)) / 12.0
    vals = (weight * area)[:, None, None] * local[None]
    rows = np.repeat(tris, 3, axis=1).ravel()
    cols = np.tile(tris, (1, 3)).ravel()
    n = len(mesh.points_m)
    return sp.coo_matrix((vals.ravel(), (rows, cols)), shape=(n, n))


def _face_eps(mesh: FieldMesh, tris: np.ndarray, eps_tet: np.ndarray) -> np.ndarray:
    """ε_r of the tet each boundary triangle belongs to (its one neighbour)."""
    n = len(mesh.points_m)
    faces = np.concatenate([np.sort(np.delete(mesh.tets, k, axis=1), axis=1) for k in range(4)])
    owner = np.tile(np.arange(len(mesh.tets)), 4)
    keys = _face_key(faces, n)
    order = np.argsort(keys)
    at = np.searchsorted(keys[order], _face_key(np.sort(tris, axis=1), n))
    return eps_tet[owner[order[np.clip(at, 0, len(order) - 1)]]]


def _face_key(faces: np.ndarray, n: int) -> np.ndarray:
    """One int64 per sorted triangle (exact below 2 million nodes: n³ < 2⁶³)."""
    if n >= 2_000_000:
        raise ValueError(f"{n} nodes: too many for the face key")
    f = faces.astype(np.int64)
    return (f[:, 0] * n + f[:, 1]) * n + f[:, 2]


def _dirichlet_values(mesh: FieldMesh, dirichlet: Mapping[str, Dirichlet]
                      ) -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros(len(mesh.points_m))
    fixed = np.zeros(len(mesh.points_m), dtype=bool)
    for label, value in dirichlet.items():
        nodes = np.unique(mesh.boundary[label])
        x[nodes] = value(mesh.points_m[nodes]) if callable(value) else float(value)
        fixed[nodes] = True
    if not fixed.any():
        raise ValueError("no Dirichlet faces: the potential is not determined")
    return x, fixed


def _linear_solve(A: sp.csr_matrix, b: np.ndarray, solver: str,
                  params: SolverParams) -> tuple[np.ndarray, int, float]:
    """x, iterations (0: direct), relative residual ‖Ax - b‖/‖b‖."""
    norm_b = float(np.linalg.norm(b)) or 1.0
    if solver == "direct":
        x = spla.splu(A.tocsc()).solve(b)
        return x, 0, float(np.linalg.norm(A @ x - b)) / norm_b
    import pyamg

    ml = pyamg.smoothed_aggregation_solver(A, symmetry="symmetric", max_coarse=500)
    count = [0]

    def step(_xk: np.ndarray) -> None:
        count[0] += 1

    x, info = spla.cg(A, b, rtol=params.rtol, maxiter=params.max_iterations,
                      M=ml.aspreconditioner(cycle="V"), callback=step)
    residual = float(np.linalg.norm(A @ x - b)) / norm_b
    if info != 0:
        raise FieldSolveError(f"pyamg-preconditioned CG stopped after {count[0]} iterations at "
                              f"relative residual {residual:.2e} (asked {params.rtol:.0e})")
    return x, count[0], residual


def tet_gradient(mesh: FieldMesh, phi: np.ndarray) -> np.ndarray:
    """∇φ per tet (M, 3) of the P1 interpolant: solve [x1-x0; x2-x0; x3-x0] g = [φ1-φ0, ...]."""
    p = mesh.points_m[mesh.tets]
    B = p[:, 1:] - p[:, :1]
    d = phi[mesh.tets[:, 1:]] - phi[mesh.tets[:, :1]]
    return np.linalg.solve(B, d[..., None])[..., 0]


class TetLocator:
    """Which tet holds each point, and its barycentric coordinates.

    First the k tets with the nearest centroids (k widened twice), which settles almost every
    point inside the mesh. The rest (a point in a big tet beside many small ones, or in no tet:
    inside a conductor, outside the domain) are settled exactly by size classes: tets whose
    centroid-to-vertex radius is at most R_c = 2^c R_min are kept in a k-d tree of their
    centroids, and a tet of class c that holds p has its centroid within R_c of p. A ball of
    R_c holds a few tens of class-c centroids, so this costs little where the scan of every
    bounding box it replaces took 0.05 s a point (3 min for a scene's section figure, whose
    plane crosses the cables)."""

    def __init__(self, mesh: FieldMesh) -> None:
        self.mesh = mesh
        p = mesh.points_m[mesh.tets]
        self.centroid = p.mean(axis=1)
        self.radius = np.linalg.norm(p - self.centroid[:, None, :], axis=2).max(axis=1)
        self.tree = cKDTree(self.centroid)
        self.origin = p[:, 0]
        self.inverse = np.linalg.inv(np.transpose(p[:, 1:] - p[:, :1], (0, 2, 1)))
        self._classes: list[tuple[float, np.ndarray, cKDTree]] | None = None  # built when needed

    def find(self, points_m: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
        """(tet (n,), -1 if none) and barycentric coordinates (n, 4)."""
        points = np.atleast_2d(np.asarray(points_m, float))
        tet = np.full(len(points), -1)
        lam = np.zeros((len(points), 4))
        todo = np.arange(len(points))
        for k in (16, 64, 256):
            if not todo.size:
                break
            k = min(k, len(self.mesh.tets))
            _, cand = self.tree.query(points[todo], k)
            cand = cand.reshape(len(todo), -1)
            todo = self._settle(points, todo, cand, tet, lam, tol)
        if todo.size:
            self._settle_by_class(points, todo, tet, lam, tol)
        return tet, lam

    def _barycentric(self, points: np.ndarray, cand: np.ndarray) -> np.ndarray:
        """(..., 4) barycentric coordinates of points (..., 3) in tets cand (...)."""
        l123 = np.einsum("...ij,...j->...i", self.inverse[cand], points - self.origin[cand])
        return np.concatenate([1.0 - l123.sum(axis=-1, keepdims=True), l123], axis=-1)

    def _settle(self, points: np.ndarray, todo: np.ndarray, cand: np.ndarray, tet: np.ndarray,
                lam: np.ndarray, tol: float) -> np.ndarray:
        """Settle the points `todo` found in one of their candidates cand (len(todo), k);
        return the rest."""
        l_all = self._barycentric(points[todo, None, :], cand)
        inside = (l_all >= -tol).all(axis=2)
        hit = inside.any(axis=1)
        first = inside.argmax(axis=1)
        tet[todo[hit]] = cand[hit, first[hit]]
        lam[todo[hit]] = l_all[hit, first[hit]]
        return todo[~hit]

    def _settle_by_class(self, points: np.ndarray, todo: np.ndarray, tet: np.ndarray,
                         lam: np.ndarray, tol: float) -> None:
        for radius, members, tree in self._size_classes():
            balls = tree.query_ball_point(points[todo], radius + tol)
            counts = np.fromiter((len(b) for b in balls), int, len(balls))
            if not counts.sum():
                continue
            which = np.repeat(np.arange(len(todo)), counts)
            cand = members[np.concatenate([np.asarray(b, int) for b in balls if b])]
            l_all = self._barycentric(points[todo[which]], cand)
            inside = np.flatnonzero((l_all >= -tol).all(axis=1))
            first = inside[np.unique(which[inside], return_index=True)[1]]
            tet[todo[which[first]]] = cand[first]
            lam[todo[which[first]]] = l_all[first]
            todo = todo[tet[todo] < 0]
            if not todo.size:
                return

    def _size_classes(self) -> list[tuple[float, np.ndarray, cKDTree]]:
        if self._classes is None:
            r_min = max(float(self.radius.min()), 1e-12)
            level = np.ceil(np.log2(np.maximum(self.radius / r_min, 1.0))).astype(int)
            self._classes = []
            for c in np.unique(level):
                members = np.flatnonzero(level == c)
                self._classes.append((r_min * 2.0 ** c, members, cKDTree(self.centroid[members])))
        return self._classes
