import numpy as np
import pytest

from tasks.extract import ExtractConfig, build_backends, extract
from tasks.extract.errors import EmptyMaskError
from tasks.extract.geometry import rotation_angle_deg
from tasks.extract.segment import MotionSegmenter
from tasks.extract.toy_scene import make_clip


@pytest.fixture(scope="module")
def moving_object_clip():
    return make_clip(num_frames=20, size=(240, 320), seed=0)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_motion_segmenter_finds_the_moving_object_while_the_camera_moves(moving_object_clip):
    clip = moving_object_clip.clip
    assert np.abs(np.diff(clip.world_from_camera[:, :3, 3], axis=0)).sum() > 0.02  # the head does move
    mask = MotionSegmenter().segment(clip, clip.depth)
    static_box = ~clip.masks[0] & (clip.depth[0] < np.median(clip.depth[0]) - 0.05)
    assert _iou(mask, clip.masks[0]) > 0.5
    assert (mask & static_box).sum() < 0.05 * mask.sum()  # the static box moves only with the camera


def test_motion_segmenter_pipeline_recovers_the_trajectory(moving_object_clip):
    extraction = extract(moving_object_clip.clip, build_backends(ExtractConfig(segmenter="motion",
                                                                               camera_motion="slam")))
    position = np.linalg.norm(extraction.positions - moving_object_clip.start_positions, axis=1)
    rotation = [rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, moving_object_clip.start_rotations)]
    assert np.median(position) <= 0.02 and np.median(rotation) <= 3.0
    assert extraction.row()["backends"]["segmenter"] == "motion"


def test_nothing_moving_is_an_empty_mask():
    still = make_clip(num_frames=6, size=(120, 160), object_translation=(0, 0, 0), object_rotation_deg=0.0, seed=2)
    with pytest.raises(EmptyMaskError):
        extract(still.clip, build_backends(ExtractConfig(segmenter="motion", camera_motion="slam")))
