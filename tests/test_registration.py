"""PettingZoo registry ids: one per built-in scene, parallel and AEC, ``max_cycles`` accepted."""

import numpy as np
import pettingzoo
import pytest

import vo_env
from vo_env.registration import env_id, register_envs

pytestmark = pytest.mark.skipif(not hasattr(pettingzoo, "make"), reason="PettingZoo without a registry")


def test_every_scene_has_an_id_in_both_registries():
    for scene in vo_env.SCENARIOS:
        assert env_id(scene) == f"vo_env/{scene}-v0"
        assert env_id(scene) in pettingzoo.parallel_registry
        assert env_id(scene) in pettingzoo.aec_registry
    assert register_envs() == [env_id(s) for s in vo_env.SCENARIOS]  # idempotent


@pytest.mark.parametrize("scene", list(vo_env.SCENARIOS))
def test_registry_env_is_the_same_env_as_the_factory(scene):
    made = pettingzoo.make("parallel", env_id(scene), noise_scale=2.0)
    direct = vo_env.parallel_env(scene, noise_scale=2.0)
    obs_a, _ = made.reset(seed=5)
    obs_b, _ = direct.reset(seed=5)
    for _ in range(5):
        actions = {a: np.array([0.3, -0.2]) for a in made.agents}
        obs_a, *_ = made.step(actions)
        obs_b, *_ = direct.step(actions)
    assert made.agents == direct.agents
    for agent in made.agents:
        np.testing.assert_array_equal(obs_a[agent], obs_b[agent])


def test_max_cycles_is_the_step_limit_and_truncates():
    env = pettingzoo.make("parallel", "vo_env/paper4-v0", max_cycles=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, terms, truncs, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(truncs.values()) and not any(terms.values())
    assert env.agents == []


def test_max_cycles_and_max_steps_that_disagree_are_refused():
    with pytest.raises(ValueError, match="max_cycles=3 and max_steps=4 disagree"):
        pettingzoo.make("parallel", "vo_env/paper4-v0", max_cycles=3, max_steps=4)
    env = pettingzoo.make("parallel", "vo_env/paper4-v0", max_cycles=4, max_steps=4)
    assert env.scenario.max_steps == 4


def test_aec_registry_env_passes_the_api_test():
    from pettingzoo.test import api_test

    env = pettingzoo.make("aec", "vo_env/circle-v0", n_agents=3, max_cycles=20)
    api_test(env, num_cycles=20)


def test_unversioned_id_resolves_to_the_current_version():
    assert pettingzoo.spec("parallel", "vo_env/paper4").id == "vo_env/paper4-v0"


def test_aec_registry_env_checks_each_action_when_it_is_given():
    env = pettingzoo.make("aec", "vo_env/paper4-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action for 'agent_0' contains NaN"):
        env.step(np.array([np.nan, 0.0]))
    env.step(np.zeros(2))  # the bad action was not kept: the same agent acts again
