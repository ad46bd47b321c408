"""Scenario files: a transport problem described in TOML.

Every error names the file, the table and the key, and says what was expected; no TOML,
numpy or scipy exception reaches the caller. The format (all lengths in metres)::

    name = "my-mission"            # optional, default: the file stem
    dim = 2                        # 2 or 3
    altitude = 10.0                # planar missions only (m)
    description = "..."            # optional
    [formation]
    kind = "polygon"               # "polygon" (2D), "polytope" (3D) or "explicit"
    n_agents = 40                  # polygon, polytope
    n_boundary = 8                 # polygon only: vertices of the regular polygon
    boundary = "icosahedron"       # polytope only: tetrahedron, octahedron, cube, icosahedron
    radius = 30.0                  # circumradius
    min_separation = 3.0           # interior Poisson-disk spacing (0: uniform)
    center = [0.0, 0.0]            # optional
    rotation = 0.0                 # polygon only (rad)
    # positions = [[x, y], ...]    # explicit only; full-dimensional, >= n + 2 agents
    [zone]
    kind = "disc"                  # disc, ellipse, polygon, convex-polygon, star, l-shape (2D);
    center = [0.0, 0.0]            # ball, box (3D)
    radius = 10.0
    [samples]
    kind = "grid"                  # "grid" (spacing), "random" (count) or "explicit" (points)
    spacing = 1.0
    [uncooperative]
    count = 2                      # drawn with the seed among interior non-core agents
    # indices = [3, 7]             # or named explicitly
    [world.wind]                   # optional: the world it is flown in (core/world.py)
    speed = 5.0                    # m/s; also direction, gust, altitude, airspeed, drag, field
    [world.sensing]                # position_noise (m), velocity_noise (m/s), bias_walk
    position_noise = 0.1
    [world.comms]                  # latency (s), loss, burst
    loss = 0.2
    [world.actuators]              # thrust_min, thrust_max (g), max_tilt (deg), wall_rate

Shipped examples live in ``swarm_cover_env/scenario_files/`` (see :func:`example_files`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from swarm_cover_env.core.formations import POLYTOPES, polygon_formation, polytope_formation
from swarm_cover_env.core.scenarios import DEFAULT_ALTITUDE, Scenario, pick_uncooperative
from swarm_cover_env.core.world import WORLD_FIELDS, WorldConfig, world_from_settings
from swarm_cover_env.core.zones import (
    Ball,
    Box,
    ConvexPolygon,
    Disc,
    Ellipse,
    Polygon,
    TargetZone,
    l_shape,
    star,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised only on Python 3.10
    import tomli as tomllib

__all__ = ["ScenarioFileError", "example_files", "load_scenario_file"]

# Bounds of a scenario file's whole numbers: agents (N = 2000 runs; ten times that is the most a
# file may ask for) and every other count (samples, points, uncooperative agents).
MAX_AGENTS = 20_000
MAX_COUNT = 2_000_000
# Every number (metres, radians): a thousand kilometres is past any swarm, and beyond some
# 1e150 the geometry (hulls, grids) overflows.
MAX_MAGNITUDE = 1e6

_KEYS: dict[str, set[str]] = {
    "": {
        "name",
        "dim",
        "altitude",
        "description",
        "formation",
        "zone",
        "samples",
        "uncooperative",
        "world",
    },
    "formation": {
        "kind",
        "n_agents",
        "n_boundary",
        "radius",
        "min_separation",
        "boundary",
        "positions",
        "center",
        "rotation",
    },
    "zone": {
        "kind",
        "center",
        "radius",
        "semi_axes",
        "angle",
        "vertices",
        "half_extents",
        "outer",
        "inner",
        "points",
        "corner",
        "width",
        "height",
        "thickness",
    },
    "samples": {"kind", "spacing", "count", "points"},
    "uncooperative": {"count", "indices"},
    "world": set(WORLD_FIELDS),
}

_ZONE_KINDS_2D = ("disc", "ellipse", "polygon", "convex-polygon", "star", "l-shape")
_ZONE_KINDS_3D = ("ball", "box")


class ScenarioFileError(ValueError):
    """A scenario file that cannot be read; the message names the file and the key."""


class _Table:
    """Typed access to one TOML table; every failure names file, table and key."""

    def __init__(self, data: Any, section: str, file: Path) -> None:
        self.file = file
        self.section = section
        if not isinstance(data, dict):
            self.fail("", f"must be a table, got {type(data).__name__}")
        self.data: dict[str, Any] = data
        unknown = sorted(set(data) - _KEYS[section])
        if unknown:
            self.fail(unknown[0], f"unknown key; allowed here: {sorted(_KEYS[section])}")

    def where(self, key: str) -> str:
        return ".".join(part for part in (self.section, key) if part) or "top level"

    def fail(self, key: str, message: str) -> None:
        # repr keeps a key with a line break (or quotes) on one line
        where = repr(self.where(key))
        raise ScenarioFileError(f"scenario file {self.file}: {where} {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None, *, required: bool = False) -> Any:
        if key not in self.data:
            if required:
                self.fail(key, "is missing")
            return default
        return self.data[key]

    def integer(
        self, key: str, default: int | None = None, *, low: int | None = None, high: int = MAX_COUNT
    ) -> int:
        value = self.raw(key, default, required=default is None)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be a whole number, got {value!r}")
        if low is not None and value < low:
            self.fail(key, f"must be >= {low}, got {value}")
        if value > high:
            self.fail(key, f"must be <= {high:,}, got {value:,}")
        return int(value)

    def number(self, key: str, default: float | None = None) -> float:
        value = self.raw(key, default, required=default is None)
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            self.fail(key, f"must be a finite number, got {value!r}")
        if abs(value) > MAX_MAGNITUDE:
            self.fail(key, f"must be within ±{MAX_MAGNITUDE:g}, got {value!r}")
        return float(value)

    def text(self, key: str, default: str | None = None, choices: tuple[str, ...] = ()) -> str:
        value = self.raw(key, default, required=default is None)
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {value!r}")
        if choices and value not in choices:
            self.fail(key, f"must be one of {list(choices)}, got {value!r}")
        return value

    def array(self, key: str, shape: tuple[int | None, ...], *, required: bool = True) -> Any:
        value = self.raw(key, required=required)
        if value is None:
            return None
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            self.fail(key, f"must be an array of numbers with shape {_shape_text(shape)}")
        ok = arr.ndim == len(shape) and all(
            want is None or got == want for got, want in zip(arr.shape, shape, strict=False)
        )
        if not ok:
            self.fail(key, f"must have shape {_shape_text(shape)}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            self.fail(key, "must be finite")
        if arr.size and float(np.max(np.abs(arr))) > MAX_MAGNITUDE:
            self.fail(key, f"must be within ±{MAX_MAGNITUDE:g}")
        return arr

    def wrap(self, build: Callable[[], Any]) -> Any:
        """Run a constructor; its errors become one ScenarioFileError naming this table.

        ValueError, TypeError and qhull's error on a degenerate hull are caught.
        """
        try:
            return build()
        except ScenarioFileError:
            raise
        except (TypeError, ValueError, QhullError) as exc:
            text = " ".join(str(exc).split())  # one line, whatever the library said
            raise ScenarioFileError(
                f"scenario file {self.file}: [{self.section}]: {text}"
            ) from None


def _shape_text(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("K" if s is None else str(s) for s in shape) + ")"


def _zone(table: _Table, dim: int) -> TargetZone:
    kinds = _ZONE_KINDS_2D if dim == 2 else _ZONE_KINDS_3D
    kind = table.text("kind", choices=kinds)

    def center() -> np.ndarray:
        return table.array("center", (dim,))

    builders: dict[str, Callable[[], TargetZone]] = {
        "disc": lambda: Disc(center(), table.number("radius")),
        "ellipse": lambda: Ellipse(
            center(),
            tuple(table.array("semi_axes", (2,)).tolist()),
            table.number("angle", 0.0),
        ),
        "polygon": lambda: Polygon(table.array("vertices", (None, 2))),
        "convex-polygon": lambda: ConvexPolygon(table.array("vertices", (None, 2))),
        "star": lambda: star(
            center(),
            table.number("outer"),
            table.number("inner"),
            table.integer("points", 5, low=3),
            table.number("angle", 0.0),
        ),
        "l-shape": lambda: l_shape(
            table.array("corner", (2,)),
            table.number("width"),
            table.number("height"),
            table.number("thickness"),
        ),
        "ball": lambda: Ball(center(), table.number("radius")),
        "box": lambda: Box(center(), table.array("half_extents", (3,))),
    }
    return table.wrap(builders[kind])


def _check_full_dimensional(table: _Table, positions: np.ndarray) -> None:
    count, dim = positions.shape
    if count < dim + 2:
        table.fail(
            "positions",
            f"must hold at least {dim + 2} agents in {dim}D (hull vertices and a core), "
            f"got {count}",
        )
    spread = positions - positions.mean(axis=0)
    singular = np.linalg.svd(spread, compute_uv=False)
    if singular[-1] <= 1e-9 * max(singular[0], 1e-300):
        flat = "collinear" if dim == 2 else "coplanar"
        table.fail("positions", f"are {flat}: the DNN needs a full-dimensional formation")


def _formation(table: _Table, dim: int, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    kinds = ("polygon", "explicit") if dim == 2 else ("polytope", "explicit")
    kind = table.text("kind", choices=kinds)
    if kind == "explicit":
        positions = table.array("positions", (None, dim))
        _check_full_dimensional(table, positions)
        return positions, 0
    if kind == "polygon":
        n_boundary = table.integer("n_boundary", low=3)
        positions = table.wrap(
            lambda: polygon_formation(
                table.integer("n_agents", low=1, high=MAX_AGENTS),
                n_boundary,
                table.number("radius"),
                rng,
                min_separation=table.number("min_separation", 4.0),
                center=table.array("center", (2,), required=False)
                if table.has("center")
                else (0.0, 0.0),
                rotation=table.number("rotation", 0.0),
            )
        )
        return positions, n_boundary
    boundary = table.text("boundary", "icosahedron", choices=tuple(sorted(POLYTOPES)))
    positions = table.wrap(
        lambda: polytope_formation(
            table.integer("n_agents", low=1, high=MAX_AGENTS),
            table.number("radius"),
            rng,
            boundary=boundary,
            min_separation=table.number("min_separation", 4.0),
            center=table.array("center", (3,), required=False)
            if table.has("center")
            else (0.0, 0.0, 0.0),
        )
    )
    return positions, len(POLYTOPES[boundary])


def _samples(table: _Table, zone: TargetZone, dim: int, rng: np.random.Generator) -> np.ndarray:
    kind = table.text("kind", "grid", choices=("grid", "random", "explicit"))
    if kind == "explicit":
        return table.array("points", (None, dim))
    if kind == "grid":
        spacing = table.number("spacing", 1.0)
        return table.wrap(lambda: zone.grid_samples(spacing))
    count = table.integer("count", 1000, low=1)
    return table.wrap(lambda: zone.random_samples(count, rng))


def _uncooperative(
    table: _Table,
    positions: np.ndarray,
    n_boundary: int,
    targets: np.ndarray,
    rng: np.random.Generator,
) -> tuple[int, ...]:
    if table.has("indices") and table.has("count"):
        table.fail("indices", "and 'count' exclude each other: give one")
    if table.has("indices"):
        raw = table.raw("indices")
        if not isinstance(raw, list) or not all(
            isinstance(i, int) and not isinstance(i, bool) for i in raw
        ):
            table.fail("indices", f"must be a list of whole numbers, got {raw!r}")
        bad = [i for i in raw if not 0 <= i < len(positions)]
        if bad:
            table.fail("indices", f"index {bad[0]} is out of range [0, {len(positions)})")
        return tuple(sorted(set(raw)))
    count = table.integer("count", 0, low=0)
    if count == 0:
        return ()
    if n_boundary == 0:
        # Explicit formation: the boundary agents are the hull vertices (docs/design.md).
        vertices = ConvexHull(positions).vertices
        is_vertex = np.zeros(len(positions), bool)
        is_vertex[vertices] = True
        order = np.concatenate([np.flatnonzero(is_vertex), np.flatnonzero(~is_vertex)])
        picked = table.wrap(
            lambda: pick_uncooperative(
                positions[order], int(is_vertex.sum()), targets.mean(axis=0), count, rng
            )
        )
        return tuple(sorted(int(order[i]) for i in picked))
    return table.wrap(
        lambda: pick_uncooperative(positions, n_boundary, targets.mean(axis=0), count, rng)
    )


def _world(table: _Table) -> WorldConfig:
    """The ``[world]`` table: one sub-table per model, its keys the model's fields."""
    for model, value in table.data.items():
        if not isinstance(value, dict):
            table.fail(model, f"must be a table ([world.{model}]), got {value!r}")
        for key, item in value.items():
            if (model, key) == ("wind", "field"):
                continue  # a name, checked by WindConfig
            if isinstance(item, bool) or not isinstance(item, int | float):
                table.fail(f"{model}.{key}", f"must be a number, got {item!r}")
    return table.wrap(lambda: world_from_settings(table.data))


def load_scenario_file(path: str | Path, seed: int = 0) -> Scenario:
    """Load a scenario from a TOML file (format in the module docstring).

    Parameters
    ----------
    path
        The ``.toml`` file.
    seed
        Seed of the interior fill, random samples and drawn uncooperative agents.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioFileError
        (a ValueError) If the file is missing or not valid TOML, a key is unknown, missing or
        of the wrong type, or a value is out of range; the message names the file and the key.
    """
    file = Path(path)
    if not file.is_file():
        raise ScenarioFileError(f"scenario file {str(file)!r} does not exist")
    try:
        data = tomllib.loads(file.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        text = " ".join(str(exc).split())
        raise ScenarioFileError(f"scenario file {file}: invalid TOML: {text}") from None
    top = _Table(data, "", file)
    rng = np.random.default_rng(seed)
    dim = top.integer("dim", 2)
    if dim not in (2, 3):
        top.fail("dim", f"must be 2 or 3, got {dim}")
    # The cheap keys first: a bad name fails before the formation is filled.
    name = top.text("name", file.stem)
    description = top.text("description", f"from {file.name}")
    altitude = top.number("altitude", DEFAULT_ALTITUDE)
    formation = _Table(top.raw("formation", required=True), "formation", file)
    positions, n_boundary = _formation(formation, dim, rng)
    zone = _zone(_Table(top.raw("zone", required=True), "zone", file), dim)
    samples = _Table(top.raw("samples", {}), "samples", file)
    targets = _samples(samples, zone, dim, rng)
    world = _world(_Table(top.raw("world", {}), "world", file))
    unc_table = _Table(top.raw("uncooperative", {}), "uncooperative", file)
    uncooperative = _uncooperative(unc_table, positions, n_boundary, targets, rng)
    return top.wrap(
        lambda: Scenario(
            name=name,
            positions=positions,
            targets=targets,
            zone=zone,
            uncooperative=uncooperative,
            altitude=altitude,
            description=description,
            world=world,
        )
    )


def example_files() -> dict[str, Path]:
    """The scenario files shipped with the package, by stem."""
    folder = Path(__file__).resolve().parents[1] / "scenario_files"
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}
