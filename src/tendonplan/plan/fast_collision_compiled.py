"""The collision screen's compiled path: `screen.c` through ctypes, behind the state kernel.

The state kernel writes each state's joint poses (`pose_outputs`); `CompiledScreen` hands them to
`tp_screen_rows` with one pose's slack fields and gets, per state, whether every proof holds and
which world pairs are left to coal. The bounds are the numpy path's (`fast_collision`), with one
refinement the numpy path lacks: a sphere the nearest grid node does not clear tries the other
corners of its cell. Both are conservative, and coal decides what either leaves open, so the
term's verdicts are the same on both paths; tests hold each against coal.

Why C and not more CasADi expressions: it branches where an expression graph cannot (a self
pair whose bounding spheres are apart skips its segment distance; the corners only for a sphere
that needs them). `benchmarks/planning.py` shows the collision term along 1 cm segments at
2.0 µs a state, coal included, against 5.8 µs with the expressions, and planning's median at
9–10 ms against 23 ms.
"""

from __future__ import annotations

import ctypes
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from tendonplan.compiled import compiled_library
from tendonplan.robot.kernel import kernel_cflags

if TYPE_CHECKING:
    from tendonplan.plan.fast_collision import PoseScreen, SelfScreen
    from tendonplan.robot.symbolic import RobotExpressions

SOURCE = Path(__file__).with_name("screen.c")
POSE_WIDTH = 12  # R row-major, then p

_i32, _i64, _f32, _f64 = (ctypes.POINTER(t) for t in (ctypes.c_int32, ctypes.c_int64, ctypes.c_float,
                                                      ctypes.c_double))


class _Screen(ctypes.Structure):
    """`tp_screen` of screen.c, field for field."""

    _fields_ = [("world_pairs", ctypes.c_int32), ("parts", ctypes.c_int32),
                ("groups", ctypes.c_int32), ("group_first", _i32), ("group_pose", _i32),
                ("group_offset", _i64), ("group_pair", _i32),
                ("sphere_local", _f64), ("sphere_radius", _f32), ("slack", _f32),
                ("origin", ctypes.c_double * 3), ("spacing", ctypes.c_double), ("inverse", ctypes.c_double),
                ("shape", ctypes.c_int64 * 3),
                ("capsules", ctypes.c_int32), ("capsule_pose", _i32), ("capsule_ends", _f64),
                ("self_pairs", ctypes.c_int32), ("pair_first", _i32), ("pair_second", _i32),
                ("pair_sphere2", _f64), ("pair_reach", _f64), ("pair_world", _i32)]


@cache
def screen_library() -> ctypes.CDLL | None:
    """screen.c compiled (cached by source hash), None without a C compiler or when the build
    fails: the term then keeps its numpy path."""
    library = compiled_library(SOURCE.read_text(), "screen", "kernels", kernel_cflags())
    return None if library is None else ctypes.CDLL(str(library))


@cache
def screen_rows() -> ctypes._CFuncPtr | None:
    """screen.c's tp_screen_rows with its argument types, or None (`screen_library`)."""
    library = screen_library()
    if library is None:
        return None
    fn = library.tp_screen_rows
    fn.argtypes = [ctypes.POINTER(_Screen), ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p,
                   ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return fn


def pose_outputs(ex: RobotExpressions, joints: np.ndarray) -> ca.SX:
    """The base-frame poses of `joints` as one column, POSE_WIDTH values each."""
    values = []
    for j in joints.tolist():
        R, p = ex.model.joint_pose(j)
        values.extend([R[a, b] for a in range(3) for b in range(3)] + [p[a] for a in range(3)])
    return ca.vertcat(*values)


def _pointer(array: np.ndarray, kind: type) -> ctypes._Pointer:
    return array.ctypes.data_as(kind)


class ScreenLayout:
    """What screen.c needs of a term that does not change with the pose: the spheres (in the
    term's placement order) grouped by geometry, the capsules and self pairs, and which joint
    pose each rides on."""

    def __init__(self, sphere_geometry: np.ndarray, sphere_joint: np.ndarray, sphere_local: np.ndarray,
                 sphere_radius: np.ndarray, sphere_pair: np.ndarray, self_screen: SelfScreen,
                 world_pairs: int, slack_m: float) -> None:
        """`sphere_pair` (parts, S): the world pair a sphere opens against each part, or -1."""
        self.joints = np.unique(np.concatenate([sphere_joint, self_screen.capsule_joint]))
        index = {int(j): k for k, j in enumerate(self.joints)}
        cuts = np.flatnonzero(np.diff(sphere_geometry)) + 1
        self.group_first = np.r_[0, cuts, len(sphere_geometry)].astype(np.int32)
        if len(np.unique(sphere_geometry[self.group_first[:-1]])) != len(cuts) + 1:
            raise ValueError("each geometry's spheres must be contiguous")
        self.first = self.group_first[:-1].astype(np.intp)
        self.group_pose = np.array([index[int(j)] for j in sphere_joint[self.first]], np.int32)
        self.group_pair = np.ascontiguousarray(sphere_pair[:, self.first], np.int32)  # (parts, groups)
        if np.any(sphere_pair != np.repeat(self.group_pair, np.diff(self.group_first), axis=1)):
            raise ValueError("a geometry's spheres must open the same world pairs")
        self.sphere_local = np.ascontiguousarray(sphere_local, np.float64)
        self.sphere_radius = (np.asarray(sphere_radius) + slack_m).astype(np.float32)
        self.capsule_pose = np.array([index[int(j)] for j in self_screen.capsule_joint], np.int32)
        self.capsule_ends = np.ascontiguousarray(
            np.hstack([self_screen.capsule_a, self_screen.capsule_b]), np.float64)
        self.pair_first = self_screen.first.astype(np.int32)
        self.pair_second = self_screen.second.astype(np.int32)
        self.pair_sphere2 = np.ascontiguousarray(self_screen.sphere_reach**2, np.float64)
        self.pair_reach = np.ascontiguousarray(self_screen.reach, np.float64)
        self.pair_world = self_screen.pair_ids.astype(np.int32)
        self.world_pairs = world_pairs


class CompiledScreen:
    """screen.c over one pose's fields: kernel rows of joint poses -> (free, open pairs)."""

    def __init__(self, layout: ScreenLayout, pose: PoseScreen, moving: np.ndarray) -> None:
        fn = screen_rows()
        if fn is None:
            raise RuntimeError("screen.c is not compiled on this machine")
        self._fn = fn
        self.layout = layout
        # A geometry's spheres share its margins, so one field offset per group and part.
        offset = pose.offset[:, moving]
        if np.any(offset != np.repeat(offset[:, layout.first], np.diff(layout.group_first), axis=1)):
            raise ValueError("a geometry's spheres must share their fields")
        self._offset = np.ascontiguousarray(offset[:, layout.first], np.int64)  # (parts, groups)
        self._slack = pose.slack  # float32, owned by the pose screen
        grid = pose.grid
        L = layout
        self._struct = _Screen(
            L.world_pairs, self._offset.shape[0],
            len(L.group_pose), _pointer(L.group_first, _i32), _pointer(L.group_pose, _i32),
            _pointer(self._offset, _i64),
            _pointer(L.group_pair, _i32), _pointer(L.sphere_local, _f64), _pointer(L.sphere_radius, _f32),
            _pointer(self._slack, _f32),
            (ctypes.c_double * 3)(*grid.origin.tolist()), grid.spacing, 1.0 / grid.spacing,
            (ctypes.c_int64 * 3)(*grid.shape),
            len(L.capsule_pose), _pointer(L.capsule_pose, _i32), _pointer(L.capsule_ends, _f64),
            len(L.pair_first), _pointer(L.pair_first, _i32), _pointer(L.pair_second, _i32),
            _pointer(L.pair_sphere2, _f64), _pointer(L.pair_reach, _f64), _pointer(L.pair_world, _i32))

    def __call__(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(free (K,) bool, open (K, world pairs) bool) for `poses` (K, joints × POSE_WIDTH), a
        view into the kernel's rows (its row stride is read, so no copy is made)."""
        K = len(poses)
        if poses.dtype != np.float64 or poses.strides[1] != 8 or poses.shape[1] != POSE_WIDTH * len(
                self.layout.joints):
            raise ValueError(f"joint poses must be float64 rows of {POSE_WIDTH * len(self.layout.joints)}")
        open_ = np.empty((K, self.layout.world_pairs), np.uint8)
        free = np.empty(K, np.uint8)
        if K:  # nothing here is written but the outputs: threads may share this screen
            self._fn(ctypes.byref(self._struct), K, poses.strides[0] // 8, poses.ctypes.data,
                     open_.ctypes.data, free.ctypes.data)
        return free.view(bool), open_.view(bool)
