"""Baseline policies, the evaluation harness, and the completed metrics."""

from __future__ import annotations

import csv
import itertools
import json

import numpy as np
import pytest
from conftest import run_cli

from baselines.harness import DETECTION_FIELDS, METRICS, evaluate, run_episode, summarize
from baselines.policies import POLICIES, AssignmentPolicy, LloydPolicy, Policy, make_policy
from swarm_cover_env.config import RewardConfig
from swarm_cover_env.core import metrics
from swarm_cover_env.env import SwarmCoverEnv


@pytest.fixture(scope="module")
def small_results():
    return {
        r["policy"]: r
        for r in evaluate("small", ["dnn", "assignment", "hover", "random", "dnn-centroid"], [0])
    }


def test_protocol():
    for name in POLICIES:
        policy = make_policy(name)
        assert isinstance(policy, Policy)
        assert policy.name == name and policy.description
    with pytest.raises(ValueError, match="known"):
        make_policy("teleport")


def test_dnn_and_assignment_converge_fully(small_results):
    assert small_results["dnn"]["rate"] == 1.0
    assert small_results["dnn-centroid"]["rate"] == 1.0
    assert small_results["assignment"]["rate"] == 1.0


def test_hover_stays_put(small_results):
    assert small_results["hover"]["path_length"] < 1e-6
    assert small_results["hover"]["coverage"] == pytest.approx(1.0)


def test_random_is_seeded():
    a = evaluate("small", ["random"], [3])[0]
    b = evaluate("small", ["random"], [3])[0]
    c = evaluate("small", ["random"], [4])[0]
    assert a["rates"] == b["rates"] and a["path_length"] == b["path_length"]
    assert a["path_length"] != c["path_length"]


def test_lloyd_coverage_cost_is_non_increasing():
    env = SwarmCoverEnv(scenario="small")
    policy = LloydPolicy()
    obs, infos = env.reset(seed=0, options={"formation_seed": 0})
    policy.reset(env, 0)
    costs = [metrics.coverage_cost(env.agent_positions(), env.scenario.targets)]
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs, infos))
        costs.append(metrics.coverage_cost(env.agent_positions(), env.scenario.targets))
    costs = np.array(costs)
    assert costs[-1] < 0.7 * costs[0]
    # non-increasing up to a small relative tolerance for the quadcopters' tracking lag
    assert np.all(np.diff(costs) <= 1e-3 * costs[0]), np.diff(costs).max()


def test_rejoin_teacher_moves_only_stranded_agents_after_tf():
    # small, formation 10, one static fault unknown to the DNN: the DNN strands 4 of its 10
    # scored agents outside the zone; dnn-lloyd (same set points until t_f) still strands 3.
    from baselines.policies import REJOIN_SPEED, DNNLloydPolicy, DNNLloydRejoinPolicy

    env = SwarmCoverEnv(scenario="small", uncooperative_awareness="unknown")
    obs, infos = env.reset(seed=10, options={"formation_seed": 10, "faults": ["static:0.1"]})
    rejoin, lloyd = DNNLloydRejoinPolicy(), DNNLloydPolicy()
    rejoin.reset(env, 10)
    lloyd.reset(env, 10)
    moved_after_tf = 0
    while env.agents:
        want, base = rejoin.desired()[0], lloyd.desired()[0]  # swarm 0 of the B = 1 engine
        late = env.time - env.network.tf
        if late <= 0:
            np.testing.assert_array_equal(want, base)
        else:
            ref = env.reference_positions()
            changed = np.any(want != base, axis=1)
            # only controlled agents whose DNN set point is outside the zone move, at most
            # REJOIN_SPEED·(t − t_f) away from it
            assert not np.any(changed & ~(env.controlled & ~env.scenario.zone.contains(ref)))
            gap = np.linalg.norm(want[changed] - ref[changed], axis=1)
            assert np.all(gap <= REJOIN_SPEED * late + 1e-9)
            moved_after_tf += int(changed.any())
        obs, _, _, _, infos = env.step(rejoin.act(obs, infos))
    assert moved_after_tf > 0
    rates = {
        name: run_episode(env, make_policy(name), 10, faults=["static:0.1"])["rate"]
        for name in ("dnn", "dnn-lloyd", "dnn-lloyd-rejoin")
    }
    assert rates["dnn"] < 0.7 and rates["dnn-lloyd"] < 0.8
    assert rates["dnn-lloyd-rejoin"] == 1.0


def test_rejoin_teacher_is_dnn_lloyd_without_faults():
    rows = {
        n: run_episode(SwarmCoverEnv(scenario="small"), make_policy(n), 3)
        for n in ("dnn-lloyd", "dnn-lloyd-rejoin")
    }
    assert rows["dnn-lloyd-rejoin"]["rate"] == rows["dnn-lloyd"]["rate"] == 1.0
    assert rows["dnn-lloyd-rejoin"]["coverage"] == pytest.approx(
        rows["dnn-lloyd"]["coverage"], rel=1e-3
    )


def test_cvt_teacher_asks_for_its_voronoi_centroid_within_its_step():
    # Every step of a small episode: controlled agents with a non-empty cell ask for
    # r_d + clip(c_i − r_d, ±CVT_STEP), the others for r_d; the set points of the agents
    # within CVT_STEP of their centroid are the centroids themselves.
    from baselines.policies import CVT_STEP, DNNCVTRejoinPolicy, _voronoi_centroids

    env = SwarmCoverEnv(scenario="small")
    obs, infos = env.reset(seed=4, options={"formation_seed": 4})
    cvt = DNNCVTRejoinPolicy()
    cvt.reset(env, 4)
    on_centroid = 0
    while env.agents:
        want = cvt.desired()[0]
        ref = env.reference_positions()
        centroid, counts = (a[0] for a in _voronoi_centroids(cvt.batch))
        moved = env.controlled & (counts > 0)
        expected = np.where(moved[:, None], ref + np.clip(centroid - ref, -CVT_STEP, CVT_STEP), ref)
        np.testing.assert_allclose(want, expected, rtol=0, atol=1e-12)
        near = moved & np.all(np.abs(centroid - ref) <= CVT_STEP, axis=1)
        np.testing.assert_allclose(want[near], centroid[near], rtol=0, atol=1e-12)
        on_centroid += int(near.sum())
        obs, _, _, _, infos = env.step(cvt.act(obs, infos))
    assert on_centroid > 0


def test_cvt_teacher_covers_better_than_the_halfway_teacher():
    # dnn-lloyd's step from the agent's position settles halfway to the centroid; the CVT
    # teacher's from the DNN set point settles on it: lower final cost, every agent kept.
    rows = {
        n: [run_episode(SwarmCoverEnv(scenario="small"), make_policy(n), s) for s in (5, 6)]
        for n in ("dnn-lloyd-rejoin", "dnn-cvt-rejoin")
    }
    for halfway, cvt in zip(rows["dnn-lloyd-rejoin"], rows["dnn-cvt-rejoin"], strict=True):
        assert cvt["rate"] == halfway["rate"] == 1.0
        assert cvt["coverage"] < 0.95 * halfway["coverage"]


def test_cvt_targets_end_the_transport_on_the_refined_final_positions():
    # dnn-cvt-targets is dnn-zone-safe-return with the abstraction refined toward a CVT of D:
    # the same flights (its safety filter with a margin), lower final cost, every agent kept,
    # no pair under a metre.
    policy = make_policy("dnn-cvt-targets")
    assert policy.env_overrides == {
        **make_policy("dnn-zone-safe-return").env_overrides,
        "cvt_sweeps": 40,
        "safety_distance": 1.25,
        "safety_near_horizon": 0.5,
    }
    rows = evaluate("small", ["dnn-zone-safe-return", "dnn-cvt-targets"], [5, 6])
    plain = [r for r in rows if r["policy"] == "dnn-zone-safe-return"]
    refined = [r for r in rows if r["policy"] == "dnn-cvt-targets"]
    for before, after in zip(plain, refined, strict=True):
        assert after["rate"] == before["rate"] == 1.0
        assert after["collisions"] == 0
        assert after["coverage"] < 0.7 * before["coverage"]
    # Its world's network ends on the refined final positions (Theorem 1's s(t_f) = p).
    env = SwarmCoverEnv(scenario="small", **policy.env_overrides)
    env.reset(seed=5, options={"formation_seed": 5})
    net = env.batch.running().networks[0]
    assert net.cvt_sweeps == 40
    np.testing.assert_allclose(net.setpoints(net.tf), net.final_positions, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_assignment_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-5, 5, (6, 2))
    goals = rng.uniform(-5, 5, (6, 2))
    cost = np.sum((start[:, None] - goals[None]) ** 2, axis=2)
    best = min(sum(cost[i, p[i]] for i in range(6)) for p in itertools.permutations(range(6)))
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(cost)
    assert cost[rows, cols].sum() == pytest.approx(best)


def test_assignment_policy_goals_are_an_optimal_matching():
    env = SwarmCoverEnv(scenario="small")
    env.reset(seed=1, options={"formation_seed": 1})
    policy = AssignmentPolicy()
    policy.reset(env, 1)
    agents = np.flatnonzero(env.controlled)
    start, goal = policy.start[0, agents], policy.goal[0, agents]
    chosen = np.sum((start - goal) ** 2)
    # No pairwise swap of goals lowers the total squared distance (2-opt optimality).
    for i, j in itertools.combinations(range(len(agents)), 2):
        swapped = (
            chosen
            - np.sum((start[[i, j]] - goal[[i, j]]) ** 2)
            + np.sum((start[[i, j]] - goal[[j, i]]) ** 2)
        )
        assert swapped >= chosen - 1e-9
    np.testing.assert_allclose(policy.desired()[0, agents], start)  # β(0) = 0


def test_harness_matches_formations_and_faults():
    env = SwarmCoverEnv(scenario="small")
    seen = {}
    for name in ("dnn", "hover", "lloyd"):
        row = run_episode(env, make_policy(name), 5, faults=["freeze:2@3"])
        seen[name] = (row["faulty"], env.scenario.positions.copy())
    faulty = [v[0] for v in seen.values()]
    assert faulty[0] == faulty[1] == faulty[2] and len(faulty[0]) == 2
    np.testing.assert_array_equal(seen["dnn"][1], seen["lloyd"][1])


def test_metrics_known_answers():
    samples = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert metrics.coverage_cost(np.array([[0.0, 0.0], [2.0, 0.0]]), samples) == 0.0
    assert metrics.coverage_cost(np.array([[1.0, 0.0]]), samples) == pytest.approx(1.0)
    # W2 between two equal sets shifted by (3, 4) is 5.
    pts = np.random.default_rng(0).uniform(size=(50, 2))
    assert metrics.wasserstein2(pts, pts + [3.0, 4.0]) == pytest.approx(5.0)
    assert metrics.wasserstein2(pts, pts) == pytest.approx(0.0)
    traj = np.array([[[0.0, 0.0], [5.0, 0.0]], [[3.0, 4.0], [5.0, 0.5]]])
    np.testing.assert_allclose(metrics.path_length(traj), [5.0, 0.5])
    assert metrics.collision_pairs(traj, 1.0) == 0
    assert metrics.collision_pairs(traj, 4.1) == 1  # frame 2: distance 4.03


def test_summary_interval():
    rows = [
        {
            "policy": "p",
            **dict.fromkeys(
                (
                    "rate",
                    "time_to_90",
                    "coverage",
                    "w2",
                    "min_separation",
                    "collisions",
                    "path_length",
                    "policy_ms",
                ),
                v,
            ),
        }
        for v in (1.0, 2.0, 3.0)
    ]
    s = summarize(rows)["p"]["rate"]
    assert s["mean"] == 2.0 and s["low"] < 2.0 < s["high"]
    assert s["high"] - s["mean"] == pytest.approx(4.303 * 1.0 / np.sqrt(3), rel=1e-3)


def test_eval_cli_csv_json_and_resume(tmp_path):
    out_csv, out_json, plot = tmp_path / "e.csv", tmp_path / "e.json", tmp_path / "e.png"
    args = [
        "eval",
        "small",
        "--policies",
        "dnn,hover",
        "--seeds",
        "0-1",
        "--csv",
        str(out_csv),
        "--json",
        str(out_json),
        "--plot",
        str(plot),
    ]
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    with out_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["policy"], r["seed"]) for r in rows] == [
        ("dnn", "0"),
        ("dnn", "1"),
        ("hover", "0"),
        ("hover", "1"),
    ]
    assert all(float(r["rate"]) == 1.0 for r in rows if r["policy"] == "dnn")
    data = json.loads(out_json.read_text())
    assert data["summary"]["dnn"]["rate"]["mean"] == 1.0
    assert data["summary"]["hover"]["path_length"]["mean"] < 1e-6
    assert plot.stat().st_size > 10_000
    # Resume: nothing left to run, the CSV keeps its four rows.
    proc = run_cli(*args, "--resume")
    assert proc.returncode == 0, proc.stderr
    with out_csv.open() as handle:
        assert len(list(csv.DictReader(handle))) == 4
    bad = run_cli("eval", "small", "--policies", "teleport")
    assert bad.returncode != 0 and "teleport" in bad.stderr


def test_dnn_variants_act_in_their_own_world_on_the_same_formations():
    names = ["dnn", "dnn-zone", "dnn-safe", "dnn-zone-safe"]
    rows = {r["policy"]: r for r in evaluate("irregular", names, [10])}
    # Flying leaders: every cooperative agent ends in the zone on an irregular formation,
    # where the paper's static leaders leave some outside.
    assert rows["dnn"]["rate"] < 1.0
    assert rows["dnn-zone"]["rate"] == 1.0 and rows["dnn-zone-safe"]["rate"] == 1.0
    assert rows["dnn-zone"]["coverage"] < rows["dnn"]["coverage"]
    for name in ("dnn-safe", "dnn-zone-safe"):
        assert rows[name]["collisions"] < rows["dnn"]["collisions"] / 4, name
    # Spread + filter on the paper's scenario: the flights keep a metre, the paper's do not.
    paper = {r["policy"]: r for r in evaluate("paper-s1", ["dnn", "dnn-safe"], [8])}
    assert paper["dnn"]["min_separation"] < 0.5 and paper["dnn"]["collisions"] > 5
    assert paper["dnn-safe"]["min_separation"] >= 0.95 and paper["dnn-safe"]["collisions"] == 0
    assert paper["dnn-safe"]["rate"] == paper["dnn"]["rate"] == 1.0
    assert make_policy("dnn-zone-safe").env_overrides == {
        "leaders": "zone",
        "separation": 1.0,
        "safety_distance": 1.0,
    }


def test_evaluation_metrics_do_not_follow_the_reward_settings():
    base = evaluate("small", ["dnn"], [1])[0]
    changed = evaluate(
        "small",
        ["dnn"],
        [1],
        env_kwargs={"reward": RewardConfig(margin=0.5, safety_distance=5.0)},
    )[0]
    for key in ("rate", "collisions", "coverage", "min_separation"):
        assert changed[key] == base[key], key


def test_two_policies_of_one_name_are_refused_not_merged():
    with pytest.raises(ValueError, match="two policies are named 'dnn'"):
        evaluate("small", ["dnn", make_policy("dnn")], [0])


# --- the array front ----------------------------------------------------------------------------

ROW_METRICS = [m for m in (*METRICS, *DETECTION_FIELDS) if m != "policy_ms"]  # timing varies


def _same_rows(one, many, tolerance):
    assert [(r["policy"], r["seed"]) for r in one] == [(r["policy"], r["seed"]) for r in many]
    for a, b in zip(one, many, strict=True):
        for key in ROW_METRICS:
            x, y = float(a[key]), float(b[key])
            assert (np.isnan(x) and np.isnan(y)) or abs(x - y) <= tolerance, (a["policy"], key)
        for key in ("times", "faulty", "detections", "missed_agents"):
            if key in a and key in b:
                assert a[key] == b[key], (a["policy"], key)
        if "rates" in a and "rates" in b:
            np.testing.assert_allclose(a["rates"], b["rates"], rtol=0, atol=tolerance)


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_array_protocol_contract(name):
    """Every scripted policy acts for B swarms at once: shape, dtype, range, and B = 1 agrees."""
    from baselines.policies import ArrayPolicy, is_array_policy
    from swarm_cover_env.batch import SwarmBatch, batch_infos

    policy = make_policy(name)
    assert isinstance(policy, ArrayPolicy) and is_array_policy(policy)
    env = SwarmCoverEnv(scenario="small", **getattr(policy, "env_overrides", {}))
    batch = SwarmBatch(env.config, 3)
    seeds = [5, 6, 7]
    opts = [{"formation_seed": s, "faults": ["crash:2@0.2", "static:1"]} for s in seeds]
    obs = batch.reset(seeds, opts)
    policy.reset_batch(batch, seeds)
    for _ in range(8):
        infos = batch_infos(batch)
        actions = np.asarray(policy.act_batch(obs, infos))
        assert actions.shape == (3, batch.n_agents, batch.dim)
        assert actions.dtype.kind == "f" and np.all(np.isfinite(actions))
        assert np.all(np.abs(actions[infos["controlled"]]) <= 1.0 + 1e-6)
        obs, *_ = batch.step(np.clip(actions, -1, 1))
    # the per-agent front of the same object, on the PettingZoo env: the live agents' actions
    obs_d, infos_d = env.reset(seed=5, options={"formation_seed": 5})
    policy.reset(env, 5)
    acts = policy.act(obs_d, infos_d)
    assert set(acts) == set(env.agents)
    assert all(a.shape == (env.dim,) for a in acts.values())


@pytest.mark.parametrize(
    "faults", [(), ("crash:2@1.0", "drift:2@0.5"), ("static:0.1",)], ids=["none", "mixed", "static"]
)
def test_batched_evaluation_equals_one_seed_episodes(faults):
    names = ["dnn", "dnn-lloyd-rejoin", "lloyd", "assignment", "random", "dnn-zone-safe"]
    seeds = [21, 22, 23, 24]
    batched = evaluate("small", names, seeds, faults=faults, env_kwargs={"mission_time": 6.0})
    singles = []
    for name in names:
        policy = make_policy(name)
        env = SwarmCoverEnv(
            scenario="small", mission_time=6.0, **getattr(policy, "env_overrides", {})
        )
        singles += [run_episode(env, policy, s, faults) for s in seeds]
    _same_rows(singles, batched, 1e-9)
    # the batch size changes nothing either
    chunked = evaluate(
        "small", names, seeds, faults=faults, env_kwargs={"mission_time": 6.0}, batch_size=3
    )
    _same_rows(batched, chunked, 0.0)


class _DictOnlyPolicy:
    """A user policy that speaks only the per-agent protocol (the DNN's action, halved)."""

    name = "half-dnn"
    description = "half the DNN's action"

    def reset(self, env, seed):
        self.env = env

    def act(self, observations, infos):
        return {a: 0.5 * infos[a]["reference_action"] for a in self.env.agents}


def test_dict_only_user_policies_still_evaluate():
    rows = evaluate("small", [_DictOnlyPolicy(), "dnn"], [0, 1], env_kwargs={"mission_time": 4.0})
    assert [(r["policy"], r["seed"]) for r in rows] == [
        ("half-dnn", 0),
        ("half-dnn", 1),
        ("dnn", 0),
        ("dnn", 1),
    ]
    half, dnn = rows[0], rows[2]
    assert half["path_length"] < dnn["path_length"]


def test_learned_policy_speaks_the_array_protocol():
    from agents.loading import load_policy
    from baselines.policies import is_array_policy
    from swarm_cover_env.batch import SwarmBatch, batch_infos
    from swarm_cover_env.config import config_from_kwargs

    policy = load_policy("torchrl:agents/models/mappo-small.pt")
    assert is_array_policy(policy)
    config = config_from_kwargs(None, {"scenario": "small", **policy.env_overrides})
    batch = SwarmBatch(config, 2)
    obs = batch.reset([1, 2], [{"formation_seed": 1}, {"formation_seed": 2}])
    policy.reset_batch(batch, [1, 2])
    actions = policy.act_batch(obs, batch_infos(batch))
    assert actions.shape == (2, batch.n_agents, batch.dim) and actions.dtype == np.float32
    # a swarm's actions do not depend on the others in its batch
    single = SwarmBatch(config, 1)
    obs1 = single.reset([2], [{"formation_seed": 2}])
    np.testing.assert_array_equal(policy.act_batch(obs1, batch_infos(single))[0], actions[1])
    wrong = SwarmBatch(config_from_kwargs(None, {"scenario": "paper-3d"}), 1)
    wrong.reset([0])
    with pytest.raises(ValueError, match="observation/action sizes"):
        policy.reset_batch(wrong, [0])


KILL_SCRIPT = """
import sys
from baselines.harness import evaluate
evaluate("small", ["dnn", "lloyd"], list(range(6)), csv_path=sys.argv[1], resume=True,
         env_kwargs={"mission_time": 4.0}, batch_size=2)
"""


def test_resume_after_sigkill_mid_batch_gives_the_uninterrupted_rows(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    full = tmp_path / "full.csv"
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(full)], check=True, timeout=600)
    cut = tmp_path / "cut.csv"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(cut)])
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:  # the first batch of two episodes has landed
        if cut.exists() and len(cut.read_text().splitlines()) >= 4:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    landed = len(cut.read_text().splitlines())
    assert landed < len(full.read_text().splitlines()), "the run finished before the kill"
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(cut)], check=True, timeout=600)

    def rows(path):
        with open(path, newline="") as fh:
            lines = [line for line in fh if not line.startswith("#")]
        return {
            (r["policy"], r["seed"]): {k: v for k, v in r.items() if k != "policy_ms"}
            for r in csv.DictReader(lines)
        }

    assert rows(cut) == rows(full)
