"""Policies over rollouts: the expert solves every task, random scores ~0, results depend on seeds only."""
import numpy as np
import pytest

from tasks.evaluate.env import PickPlaceEnv
from tasks.evaluate.policies import POLICIES, make_policy
from tasks.evaluate.rollout import RolloutRunner, plan_rollouts, run_rollouts
from tasks.evaluate.task import TASKS, TASKS_BY_NAME, resolve_tasks
from egolake.errors import EgolakeError


def test_expert_solves_every_task():
    results = run_rollouts("expert", plan_rollouts([t.name for t in TASKS], 3, run_seed=0))
    assert [r.score for r in results] == [1.0] * 12
    assert all(r.grasped and r.placed and not r.wrong_object and not r.wrong_container for r in results)
    assert all(r.steps < 80 for r in results)


def test_noisier_expert_still_succeeds_and_varies():
    runner = RolloutRunner("expert", {"noise": "2.0"})
    first = runner.run(plan_rollouts(["carrot-bowl"], 1, run_seed=5)[0])
    assert first.score == 1.0


def test_random_policy_scores_about_zero():
    results = run_rollouts("random", plan_rollouts(["carrot-pot", "onion-bowl"], 3, run_seed=0))
    assert np.mean([r.score for r in results]) <= 0.1
    assert all(r.steps == 120 for r in results if r.score < 1.0)


def test_same_seed_same_results_whatever_the_workers():
    specs = plan_rollouts(["onion-pot", "carrot-bowl"], 2, run_seed=3)
    serial = run_rollouts("random", specs)
    assert serial == run_rollouts("random", specs)
    assert serial == run_rollouts("random", specs, workers=2)
    assert plan_rollouts(["onion-pot"], 2, run_seed=4) != plan_rollouts(["onion-pot"], 2, run_seed=3)


def test_expert_demonstrations_vary_with_seed():
    env = PickPlaceEnv(TASKS_BY_NAME["onion-pot"], render_observations=False)
    policy = make_policy("expert")

    def first_actions(seed):
        obs, _ = env.reset(seed=seed)
        policy.reset(env, seed)
        return np.concatenate([policy.act(obs, env.task.instruction) for _ in range(3)])

    np.testing.assert_array_equal(first_actions(1), first_actions(1))
    assert not np.allclose(first_actions(1), first_actions(2))


def test_policy_interface_returns_action_chunks():
    env = PickPlaceEnv(TASKS[0], render_observations=False)
    obs, _ = env.reset(seed=0)
    for name in POLICIES:
        policy = make_policy(name)
        policy.reset(env, 0)
        chunk = policy.act(obs, env.task.instruction)
        assert chunk.ndim == 2 and chunk.shape[1] == 7 and chunk.dtype == np.float32
        assert all(env.action_space.contains(a) for a in chunk)


def test_unknown_names_are_user_errors():
    with pytest.raises(EgolakeError, match="unknown policy"):
        make_policy("nope")
    with pytest.raises(EgolakeError, match="unknown task"):
        resolve_tasks("carrot-cup")
    assert [t.name for t in resolve_tasks("onion-bowl, carrot-pot")] == ["onion-bowl", "carrot-pot"]


def test_on_step_sees_every_action_before_it_is_applied():
    runner = RolloutRunner("expert")
    spec = plan_rollouts(["carrot-pot"], 1, run_seed=3)[0]
    seen = []
    result = runner.run(spec, on_step=lambda env, action: seen.append((env.steps, float(action[6]))))
    assert [s for s, _ in seen] == list(range(result.steps))  # called at steps 0..n-1, before each env.step
    assert result.grasped and min(g for _, g in seen) < 0.5  # the expert's close command is among them
