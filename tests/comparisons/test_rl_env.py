"""The RL environments of comparisons.rl: API conformance, determinism, what an agent hears."""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium")  # (a test dependency: listed in the test extra, so CI runs these)
pytest.importorskip("pettingzoo")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from pettingzoo.test import parallel_api_test  # noqa: E402

from comparisons.methods import build_method  # noqa: E402
from comparisons.rl import ObservationLayout, RewardConfig, RewardError, make_env, make_single_env  # noqa: E402
from comparisons.rl.observation import build_observations  # noqa: E402
from fieldctl.scenario import load_scenario  # noqa: E402
from fieldctl.simulator import simulate  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # examples/policies.py, as the policy method imports it from the repository root
    sys.path.insert(0, str(ROOT))
from examples.policies import towards_goal  # noqa: E402


def short(name: str, t_max: float = 8.0):
    return load_scenario(name).with_overrides(simulation={"t_max": t_max})


def test_parallel_api(capsys):
    env = make_env(short("circle-4"), seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a PettingZoo warning (an agent given a dead agent's dict ...) fails
        parallel_api_test(env, num_cycles=200)
    assert "Passed Parallel API test" in capsys.readouterr().out


def test_parallel_api_with_the_shield_reports_interventions():
    env = make_env(short("circle-4", 4.0), shield=True, seed=0)
    parallel_api_test(env, num_cycles=100)
    env = make_env(short("circle-16", 4.0), shield=True, seed=0)
    obs, infos = env.reset()
    # everyone turns hard south at once: the shield acts (the load-factor row, close neighbours)
    seen = []
    for _ in range(20):
        obs, rew, term, trunc, infos = env.step({a: np.array([0.0, -20.0, 0.0]) for a in obs})
        seen += [(i["intervened"], i["change_norm"]) for i in infos.values()]
    assert all(set(i) >= {"intervened", "change_norm", "arrived", "lost", "reward_terms"} for i in infos.values())
    assert any(flag for flag, _ in seen)
    assert all(c >= 0 for _, c in seen) and all(c > 0 for flag, c in seen if flag)
    assert all(c == 0 for flag, c in seen if not flag)


def test_gymnasium_wrapper_passes_check_env():
    env = make_single_env(short("circle-4"), agent=2, method="field+cbf", shield=True)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, r, term, trunc, info = env.step(np.zeros(3, np.float32))
    assert isinstance(r, float) and {"intervened", "change_norm"} <= set(info)


def test_single_agent_episode_ends_when_the_learner_arrives():
    env = make_single_env("circle-4", agent=0, method="field")
    obs, _ = env.reset(seed=0)
    for _ in range(4000):
        obs, r, term, trunc, info = env.step(towards_goal(obs[None])[0])
        if term or trunc:
            break
    assert term and not trunc and info["arrived"]


def rollout(env, seed, steps=80):
    rng = np.random.default_rng(7)
    obs, _ = env.reset(seed=seed)
    out = [np.stack([obs[a] for a in env.agents])]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: rng.uniform(-20, 20, 3) for a in env.agents}
        obs, rew, _, _, _ = env.step(acts)
        out.append(np.concatenate([np.stack(list(obs.values())), np.array(list(rew.values()))[:, None]], axis=1))
    return out


def test_reset_with_a_seed_is_deterministic():
    env_a, env_b = make_env("circle-8+drop30"), make_env("circle-8+drop30")
    a, b = rollout(env_a, 3), rollout(env_b, 3)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    again = rollout(env_a, 3)
    assert all(np.array_equal(x, y) for x, y in zip(a, again))
    other = rollout(env_a, 4)
    assert not np.array_equal(a[0], other[0])  # another seed, another initial jitter
    # reset() without a seed after reset(seed=s): drawn from s, so repeatable too
    env_a.reset(seed=5)
    first, _ = env_a.reset()
    env_b.reset(seed=5)
    second, _ = env_b.reset()
    assert np.array_equal(first["uav_0"], second["uav_0"])


def neighbour_slots(env):
    """The env's own builder, with the UAV index in each slot."""
    obs, ids = build_observations(env.swarm.view, env.layout, return_ids=True)
    k = env.layout.k_neighbours
    return obs[:, env.layout.neighbours].reshape(len(obs), k, 8), ids


def test_observation_is_the_heard_state_under_latency_not_the_true_state():
    env = make_env("circle-16+latency0.5", seed=0)  # every message 10 steps old
    obs, _ = env.reset()
    lag = int(round(0.5 / env.swarm.dt))
    truth = [env.swarm.state.copy()]
    for _ in range(40):
        obs, *_ = env.step({a: towards_goal(o[None])[0] for a, o in obs.items()})
        truth.append(env.swarm.state.copy())
    nb, ids = neighbour_slots(env)
    row = np.stack([obs[a] for a in env.possible_agents])
    assert np.array_equal(row[:, env.layout.neighbours].reshape(nb.shape), nb)  # the observation itself
    i, s = np.nonzero(ids >= 0)
    assert len(i) > 0
    j = ids[i, s]
    now, then = truth[-1], truth[-1 - lag]
    heard_rel = then[j, :3] - now[i, :3]
    np.testing.assert_allclose(nb[i, s, 0:3], heard_rel, atol=2e-3)
    np.testing.assert_allclose(nb[i, s, 6], 0.5, atol=1e-6)  # the age of the message
    true_rel = now[j, :3] - now[i, :3]
    # 10 steps at some 15 m/s: the true neighbour is metres away from where it was heard
    assert np.all(np.linalg.norm(nb[i, s, 0:3] - true_rel, axis=1) > 1.0)


def test_observation_under_drops_carries_the_last_heard_message():
    env = make_env("circle-16+drop60", seed=1)
    obs, _ = env.reset()
    truth = [env.swarm.state.copy()]
    checked = 0
    for _ in range(30):
        obs, *_ = env.step({a: towards_goal(o[None])[0] for a, o in obs.items()})
        truth.append(env.swarm.state.copy())
        nb, ids = neighbour_slots(env)
        i, s = np.nonzero((ids >= 0) & (nb[..., 6] > 0))  # carried messages: age > 0
        for a, b in zip(i, s):
            j, back = ids[a, b], int(round(nb[a, b, 6] / env.swarm.dt))
            np.testing.assert_allclose(nb[a, b, 0:3], truth[-1 - back][j, :3] - truth[-1][a, :3], atol=2e-3)
            assert np.linalg.norm(nb[a, b, 0:3] - (truth[-1][j, :3] - truth[-1][a, :3])) > 0.1
            checked += 1
    assert checked > 20


def test_env_flies_exactly_as_the_simulator_flies_the_policy_method():
    sc = load_scenario("circle-8").with_overrides(methods={"policy": {"callable": "examples.policies:towards_goal"}})
    controller, _ = build_method("policy", sc, 0)
    log = simulate(sc, controller, seed=2, method="policy")
    env = make_env(sc)
    obs, _ = env.reset(seed=2)
    while env.agents:
        obs, *_ = env.step(dict(zip(obs, towards_goal(np.stack(list(obs.values()))))))
    assert env.swarm.step_index == log.steps
    np.testing.assert_array_equal(env.swarm.arrival_time, log.arrival_time)
    np.testing.assert_allclose(env.swarm.state, log.states[-1], rtol=0, atol=1e-9)


def test_agents_leave_when_lost():
    env = make_env("circle-4+lose1", seed=0)
    obs, _ = env.reset()
    gone = {}
    while env.agents:
        obs, rew, term, trunc, infos = env.step({a: towards_goal(o[None])[0] for a, o in obs.items()})
        gone.update({a: infos[a] for a, t in term.items() if t})
    assert gone["uav_0"]["lost"] and not gone["uav_0"]["arrived"]
    assert all(gone[a]["arrived"] for a in ("uav_1", "uav_2", "uav_3"))


def test_reward_config_is_validated():
    assert RewardConfig().progress == 0.1
    with pytest.raises(RewardError, match=r"reward\.separation: must be a finite number >= 0"):
        RewardConfig(separation=-1.0)
    with pytest.raises(RewardError, match=r"reward\.progres: unknown term"):
        make_env("circle-4", reward={"progres": 1.0})
    env = make_env(short("circle-4"), reward={"progress": 0.0, "arrival": 0.0, "time": 1.0})
    obs, _ = env.reset(seed=0)
    _, rew, *_ = env.step({a: np.array([15.0, 0.0, 0.0]) for a in env.agents})
    assert all(r == pytest.approx(-1.0) for r in rew.values())


def test_observation_layout_and_spaces():
    layout = ObservationLayout(3, 2)
    assert layout.size == 14 + 24 + 16 == len(layout.column_names())
    env = make_env("paper-exp3", k_neighbours=3, k_obstacles=2, seed=0)
    obs, _ = env.reset()
    space = env.observation_space("uav_0")
    assert space.shape == (layout.size,) and space is env.observation_space("uav_0")
    rows = np.stack(list(obs.values()))
    assert rows.dtype == np.float32 and all(space.contains(o) for o in obs.values())
    assert env.action_space("uav_0").shape == (3,)
    ob = rows[:, layout.obstacles].reshape(len(rows), 2, 8)
    # a sensed obstacle slot: valid, its distance within the sensing range, the vector that long
    valid = ob[..., 7] == 1
    np.testing.assert_allclose(np.linalg.norm(ob[valid][:, 0:3], axis=1), np.abs(ob[valid][:, 3]), rtol=1e-5)
    assert np.all(ob[~valid] == 0)
    with pytest.raises(ValueError, match="k_neighbours: must be a whole number"):
        make_env("circle-4", k_neighbours=-1)


def test_stepper_flies_a_filtered_method_under_faults_exactly_as_the_simulator():
    # the stepper drives the simulator's own stepping core (fieldctl.simulator.Flight): the same
    # states, arrivals and filter changes as a field+cbf run, with drops, latency, noise and a loss
    from comparisons.rl.swarm import SwarmStepper

    sc = short("circle-8+drop30+latency0.5+noise0.5+lose2", 6.0)
    controller, flt = build_method("field+cbf", sc, 0)
    log = simulate(sc, controller, flt, seed=1, method="field+cbf")
    controller, flt = build_method("field+cbf", sc, 0)
    sw = SwarmStepper(sc, flt)
    view = sw.reset(1)
    controller.reset(sc, sw.rng)
    states, changes = [sw.state], []
    while not sw.done:
        view = sw.step(controller.command(view))
        states.append(sw.state)
        changes.append(sw.change)
    assert sw.step_index == log.steps
    np.testing.assert_array_equal(np.stack(states)[::sc.simulation.log_every], log.states)
    np.testing.assert_array_equal(np.stack(changes), log.filter_reports["change"])
    np.testing.assert_array_equal(sw.removal_time, log.removal_time)
    np.testing.assert_array_equal(sw.arrival_time, log.arrival_time)
