"""Scenario files: loading YAML and JSON, and every rejection naming the file and the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

import vo_env
from vo_env.scenario_file import ScenarioFileError, load_scenario_file

GOOD = {
    "name": "crossing-demo",
    "dt": 0.05,
    "reference_duration": 10,
    "max_steps": 300,
    "agents": [{"start": [-4, 0], "goal": [4, 0], "radius": 0.1}, {"start": [0, -4], "goal": [0, 4]}],
    "obstacles": [{"start": [2, 2], "velocity": [-0.5, -0.5], "radius": 0.2}],
}


def write(tmp_path, data, suffix=".yaml"):
    path = tmp_path / f"scene{suffix}"
    path.write_text(yaml.safe_dump(data) if suffix != ".json" else json.dumps(data))
    return path


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json"])
def test_good_file_loads(tmp_path, suffix):
    sc = load_scenario_file(write(tmp_path, GOOD, suffix))
    assert sc.name == "crossing-demo" and sc.n_agents == 2 and sc.n_obstacles == 1
    np.testing.assert_array_equal(sc.radii, [0.1, 0.1])
    np.testing.assert_array_equal(sc.obstacle_velocities, [[-0.5, -0.5]])
    assert sc.max_steps == 300


def test_env_from_file(tmp_path):
    env = vo_env.parallel_env(scenario_file=str(write(tmp_path, GOOD)))
    obs, _ = env.reset(seed=0)
    assert list(obs) == ["agent_0", "agent_1"]


def _with(**changes):
    data = json.loads(json.dumps(GOOD))
    for key, value in changes.items():
        target, *path = key.split("__")
        node = data
        parts = [target, *path]
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node[p]
        last = parts[-1]
        if value is KeyError:
            del node[int(last) if last.isdigit() else last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return data


@pytest.mark.parametrize(
    "data, field",
    [
        (_with(agents__0__start=KeyError), "agents[0].start"),
        (_with(agents__1__goal=[1, 2, 3]), "agents[1].goal"),
        (_with(agents__0__start="here"), "agents[0].start"),
        (_with(agents__0__radius=0), "agents[0].radius"),
        (_with(agents__0__radius=-0.1), "agents[0].radius"),
        (_with(agents__1__start=[-4.05, 0]), "agents[1].start"),  # overlaps agent 0
        (_with(agents__1__goal=[4, 0.05]), "agents[1].goal"),  # goals overlap
        (_with(agents__0__speed=3), "agents[0].speed"),
        (_with(colour="red"), "colour"),
        (_with(dt=-1), "dt"),
        (_with(max_steps=2.5), "max_steps"),
        (_with(agents=[]), "agents"),
        (_with(agents=KeyError), "agents"),
        (_with(obstacles__0__velocity=KeyError), "obstacles[0].velocity"),
        (_with(obstacles__0__start=[-4, 0.1]), "obstacles[0].start"),  # overlaps agent 0
        (_with(reward={"bonus": 1}), "reward.bonus"),
        (_with(agents__0__goal=[float("nan"), 0]), "agents[0].goal"),
        ([1, 2, 3], "top level"),
    ],
)
def test_malformed_files_name_file_and_field(tmp_path, data, field):
    path = write(tmp_path, data, ".json")
    with pytest.raises(ScenarioFileError) as exc:
        load_scenario_file(path)
    assert str(path) in str(exc.value) and field in str(exc.value)


def test_unreadable_and_invalid_syntax(tmp_path):
    with pytest.raises(ScenarioFileError, match="cannot read"):
        load_scenario_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("agents: [unclosed")
    with pytest.raises(ScenarioFileError, match=r"bad\.yaml"):
        load_scenario_file(bad)
    txt = tmp_path / "scene.txt"
    txt.write_text("{}")
    with pytest.raises(ScenarioFileError, match="file type"):
        load_scenario_file(txt)
