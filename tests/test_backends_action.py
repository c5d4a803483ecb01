"""Stage 1 bounds: the `openai` backend against a local chat-completions server (http.server in a thread), and the
`narration` backend's motion trimming of a window around a narration time."""
import base64
import dataclasses
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from tasks.errors import BackendError, EndpointError, ExtractionError, VLMResponseError
from tasks.extract import ExtractConfig
from tasks.extract.action import (ActionWindow, Bounds, NarrationBoundsParams, OpenAIBoundsParams, build_action,
                                  motion_energy, parse_answer, sample_times, trim_clip, trim_to_motion)
from toy_scene import make_clip, smooth_texture

FPS = 20.0


class ChatServer:
    """Speaks POST /v1/chat/completions; answers from a queue (a string is the message content, an int an HTTP
    status, bytes a raw body) and records every request."""

    def __init__(self):
        self.requests, self.answers = [], []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802
                body = self.rfile.read(int(self.headers["Content-Length"]))
                server.requests.append({"path": self.path, "headers": dict(self.headers), "body": json.loads(body)})
                answer = server.answers.pop(0)
                if isinstance(answer, int):
                    self.send_response(answer)
                    self.end_headers()
                    self.wfile.write(b'{"error": {"message": "overloaded"}}')
                    return
                payload = answer if isinstance(answer, bytes) else json.dumps({
                    "id": "chatcmpl-1", "object": "chat.completion", "model": "tiny-vlm",
                    "choices": [{"index": 0, "finish_reason": "stop",
                                 "message": {"role": "assistant", "content": answer}}]}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    with ChatServer() as s:
        yield s


def _window(num_frames=80, t0=10.0, size=(48, 64)):
    texture = (smooth_texture(np.random.default_rng(1), 128) * 255).astype(np.uint8)
    frames = np.stack([texture[t % 40:t % 40 + size[0], t % 50:t % 50 + size[1]] for t in range(num_frames)])
    return ActionWindow(clip_id="c1", narration="C picks up the cup from the table", object_name="cup",
                        frames=frames, timestamps=t0 + np.arange(num_frames) / FPS)


def _openai(server, **overrides):
    params = OpenAIBoundsParams(base_url=server.url, model="tiny-vlm", retry_backoff_s=0.0, **overrides)
    return build_action(dataclasses.replace(ExtractConfig(action="openai"), openai=params))


def test_openai_sends_the_egoscaler_prompt_and_maps_frames_back_to_times(server, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    server.answers.append("start frame: 2, end frame: 5")
    window = _window()
    bounds = _openai(server).refine(window)
    # 8 frames 0.5 s apart from t = 10 s: frame 2 is at 11.0 s, frame 5 at 12.5 s
    assert bounds == Bounds(11.0, 12.5, True, "VLM: start frame 2, end frame 5")

    (request,) = server.requests
    assert request["path"] == "/v1/chat/completions"
    assert request["headers"]["Authorization"] == "Bearer sk-test"
    body = request["body"]
    assert body["model"] == "tiny-vlm" and body["temperature"] == 0.0
    (message,) = body["messages"]
    assert message["role"] == "user"
    text, *images = message["content"]
    assert text["type"] == "text"
    for phrase in ("8 frames", "0.5 s apart", "numbered 0 to 7", '"C picks up the cup from the table"', '"cup"',
                   "start frame: i, end frame: j", "invalid"):
        assert phrase in text["text"]
    assert len(images) == 8 and all(part["type"] == "image_url" for part in images)
    picks = sample_times(window.timestamps, 8, 0.5)
    assert picks.tolist() == [0, 10, 20, 30, 40, 50, 60, 70]
    for index, part in enumerate(images):
        url = part["image_url"]["url"]
        assert url.startswith("data:image/jpeg;base64,")
        decoded = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
        assert decoded.shape == (48, 64, 3)
        # the index label sits in the top-left corner (white text on a black box); the rest is the frame itself
        corner = decoded[:22, :14].astype(int)
        assert corner.min() < 40 and corner.max() > 200
        original = cv2.cvtColor(window.frames[picks[index]], cv2.COLOR_RGB2BGR).astype(int)
        assert np.abs(decoded[30:, 30:] - original[30:, 30:]).mean() < 12


def test_openai_invalid_answer_rejects_the_candidate(server, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    server.answers.append("Invalid.")
    bounds = _openai(server).refine(_window())
    assert not bounds.valid and bounds.detail == "VLM: Invalid."
    assert "Authorization" not in server.requests[0]["headers"]


def test_openai_garbage_answers_are_clear_errors(server):
    server.answers += ["The person is holding something.", "start frame: 6, end frame: 9",
                       "start frame: 5, end frame: 2"]
    backend = _openai(server)
    with pytest.raises(VLMResponseError, match=r"clip c1: VLM answer 'The person is holding something\.' is neither"):
        backend.refine(_window())
    with pytest.raises(VLMResponseError, match=r"needs 0 <= start < end <= 7"):
        backend.refine(_window())
    with pytest.raises(VLMResponseError, match=r"needs 0 <= start < end <= 7"):
        backend.refine(_window())


def test_openai_retries_server_errors_and_reports_a_broken_endpoint(server):
    server.answers += [503, "start frame: 0, end frame: 7"]
    assert _openai(server, retries=1).refine(_window()) == Bounds(10.0, 13.5, True, "VLM: start frame 0, end frame 7")
    server.answers += [500, 500]
    with pytest.raises(EndpointError, match="failed after 2 attempts: HTTP 500"):
        _openai(server, retries=1).refine(_window())
    server.answers.append(b"<html>not json</html>")
    with pytest.raises(EndpointError, match="not a chat-completions response"):
        _openai(server, retries=0).refine(_window())


def test_openai_short_window_spreads_the_frames_evenly():
    times = 5.0 + np.arange(40) / FPS  # 1.95 s: 8 frames 0.5 s apart do not fit
    picks = sample_times(times, 8, 0.5)
    assert picks[0] == 0 and picks[-1] == 39 and np.all(np.diff(picks) > 0)


def test_openai_configuration_errors(monkeypatch):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(BackendError, match="needs openai.base_url"):
        build_action(ExtractConfig(action="openai"))
    monkeypatch.setenv("OPENAI_BASE_URL", "http://127.0.0.1:9/v1")
    with pytest.raises(BackendError, match="needs openai.model"):
        build_action(ExtractConfig(action="openai"))
    with pytest.raises(BackendError, match="unknown action backend 'gpt'"):
        build_action(ExtractConfig(action="gpt"))


def test_a_backend_that_cannot_be_built_is_a_failed_unit_in_the_ledger_that_rerun_failed_sees(lake, monkeypatch):
    """The backends are built inside the unit's ledger attempt: `openai` without base_url fails the attempt with
    its error (what `egolake shards --status failed` shows), and the unit is what `rerun-failed` redoes."""
    from tasks.ingest.plan import EXTRACT_STAGE, Unit, failed_units
    from tasks.ingest.stage import rerun_items
    from tasks.ingest.unit import IngestConfig, extract_unit

    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    config = IngestConfig(extract=ExtractConfig(action="openai", camera_motion="auto"))
    unit = Unit("ego4d", 0, "p1", {"v1": "fp1"})
    run_id = lake.start_run("ingest", {"sources": {"ego4d": "/data/ego4d"}})
    with pytest.raises(BackendError, match=r"needs openai\.base_url"):
        extract_unit(lake, unit, [], {}, config, run_id)
    row = lake.latest_attempt(EXTRACT_STAGE, "ego4d", 0, "p1")
    assert (row["status"], row["run_id"], row["error_type"]) == ("failed", run_id, "BackendError")
    assert row["error_message"].startswith("action backend 'openai' needs openai.base_url (or $OPENAI_BASE_URL)")
    assert [(m["stage"], m["shard"], m["part"]) for m in failed_units(lake)] == [(EXTRACT_STAGE, 0, "p1")]
    (item,) = rerun_items(lake)
    assert (item.stage, item.dataset, item.part, item.videos, item.source) == (
        EXTRACT_STAGE, "ego4d", "p1", {"v1": "fp1"}, "/data/ego4d")


@pytest.mark.parametrize("text, expected", [
    ("start frame: 1, end frame: 3", (1, 3)), ("Start Frame: 0, End Frame: 7.", (0, 7)),
    ("start frame:2,end frame:4", (2, 4)), ("Answer: start frame 3 and end frame 6", (3, 6)),
    ("invalid", None), ("INVALID", None)])
def test_parse_answer_variants(text, expected):
    assert parse_answer(text, 8) == expected


# ------------------------------------------------------------------------------------------------ narration


def _moving_patch_video(num_frames=80, size=(72, 96), active=(30, 50), camera_px=(0.5, 0.25), object_px=(2.0, 1.0)):
    """A textured background panning steadily (the camera) and a textured patch that moves on its own only during
    steps [active[0], active[1])."""
    rng = np.random.default_rng(0)
    background = (smooth_texture(rng, 256) * 255).astype(np.uint8)
    patch = (smooth_texture(rng, 64)[:16, :16] * 255).astype(np.uint8)
    height, width = size
    frames, masks = [], []
    offset = np.zeros(2)
    for t in range(num_frames):
        if t > 0 and active[0] <= t - 1 < active[1]:
            offset += object_px
        cam = np.asarray(camera_px) * t
        x0, y0 = int(round(20 + cam[0])), int(round(20 + cam[1]))
        frame = background[y0:y0 + height, x0:x0 + width].copy()
        # the patch is static in the world (it pans with the background) except for its own motion
        px, py = int(round(60 - cam[0] + offset[0])), int(round(28 - cam[1] + offset[1]))
        frame[py:py + 16, px:px + 16] = patch
        mask = np.zeros(size, bool)
        mask[py:py + 16, px:px + 16] = True
        frames.append(frame)
        masks.append(mask)
    return np.stack(frames), np.stack(masks)


def test_narration_trims_the_window_to_the_object_motion():
    frames, masks = _moving_patch_video()
    times = 10.0 + np.arange(len(frames)) / FPS
    window = ActionWindow("c1", "C picks up the cup", "cup", frames, times)
    backend = build_action(ExtractConfig())
    assert backend.name == "narration"
    # without any mask the window is kept (the image's motion is not the object's) unless asked to trim by it
    kept = backend.refine(window)
    assert (kept.t_start, kept.t_end) == (10.0, times[-1]) and "window kept" in kept.detail
    image_trim = build_action(ExtractConfig(narration_bounds=NarrationBoundsParams(image_motion_trim=True)))
    # motion between frames 30 and 50 (11.5 s .. 12.5 s), padded by 0.25 s; the camera's pan is discounted
    for evidence, refiner in ((None, image_trim), (masks[0], backend), (masks, backend)):
        bounds = refiner.refine(dataclasses.replace(window, mask=evidence))
        assert bounds.valid
        assert bounds.t_start == pytest.approx(11.25, abs=0.15) and bounds.t_end == pytest.approx(12.75, abs=0.15)
        # the whole true motion span (frames 30..50) is inside
        assert bounds.t_start <= times[30] and bounds.t_end >= times[50]


def test_bench_window_scores_coverage_and_neighbours():
    import sys
    from pathlib import Path
    from types import SimpleNamespace

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from extract_accuracy import window_scores

    def action(index, t0, t1, failures=()):
        return {"clip_id": f"c{index}", "video_id": "v", "action_index": index, "object": "cup", "t_start": t0,
                "t_end": t1, "failures": list(failures)}

    actions = {a["clip_id"]: a for a in (action(0, 1.0, 3.0), action(1, 4.0, 5.0), action(2, 6.0, 7.0, ["x"]))}
    truth = SimpleNamespace(actions=actions, is_clean=lambda c: not actions[c]["failures"])
    clips = [{"clip_id": "c0", "t_start": 1.2, "t_end": 4.5, "bounds": "refined"},  # starts 0.2 s late, takes in c1
             {"clip_id": "c1", "t_start": 3.05, "t_end": 5.2, "bounds": "refined"},  # clear of c0 by 0.05 s
             {"clip_id": "c2", "t_start": 0.0, "t_end": 9.0, "bounds": "refined"}]  # not clean: not scored
    first, second = window_scores(truth, clips)
    assert first["coverage"] == pytest.approx(0.9) and first["neighbour_s"] == pytest.approx(0.5)
    assert first["late"] == pytest.approx(0.2) and first["early"] == pytest.approx(-1.5)
    assert second["coverage"] == pytest.approx(1.0) and second["neighbour_s"] == pytest.approx(0.0)


def test_narration_keeps_segments_and_still_windows():
    frames, _ = _moving_patch_video(object_px=(0.0, 0.0))
    times = 10.0 + np.arange(len(frames)) / FPS
    backend = build_action(ExtractConfig())
    still = backend.refine(ActionWindow("c1", "C holds the cup", "cup", frames, times))
    assert (still.t_start, still.t_end) == (10.0, times[-1]) and "window kept" in still.detail
    segment = backend.refine(ActionWindow("c1", "C moves the cup", "cup", frames, times, from_segment=True))
    assert (segment.t_start, segment.t_end, segment.detail) == (10.0, times[-1], "dataset segment")


def test_trim_to_motion_with_given_flow_magnitude_and_minimum_duration():
    times = np.arange(41) / FPS
    energy = np.zeros(40)
    energy[10:20] = 4.0
    params = NarrationBoundsParams(padding_s=0.0)
    t_start, t_end, _ = trim_to_motion(times, motion_energy(None, flow_magnitude=energy), params)
    assert (t_start, t_end) == pytest.approx((9 / FPS, 21 / FPS))  # the 3-step smoothing widens by one step
    spike = np.zeros(40)
    spike[30] = 9.0
    t_start, t_end, _ = trim_to_motion(times, spike, params, t_narration=30 / FPS)
    assert t_end - t_start == pytest.approx(0.5) and t_start <= 30 / FPS and t_end >= 31 / FPS
    magnitude = np.zeros((40, 8, 8))
    magnitude[10:20, 2:4, 2:4] = 5.0
    mask = np.zeros((8, 8), bool)
    mask[2:4, 2:4] = True
    assert motion_energy(None, mask, magnitude)[10:20] == pytest.approx(5.0)


def test_trim_clip_slices_everything_alike():
    clip = make_clip(num_frames=6, size=(30, 40), seed=1).clip
    part = trim_clip(clip, Bounds(float(clip.timestamps[1]), float(clip.timestamps[3])))
    assert part.num_frames == 3 and np.array_equal(part.frames, clip.frames[1:4])
    assert np.array_equal(part.timestamps, clip.timestamps[1:4])
    assert part.depth.shape[0] == 3 and np.array_equal(part.masks, clip.masks[1:4])
    assert part.intrinsics == clip.intrinsics and part.clip_id == clip.clip_id
    with pytest.raises(ExtractionError, match="holds 1 frame"):
        trim_clip(clip, Bounds(float(clip.timestamps[2]), float(clip.timestamps[2])))


def test_trim_clip_keeps_lead_in_frames_before_the_new_start():
    """Per lead, the earlier frame nearest that long before the start, from the dropped frames or the clip's own
    lead-in, with every per-frame array, in time order; none asked, none kept; none earlier, none made up."""
    clip = make_clip(num_frames=8, size=(30, 40), seed=1).clip  # frames 0.05 s apart
    part = trim_clip(clip, Bounds(float(clip.timestamps[5]), float(clip.timestamps[7])), lead_in_s=(0.2, 0.1))
    assert np.array_equal(part.lead_in.timestamps, clip.timestamps[[1, 3, 5]])
    assert np.array_equal(part.lead_in.frames, clip.frames[[1, 3, 5]])
    assert np.array_equal(part.lead_in.depth, clip.depth[[1, 3, 5]]) and part.lead_in.lead_in is None
    earlier = dataclasses.replace(clip, timestamps=clip.timestamps - 1.0)
    with_own = dataclasses.replace(clip, lead_in=trim_clip(earlier, Bounds(-0.9, -0.6), lead_in_s=(0.1,)).lead_in)
    assert np.allclose(with_own.lead_in.timestamps, [-1.0, -0.9])
    part = trim_clip(with_own, Bounds(float(clip.timestamps[1]), float(clip.timestamps[7])), lead_in_s=(0.9, 0.05))
    assert np.allclose(part.lead_in.timestamps, [-1.0, 0.0, clip.timestamps[1]])  # the clip's own lead-in first
    assert trim_clip(clip, Bounds(float(clip.timestamps[5]), float(clip.timestamps[7]))).lead_in is None
    assert trim_clip(clip, Bounds(0.0, float(clip.timestamps[7])), lead_in_s=(0.2,)).lead_in is None


def _two_motions(motion=(26, 41), pause=None, neighbour_gap_steps=12):
    """Energy over a 4 s window at 15 fps (60 steps; the narration time, the window's centre, at step 30): the
    narrated motion on steps [motion), with a rest on steps [pause) inside it, and a neighbour's motion, larger,
    from `neighbour_gap_steps` after it to the window's end."""
    times = 10.0 + np.arange(61) / 15.0
    energy = np.full(60, 0.05)
    energy[motion[0]:motion[1]] = 3.0
    if pause:
        energy[pause[0]:pause[1]] = 0.05
    energy[motion[1] + neighbour_gap_steps:] = 4.0
    return times, energy


def test_trim_to_motion_keeps_the_narrated_motion_and_not_a_neighbours():
    times, energy = _two_motions()  # the neighbour moves from 0.8 s after the narrated motion
    params = NarrationBoundsParams(padding_s=0.0)
    t_start, t_end, _ = trim_to_motion(times, energy, params)
    assert (t_start, t_end) == pytest.approx((times[26], times[41]))
    # the rule before issue 18 (first to last active step) took the neighbour in, to the window's end
    t_start, t_end, _ = trim_to_motion(times, energy, dataclasses.replace(params, max_pause_s=np.inf))
    assert (t_start, t_end) == pytest.approx((times[26], times[60]))
    # a narration time given inside the neighbour's motion picks the neighbour (3-step smoothing: one step early)
    t_start, t_end, _ = trim_to_motion(times, energy, params, t_narration=float(times[56]))
    assert (t_start, t_end) == pytest.approx((times[52], times[60]))
    # with padding the window still stops short of the neighbour
    t_start, t_end, _ = trim_to_motion(times, energy)
    assert (t_start, t_end) == pytest.approx((times[26] - 0.25, times[41] + 0.25)) and t_end < times[52]


def test_trim_to_motion_stops_halfway_to_the_neighbouring_narration():
    # the neighbour starts 4 steps (0.27 s) after the narrated motion: a rest too short to part them
    times, energy = _two_motions(neighbour_gap_steps=4)
    params = NarrationBoundsParams(padding_s=0.25)
    t_start, t_end, _ = trim_to_motion(times, energy, dataclasses.replace(params, split_at_neighbours=False))
    assert t_end == pytest.approx(times[60])  # the neighbour's motion taken in
    halfway = 0.5 * (times[30] + times[56])  # the neighbour narrated at step 56
    for max_pause in (params.max_pause_s, np.inf):  # with masks, and the mask-free first-to-last rule
        t_start, t_end, detail = trim_to_motion(times, energy, dataclasses.replace(params, max_pause_s=max_pause),
                                                t_narration=float(times[30]), neighbours=(None, float(times[56])))
        # (the 3-step smoothing against the narrated motion's own peak: one step early)
        assert times[25] - 0.25 <= t_start <= times[26] - 0.25 and times[41] <= t_end <= halfway, detail
    # a previous narration limits the start the same way; a neighbour on the wrong side is ignored
    t_start, _, _ = trim_to_motion(times, energy, params, t_narration=float(times[30]),
                                   neighbours=(float(times[20]), None))
    assert t_start >= 0.5 * (times[20] + times[30])
    assert trim_to_motion(times, energy, params, float(times[30]), (float(times[40]), None)) == \
        trim_to_motion(times, energy, params, float(times[30]))


def test_narration_neighbours_are_the_videos_previous_and_next_narrations():
    from tasks.ingest.unit import narration_neighbours

    clips = [{"clip_id": "c", "t_narration": 9.0}, {"clip_id": "a", "t_narration": 1.0},
             {"clip_id": "s", "t_narration": None}, {"clip_id": "b", "t_narration": 4.5}]
    assert narration_neighbours(clips) == {"a": (None, 4.5), "b": (1.0, 9.0), "c": (4.5, None), "s": (None, None)}


def test_trim_to_motion_bridges_the_rest_the_narration_time_falls_in():
    # a lift: up, 0.8 s held at the top (longer than max_pause_s, holding the narration time), down
    times, energy = _two_motions(motion=(20, 45), pause=(28, 40))
    t_start, t_end, _ = trim_to_motion(times, energy, NarrationBoundsParams(padding_s=0.0))
    assert (t_start, t_end) == pytest.approx((times[20], times[45]))
    # a rest shorter than max_pause_s away from the narration time is bridged too
    energy = np.full(60, 0.05)
    energy[24:33] = 3.0
    energy[37:45] = 3.0  # 4 steps (0.27 s) of rest between them, after the narration time
    t_start, t_end, _ = trim_to_motion(times, energy, NarrationBoundsParams(padding_s=0.0))
    assert (t_start, t_end) == pytest.approx((times[23], times[46]))


def test_trim_to_motion_keeps_the_narrated_part_when_no_motion_is_near_the_narration_time():
    """A cup turned in place moves no centroid: the only motion the energy sees ends a second before the narration
    time and belongs to another action, so the narrated part of the window is kept, not that motion."""
    times = np.arange(61) / 15.0
    energy = np.full(60, 0.05)
    energy[5:15] = 3.0  # ends at step 15 (1.0 s), the narration at 2.0 s
    params = NarrationBoundsParams(padding_s=0.0)
    t_start, t_end, detail = trim_to_motion(times, energy, params, t_narration=2.0)
    assert (t_start, t_end) == pytest.approx((times[0], times[60])) and "narrated part kept" in detail
    # within a pause of the narration time the motion is still taken as the narrated one
    t_start, t_end, _ = trim_to_motion(times, energy, params, t_narration=float(times[15]) + 0.4)
    assert (t_start, t_end) == pytest.approx((times[4], times[16]), abs=0.07)
    # and halfway to a neighbouring narration still bounds the kept part
    t_start, t_end, _ = trim_to_motion(times, energy, params, t_narration=2.0, neighbours=(None, 3.0))
    assert t_start == times[0] and t_end <= 2.5


def test_narration_time_of_clipped_windows():
    from tasks.extract.action import narration_time

    assert narration_time(10.0 + np.arange(61) / 15.0) == pytest.approx(12.0)
    assert narration_time(np.arange(31) / 15.0) == pytest.approx(0.0)  # a narration at 0 s: [0, 2 s]
    assert narration_time(np.arange(46) / 15.0) == pytest.approx(1.0)  # at 1 s: [0, 3 s]
    assert narration_time(50.0 + np.arange(46) / 15.0) == pytest.approx(52.0)  # clipped at the video's end


def test_mask_centroid_energy_sees_a_small_object_the_interior_misses():
    # a 2x2 px object moving (2, 1) px per step on its own during steps 10..19, the camera panning 1 px per step
    frames, _ = _moving_patch_video(num_frames=30, active=(10, 20), camera_px=(1.0, 0.0))
    masks = np.zeros(frames.shape[:3], bool)
    for t in range(len(frames)):
        shift = min(max(t - 10, 0), 10)
        x, y = 40 - t + 2 * shift, 50 + shift
        frames[t, y:y + 2, x:x + 2] = 255
        masks[t, y:y + 2, x:x + 2] = True
    params = NarrationBoundsParams(analysis_max_side=96)  # no downscaling: the 2x2 mask has no eroded interior
    centroid = motion_energy(frames, masks, params=params)
    interior = motion_energy(frames, masks, params=dataclasses.replace(params, mask_summary="interior"))
    assert np.all(interior == 0.0)
    assert centroid[10:20] == pytest.approx(np.hypot(2.0, 1.0), abs=0.2)
    assert np.all(centroid[:10] < 0.2) and np.all(centroid[20:] < 0.2)
    with pytest.raises(BackendError, match="mask_summary"):
        motion_energy(frames, masks, params=dataclasses.replace(params, mask_summary="area"))
