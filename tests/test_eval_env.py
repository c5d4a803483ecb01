"""The environment: spaces, layouts, control, and physical integrity (no passing through the table or gripper)."""
import numpy as np
import pytest

from eval_helpers import CLOSED, HOLD_AT, OPEN, grasp_in_air, hold_still, place_gripper
from tasks.evaluate.env import PickPlaceEnv
from tasks.evaluate.layout import footprint_radius
from tasks.evaluate.robot import FINGER_GEOMS
from tasks.evaluate.scene import SCENE_OBJECTS
from tasks.evaluate.task import TASKS, TASKS_BY_NAME
from tasks.scene.assets import OBJECTS


@pytest.fixture(scope="module")
def env():
    return PickPlaceEnv(TASKS_BY_NAME["onion-bowl"], render_observations=False)


def test_instructions_follow_the_paper_template():
    assert [t.instruction for t in TASKS] == [
        "Pick up the carrot and place it into the pot",
        "Pick up the carrot and place it into the bowl",
        "Pick up the onion and place it into the pot",
        "Pick up the onion and place it into the bowl",
    ]


def test_rendered_observation_and_spaces():
    rendered = PickPlaceEnv(TASKS[0], render_observations=True)
    obs, info = rendered.reset(seed=0)
    assert rendered.observation_space.contains(obs)
    assert obs["image"].shape == obs["wrist_image"].shape == (224, 224, 3)
    assert obs["image"].std() > 10  # a real picture, not a blank frame
    assert rendered.action_space.shape == (7,)
    assert info["instruction"] == "Pick up the carrot and place it into the pot"
    rendered.close()


def test_all_four_objects_at_random_non_overlapping_poses(env):
    layouts = []
    for seed in range(3):
        env.reset(seed=seed)
        poses = {name: env.object_pose(name)[0] for name in SCENE_OBJECTS}
        for a in SCENE_OBJECTS:
            # containers' origins are at their floor's underside, foods' at their centre
            assert -0.002 < poses[a][2] < OBJECTS[a].half_height + 0.003, f"{a} is not resting on the table"
            for b in SCENE_OBJECTS:
                if a < b:
                    gap = np.linalg.norm(poses[a][:2] - poses[b][:2]) - footprint_radius(a) - footprint_radius(b)
                    assert gap > 0.0, f"{a} and {b} overlap"
        layouts.append(np.concatenate([poses[n] for n in SCENE_OBJECTS]))
    assert np.linalg.norm(layouts[0] - layouts[1]) > 0.05 and np.linalg.norm(layouts[1] - layouts[2]) > 0.05


def test_delta_action_moves_the_end_effector(env):
    env.reset(seed=0)
    start = env.state()
    for _ in range(5):
        env.step(np.array([0.02, -0.01, 0.01, 0, 0, 0.1, OPEN], dtype=np.float32))
    moved = env.state() - start
    np.testing.assert_allclose(moved[:3], [0.1, -0.05, 0.05], atol=0.012)
    assert moved[5] == pytest.approx(0.5, abs=0.06)  # yaw
    assert env.state()[6] > 0.95  # open


def test_same_seed_same_layout_and_physics(env):
    def run():
        env.reset(seed=11)
        for _ in range(10):
            env.step(np.array([0.03, 0.02, -0.02, 0, 0, 0, CLOSED], dtype=np.float32))
        return env.data.qpos.copy()

    np.testing.assert_array_equal(run(), run())


def test_objects_cannot_pass_through_the_table(env):
    env.reset(seed=0)
    for food in ("carrot", "onion"):
        env.set_object_pose(food, (0.4 if food == "carrot" else 0.55, -0.45, 0.15))  # a free strip of table
    lowest = {food: np.inf for food in ("carrot", "onion")}
    for _ in range(15):
        hold_still(env, OPEN, 1)
        for food in lowest:
            lowest[food] = min(lowest[food], env.object_pose(food)[0][2])
    for food, z in lowest.items():
        assert z > OBJECTS[food].half_height - 0.003, f"{food} sank into the table (lowest centre z={z:.4f})"
        assert env.object_pose(food)[0][2] == pytest.approx(OBJECTS[food].half_height, abs=0.003)


def test_gripper_cannot_pass_through_the_table(env):
    env.reset(seed=0)
    for name, y in zip(SCENE_OBJECTS, (-0.5, -0.3, 0.3, 0.5)):  # clear the table in front of the robot
        env.set_object_pose(name, (0.85, y, OBJECTS[name].half_height + 0.002))
    place_gripper(env, (0.45, 0.0, 0.1), opening=CLOSED)
    for _ in range(15):  # keep pushing down
        env.step(np.array([0, 0, -0.05, 0, 0, 0, CLOSED], dtype=np.float32))
    pad_bottoms = [
        env.data.geom_xpos[env.model.geom(g).id][2] - env.model.geom_size[env.model.geom(g).id][2] for g in FINGER_GEOMS
    ]
    assert min(pad_bottoms) > -0.003, f"finger pads went through the table: {pad_bottoms}"


@pytest.mark.parametrize("food", ["carrot", "onion"])
def test_held_object_cannot_pass_through_the_fingers(env, food):
    env.reset(seed=0)
    grasp_in_air(env, food)
    hold_still(env, CLOSED, 10)  # full closing force for a second
    gap = 2 * env.gripper_opening() * 0.045
    width = 2 * (OBJECTS[food].size[0] if food == "carrot" else OBJECTS[food].size[1])
    assert gap == pytest.approx(width, abs=0.004), f"fingers closed to {gap:.4f} m on a {width:.3f} m {food}"
    assert np.linalg.norm(env.object_pose(food)[0] - HOLD_AT) < 0.03  # still held, not squeezed out


@pytest.mark.parametrize("food", ["carrot", "onion"])
def test_sweeping_gripper_pushes_objects_instead_of_passing_through(env, food):
    env.reset(seed=0)
    start = np.array([0.5, -0.45, OBJECTS[food].half_height])  # a free strip of table beside the layout region
    env.set_object_pose(food, start, yaw=np.pi / 2)
    place_gripper(env, (0.38, -0.45, 0.03), opening=CLOSED)
    food_body = env.model.body(food).id
    deepest = 0.0
    for _ in range(8):
        env.step(np.array([0.03, 0, 0, 0, 0, 0, CLOSED], dtype=np.float32))
        for contact in env.data.contact[: env.data.ncon]:
            bodies = {env.model.geom_bodyid[contact.geom1], env.model.geom_bodyid[contact.geom2]}
            if food_body in bodies and bodies & env.probe.gripper_bodies:
                deepest = min(deepest, contact.dist)
    assert env.object_pose(food)[0][0] - start[0] > 0.05, f"the {food} was not pushed"
    assert deepest > -0.004, f"gripper penetrated the {food} by {-deepest * 1000:.1f} mm"
