"""The stress scene family, bounded noise, collision kinds and the ``vo-env stress`` command."""

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vo_env
from baselines.lab.commands import stress as stress_cmd
from baselines.lab.evaluation import run_episode
from baselines.lab.registry import make_policy
from vo_env.noise import NoiseSpec
from vo_env.scenario_file import write_scenario_file
from vo_env.scenarios import Scenario
from vo_env.stress import LAYOUTS, StressRanges, stress, stress_limits


def draw(seed: int, **options) -> Scenario:
    return stress(np.random.default_rng(seed), **options)


def closest_over_time(p0, v, point, t0, t1, samples=400):
    """Closest distance of a constant-velocity mover to ``point`` over [t0, t1], by sampling."""
    t = np.linspace(t0, t1, samples)
    return float(np.min(np.linalg.norm(p0 + t[:, None] * v - point, axis=1)))


# ------------------------------------------------------------------------------ the family
@settings(max_examples=40)
@given(seed=st.integers(0, 2**31 - 1), difficulty=st.sampled_from([0.0, 0.3, 1.0]))
def test_every_scene_meets_the_documented_rule(seed, difficulty):
    sc = draw(seed, difficulty=difficulty)
    ranges = StressRanges.at(difficulty)
    n, r = sc.n_agents, sc.radii
    assert 2 <= n <= ranges.max_agents
    assert np.all((r >= 0.05) & (r <= 0.3))
    for pts in (sc.starts, sc.goals):  # rule 1
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) - r[:, None] - r[None]
        assert np.all(d[np.triu_indices(n, 1)] >= 0.1 - 1e-9)
    assert np.all(np.linalg.norm(sc.goals - sc.starts, axis=1) >= 1.0)
    speed = np.linalg.norm(sc.goals - sc.starts, axis=1).max() / sc.reference_duration
    assert speed <= ranges.max_speed + 1e-9
    assert speed**2 / (2 * 0.45 * 5.0) <= 3.0 - 2 * r.max() - 0.3 + 1e-9  # rule 3
    moving = ~sc.static_obstacles
    assert moving.sum() <= ranges.max_movers and (~moving).sum() <= ranges.max_statics
    for k in np.flatnonzero(~moving):  # rule 2
        c, rs = sc.obstacle_starts[k], sc.obstacle_radii[k]
        for pts in (sc.starts, sc.goals):
            assert np.all(np.linalg.norm(pts - c, axis=1) >= r + rs + 0.5 - 1e-9)
    horizon = sc.max_steps * sc.dt
    for k in np.flatnonzero(moving):  # rules 4 and 5
        p0, v, rm = sc.obstacle_starts[k], sc.obstacle_velocities[k], sc.obstacle_radii[k]
        assert 0.3 - 1e-9 <= np.hypot(*v) <= ranges.max_mover_speed + 1e-9
        for i in range(n):
            need = r[i] + rm + 0.3 - 1e-6
            assert closest_over_time(p0, v, sc.starts[i], 0.0, 2.0) >= need
            assert closest_over_time(p0, v, sc.goals[i], max(sc.reference_duration - 1.0, 0), horizon) >= need


def test_same_seed_same_scene_and_seeds_differ():
    a, b, c = draw(7), draw(7), draw(8)
    np.testing.assert_array_equal(a.starts, b.starts)
    np.testing.assert_array_equal(a.obstacle_velocities, b.obstacle_velocities)
    assert a.name == b.name and not (a.n_agents == c.n_agents and np.array_equal(a.starts, c.starts))


def test_the_distribution_covers_every_layout_and_a_wide_range():
    scenes = [draw(s) for s in range(200)]
    assert {sc.name.split("-")[1].rstrip("0123456789") for sc in scenes} == set(LAYOUTS)
    sizes = [sc.n_agents for sc in scenes]
    assert min(sizes) == 2 and max(sizes) >= 40
    assert max(np.any(sc.obstacle_velocities != 0, axis=1).sum() for sc in scenes) >= 6
    assert sum(sc.radii.std() > 0 for sc in scenes) > 50  # mixed radii
    speeds = [np.linalg.norm(sc.goals - sc.starts, axis=1).max() / sc.reference_duration for sc in scenes]
    assert min(speeds) < 0.7 and max(speeds) > 2.5


def test_options_fix_parts_of_the_scene():
    for layout in LAYOUTS:
        sc = draw(3, layout=layout, n_agents=9, movers=2, statics=1, radius=0.12)
        assert sc.name == f"stress-{layout}9-m2-s1" and sc.n_agents == 9
        assert np.all(sc.radii == 0.12)
    easy = [draw(s, difficulty=0.0) for s in range(30)]
    assert all(sc.n_agents <= 4 and sc.n_obstacles == 0 for sc in easy)
    assert stress_limits() == (64, 12) and stress_limits(difficulty=0.0) == (4, 0)
    assert stress_limits(n_agents=5, movers=1, statics=0) == (5, 1)


@pytest.mark.parametrize("options, message", [
    ({"difficulty": 1.5}, "difficulty must be a number in \\[0, 1\\]"),
    ({"layout": "spiral"}, "layout must be one of"),
    ({"n_agents": 1}, "n_agents must be an integer >= 2"),
    ({"movers": True}, "movers must be an integer >= 0"),
    ({"speed": -1.0}, "speed must be a finite number > 0"),
    ({"radius": 1.5}, "leaves no braking room"),
    ({"n_agents": 2, "statics": 60, "max_tries": 5}, "no feasible scene in 5 draws"),
])  # fmt: skip
def test_bad_or_impossible_options_are_named(options, message):
    with pytest.raises(ValueError, match=message):
        draw(0, **options)


# ------------------------------------------------------------------------------ the env
def test_env_names_every_agent_the_family_can_have_and_each_episode_its_own():
    from pettingzoo.test import parallel_api_test

    env = vo_env.parallel_env("stress")
    assert len(env.possible_agents) == 64 and env.state_space.shape == (6 * 64 + 4 * 12,)
    sizes = set()
    for seed in range(6):
        obs, infos = env.reset(seed=seed)
        sizes.add(len(env.agents))
        assert env.agents == env.possible_agents[: env.scenario.n_agents] and set(obs) == set(env.agents)
        assert env.state().shape == env.state_space.shape
        state = env.state()  # each block padded on its own: goals always start at 4 * 64
        np.testing.assert_array_equal(state[4 * 64 : 4 * 64 + 2 * env.scenario.n_agents],
                                      env.scenario.goals.ravel().astype(np.float32))  # fmt: skip
    assert len(sizes) > 1
    env.reset(seed=0)
    outsider = env.possible_agents[env.scenario.n_agents]
    with pytest.raises(ValueError, match=f"unknown agent '{outsider}'"):
        env.step({**{a: np.zeros(2) for a in env.agents}, outsider: np.zeros(2)})
    parallel_api_test(vo_env.parallel_env("stress", difficulty=0.2), num_cycles=40)


def test_a_saved_scene_replays_the_episode_exactly(tmp_path):
    env = vo_env.parallel_env("stress", noise_scale=2.0)
    env.reset(seed=11)
    path = write_scenario_file(env.scenario, tmp_path / "scene.yaml")
    envs = [vo_env.parallel_env("stress", noise_scale=2.0),
            vo_env.parallel_env(scenario_file=path, noise_scale=2.0)]  # fmt: skip
    rows = [run_episode(e, make_policy("goal"), seed=11) for e in envs]
    for row in rows:
        row.pop("solve_ms_median"), row.pop("solve_ms_p90")
    assert rows[0] == rows[1] and rows[0]["steps"] > 10


# ------------------------------------------------------------------------------ bounded noise
def test_truncated_noise_stays_within_its_bound_and_untruncated_is_the_plain_stream():
    z = NoiseSpec(truncation=2.0).standard_normal(np.random.default_rng(1), (20_000, 4))
    assert np.abs(z).max() <= 2.0 and z.std() > 0.7  # a truncated N(0, 1) at 2 sigma: std 0.77
    np.testing.assert_array_equal(NoiseSpec().standard_normal(np.random.default_rng(1), (50, 4)),
                                  np.random.default_rng(1).standard_normal((50, 4)))  # fmt: skip
    with pytest.raises(ValueError, match=r"truncation must be a finite number >= 0\.5"):
        NoiseSpec(truncation=0.1)


def test_env_with_bounded_noise_is_deterministic_and_bounded():
    def positions(seed):
        env = vo_env.parallel_env("paper1", noise_scale=100.0, noise_truncation=1.0)
        env.reset(seed=seed)
        for _ in range(20):
            env.step({a: np.zeros(2) for a in env.agents})
        return env.world.x.copy()

    np.testing.assert_array_equal(positions(3), positions(3))
    # at rest with zero input, each step's velocity noise is dt * sqrt(100 * 0.05) * z, |z| <= 1
    assert np.abs(positions(3)[:, 2:]).max() <= 20 * 0.05 * np.sqrt(5.0) + 1e-9


# ------------------------------------------------------------------------------ collision kinds
def test_collisions_are_counted_by_kind():
    sc = Scenario(
        "kinds",
        starts=np.array([[0.0, 0.0], [20.0, 0.0], [5.0, 0.0], [10.0, 0.0], [20.5, 0.0]]),
        goals=np.array([[0.0, 0.0], [20.0, 5.0], [5.0, 3.0], [10.0, 3.0], [20.5, -5.0]]),
        radii=np.full(5, 0.1),
        obstacle_starts=np.array([[5.35, 0.0], [10.0, 1.0], [0.0, -1.0]]),
        obstacle_velocities=np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 2.0]]),
        obstacle_radii=np.array([0.2, 0.2, 0.1]), max_steps=25,
    )  # fmt: skip
    env = vo_env.parallel_env(sc, noise_scale=0.0)
    env.reset(seed=0)
    # agent_0 sits on its goal (parked) where the mover runs into it; agents 1 and 4 drive into
    # each other; agents 2 and 3 into static discs
    push = {"agent_1": [5.0, 0.0], "agent_4": [-5.0, 0.0], "agent_2": [5.0, 0.0], "agent_3": [0.0, 5.0]}
    while env.agents:
        env.step({a: np.array(push.get(a, [0.0, 0.0])) for a in env.agents})
    assert env.episode_summary()["collisions_by_kind"] == {
        "agent-agent": 1,
        "agent-mover": 0,
        "agent-static": 2,
        "mover-parked": 1,
    }


# ------------------------------------------------------------------------------ the command
@pytest.mark.parametrize("argv, message", [
    (["--noise", "inf"], "--noise: must be a finite number"),
    (["--seed", "-1"], "argument --seed: must be an integer >= 0"),
    (["--n-agents", "1"], "argument --n-agents: must be an integer >= 2"),
    (["--truncation", "0.01"], "argument --truncation: must be a finite number >= 0.5"),
    (["--policies", "teleport"], "unknown policy 'teleport'"),
])  # fmt: skip
def test_bad_flags_are_usage_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        stress_cmd.parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_parse_policies_reads_options_and_refuses_unknown_names():
    assert stress_cmd.parse_policies("vo-mpc,orca[radius_margin=0.1,max_speed=2],ppo:m.zip") == [
        ("vo-mpc", {}),
        ("orca", {"radius_margin": 0.1, "max_speed": 2}),
        ("ppo:m.zip", {}),
    ]
    with pytest.raises(ValueError, match="unknown policy 'teleport'"):
        stress_cmd.parse_policies("teleport")
    with pytest.raises(ValueError, match="use key=value"):
        stress_cmd.parse_policies("orca[radius_margin]")


def test_tables_name_a_policy_as_policies_spells_it():
    """The report's policy column is an entry ``--policies`` reads back to the same options."""
    options = {"escape": True, "escape_from": "with_passive", "radius_margin": 0.1, "x": None}
    entry = stress_cmd.policy_entry("vo-mpc", options)
    assert entry == "vo-mpc[escape=true,escape_from=with_passive,radius_margin=0.1,x=null]"
    assert stress_cmd.parse_policies(entry) == [("vo-mpc", options)]
    assert stress_cmd.policy_entry("vo-mpc+certified", {}) == "vo-mpc+certified"


def test_stress_command_writes_tables_and_replayable_failures(tmp_path, capsys):
    out = tmp_path / "stress"
    argv = ["--policies", "goal,goal+shield", "--scenes", "3", "--seed", "5", "--difficulty", "0.1",
            "--workers", "1", "--out", str(out), "--quiet"]  # fmt: skip
    assert stress_cmd.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    by_policy = {c["policy"]: c for c in summary["cells"]}
    assert by_policy["goal"]["scenes"] == 3 and by_policy["goal+shield"]["scenes"] == 3
    from baselines.lab.experiments import load_results

    rows = load_results(out)
    for name, cell in by_policy.items():
        part = rows[rows["policy"] == name]
        assert cell["agents_home"] == pytest.approx(part["agents_at_goal"].sum() / part["n_agents"].sum())
    report = (out / "report.md").read_text()
    assert "| `goal` | 3 |" in report and "| `goal+shield` | 3 |" in report
    # intervention / backup / uncertified rates: none for the bare tracker, the first for the shield
    rates = {line.split(" | ")[0]: line.split(" | ")[-2] for line in report.splitlines()
             if line.startswith(("| `goal` | 3 |", "| `goal+shield` | 3 |"))}  # fmt: skip
    assert rates["| `goal`"] == "- / - / -"
    assert rates["| `goal+shield`"] == f"{by_policy['goal+shield']['intervention_rate']:.4f} / - / -"
    assert "![collision rate against goal rate, noise 1](tradeoff_noise1.png)" in report
    assert (out / "tradeoff_noise1.png").read_bytes().startswith(b"\x89PNG")
    failing = by_policy["goal"]["failing_seeds"]
    assert failing, "the goal tracker collides on these scenes"
    seed = failing[0]
    (scene,) = (out / "failures").glob(f"stress1_stress_goal_noise1_*_seed{seed}.yaml")
    assert scene.with_suffix(".png").exists()
    replay = run_episode(vo_env.parallel_env(scenario_file=scene), make_policy("goal"), seed=seed)
    assert not replay["success"]
    listing = (out / "failures" / "README.md").read_text()
    assert f"--scenario-file {scene} --seed {seed} --episodes 1 --noise-scale 1" in listing
    assert "it differs" not in listing  # every replay reproduced its episode's collisions
    assert "(agent-agent), no telemetry" in listing or "(agent-static), no telemetry" in listing
    # the goal tracker reports no shield status: its onsets are counted under "no telemetry"
    causes = [line for line in report.splitlines() if line.startswith("| `goal` | 1 | agent-")]
    counts = [[int(x) for x in line.strip(" |").split(" | ")[-5:]] for line in causes]
    assert counts and all(c[:4] == [0, 0, 0, 0] and c[4] > 0 for c in counts)
    assert stress_cmd.main(argv) == 0  # a second run resumes: nothing to run, same report
    assert json.loads((out / "summary.json").read_text())["cells"][0]["scenes"] == 3


# ------------------------------------------------------------------------------ failure corpus
#: Stress scenes (tuning seeds, version 1) on which the VO-MPC collides at noise 1, saved as
#: scenario files: (file, seed, collisions of each kind the replay must reproduce).
CORPUS = [
    ("seed93.yaml", 93, {"agent-agent": 0, "agent-mover": 1, "agent-static": 0, "mover-parked": 0}),
    ("seed173.yaml", 173, {"agent-agent": 1, "agent-mover": 0, "agent-static": 0, "mover-parked": 0}),
]
DATA = Path(__file__).parent / "data" / "stress"


@pytest.mark.parametrize("name, seed, kinds", CORPUS)
def test_the_failure_corpus_is_the_stress_family_and_replays_its_failure(name, seed, kinds):
    """The saved scene is what the family draws for its seed (else STRESS_VERSION must be
    bumped), and the VO-MPC's replay on it collides exactly as recorded. When a planner change
    fixes one, this test fails: move the scene to a regression test that asserts the fix."""
    env = vo_env.parallel_env("stress")
    env.reset(seed=seed)
    saved = vo_env.load_scenario_file(DATA / name)
    np.testing.assert_array_equal(env.scenario.starts, saved.starts)
    np.testing.assert_array_equal(env.scenario.obstacle_velocities, saved.obstacle_velocities)
    row = run_episode(vo_env.parallel_env(scenario_file=DATA / name), make_policy("vo-mpc"), seed=seed)
    assert row["collisions_by_kind"] == kinds


@pytest.mark.parametrize("name, seed", [(name, seed) for name, seed, _ in CORPUS])
def test_the_vo_mpc_behind_the_certified_shield_keeps_clear_of_the_corpus(name, seed):
    """The scenes where the VO-MPC alone collides (asserted above): behind the certified shield
    (its backups certified toward the movers, the filter's rows toward the agents) it does not."""
    env = vo_env.parallel_env(scenario_file=DATA / name)
    row = run_episode(env, make_policy("vo-mpc+certified"), seed=seed)
    assert row["collisions"] == 0 and row["min_clearance"] > 0


#: Tuning scenes of the corpus that the VO-MPC's time-to-collision slack weights fixed: with
#: urgency_time=0 (weights by distance only) a mover's rows give way first and it strikes.
URGENCY_FIXES = [("seed28.yaml", 28), ("seed10.yaml", 10)]


@pytest.mark.parametrize("name, seed", URGENCY_FIXES)
def test_time_to_collision_weights_fix_these_vo_mpc_failures(name, seed):
    by_distance = make_policy("vo-mpc", urgency_time=0.0)
    plain = run_episode(vo_env.parallel_env(scenario_file=DATA / name), by_distance, seed=seed)
    assert plain["collisions_by_kind"]["agent-mover"] > 0
    row = run_episode(vo_env.parallel_env(scenario_file=DATA / name), make_policy("vo-mpc"), seed=seed)
    assert row["collisions"] == 0


#: Unseen stress scenes (report seeds) where the one-step shield without its braking barrier
#: lets the goal tracker collide and the default shield does not.
BARRIER_FIXES = [
    ("shield_seed10072.yaml", 10072, "agent-mover"),
    ("shield_seed10091.yaml", 10091, "agent-static"),
]


@pytest.mark.parametrize("name, seed, kind", BARRIER_FIXES)
def test_the_braking_barrier_fixes_these_shield_failures(name, seed, kind):
    env = vo_env.parallel_env("stress")
    env.reset(seed=seed)
    np.testing.assert_array_equal(env.scenario.starts, vo_env.load_scenario_file(DATA / name).starts)
    plain = run_episode(vo_env.parallel_env(scenario_file=DATA / name, noise_scale=1.0),
                        make_policy("goal+shield", barrier=False), seed=seed)  # fmt: skip
    assert plain["collisions_by_kind"][kind] > 0
    env = vo_env.parallel_env(scenario_file=DATA / name, noise_scale=1.0)
    row = run_episode(env, make_policy("goal+shield"), seed=seed)
    assert row["collisions"] == 0 and row["goal_reached"]
