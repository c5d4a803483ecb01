"""Decoding only what a clip needs: one open per video, one seek per clip window, frames in time order."""
from __future__ import annotations

from pathlib import Path

import av
import numpy as np

from egolake.errors import InputError


class VideoWindows:
    """An open video from which several clip windows are decoded; use as a context manager."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = Path(path), fps
        try:
            self.container = av.open(str(self.path))
            self.stream = self.container.streams.video[0]
        except (av.error.FFmpegError, IndexError, OSError) as exc:
            raise InputError(self.path, None, None, f"cannot open video: {exc}") from exc
        self.stream.thread_type = "AUTO"

    def __enter__(self) -> "VideoWindows":
        return self

    def __exit__(self, *exc) -> None:
        self.container.close()

    def window(self, t_start: float, t_end: float, stride: int = 1, record: str | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames (T, H, W, 3) uint8, frame indices (T,), timestamps (T,) s) of [t_start, t_end], every
        `stride`-th frame counted from the first frame of the window."""
        first = int(np.ceil(t_start * self.fps - 1e-6))
        last = int(np.floor(t_end * self.fps + 1e-6))
        frames, indices = [], []
        try:
            self.container.seek(max(0, int(first / self.fps / self.stream.time_base)), stream=self.stream,
                                backward=True, any_frame=False)
            for frame in self.container.decode(self.stream):
                k = int(round(frame.time * self.fps))
                if k < first or (k - first) % stride:
                    continue
                if k > last:
                    break
                frames.append(frame.to_ndarray(format="rgb24"))
                indices.append(k)
        except av.error.FFmpegError as exc:
            raise InputError(self.path, record, None, f"video decoding failed: {exc}") from exc
        if not frames:
            raise InputError(self.path, record, None, f"no frames decoded in [{t_start:.3f}, {t_end:.3f}] s: "
                                                      f"truncated video or window past its end")
        idx = np.array(indices)
        return np.stack(frames), idx, idx / self.fps
