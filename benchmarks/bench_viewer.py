"""Size and opening time of the browser flight viewer (``--html``) for the paper's missions.

Usage: ``python benchmarks/bench_viewer.py [--rounds 5] [--json F] [--picture PNG]``

For each case the mission is flown once and its viewer written (the write time is timed);
then the page is opened ``rounds`` times in headless Chromium (Debian's ``chromium``, driven
by Playwright), each time in a new page, and the time from navigation to the viewer's first
frame (``document.body.dataset.ready``) is taken; the median is reported.

Cases: paper-s1 (95 agents, 251 records, 2D) and paper-3d-u (80 agents, 251 records, 3D,
with faults and detection), plus ``eval-4``: one file holding four policies' flights of
paper-s2.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from baselines.harness import record_flight
from baselines.policies import make_policy
from swarm_cover_env.config import EnvConfig
from swarm_cover_env.core.mission import run_missions
from swarm_cover_env.viewer import HEADLESS_CHROMIUM_ARGS, Flight, write_html


def _cases(folder: Path) -> dict[str, tuple[Path, float]]:
    out = {}
    for name, detect in (("paper-s1", False), ("paper-3d-u", True)):
        flight = Flight.from_mission(run_missions(name, [0], duration=25.0, detect=detect)[0])
        started = time.perf_counter()
        path = write_html(flight, folder / f"{name}.html")
        out[name] = (path, time.perf_counter() - started)
    config = EnvConfig(scenario="paper-s2")
    flights = [
        record_flight(config, make_policy(p), 0, ["crash:0.05@5"])[0]
        for p in ("dnn", "lloyd", "assignment", "dnn-zone-safe")
    ]
    started = time.perf_counter()
    out["eval-4"] = (write_html(flights, folder / "eval-4.html"), time.perf_counter() - started)
    return out


def main() -> None:
    """Fly, write, open and print the table (and the JSON with ``--json``)."""
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", type=Path)
    parser.add_argument(
        "--picture", type=Path, help="also save a screenshot of paper-3d-u at t = 12 s (PNG)"
    )
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder, sync_playwright() as driver:
        cases = _cases(Path(folder))
        browser = driver.chromium.launch(
            executable_path="/usr/bin/chromium", args=list(HEADLESS_CHROMIUM_ARGS)
        )
        for name, (path, write_s) in cases.items():
            opened = []
            for _ in range(args.rounds):
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                started = time.perf_counter()
                page.goto(path.as_uri())
                page.wait_for_function("document.body.dataset.ready === '1'", timeout=30_000)
                opened.append(time.perf_counter() - started)
                frames = page.evaluate("swarmViewer.frames()")
                if args.picture and name == "paper-3d-u" and not opened[1:]:
                    page.evaluate("swarmViewer.setFrame(120)")
                    page.wait_for_timeout(200)
                    page.screenshot(path=str(args.picture))
                page.close()
            rows.append(
                {
                    "case": name,
                    "bytes": path.stat().st_size,
                    "frames": frames,
                    "write_s": write_s,
                    "open_s_median": statistics.median(opened),
                    "open_s_max": max(opened),
                }
            )
        browser.close()
    print("| case | size [MB] | records | write [s] | open, median [s] | open, max [s] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['case']} | {r['bytes'] / 1e6:.2f} | {r['frames']} | {r['write_s']:.2f} | "
            f"{r['open_s_median']:.2f} | {r['open_s_max']:.2f} |"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
