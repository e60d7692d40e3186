"""Issue 20: bad and huge inputs get named errors fast; damaged results never crash or count silently.

One test (or a few) per case of the issue, in its order: huge scenes, the ``random`` rule, the
results reader, model files, scenario files, the command line, actions, the shield, the VO-MPC,
and the env's options. Property-based versions are in ``test_fuzz.py``.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

import vo_env
from baselines.lab.evaluation import EvalSpec, summarize
from baselines.lab.experiments import Cell, CellStore, ResultsFileError, load_results, read_rows, row_problem
from vo_env import validation as check
from vo_env.scenario_file import ScenarioFileError, load_scenario_file, scenario_from_dict
from vo_env.scenarios import Scenario, first_overlap, random_pairs

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------ huge scenes
def _grid_file(path: Path, n: int) -> Path:
    side = math.ceil(math.sqrt(n))
    ij = np.stack(np.divmod(np.arange(n), side), axis=1) * 0.5
    lines = ["agents:\n"] + [f"  - {{start: [{x}, {y}], goal: [{-x}, {y + 0.25}]}}\n" for x, y in ij.tolist()]
    path.write_text("".join(lines))
    return path


def test_a_10000_agent_scene_file_loads_and_resets(tmp_path):
    env = vo_env.parallel_env(scenario_file=str(_grid_file(tmp_path / "big.yaml", 10_000)))
    obs, _ = env.reset(seed=0)
    assert env.scenario.n_agents == 10_000 and len(obs) == 10_000
    assert np.isfinite(obs["agent_9999"]).all()


def test_first_overlap_is_a_kd_tree_search_that_finds_the_pair():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-100, 100, size=(20_000, 2))
    pts[12_345] = pts[777] + [0.05, 0.0]  # one close pair among 20,000 points
    radii = np.full(len(pts), 0.001)
    assert first_overlap(pts, radii) is None
    radii[[777, 12_345]] = 0.03
    assert first_overlap(pts, radii) == (777, 12_345)  # mixed radii: found by the larger disc's ball
    mixed = np.array([[0.0, 0.0], [3.0, 0.0], [10.0, 0.0]])
    assert first_overlap(mixed, np.array([0.1, 2.95, 0.1])) == (0, 1)  # not nearest-neighbour-decided


# ------------------------------------------------------------------------------ the random scene
def _old_random_pairs(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The original ``random`` scene (before issue 20), verbatim: the reference for small teams."""
    clearance = 5.0 * 0.1
    arena = max(3.0, clearance * math.sqrt(n) * 1.2)

    def poisson():
        pts: list[np.ndarray] = []
        for _ in range(200 * n + 1000):
            p = rng.uniform(-arena, arena, size=2)
            if all(np.hypot(*(p - q)) >= clearance for q in pts):
                pts.append(p)
                if len(pts) == n:
                    return np.array(pts)
        raise AssertionError("unreachable in these tests")

    starts = poisson()
    goals = np.empty_like(starts)
    for _ in range(1000):
        goals = poisson()
        if np.all(np.linalg.norm(goals - starts, axis=1) >= 0.5 * arena):
            break
        order = np.argsort(-np.linalg.norm(goals[:, None] - starts[None], axis=-1).sum(1))
        goals = goals[order]
        if np.all(np.linalg.norm(goals - starts, axis=1) >= 0.5 * arena):
            break
    return starts, goals


@pytest.mark.parametrize("n", [1, 6, 12, 20])
def test_small_random_scenes_are_the_original_ones_draw_for_draw(n):
    for seed in (0, 1, 2):
        old, new = np.random.default_rng(seed), np.random.default_rng(seed)
        starts, goals = _old_random_pairs(n, old)
        sc = random_pairs(n, rng=new)
        np.testing.assert_array_equal(sc.starts, starts)
        np.testing.assert_array_equal(sc.goals, goals)
        assert old.random() == new.random()  # the env's noise stream continues the same


@pytest.mark.parametrize("n, seed", [(32, 76), (50, 0), (100, 1), (300, 0)])
def test_random_scenes_keep_their_rule_where_the_old_search_broke_it(n, seed):
    sc = random_pairs(n, rng=np.random.default_rng(seed))
    arena = max(3.0, 0.5 * math.sqrt(n) * 1.2)
    assert np.all(np.linalg.norm(sc.goals - sc.starts, axis=1) >= 0.5 * arena)


def test_a_random_scene_that_cannot_meet_its_rule_says_so(monkeypatch):
    import vo_env.scenarios as scenarios

    with pytest.raises(ValueError, match=r"could not place 100 starts 0.5 m apart in a 2 m square"):
        random_pairs(100, rng=np.random.default_rng(0), arena=1.0)
    monkeypatch.setattr(scenarios, "_MATCH_TRIES", 0)
    with pytest.raises(ValueError, match=r"random50: could not give every agent a goal at least"):
        random_pairs(50, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="clearance must be a finite number > 0"):
        random_pairs(5, clearance=-1.0)


# ------------------------------------------------------------------------------ results
def _cell() -> Cell:
    return Cell(EvalSpec("goal", {"scenario": "paper1", "max_steps": 3}), 3, seed=5, label="t")


def _row(number: int, **changes) -> dict:
    row = {"episode": number, "seed": 5 + number, "success": True, "goal_reached": False, "collisions": 0,
           "min_distance": 0.5, "mean_time_to_goal": None}  # fmt: skip
    return {**row, **changes}


BAD_LINES = {  # line -> what the reader says about it
    b'{"episode": 1, "scenario": "pap\xffer1"}': "not UTF-8 text (byte 0xff",
    b"[1, 2]": "not a JSON object",
    json.dumps({"episode": 1, "seed": 6}).encode(): "'success' is missing",
    json.dumps(_row(1, success="yes")).encode(): "'success' is 'yes', not true or false",
    b"xx garbage": "not a JSON line (Expecting value",
    json.dumps(_row(0, episode=True)).encode(): "'episode' is True",
    json.dumps(_row(1, min_distance=float("nan"))).encode(): "'min_distance' is nan, not a finite number",
}


@pytest.mark.parametrize("line", list(BAD_LINES), ids=["utf8", "array", "missing", "type", "garbage",
                                                       "episode-true", "nan"])  # fmt: skip
def test_every_bad_row_is_named_by_file_and_line_and_never_counted(tmp_path, line):
    messages: list[str] = []
    store = CellStore(tmp_path / "cells", log=messages.append)
    cell = _cell()
    store.prepare(cell)
    path = store.rows_path(cell)
    good = [json.dumps(_row(e)).encode() for e in (0, 2)]
    path.write_bytes(b"\n".join([good[0], line, good[1]]) + b"\n")
    assert sorted(store.saved_rows(cell)) == [0, 2]  # the bad line is not counted ...
    assert len(messages) == 1 and f"{path}:2: " in messages[0] and BAD_LINES[line] in messages[0]
    store.saved_rows(cell)
    assert len(messages) == 1  # ... and named once
    assert summarize(store.rows(cell))["min_distance"] == 0.5  # the NaN row does not change the report
    with pytest.raises(ResultsFileError, match=re.escape(f"{path}:2: ") + ".*" + re.escape(BAD_LINES[line])):
        load_results(tmp_path / "cells")
    store.prepare(cell)  # before a run: the bad line moves aside, the episode will run again
    assert store.quarantine_path(cell).read_bytes() == line + b"\n"
    assert [r["episode"] for _, r in read_rows(path)[0]] == [0, 2] and not read_rows(path)[1]
    assert len(load_results(tmp_path / "cells")) == 2


def test_load_results_names_every_bad_line_and_a_damaged_gzip(tmp_path):
    store = CellStore(tmp_path, log=lambda _m: None)
    cell = _cell()
    store.prepare(cell)
    lines = [json.dumps(_row(0)), "nope", json.dumps(_row(1, collisions=-1)), json.dumps(_row(2))]
    store.rows_path(cell).write_text("\n".join(lines) + "\n")
    with pytest.raises(ResultsFileError) as exc:
        load_results(tmp_path)
    text = str(exc.value)
    assert f"{store.rows_path(cell)}:2: not a JSON line" in text
    assert f"{store.rows_path(cell)}:3: not an episode row ('collisions' is -1" in text
    store.packed_path(cell).write_bytes(gzip.compress(b"{}\n")[:-6])  # cut short
    with pytest.raises(ResultsFileError, match="not a readable gzip file"):
        store.saved_rows(cell)


def test_row_problem_accepts_the_rows_the_harness_writes():
    from baselines.lab.evaluation import run_episode
    from baselines.lab.registry import make_policy

    row = run_episode(vo_env.parallel_env("paper1", max_steps=5), make_policy("goal"), seed=0)
    row["episode"] = 0
    assert row_problem(json.loads(json.dumps(row))) is None


# ------------------------------------------------------------------------------ model files
def test_a_crafted_model_file_is_refused_before_anything_is_unpickled(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    import base64
    import pickle

    from agents.sb3_policy import TRUST_ENV, UntrustedModelError
    from baselines.lab.registry import make_policy

    monkeypatch.delenv(TRUST_ENV, raising=False)
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    blob = base64.b64encode(pickle.dumps(Payload())).decode()
    evil = tmp_path / "evil.zip"
    with zipfile.ZipFile(evil, "w") as z:
        z.writestr("data", json.dumps({"policy_class": {":type:": "x", ":serialized:": blob}}))
    with pytest.raises(UntrustedModelError, match=r"not a shipped model .* --trust-model"):
        make_policy(f"ppo:{evil}")
    assert not marker.exists()


def test_shipped_models_are_listed_by_hash_and_trust_is_an_explicit_opt_in(tmp_path, monkeypatch):
    from agents import sb3_policy

    shipped = sb3_policy.shipped_model_hashes()
    assert sorted(shipped.values()) == sorted(p.name for p in (ROOT / "models").glob("*.zip"))
    for digest, name in shipped.items():
        assert sb3_policy.file_sha256(ROOT / "models" / name) == digest
    monkeypatch.delenv(sb3_policy.TRUST_ENV, raising=False)
    monkeypatch.delenv(sb3_policy.TRUSTED_HASHES_ENV, raising=False)
    own = tmp_path / "own.zip"
    own.write_bytes(b"not shipped")
    sb3_policy.check_model_trust(ROOT / "models" / "ppo_mix.zip")  # a shipped model: fine
    with pytest.raises(sb3_policy.UntrustedModelError):
        sb3_policy.check_model_trust(own)
    sb3_policy.trust_model_file(own)
    sb3_policy.check_model_trust(own)
    own.write_bytes(b"changed since")  # trust is by content
    with pytest.raises(sb3_policy.UntrustedModelError):
        sb3_policy.check_model_trust(own)
    trusted = tmp_path / "trusted.zip"  # a same-size rewrite with the old mtime is re-hashed
    trusted.write_bytes(b"aaaa")
    sb3_policy.trust_model_file(trusted)
    stat = trusted.stat()
    trusted.write_bytes(b"bbbb")
    os.utime(trusted, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    with pytest.raises(sb3_policy.UntrustedModelError):
        sb3_policy.check_model_trust(trusted)
    monkeypatch.setenv(sb3_policy.TRUST_ENV, "1")
    sb3_policy.check_model_trust(own)


def test_a_model_for_another_action_or_observation_space_fails_at_load(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium
    from stable_baselines3 import PPO

    from agents.sb3_policy import SB3Policy

    class Dummy(gymnasium.Env):
        def __init__(self, obs: int, act: int):
            self.observation_space = gymnasium.spaces.Box(-1, 1, (obs,))
            self.action_space = gymnasium.spaces.Box(-1, 1, (act,))

    for (obs, act), message in {(11 + 6 * 4, 3): "not a 2-D box", (13, 2): "size 11 \\+ 6 K"}.items():
        path = tmp_path / f"m{obs}_{act}.zip"
        PPO("MlpPolicy", Dummy(obs, act), n_steps=8, batch_size=8, device="cpu").save(path)
        with pytest.raises(ValueError, match=message):
            SB3Policy(path, trust=True)


# ------------------------------------------------------------------------------ scenario files
GOOD = {"agents": [{"start": [-4, 0], "goal": [4, 0]}, {"start": [0, -4], "goal": [0, 4]}]}


def test_scenario_file_errors_name_the_file_and_the_field(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"name: caf\xe9\nagents: []\n")
    with pytest.raises(ScenarioFileError, match=re.escape(f"{bad}: line 1: not UTF-8 text (byte 0xe9")):
        load_scenario_file(bad)
    exp = tmp_path / "exp.yaml"
    exp.write_text("reference_duration: 1e1\nagents:\n  - {start: [-4, 0], goal: [4e0, 0], radius: 1E-1}\n")
    sc = load_scenario_file(exp)
    assert sc.reference_duration == 10.0 and sc.goals[0, 0] == 4.0 and sc.radii[0] == 0.1
    dup = tmp_path / "dup.yaml"
    dup.write_text("dt: 0.05\nagents:\n  - {start: [0, 0], goal: [1, 1]}\ndt: 0.1\n")
    with pytest.raises(ScenarioFileError, match=r"(?s)duplicate key 'dt'.*line 4"):
        load_scenario_file(dup)
    dup_json = tmp_path / "dup.json"
    dup_json.write_text('{"agents": [{"start": [0, 0], "goal": [1, 1], "goal": [2, 2]}]}')
    with pytest.raises(ScenarioFileError, match=r"dup\.json: not valid JSON: duplicate key 'goal'"):
        load_scenario_file(dup_json)
    cases = [({**GOOD, "obstacles": 0}, "obstacles: must be a list"),
             ({**GOOD, "obstacles": [{"start": [4, 0.1], "velocity": [0, 0]}]},
              "agents[0].goal: lies on the static obstacle obstacles[0]"),
             ({**GOOD, "dt": 1e-12}, "gives 1.5e+13 steps"),
             ({**GOOD, "agents": [{"start": [1e7, 0], "goal": [0, 0]}]}, "agents[0].start[0]"),
             ({**GOOD, "max_steps": 10**8}, "max_steps must be an integer >= 1 and <= 10000000")]  # fmt: skip
    for data, field in cases:
        with pytest.raises(ScenarioFileError, match=re.escape(field)):
            scenario_from_dict(data, "x.yaml")
    moving = {**GOOD, "obstacles": [{"start": [4, 0.1], "velocity": [0, 1]}]}
    assert scenario_from_dict(moving).n_obstacles == 1  # a mover may cross a goal
    assert scenario_from_dict({**GOOD, "obstacles": None}).n_obstacles == 0  # an empty `obstacles:` key


# ------------------------------------------------------------------------------ the command line
def _exit_code(main, argv, capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--workers", "0"], "argument --workers: must be an integer >= 1"),
        (["--seed", "-1"], "argument --seed: must be an integer >= 0, got '-1'"),
        (["--policy-option", "bogus=1"], "policy 'goal': bad option"),
        (["--horizon", "5"], "policy 'goal': bad option"),
        (["--noise-scale", "1e300"], "argument --noise-scale: must be a finite number >= 0 and <= 10000"),
        (["--backend", "ray", "--ray-address", "127.0.0.1:1"], "--ray-address 127.0.0.1:1: nothing answers"),
        (["--scenario", "circle", "--n-agents", "1"], "n_agents must be an integer >= 2"),
    ],
)
def test_evaluate_usage_errors_are_error_lines_with_exit_2(argv, message, capsys):
    from baselines.lab.commands import evaluate

    code, err = _exit_code(evaluate.main, ["--policy", "goal", "--episodes", "1", "--quiet", *argv], capsys)
    assert code == 2 and "error: " in err and message in err and "Traceback" not in err


def test_output_paths_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    from baselines.lab.commands import evaluate, run

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    ran = []
    monkeypatch.setattr(evaluate, "evaluate", lambda *a, **k: ran.append(a))
    code, err = _exit_code(evaluate.main, ["--policy", "goal", "--json", str(blocker / "x.json")], capsys)
    assert code == 2 and "--json: cannot create directory" in err and not ran
    monkeypatch.setattr(run, "run_episode", lambda *a, **k: ran.append(a))
    code, err = _exit_code(run.main, ["--policy", "goal", "--out", str(blocker)], capsys)
    assert code == 2 and f"--out: {blocker} is a file, not a folder" in err and not ran


# ------------------------------------------------------------------------------ actions
@pytest.mark.parametrize(
    "value, message",
    [(np.array([1 + 2j, 0]), "complex numbers"), ([1j, 0.0], "complex number"), (["1", "0"], "not numeric"),
     (np.array([True, False]), "booleans"), ([True, 0.5], "a boolean"), ("fast", "not numeric")],
)  # fmt: skip
def test_actions_must_be_real_numbers(value, message):
    env = vo_env.parallel_env("paper1")
    env.reset(seed=0)
    actions = {a: np.zeros(2) for a in env.agents}
    actions["agent_3"] = value
    with pytest.raises(ValueError, match=message) as exc:
        env.step(actions)
    assert "'agent_3'" in str(exc.value)
    env.step({a: [0, 0] for a in env.agents})  # plain lists of numbers are fine


def test_the_aec_env_rejects_a_bad_action_at_once_and_does_not_keep_it():
    env = vo_env.env("paper1")
    env.reset(seed=0)
    first = env.agent_selection
    with pytest.raises(ValueError, match=f"action for '{first}' contains NaN"):
        env.step(np.array([np.nan, 0.0]))
    assert env.agent_selection == first  # the same agent acts again, with a good action
    for _ in range(12):  # two full rounds: nothing re-raises
        env.step(np.zeros(2))


# ------------------------------------------------------------------------------ the shield
def test_shield_errors_name_the_agent_and_the_problem():
    from baselines.shield import VOShield

    env = vo_env.parallel_env("paper1")
    _, infos = env.reset(seed=0)
    shield = VOShield()
    shield.reset(env)
    ok = {a: np.zeros(2) for a in env.agents}
    with pytest.raises(ValueError, match=r"proposal for 'agent_2' must have shape \(2,\), got \(3,\)"):
        shield.filter({**ok, "agent_2": np.zeros(3)}, infos)
    with pytest.raises(ValueError, match="shield: proposal for unknown agent 'bob'"):
        shield.filter({**ok, "bob": np.zeros(2)}, infos)
    bad = {a: {**i, "neighbors": dict(i["neighbors"])} for a, i in infos.items()}
    bad["agent_1"]["neighbors"]["radii"] = np.zeros(7)
    with pytest.raises(ValueError, match=r"infos\['agent_1'\]\['neighbors'\]\['radii'\] must have shape"):
        shield.filter(ok, bad)


# ------------------------------------------------------------------------------ the VO-MPC
def test_the_vo_mpc_falls_back_on_a_success_with_garbage_inputs(monkeypatch):
    from baselines.lab.registry import make_policy
    from baselines.qp.mpc_qp import QPSolution
    from baselines.vo_mpc import UNUSABLE_STATUS, usable_solution

    env = vo_env.parallel_env("paper1")
    obs, infos = env.reset(seed=0)
    policy = make_policy("vo-mpc")
    policy.reset(env)
    N = policy.horizon

    def garbage(batch):
        u = np.full((N, 2), 1e6)
        u[0] = np.nan
        return [QPSolution(u, np.zeros((N + 1, 4)), np.zeros(0), "optimal", True, 0.0, 1) for _ in batch]

    monkeypatch.setattr(policy._solver, "solve_batch", garbage)
    actions = policy.act(obs, infos)
    assert all(np.isfinite(u).all() for u in actions.values())
    assert {i["status"] for i in policy.last_info.values()} == {UNUSABLE_STATUS}
    assert all(i["fallback"] for i in policy.last_info.values())
    assert usable_solution(np.zeros((N, 2)), np.zeros((N + 1, 4)), N, 5.0)
    assert not usable_solution(np.full((N, 2), 6.0), np.zeros((N + 1, 4)), N, 5.0)


# ------------------------------------------------------------------------------ env options
@pytest.mark.parametrize(
    "options, message",
    [
        ({"noise_scale": 1e300}, "noise_scale must be a finite number >= 0 and <= 10000"),
        ({"scenario": "circle", "dt": 1e-12}, "dt = 1e-12 s gives"),
        ({"terminate_on_goal": "no"}, "terminate_on_goal must be True or False, got 'no'"),
        ({"record": 1}, "record must be True or False"),
        ({"scenario": "circle", "circle_radius": -4.0}, "circle_radius must be a finite number > 0"),
        ({"scenario": "random", "clearance": -0.5}, "clearance must be a finite number > 0"),
        ({"n_neighbors": True}, "n_neighbors must be an integer"),
        ({"reference_horizon": 10**9}, "reference_horizon must be an integer >= 0 and <= 10000"),
        ({"scenario": "circle", "n_agents": 10**7}, "n_agents must be an integer >= 2 and <= 1000000"),
    ],
)
def test_bad_numbers_and_flags_are_named(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        vo_env.parallel_env(**options)


def test_the_validation_layer():
    assert check.number("x", np.float32(2.5)) == 2.5 and check.integer("k", np.int64(3)) == 3
    for bad in (True, 1 + 0j, "1", None, float("nan"), 10**400):
        with pytest.raises(ValueError, match=r"^x must be a finite number"):
            check.number("x", bad)
    with pytest.raises(ValueError, match=r"^k must be an integer >= 1, got 2.0"):
        check.integer("k", 2.0, minimum=1)
    assert check.flag("f", np.bool_(True)) is True
    with pytest.raises(ValueError, match=r"^mode must be one of 'a', 'b'; got 1"):
        check.choice("mode", 1, ("a", "b"))
    assert isinstance(Scenario("s", [[0, 0]], [[1, 1]], [0.1], max_steps=np.int64(5)).max_steps, int)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize(
    "values, finite",
    [
        ([1.0, -2.0, 3.5], True),
        ([1e308, 1e308, -1e308], True),  # the sum overflows, the entries are finite
        ([1.0, np.inf], False),
        ([np.inf, -np.inf], False),  # the sum is NaN
        ([0.0, np.nan], False),
        ([], True),
    ],
)
def test_all_finite_agrees_with_isfinite(values, finite):
    arr = np.array(values, dtype=float)
    assert check.all_finite(arr) is finite
    assert finite == bool(np.isfinite(arr).all())
