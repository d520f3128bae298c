"""The SVH model description: the hand's links, joints and frames as Python data.

Authored from the published facts: names, ranges and couplings come from ``hardware.svh``;
dimensions from ``shared/reference/hardware_facts.md``; masses and inertias are plausible,
not measured. ``sim_backend.svh_model`` writes the URDF and MJCF files from it.

Hand frame (= flange frame ``Right_Hand_flange``, wrist centre): z from the wrist towards
the fingers, y out of the palm (the side the fingers close to), x from the thumb/index side
towards the pinky. At q = 0 every link frame is parallel to the hand frame, so the
description gives each link's origin, joint axis and geometry in hand coordinates at q = 0
(the writers turn them into parent-relative values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hardware import svh

P = svh.PREFIX
FINGERS = ("thumb", "index", "middle", "ring", "pinky")


@dataclass(frozen=True)
class Capsule:
    """Capsule from ``p0_m`` to ``p1_m`` (hand frame, q = 0) of radius ``radius_m``."""

    p0_m: tuple[float, float, float]
    p1_m: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class Box:
    """Box centred at ``center_m`` (hand frame, q = 0), half extents ``half_m``, hand-aligned."""

    center_m: tuple[float, float, float]
    half_m: tuple[float, float, float]


@dataclass(frozen=True)
class Link:
    """A link, the joint to its parent (``None``: the root) and its geometry.

    ``origin_m``: link frame origin = joint position, hand frame at q = 0; ``axis``: joint
    axis (unit, same frame); ``joint``: joint name without prefix (in ``svh.JOINT_NAMES``).
    """

    name: str
    parent: str | None
    origin_m: tuple[float, float, float]
    joint: str | None = None
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    mass_kg: float = 0.0
    geoms: tuple[Capsule | Box, ...] = ()


@dataclass(frozen=True)
class Frame:
    """A massless frame fixed to ``parent`` at ``origin_m`` (hand frame, q = 0)."""

    name: str
    parent: str
    origin_m: tuple[float, float, float]


def _unit(v) -> tuple[float, float, float]:
    v = np.asarray(v, float)
    return tuple(float(x) for x in v / np.linalg.norm(v))


def _along(p, d, s) -> tuple[float, float, float]:
    return tuple(float(x) for x in np.asarray(p, float) + s * np.asarray(d, float))


# ------------------------------------------------------------------ the description (data)
#: Finger bases (MCP joint) [m], phalanx lengths (proximal, middle, to tip) [m], radius [m].
FINGER_BASES_M = {"index": (-0.025, 0.0, 0.110), "middle": (0.0, 0.0, 0.110),
                  "ring": (0.022, 0.0, 0.103), "pinky": (0.044, 0.0, 0.0935)}
PHALANGES_M = {"index": (0.048, 0.026, 0.014), "middle": (0.050, 0.032, 0.014),
               "ring": (0.050, 0.032, 0.014), "pinky": (0.0445, 0.022, 0.014),
               "thumb": (0.0485, 0.030, 0.0275)}
RADIUS_M = {"thumb": 0.0095, "index": 0.0085, "middle": 0.0085, "ring": 0.0085, "pinky": 0.008}
#: (spread, proximal, middle, distal) joints per finger; the middle finger has no spread.
FINGER_JOINTS = {
    "index": ("index_spread", "Index_Finger_Proximal", "Index_Finger_Distal", "j14"),
    "middle": (None, "Middle_Finger_Proximal", "Middle_Finger_Distal", "j15"),
    "ring": ("ring_spread", "Ring_Finger", "j12", "j16"),
    "pinky": ("Finger_Spread", "Pinky", "j13", "j17"),
}
SPREAD_AXIS = {"index": (0.0, -1.0, 0.0), "ring": (0.0, 1.0, 0.0), "pinky": (0.0, 1.0, 0.0)}
SPREAD_DEPTH_M = 0.012     # spread axis below the MCP axis
FLEX_AXIS = (-1.0, 0.0, 0.0)   # positive flexion curls towards +y (the palm side)
#: Link masses [kg] (plausible; distal ≈ 0.02 kg).
MASS_KG = {"base_link": 0.45, "palm_e2": 0.10, "thumb_base": 0.05, "knuckle": 0.01,
           "proximal": 0.04, "middle": 0.03, "distal": 0.02}
# Thumb, authored in its fully opposed pose (opposition at its upper limit), where it
# points straight out of the palm and curls up in front of it towards the index base, so
# that even its full 3.4 rad curl stays clear of the palm: opposition joint at the palm's
# thumb side, axis -z tilted 15°; flexion axis 0.046 m further. The q = 0 pose is the
# opposed one rotated back about the opposition axis (``_unoppose``).
THUMB_OPPOSITION_M = (-0.017, 0.005, 0.020)
THUMB_OPPOSITION_AXIS = _unit((-np.sin(np.radians(15.0)), 0.0, -np.cos(np.radians(15.0))))
THUMB_OPPOSED_MCP_M = (-0.020, 0.045, 0.045)
THUMB_OPPOSED_DIR = (0.0, 1.0, 0.0)          # extended thumb, straight out of the palm
THUMB_OPPOSED_FLEX_AXIS = (1.0, 0.0, 0.0)    # curls it up, in front of the palm, to the index base


def _unoppose(v, point: bool) -> tuple[float, float, float]:
    """Rotate a point (about the opposition axis through its origin) or a direction by
    minus the opposition range (Rodrigues): opposed pose → q = 0 pose."""
    k = np.asarray(THUMB_OPPOSITION_AXIS)
    th = -float(svh.CHANNEL_UPPER_RAD[svh.CHANNEL_NAMES.index("Thumb_Opposition")])
    o = np.asarray(THUMB_OPPOSITION_M) if point else np.zeros(3)
    x = np.asarray(v, float) - o
    x = x * np.cos(th) + np.cross(k, x) * np.sin(th) + k * (k @ x) * (1.0 - np.cos(th))
    return tuple(float(c) for c in x + o)


THUMB_MCP_M = _unoppose(THUMB_OPPOSED_MCP_M, point=True)
THUMB_DIR = _unoppose(THUMB_OPPOSED_DIR, point=False)
THUMB_FLEX_AXIS = _unoppose(THUMB_OPPOSED_FLEX_AXIS, point=False)
J5_ORIGIN_M = (0.022, 0.019, 0.0)   # palm curl hinge on the palm side, along the ring finger


def _finger_links(finger: str, parent: str) -> tuple[list[Link], Frame]:
    """Links of one chain: [knuckle], proximal, middle, distal, and its tip frame."""
    r = RADIUS_M[finger]
    lengths = PHALANGES_M[finger]
    if finger == "thumb":
        base, mcp, d, flex = THUMB_OPPOSITION_M, THUMB_MCP_M, THUMB_DIR, THUMB_FLEX_AXIS
        links = [Link(f"{P}thumb_base", parent, base, "Thumb_Opposition", THUMB_OPPOSITION_AXIS,
                      MASS_KG["thumb_base"], (Capsule(base, mcp, 0.011),))]
        joints = ("Thumb_Flexion", "j3", "j4")
    else:
        mcp, d, flex = FINGER_BASES_M[finger], (0.0, 0.0, 1.0), FLEX_AXIS
        spread, *joints = FINGER_JOINTS[finger]
        links = []
        if spread is not None:
            s = _along(mcp, d, -SPREAD_DEPTH_M)
            links.append(Link(f"{P}{finger}_knuckle", parent, s, spread, SPREAD_AXIS[finger],
                              MASS_KG["knuckle"], (Capsule(s, mcp, r),)))
    start, s = mcp, 0.0
    for part, joint, length in zip(("proximal", "middle", "distal"), joints, lengths):
        end_s = s + length - (r if part == "distal" else 0.0)  # the distal cap ends at the tip
        geom = Capsule(_along(mcp, d, s), _along(mcp, d, end_s), r)
        links.append(Link(f"{P}{finger}_{part}", links[-1].name if links else parent, start, joint,
                          flex, MASS_KG[part], (geom,)))
        s += length
        start = _along(mcp, d, s)
    return links, Frame(f"{P}{finger}_tip", links[-1].name, start)


def _description() -> tuple[tuple[Link, ...], tuple[Frame, ...]]:
    base = f"{P}base_link"
    e2 = f"{P}palm_e2"
    links = [
        Link(base, None, (0.0, 0.0, 0.0), mass_kg=MASS_KG["base_link"],
             geoms=(Box((-0.0135, 0.0, 0.049), (0.0245, 0.019, 0.049)),)),
        Link(e2, base, J5_ORIGIN_M, "j5", (0.0, 0.0, 1.0), MASS_KG["palm_e2"],
             (Box((0.033, 0.0, 0.044), (0.022, 0.019, 0.044)),)),
    ]
    frames = [Frame(f"{P}flange", base, (0.0, 0.0, 0.0))]
    for finger in FINGERS:
        parent = e2 if finger in ("ring", "pinky") else base
        chain, tip = _finger_links(finger, parent)
        links += chain
        frames.append(tip)
    return tuple(links), tuple(frames)


LINKS, FRAMES = _description()

#: Link pairs left out of self-collision besides parent–child pairs: joined by construction
#: through a short link between them (closer than 1 mm at q = 0: the thumb's proximal link
#: sits on the palm beside its base; the pinky's proximal link overlaps the curling palm part).
SELF_COLLISION_EXCLUDED: tuple[tuple[str, str], ...] = (
    (f"{P}base_link", f"{P}thumb_proximal"),
    (f"{P}palm_e2", f"{P}pinky_proximal"),
)


def self_collision_pairs() -> tuple[tuple[str, str], ...]:
    """Link pairs checked for self-collision, in ``LINKS`` order: every pair of links with
    geometry except parent–child pairs and ``SELF_COLLISION_EXCLUDED``."""
    skip = {frozenset(p) for p in SELF_COLLISION_EXCLUDED}
    skip |= {frozenset((link.name, link.parent)) for link in LINKS if link.parent is not None}
    named = [link.name for link in LINKS if link.geoms]
    return tuple((a, b) for i, a in enumerate(named) for b in named[i + 1:] if frozenset((a, b)) not in skip)


# ------------------------------------------------------------------ derived quantities
def joint_range_rad(joint: str) -> tuple[float, float]:
    """(lower, upper) [rad] of a joint (name without prefix); a mimic's is k × master's."""
    return 0.0, float(svh.joint_upper_rad()[svh.JOINT_NAMES.index(joint)])


def mimic_of(joint: str) -> svh.Mimic | None:
    return next((m for m in svh.MIMICS if m.joint == joint), None)


def _geom_mass_props(g: Capsule | Box) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, centre (3,), unit-mass inertia about the centre (3, 3)) of one geom.

    A capsule is taken as a solid cylinder of length ``L + 2r``: ``I_axis = r²/2``,
    ``I_perp = (3 r² + l²)/12`` per unit mass, rotated onto the capsule's axis."""
    if isinstance(g, Box):
        h = 2.0 * np.asarray(g.half_m)
        i = np.diag([h[1] ** 2 + h[2] ** 2, h[0] ** 2 + h[2] ** 2, h[0] ** 2 + h[1] ** 2]) / 12.0
        return float(np.prod(h)), np.asarray(g.center_m, float), i
    p0, p1 = np.asarray(g.p0_m), np.asarray(g.p1_m)
    axis = p1 - p0
    length = float(np.linalg.norm(axis)) + 2.0 * g.radius_m
    u = axis / max(np.linalg.norm(axis), 1e-12)
    i_axis, i_perp = g.radius_m**2 / 2.0, (3.0 * g.radius_m**2 + length**2) / 12.0
    i = i_perp * np.eye(3) + (i_axis - i_perp) * np.outer(u, u)
    return np.pi * g.radius_m**2 * length, 0.5 * (p0 + p1), i


def link_inertial(link: Link) -> tuple[np.ndarray, np.ndarray]:
    """(centre of mass (3,) hand frame, inertia about it (3, 3)) of ``link``: its mass spread
    over its geoms by volume (parallel-axis theorem to combine them)."""
    props = [_geom_mass_props(g) for g in link.geoms]
    vol = np.array([p[0] for p in props])
    masses = link.mass_kg * vol / vol.sum()
    com = sum(m * c for m, (_, c, _) in zip(masses, props)) / link.mass_kg
    inertia = np.zeros((3, 3))
    for m, (_, c, i) in zip(masses, props):
        r = c - com
        inertia += m * (i + (r @ r) * np.eye(3) - np.outer(r, r))
    return com, inertia
