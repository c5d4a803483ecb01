"""`egolake show`: the trajectory over the start frame (PNG), progressively over the frames (MP4), unknown ids."""
from __future__ import annotations

import av
import cv2
import numpy as np

from egolake.cli import main
from export_helpers import HEIGHT, PINHOLE, WIDTH, small_lake
from tasks.export.show import AXIS_COLORS, CYAN, PURPLE, colors, project


def _rgb(path):
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB).astype(int)


def _pixel(image, uv):
    return image[int(round(uv[1])), int(round(uv[0]))]


def test_png_draws_the_projected_trajectory_and_axes(tmp_path):
    lake, _, episodes = small_lake(tmp_path)
    episode = episodes[0]
    out = tmp_path / "show.png"
    assert main(["show", episode["episode_id"], "--lake", lake.url, "--out", str(out), "--axis-length", "0.06"]) == 0
    image = _rgb(out)
    assert image.shape == (HEIGHT, WIDTH, 3)
    uv, front = project(episode["positions_smoothed"], PINHOLE)
    assert front.all()
    start, end = _pixel(image, uv[0]), _pixel(image, uv[-1])
    assert np.linalg.norm(end - PURPLE) < 30  # the last step is drawn on top
    # on a 64 px frame consecutive dots overlap: the start shows one of the first steps' near-cyan colours
    palette = colors(len(uv))
    assert min(np.linalg.norm(start - palette[k]) for k in range(3)) < 20
    assert np.linalg.norm(palette[0] - CYAN) == 0
    # the green y axis of the start pose points down (identity rotation at frame 0): 5 cm below the start
    below, _ = project(np.asarray(episode["positions_smoothed"][0]) + [0.0, 0.05, 0.0], PINHOLE)
    assert np.linalg.norm(_pixel(image, below[0]) - AXIS_COLORS[1]) < 80
    # away from the overlay the start frame is untouched (background grey of video frame 0)
    assert np.abs(image[-3:, -3:] - 20).max() <= 2


def test_mp4_has_one_frame_per_trajectory_step(tmp_path):
    lake, _, episodes = small_lake(tmp_path)
    out = tmp_path / "show.mp4"
    assert main(["show", episodes[1]["episode_id"], "--lake", lake.url, "--out", str(out), "--axes-every", "3"]) == 0
    with av.open(str(out)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == episodes[1]["num_frames"]
    assert frames[0].shape == (HEIGHT, WIDTH, 3)


def test_unknown_episode_says_how_to_list_ids(tmp_path, capsys):
    lake, _, _ = small_lake(tmp_path)
    assert main(["show", "no-such-id", "--lake", lake.url, "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "no episode 'no-such-id'" in err and 'egolake sql "SELECT episode_id FROM episodes WHERE kept"' in err
    assert not (tmp_path / "x.png").exists()
