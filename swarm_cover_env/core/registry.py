"""The named scenarios and :func:`make_scenario`, the one entry point to get a Scenario.

Named scenarios (``make_scenario(name, seed)``):

==============  ===  ======================  ===================================  ===
name            dim  formation               target zone                          V_u
==============  ===  ======================  ===================================  ===
paper-s1        2    95 agents, 16-gon       disc r=20 m at (8, 5), 1 m grid      0
paper-s2        2    100 agents, 14-gon      disc r=20 m at (8, 5), 1 m grid      5
paper-3d        3    80 agents, icosahedron  ball r=15 m at (5, 3, 62), 2 m grid  0
paper-3d-u      3    80 agents, icosahedron  ball r=15 m at (5, 3, 62), 2 m grid  4
small           2    20 agents, 8-gon        disc r=8 m at (2, 1), 1 m grid       0
small-faulty    2    24 agents, 8-gon        disc r=8 m at (2, 1), 1 m grid       2
irregular       2    60 agents, random hull  off-centre ellipse / polygon / disc  0
irregular-u     2    60 agents, random hull  off-centre ellipse / polygon / disc  3
irregular-3d    3    60 agents, random hull  off-centre box / ball                0
irregular-3d-u  3    60 agents, random hull  off-centre box / ball                3
==============  ===  ======================  ===================================  ===

The irregular scenarios (docs/design.md, "Irregular formations") draw everything from the
seed: an irregular convex hull with 2 agents on its facets (:func:`irregular_formation`), and a
zone of a random kind, placed off-centre inside the hull, sized 45-85 % of the distance from
its centre to the nearest facet and sampled on a grid of about 600 points.

The paper-s* geometry follows paper Section VII as read in ``docs/design.md`` (section
"Scenarios"): boundary agents on a regular polygon of radius 50 m, interior agents Poisson-disk
sampled (minimum separation 4 m, kept 2 m inside the edges). The 3D formations are centred
60 m above the ground (z = 0), so every agent starts airborne. A scenario can also be loaded
from a TOML file, see
:func:`~swarm_cover_env.core.scenario_files.load_scenario_file`
(shipped examples in ``swarm_cover_env/scenario_files/``).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from swarm_cover_env.core.formations import (
    POLYTOPES,
    irregular_formation,
    polygon_formation,
    polytope_formation,
)
from swarm_cover_env.core.scenario_files import load_scenario_file
from swarm_cover_env.core.scenarios import DEFAULT_ALTITUDE, Scenario, pick_uncooperative
from swarm_cover_env.core.zones import Ball, Box, ConvexPolygon, Disc, Ellipse, TargetZone

__all__ = [
    "ZONE_KINDS",
    "available_scenarios",
    "irregular_zone",
    "leader_count_varies",
    "make_scenario",
]


def _planar(
    name: str,
    description: str,
    *,
    seed: int,
    n_agents: int,
    n_boundary: int,
    radius: float,
    min_separation: float,
    zone_center: tuple[float, float],
    zone_radius: float,
    spacing: float,
    n_uncooperative: int,
    altitude: float = DEFAULT_ALTITUDE,
) -> Scenario:
    rng = np.random.default_rng(seed)
    positions = polygon_formation(n_agents, n_boundary, radius, rng, min_separation=min_separation)
    zone = Disc(np.asarray(zone_center, float), zone_radius)
    targets = zone.grid_samples(spacing)
    unc = pick_uncooperative(positions, n_boundary, targets.mean(axis=0), n_uncooperative, rng)
    return Scenario(name, positions, targets, zone, unc, altitude, description)


def _spatial(
    name: str,
    description: str,
    *,
    seed: int,
    n_agents: int,
    radius: float,
    boundary: str,
    min_separation: float,
    zone_center: tuple[float, float, float],
    zone_radius: float,
    spacing: float,
    n_uncooperative: int,
    center: tuple[float, float, float] = (0.0, 0.0, 60.0),
) -> Scenario:
    rng = np.random.default_rng(seed)
    positions = polytope_formation(
        n_agents, radius, rng, boundary=boundary, min_separation=min_separation, center=center
    )
    zone = Ball(np.asarray(zone_center, float), zone_radius)
    targets = zone.grid_samples(spacing)
    n_boundary = len(POLYTOPES[boundary])
    unc = pick_uncooperative(positions, n_boundary, targets.mean(axis=0), n_uncooperative, rng)
    return Scenario(name, positions, targets, zone, unc, DEFAULT_ALTITUDE, description)


ZONE_KINDS = {2: ("ellipse", "polygon", "disc"), 3: ("box", "ball")}


def irregular_zone(
    positions: np.ndarray,
    kind: str,
    rng: np.random.Generator,
    n_samples: int = 600,
    room_per_agent: float | None = None,
) -> tuple[TargetZone, np.ndarray]:
    """An off-centre zone of ``kind`` inside the formation's hull, and its grid samples.

    The centre is pulled from the hull's vertex centroid 20-55 % of the way toward a random
    vertex; the zone's largest radius is 45-85 % of the centre's distance to the nearest hull
    facet (so the zone lies in the leading polytope: Assumption 1 holds for static leaders),
    then enlarged (up to 95 % of that distance) until it offers ``room_per_agent`` (default
    4 m² in 2D, 8 m³ in 3D) to each of the N agents where the hull allows it.

    Raises
    ------
    ValueError
        On a kind unknown for the dimension.
    """
    dim = positions.shape[1]
    if kind not in ZONE_KINDS[dim]:
        raise ValueError(f"zone kind {kind!r} unknown in {dim}D; known: {ZONE_KINDS[dim]}")
    hull = ConvexHull(positions)
    corners = positions[hull.vertices]
    centroid = corners.mean(axis=0)
    pick = corners[rng.integers(len(corners))]
    center = centroid + rng.uniform(0.2, 0.55) * (pick - centroid)
    room = float(-(hull.equations[:, :-1] @ center + hull.equations[:, -1]).max())
    size = rng.uniform(0.45, 0.85) * room
    # The zone's shape, drawn once; `shaped(size)` scales it.
    if kind == "ellipse":
        ratio, angle = rng.uniform(0.35, 1.0), rng.uniform(0, np.pi)
    elif kind == "polygon":
        turn = np.sort(rng.uniform(0, 2 * np.pi, 7))
        ring = rng.uniform(0.7, 1.0, (7, 1)) * np.stack([np.cos(turn), np.sin(turn)], 1)
        ring = ring[ConvexHull(ring).vertices]
    elif kind == "box":
        half = rng.uniform(0.4, 1.0, 3)
        half /= np.linalg.norm(half)

    def shaped(radius: float) -> TargetZone:
        if kind == "ellipse":
            return Ellipse(center, (radius, radius * ratio), angle)
        if kind == "polygon":
            return ConvexPolygon(center + radius * ring)
        if kind == "disc":
            return Disc(center, radius)
        if kind == "ball":
            return Ball(center, radius)
        return Box(center, radius * half)

    def volume_of(zone: TargetZone) -> float:
        low, high = zone.bounds()
        probe = rng.uniform(low, high, (4096, dim))
        return float(np.prod(high - low)) * max(zone.contains(probe).mean(), 1e-3)

    zone = shaped(size)
    volume = volume_of(zone)
    wanted = len(positions) * (room_per_agent or (4.0 if dim == 2 else 8.0))
    if volume < wanted:
        size = min(0.95 * room, size * (wanted / volume) ** (1.0 / dim))
        zone = shaped(size)
        volume = volume_of(zone)
    spacing = (volume / n_samples) ** (1.0 / dim)
    return zone, zone.grid_samples(spacing)


def _irregular(
    name: str,
    description: str,
    *,
    seed: int,
    dim: int,
    n_agents: int,
    radius: float,
    min_separation: float,
    edge_agents: int,
    zone_kind: str,
    n_samples: int,
    n_uncooperative: int,
    altitude: float = DEFAULT_ALTITUDE,
) -> Scenario:
    rng = np.random.default_rng(seed)
    positions = irregular_formation(
        n_agents, dim, rng, radius=radius, min_separation=min_separation, edge_agents=edge_agents
    )
    kind = ZONE_KINDS[dim][rng.integers(len(ZONE_KINDS[dim]))] if zone_kind == "any" else zone_kind
    zone, targets = irregular_zone(positions, kind, rng, n_samples)
    n_boundary = len(ConvexHull(positions).vertices)
    unc = pick_uncooperative(
        positions, n_boundary + edge_agents, targets.mean(axis=0), n_uncooperative, rng
    )
    text = f"{description}; zone: {kind}"
    return Scenario(name, positions, targets, zone, unc, altitude, text)


_IRREGULAR = {
    "radius": 40.0,
    "edge_agents": 2,
    "zone_kind": "any",
    "n_samples": 600,
    "n_agents": 60,
}

_PAPER_2D = {
    "radius": 50.0,
    "min_separation": 4.0,
    "zone_center": (8.0, 5.0),
    "zone_radius": 20.0,
    "spacing": 1.0,
}
_SMALL_2D = {
    "radius": 20.0,
    "min_separation": 3.0,
    "zone_center": (2.0, 1.0),
    "zone_radius": 8.0,
    "spacing": 1.0,
}
_PAPER_3D = {
    "radius": 50.0,
    "boundary": "icosahedron",
    "min_separation": 6.0,
    "zone_center": (5.0, 3.0, 62.0),
    "zone_radius": 15.0,
    "spacing": 2.0,
}

_REGISTRY: dict[str, tuple[Callable[..., Scenario], dict[str, Any]]] = {
    "paper-s1": (
        _planar,
        {
            "description": "Paper Scenario 1: N=95, 16-gon, full cooperation",
            "n_agents": 95,
            "n_boundary": 16,
            "n_uncooperative": 0,
            **_PAPER_2D,
        },
    ),
    "paper-s2": (
        _planar,
        {
            "description": "Paper Scenario 2: N=100, 14-gon, 5 uncooperative",
            "n_agents": 100,
            "n_boundary": 14,
            "n_uncooperative": 5,
            **_PAPER_2D,
        },
    ),
    "paper-3d": (
        _spatial,
        {
            "description": "3D analogue: N=80, icosahedron, ball target",
            "n_agents": 80,
            "n_uncooperative": 0,
            **_PAPER_3D,
        },
    ),
    "paper-3d-u": (
        _spatial,
        {
            "description": "3D analogue with 4 uncooperative agents",
            "n_agents": 80,
            "n_uncooperative": 4,
            **_PAPER_3D,
        },
    ),
    "small": (
        _planar,
        {
            "description": "Small: N=20, 8-gon, full cooperation (tests, training)",
            "n_agents": 20,
            "n_boundary": 8,
            "n_uncooperative": 0,
            **_SMALL_2D,
        },
    ),
    "irregular": (
        _irregular,
        {
            "description": "Irregular 2D hull, off-centre zone, full cooperation",
            "dim": 2,
            "min_separation": 4.0,
            "n_uncooperative": 0,
            **_IRREGULAR,
        },
    ),
    "irregular-u": (
        _irregular,
        {
            "description": "Irregular 2D hull, off-centre zone, 3 uncooperative (5 %)",
            "dim": 2,
            "min_separation": 4.0,
            "n_uncooperative": 3,
            **_IRREGULAR,
        },
    ),
    "irregular-3d": (
        _irregular,
        {
            "description": "Irregular 3D hull, off-centre zone, full cooperation",
            "dim": 3,
            "min_separation": 5.0,
            "n_uncooperative": 0,
            **_IRREGULAR,
        },
    ),
    "irregular-3d-u": (
        _irregular,
        {
            "description": "Irregular 3D hull, off-centre zone, 3 uncooperative (5 %)",
            "dim": 3,
            "min_separation": 5.0,
            "n_uncooperative": 3,
            **_IRREGULAR,
        },
    ),
    "small-faulty": (
        _planar,
        {
            "description": "Small: N=24, 8-gon, 2 uncooperative",
            "n_agents": 24,
            "n_boundary": 8,
            "n_uncooperative": 2,
            **_SMALL_2D,
        },
    ),
}


def available_scenarios() -> list[str]:
    """Names accepted by :func:`make_scenario`."""
    return sorted(_REGISTRY)


def leader_count_varies(name: str | Path) -> bool:
    """Whether the scenario's formations differ, seed to seed, in their number of leaders.

    True for the scenarios on random hulls (``irregular*``: the boundary agents are the hull's
    vertices, so N_B, and with it the number of agents a policy controls, varies with the
    seed); False for the others and for scenario files, whose polygon, polytope and explicit
    formations keep their boundary.

    Raises
    ------
    ValueError
        If ``name`` is neither a known scenario nor a ``.toml`` path.
    """
    text = str(name)
    if text.endswith(".toml"):
        return False
    if text not in _REGISTRY:
        raise ValueError(
            f"unknown scenario {text!r}; known: {available_scenarios()} (or a path to a .toml file)"
        )
    return _REGISTRY[text][0] is _irregular


def make_scenario(name: str | Path, seed: int = 0, **overrides: Any) -> Scenario:
    """Build a named scenario (or load a ``.toml`` scenario file) for ``seed``.

    Parameters
    ----------
    name
        One of :func:`available_scenarios`, or a path to a TOML file (see
        :func:`load_scenario_file`).
    seed
        Seed of the formation (interior fill) and of the choice of uncooperative agents.
    **overrides
        Replace a default parameter of the named scenario (e.g. ``n_agents=200``,
        ``n_uncooperative=10``, ``zone_radius=15``, ``min_separation=0``).

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        If ``name`` is unknown (the known names are listed) or a parameter is out of range.
    TypeError
        If an override is not a parameter of the scenario.
    """
    text = str(name)
    if text.endswith(".toml"):
        if overrides:
            raise TypeError("overrides are not accepted with a scenario file; edit the file")
        return load_scenario_file(text, seed=seed)
    if text not in _REGISTRY:
        raise ValueError(
            f"unknown scenario {text!r}; known: {available_scenarios()} (or a path to a .toml file)"
        )
    factory, defaults = _REGISTRY[text]
    unknown = sorted(set(overrides) - set(defaults) - {"altitude"})
    if unknown:
        raise TypeError(
            f"scenario {text!r} has no parameter(s) {unknown}; "
            f"overridable: {sorted(set(defaults) - {'description'})}"
        )
    key = (text, int(seed), tuple(sorted(overrides.items())))
    try:
        cached = _SCENARIOS.get(key)
    except TypeError:  # an unhashable override (an array): built every time
        return factory(text, seed=int(seed), **{**defaults, **overrides})
    if cached is None:
        cached = factory(text, seed=int(seed), **{**defaults, **overrides})
        # Shared between callers from now on: read-only arrays, so no caller can change
        # another's scenario.
        cached.positions.setflags(write=False)
        cached.targets.setflags(write=False)
        _SCENARIOS[key] = cached
        while len(_SCENARIOS) > SCENARIO_CACHE:
            _SCENARIOS.popitem(last=False)
    else:
        _SCENARIOS.move_to_end(key)
    return cached


# Formations are deterministic in (name, seed, overrides), and building a scenario (a
# Poisson-disk fill, the zone's targets) costs tens of milliseconds at N = 100: an evaluation
# meets the same formations for every policy and fault case, so the recent ones are kept.
SCENARIO_CACHE = 512
_SCENARIOS: OrderedDict[tuple[Any, ...], Scenario] = OrderedDict()
