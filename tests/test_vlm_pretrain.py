"""The sim-pretrained VLM at the tiny preset: labelled views of the scenes, a tower that learns them, a saved folder
that a new expert loads frozen and trains on, and a checkpoint that refers to it."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policy_helpers import make_dataset
from tasks.evaluate.env import PickPlaceEnv
from tasks.evaluate.task import resolve_tasks
from tasks.policy import checkpoint as ckpt_io
from tasks.policy.model import VLM_RECORD, load_vlm
from tasks.policy.train import TrainConfig, train
from tasks.scene.assets import ALL_OBJECTS
from tasks.vlm.pretrain import SpatialSoftmax, VisionPretrainConfig, grounding_targets, pretrain_vision
from tasks.vlm.scene_views import (BACKGROUND, CLASSES, FREE_ARM_REACHED, FREE_ARM_REGION, ROBOT, _Segmenter,
                                   move_arm_anywhere, patch_labels, render_views)


def test_segmentation_names_the_objects_the_robot_and_background():
    task = resolve_tasks("carrot-pot")[0]
    env = PickPlaceEnv(task, image_size=64)
    env.reset(seed=3)
    segment = _Segmenter(env)
    seen = {CLASSES[c] for c in np.unique(segment(env, "image"))}
    segment.renderer.close()
    env.close()
    assert {"background", "robot", task.food, task.container} <= seen
    assert seen <= {"background", "robot", *ALL_OBJECTS}


def test_patch_labels_pool_the_shares_and_positions_of_each_patch():
    pixels = np.zeros((5, 5), dtype=np.int64)  # pixel centres at x, y = -1, -0.5, 0, 0.5, 1
    pixels[:2, :2] = ROBOT
    pixels[4, 4] = ROBOT
    labels = patch_labels(pixels, grid=1)
    assert labels.shape == (1, 3, len(CLASSES))
    share, x, y = labels[0, :, ROBOT]
    assert share == pytest.approx(5 / 25)
    assert x == pytest.approx((2 * -1 + 2 * -0.5 + 1) / 5) and y == pytest.approx(x)
    assert labels[0, 0, BACKGROUND] == pytest.approx(20 / 25)
    assert labels[0, 1:, 3].tolist() == [0.0, 0.0]  # an absent class: no position
    quarters = patch_labels(np.where(np.arange(4)[None, :] >= 2, ROBOT, BACKGROUND).repeat(4, 0), grid=2)
    np.testing.assert_allclose(quarters[:, 0, ROBOT], [0.0, 1.0, 0.0, 1.0])  # row-major: the right column's
    np.testing.assert_allclose(quarters[[1, 3], 1, ROBOT], (1 / 3 + 1) / 2)  # x of the pixels at 1/3 and 1
    np.testing.assert_allclose(quarters[[1, 3], 2, ROBOT], [-2 / 3, 2 / 3])  # y of rows -1, -1/3 and 1/3, 1


def test_views_at_random_steps_are_those_steps_of_the_same_episodes():
    tasks = resolve_tasks("carrot-pot")
    every = render_views(tasks, 2, seed=5, image_size=32, grid=2)
    drawn = render_views(tasks, 2, seed=5, image_size=32, grid=2, views_per_episode=3)
    assert np.all(every.step % 2 == 0) and every.step.max() > 20  # whole episodes, every other step
    assert sorted(set(drawn.episode_index.tolist())) == [0, 1]
    assert all(1 <= np.sum(drawn.episode_index == e) <= 3 for e in (0, 1))
    assert np.all(np.diff(drawn.step[drawn.episode_index == 0]) > 0)
    checked = 0
    for row, (episode, step) in enumerate(zip(drawn.episode_index, drawn.step)):
        if step % 2 or step > every.step[every.episode_index == episode].max():
            continue  # not a view of the every-other-step run
        same = np.flatnonzero((every.episode_index == episode) & (every.step == step))
        assert len(same) == 1  # the same layout and expert: a drawn step looks as that step did
        np.testing.assert_array_equal(drawn.images[row], every.images[same[0]])
        np.testing.assert_array_equal(drawn.labels[row], every.labels[same[0]])
        checked += 1
    assert checked >= 3
    again = render_views(tasks, 2, seed=5, image_size=32, grid=2, views_per_episode=3)
    np.testing.assert_array_equal(again.step, drawn.step)


def test_a_free_arm_is_put_anywhere_over_the_table_pointing_down():
    env = PickPlaceEnv(resolve_tasks("onion-bowl")[0], render_observations=False)
    env.reset(seed=3)
    objects_before = {name: env.object_pose(name)[0] for name in (env.task.food, env.task.container)}
    _, home = env.ee_pose()
    rng = np.random.default_rng(0)
    reached = []
    for _ in range(12):
        move_arm_anywhere(env, rng)
        position, mat = env.ee_pose()
        reached.append(position)
        assert all(low - FREE_ARM_REACHED <= x <= high + FREE_ARM_REACHED
                   for x, (low, high) in zip(position, FREE_ARM_REGION))
        assert mat[:, 2] @ home[:, 2] > 0.95  # the gripper's axis points down, as at home and when it grasps
    reached = np.array(reached)
    assert np.ptp(reached[:, 0]) > 0.25 and np.ptp(reached[:, 1]) > 0.4  # spread over the table, not one pose
    for name, position in objects_before.items():  # kinematics only: nothing was stepped or pushed
        np.testing.assert_allclose(env.object_pose(name)[0], position, atol=1e-6)
    env.close()


def test_free_arm_layouts_are_seen_at_their_start_and_the_others_as_before():
    tasks = resolve_tasks("carrot-pot")
    expert = render_views(tasks, 6, seed=5, image_size=32, grid=2, views_per_episode=2)
    mixed = render_views(tasks, 6, seed=5, image_size=32, grid=2, views_per_episode=2, free_arm_share=0.5)
    free = [e for e in range(6) if np.all(mixed.step[mixed.episode_index == e] == 0)
            and np.sum(mixed.episode_index == e) == 2]
    assert 1 <= len(free) <= 5
    for episode in range(6):
        rows = np.flatnonzero(mixed.episode_index == episode)
        if episode in free:  # two poses of the arm in one layout: the robot's pixels moved, the layout did not
            robot = mixed.labels[rows][:, 0, :, 0, ROBOT]
            assert not np.allclose(robot[0], robot[1])
            continue
        before = np.flatnonzero(expert.episode_index == episode)
        np.testing.assert_array_equal(mixed.step[rows], expert.step[before])
        np.testing.assert_array_equal(mixed.images[rows], expert.images[before])
    with pytest.raises(ValueError, match="views_per_episode"):
        render_views(tasks, 1, seed=5, image_size=32, grid=2, free_arm_share=0.5)


@pytest.fixture(scope="module")
def tiny_vlm(tmp_path_factory):
    out = tmp_path_factory.mktemp("vlm") / "tiny-vlm"
    cfg = VisionPretrainConfig(preset="tiny", suite="aloha", episodes_per_task=1, locate=True, steps=60, batch=16,
                               lr=3e-3)
    return out, pretrain_vision(cfg, out)


def test_pretraining_learns_the_views_and_saves_a_loadable_vlm(tiny_vlm):
    out, result = tiny_vlm
    assert result.episodes == 4 and result.views > 25  # moments every 2 steps of four expert episodes
    first, last = result.val_loss[0], result.val_loss[-1]
    (_, first_class, first_position, first_grounding, first_locating) = first
    (_, last_class, last_position, last_grounding, last_locating) = last
    assert last_class < 0.5 * first_class  # from a random tower's guess towards the labels' own entropy
    assert last_class > result.label_entropy - 1e-6
    assert last_position < first_position and result.position_rms < 0.5
    assert last_grounding < first_grounding
    assert 0 < last_locating < first_locating
    assert not (out.parent / "tiny-vlm.partial").exists()
    record = json.loads((out / VLM_RECORD).read_text())
    assert record["tokenizer"] == "bytes" and record["classes"] == list(CLASSES)
    assert record["settings"]["steps"] == 60
    vlm = load_vlm(str(out))
    assert vlm.config.vision_config.image_size == 32  # the tiny preset's tower
    with pytest.raises(Exception, match="exists"):
        pretrain_vision(VisionPretrainConfig(preset="tiny", episodes_per_task=1, steps=1), out)


def test_tower_steps_train_the_tower_alone_and_leave_the_language_model_as_initialized(tmp_path):
    from dataclasses import replace

    from tasks.policy.config import preset
    from tasks.policy.model import Pi0

    out = tmp_path / "tower-vlm"
    result = pretrain_vision(VisionPretrainConfig(preset="tiny", suite="aloha", episodes_per_task=1,
                                                  views_per_episode=2, locate=True, tower_steps=3, steps=0, batch=4,
                                                  lr=3e-3), out)
    assert [row[0] for row in result.val_loss] == [0, 1, 2, 3]
    torch.manual_seed(0)  # the seed pretrain_vision initializes its model with
    initial = Pi0(replace(preset("tiny"), train_vision=True)).vlm.model
    trained = load_vlm(str(out)).model
    lm_before, lm_after = initial.language_model.state_dict(), trained.language_model.state_dict()
    assert lm_before.keys() == lm_after.keys()
    assert all(torch.equal(lm_before[key], lm_after[key]) for key in lm_before)
    tower_before, tower_after = initial.vision_tower.state_dict(), trained.vision_tower.state_dict()
    assert sum(not torch.equal(tower_before[key], tower_after[key]) for key in tower_before) > len(tower_before) // 2


def test_vlm_pretrain_refuses_negative_tower_steps_before_rendering_anything(tmp_path, capsys):
    from egolake.cli import main

    out = tmp_path / "vlm"
    assert main(["vlm-pretrain", "--out", str(out), "--preset", "tiny", "--tower-steps", "-2"]) == 2
    assert "--tower-steps must be 0 (the default) or more" in capsys.readouterr().err.replace("\n", " ")
    assert not out.exists() and not (tmp_path / "vlm.partial").exists()


def test_the_spatial_softmax_reads_the_token_that_stands_out_and_its_offset():
    readout = SpatialSoftmax(width=2, grid=2, objects=1)
    with torch.no_grad():
        readout.head.weight.zero_()
        readout.head.bias.zero_()
        readout.head.weight[0, 0] = 30.0  # the logit: feature 0
        readout.head.weight[1, 1] = 1.0  # the x offset: tanh(feature 1) half-patches
    tokens = torch.zeros(1, 4, 2)
    tokens[0, 3] = torch.tensor([1.0, float(np.arctanh(0.5))])  # row-major: token 3 is the bottom-right patch
    np.testing.assert_allclose(readout.centres.tolist(), [[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]])
    np.testing.assert_allclose(readout(tokens)[0, 0].detach().numpy(), [0.75, 0.5], atol=1e-6)


def test_grounding_targets_are_where_the_named_objects_show():
    labels = torch.zeros(1, 2, 4, 3, len(CLASSES))  # one moment, two cameras, 2x2 patches
    carrot, pot = CLASSES.index("carrot"), CLASSES.index("pot")
    labels[0, 0, 1, :, carrot] = torch.tensor([0.5, 0.2, -0.4])  # camera 0: the carrot in patch 1 only
    labels[0, 0, 3, :, carrot] = torch.tensor([0.5, 0.6, 0.0])  # and patch 3, equally
    labels[0, 1, 2, :, pot] = torch.tensor([1.0, -0.5, 0.5])  # camera 1 sees only the pot
    xy, visible = grounding_targets(labels, torch.tensor([[carrot, pot]]))
    assert visible.tolist() == [[[True, False], [False, True]]]
    np.testing.assert_allclose(xy[0, 0, 0], [0.4, -0.2])  # the share-weighted mean of the two patches
    np.testing.assert_allclose(xy[0, 1, 1], [-0.5, 0.5])


def test_a_new_expert_trains_on_the_frozen_vlm(tiny_vlm, tmp_path):
    out, _ = tiny_vlm
    data = make_dataset(tmp_path / "demos", episodes=3, frames=10, cameras=2, state_dim=7, action_dim=7)
    result = train(TrainConfig(data=[str(data)], out=str(tmp_path / "run"), preset="tiny", vlm=str(out), steps=4,
                               batch=4, lr=1e-3, workers=0, chunk=6))
    checkpoint = result.checkpoints[-1]
    model, saved = ckpt_io.load_model(checkpoint.path)
    assert saved.config.vlm_path == str(out) and saved.config.tokenizer == "bytes"
    assert not (checkpoint.path / "vlm").exists()  # the checkpoint refers to the VLM folder, it does not copy it
    frozen = load_vlm(str(out)).state_dict()
    for name, value in model.vlm.state_dict().items():
        assert torch.equal(value, frozen[name]), name  # post-training left the VLM as it was saved
    with pytest.raises(Exception, match="brings its own VLM"):
        train(TrainConfig(data=[str(data)], out=str(tmp_path / "again"), init=str(checkpoint.path), vlm=str(out),
                          steps=1, batch=4, workers=0))


def test_a_finer_grid_is_the_vlms_own_and_its_policies_train_on_it(tmp_path):
    from egolake.errors import EgolakeError

    out = tmp_path / "fine-vlm"
    result = pretrain_vision(VisionPretrainConfig(preset="tiny", suite="aloha", episodes_per_task=2,
                                                  views_per_episode=2, patch_size=4, steps=2, batch=4), out)
    assert 8 <= result.views <= 16  # 1-2 views of each of 2 episodes of the four tasks
    vision = load_vlm(str(out)).config.vision_config
    assert (vision.image_size, vision.patch_size) == (32, 4)  # 64 patches per image, the preset's 8 has 16
    data = make_dataset(tmp_path / "demos", episodes=2, frames=8, cameras=2, state_dim=7, action_dim=7)
    trained = train(TrainConfig(data=[str(data)], out=str(tmp_path / "run"), preset="tiny", vlm=str(out), steps=2,
                                batch=4, lr=1e-3, workers=0, chunk=6))
    model, saved = ckpt_io.load_model(trained.checkpoints[-1].path)
    assert saved.config.vision.patch_size == 4 and saved.config.vision.tokens_per_image == 64
    with pytest.raises(EgolakeError, match="not a multiple of the patch size 5"):
        pretrain_vision(VisionPretrainConfig(preset="tiny", episodes_per_task=1, patch_size=5, steps=1),
                        tmp_path / "odd")


def test_a_conv_stem_vlm_is_pretrained_saved_and_kept_by_the_policies_on_it(tmp_path):
    from tasks.policy.model import ConvStem

    out = tmp_path / "conv-vlm"
    pretrain_vision(VisionPretrainConfig(preset="tiny", suite="aloha", episodes_per_task=1, views_per_episode=2,
                                         stem="conv", steps=2, batch=4), out)
    vlm = load_vlm(str(out))
    stem = vlm.model.vision_tower.vision_model.embeddings.patch_embedding
    assert isinstance(stem, ConvStem) and json.loads((out / VLM_RECORD).read_text())["settings"]["stem"] == "conv"
    data = make_dataset(tmp_path / "demos", episodes=2, frames=8, cameras=2, state_dim=7, action_dim=7)
    trained = train(TrainConfig(data=[str(data)], out=str(tmp_path / "run"), preset="tiny", vlm=str(out), steps=2,
                                batch=4, lr=1e-3, workers=0, chunk=6))
    model, saved = ckpt_io.load_model(trained.checkpoints[-1].path)
    assert saved.config.vision.stem == "conv"
    policy_stem = model.vlm.model.vision_tower.vision_model.embeddings.patch_embedding
    assert all(torch.equal(a, b) for a, b in zip(policy_stem.state_dict().values(), stem.state_dict().values()))


def test_a_broken_vlm_record_names_its_file_and_field(tiny_vlm, tmp_path):
    import shutil

    from egolake.errors import EgolakeError
    from tasks.policy.model import saved_tokenizer

    out, _ = tiny_vlm
    broken = tmp_path / "broken-vlm"
    shutil.copytree(out, broken)
    (broken / VLM_RECORD).write_text('{"classes": []}')
    with pytest.raises(EgolakeError, match=r"egolake_vlm\.json: field 'tokenizer'"):
        saved_tokenizer(str(broken))
    (broken / VLM_RECORD).write_text("{not json")
    with pytest.raises(EgolakeError, match="field 'tokenizer' unreadable"):
        saved_tokenizer(str(broken))
    assert saved_tokenizer(str(out)) == "bytes"
