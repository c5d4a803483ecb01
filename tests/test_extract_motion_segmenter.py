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


def _stub_clip(hand):
    from tasks.extract.clip import ClipInput, Intrinsics

    height, width = 120, 160
    hands = None if hand is None else np.stack([hand, hand])
    return ClipInput(clip_id="stub", object_name="cup", frames=np.zeros((2, height, width, 3), np.uint8),
                     timestamps=np.array([0.0, 0.1]), intrinsics=Intrinsics(100.0, 100.0, 79.5, 59.5),
                     hand_masks=hands)


def test_motion_segmenter_prefers_the_component_the_hand_holds():
    """A big moving region at the image centre (a flow error on the far wall) loses to the small one touching the
    hand at the hand's depth; a hand-adjacent region far behind the hand loses to it too; hand pixels never count;
    without hand masks the centre rule decides."""
    height, width = 120, 160
    moving = np.zeros((height, width), bool)
    moving[40:80, 60:100] = True  # big, central, far
    moving[90:100, 20:30] = True  # small, right of the hand, at the hand's depth: the held object
    moving[10:20, 10:22] = True  # touches the hand's top, far behind it
    hand = np.zeros((height, width), bool)
    hand[20:100, 5:20] = True
    moving[hand] = True  # the hand moves too
    depth = np.full((2, height, width), 2.0, np.float32)
    depth[:, 20:100, 5:20] = 0.6  # the hand
    depth[:, 90:100, 20:30] = 0.65  # the held object
    segmenter = MotionSegmenter()
    segmenter.moving_pixels = lambda clip, depth: moving
    mask = segmenter.segment(_stub_clip(hand), depth)
    assert mask[95, 25] and not mask[60, 80] and not mask[15, 15] and not (mask & hand).any()
    assert 80 <= mask.sum() <= 100

    # No hand masks: the centre rule; an arm entering at the image border and the far room lose to a central
    # region at the arm's depth.
    moving = np.zeros((height, width), bool)
    moving[30:110, 0:30] = True  # the arm, at the border
    moving[5:35, 100:150] = True  # the room, far
    moving[50:70, 70:90] = True  # the object
    depth = np.full((2, height, width), 2.0, np.float32)
    depth[:, 30:110, 0:30] = depth[:, 50:70, 70:90] = 0.6
    mask = segmenter.segment(_stub_clip(None), depth)
    assert mask[60, 80] and not mask[60, 10] and not mask[20, 120]
