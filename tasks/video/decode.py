"""Decoding only what a clip needs: one open per video, one seek per clip window, frames in time order."""
from __future__ import annotations

import contextlib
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
        self._frames = None  # the running decoder, kept across windows read in time order
        self._pending = None  # a frame decoded past the previous window's end
        self._position = -1  # index of the last frame taken from the decoder

    # Windows of one video are read in time order; re-seeking for a window that starts shortly after the previous
    # one would go back to a keyframe and decode the same frames again.
    RESEEK_FRAMES = 60

    def __enter__(self) -> "VideoWindows":
        return self

    def __exit__(self, *exc) -> None:
        # A frame-threaded decoder stopped before the end of the video can deadlock when its codec is freed in a
        # process that loaded torchvision's FFmpeg libraries as well (PyAV #1849; lerobot imports torchvision): its
        # threads are drained first. Frame threading itself doubles the decoding rate on two cores.
        if self._frames is not None:
            with contextlib.suppress(av.error.FFmpegError, EOFError):
                for _ in self.stream.codec_context.decode(None):
                    pass
            self._frames.close()
            self._frames = None
        self.container.close()

    def window(self, t_start: float, t_end: float, stride: int = 1, record: str | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames (T, H, W, 3) uint8, frame indices (T,), timestamps (T,) s) of [t_start, t_end], every
        `stride`-th frame counted from the first frame of the window."""
        first = int(np.ceil(t_start * self.fps - 1e-6))
        last = int(np.floor(t_end * self.fps + 1e-6))
        frames, indices = [], []
        try:
            if self._frames is None or not (self._position < first <= self._position + self.RESEEK_FRAMES):
                self.container.seek(max(0, int(first / self.fps / self.stream.time_base)), stream=self.stream,
                                    backward=True, any_frame=False)
                self._frames, self._pending = self.container.decode(self.stream), None
            while True:
                frame = self._pending if self._pending is not None else next(self._frames, None)
                self._pending = None
                if frame is None:
                    break
                k = int(round(frame.time * self.fps))
                if k > last:
                    self._pending = frame  # the next window may start here
                    break
                self._position = k
                if k < first or (k - first) % stride:
                    continue
                frames.append(frame.to_ndarray(format="rgb24"))
                indices.append(k)
        except av.error.FFmpegError as exc:
            raise InputError(self.path, record, None, f"video decoding failed: {exc}") from exc
        if not frames:
            raise InputError(self.path, record, None, f"no frames decoded in [{t_start:.3f}, {t_end:.3f}] s: "
                                                      f"truncated video or window past its end")
        idx = np.array(indices)
        return np.stack(frames), idx, idx / self.fps


def open_video(path: Path, fps: float):
    """Clip windows of a video file, or of the RGB stream of an Aria VRS recording (tasks/adapters/vrs.py)."""
    if Path(path).suffix == ".vrs":
        from tasks.adapters.vrs import VrsWindows

        return VrsWindows(path, fps)
    return VideoWindows(path, fps)
