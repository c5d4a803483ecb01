"""MP4 writing (PyAV, H.264): rollout videos of the evaluation, `egolake show --out FILE.mp4`."""
from __future__ import annotations

import os

import av
import numpy as np


def write_mp4(path: str, frames: list[np.ndarray], fps: int) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    height, width = frames[0].shape[:2]
    with av.open(path, "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())
