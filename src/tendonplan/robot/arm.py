"""The paper arm: its parameters, and its export as a URDF with equivalent joints plus cable routing.

This is the only module that knows the paper arm's dimensions (arm-model.md). Everything else
reads the URDF and the routing file it writes.

Chain (arm-model.md, "Transforms", with two design parameters beyond the paper, both 0 there):

    O1 --Rz(θm1) Ry(θb1) Rz(θr1-θm1)--> . --Tz(h)--> o1 --Tz(l)--> C --Ty(e) Rx(α)--> . --Tz(k2)--> O2
    O2 --Rz(θm2) Ry(θb2) Rz(θr2-θm2)--> . --Tz(h)--> o2 --Rx(β) Tz(l_probe)--> tip

e = `elbow_offset_m`: the elbow axis sits off the upper arm's axis, at (0, e, 0) in C, on a bracket
that also carries the elbow cables' anchors A± = (0, e ± k1, 0). β = `probe_bend_deg`: the probe
is a straight rod leaving o2 along o2's +Z turned by β about o2's X; the tip frame's +Z is the
rod (the sensor axis). Both at 0 give the paper's arm, and the export byte for byte as before.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from tendonplan.config import (
    LENGTH,
    MAX_LENGTH_M,
    Checked,
    Rule,
    above,
    checked,
    ge,
    gt,
    le,
    load_dataclass,
    to_toml,
    write_text_atomic,
)
from tendonplan.robot.routing import MAX_TENSION_N

COORDINATES = ("theta_m1", "theta_r1", "theta_b1", "alpha", "theta_m2", "theta_r2", "theta_b2")
URDF_NAME = "paper_arm.urdf"
ROUTING_NAME = "paper_arm.routing.toml"
TIP_FRAME = "probe_tip"


# What physics allows the paper arm besides lengths: bodies of some mass (a tonne would not
# hang from cables), angles its joints can turn, tensions a cable holds.
_MASS: tuple[Rule, ...] = (ge(0.0), le(1000.0))
# A joint limit below 0.1° is a locked joint, not a limit (and a subnormal one is 0 rad).
MIN_LIMIT_DEG = 0.1
_CABLE_JOINT_ANGLE: tuple[Rule, ...] = (ge(MIN_LIMIT_DEG), le(90.0))  # the paper's bend < 90°
# The elbow sheave's cables run the upper arm's length on one body: an arm much shorter than a
# millimetre leaves them no direction (a fuzzed 2e-16 m arm with a sheave failed in the model).
MIN_UPPER_ARM_M = 1e-3


@dataclass(frozen=True)
class PaperArmMasses(Checked):
    """Point masses of the paper arm's bodies in kg (arm-model.md mass split, an assumption)."""

    shoulder_fixed_kg: float = checked(1.0, *_MASS)
    shoulder_moving_kg: float = checked(0.6, *_MASS)
    upper_arm_kg: float = checked(1.4, *_MASS)
    intermediate_kg: float = checked(0.4, *_MASS)
    wrist_fixed_kg: float = checked(0.4, *_MASS)
    wrist_moving_kg: float = checked(0.5, *_MASS)
    probe_kg: float = checked(0.4, *_MASS)


@dataclass(frozen=True)
class PaperArmGeometry(Checked):
    """Collision radii and thicknesses in m (assumptions: the paper gives no body sizes)."""

    platform_radius_m: float = checked(0.06, *LENGTH)
    platform_thickness_m: float = checked(0.01, *LENGTH)
    shaft_radius_m: float = checked(0.012, *LENGTH)
    upper_arm_radius_m: float = checked(0.02, *LENGTH)
    intermediate_radius_m: float = checked(0.02, *LENGTH)
    probe_radius_m: float = checked(0.008, *LENGTH)


@dataclass(frozen=True)
class PaperArmParams(Checked):
    """Dimensions, limits, cable and mass parameters of the paper arm (defaults: arm-model.md)."""

    joint_height_m: float = checked(0.15, *LENGTH)  # h
    anchor_radius_m: float = checked(0.05, *LENGTH)  # p = q = d / 2
    elbow_bracket_m: float = checked(0.05, *LENGTH)  # k1
    intermediate_link_m: float = checked(0.10, *LENGTH)  # k2
    upper_arm_m: float = checked(0.65, ge(MIN_UPPER_ARM_M), le(MAX_LENGTH_M))  # l
    probe_length_m: float = checked(0.05, *LENGTH)  # l_probe (assumption)
    # β: the sensor axis turned from the wrist axis about o2's X. The design range stops at
    # ±120°: further and the sensor looks back along the arm it is mounted on.
    probe_bend_deg: float = checked(0.0, ge(-120.0), le(120.0))
    elbow_offset_m: float = checked(0.0, ge(-0.3), le(0.3))  # e: elbow axis off the arm axis, +Y of C
    # r: the elbow cables' guide. 0 is the paper's straight cables from the bracket tips (moment
    # arm ∝ cos α, none at ±90°); r > 0 lays them on a sheave concentric with the elbow axis,
    # L5,6 = L0 ± r α, a constant moment arm r.
    elbow_sheave_radius_m: float = checked(0.0, ge(0.0), le(0.3))
    bend_direction_limit_deg: float = checked(60.0, *_CABLE_JOINT_ANGLE)  # |θm|
    roll_limit_deg: float = checked(60.0, *_CABLE_JOINT_ANGLE)  # |θr|
    bend_limit_deg: float = checked(60.0, *_CABLE_JOINT_ANGLE)  # |θb|
    elbow_limit_deg: float = checked(110.0, ge(MIN_LIMIT_DEG), le(180.0))  # |α|
    cable_stiffness_n_per_m: float = checked(1000.0, gt(0.0))
    tension_min_n: float = checked(5.0, ge(0.0), le(MAX_TENSION_N))
    tension_max_n: float = checked(600.0, above("tension_min_n"), le(MAX_TENSION_N))
    joint_speed_rad_s: float = checked(1.0, gt(0.0), le(100.0))
    masses: PaperArmMasses = field(default_factory=PaperArmMasses)
    geometry: PaperArmGeometry = field(default_factory=PaperArmGeometry)

    @classmethod
    def load(cls, path: str | Path) -> PaperArmParams:
        """Read from a TOML file with a [paper_arm] table; unknown keys are rejected."""
        return load_dataclass(cls, path, table="paper_arm")

    def save(self, path: str | Path) -> Path:
        return write_text_atomic(path, to_toml(self, table="paper_arm"))

    def scaled(self, k: float) -> PaperArmParams:
        """The same arm with every length (the `_m` fields) and every collision size times k;
        masses, angles and tension limits unchanged (the paper's 1:2 arm is scaled(0.5))."""
        lengths = {f.name: getattr(self, f.name) * k for f in dataclasses.fields(self)
                   if f.name.endswith("_m")}
        geometry = dataclasses.replace(self.geometry, **{f.name: getattr(self.geometry, f.name) * k
                                                         for f in dataclasses.fields(self.geometry)})
        return dataclasses.replace(self, geometry=geometry, **lengths)

    def limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """Box limits on q = [θm1, θr1, θb1, α, θm2, θr2, θb2] in rad."""
        m, r, b = self.bend_direction_limit_deg, self.roll_limit_deg, self.bend_limit_deg
        upper = np.radians([m, r, b, self.elbow_limit_deg, m, r, b])
        return -upper, upper


# ----------------------------------------------------------------------------------------------
# URDF


def _fmt(x: float) -> str:
    """Shortest round-tripping number text: exact, and stable so exports compare byte for byte."""
    # + 0.0 turns -0.0 into 0.0 (repr gives "-0.0", never "-0"): a zero is written one way.
    return repr(float(x) + 0.0)


def _vec(v: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_fmt(float(c)) for c in v)


def _origin(xyz: tuple[float, float, float] = (0.0, 0.0, 0.0),
            rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> str:
    return f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>'


def _inertial(mass: float, z: float, ixx: float, izz: float) -> str:
    return (
        f"    <inertial>\n      {_origin((0.0, 0.0, z))}\n      <mass value=\"{_fmt(mass)}\"/>\n"
        f'      <inertia ixx="{_fmt(ixx)}" ixy="0" ixz="0" iyy="{_fmt(ixx)}" iyz="0" '
        f'izz="{_fmt(izz)}"/>\n    </inertial>\n'
    )


def _rod_inertial(mass: float, length: float, radius: float, z: float) -> str:
    """Solid cylinder along z: plausible inertia of a link carrying a point mass at its middle."""
    return _inertial(mass, z, mass * (3 * radius**2 + length**2) / 12.0, 0.5 * mass * radius**2)


def _cylinder(name: str, radius: float, length: float, z: float = 0.0,
              origin: str | None = None) -> str:
    """Collision and visual cylinder along the link's z at height z, or at any `origin`."""
    where = origin or _origin((0.0, 0.0, z))
    return (
        f'    <collision name="{name}">\n      {where}\n'
        f'      <geometry><cylinder radius="{_fmt(radius)}" length="{_fmt(length)}"/></geometry>\n'
        f"    </collision>\n"
        f'    <visual name="{name}">\n      {where}\n'
        f'      <geometry><cylinder radius="{_fmt(radius)}" length="{_fmt(length)}"/></geometry>\n'
        f"    </visual>\n"
    )


def _link(name: str, body: str = "") -> str:
    return f'  <link name="{name}">\n{body}  </link>\n' if body else f'  <link name="{name}"/>\n'


def _joint(name: str, kind: str, parent: str, child: str, z: float = 0.0,
           axis: str | None = None, limit: tuple[float, float, float] | None = None,
           origin: str | None = None) -> str:
    """A joint at height z on the parent's z axis, or at any `origin`."""
    lines = [f'  <joint name="{name}" type="{kind}">', f"    {origin or _origin((0.0, 0.0, z))}",
             f'    <parent link="{parent}"/>', f'    <child link="{child}"/>']
    if axis is not None:
        lines.append(f'    <axis xyz="{axis}"/>')
    if limit is not None:
        lo, hi, speed = limit
        lines.append(f'    <limit lower="{_fmt(lo)}" upper="{_fmt(hi)}" effort="100" '
                     f'velocity="{_fmt(speed)}"/>')
    lines.append("  </joint>")
    return "\n".join(lines) + "\n"


def _platform_disc(p: PaperArmParams, name: str) -> str:
    g = p.geometry
    return _cylinder(name, g.platform_radius_m, g.platform_thickness_m, 0.0)


def _cable_joint(p: PaperArmParams, side: str, fixed_link: str, mass: float) -> str:
    """3-DOF cable joint as Z-Y-Z revolutes at O, then Tz(h) to the moving platform o."""
    h, g = p.joint_height_m, p.geometry
    m, b = math.radians(p.bend_direction_limit_deg), math.radians(p.bend_limit_deg)
    c = m + math.radians(p.roll_limit_deg)  # c = θr - θm: bounding box of the paper limits
    speed = p.joint_speed_rad_s
    u1, u2, u3, moving = f"{side}_u1", f"{side}_u2", f"{side}_u3", f"{side}_moving"
    moving_body = (
        _inertial(mass, 0.0, 0.25 * mass * g.platform_radius_m**2, 0.5 * mass * g.platform_radius_m**2)
        + _platform_disc(p, f"{side}_moving_platform")
        + _cylinder(f"{side}_shaft", g.shaft_radius_m, h, -0.5 * h)
    )
    return (
        _joint(f"{side}_a", "revolute", fixed_link, u1, axis="0 0 1", limit=(-m, m, speed))
        + _link(u1)
        + _joint(f"{side}_b", "revolute", u1, u2, axis="0 1 0", limit=(-b, b, speed))
        + _link(u2)
        + _joint(f"{side}_c", "revolute", u2, u3, axis="0 0 1", limit=(-c, c, 2 * speed))
        + _link(u3)
        + _joint(f"{side}_platform", "fixed", u3, moving, z=h)
        + _link(moving, moving_body)
    )


def _elbow_bracket(p: PaperArmParams) -> str:
    """The bracket from the upper arm's axis to an offset elbow axis: a cylinder along C's Y of the
    upper arm's radius, so the offset leaves no gap in the collision body (none without offset)."""
    e = p.elbow_offset_m
    if e == 0.0:
        return ""
    # Rx(-π/2) turns the cylinder's z onto +Y; the middle of the bracket is at e/2.
    where = _origin((0.0, 0.5 * e, 0.0), (-0.5 * math.pi, 0.0, 0.0))
    return _cylinder("elbow_bracket", p.geometry.upper_arm_radius_m, abs(e), origin=where)


def _probe_origin(p: PaperArmParams) -> str:
    """o2 to tip: Rx(β) Tz(l_probe), one fixed joint at Rx(β)(0, 0, l_probe) turned by Rx(β).

    One joint (not a bent frame plus a straight one) keeps the link list of every design the same
    and the bend-0 export byte for byte the paper's; sin 0 = 0 and cos 0 = 1 exactly."""
    lp, beta = p.probe_length_m, math.radians(p.probe_bend_deg)
    return _origin((0.0, -lp * math.sin(beta), lp * math.cos(beta)), (beta, 0.0, 0.0))


def paper_arm_urdf(p: PaperArmParams) -> str:
    """URDF text of the paper arm with equivalent joints (arm-model.md, "URDF with equivalent joints")."""
    g, ms = p.geometry, p.masses
    l, k2, lp = p.upper_arm_m, p.intermediate_link_m, p.probe_length_m
    alpha = math.radians(p.elbow_limit_deg)

    def platform(name: str, mass: float) -> str:
        r = g.platform_radius_m
        return _link(name, _inertial(mass, 0.0, 0.25 * mass * r**2, 0.5 * mass * r**2)
                     + _platform_disc(p, f"{name}_platform"))

    body = (
        platform("shoulder_fixed", ms.shoulder_fixed_kg)
        + _cable_joint(p, "shoulder", "shoulder_fixed", ms.shoulder_moving_kg)
        + _joint("upper_arm_mount", "fixed", "shoulder_moving", "upper_arm", z=l)
        + _link("upper_arm", _rod_inertial(ms.upper_arm_kg, l, g.upper_arm_radius_m, -0.5 * l)
                + _cylinder("upper_arm", g.upper_arm_radius_m, l, -0.5 * l) + _elbow_bracket(p))
        + _joint("elbow", "revolute", "upper_arm", "intermediate", axis="1 0 0",
                 limit=(-alpha, alpha, p.joint_speed_rad_s),
                 origin=_origin((0.0, p.elbow_offset_m, 0.0)))
        + _link("intermediate",
                _rod_inertial(ms.intermediate_kg, k2, g.intermediate_radius_m, 0.5 * k2)
                + _cylinder("intermediate", g.intermediate_radius_m, k2, 0.5 * k2))
        + _joint("wrist_mount", "fixed", "intermediate", "wrist_fixed", z=k2)
        + platform("wrist_fixed", ms.wrist_fixed_kg)
        + _cable_joint(p, "wrist", "wrist_fixed", ms.wrist_moving_kg)
        + _joint("probe_mount", "fixed", "wrist_moving", TIP_FRAME, origin=_probe_origin(p))
        + _link(TIP_FRAME, _inertial(ms.probe_kg, 0.0, 0.4 * ms.probe_kg * g.probe_radius_m**2,
                                      0.4 * ms.probe_kg * g.probe_radius_m**2)
                + _cylinder("probe", g.probe_radius_m, lp, -0.5 * lp))
    )
    return (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by tendonplan from PaperArmParams; do not edit (tendonplan urdf -o DIR). -->\n"
        '<robot name="paper_arm">\n' + body + "</robot>\n"
    )


# ----------------------------------------------------------------------------------------------
# Cable routing and coordinate map


def _joint_cable_anchors(p: PaperArmParams, fixed: str, moving: str) -> list[list[dict]]:
    """Four cables of one 3-DOF joint: P_i in O to Q_i in o, a quarter turn apart, alternating."""
    r = p.anchor_radius_m
    cables = []
    for i in range(4):
        phi = i * math.pi / 2  # φ_i = (i-1)·90° for cable i = 1..4
        beta = math.pi / 2 if i % 2 == 0 else -math.pi / 2  # +90° odd i, -90° even i
        P = [r * math.cos(phi), r * math.sin(phi), 0.0]
        Q = [r * math.cos(phi + beta), r * math.sin(phi + beta), 0.0]
        cables.append([{"frame": fixed, "xyz": _clean(P)}, {"frame": moving, "xyz": _clean(Q)}])
    return cables


def _clean(v: list[float]) -> list[float]:
    """Round away cos/sin noise (6e-17) so the routing file states the exact anchors."""
    return [0.0 if abs(c) < 1e-12 else round(c, 12) for c in v]


def paper_arm_routing(p: PaperArmParams) -> dict:
    """The routing file's content: coordinate map, limits, tension limits and the 10 cables."""
    lower, upper = p.limits_rad()
    shoulder = _joint_cable_anchors(p, "shoulder_fixed", "shoulder_moving")
    k1 = p.elbow_bracket_m
    # A± = (0, e ± k1, 0) in the frame at C: on the elbow joint's bracket, so they move with an
    # offset axis; both cables end at O2.
    e = p.elbow_offset_m
    elbow = ([[{"frame": "upper_arm", "xyz": [0.0, e + sign * k1, 0.0]},
               {"frame": "wrist_fixed", "xyz": [0.0, 0.0, 0.0]}] for sign in (1.0, -1.0)]
             if p.elbow_sheave_radius_m == 0.0 else _sheave_cables(p))
    wrist = _joint_cable_anchors(p, "wrist_fixed", "wrist_moving")
    # q_urdf = E q with a = θm, b = θb, c = θr - θm per 3-DOF joint.
    joint_map = []
    for side, n in (("shoulder", "1"), ("wrist", "2")):
        joint_map += [
            {"joint": f"{side}_a", "coefficients": {f"theta_m{n}": 1.0}},
            {"joint": f"{side}_b", "coefficients": {f"theta_b{n}": 1.0}},
            {"joint": f"{side}_c", "coefficients": {f"theta_r{n}": 1.0, f"theta_m{n}": -1.0}},
        ]
    joint_map.append({"joint": "elbow", "coefficients": {"alpha": 1.0}})
    return {
        "robot": {
            "name": "paper_arm",
            "tip_frame": TIP_FRAME,
            "elbow_frame": "upper_arm",
            "coordinates": list(COORDINATES),
            "lower_rad": [float(v) for v in lower],
            "upper_rad": [float(v) for v in upper],
            "joint_map": joint_map,
        },
        "tension": {
            "min_n": p.tension_min_n,
            "max_n": p.tension_max_n,
            "stiffness_n_per_m": p.cable_stiffness_n_per_m,
        },
        "cables": [_cable(i, anchors) for i, anchors in enumerate(shoulder + elbow + wrist)],
    }


def _cable(i: int, anchors: list[dict] | tuple[list[dict], list[dict]]) -> dict:
    """Cable L{i+1}: a polyline of anchors, or (anchors, wraps) for a cable on a sheave."""
    if isinstance(anchors, tuple):
        return {"name": f"L{i + 1}", "anchors": anchors[0], "wraps": anchors[1]}
    return {"name": f"L{i + 1}", "anchors": anchors}


def _sheave_cables(p: PaperArmParams) -> list[tuple[list[dict], list[dict]]]:
    """L5, L6 on a sheave of radius r concentric with the elbow axis (routing.py's wraps): each
    runs along the upper arm at y = e ± r from the shoulder's moving platform to the elbow (a
    constant length), then lies on the sheave, its arc r (α_max ± α) never negative in limits:
    L = l + r (α_max ± α), so ∂L/∂α = ±r at every α (+ for the +Y cable, which winds on as α grows)."""
    r, e = p.elbow_sheave_radius_m, p.elbow_offset_m
    alpha_max = math.radians(p.elbow_limit_deg)
    cables = []
    for sign in (1.0, -1.0):
        y = _clean([e + sign * r])[0]
        cables.append(([{"frame": "shoulder_moving", "xyz": [0.0, y, 0.0]},
                        {"frame": "upper_arm", "xyz": [0.0, y, 0.0]}],
                       [{"coordinate": "alpha", "radius_m": r, "sign": sign,
                         "angle_at_zero_rad": alpha_max}]))
    return cables


def export_paper_arm(p: PaperArmParams, directory: str | Path) -> tuple[Path, Path]:
    """Write `paper_arm.urdf` and `paper_arm.routing.toml` into `directory` atomically."""
    directory = Path(directory)
    header = "# Cable routing of the paper arm, generated by tendonplan; do not edit.\n"
    routing = header + tomli_w.dumps(paper_arm_routing(p))
    return (write_text_atomic(directory / URDF_NAME, paper_arm_urdf(p)),
            write_text_atomic(directory / ROUTING_NAME, routing))
