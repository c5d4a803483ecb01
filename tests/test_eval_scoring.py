"""The paper's scoring on constructed physical states, and the pure rule."""
import pytest

from eval_helpers import CLOSED, drop_into, grasp_in_air, hold_still
from tasks.evaluate.env import PickPlaceEnv
from tasks.evaluate.scoring import score_value
from tasks.evaluate.task import TASKS_BY_NAME


@pytest.fixture(scope="module")
def carrot_pot():
    return PickPlaceEnv(TASKS_BY_NAME["carrot-pot"], render_observations=False)


@pytest.mark.parametrize(
    "grasped, placed, expected", [(False, False, 0.0), (True, False, 0.5), (True, True, 1.0), (False, True, 0.0)]
)
def test_score_rule(grasped, placed, expected):
    assert score_value(grasped, placed) == expected


def test_nothing_done_scores_zero(carrot_pot):
    carrot_pot.reset(seed=1)
    info = hold_still(carrot_pot, CLOSED, 3)
    assert info["score"] == 0.0 and not info["grasped"] and not info["placed"]


def test_grasped_not_placed_scores_half(carrot_pot):
    carrot_pot.reset(seed=2)
    info = grasp_in_air(carrot_pot, "carrot")
    assert info["grasped"] and not info["placed"] and not info["wrong_object"]
    assert info["score"] == 0.5


def test_wrong_object_scores_zero(carrot_pot):
    carrot_pot.reset(seed=3)
    info = grasp_in_air(carrot_pot, "onion")
    assert info["wrong_object"] and not info["grasped"]
    assert info["score"] == 0.0


def test_placed_in_wrong_container_scores_half(carrot_pot):
    carrot_pot.reset(seed=4)
    grasp_in_air(carrot_pot, "carrot")
    info = drop_into(carrot_pot, "carrot", "bowl")
    assert info["grasped"] and info["wrong_container"] and not info["placed"]
    assert info["score"] == 0.5


def test_success_scores_one_and_terminates(carrot_pot):
    carrot_pot.reset(seed=5)
    grasp_in_air(carrot_pot, "carrot")
    info = drop_into(carrot_pot, "carrot", "pot")
    assert info["grasped"] and info["placed"] and not info["wrong_container"]
    assert info["score"] == 1.0
    assert carrot_pot.score.success


def test_pushed_in_without_grasp_scores_zero(carrot_pot):
    carrot_pot.reset(seed=6)
    info = drop_into(carrot_pot, "carrot", "pot")
    assert carrot_pot.score.final.inside["carrot"] == "pot"
    assert not info["grasped"] and info["score"] == 0.0
