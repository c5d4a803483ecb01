"""Episode frames: nearest video frame per trajectory timestamp, undistortion like the trajectory, square crop."""
from __future__ import annotations

import numpy as np
import pytest

from egolake.errors import InputError
from export_helpers import HEIGHT, VIDEO_FPS, WIDTH, background_level, clip_row, episode_row, write_video
from tasks.camera.undistort import Undistorter
from tasks.export.frames import episode_frames, iter_episode_frames, nearest, square, undistorter
from tasks.video.decode import VideoWindows

# an equidistant fisheye (no distortion terms) centred in the 64x48 frame
FISHEYE = {"fx": None, "fy": None, "cx": None, "cy": None, "model": "fisheye624",
           "params": [40.0, (WIDTH - 1) / 2, (HEIGHT - 1) / 2] + [0.0] * 12}


def test_nearest_picks_the_closest_decoded_frame_and_rejects_gaps():
    decoded = np.arange(10) / 30.0
    assert nearest(decoded, [0.0, 0.034, 0.049, 0.3], 30.0, "e").tolist() == [0, 1, 1, 9]
    with pytest.raises(InputError, match=r"episodes, record e, field 'timestamps'.*t=0\.4000"):
        nearest(decoded, [0.4], 30.0, "e")


def test_square_centre_crops_then_resizes():
    frame = np.zeros((48, 64, 3), dtype=np.uint8)
    frame[:, 8:56] = 200  # the centred 48x48 square
    out = square(frame, 224)
    assert out.shape == (224, 224, 3) and out.min() == 200


def test_episode_frames_follow_the_timestamps(tmp_path):
    clip = clip_row(write_video(tmp_path / "v.mp4"), "a", 0.2, 0.9)
    episode = episode_row(clip, 9)
    with VideoWindows(clip["video_uri"], clip["fps"]) as windows:
        frames = episode_frames(windows, clip, episode, undistorter(clip))
    assert frames.shape == (9, HEIGHT, WIDTH, 3)
    levels = [int(np.median(f[-5:, -5:])) for f in frames]
    expected = [background_level(round(t * VIDEO_FPS)) for t in episode["timestamps"]]
    assert np.abs(np.subtract(levels, expected)).max() <= 1


def test_fisheye_clips_are_undistorted_like_the_trajectory(tmp_path):
    clip = clip_row(write_video(tmp_path / "v.mp4"), "a", 0.0, 0.5, intrinsics=FISHEYE)
    episode = episode_row(clip, 3)
    [(_, frames)] = list(iter_episode_frames([episode], {clip["clip_id"]: clip}))
    with VideoWindows(clip["video_uri"], clip["fps"]) as windows:
        raw, _, _ = windows.window(0.0, 0.0)
    expected = Undistorter(FISHEYE["params"], WIDTH, HEIGHT).rgb(raw[0])
    np.testing.assert_array_equal(frames[0], expected)
    assert not np.array_equal(frames[0], raw[0])


def test_bad_fisheye_parameters_name_the_clip_and_field(tmp_path):
    clip = clip_row(tmp_path / "v.mp4", "a", 0.0, 0.5, intrinsics={**FISHEYE, "params": [1.0, 2.0]})
    with pytest.raises(InputError, match=rf"clips, record {clip['clip_id']}, field 'intrinsics.params'"):
        undistorter(clip)


def test_an_episode_whose_clip_is_missing_is_named(tmp_path):
    clip = clip_row(tmp_path / "v.mp4", "a", 0.0, 0.5)
    episode = episode_row(clip, 3)
    with pytest.raises(InputError, match=rf"record {episode['episode_id']}, field 'clip_id'"):
        list(iter_episode_frames([episode], {}))
