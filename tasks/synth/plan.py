"""Random but seeded plans of one video: which objects stand where, which actions happen when, what fails.

A plan is pure data (no rendering), so that annotations, ground truth and frames all derive from it and the same
seed always yields the same corpus. Times are seconds on the video clock (frame k is at k / fps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tasks.scene.assets import OBJECTS
from tasks.scene.tabletop import TABLE_TOP_Z
from tasks.synth.geometry import axis_angle, rot_z
from tasks.synth.vocabulary import MOTIONS, Verb, verbs_for

# free area of the table top that the camera sees well (x away from the person, y to the left)
PLACE_X = (-0.22, 0.32)
PLACE_Y = (-0.34, 0.34)
MOTION_WEIGHTS = {"transfer": 0.3, "slide": 0.16, "lift": 0.16, "rotate": 0.12, "flip": 0.08, "tilt": 0.1, "shake": 0.08}


@dataclass
class FailureRates:
    """Probabilities of each injected failure (per action, per annotation row, or per video)."""

    static_object_narration: float = 0.08
    abrupt_camera_motion: float = 0.06
    textureless_view: float = 0.06
    malformed_annotation: float = 0.04
    corrupt_video: float = 0.05


@dataclass
class ActionPlan:
    index: int
    obj: str
    verb: Verb
    motion: str
    tail: str
    hand: str  # right | left
    t_reach: float  # hand leaves its rest pose
    t_start: float  # object starts moving
    t_end: float  # object rests again
    t_free: float  # hand back at rest
    start_pos: np.ndarray
    start_rot: np.ndarray  # world orientation (3x3) at rest before the action
    end_pos: np.ndarray
    end_rot: np.ndarray
    yaw_change: float
    lift_height: float
    bend: float  # lateral bulge of the path (m)
    tilt_axis: np.ndarray  # horizontal axis of tilts, flips and the carrying wobble
    tilt_angle: float
    shake_hz: float
    narrated_obj: str
    failures: list[str] = field(default_factory=list)
    abrupt: tuple[float, float, float] | None = None  # (time, yaw amplitude rad, pitch amplitude rad)

    @property
    def t_narration(self) -> float:
        """Narrators mark the moment of contact-and-motion; real Ego4D stamps fall inside the action."""
        return self.t_start + 0.4 * (self.t_end - self.t_start)


@dataclass
class HeadPlan:
    eye: np.ndarray
    target: np.ndarray
    drift: np.ndarray  # (n, 4): amplitude rad, frequency Hz, phase, axis index (0 yaw, 1 pitch, 2 roll)
    sway: np.ndarray  # (n, 4): amplitude m, frequency Hz, phase, axis index (x, y, z)
    turns: np.ndarray  # (n, 5): time, duration, hold, yaw amplitude, pitch amplitude (rad)
    follow: float  # how much gaze follows the hand (0..1)


HEAD_SWAY_M = (0.005, 0.02)  # amplitude range of each of the body sway's sinusoids (two per axis)


@dataclass
class VideoPlan:
    index: int
    duration: float
    fps: float
    objects: tuple[str, ...]
    initial_pos: dict[str, np.ndarray]
    initial_rot: dict[str, np.ndarray]
    actions: list[ActionPlan]
    head: HeadPlan
    fovy_deg: float
    corrupt: str | None  # None | truncated | garbled


def _footprint(name: str) -> float:
    spec = OBJECTS[name]
    if spec.shape == "container":
        return spec.size[0] + spec.size[2]
    if spec.shape == "capsule":
        return spec.size[1] + spec.size[0]
    if spec.shape in ("sphere", "cylinder"):
        return spec.size[0]
    return math.hypot(spec.size[0], spec.size[1])


def resting_z(name: str) -> float:
    return TABLE_TOP_Z + OBJECTS[name].half_height


def _free_spot(rng, name, occupied: dict[str, np.ndarray], near: np.ndarray | None = None, reach: float = 0.3):
    for _ in range(200):
        if near is None:
            xy = np.array([rng.uniform(*PLACE_X), rng.uniform(*PLACE_Y)])
        else:
            ang = rng.uniform(-np.pi, np.pi)
            xy = near[:2] + rng.uniform(0.6, 1.0) * reach * np.array([np.cos(ang), np.sin(ang)])
            if not (PLACE_X[0] <= xy[0] <= PLACE_X[1] and PLACE_Y[0] <= xy[1] <= PLACE_Y[1]):
                continue
        if all(np.linalg.norm(xy - p[:2]) > _footprint(name) + _footprint(o) + 0.02 for o, p in occupied.items()):
            return np.array([xy[0], xy[1], resting_z(name)])
    return None


def _side(rng) -> str:
    return str(rng.choice(["left side", "right side", "far side", "middle"]))


def plan_video(rng: np.random.Generator, index: int, *, actions: int, fps: float, fovy_range, rates: FailureRates,
               head_sway_m: tuple[float, float] = HEAD_SWAY_M, action_spacing: float = 1.0) -> VideoPlan:
    """`action_spacing` scales the hand's reach, its return to rest and the pause before the next reach (the same
    random draws, so 1.0 is the default corpus exactly): consecutive actions' object motions are 1.6-2.8 s apart
    at 1.0, 0.69-1.05 s at 0.3 (a neighbour's motion then falls inside a +-2 s narration window)."""
    if action_spacing <= 0:
        raise ValueError("action_spacing must be > 0")
    names = list(OBJECTS)
    chosen = [names[i] for i in rng.choice(len(names), size=int(rng.integers(5, 8)), replace=False)]
    occupied: dict[str, np.ndarray] = {}
    for name in list(chosen):
        spot = _free_spot(rng, name, occupied)
        if spot is None:  # the table is full: leave this object out
            chosen.remove(name)
            continue
        occupied[name] = spot
    initial_pos = {n: p.copy() for n, p in occupied.items()}
    initial_rot = {n: rot_z(float(rng.uniform(-np.pi, np.pi))) for n in chosen}
    rot = dict(initial_rot)

    t = float(rng.uniform(0.6, 1.2))
    plans: list[ActionPlan] = []
    for k in range(actions):
        motion = str(rng.choice(list(MOTION_WEIGHTS), p=np.array(list(MOTION_WEIGHTS.values())) / sum(MOTION_WEIGHTS.values())))
        obj = str(rng.choice(chosen))
        is_container = OBJECTS[obj].is_container
        candidates = verbs_for(motion, is_container)
        if not candidates:
            motion = "transfer"
            candidates = verbs_for(motion, is_container)
        verb = candidates[int(rng.integers(len(candidates)))]
        start = occupied[obj].copy()
        others = {o: p for o, p in occupied.items() if o != obj}
        end = start.copy()
        if motion == "transfer":
            end = _free_spot(rng, obj, others, near=start, reach=0.35)
        elif motion == "slide":
            end = _free_spot(rng, obj, others, near=start, reach=0.15)
        elif motion in ("lift", "rotate", "tilt", "shake", "flip"):
            end = _free_spot(rng, obj, others, near=start, reach=0.04)
        if end is None:  # nowhere to put it: the object goes back where it was
            end = start.copy()
        dyaw = {"rotate": rng.choice([-1, 1]) * rng.uniform(1.2, 2.8)}.get(motion, rng.uniform(-0.6, 0.6))
        lift = {"transfer": rng.uniform(0.1, 0.2), "slide": 0.0, "lift": rng.uniform(0.15, 0.25), "rotate": rng.uniform(0.03, 0.06),
                "flip": rng.uniform(0.08, 0.12), "tilt": rng.uniform(0.08, 0.14), "shake": rng.uniform(0.1, 0.16)}[motion]
        tilt_angle = {"flip": np.pi, "tilt": rng.uniform(0.9, 1.6), "transfer": rng.uniform(0.05, 0.35)}.get(motion, rng.uniform(0.0, 0.15))
        axis_yaw = rng.uniform(-np.pi, np.pi)
        tilt_axis = np.array([np.cos(axis_yaw), np.sin(axis_yaw), 0.0])
        end_rot = rot_z(float(dyaw)) @ rot[obj]
        if motion == "flip":  # a half turn about a horizontal axis keeps the object's resting height
            end_rot = axis_angle(tilt_axis, np.pi) @ end_rot
        reach_time = rng.uniform(0.6, 0.9) * action_spacing
        duration = {"slide": rng.uniform(1.0, 1.6), "rotate": rng.uniform(1.2, 1.8), "shake": rng.uniform(1.4, 2.0)}.get(motion, rng.uniform(1.4, 2.4))
        others_in_scene = [o for o in chosen if o != obj]
        other = str(rng.choice(others_in_scene)) if others_in_scene else "table"
        tail = str(rng.choice(verb.tails)).format(side=_side(rng), other=other)
        t_reach = t
        t_start = t_reach + reach_time + 0.15
        t_end = t_start + duration
        t_free = t_end + 0.15 + rng.uniform(0.5, 0.8) * action_spacing
        action = ActionPlan(
            index=k, obj=obj, verb=verb, motion=motion, tail=tail, hand=str(rng.choice(["right", "left"], p=[0.75, 0.25])),
            t_reach=t_reach, t_start=t_start, t_end=t_end, t_free=t_free,
            start_pos=start, start_rot=rot[obj], end_pos=end, end_rot=end_rot, yaw_change=float(dyaw),
            lift_height=float(lift), bend=float(rng.uniform(-0.06, 0.06)) if motion in ("transfer", "slide") else 0.0,
            tilt_axis=tilt_axis, tilt_angle=float(tilt_angle),
            shake_hz=float(rng.uniform(2.5, 3.5)), narrated_obj=obj,
        )
        # failure injection, decided here so that annotations, frames and labels agree
        statics = [o for o in chosen if o != obj]
        if statics and rng.random() < rates.static_object_narration:
            action.narrated_obj = str(rng.choice(statics))
            action.failures.append("static_object_narration")
        if rng.random() < rates.abrupt_camera_motion:
            when = float(rng.uniform(t_start + 0.2, t_end - 0.3))
            action.abrupt = (when, float(rng.choice([-1, 1]) * rng.uniform(0.45, 0.7)), float(rng.uniform(-0.25, 0.25)))
            action.failures.append("abrupt_camera_motion")
        if rng.random() < rates.textureless_view:
            action.failures.append("textureless_view")
        occupied[obj] = end
        rot[obj] = end_rot
        plans.append(action)
        t = t_free + float(rng.uniform(0.2, 0.8)) * action_spacing
    duration = t + float(rng.uniform(0.3, 0.8))

    eye = np.array([rng.uniform(-0.52, -0.42), rng.uniform(-0.08, 0.08), rng.uniform(1.36, 1.5)])
    target = np.array([rng.uniform(0.0, 0.12), rng.uniform(-0.06, 0.06), TABLE_TOP_Z])
    n_drift = 6
    drift = np.stack(
        [rng.uniform(0.01, 0.04, n_drift), rng.uniform(0.05, 0.35, n_drift), rng.uniform(0, 2 * np.pi, n_drift), np.arange(n_drift) % 3], 1
    )
    sway = np.stack([rng.uniform(*head_sway_m, 6), rng.uniform(0.08, 0.4, 6), rng.uniform(0, 2 * np.pi, 6), np.arange(6) % 3], 1)
    n_turns = int(rng.poisson(duration / 3.0))
    turns = np.stack(
        [
            rng.uniform(0, duration, n_turns), rng.uniform(0.15, 0.35, n_turns), rng.uniform(0.4, 1.5, n_turns),
            rng.choice([-1, 1], n_turns) * rng.uniform(0.05, 0.12, n_turns), rng.uniform(-0.05, 0.05, n_turns),
        ],
        1,
    ).reshape(n_turns, 5)
    head = HeadPlan(eye=eye, target=target, drift=drift, sway=sway, turns=turns, follow=float(rng.uniform(0.35, 0.6)))
    corrupt = str(rng.choice(["truncated", "garbled"])) if rng.random() < rates.corrupt_video else None
    return VideoPlan(
        index=index, duration=duration, fps=fps, objects=tuple(chosen), initial_pos=initial_pos, initial_rot=initial_rot,
        actions=plans, head=head, fovy_deg=float(rng.uniform(*fovy_range)), corrupt=corrupt,
    )
