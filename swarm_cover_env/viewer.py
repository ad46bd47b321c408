"""A flight viewer in the browser: one self-contained HTML file per run (``--html FILE``).

The page holds everything it needs: the viewer (three.js bundled into
``viewer_assets/viewer.min.js``; its source and build are in the repository's ``webviewer/``)
and the flights as JSON. It needs no server and no network, so it opens from ``file://``,
offline, and can be mailed or attached to a report. It draws the target zone (its outline in
2D, the hull of the target samples D as a mesh in 3D), the agents coloured by role with a
legend, the faulty agents (the scenario's own and injected) ringed in black, the agents
flagged by online detection ringed in amber, departed (crashed) agents in grey, the DNN's
mentor-mentee edges (toggled), and a time slider with play; 2D missions are seen from above
(pan, zoom), 3D missions turn around (orbit).

Data layout (format ``"swarm-cover-flight"``, version 1): ``{"format", "version", "flights":
[...]}``; each flight has ``title``, ``dim``, ``n_frames`` F, ``n_agents`` N, ``times`` (F,)
and ``rates`` (F,) or null, base64 little-endian arrays ``positions`` (float32, F × N × 3),
``roles``, ``alive`` and ``detected`` (uint8, F × N), ``targets`` (float32, M × 3), ``faulty``
(agent indices), ``edges`` (``[{"frame", "pairs"}]``: the network's (mentor, mentee) pairs as
int32, from that frame on), ``zone`` (``outline``/``margin`` closed loops in 2D, ``vertices``
and ``faces`` in 3D, or null), ``role_names``, ``role_colors`` and ``radius`` (m).
"""

from __future__ import annotations

import base64
import html
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarm_cover_env.core.roles import ROLE_NAMES
from swarm_cover_env.results import write_atomic

if TYPE_CHECKING:
    from swarm_cover_env.core.mission import MissionResult
    from swarm_cover_env.core.zones import TargetZone

__all__ = [
    "FLIGHT_FORMAT",
    "FLIGHT_VERSION",
    "HEADLESS_CHROMIUM_ARGS",
    "Flight",
    "FlightRecorder",
    "flight_payload",
    "write_html",
]

FLIGHT_FORMAT = "swarm-cover-flight"
FLIGHT_VERSION = 1
_DEFAULT_MAX_FRAMES = 300
# Flags that open the page in headless Chromium with no GPU and no network (CI, screenshots):
# WebGL on SwiftShader, and none of the background connections a closed network refuses.
HEADLESS_CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def _int_array(value: Any, name: str, ndim: int) -> np.ndarray:
    array = np.asarray(value)
    if array.size == 0:
        return np.zeros((0, 2) if ndim == 2 else (0,), dtype=np.int64)
    if array.ndim != ndim or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{name} must be a {ndim}-D integer array, got {array.dtype}{array.shape}")
    return array.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Flight:
    """One recorded flight, ready to draw: what the viewer shows, checked when made.

    Attributes
    ----------
    title
        Shown above the view and in the flight chooser.
    times
        ``(F,)`` increasing record times (s).
    positions
        ``(F, N, n)`` positions (m), n = 2 (planar, seen from above) or 3.
    roles
        ``(F, N)`` role codes (indices in ``ROLE_NAMES``) at each record.
    alive
        ``(F, N)`` bool, False once an agent has left the mission (crashed).
    detected
        ``(F, N)`` bool, flagged by online detection by that time.
    faulty
        Faulty agents, the scenario's own uncooperative ones and injected ones (ground truth),
        ringed in black.
    edges
        ``((frame, pairs), ...)``: from record ``frame`` on, the network's ``(E, 2)`` (mentor,
        mentee) pairs; the first entry's frame is 0.
    targets
        ``(M, n)`` target samples D (m).
    zone
        The target zone (its outline is drawn in 2D), or None.
    margin
        Convergence margin drawn around a 2D zone (0.1 = 10 %).
    rates
        ``(F,)`` convergence rate at each record, or None.

    Raises
    ------
    ValueError
        If the arrays' shapes disagree, positions are not finite, times do not increase, or
        an index (role, agent, edge, frame) is out of range; the message names the field.
    """

    title: str
    times: np.ndarray
    positions: np.ndarray
    roles: np.ndarray
    alive: np.ndarray
    detected: np.ndarray
    faulty: np.ndarray
    edges: tuple[tuple[int, np.ndarray], ...]
    targets: np.ndarray
    zone: TargetZone | None = None
    margin: float = 0.1
    rates: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        positions = np.asarray(self.positions, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[2] not in (2, 3) or positions.shape[0] < 1:
            raise ValueError(f"positions must be (F >= 1, N, 2 or 3), got {positions.shape}")
        n_frames, n_agents, dim = positions.shape
        if not np.all(np.isfinite(positions)):
            frame, agent = np.argwhere(~np.isfinite(positions).all(axis=2))[0]
            raise ValueError(f"positions of agent {agent} at frame {frame} are not finite")
        times = np.asarray(self.times, dtype=np.float64)
        if times.shape != (n_frames,) or not np.all(np.isfinite(times)):
            raise ValueError(f"times must be {n_frames} finite values, got shape {times.shape}")
        if n_frames > 1 and np.any(np.diff(times) <= 0):
            raise ValueError("times must increase")
        for name in ("roles", "alive", "detected"):
            value = np.asarray(getattr(self, name))
            if value.shape != (n_frames, n_agents):
                raise ValueError(f"{name} must be ({n_frames}, {n_agents}), got {value.shape}")
            set_(self, name, value.astype(bool) if name != "roles" else value.astype(np.int64))
        if self.roles.size and (self.roles.min() < 0 or self.roles.max() >= len(ROLE_NAMES)):
            raise ValueError(f"roles must be codes 0..{len(ROLE_NAMES) - 1}")
        faulty = _int_array(self.faulty, "faulty", 1)
        if faulty.size and (faulty.min() < 0 or faulty.max() >= n_agents):
            raise ValueError(f"faulty agent {faulty.max()} is out of range for {n_agents} agents")
        edges = []
        for k, (frame, pairs) in enumerate(self.edges):
            pairs = _int_array(pairs, f"edges[{k}]", 2)
            if pairs.size and (pairs.shape[1] != 2 or pairs.min() < 0 or pairs.max() >= n_agents):
                raise ValueError(f"edges[{k}] must be (E, 2) agent indices < {n_agents}")
            if not 0 <= int(frame) < n_frames or (edges and int(frame) <= edges[-1][0]):
                raise ValueError(f"edges[{k}] starts at frame {frame}: frames must increase")
            edges.append((int(frame), pairs))
        if edges and edges[0][0] != 0:
            raise ValueError("the first edges entry must start at frame 0")
        targets = np.asarray(self.targets, dtype=np.float64)
        if targets.ndim != 2 or targets.shape[1] != dim or not np.all(np.isfinite(targets)):
            raise ValueError(f"targets must be finite (M, {dim}), got {targets.shape}")
        if self.rates is not None:
            rates = np.asarray(self.rates, dtype=np.float64)
            if rates.shape != (n_frames,):
                raise ValueError(f"rates must be ({n_frames},), got {rates.shape}")
            set_(self, "rates", rates)
        if not self.margin >= 0:
            raise ValueError(f"margin must be >= 0, got {self.margin}")
        set_(self, "positions", positions)
        set_(self, "times", times)
        set_(self, "faulty", faulty)
        set_(self, "edges", tuple(edges))
        set_(self, "targets", targets)

    @property
    def dim(self) -> int:
        """Spatial dimension n of the mission (2 or 3)."""
        return int(self.positions.shape[2])

    @classmethod
    def from_mission(cls, result: MissionResult, margin: float = 0.1) -> Flight:
        """The flight of a :func:`~swarm_cover_env.core.mission.run_missions` seed.

        The roles are the network's (paper Section V: boundary leaders, core leaders,
        followers, uncooperative sources), the same at every record; an agent counts as
        detected from its first online-detection flag on.
        """
        net, scenario = result.network, result.scenario
        dim = scenario.dim
        positions = np.asarray(result.positions)[..., :dim]
        n_frames, n_agents = positions.shape[:2]
        detected = np.zeros((n_frames, n_agents), dtype=bool)
        for event in result.detections:
            detected[result.times >= event.time - 1e-9, event.agent] = True
        return cls(
            title=f"{scenario.name}, seed {result.seed}: DNN transport",
            times=result.times,
            positions=positions,
            roles=np.broadcast_to(net.graph.roles, (n_frames, n_agents)),
            alive=np.ones((n_frames, n_agents), dtype=bool),
            detected=detected,
            faulty=result.faulty,
            edges=((0, net.graph.edges()),),
            targets=scenario.targets,
            zone=scenario.zone,
            margin=margin,
            rates=result.rate_over_time,
        )

    def subsample(self, max_frames: int) -> Flight:
        """At most ``max_frames`` records, evenly strided, the last record always kept.

        Raises
        ------
        ValueError
            If ``max_frames`` < 2.
        """
        if max_frames < 2:
            raise ValueError(f"max_frames must be >= 2, got {max_frames}")
        n_frames = len(self.times)
        if n_frames <= max_frames:
            return self
        stride = -(-(n_frames - 1) // (max_frames - 1))
        keep = np.unique(np.append(np.arange(0, n_frames, stride), n_frames - 1))
        edges = []
        for frame, pairs in self.edges:
            # a network that took over between two kept records shows from the next one
            new = int(np.searchsorted(keep, frame))
            if new >= len(keep):
                continue
            if edges and edges[-1][0] == new:
                edges[-1] = (new, pairs)
            else:
                edges.append((new, pairs))
        return Flight(
            title=self.title,
            times=self.times[keep],
            positions=self.positions[keep],
            roles=self.roles[keep],
            alive=self.alive[keep],
            detected=self.detected[keep],
            faulty=self.faulty,
            edges=tuple(edges),
            targets=self.targets,
            zone=self.zone,
            margin=self.margin,
            rates=None if self.rates is None else self.rates[keep],
        )


class FlightRecorder:
    """Records swarm ``b`` of a :class:`~swarm_cover_env.batch.SwarmBatch` frame by frame.

    Call :meth:`record` after the reset and after every step (the evaluation harness does
    when asked for a flight); :meth:`flight` gives the :class:`Flight`.

    Parameters
    ----------
    batch
        The batch being flown.
    b
        Which swarm, ``0 <= b < batch.n_envs``.
    title
        The flight's title.

    Raises
    ------
    ValueError
        If ``b`` is out of range.
    """

    def __init__(self, batch: Any, b: int, title: str) -> None:
        if not 0 <= b < batch.n_envs:
            raise ValueError(f"swarm {b} is out of range for a batch of {batch.n_envs}")
        self._batch, self._b, self._title = batch, b, title
        self._rows: dict[str, list[np.ndarray]] = {
            k: [] for k in ("times", "positions", "roles", "alive", "detected")
        }
        self._edges: list[tuple[int, np.ndarray]] = []
        self._network: Any = None

    def record(self, rate: float | None = None) -> None:
        """Append the swarm's current state (and its convergence ``rate``, if given)."""
        batch, b = self._batch, self._b
        rows = self._rows
        frame = len(rows["times"])
        rows["times"].append(np.float64(batch.time))
        rows["positions"].append(batch.positions()[b])
        rows["roles"].append(batch.roles[b].copy())
        rows["alive"].append(batch.alive[b].copy())
        rows["detected"].append(batch.detected()[b])
        rows.setdefault("rates", []).append(np.float64(np.nan if rate is None else rate))
        network = batch.running().networks[b]
        if network is not self._network:
            self._network = network
            self._edges.append((frame, network.graph.edges()))

    def flight(self) -> Flight:
        """The recorded :class:`Flight`.

        Raises
        ------
        ValueError
            If nothing was recorded.
        """
        rows = self._rows
        if not rows["times"]:
            raise ValueError("nothing recorded: call record() after reset and each step")
        scenario = self._batch.scenarios[self._b]
        rates = np.array(rows["rates"])
        episode = self._batch.running()
        return Flight(
            title=self._title,
            times=np.array(rows["times"]),
            positions=np.stack(rows["positions"]),
            roles=np.stack(rows["roles"]),
            alive=np.stack(rows["alive"]),
            detected=np.stack(rows["detected"]),
            faulty=np.sort(episode.schedules[self._b].agents),
            edges=tuple(self._edges),
            targets=scenario.targets,
            zone=scenario.zone,
            rates=None if np.isnan(rates).any() else rates,
        )


def _b64(array: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _lift(points: np.ndarray) -> np.ndarray:
    """``(..., 2 or 3)`` → ``(..., 3)``, planar points at z = 0."""
    if points.shape[-1] == 3:
        return points
    return np.concatenate([points, np.zeros((*points.shape[:-1], 1))], axis=-1)


def _zone_payload(flight: Flight) -> dict[str, str] | None:
    from scipy.spatial import ConvexHull, QhullError

    zone, targets = flight.zone, flight.targets
    if flight.dim == 2:
        if zone is not None and zone.dim == 2:
            outline, margin = zone.outline(), zone.outline(margin=flight.margin)
        elif len(targets) >= 3:
            try:
                hull = ConvexHull(targets)
            except QhullError:  # collinear samples: no area to draw
                return None
            outline = margin = targets[hull.vertices]
        else:
            return None
        return {"outline": _b64(_lift(outline), "<f4"), "margin": _b64(_lift(margin), "<f4")}
    if len(targets) < 4:
        return None
    try:
        hull = ConvexHull(targets)
    except QhullError:  # flat samples (a planar zone flown in 3D): the points alone
        return None
    used = np.unique(hull.simplices)
    faces = np.searchsorted(used, hull.simplices)
    return {"vertices": _b64(targets[used], "<f4"), "faces": _b64(faces, "<i4")}


def _agent_radius(first: np.ndarray, last: np.ndarray) -> float:
    """A drawing radius (m), at least 0.05.

    0.3 of the smaller median nearest-neighbour distance of the first and last records
    (formations start spread and end packed).
    """
    from scipy.spatial import cKDTree

    if len(first) < 2:
        return 0.5
    spacing = min(float(np.median(cKDTree(p).query(p, k=2)[0][:, 1])) for p in (first, last))
    return max(0.05, 0.3 * spacing)


def flight_payload(flight: Flight) -> dict[str, Any]:
    """The JSON-ready dict of one flight (the layout in this module's docstring)."""
    from matplotlib.colors import to_hex

    from swarm_cover_env.render import ROLE_COLORS

    n_frames, n_agents, _ = flight.positions.shape
    return {
        "title": flight.title,
        "dim": flight.dim,
        "n_frames": n_frames,
        "n_agents": n_agents,
        "times": [round(float(t), 6) for t in flight.times],
        "rates": None if flight.rates is None else [round(float(r), 6) for r in flight.rates],
        "positions": _b64(_lift(flight.positions), "<f4"),
        "roles": _b64(flight.roles, "u1"),
        "alive": _b64(flight.alive, "u1"),
        "detected": _b64(flight.detected, "u1"),
        "faulty": flight.faulty.tolist(),
        "edges": [{"frame": k, "pairs": _b64(pairs, "<i4")} for k, pairs in flight.edges],
        "targets": _b64(_lift(flight.targets), "<f4"),
        "zone": _zone_payload(flight),
        "role_names": list(ROLE_NAMES),
        "role_colors": [to_hex(ROLE_COLORS[name]) for name in ROLE_NAMES],
        "radius": _agent_radius(flight.positions[0], flight.positions[-1]),
    }


def _asset(name: str) -> str:
    return (resources.files("swarm_cover_env") / "viewer_assets" / name).read_text("utf-8")


def write_html(
    flights: Flight | Sequence[Flight],
    path: str | Path,
    *,
    max_frames: int = _DEFAULT_MAX_FRAMES,
) -> Path:
    """Write one self-contained HTML viewer of ``flights`` (a chooser when several).

    The file is written atomically (:func:`~swarm_cover_env.results.write_atomic`), so a
    reader never sees half a page.

    Parameters
    ----------
    flights
        A flight, or several (for example one per evaluated policy).
    path
        The HTML file; parent directories are created.
    max_frames
        Longer flights are strided down to this many records (see :meth:`Flight.subsample`).

    Returns
    -------
    pathlib.Path
        The written file.

    Raises
    ------
    ValueError
        If no flight is given or ``max_frames`` < 2.
    TypeError
        If an entry is not a :class:`Flight`.
    """
    chosen = [flights] if isinstance(flights, Flight) else list(flights)
    if not chosen:
        raise ValueError("write_html needs at least one flight")
    for k, flight in enumerate(chosen):
        if not isinstance(flight, Flight):
            raise TypeError(f"flights[{k}] is a {type(flight).__name__}, not a Flight")
    payload = {
        "format": FLIGHT_FORMAT,
        "version": FLIGHT_VERSION,
        "flights": [flight_payload(f.subsample(max_frames)) for f in chosen],
    }
    # "</" inside a script element would end it early; JSON allows the escaped slash
    data = json.dumps(payload, separators=(",", ":")).replace("</", "<\\/")
    script = _asset("viewer.min.js")
    if "</script" in script.lower():
        raise RuntimeError("the viewer bundle contains '</script': rebuild it (webviewer/)")
    fills = {"TITLE": html.escape(chosen[0].title), "DATA": data, "SCRIPT": script}
    # one pass, so that a title or the data cannot inject another placeholder
    page = re.sub(r"\{\{(TITLE|DATA|SCRIPT)\}\}", lambda m: fills[m.group(1)], _asset("page.html"))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, page)
    return out
