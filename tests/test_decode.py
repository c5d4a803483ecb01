"""Window decoding: exact frames per window, in order and out of order, with strides, and bad files named."""
from fractions import Fraction

import av
import numpy as np
import pytest

from egolake.errors import InputError
from tasks.video.decode import VideoWindows

FPS = 30


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """Each frame's grey level encodes its index (x 4), so decoded frames can be identified."""
    path = tmp_path_factory.mktemp("video") / "index.mp4"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(FPS), options={"crf": "0", "g": "30"})
        stream.width, stream.height, stream.pix_fmt = 32, 24, "yuv420p"
        for k in range(60):
            frame = av.VideoFrame.from_ndarray(np.full((24, 32, 3), 4 * k, np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def _ids(frames):
    return [int(round(f.mean() / 4)) for f in frames]


def test_windows_in_order_out_of_order_and_strided(video):
    with VideoWindows(video, FPS) as windows:
        for t0, t1, stride in [(0.5, 1.0, 1), (1.2, 1.5, 2), (1.4, 1.6, 1), (0.1, 0.2, 1), (1.0, 1.9, 3)]:
            frames, indices, times = windows.window(t0, t1, stride)
            expected = list(range(int(np.ceil(t0 * FPS)), int(np.floor(t1 * FPS)) + 1, stride))
            assert indices.tolist() == expected
            assert _ids(frames) == expected
            assert times == pytest.approx(np.array(expected) / FPS)


def test_window_past_the_end_and_unreadable_file(video, tmp_path):
    with VideoWindows(video, FPS) as windows:
        with pytest.raises(InputError, match="no frames decoded"):
            windows.window(5.0, 6.0, 1, record="clip x")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(InputError, match="bad.mp4: cannot open video"):
        VideoWindows(bad, FPS)
