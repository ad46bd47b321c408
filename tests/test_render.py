"""Pictures (swarm_cover_env.render): what a 3D snapshot shows."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from swarm_cover_env import build_network, make_scenario
from swarm_cover_env.render import _draw_formation_3d, plot_snapshots


def test_3d_snapshot_draws_the_zone_roles_and_a_legend(tmp_path):
    scenario = make_scenario("paper-3d-u", seed=0)
    net = build_network(scenario.positions, scenario.targets, scenario.uncooperative)
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    missed = np.zeros(scenario.n_agents, dtype=bool)
    _draw_formation_3d(ax, net, scenario.positions, converged=missed, legend=True)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "target zone (hull of D)" in labels and "not converged" in labels
    assert {"boundary", "uncooperative"} <= set(labels)
    assert any(isinstance(c, Poly3DCollection) for c in ax.collections)  # the zone's hull
    plt.close(fig)
    out = plot_snapshots(
        net, [0.0], [scenario.positions], tmp_path / "snap.png", zone=scenario.zone
    )
    assert out.stat().st_size > 10_000
