"""Scenario families parametric in the robot count ``M``: ``stl-pi2 scenario NAME --robots M``.

A family is a function ``M -> dict``: the mapping a scenario YAML file holds, which
``Scenario.from_dict`` (the normal loader) validates. ``write`` dumps it as YAML 1.2.

``squads`` (the scaling family of issue #18)
--------------------------------------------

The robots form squads of three, the paper's complex task (``config/consensus.yaml``) at
every squad: two ground robots ``a``, ``b`` swap sides around the squad's obstacle to reach
their goals within 7 s while keeping 0.9..1.1 m apart, and a drone ``c`` stays within 0.1 m
of their midpoint from 3 s on. Squad ``k`` is the consensus layout shifted by
``(SPACING_X * (k mod PER_ROW), SPACING_Y * (k div PER_ROW))``. Neighbouring squads of a row
share a lane: the right ground robot of squad ``k`` and the left one of squad ``k + 1`` keep
at least ``LANE_GAP`` apart at all times (one pair subtask per neighbouring pair). The
dynamics are the paper's consensus drift (coupling 0.1) within each squad, none between
squads. With ``M mod 3`` robots left over, the last squad is incomplete: two robots form a
pair without a drone (goals, obstacle, pair distance), one robot is a scout (goal and
obstacle). ``M = 3`` is ``config/consensus.yaml``'s task and dynamics (with ``mix: uniform``, its
base law too).

So a squad's robots are coupled through its own pair, centroid and lane subtasks only: the
subtask-to-robot map is sparse, which is what ``weighting: per_robot`` exploits
(docs/decisions.md §21). The generated file asks for ``cov_structure: per_robot`` and
``weighting: per_robot``: a full ``(2M, 2M)`` covariance per step costs ``O(M^2)`` memory and
``O(M^3)`` per Cholesky factor (benchmarks/bench_scale.py), so it has no place at scale. It
also asks for the penalty weight by dual ascent (``lam: {schedule: dual}``) and the ESS
temperature (``temperature: ess``), the "beyond the paper" options that reach ``rho_min``
soonest (docs/scaling.md: with the paper's log schedule ``lam`` is still small when the
iteration budget of the targets runs out). The other PI^2 settings are consensus.yaml's. The base
law mixes the subtasks with ``mix: per_robot`` (``beta_i = 1 / max_{r in R_i} n_r``,
docs/decisions.md §22): with the paper's ``beta_i = 1/M`` every robot's base command shrinks as
``1/M`` with the number of squads, and the law all but vanishes at ``M = 48``.

``ring`` (a second family: the shape of the issue's table)
----------------------------------------------------------

``M`` robots stand evenly on a circle around a central obstacle, ``RING_SPACING`` apart (the
circle's radius grows with ``M``, at least ``RING_MIN_RADIUS``), and the whole ring turns by an
arc of ``RING_ARC`` around the obstacle: robot ``i`` reaches the point ``RING_ARC`` further on
the circle within 7 s and stays there (``F[0,7] G[0,inf]``), every robot stays outside the
obstacle, whose edge is ``RING_CLEARANCE`` inside the circle, and ring neighbours (``i``,
``i + 1`` and ``M``, ``1``) keep at least ``RING_GAP`` apart at all times: ``3 M`` subtasks
for ``M >= 3``. The dynamics are the consensus drift on the ring graph (coupling 0.1), which
pulls every robot towards its neighbours' mean, inside the circle: towards the obstacle. It
is built as the issue's description of the family it measured (goals, a central obstacle,
neighbours apart), which this work never had; the settings are the squads' (so a result on
one family is not tuned to the other).

Symbols: ``M`` robots (``robot1..robotM``), ``Q = ceil(M / 3)`` squads, 1-based robot numbers
as in scenario files.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

from ..errors import ConfigError

#: metres between the origins of two neighbouring squads of a row, and between two rows
SPACING_X = 4.5
SPACING_Y = 5.5
#: squads per row before the next row starts
PER_ROW = 6
#: least distance (m) between the facing ground robots of neighbouring squads
LANE_GAP = 0.5
#: the most robots a family is generated for (the loader has no limit; this one keeps a
#: mistyped --robots 4800 from writing a 100 MB file)
MAX_ROBOTS = 512

# the consensus squad (config/consensus.yaml), relative to the squad's origin
_START = {"a": (3.0, 0.8), "b": (2.0, 0.8), "c": (1.2, 0.7)}
_GOAL = {"a": (2.0, 4.2), "b": (3.0, 4.2)}
_OBSTACLE = ((2.5, 2.5), 1.2)
_GOAL_FUNNEL = {"rho_max": 0.1, "gamma_0": -4.0, "gamma_inf": "rho_min", "t_c": 7.0}
_GOAL_TRANSFORM = {"beta": 2.0, "B": 6.0, "xi_c": 0.5}
_G_TRANSFORM = {"beta": 0.2, "B": 6.0, "xi_c": 0.8}


def _g_funnel(rho_max: float) -> dict:
    return {"rho_max": rho_max, "gamma_0": "rho_min", "gamma_inf": "rho_min", "t_c": 10.0}


def _scenario(name: str, description: str, robots, x0, edges, task) -> dict:
    """The scenario mapping of a family's robots, starts, consensus graph and task.

    With the settings every family shares: the paper's horizon, step, drift, input bound,
    ``rho_min`` and cost, and the base law and PI^2 settings of the module docstring.
    """
    return {
        "name": name, "description": description,
        "dt": 0.01, "horizon": 10.0, "robots": robots, "initial_state": x0,
        "dynamics": {"coupling": 0.1, "graph": edges or "none"},
        "input_bound": 1.0, "process_noise": {"std": 0.0}, "rho_min": 0.02,
        "task": task, "cost": {"name": "energy"},
        "base_law": {"type": "ppc", "gain": 1.0, "mix": "per_robot"},
        "pi2": {"iterations": 50, "samples": 100, "elite": 80.0, "h": 10.0,
                "cov_init": 2.0e-4, "cov_min": 2.0e-7,
                "lam": {"schedule": "dual", "start": 2.0},
                "nesterov": False, "nesterov_restart": False, "cov_center": "new",
                "cov_structure": "per_robot", "weighting": "per_robot", "temperature": "ess"},
        "recording": {"every": 10},
    }


def _shift(p, o):
    return [round(p[0] + o[0], 10), round(p[1] + o[1], 10)]


def squads(M: int) -> dict:
    """The ``squads`` scenario of ``M`` robots as a scenario mapping (module docstring)."""
    if isinstance(M, bool) or not isinstance(M, int) or not 1 <= M <= MAX_ROBOTS:
        raise ConfigError(f"--robots = {M!r}: expected an integer in 1..{MAX_ROBOTS}")
    robots, x0, task = [], [], []
    roles = []                       # (squad, role) of each robot, 0-based squad
    for k in range(math.ceil(M / 3)):
        size = min(3, M - 3 * k)
        for role in "abc"[:size]:
            roles.append((k, role))
    number = {}                      # (squad, role) -> 1-based robot number
    for i, (k, role) in enumerate(roles):
        origin = (SPACING_X * (k % PER_ROW), SPACING_Y * (k // PER_ROW))
        robots.append(f"robot{i + 1}")
        x0.append(_shift(_START[role], origin))
        number[(k, role)] = i + 1

    def origin(k):
        return (SPACING_X * (k % PER_ROW), SPACING_Y * (k // PER_ROW))

    for k in range(math.ceil(M / 3)):
        o = origin(k)
        members = [r for r in "abc" if (k, r) in number]
        for r in members:
            if r in _GOAL:
                task.append({"name": f"s{k + 1}_goal_{r}", "temporal": "F[0,7] G[0,inf]",
                             "psi": [{"type": "point", "robot": number[(k, r)], "op": "within",
                                      "center": _shift(_GOAL[r], o), "radius": 0.1}],
                             "funnel": dict(_GOAL_FUNNEL), "transform": dict(_GOAL_TRANSFORM)})
        if "b" in members:
            pair = [number[(k, "a")], number[(k, "b")]]
            task.append({"name": f"s{k + 1}_near", "temporal": "G[0,inf]",
                         "psi": [{"type": "pair", "robots": pair, "op": "at_most",
                                  "distance": 1.1}],
                         "funnel": _g_funnel(0.1), "transform": dict(_G_TRANSFORM)})
            task.append({"name": f"s{k + 1}_apart", "temporal": "G[0,inf]",
                         "psi": [{"type": "pair", "robots": pair, "op": "at_least",
                                  "distance": 0.9}],
                         "funnel": _g_funnel(0.1), "transform": dict(_G_TRANSFORM)})
        for r in members:
            if r in _GOAL:
                task.append({"name": f"s{k + 1}_avoid_{r}", "temporal": "G[0,inf]",
                             "psi": [{"type": "point", "robot": number[(k, r)],
                                      "op": "outside", "center": _shift(_OBSTACLE[0], o),
                                      "radius": _OBSTACLE[1]}],
                             "funnel": _g_funnel(1.0), "transform": dict(_G_TRANSFORM)})
        if "c" in members:
            task.append({"name": f"s{k + 1}_follow", "temporal": "F[0,3] G[0,inf]",
                         "psi": [{"type": "centroid", "robot": number[(k, "c")],
                                  "others": [number[(k, "a")], number[(k, "b")]],
                                  "op": "within", "radius": 0.1}],
                         "funnel": {"rho_max": 0.1, "gamma_0": -2.0, "gamma_inf": "rho_min",
                                    "t_c": 3.0},
                         "transform": {"beta": 1.0, "B": 6.0, "xi_c": 0.8}})
        # the lane shared with the next squad of the row: squad k's right robot (a starts on
        # the right) and squad k+1's left one (b, or a scout a)
        nxt = k + 1
        if nxt % PER_ROW and (nxt, "a") in number and "b" in members:
            right = number[(k, "a")]
            left = number[(nxt, "b")] if (nxt, "b") in number else number[(nxt, "a")]
            task.append({"name": f"s{k + 1}_lane", "temporal": "G[0,inf]",
                         "psi": [{"type": "pair", "robots": [right, left], "op": "at_least",
                                  "distance": LANE_GAP}],
                         "funnel": _g_funnel(1.0), "transform": dict(_G_TRANSFORM)})
    # the paper's consensus drift within each squad (complete graph), none between squads
    edges = []
    for k in range(math.ceil(M / 3)):
        members = [number[(k, r)] for r in "abc" if (k, r) in number]
        edges += [[i, j] for a, i in enumerate(members) for j in members[a + 1:]]
    return _scenario(f"squads{M}",
                     f"{M} robots in squads of three (the paper's complex task at each squad); "
                     f"neighbouring squads keep {LANE_GAP} m apart. Minimise input energy. "
                     f"Made by: stl-pi2 scenario squads --robots {M}",
                     robots, x0, edges, task)


#: the ring family: metres between neighbours at the start, the least radius of the circle,
#: the arc the ring turns by, how far inside the circle the obstacle's edge is, and the least
#: distance between neighbours
RING_SPACING = 1.0
RING_MIN_RADIUS = 1.5
RING_ARC = 1.5
RING_CLEARANCE = 0.5
RING_GAP = 0.5


def ring(M: int) -> dict:
    """The ``ring`` scenario of ``M`` robots as a scenario mapping (module docstring)."""
    if isinstance(M, bool) or not isinstance(M, int) or not 1 <= M <= MAX_ROBOTS:
        raise ConfigError(f"--robots = {M!r}: expected an integer in 1..{MAX_ROBOTS}")
    radius = RING_MIN_RADIUS
    if M >= 2:
        radius = max(RING_MIN_RADIUS, RING_SPACING / (2 * math.sin(math.pi / M)))
    turn = RING_ARC / radius

    def on_circle(angle):
        return [round(radius * math.cos(angle), 10), round(radius * math.sin(angle), 10)]

    angles = [2 * math.pi * i / M for i in range(M)]
    robots = [f"robot{i + 1}" for i in range(M)]
    x0 = [on_circle(a) for a in angles]
    task = []
    for i, a in enumerate(angles):
        task.append({"name": f"r{i + 1}_goal", "temporal": "F[0,7] G[0,inf]",
                     "psi": [{"type": "point", "robot": i + 1, "op": "within",
                              "center": on_circle(a + turn), "radius": 0.1}],
                     "funnel": dict(_GOAL_FUNNEL), "transform": dict(_GOAL_TRANSFORM)})
    for i in range(M):
        task.append({"name": f"r{i + 1}_avoid", "temporal": "G[0,inf]",
                     "psi": [{"type": "point", "robot": i + 1, "op": "outside",
                              "center": [0.0, 0.0], "radius": radius - RING_CLEARANCE}],
                     "funnel": _g_funnel(1.0), "transform": dict(_G_TRANSFORM)})
    # ring neighbours; two robots are one pair, one robot has none
    pairs = [[i + 1, i + 2] for i in range(M - 1)] + ([[M, 1]] if M >= 3 else [])
    for a, b in pairs:
        task.append({"name": f"r{a}_r{b}_apart", "temporal": "G[0,inf]",
                     "psi": [{"type": "pair", "robots": [a, b], "op": "at_least",
                              "distance": RING_GAP}],
                     "funnel": _g_funnel(1.0), "transform": dict(_G_TRANSFORM)})
    return _scenario(f"ring{M}",
                     f"{M} robots on a ring around a central obstacle turn by {RING_ARC} m; ring "
                     f"neighbours keep {RING_GAP} m apart. Minimise input energy. Made by: "
                     f"stl-pi2 scenario ring --robots {M}",
                     robots, x0, pairs, task)


#: family name -> generator ``M -> scenario mapping``
FAMILIES = {"squads": squads, "ring": ring}


def generate(name: str, M: int) -> dict:
    """The scenario mapping of family ``name`` with ``M`` robots, validated by the loader."""
    from .loader import Scenario

    if name not in FAMILIES:
        raise ConfigError(f"scenario family {name!r}: expected one of {sorted(FAMILIES)}")
    d = FAMILIES[name](M)
    Scenario.from_dict(d)            # the loader's checks: a family never writes a bad file
    return d


def dump(d: dict) -> str:
    """YAML 1.2 text of a scenario mapping (short lists in flow style)."""
    from ruamel.yaml import YAML

    y = YAML(typ="safe", pure=True)
    y.default_flow_style = None      # block mappings, flow leaves ([x, y], {type: ...})
    y.width = 100
    buf = io.StringIO()
    y.dump(d, buf)
    return buf.getvalue()


def write(name: str, M: int, path) -> Path:
    """Write family ``name`` with ``M`` robots to ``path``; returns the path."""
    path = Path(path)
    text = dump(generate(name, M))
    path.write_text(f"# stl-pi2 scenario {name} --robots {M} (stl_pi2_ros/scenario/families.py)\n"
                    + text, encoding="utf-8")
    return path
