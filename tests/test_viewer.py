"""The browser flight viewer: its data checked, its page self-contained, and it drawn in Chromium.

The browser tests open the written HTML in headless Chromium (Debian's ``chromium`` package,
driven by Playwright) and read the screenshot: the zone and the agents' role colours are on
it, the slider and play move the agents, the edges toggle, a 3D flight turns. Where Chromium
or Playwright is missing they are skipped, except in CI (``CI`` set), where they must run.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from baselines.harness import record_flight, run_batch
from baselines.policies import make_policy
from swarm_cover_env.config import EnvConfig
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.core.roles import ROLE_NAMES, Role
from swarm_cover_env.viewer import FLIGHT_FORMAT, HEADLESS_CHROMIUM_ARGS, Flight, write_html

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
MAX_BYTES = 5_000_000


def _payload(path: Path) -> dict:
    text = path.read_text()
    pattern = r'<script type="application/json" id="flight-data">(.*?)</script>'
    match = re.search(pattern, text, re.S)
    assert match, "the page carries its data inline"
    return json.loads(match.group(1))


def _decode(text: str, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype=dtype).reshape(shape)


def _flight(frames: int = 5, agents: int = 4, **changes) -> Flight:
    rng = np.random.default_rng(0)
    fields = {
        "title": "a flight",
        "times": np.arange(frames) * 0.1,
        "positions": rng.normal(size=(frames, agents, 2)),
        "roles": np.zeros((frames, agents), dtype=np.int64),
        "alive": np.ones((frames, agents), dtype=bool),
        "detected": np.zeros((frames, agents), dtype=bool),
        "faulty": np.array([1]),
        "edges": ((0, np.array([[0, 1], [0, 2]])),),
        "targets": rng.normal(size=(20, 2)),
    }
    fields.update(changes)
    return Flight(**fields)


# Data ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"positions": np.full((5, 4, 2), np.nan)}, "agent 0 at frame 0 are not finite"),
        ({"times": np.zeros(5)}, "times must increase"),
        ({"times": np.arange(4) * 0.1}, "times must be 5 finite values"),
        ({"roles": np.zeros((5, 3), dtype=np.int64)}, r"roles must be \(5, 4\)"),
        ({"roles": np.full((5, 4), 7)}, "roles must be codes"),
        ({"faulty": np.array([4])}, "faulty agent 4 is out of range for 4 agents"),
        ({"edges": ((0, np.array([[0, 9]])),)}, r"edges\[0\] must be \(E, 2\) agent indices < 4"),
        ({"edges": ((2, np.array([[0, 1]])),)}, "must start at frame 0"),
        ({"edges": ((0, np.array([[0, 1]])), (0, np.array([[1, 2]])))}, "frames must increase"),
        ({"targets": np.zeros((3, 3))}, r"targets must be finite \(M, 2\)"),
        ({"rates": np.zeros(3)}, r"rates must be \(5,\)"),
        ({"positions": np.zeros((5, 4, 4))}, "positions must be"),
    ],
)
def test_a_flight_refuses_inconsistent_data_and_names_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        _flight(**changes)


def test_subsample_keeps_the_ends_and_moves_a_network_change_to_the_next_kept_record():
    flight = _flight(
        frames=11, edges=((0, np.array([[0, 1]])), (3, np.array([[1, 2]])), (4, np.array([[2, 3]])))
    )
    small = flight.subsample(6)
    np.testing.assert_array_equal(small.times, flight.times[[0, 2, 4, 6, 8, 10]])
    # the networks of records 3 and 4 both show from kept record 4 (index 2): the later wins
    assert [frame for frame, _ in small.edges] == [0, 2]
    np.testing.assert_array_equal(small.edges[1][1], [[2, 3]])
    assert flight.subsample(11) is flight
    assert len(_flight(frames=10).subsample(4).times) <= 4
    with pytest.raises(ValueError, match="max_frames must be >= 2"):
        flight.subsample(1)


def test_the_page_is_self_contained_and_its_data_decodes_to_the_flight(tmp_path):
    result = run_missions("small-faulty", [3], duration=3.0, detect=True)[0]
    flight = Flight.from_mission(result)
    out = write_html(flight, tmp_path / "deep" / "flight.html")
    text = out.read_text()
    # nothing to fetch: no external script, style or image
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", text)
    data = _payload(out)
    assert data["format"] == FLIGHT_FORMAT and data["version"] == 1
    (entry,) = data["flights"]
    frames, agents = len(result.times), result.network.n_agents
    assert (entry["n_frames"], entry["n_agents"], entry["dim"]) == (frames, agents, 2)
    positions = _decode(entry["positions"], "<f4", (frames, agents, 3))
    np.testing.assert_allclose(positions[..., :2], result.positions[..., :2], atol=1e-5)
    assert np.all(positions[..., 2] == 0)  # a planar flight is drawn in its plane
    roles = _decode(entry["roles"], "u1", (frames, agents))
    np.testing.assert_array_equal(roles[0], result.network.graph.roles)
    assert entry["faulty"] == result.faulty.tolist() and entry["faulty"]
    pairs = _decode(entry["edges"][0]["pairs"], "<i4", (-1, 2))
    np.testing.assert_array_equal(pairs, result.network.graph.edges())
    assert entry["zone"]["outline"] and entry["zone"]["margin"]
    assert entry["role_names"] == list(ROLE_NAMES)
    np.testing.assert_allclose(entry["rates"], result.rate_over_time, atol=1e-6)


def test_titles_and_data_cannot_break_out_of_the_page(tmp_path):
    title = "</script><script>alert(1)</script> {{DATA}} {{SCRIPT}}"
    out = write_html(_flight(title=title), tmp_path / "x.html")
    text = out.read_text()
    # only the data's and the bundle's own closing tags: the title cannot end a script
    assert text.lower().count("</script") == 2
    assert "<title>&lt;/script&gt;&lt;script&gt;alert(1)" in text
    assert _payload(out)["flights"][0]["title"] == title  # placeholders in it stay text


def test_write_html_refuses_what_is_not_a_flight(tmp_path):
    with pytest.raises(ValueError, match="at least one flight"):
        write_html([], tmp_path / "x.html")
    with pytest.raises(TypeError, match=r"flights\[1\] is a dict, not a Flight"):
        write_html([_flight(), {}], tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


def test_a_recorded_flight_is_the_evaluated_episode_with_crashes_and_detections():
    config = EnvConfig(scenario="small")
    faults = ["crash:1@1", "static:1@0.5:detected"]
    policy = make_policy("dnn")
    flight, row = record_flight(config, policy, 4, faults)
    (expected,) = run_batch(config, make_policy("dnn"), [4], faults)
    assert {k: row[k] for k in ("rate", "w2", "coverage")} == {
        k: expected[k] for k in ("rate", "w2", "coverage")
    }
    np.testing.assert_array_equal(flight.times, expected["times"])
    np.testing.assert_array_equal(flight.rates, expected["rates"])
    assert len(flight.faulty) == 2
    crashed = ~flight.alive[-1]
    assert crashed.sum() == 1 and flight.alive[0].all()
    assert flight.detected[-1].any() and not flight.detected[0].any()
    # a detected or static faulty agent is a source: it shows as uncooperative by the end
    assert (flight.roles[-1][flight.detected[-1]] == Role.UNCOOPERATIVE).all()


# CLI -------------------------------------------------------------------------------------
def test_run_and_eval_write_the_viewer(tmp_path):
    page = tmp_path / "run.html"
    proc = run_cli("run", "small", "--seed", "2", "--duration", "4", "--html", str(page))
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {page}" in proc.stdout.replace("\n", "")
    (entry,) = _payload(page)["flights"]
    assert entry["title"] == "small, seed 2: DNN transport" and entry["n_frames"] == 41
    page = tmp_path / "eval.html"
    proc = run_cli(
        "eval", "small", "--policies", "dnn,hover", "--seeds", "5-6", "--html", str(page)
    )
    assert proc.returncode == 0, proc.stderr
    assert "2 flights, seed 5" in proc.stdout
    titles = [f["title"] for f in _payload(page)["flights"]]
    assert titles == ["small, seed 5: dnn", "small, seed 5: hover"]


def test_the_cli_refuses_an_html_path_that_cannot_be_written(tmp_path):
    (tmp_path / "dir.html").mkdir()
    proc = run_cli("run", "small", "--duration", "1", "--html", str(tmp_path / "dir.html"))
    assert proc.returncode != 0 and "--html" in proc.stderr


# The bundle --------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_shipped_bundle_is_the_build_of_the_viewer_source(tmp_path):
    if shutil.which("npm") is None:
        _missing("npm")
    work = tmp_path / "webviewer"
    shutil.copytree(ROOT / "webviewer", work, ignore=shutil.ignore_patterns("node_modules"))
    assets = tmp_path / "swarm_cover_env" / "viewer_assets"
    assets.mkdir(parents=True)
    for command in (["npm", "ci", "--no-audit", "--no-fund"], ["npm", "run", "build"]):
        proc = subprocess.run(command, cwd=work, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
    shipped = ROOT / "swarm_cover_env" / "viewer_assets" / "viewer.min.js"
    assert (assets / "viewer.min.js").read_bytes() == shipped.read_bytes(), (
        "swarm_cover_env/viewer_assets/viewer.min.js is stale: run `npm run build` in webviewer/"
    )


# In the browser ----------------------------------------------------------------------------
def _missing(what: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{what} is needed in CI (.ci/run installs it)")
    pytest.skip(f"{what} is not installed")


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        _missing("Debian's chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("playwright (pip install playwright)")
    with sync_playwright() as driver:
        chromium = driver.chromium.launch(
            executable_path=str(CHROMIUM), args=list(HEADLESS_CHROMIUM_ARGS)
        )
        yield chromium
        chromium.close()


def _open(browser, path: Path):
    page = browser.new_page(viewport={"width": 1000, "height": 750})
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.goto(path.as_uri())
    page.wait_for_function("document.body.dataset.ready !== undefined", timeout=20_000)
    assert page.evaluate("document.body.dataset.ready") == "1", page.inner_text("#view")
    assert not errors, errors
    return page


def _pixels(page) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    box = page.locator("#view").bounding_box()
    shot = page.screenshot(clip=box)
    return np.asarray(Image.open(BytesIO(shot)).convert("RGB")).astype(np.int64)


def _near(image: np.ndarray, hex_color: str, tolerance: int = 14) -> int:
    rgb = np.array([int(hex_color[k : k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(image - rgb).max(axis=2) <= tolerance).sum())


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b).max(axis=2) > 30


@pytest.fixture(scope="module")
def paper_s1_page(tmp_path_factory):
    result = run_missions("paper-s1", [7], duration=25.0)[0]
    path = write_html(Flight.from_mission(result), tmp_path_factory.mktemp("view") / "s1.html")
    return path, result


def test_paper_s1_opens_with_zone_and_roles_and_the_slider_moves_the_agents(browser, paper_s1_page):
    from swarm_cover_env.render import ROLE_COLORS

    path, result = paper_s1_page
    assert path.stat().st_size < MAX_BYTES
    page = _open(browser, path)
    assert page.evaluate("swarmViewer.frames()") == len(result.times) == 251
    start = _pixels(page)
    from matplotlib.colors import to_hex

    for role in ("boundary", "cooperative"):
        assert _near(start, to_hex(ROLE_COLORS[role])) > 200, role
    # the zone: toggling it off changes a disc of greenish pixels
    page.locator("#show-zone").uncheck()
    page.wait_for_timeout(100)
    changed = _changed(start, _pixels(page))
    assert changed.sum() > 5_000
    green = start[changed]
    assert np.mean((green[:, 1] > green[:, 0]) & (green[:, 1] > green[:, 2])) > 0.8
    page.locator("#show-zone").check()
    # the slider: the last record puts the followers inside the zone
    agent = int(result.network.cooperative[0])
    before = np.array(page.evaluate(f"swarmViewer.project({agent})"))
    page.locator("#slider").fill("250")
    page.wait_for_timeout(100)
    assert page.evaluate("swarmViewer.frame()") == 250
    assert "t = 25.0 s" in page.inner_text("#clock")
    after = np.array(page.evaluate(f"swarmViewer.project({agent})"))
    assert np.linalg.norm(after - before) > 20  # pixels
    assert _changed(start, _pixels(page)).sum() > 5_000
    # edges toggle off: fewer grey line pixels
    lined = _pixels(page)
    page.locator("#show-edges").uncheck()
    page.wait_for_timeout(100)
    assert _changed(lined, _pixels(page)).sum() > 1_000
    # play runs the clock from the start
    page.locator("#slider").fill("0")
    page.locator("#play").click()
    page.wait_for_timeout(800)
    assert page.evaluate("swarmViewer.frame()") > 0
    counts = page.evaluate("swarmViewer.counts()")
    assert counts["roles"][Role.BOUNDARY] == len(result.network.boundary)
    page.close()


def test_a_3d_flight_with_faults_has_its_zone_mesh_rings_and_turns(browser, tmp_path):
    result = run_missions("paper-3d-u", [11], duration=25.0, detect=True)[0]
    flights = [Flight.from_mission(result)]
    flight, _ = record_flight(EnvConfig(scenario="small"), make_policy("dnn"), 1, ["crash:2@1"])
    flights.append(flight)
    path = write_html(flights, tmp_path / "two.html")
    page = _open(browser, path)
    page.evaluate("swarmViewer.setFrame(swarmViewer.frames() - 1)")
    shot = _pixels(page)
    assert _near(shot, "#000000", 40) > 300  # the black rings of the faulty agents
    assert page.evaluate("swarmViewer.counts()")["faulty"] == len(result.faulty) > 0
    page.locator("#show-zone").uncheck()
    page.wait_for_timeout(100)
    assert _changed(shot, _pixels(page)).sum() > 3_000  # the hull mesh
    page.locator("#show-zone").check()
    # dragging turns the camera around the swarm
    page.wait_for_timeout(100)
    before = _pixels(page)
    page.mouse.move(500, 400)
    page.mouse.down()
    page.mouse.move(650, 380, steps=8)
    page.mouse.up()
    page.wait_for_timeout(200)
    assert _changed(before, _pixels(page)).sum() > 3_000
    # the chooser shows the second flight: two crashed agents greyed
    page.select_option("#flight", "1")
    page.evaluate("swarmViewer.setFrame(swarmViewer.frames() - 1)")
    assert page.evaluate("swarmViewer.counts()")["departed"] == 2
    assert "small, seed 1: dnn" in page.inner_text("#title")
    page.close()
