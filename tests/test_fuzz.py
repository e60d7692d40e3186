"""Property-based fuzzing (hypothesis, the profile of conftest.py) of what users hand in.

Scenario files (parsed mappings, raw text and bytes, mutated YAML), actions, command-line
flags and saved result rows: each is either accepted, and then usable, or rejected with the
project's own named error; never another exception, never a silent conversion.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import vo_env
from baselines.lab.evaluation import summarize
from baselines.lab.experiments import read_rows, row_problem
from vo_env.scenario_file import EXAMPLES_DIR, ScenarioFileError, parse_scenario_text, scenario_from_dict
from vo_env.scenarios import first_overlap

# ------------------------------------------------------------------------------ scenario files
ANY = st.one_of(
    st.integers(-(10**12), 10**12), st.floats(), st.booleans(), st.none(), st.text(max_size=4),
    st.sampled_from(["1e6", "nan", ".inf", "0x10"]),
)  # fmt: skip
PAIR = st.lists(st.floats(-30, 30), min_size=2, max_size=2)
POINT = st.one_of(PAIR, st.lists(ANY, max_size=3), ANY)


def _scene(point, value, count):
    """Scenario mappings whose points, numbers and lists come from the given strategies."""
    radius = value(st.floats(0.01, 0.5))
    agent = st.fixed_dictionaries({"start": point, "goal": point}, optional={"radius": radius})
    obstacle = st.fixed_dictionaries({"start": point, "velocity": st.one_of(st.just([0.0, 0.0]), point)},
                                     optional={"radius": value(st.floats(0.05, 0.5))})  # fmt: skip
    weights = st.dictionaries(st.sampled_from(["progress", "goal", "at_goal"]), value(st.floats(-10, 10)))
    return st.fixed_dictionaries(
        {"agents": count(st.lists(agent, min_size=1, max_size=4))},
        optional={"name": value(st.text(min_size=1, max_size=4)), "dt": value(st.floats(1e-3, 0.2)),
                  "reference_duration": value(st.floats(0.1, 30)), "max_steps": value(st.integers(1, 500)),
                  "goal_tolerance": value(st.floats(0.01, 1)), "reward": count(weights),
                  "obstacles": count(st.lists(obstacle, max_size=3))},
    )  # fmt: skip


VALID_SCENE = _scene(PAIR, lambda good: good, lambda good: good)
SCENE = st.one_of(
    VALID_SCENE,  # mostly loads (unless two discs overlap)
    st.tuples(VALID_SCENE, st.sampled_from(["agents", "dt", "max_steps", "reward", "obstacles", "x"]), ANY)
    .map(lambda t: {**t[0], t[1]: t[2]}),  # one bad field
    _scene(POINT, lambda good: st.one_of(good, ANY), lambda good: st.one_of(good, ANY)),  # anything goes
)  # fmt: skip


def _usable(scenario) -> None:
    """A scenario that loaded runs: reset and one step give finite observations and rewards."""
    env = vo_env.parallel_env(scenario, max_steps=3)
    obs, _ = env.reset(seed=0)
    assert all(np.isfinite(o).all() for o in obs.values())
    obs, rewards, *_ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(np.isfinite(o).all() for o in obs.values()) and all(math.isfinite(r) for r in rewards.values())


@given(SCENE)
def test_a_scenario_mapping_loads_or_names_its_error(data):
    try:
        scenario = scenario_from_dict(data, "fuzz.yaml")
    except ScenarioFileError as exc:
        assert str(exc).startswith("fuzz.yaml: ")
        return
    _usable(scenario)


CROSSING = (EXAMPLES_DIR / "crossing.yaml").read_text()


@given(st.integers(0, len(CROSSING)), st.integers(0, 8), st.text(max_size=6))
def test_a_mutated_scenario_file_loads_or_names_its_error(start, length, insert):
    text = CROSSING[:start] + insert + CROSSING[start + length :]
    try:
        data = parse_scenario_text(text.encode("utf-8", "surrogatepass"), ".yaml", "m.yaml")
        scenario = scenario_from_dict(data, "m.yaml")
    except ScenarioFileError as exc:
        assert str(exc).startswith("m.yaml: ")
        return
    _usable(scenario)


BYTES = st.one_of(st.binary(max_size=40), st.text(max_size=40).map(str.encode))


@given(BYTES, st.sampled_from([".yaml", ".json"]))
def test_any_bytes_parse_or_name_the_file(raw, suffix):
    try:
        data = parse_scenario_text(raw, suffix, "b" + suffix)
        scenario_from_dict(data, "b" + suffix)
    except ScenarioFileError as exc:
        assert str(exc).startswith("b" + suffix)


@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=0, max_size=25),
       st.one_of(st.just(None), st.lists(st.floats(0.01, 1.0), min_size=25, max_size=25)))  # fmt: skip
def test_first_overlap_agrees_with_brute_force(points, radii):
    pos = np.array(points, dtype=float).reshape(-1, 2)
    r = np.full(len(pos), 0.2) if radii is None else np.array(radii[: len(pos)])
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    clash = np.triu(d < r[:, None] + r[None], k=1)
    pair = first_overlap(pos, r)
    assert (pair is None) == (not clash.any())
    if pair is not None:
        i, j = pair
        assert i < j and clash[i, j]


# ------------------------------------------------------------------------------ actions
SCALARS = st.one_of(
    st.floats(), st.integers(-(2**70), 2**70), st.booleans(), st.complex_numbers(), st.text(max_size=3)
)
ACTIONS = st.one_of(
    SCALARS, st.none(), st.lists(SCALARS, max_size=3), st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
    hnp.arrays(np.float64, (2,), elements=st.floats(-10, 10)),
    hnp.arrays(st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.complex128]),
               st.sampled_from([(2,), (3,), (1, 2), ()])),
)  # fmt: skip


def _real_pair(value) -> bool:
    """The oracle: two finite real numbers, with no booleans, complex numbers or strings in them."""
    if isinstance(value, (list, tuple)) and any(isinstance(x, (bool, complex, str)) for x in value):
        return False
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        return False
    return arr.dtype.kind in "iuf" and arr.shape == (2,) and bool(np.isfinite(arr.astype(float)).all())


@pytest.fixture(scope="module")
def env():
    return vo_env.parallel_env("paper1", noise_scale=0.0)


@given(ACTIONS)
def test_an_action_is_applied_only_if_it_is_two_finite_real_numbers(env, value):
    if not env.agents:
        env.reset(seed=0)
    actions = {a: np.zeros(2) for a in env.agents}
    actions[env.agents[0]] = value
    try:
        env.step(actions)
    except ValueError as exc:
        assert f"{env.agents[0]!r}" in str(exc) and not _real_pair(value)
        return
    assert _real_pair(value)


# ------------------------------------------------------------------------------ command line
FLAGS = ["--workers", "--seed", "--episodes", "--noise-scale", "--delta", "--horizon", "--max-steps",
         "--n-agents", "--policy-option"]  # fmt: skip
VALUES = st.one_of(st.integers(-5, 2 * 10**7).map(str), st.floats().map(repr), st.text(max_size=4),
                   st.sampled_from(["1e300", "-0", "nan", "inf", "k=1", "=", "1.5"]))  # fmt: skip


@given(st.lists(st.tuples(st.sampled_from(FLAGS), VALUES), max_size=4))
def test_evaluate_flags_parse_into_range_or_exit_2(pairs):
    from baselines.lab.commands import evaluate

    argv = ["--policy", "goal", *(x for pair in pairs for x in pair)]
    try:
        args = evaluate.parse_args(argv)
    except SystemExit as exc:
        assert exc.code == 2
        return
    assert 1 <= args.workers <= 1024 and args.seed >= 0 and 1 <= args.episodes
    assert 0 <= args.noise_scale <= 1e4 and math.isfinite(args.noise_scale)
    assert args.delta is None or 0 < args.delta < 1
    assert all(v is None or v >= 1 for v in (args.horizon, args.max_steps, args.n_agents))


# ------------------------------------------------------------------------------ result rows
ROW_VALUE = st.one_of(st.integers(-2, 5), st.floats(), st.booleans(), st.none(), st.text(max_size=2))
VALID_ROW = st.fixed_dictionaries(
    {"episode": st.integers(0, 9), "seed": st.integers(0, 9), "success": st.booleans(),
     "goal_reached": st.booleans(), "collisions": st.integers(0, 3),
     "min_distance": st.one_of(st.none(), st.floats(0, 5)),
     "mean_time_to_goal": st.one_of(st.none(), st.floats(0, 9))},
    optional={"fallbacks": st.integers(0, 3), "solve_ms_median": st.floats(0, 1),
              "intervention_rate": st.floats(0, 1)},
)  # fmt: skip
ROW = st.one_of(
    VALID_ROW,
    st.tuples(VALID_ROW, st.sampled_from(["episode", "success", "min_distance", "fallbacks"]), ROW_VALUE)
    .map(lambda t: {**t[0], t[1]: t[2]}),
    st.dictionaries(st.sampled_from(["episode", "seed", "success", "min_distance"]), ROW_VALUE),
)  # fmt: skip


@given(st.one_of(ROW, st.lists(st.integers(), max_size=2), st.integers(), st.none()))
def test_a_row_is_refused_with_a_reason_or_summarised(row):
    problem = row_problem(row)
    if problem is None:
        summary = summarize([row])
        assert summary["episodes"] == 1 and 0 <= summary["success_rate"] <= 1
    else:
        assert isinstance(problem, str) and problem


@given(st.lists(st.one_of(st.binary(max_size=30), ROW.map(lambda r: json.dumps(r).encode())), max_size=6))
def test_any_file_of_lines_reads_into_good_rows_and_named_bad_lines(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("rows") / "x.jsonl"
    path.write_bytes(b"\n".join(line.replace(b"\n", b" ") for line in lines) + b"\n")
    good, bad = read_rows(path)
    assert all(row_problem(row) is None for _, row in good)
    assert all(str(b).startswith(f"{path}:{b.number}: ") for b in bad)
    assert {n for n, _ in good}.isdisjoint(b.number for b in bad)
