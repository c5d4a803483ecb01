"""Trajectory pictures like the paper's Figure 2: the episode's 3D trajectory (start-frame camera coordinates)
projected with the clip's pinhole intrinsics over the undistorted start frame, cyan at the start to purple at the
end, with the object's axes (red x, green y, blue z, from rot6D) at every k-th step. The MP4 variant draws it
progressively over the episode's frames; those frames' cameras have moved since the start, so the overlay shows
where the object went in the start frame's view, not where it is in the current one."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pyarrow.compute as pc

from egolake.errors import EgolakeError, InputError
from egolake.lake import Lake
from tasks.export.frames import clip_of, episode_frames, undistorter
from tasks.video.decode import VideoWindows

CYAN, PURPLE = np.array([0, 255, 255]), np.array([128, 0, 128])  # RGB
AXIS_COLORS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
SHIFT = 4  # cv2 sub-pixel drawing: coordinates in 1/16 px
LIST_IDS = 'egolake sql "SELECT episode_id FROM episodes WHERE kept"'


def project(points: np.ndarray, intrinsics: dict) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixel coordinates (pixel centres at integers) and (N,) in-front-of-camera flags."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = points[:, 2]
    front = z > 1e-6
    safe = np.where(front, z, 1.0)
    uv = np.stack([intrinsics["fx"] * points[:, 0] / safe + intrinsics["cx"],
                   intrinsics["fy"] * points[:, 1] / safe + intrinsics["cy"]], axis=1)
    return uv, front


def colors(n: int) -> np.ndarray:
    """(n, 3) RGB from cyan (first step) to purple (last)."""
    w = np.linspace(0.0, 1.0, n)[:, None] if n > 1 else np.zeros((1, 1))
    return np.round((1 - w) * CYAN + w * PURPLE).astype(int)


def rotations(rot6d: np.ndarray) -> np.ndarray:
    """(T, 3, 3) from rot6D (first two columns of R, column-major); third column = their cross product."""
    r = np.asarray(rot6d, dtype=np.float64).reshape(-1, 6)
    c0, c1 = r[:, :3], r[:, 3:]
    return np.stack([c0, c1, np.cross(c0, c1)], axis=2)


def _px(uv: np.ndarray) -> tuple[int, int]:
    return int(round(uv[0] * (1 << SHIFT))), int(round(uv[1] * (1 << SHIFT)))


def draw(image: np.ndarray, positions: np.ndarray, rot6d: np.ndarray, intrinsics: dict, *, upto: int | None = None,
         axes_every: int = 1, axis_length: float = 0.03) -> np.ndarray:
    """A copy of `image` (RGB) with steps [0, upto] of the trajectory drawn on it; `axis_length` in metres."""
    out = np.ascontiguousarray(image).copy()
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    last = len(positions) - 1 if upto is None else min(upto, len(positions) - 1)
    uv, front = project(positions, intrinsics)
    palette = colors(len(positions))
    scale = max(1, round(min(out.shape[:2]) / 240))  # line widths that stay visible on large frames
    for t in range(0, last + 1, max(1, axes_every)):
        ends, ends_front = project(positions[t] + axis_length * rotations(rot6d)[t].T, intrinsics)
        for axis in range(3):
            if front[t] and ends_front[axis]:
                cv2.line(out, _px(uv[t]), _px(ends[axis]), AXIS_COLORS[axis], scale, cv2.LINE_AA, SHIFT)
    for t in range(last):
        if front[t] and front[t + 1]:
            cv2.line(out, _px(uv[t]), _px(uv[t + 1]), tuple(int(c) for c in palette[t]), 2 * scale, cv2.LINE_AA, SHIFT)
    for t in range(last + 1):
        if front[t]:
            cv2.circle(out, _px(uv[t]), (2 * scale) << SHIFT, tuple(int(c) for c in palette[t]), -1, cv2.LINE_AA, SHIFT)
    return out


def load_episode(lake: Lake, episode_id: str) -> tuple[dict, dict]:
    """(episode, clip) rows; an unknown id or an episode without a trajectory is an error saying what to do."""
    episodes = lake.read_table("episodes")
    rows = episodes.filter(pc.equal(episodes.column("episode_id"), episode_id)).to_pylist()
    if not rows:
        raise EgolakeError(f"no episode '{episode_id}' in {lake.url}; list the ids with: {LIST_IDS}")
    episode = rows[0]
    if not episode["positions_smoothed"]:
        raise EgolakeError(f"episode '{episode_id}' has no trajectory (reject reason: {episode['reject_reason']})")
    clips = {c["clip_id"]: c for c in lake.read_table("clips").to_pylist()}
    clip = clip_of(episode, clips)
    video = lake.locator()(clip["dataset"], clip["video_uri"], f"the video of episode {episode_id}")  # moved corpus
    clip = {**clip, "video_uri": video}
    intrinsics = clip.get("intrinsics") or {}
    missing = [k for k in ("fx", "fy", "cx", "cy") if intrinsics.get(k) is None]
    if missing:
        raise InputError("clips", clip["clip_id"], f"intrinsics.{missing[0]}", "needed to project the trajectory")
    return episode, clip


def render(lake: Lake, episode_id: str, out: str | Path, axes_every: int = 1, axis_length: float = 0.03) -> Path:
    """Write `out`: .png = the start frame with the whole trajectory; .mp4 = every frame, trajectory so far."""
    out = Path(out)
    if out.suffix.lower() not in (".png", ".mp4"):
        raise EgolakeError(f"--out {out}: expected a .png or .mp4 file")
    episode, clip = load_episode(lake, episode_id)
    # the PNG needs the start frame only: decode a one-frame episode instead of the whole window
    needed = episode if out.suffix.lower() == ".mp4" else {**episode, "num_frames": 1,
                                                           "timestamps": episode["timestamps"][:1]}
    with VideoWindows(clip["video_uri"], float(clip["fps"])) as windows:
        frames = episode_frames(windows, clip, needed, undistorter(clip))
    style = {"axes_every": axes_every, "axis_length": axis_length}
    positions, rot6d, k = episode["positions_smoothed"], episode["rot6d"], clip["intrinsics"]
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        cv2.imwrite(str(out), cv2.cvtColor(draw(frames[0], positions, rot6d, k, **style), cv2.COLOR_RGB2BGR))
    else:
        from tasks.video.encode import write_mp4

        drawn = [draw(f, positions, rot6d, k, upto=t, **style) for t, f in enumerate(frames)]
        write_mp4(str(out), [_even(f) for f in drawn], max(1, round(episode["fps"] or clip["fps"])))
    return out


def _even(frame: np.ndarray) -> np.ndarray:
    """H.264 in yuv420p needs even sides."""
    h, w = frame.shape[:2]
    return frame[: h - h % 2, : w - w % 2]
