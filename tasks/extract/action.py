"""Stage 1, temporal bounds of the action: refine a candidate window into the [t_start, t_end] that extraction runs on.

The language half of stage 1 (verb and object lemmas, instruction text, candidate filters) is
`tasks.adapters.language`; adapters set the candidate window: the dataset's segment where it has one, else the
original's [t - 2 s, t + 2 s) around the narration time. A backend here sees that decoded window and answers:

- `narration`: a dataset segment is kept as is; a window around a narration time is trimmed to where the object
  (or, without a mask, anything the camera's own motion does not explain) moves: `trim_to_motion`.
- `openai`: any OpenAI-compatible chat-completions endpoint with the EgoScaler prompt: 8 frames 0.5 s apart, each
  with its index drawn on it, plus the narration and the object; the answer `start frame: i, end frame: j` maps back
  to [time of frame i, time of frame j], `invalid` rejects the candidate.

Build once per worker with `build_action(config)` (an `ExtractConfig`), then `backend.refine(window)` per clip.
"""
from __future__ import annotations

import base64
import dataclasses
import json
import os
import re
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from typing import Callable, Protocol

import cv2
import numpy as np

from tasks.errors import BackendError, EndpointError, ExtractionError, VLMResponseError
from tasks.extract.clip import ClipInput, per_frame, stacked


@dataclass
class ActionWindow:
    """A decoded candidate window. frames (T, H, W, 3) uint8 RGB, timestamps (T,) s. `from_segment`: the bounds are a
    dataset's action segment (not a window around a narration time). Optional motion evidence: `mask` (H, W) or
    (T, H, W) bool of the object, `flow_magnitude` (T-1, H, W) or (T-1,) per-step motion. `t_narration`: the
    narration time (None: where the adapters' window rule puts it, `narration_time`); `neighbours`: the narration
    times of the video's previous and next candidate actions (None: none, or unknown)."""

    clip_id: str
    narration: str
    object_name: str
    frames: np.ndarray
    timestamps: np.ndarray
    from_segment: bool = False
    mask: np.ndarray | None = None
    flow_magnitude: np.ndarray | None = None
    t_narration: float | None = None
    neighbours: tuple[float | None, float | None] = (None, None)  # the previous and next narration times (s)

    @classmethod
    def from_clip(cls, clip: ClipInput, narration: str, from_segment: bool = False) -> "ActionWindow":
        """The window of a decoded candidate clip (its shipped masks, if any, as motion evidence)."""
        return cls(clip_id=clip.clip_id, narration=narration, object_name=clip.object_name, frames=clip.frames,
                   timestamps=clip.timestamps, from_segment=from_segment, mask=clip.masks)


@dataclass(frozen=True)
class Bounds:
    t_start: float
    t_end: float
    valid: bool = True  # False: the backend judged the candidate not an interaction (reject it, `detail` says why)
    detail: str = ""


class ActionBoundsBackend(Protocol):
    name: str

    def refine(self, window: ActionWindow) -> Bounds:
        """Refined bounds inside the window, or Bounds(valid=False) to reject the candidate."""


def trim_clip(clip: ClipInput, bounds: Bounds, lead_in_s: tuple[float, ...] = ()) -> ClipInput:
    """The frames of `clip` inside [t_start, t_end] (at least 2), every per-frame array beside them sliced alike.
    With `lead_in_s`, the trimmed clip's `lead_in` holds, for each of those leads, the earlier frame (of those the
    trim drops and of the clip's own lead-in) nearest that long before its start, then the start frame; none when
    no frame is earlier."""
    keep = np.nonzero((clip.timestamps >= bounds.t_start - 1e-6) & (clip.timestamps <= bounds.t_end + 1e-6))[0]
    if len(keep) < 2:
        raise ExtractionError(f"clip {clip.clip_id}: refined window [{bounds.t_start:.3f}, {bounds.t_end:.3f}] s "
                              f"holds {len(keep)} frame(s), fewer than 2")
    trimmed = dataclasses.replace(clip, **per_frame(clip, slice(keep[0], keep[-1] + 1)), lead_in=None)
    earlier = [(float(clip.timestamps[k]), clip, k) for k in range(keep[0])]
    if clip.lead_in is not None:
        earlier += [(float(t), clip.lead_in, k) for k, t in enumerate(clip.lead_in.timestamps[:-1])]
    if not lead_in_s or not earlier:
        return trimmed
    start = float(clip.timestamps[keep[0]])
    nearest = {min(range(len(earlier)), key=lambda i: abs(earlier[i][0] - (start - lead))) for lead in lead_in_s}
    parts = [per_frame(earlier[i][1], [earlier[i][2]]) for i in sorted(nearest, key=lambda i: earlier[i][0])]
    return dataclasses.replace(trimmed, lead_in=stacked(clip, parts + [per_frame(clip, [keep[0]])]))


# ---------------------------------------------------------------------------------------------------- narration


@dataclass(frozen=True)
class NarrationBoundsParams:
    analysis_max_side: int = 160  # frames are downscaled to this for the flow
    relative_threshold: float = 0.3  # active: energy above baseline + this share of (peak - baseline)
    min_peak_px: float = 0.5  # a peak under this (px per step at analysis scale) is no motion: keep the window
    padding_s: float = 0.25  # kept on both sides of the active span
    max_pause_s: float = 0.6  # the span around the narration time stops at a longer rest (inf: first to last active)
    # the span stays within halfway to the previous and the next narration of the same video: the motion beyond
    # belongs to the neighbouring action, whatever the energy says (off: the rule before issue 18)
    split_at_neighbours: bool = True
    mask_free_max_pause_s: float = float("inf")  # the same without per-frame object masks (image-wide motion)
    # with no object mask at all, trim by the image's motion (off: keep the window between the neighbours; that
    # motion is mostly the hand's and the camera's, and a trim by it ended spans before the object rested)
    image_motion_trim: bool = False
    min_duration_s: float = 0.5  # the original's shortest trajectory (11 frames at 20 fps)
    mask_dilation_px: int = 15  # the start-frame mask grows this much (analysis scale): the object moves off it
    mask_summary: str = "centroid"  # per-frame masks: "centroid" (their centroid's own motion) | "interior" (flow)


def _gray_small(frames: np.ndarray, max_side: int) -> tuple[list[np.ndarray], float]:
    height, width = frames.shape[1:3]
    scale = min(1.0, max_side / max(height, width))
    size = (max(8, round(width * scale)), max(8, round(height * scale)))
    return [cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), size, interpolation=cv2.INTER_AREA) for f in frames], scale


def motion_energy(frames: np.ndarray, mask: np.ndarray | None = None, flow_magnitude: np.ndarray | None = None,
                  params: NarrationBoundsParams = NarrationBoundsParams()) -> np.ndarray:
    """(T-1,) motion per step, px per step at analysis scale. With `flow_magnitude` given it is used directly
    (averaged over the mask when there is one). Otherwise dense flow between consecutive (downscaled) frames minus
    the affine flow field that explains most of it (`camera_flow`, a cheap stand-in for the camera's own motion).
    With per-frame masks (`mask_summary` "centroid"): how far the mask's centroid, taken at full resolution, moves
    beyond what that camera field moves it (0 where the object is hidden); "interior": the median residual flow of
    the mask's eroded interior, which a small object's mask (an egg, a pen: a few pixels at analysis scale) does
    not have. With the start-frame mask only: the 90th percentile inside it, dilated (the object moves off it, and
    the dilation takes in background); without a mask the 95th percentile over the image (the manipulated object
    covers a small part of it)."""
    if flow_magnitude is not None:
        flow_magnitude = np.asarray(flow_magnitude, dtype=np.float64)
        if flow_magnitude.ndim == 1:
            return flow_magnitude
        if mask is None:
            return flow_magnitude.reshape(len(flow_magnitude), -1).mean(axis=1)
        mask = np.asarray(mask, bool)
        masks = np.broadcast_to(mask[:len(flow_magnitude)] if mask.ndim == 3 else mask, flow_magnitude.shape)
        return np.array([m[s].mean() if s.any() else 0.0 for m, s in zip(flow_magnitude, masks)])
    gray, scale = _gray_small(frames, params.analysis_max_side)
    regions = centroids = None
    if params.mask_summary not in ("centroid", "interior"):
        raise BackendError(f"narration_bounds.mask_summary {params.mask_summary!r}: choose centroid or interior")
    if mask is not None and np.ndim(mask) == 3 and params.mask_summary == "centroid":
        centroids = [_centroid(m) for m in np.asarray(mask, bool)]
    elif mask is not None:
        size = gray[0].shape[::-1]
        stack = np.asarray(mask, bool)
        if stack.ndim == 3:
            # per-frame masks follow the object: its interior (eroded, away from the occluding hand's edges) moves
            # only when the object does
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
            regions = [cv2.erode(cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST), kernel) > 0
                       for m in stack]
        else:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * params.mask_dilation_px + 1,) * 2)
            start = cv2.dilate(cv2.resize(stack.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST), kernel) > 0
            regions = [start] * len(frames)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    height, width = gray[0].shape
    v, u = np.mgrid[0:height, 0:width]
    design = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1).astype(np.float64)
    energy = np.zeros(len(frames) - 1)
    # the median of the object's interior when it is tracked per frame; the 90th percentile of a dilated start mask
    per_frame_percentile = 50 if mask is not None and np.ndim(mask) == 3 else 90
    for k in range(len(frames) - 1):
        flow = dis.calc(gray[k], gray[k + 1], None).reshape(-1, 2).astype(np.float64)
        model = camera_model(design, flow)
        if centroids is not None:
            a, b = centroids[k], centroids[k + 1]
            if a is not None and b is not None:
                camera = np.array([a[0] * scale, a[1] * scale, 1.0]) @ model
                energy[k] = float(np.linalg.norm((b - a) * scale - camera))
            continue
        residual = np.linalg.norm(flow - design @ model, axis=1)
        if regions is not None:
            region = regions[k].ravel() & regions[k + 1].ravel()
            energy[k] = np.percentile(residual[region], per_frame_percentile) if region.any() else 0.0
        else:
            energy[k] = np.percentile(residual, 95)
    return energy


def _centroid(mask: np.ndarray) -> np.ndarray | None:
    """(x, y) of a mask's pixels, None when it is empty."""
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()]) if len(rows) else None


def camera_flow(design: np.ndarray, flow: np.ndarray, stride: int = 3) -> np.ndarray:
    """The camera-induced part of a dense flow, (P, 2): `camera_model`'s affine field at every pixel."""
    return design @ camera_model(design, flow, stride)


def camera_model(design: np.ndarray, flow: np.ndarray, stride: int = 3) -> np.ndarray:
    """(3, 2) affine motion field ([u, v, 1] @ model = flow) fitted by least squares on a pixel subsample, refitted
    once on the pixels it explains best (half of them), so that the moving object and the hand do not pull it."""
    sample = np.arange(0, len(flow), stride)
    a, b = design[sample], flow[sample]
    model = np.linalg.lstsq(a, b, rcond=None)[0]
    error = np.linalg.norm(a @ model - b, axis=1)
    keep = error <= np.median(error)
    if keep.sum() >= 6:
        model = np.linalg.lstsq(a[keep], b[keep], rcond=None)[0]
    return model


def narration_time(timestamps: np.ndarray) -> float:
    """Where the narration time lies in a window the adapters built around it ([t - 2 s, t + 2 s), clipped to the
    video): the window's centre, or 2 s from the end that was not clipped when the window is short (a narration
    within 2 s of the video's start or end)."""
    from tasks.adapters.base import WINDOW_AFTER_S, WINDOW_BEFORE_S

    first, last = float(timestamps[0]), float(timestamps[-1])
    step = float(np.median(np.diff(timestamps))) if len(timestamps) > 1 else 0.0
    if last - first < WINDOW_BEFORE_S + WINDOW_AFTER_S - 2 * step:
        if first <= step:  # clipped at the video's start
            return max(first, last - WINDOW_AFTER_S)
        return min(last, first + WINDOW_BEFORE_S)  # clipped at its end
    return 0.5 * (first + last)


def _runs(active: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step of each run of consecutive True."""
    edges = np.diff(np.concatenate([[0], active.astype(np.int8), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1))


def narrated_part(timestamps: np.ndarray, params: NarrationBoundsParams, t_narration: float | None,
                  neighbours: tuple[float | None, float | None]) -> tuple[float, int, int]:
    """(narration time, first, last frame) of the part of the window that belongs to its narration: with
    `split_at_neighbours`, the frames within halfway to the previous and the next narration (the whole window when
    fewer than 3 frames would be left); else the whole window. The narration time is `narration_time` of the window
    unless given."""
    t_n = narration_time(timestamps) if t_narration is None else float(t_narration)
    whole = (t_n, 0, len(timestamps) - 1)
    if not params.split_at_neighbours:
        return whole
    lo, hi = float(timestamps[0]), float(timestamps[-1])
    before, after = neighbours
    if before is not None and before < t_n:
        lo = max(lo, 0.5 * (before + t_n))
    if after is not None and after > t_n:
        hi = min(hi, 0.5 * (t_n + after))
    inside = np.nonzero((timestamps >= lo) & (timestamps <= hi))[0]
    return (t_n, int(inside[0]), int(inside[-1])) if len(inside) >= 3 else whole


def trim_to_motion(timestamps: np.ndarray, energy: np.ndarray,
                   params: NarrationBoundsParams = NarrationBoundsParams(),
                   t_narration: float | None = None,
                   neighbours: tuple[float | None, float | None] = (None, None)) -> tuple[float, float, str]:
    """(t_start, t_end, detail): the steps whose (3-step smoothed) energy exceeds the threshold, around the
    narration time (`narration_time` of the window unless given), padded, at least `min_duration_s`, inside the
    window. Without a clear peak the whole window is kept.

    Around the narration time: the run of active steps that holds it, or, when it falls in a rest, the runs on both
    sides of that rest (the narrated action's own pause: a lift holds the object up, a tilt holds it tilted), or
    the nearest run when all lie on one side of it within `max_pause_s` (else the narrated part is kept whole); then
    outwards over every rest shorter than `max_pause_s` (a manipulation pauses and resumes: grasp, carry, place),
    stopping at a longer one: the hand moving on to a neighbouring action. `max_pause_s` inf: from the first to the
    last active step of the window (the rule before issue 18, which took in a neighbour's motion).

    With `split_at_neighbours`, all of this happens inside the part of the window within halfway to the
    `neighbours`' narration times (`narrated_part`)."""
    timestamps = np.asarray(timestamps, dtype=np.float64)
    energy = np.asarray(energy, dtype=np.float64)
    if len(energy) != len(timestamps) - 1:
        raise ValueError(f"energy has {len(energy)} steps for {len(timestamps)} frames")
    steps = len(energy)
    t_n, offset, hi = narrated_part(timestamps, params, t_narration, neighbours)
    timestamps, energy = timestamps[offset:hi + 1], energy[offset:hi]
    first, last = float(timestamps[0]), float(timestamps[-1])
    smooth = np.convolve(np.pad(energy, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    peak = int(np.argmax(smooth))
    if smooth[peak] < params.min_peak_px:
        return first, last, f"no motion above {params.min_peak_px} px/step: window kept"
    baseline = float(np.percentile(smooth, 20))
    active = smooth >= baseline + params.relative_threshold * (smooth[peak] - baseline)
    runs = _runs(active)
    if np.isfinite(params.max_pause_s):
        begin = [float(timestamps[lo]) for lo, _ in runs]
        end = [float(timestamps[hi + 1]) for _, hi in runs]
        holding = [i for i in range(len(runs)) if begin[i] <= t_n <= end[i]]
        before = [i for i in range(len(runs)) if end[i] < t_n]
        after = [i for i in range(len(runs)) if begin[i] > t_n]
        if holding:
            a = b = holding[0]
        elif before and after:
            a, b = before[-1], after[0]
        else:  # the narration time lies outside every motion: the nearest one, if within a pause of it
            a = b = (before[-1] if before else after[0])
            if max(begin[a] - t_n, t_n - end[a]) > params.max_pause_s:
                # what moves around the narration time the energy does not see (a cup turned in place moves no
                # centroid): the motion a rest away belongs to another action, and the narrated part is kept
                return first, last, f"no motion within {params.max_pause_s} s of the narration time: narrated part kept"
        while b + 1 < len(runs) and begin[b + 1] - end[b] < params.max_pause_s:
            b += 1
        while a > 0 and begin[a] - end[a - 1] < params.max_pause_s:
            a -= 1
        runs = runs[a:b + 1]
    lo, hi = int(runs[0][0]), int(runs[-1][1])
    t_start = max(first, timestamps[lo] - params.padding_s)
    t_end = min(last, timestamps[hi + 1] + params.padding_s)
    if t_end - t_start < params.min_duration_s:
        centre = 0.5 * (t_start + t_end)
        half = 0.5 * min(params.min_duration_s, last - first)
        centre = min(max(centre, first + half), last - half)
        t_start, t_end = centre - half, centre + half
    return float(t_start), float(t_end), f"motion steps {lo + offset}..{hi + offset} of {steps}"


class NarrationBounds:
    name = "narration"

    def __init__(self, params: NarrationBoundsParams = NarrationBoundsParams()):
        self.params = params

    def refine(self, window: ActionWindow) -> Bounds:
        times = np.asarray(window.timestamps, dtype=np.float64)
        if window.from_segment or len(times) < 3:
            return Bounds(float(times[0]), float(times[-1]), True, "dataset segment" if window.from_segment else
                          "window too short to refine")
        params = self.params
        if window.mask is None and window.flow_magnitude is None and not params.image_motion_trim:
            _, lo, hi = narrated_part(times, params, window.t_narration, window.neighbours)
            return Bounds(float(times[lo]), float(times[hi]), True,
                          "no object mask: window kept, up to halfway to the neighbouring narrations")
        energy = motion_energy(window.frames, window.mask, window.flow_magnitude, params)
        if window.mask is None or np.ndim(window.mask) != 3:
            # without the object's own masks the energy is the image's (hand, camera residual, other objects): its
            # rests do not part two actions, and the span around the narration time cut the narrated one
            params = dataclasses.replace(params, max_pause_s=params.mask_free_max_pause_s)
        t_start, t_end, detail = trim_to_motion(times, energy, params, window.t_narration, window.neighbours)
        return Bounds(t_start, t_end, True, detail)


# ------------------------------------------------------------------------------------------------------- openai


@dataclass(frozen=True)
class OpenAIBoundsParams:
    base_url: str = ""  # e.g. http://127.0.0.1:8000/v1 ('' = $OPENAI_BASE_URL); '/chat/completions' is appended
    model: str = ""  # e.g. gpt-4o, or the name a local server (vLLM, llama.cpp, Ollama) serves
    api_key_env: str = "OPENAI_API_KEY"  # the key is read from this variable (never stored in the config)
    num_frames: int = 8
    spacing_s: float = 0.5
    image_max_side: int = 512
    jpeg_quality: int = 85
    max_tokens: int = 32
    temperature: float = 0.0
    timeout_s: float = 120.0
    retries: int = 2  # extra attempts on connection errors, timeouts and HTTP 429/5xx
    retry_backoff_s: float = 1.0  # wait before retry k: this times 2 ** (k - 1), at most 8 s


PROMPT = (
    "You are shown {n} frames from an egocentric video, taken {spacing:g} s apart and numbered 0 to {last} in "
    "the top-left corner of each frame. The camera wearer is performing this action: \"{narration}\". "
    "The manipulated object is: \"{object}\".\n"
    "Which numbered frame is the first where the object starts moving (the start of the action), and which is "
    "the last one before it stops (the end of the action)? Answer in exactly this format:\n"
    "start frame: i, end frame: j\n"
    "where i < j are frame numbers. If the action or the object's motion is not visible in these frames, answer "
    "exactly: invalid"
)

_ANSWER = re.compile(r"start\s*frame\s*[:=]?\s*(\d+)\s*[,;]?\s*(?:and\s+)?end\s*frame\s*[:=]?\s*(\d+)", re.IGNORECASE)


def sample_times(timestamps: np.ndarray, num_frames: int, spacing_s: float) -> np.ndarray:
    """Indices (num_frames,) into the window: frames `spacing_s` apart from its start (the original: 8 frames 0.5 s
    apart from a 4 s window); a window too short for that spacing is spread evenly instead."""
    times = np.asarray(timestamps, dtype=np.float64)
    targets = times[0] + spacing_s * np.arange(num_frames)
    if targets[-1] > times[-1] + 1e-6:
        targets = np.linspace(times[0], times[-1], num_frames)
    return np.abs(times[None, :] - targets[:, None]).argmin(axis=1)


def indexed_jpeg(frame: np.ndarray, index: int, max_side: int, quality: int) -> str:
    """Base64 JPEG of an RGB frame with its index drawn in the top-left corner (white on a black box)."""
    height, width = frame.shape[:2]
    scale = min(1.0, max_side / max(height, width))
    image = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
    if scale < 1.0:
        image = cv2.resize(image, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
    font_scale = max(0.5, image.shape[0] / 300)
    thickness = max(1, round(font_scale * 2))
    text = str(index)
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thickness)
    pad = max(2, th // 3)
    cv2.rectangle(image, (0, 0), (tw + 2 * pad, th + base + 2 * pad), (0, 0, 0), -1)
    cv2.putText(image, text, (pad, th + pad), cv2.FONT_HERSHEY_SIMPLEX, font_scale, (255, 255, 255), thickness,
                cv2.LINE_AA)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ExtractionError("cannot JPEG-encode a frame for the VLM")
    return base64.b64encode(data.tobytes()).decode("ascii")


def parse_answer(text: str, num_frames: int) -> tuple[int, int] | None:
    """(i, j) from `start frame: i, end frame: j`; None for `invalid`; VLMResponseError for anything else."""
    match = _ANSWER.search(text or "")
    if match:
        i, j = int(match.group(1)), int(match.group(2))
        if not (0 <= i < j < num_frames):
            raise VLMResponseError(f"VLM answer {text.strip()!r}: needs 0 <= start < end <= {num_frames - 1}")
        return i, j
    if re.search(r"\binvalid\b", text or "", re.IGNORECASE):
        return None
    raise VLMResponseError(f"VLM answer {(text or '').strip()[:200]!r} is neither 'start frame: i, end frame: j' "
                           f"nor 'invalid'")


class OpenAIBounds:
    name = "openai"

    def __init__(self, params: OpenAIBoundsParams):
        base_url = params.base_url or os.environ.get("OPENAI_BASE_URL", "")
        if not base_url:
            raise BackendError("action backend 'openai' needs openai.base_url (or $OPENAI_BASE_URL), e.g. "
                               "http://127.0.0.1:8000/v1")
        if not params.model:
            raise BackendError("action backend 'openai' needs openai.model, the model name the endpoint serves")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.params = params

    def request_body(self, window: ActionWindow) -> dict:
        p = self.params
        picks = sample_times(window.timestamps, p.num_frames, p.spacing_s)
        spacing = float(np.diff(np.asarray(window.timestamps)[picks]).mean()) if len(picks) > 1 else p.spacing_s
        text = PROMPT.format(n=p.num_frames, spacing=round(spacing, 2), last=p.num_frames - 1,
                             narration=window.narration, object=window.object_name)
        content = [{"type": "text", "text": text}]
        for index, k in enumerate(picks):
            data = indexed_jpeg(window.frames[k], index, p.image_max_side, p.jpeg_quality)
            content.append({"type": "image_url", "image_url": {"url": f"data:image/jpeg;base64,{data}"}})
        return {"model": p.model, "messages": [{"role": "user", "content": content}],
                "max_tokens": p.max_tokens, "temperature": p.temperature}

    def complete(self, body: dict) -> str:
        """POST the body, return the first choice's message text; EndpointError when the endpoint fails."""
        p = self.params
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(p.api_key_env, "") if p.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        data = json.dumps(body).encode()
        last_error = ""
        for attempt in range(p.retries + 1):
            if attempt:
                time.sleep(min(8.0, p.retry_backoff_s * 2 ** (attempt - 1)))
            request = urllib.request.Request(self.url, data=data, headers=headers, method="POST")
            try:
                with urllib.request.urlopen(request, timeout=p.timeout_s) as response:
                    payload = response.read()
            except urllib.error.HTTPError as exc:
                detail = exc.read()[:300].decode("utf-8", "replace")
                last_error = f"HTTP {exc.code}: {detail}"
                if exc.code == 429 or exc.code >= 500:
                    continue
                raise EndpointError(f"{self.url}: {last_error}") from exc
            except (urllib.error.URLError, TimeoutError, ConnectionError) as exc:
                last_error = f"{type(exc).__name__}: {getattr(exc, 'reason', exc)}"
                continue
            try:
                return json.loads(payload)["choices"][0]["message"]["content"] or ""
            except (ValueError, KeyError, IndexError, TypeError) as exc:
                raise EndpointError(f"{self.url}: not a chat-completions response: {payload[:300]!r}") from exc
        raise EndpointError(f"{self.url}: failed after {p.retries + 1} attempts: {last_error}")

    def refine(self, window: ActionWindow) -> Bounds:
        p = self.params
        picks = sample_times(window.timestamps, p.num_frames, p.spacing_s)
        answer = self.complete(self.request_body(window))
        try:
            parsed = parse_answer(answer, p.num_frames)
        except VLMResponseError as exc:
            raise VLMResponseError(f"clip {window.clip_id}: {exc}") from None
        times = np.asarray(window.timestamps, dtype=np.float64)
        if parsed is None:
            return Bounds(float(times[0]), float(times[-1]), False, f"VLM: {answer.strip()[:200]}")
        i, j = parsed
        return Bounds(float(times[picks[i]]), float(times[picks[j]]), True, f"VLM: start frame {i}, end frame {j}")


# ----------------------------------------------------------------------------------------------------- registry


ACTION_FACTORIES: dict[str, Callable[[object], ActionBoundsBackend]] = {
    "narration": lambda config: NarrationBounds(config.narration_bounds),
    "openai": lambda config: OpenAIBounds(config.openai),
}


def build_action(config) -> ActionBoundsBackend:
    """The stage-1 bounds backend named by `config.action` (an ExtractConfig)."""
    name = config.action
    if name not in ACTION_FACTORIES:
        raise BackendError(f"unknown action backend {name!r}; known: {', '.join(sorted(ACTION_FACTORIES))}")
    return ACTION_FACTORIES[name](config)
