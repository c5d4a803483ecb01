import numpy as np
import pytest

from tasks.camera.pinhole import backproject, project, sample_depth
from tasks.extract.camera_motion import (ColoredICPCameraMotion, ColoredICPParams, SlamCameraMotion, colored_icp,
                                         point_cloud)
from tasks.errors import MissingInputError, RegistrationError
from tasks.extract.track import Tracks
from tasks.geometry import rotation_angle_deg
from toy_scene import make_clip


@pytest.fixture(scope="module")
def head_motion_pair():
    """Two RGB-D frames of a static scene, the camera 3 cm and 4.4 degrees apart."""
    toy = make_clip(num_frames=2, size=(240, 320), object_translation=(0, 0, 0), object_rotation_deg=0.0, seed=4)
    clip = toy.clip
    true_motion = np.linalg.inv(clip.world_from_camera[0]) @ clip.world_from_camera[1]
    assert np.linalg.norm(true_motion[:3, 3]) > 0.02 and rotation_angle_deg(true_motion[:3, :3]) > 3.0
    return clip, true_motion


def _errors(estimate, truth):
    difference = np.linalg.inv(truth) @ estimate
    return np.linalg.norm(difference[:3, 3]), rotation_angle_deg(difference[:3, :3])


def test_colored_icp_recovers_a_known_camera_motion_from_rest(head_motion_pair):
    clip, true_motion = head_motion_pair
    params = ColoredICPParams()
    everything = np.ones(clip.depth.shape[1:], dtype=bool)
    source = point_cloud(clip.frames[1], clip.depth[1], everything, clip.intrinsics, params)
    target = point_cloud(clip.frames[0], clip.depth[0], everything, clip.intrinsics, params)
    estimate, fitness, rmse = colored_icp(source, target, np.eye(4), params)
    translation_error, rotation_error = _errors(estimate, true_motion)
    assert translation_error < 0.005 and rotation_error < 0.5, (translation_error, rotation_error)
    assert fitness > 0.8 and rmse < 0.02


def test_colored_icp_repeats_its_result_bit_for_bit(head_motion_pair):
    """Open3D's threaded sums gave the same registration 1e-16-1e-15 apart from call to call, and a rerun's rows
    differed; the same clouds must give the same transformation."""
    clip, _ = head_motion_pair
    params = ColoredICPParams()
    everything = np.ones(clip.depth.shape[1:], dtype=bool)
    source = point_cloud(clip.frames[1], clip.depth[1], everything, clip.intrinsics, params)
    target = point_cloud(clip.frames[0], clip.depth[0], everything, clip.intrinsics, params)
    first, *others = (colored_icp(source, target, np.eye(4), params)[0] for _ in range(6))
    assert all(np.array_equal(first, other) for other in others)


def test_colored_icp_backend_chains_to_the_start_frame_and_reports_diagnostics(head_motion_pair):
    clip, true_motion = head_motion_pair
    no_tracks = Tracks(np.zeros((2, 0, 2)), np.zeros((2, 0), dtype=bool))
    static = np.ones(clip.depth.shape, dtype=bool)
    motion = ColoredICPCameraMotion().estimate(clip, clip.depth, static, no_tracks)
    assert np.allclose(motion.start_from_camera[0], np.eye(4))
    assert max(_errors(motion.start_from_camera[1], true_motion)) < 0.5
    assert motion.fitness[0] == 1.0 and motion.fitness[1] > 0.8 and np.isfinite(motion.rmse).all()


def _tracked_background(clip, true_motion, count: int) -> Tracks:
    """`count` static points with depth in frame 1, followed exactly into frame 0 (as KLT on a textured scene)."""
    rng = np.random.default_rng(0)
    height, width = clip.depth.shape[1:]
    uv1 = np.stack([rng.uniform(20, width - 20, 4 * count), rng.uniform(20, height - 20, 4 * count)], axis=1)
    z1 = sample_depth(clip.depth[1], uv1)
    uv1 = uv1[np.isfinite(z1)]
    points0 = backproject(uv1, z1[np.isfinite(z1)], clip.intrinsics) @ true_motion[:3, :3].T + true_motion[:3, 3]
    uv0 = project(points0, clip.intrinsics)
    inside = np.isfinite(sample_depth(clip.depth[0], uv0))
    uv = np.stack([uv0[inside], uv1[inside]])[:, :count]
    return Tracks(uv, np.ones(uv.shape[:2], dtype=bool))


def test_enough_tracked_background_decides_without_icp_and_too_little_does_not(head_motion_pair):
    clip, true_motion = head_motion_pair
    static = np.ones(clip.depth.shape, dtype=bool)
    tracks = _tracked_background(clip, true_motion, 60)
    assert tracks.uv.shape[1] == 60
    tracked = ColoredICPCameraMotion(ColoredICPParams(icp_below_inliers=50)).estimate(clip, clip.depth, static, tracks)
    translation_error, rotation_error = _errors(tracked.start_from_camera[1], true_motion)
    assert translation_error < 0.002 and rotation_error < 0.2, (translation_error, rotation_error)
    assert np.isnan(tracked.fitness[1]) and tracked.rmse[1] < 0.005  # no ICP ran: its residual on the tracks
    refined = ColoredICPCameraMotion(ColoredICPParams(icp_below_inliers=61)).estimate(clip, clip.depth, static, tracks)
    assert refined.fitness[1] > 0.8  # 60 tracked points are too few at this floor: ICP ran
    assert max(_errors(refined.start_from_camera[1], true_motion)) < 0.5


def test_colored_icp_fails_loudly_without_enough_background(head_motion_pair):
    clip, _ = head_motion_pair
    almost_nothing = np.zeros(clip.depth.shape, dtype=bool)
    almost_nothing[:, :5, :5] = True
    no_tracks = Tracks(np.zeros((2, 0, 2)), np.zeros((2, 0), dtype=bool))
    with pytest.raises(RegistrationError, match="frame 0 has .* background points"):
        ColoredICPCameraMotion().estimate(clip, clip.depth, almost_nothing, no_tracks)


def test_colored_icp_rejects_a_pair_that_does_not_overlap(head_motion_pair):
    clip, _ = head_motion_pair
    wrong = clip.depth.copy()
    wrong[1] *= 1.5  # frame 1 now lies far behind frame 0: nothing corresponds within the radius
    no_tracks = Tracks(np.zeros((2, 0, 2)), np.zeros((2, 0), dtype=bool))
    with pytest.raises(RegistrationError, match="frame 1 to frame 0"):
        ColoredICPCameraMotion(ColoredICPParams(max_depth_m=50.0)).estimate(
            clip, wrong, np.ones(wrong.shape, dtype=bool), no_tracks)


def test_slam_backend_is_relative_to_the_start_frame(head_motion_pair):
    clip, true_motion = head_motion_pair
    motion = SlamCameraMotion().estimate(clip, clip.depth, None, None)
    assert np.allclose(motion.start_from_camera[1], true_motion) and np.isnan(motion.fitness).all()
    clip_without_poses = type(clip)(clip.clip_id, clip.object_name, clip.frames, clip.timestamps, clip.intrinsics)
    with pytest.raises(MissingInputError, match="world_from_camera"):
        SlamCameraMotion().estimate(clip_without_poses, clip.depth, None, None)
