"""The frames of an episode: decoded from the clip's source video at the trajectory's timestamps, undistorted like
the trajectory (Aria fisheye -> the extraction's target pinhole), optionally centre-cropped and resized square."""
from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator

import cv2
import numpy as np

from egolake.errors import InputError
from tasks.camera.undistort import Undistorter
from tasks.video.decode import VideoWindows

FISHEYE_MODEL = "fisheye624"
FISHEYE_PARAMS = 15


def undistorter(clip: dict) -> Callable[[np.ndarray], np.ndarray]:
    """The remap extraction applied to this clip's frames: fisheye624 clips are undistorted to the target pinhole
    whose fx, fy, cx, cy the clips table holds; pinhole (or unknown-model) clips are used as decoded."""
    intrinsics = clip.get("intrinsics") or {}
    if intrinsics.get("model") != FISHEYE_MODEL:
        return lambda frame: frame
    params = intrinsics.get("params") or []
    if len(params) != FISHEYE_PARAMS:
        raise InputError("clips", clip["clip_id"], "intrinsics.params",
                         f"{FISHEYE_MODEL} needs {FISHEYE_PARAMS} parameters, got {len(params)}")
    return Undistorter(params, int(clip["width"]), int(clip["height"])).rgb


def square(frame: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop to a square (aspect kept, as the paper's 224x224 corpus) and resize to size x size."""
    h, w = frame.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = frame[top:top + side, left:left + side]
    # INTER_AREA when shrinking (no aliasing), linear when enlarging a small source
    interpolation = cv2.INTER_AREA if side >= size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interpolation)


def nearest(decoded_times: np.ndarray, wanted: Iterable[float], fps: float, episode_id: str) -> np.ndarray:
    """Index of the decoded frame nearest each wanted timestamp; more than half a video frame away means the
    trajectory does not belong to this video (or the video is truncated): an error naming the episode."""
    wanted = np.asarray(list(wanted), dtype=np.float64)
    right = np.clip(np.searchsorted(decoded_times, wanted), 1, len(decoded_times) - 1) if len(decoded_times) > 1 \
        else np.zeros(len(wanted), dtype=int)
    left = np.maximum(right - 1, 0)
    pick = np.where(np.abs(decoded_times[left] - wanted) <= np.abs(decoded_times[right] - wanted), left, right)
    gap = np.abs(decoded_times[pick] - wanted)
    worst = int(np.argmax(gap))
    if gap[worst] > 0.5 / fps + 1e-6:
        raise InputError("episodes", episode_id, "timestamps",
                         f"no video frame within half a frame of t={wanted[worst]:.4f} s "
                         f"(nearest decoded {decoded_times[pick[worst]]:.4f} s)")
    return pick


def _stride(times: list[float], video_fps: float) -> int:
    """Every how many video frames the trajectory was sampled (extraction's stride), when its timestamps lie on
    such a grid: decoding then converts only the frames used. 1 (every frame) otherwise."""
    offsets = np.round((np.asarray(times) - times[0]) * video_fps).astype(int)
    steps = np.diff(offsets)
    return int(steps[0]) if len(steps) and steps[0] > 0 and (steps == steps[0]).all() else 1


def episode_frames(windows: VideoWindows, clip: dict, episode: dict,
                   undistort: Callable[[np.ndarray], np.ndarray], size: int | None = None) -> np.ndarray:
    """(num_frames, H, W, 3) uint8: one frame per trajectory timestamp; `size` makes them size x size squares."""
    times = episode["timestamps"] or []
    if len(times) != episode["num_frames"]:
        raise InputError("episodes", episode["episode_id"], "timestamps",
                         f"{len(times)} timestamps for num_frames={episode['num_frames']}")
    half = 0.5 / windows.fps  # decode a half frame beyond each end so the nearest frame is always in the window
    decoded, _, decoded_times = windows.window(times[0] - half, times[-1] + half, _stride(times, windows.fps),
                                               record=episode["episode_id"])
    picks = nearest(decoded_times, times, windows.fps, episode["episode_id"])
    # undistort only the frames kept (off a regular grid the window holds every video frame)
    frames = [undistort(decoded[i]) for i in picks]
    return np.stack([square(f, size) for f in frames] if size else frames)


def iter_episode_frames(episodes: list[dict], clips: dict[str, dict], size: int | None = None
                        ) -> Iterator[tuple[dict, np.ndarray]]:
    """(episode, frames) for every episode, each source video opened once for all its episodes, episodes in
    (video, start time) order so a video is read forward."""
    by_video: dict[str, list[dict]] = defaultdict(list)
    for episode in episodes:
        by_video[clip_of(episode, clips)["video_uri"]].append(episode)
    for uri in sorted(by_video):
        group = sorted(by_video[uri], key=lambda e: (e["timestamps"][0] if e["timestamps"] else 0.0, e["episode_id"]))
        first = clips[group[0]["clip_id"]]
        with VideoWindows(uri, float(first["fps"])) as windows:
            for episode in group:
                clip = clips[episode["clip_id"]]
                yield episode, episode_frames(windows, clip, episode, undistorter(clip), size)


def clip_of(episode: dict, clips: dict[str, dict]) -> dict:
    clip = clips.get(episode["clip_id"])
    if clip is None:
        raise InputError("episodes", episode["episode_id"], "clip_id",
                         f"clip {episode['clip_id']} is not in the committed clips table")
    if not clip.get("video_uri") or not clip.get("fps"):
        raise InputError("clips", clip["clip_id"], "video_uri" if not clip.get("video_uri") else "fps",
                         "needed to decode the episode's frames, but empty")
    return clip
