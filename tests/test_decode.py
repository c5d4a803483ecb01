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


STOPPED_EARLY = """
import sys
import torchvision.transforms.v2.functional  # noqa: F401 - loads torchvision's own FFmpeg libraries, as lerobot does
from tasks.video.decode import VideoWindows
for _ in range(int(sys.argv[2])):
    with VideoWindows(sys.argv[1], 30.0) as windows:
        windows.window(0.0, 0.1)
print("closed")
"""


def test_windows_stopped_before_the_end_close_in_a_process_that_imported_torchvision(tmp_path):
    """Frame-threaded decoding stopped before the end of the video deadlocked when its codec was freed once
    torchvision was imported (PyAV #1849): the export, which imports lerobot, could hang on a video for ever."""
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "long.mp4"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(FPS))
        stream.width, stream.height, stream.pix_fmt = 320, 240, "yuv420p"
        rng = np.random.default_rng(0)
        for _ in range(150):
            image = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode())
    repo = Path(__file__).resolve().parents[1]
    try:
        result = subprocess.run([sys.executable, "-c", STOPPED_EARLY, str(path), "300"], cwd=repo,
                                capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("closing windows decoded part-way hung (frame threads not drained before the codec is freed)")
    assert result.returncode == 0 and result.stdout.strip() == "closed", result.stderr[-2000:]
