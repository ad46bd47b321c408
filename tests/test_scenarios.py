"""Formations, zones, samples, named scenarios and scenario files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.distance import pdist

from swarm_cover_env.core.episode import EpisodeConfig
from swarm_cover_env.core.formations import polygon_formation
from swarm_cover_env.core.registry import available_scenarios, make_scenario
from swarm_cover_env.core.scenario_files import load_scenario_file
from swarm_cover_env.core.world import world_from_settings
from swarm_cover_env.core.zones import (
    Ball,
    Box,
    ConvexPolygon,
    Disc,
    Ellipse,
    Polygon,
    l_shape,
    star,
)


def test_paper_zone_sample_count():
    s = make_scenario("paper-s1")
    assert len(s.targets) == 1257  # π 20² on a 1 m grid
    np.testing.assert_allclose(s.target_center, [8.0, 5.0], atol=1e-12)


@pytest.mark.parametrize("name", available_scenarios())
def test_named_scenarios(name):
    a = make_scenario(name, seed=3)
    b = make_scenario(name, seed=3)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.uncooperative == b.uncooperative
    assert np.all(a.zone.contains(a.targets))
    assert a.dim in (2, 3)
    if a.dim == 3:
        assert a.positions[:, 2].min() > 0  # airborne: the ground is z = 0


def test_seed_changes_formation():
    assert not np.array_equal(
        make_scenario("paper-s1", 0).positions, make_scenario("paper-s1", 1).positions
    )


def test_poisson_disk_separation():
    s = make_scenario("paper-s1", seed=4)
    interior = s.positions[16:]
    assert pdist(interior).min() >= 4.0 - 1e-9


def test_overrides_and_errors():
    s = make_scenario("paper-s2", n_uncooperative=8)
    assert len(s.uncooperative) == 8
    with pytest.raises(ValueError, match="known: \\["):
        make_scenario("paper-s9")
    with pytest.raises(TypeError, match="no parameter"):
        make_scenario("paper-s1", colour="red")
    with pytest.raises(ValueError, match="min_separation"):
        polygon_formation(500, 8, 10.0, np.random.default_rng(0), min_separation=5.0)


@given(st.floats(0.0, 0.5), st.integers(0, 1000))
def test_margin_is_a_homothety(margin, seed):
    rng = np.random.default_rng(seed)
    zones = [
        Disc([1.0, 2.0], 5.0),
        Ellipse([0.0, 0.0], (6.0, 2.0), 0.4),
        star([0.0, 0.0], 6.0, 3.0),
        Ball([0.0, 1.0, 2.0], 4.0),
        Box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0]),
    ]
    for zone in zones:
        pts = rng.uniform(-8, 8, size=(200, zone.dim))
        scaled = zone.center + (pts - zone.center) / (1 + margin)
        np.testing.assert_array_equal(zone.contains(pts, margin), zone.contains(scaled))
        inside = zone.contains(pts)
        assert np.all(zone.contains(pts[inside], margin))  # enlarging never loses a point


def test_zone_shapes():
    disc = Disc([0, 0], 1.0)
    assert disc.contains([[0.99, 0.0]])[0] and not disc.contains([[1.05, 0.0]])[0]
    assert disc.contains([[1.05, 0.0]], margin=0.1)[0]
    square = ConvexPolygon([[1, 1], [0, 0], [1, 0], [0, 1]])
    assert square.contains([[0.5, 0.5]])[0] and not square.contains([[1.5, 0.5]])[0]
    ell = l_shape([0, 0], 4, 4, 1)
    assert ell.contains([[0.5, 3.5]])[0] and not ell.contains([[3, 3]])[0]
    st5 = star([0, 0], 5, 2)
    assert st5.contains([[0, 0]])[0] and not st5.contains([[4.5, 4.5]])[0]
    box = Box([0, 0, 0], [1, 1, 1])
    assert box.contains([[1, 1, 1]])[0] and not box.contains([[1.1, 0, 0]])[0]
    with pytest.raises(ValueError, match="convex position"):
        ConvexPolygon([[0, 0], [2, 0], [1, 0.2], [1, 2]])
    with pytest.raises(ValueError, match="zero area"):
        Polygon([[0, 0], [1, 0], [2, 0]])
    with pytest.raises(ValueError, match="last dimension"):
        disc.contains([[0, 0, 0]])
    with pytest.raises(ValueError, match="margin"):
        disc.contains([[0, 0]], margin=-1)


def test_random_samples_are_seeded():
    zone = Disc([0, 0], 3)
    a = zone.sample("random", count=100, rng=np.random.default_rng(1))
    b = zone.sample("random", count=100, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert len(a) == 100 and np.all(zone.contains(a))
    with pytest.raises(ValueError, match="kind"):
        zone.sample("hexagonal")


TOML = """
name = "custom"
dim = 2
[formation]
kind = "polygon"
n_agents = 30
n_boundary = 6
radius = 25.0
min_separation = 3.0
[zone]
kind = "ellipse"
center = [2.0, 1.0]
semi_axes = [8.0, 5.0]
[samples]
kind = "grid"
spacing = 1.0
[uncooperative]
count = 2
"""


def test_scenario_file(tmp_path):
    path = tmp_path / "custom.toml"
    path.write_text(TOML)
    s = make_scenario(str(path), seed=1)
    assert s.name == "custom" and s.n_agents == 30 and len(s.uncooperative) == 2
    assert isinstance(s.zone, Ellipse)
    again = load_scenario_file(path, seed=1)
    np.testing.assert_array_equal(s.positions, again.positions)


@pytest.mark.parametrize(
    "edit,message",
    [
        (('kind = "ellipse"', 'kind = "blob"'), "'zone.kind' must be one of .* got 'blob'"),
        (("n_boundary = 6", "n_boundary = 6\ncolour = 1"), "formation.colour"),
        (("radius = 25.0\n", ""), "formation.radius"),
        (("dim = 2", "dim = 4"), "'dim'"),
        (("[samples]", "[samples\n"), "invalid TOML"),
        (("semi_axes = [8.0, 5.0]", "semi_axes = [8.0, -5.0]"), "semi_axes"),
    ],
)
def test_bad_scenario_files(tmp_path, edit, message):
    path = tmp_path / "bad.toml"
    path.write_text(TOML.replace(*edit))
    with pytest.raises(ValueError, match=message):
        load_scenario_file(path)


def test_shipped_scenario_files_load_and_fly(tmp_path, capsys):
    import json

    from swarm_cover_env.cli import main
    from swarm_cover_env.core.scenario_files import example_files

    files = example_files()
    assert {"irregular-offcentre", "ball-3d", "hexagon-uncooperative"} <= set(files)
    dims = {}
    for stem, path in files.items():
        scen = load_scenario_file(path, seed=0)
        dims[stem] = scen.dim
        out = tmp_path / f"{stem}.json"
        # the windy file's wind needs the disturbance observer (the file says so)
        observer = ["--disturbance-observer", "1"] if not scen.world.ideal else []
        assert main(["run", str(path), "--duration", "20", "--json", str(out), *observer]) == 0
        data = json.loads(out.read_text())
        assert data["scenario"] == stem and 0.5 <= data["distribution"]["mean"] <= 1.0
    capsys.readouterr()
    assert dims["ball-3d"] == 3 and dims["irregular-offcentre"] == 2
    assert len(load_scenario_file(files["hexagon-uncooperative"]).uncooperative) == 3


def test_world_table_is_the_scenarios_world_and_flags_replace_it(tmp_path, capsys):
    import json

    from swarm_cover_env.cli import main
    from swarm_cover_env.core.episode import Episode
    from swarm_cover_env.core.scenario_files import example_files
    from swarm_cover_env.core.world import CommsConfig, SensingConfig, WindConfig

    path = example_files()["hexagon-windy"]
    scen = load_scenario_file(path, seed=0)
    assert scen.world.wind == WindConfig(speed=5.0, direction=0.0, gust=1.0)
    assert scen.world.sensing == SensingConfig(position_noise=0.1)
    assert scen.world.comms == CommsConfig(latency=0.2, loss=0.2)
    assert scen.world.actuators is None
    # the episode flies it in the file's world; a configured world replaces it whole
    assert Episode(scen).config.world == scen.world
    calm = EpisodeConfig(world=world_from_settings({"sensing.position_noise": 0.05}))
    assert Episode(scen, calm).config.world == calm.world
    rates = {}
    for label, flags in {
        "file": [],
        "observer": ["--disturbance-observer", "1"],
        "calmer": ["--gps-noise", "0.05"],  # a world of flags replaces the file's whole
    }.items():
        out = tmp_path / f"{label}.json"
        argv = ["run", str(path), "--seeds", "0-1", "--duration", "25", "--json", str(out)]
        assert main([*argv, *flags]) == 0
        rates[label] = json.loads(out.read_text())["distribution"]["mean"]
    capsys.readouterr()
    # the wind pushes agents past the small zone's margin; the observer takes the push out
    assert rates["file"] < 0.8 and rates["observer"] == 1.0 and rates["calmer"] == 1.0


def test_world_table_errors_name_the_key(tmp_path):
    base = TOML + "\n[world.wind]\nspeed = 5.0\n"
    cases = [
        (base.replace("speed = 5.0", "sped = 5.0"), "unknown world setting 'wind.sped'"),
        (base.replace("speed = 5.0", 'speed = "x"'), "'world.wind.speed' must be a number"),
        (base.replace("speed = 5.0", "speed = -1.0"), r"WindConfig.speed must be finite"),
        (base.replace("[world.wind]\nspeed = 5.0", "[world]\nwind = 3"), "must be a table"),
        (base.replace("[world.wind]", "[world.rain]"), "unknown key"),
        (base.replace("speed = 5.0", "speed = true"), "must be a number"),
    ]
    for k, (text, message) in enumerate(cases):
        path = tmp_path / f"bad{k}.toml"
        path.write_text(text)
        with pytest.raises(ValueError, match=message) as info:
            load_scenario_file(path)
        assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_scenarios_of_one_episode_share_one_world():
    import dataclasses

    from swarm_cover_env.core.episode import Episode
    from swarm_cover_env.core.registry import make_scenario

    scen = make_scenario("small", seed=0)
    windy = dataclasses.replace(scen, world=world_from_settings({"wind.speed": 3.0}))
    with pytest.raises(ValueError, match=r"scenarios\[1\] carries another world"):
        Episode([scen, windy])
    with pytest.raises(TypeError, match="world must be a WorldConfig"):
        dataclasses.replace(scen, world={"wind.speed": 3.0})
