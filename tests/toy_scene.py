"""Analytic ray-cast RGB-D clips with exact ground truth, for the extraction tests and the speed bench (no MuJoCo).

A textured table plane (world z = 0, z up), a static textured box and a moving textured box, seen by a pinhole
camera with OpenCV axes. Every pixel's ray is intersected with the plane and both boxes (slab method); the nearest
hit gives depth (camera z), the object mask, and colour from a smooth random texture looked up at the hit's surface
coordinates, times Lambertian shading from a fixed light so a static surface keeps its colour while the camera moves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.camera.pinhole import Intrinsics, backproject
from tasks.extract.clip import ClipInput
from tasks.geometry import rigid, rotation_from_axis_angle, transform_points

TEXEL_M = 0.002  # texture resolution on every surface
LIGHT = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])


@dataclass(frozen=True)
class Box:
    half_extents: np.ndarray  # (3,) metres
    texture: np.ndarray  # (S, S, 3) float32 in [0, 1]


@dataclass
class ToyClip:
    clip: ClipInput
    world_from_object: np.ndarray  # (T, 4, 4) of the moving box
    start_positions: np.ndarray  # (T, 3) GT: start-frame visible surface centroid moved with the object, start camera
    start_rotations: np.ndarray  # (T, 3, 3) GT: object rotation relative to frame 0, in start-camera coordinates


def smooth_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Colourful band-limited periodic noise: white noise low-passed by Gaussians of a few widths in the Fourier
    domain (periodic, so the wrapping lookup has no seams). KLT needs corners at the pixel scale, colored ICP
    colour variation at the voxel scale."""
    frequency = np.fft.fftfreq(size)
    squared = frequency[:, None] ** 2 + frequency[None, :] ** 2
    spectrum = np.fft.fft2(rng.normal(size=(3, size, size)))
    texture = np.zeros((3, size, size))
    for sigma, weight in ((1.5, 0.5), (4.0, 0.8), (12.0, 1.0)):
        field = np.fft.ifft2(spectrum * np.exp(-2.0 * (np.pi * sigma) ** 2 * squared)).real
        texture += weight * field / field.std()
    texture = (texture - texture.min()) / (texture.max() - texture.min())
    return np.ascontiguousarray(texture.transpose(1, 2, 0), dtype=np.float32)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """world_from_camera for a camera at `eye` looking at `target`, world z up: columns are the camera's
    right (x), down (y) and forward (z) axes in world coordinates."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return rigid(np.stack([right, np.cross(forward, right), forward], axis=1), eye)


def _in_front(world_from_object: np.ndarray, eye: np.ndarray, distance: float) -> np.ndarray:
    """object_from_hand: a block `distance` from the object toward the camera at `eye`, its broad face turned to
    the camera and tilted so that its sides show too."""
    toward = np.linalg.inv(world_from_object)[:3, :3] @ (eye - world_from_object[:3, 3])
    toward /= np.linalg.norm(toward)
    facing = look_at(np.zeros(3), -toward)[:3, :3]  # camera-like axes: z away from the camera
    return rigid(facing @ rotation_from_axis_angle([1.0, 1.0, 0.0], 0.6), distance * toward)


def _lookup(texture: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping texture lookup at surface coordinates in metres: (N,) -> (N, 3)."""
    size = texture.shape[0]
    x, y = s / TEXEL_M, t / TEXEL_M
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0, x1, y1 = x0 % size, y0 % size, (x0 + 1) % size, (y0 + 1) % size
    return ((1 - fx) * (1 - fy) * texture[y0, x0] + fx * (1 - fy) * texture[y0, x1]
            + (1 - fx) * fy * texture[y1, x0] + fx * fy * texture[y1, x1])


def _hit_box(origin: np.ndarray, rays: np.ndarray, box: Box, world_from_box: np.ndarray):
    """Slab intersection of rays (N, 3) from `origin` (world) with an oriented box: per ray the distance along
    the ray (inf on a miss), the world normal and the two surface coordinates of the hit face."""
    distance = np.full(len(rays), np.inf)
    normal_world = np.zeros_like(rays)
    s, t = np.zeros(len(rays)), np.zeros(len(rays))
    # Only rays passing within the box's bounding sphere can hit it: |(c - o) x d| / |d| <= radius.
    to_centre = world_from_box[:3, 3] - origin
    miss_distance = np.linalg.norm(np.cross(to_centre, rays), axis=1) / np.linalg.norm(rays, axis=1)
    candidates = np.nonzero(miss_distance <= np.linalg.norm(box.half_extents))[0]
    if len(candidates) == 0:
        return distance, normal_world, s, t
    box_from_world = np.linalg.inv(world_from_box)
    o = transform_points(box_from_world, origin[None])[0]
    d = rays[candidates] @ box_from_world[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-box.half_extents - o) / d
        t2 = (box.half_extents - o) / d
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    t_enter, face_axis = near.max(axis=1), near.argmax(axis=1)
    hit = (t_enter <= far.min(axis=1)) & (t_enter > 0)
    distance[candidates] = np.where(hit, t_enter, np.inf)
    local = o + d * np.where(hit, t_enter, 0.0)[:, None]
    rows = np.arange(len(candidates))
    normal_local = np.zeros_like(local)
    normal_local[rows, face_axis] = np.sign(local[rows, face_axis])
    normal_world[candidates] = normal_local @ world_from_box[:3, :3].T
    # Surface coordinates: the two in-face axes, offset per face so each face shows its own part of the texture.
    s[candidates] = local[rows, (face_axis + 1) % 3] + 0.3 * face_axis + 0.15 * (normal_local[rows, face_axis] > 0)
    t[candidates] = local[rows, (face_axis + 2) % 3] + 0.2 * face_axis
    return distance, normal_world, s, t


def render(world_from_camera: np.ndarray, intrinsics: Intrinsics, size: tuple[int, int], table_texture: np.ndarray,
           boxes: list[tuple[Box, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame: RGB uint8 (H, W, 3), depth float32 (H, W) camera z in metres (0 where nothing is hit), and the
    index of the visible surface per pixel (-1 table or nothing, i for boxes[i])."""
    height, width = size
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    # Rays with camera z = 1, so the distance along a ray is the depth itself.
    rays_cam = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                         np.ones_like(u)], axis=-1).reshape(-1, 3)
    rays = rays_cam @ world_from_camera[:3, :3].T
    origin = world_from_camera[:3, 3]

    with np.errstate(divide="ignore", invalid="ignore"):
        table_distance = np.where(rays[:, 2] < 0, -origin[2] / rays[:, 2], np.inf)
    table_hit = origin + rays * np.where(np.isfinite(table_distance), table_distance, 0.0)[:, None]
    table_hit_inside = np.all(np.abs(table_hit[:, :2]) < 1.0, axis=1)
    distance = np.where(table_hit_inside, table_distance, np.inf)
    surface = np.full(len(rays), -1)
    color = _lookup(table_texture, table_hit[:, 0], table_hit[:, 1]).reshape(-1, 3)
    shading = np.full(len(rays), 0.35 + 0.65 * LIGHT[2])
    for index, (box, world_from_box) in enumerate(boxes):
        box_distance, normal, s, t = _hit_box(origin, rays, box, world_from_box)
        nearer = box_distance < distance
        distance = np.where(nearer, box_distance, distance)
        surface[nearer] = index
        color[nearer] = _lookup(box.texture, s[nearer] + 0.5, t[nearer] + 0.5).reshape(-1, 3)
        shading[nearer] = 0.35 + 0.65 * np.clip(normal[nearer] @ LIGHT, 0.0, 1.0)
    visible = np.isfinite(distance)
    rgb = np.where(visible[:, None], color * shading[:, None], 0.0)
    depth = np.where(visible, distance, 0.0).astype(np.float32)
    return ((rgb * 255).round().astype(np.uint8).reshape(height, width, 3), depth.reshape(height, width),
            surface.reshape(height, width))


def _ease(fraction: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero velocity at both ends, like a reach-and-place."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(fraction, 0.0, 1.0))


def make_clip(num_frames: int = 30, size: tuple[int, int] = (240, 320), fps: float = 20.0, camera_motion: bool = True,
              object_translation=(0.10, 0.04, 0.08), object_rotation_deg: float = 35.0, seed: int = 0,
              clip_id: str = "toy-clip", occluded_frames: tuple[int, int] | None = None,
              held_by_hand: bool = False, reaching_arm: bool = False, head_turn_deg: float = 0.0) -> ToyClip:
    """A clip of a box picked up, carried and turned while the camera sways like a head; frame 0 is the start.

    `occluded_frames` (first, last): over those frames a textured plate (the "hand", marked in `hand_masks`) slides
    across halfway between the camera and the box and hides it completely; elsewhere it is out of view.
    `held_by_hand`: a textured block (the "hand", marked in `hand_masks`) 8 cm in front of the box, tilted, moves
    rigidly with it over the whole clip, as the hand that carries it: 4-8 % of the box shows at the ends of a
    20-frame clip, none mid-clip.
    `reaching_arm`: a textured bar (the wearer's forearm, marked in no mask) grips the box from the side and moves
    rigidly with it over the whole clip; the clip's `lead_in` pairs its start frame with one from half a second
    before, when the box rested where it starts and the arm was still 15 cm nearer the wearer.
    `head_turn_deg`: the gaze also swings sideways by this much over the clip, as a head turning to look at
    something else (the image slides by a good part of its width)."""
    rng = np.random.default_rng(seed)
    height, width = size
    focal = 0.9 * width
    intrinsics = Intrinsics(focal, focal, (width - 1) / 2, (height - 1) / 2)
    table_texture = smooth_texture(rng, 512)
    moving = Box(np.array([0.05, 0.04, 0.03]), smooth_texture(rng))
    static = Box(np.array([0.04, 0.06, 0.05]), smooth_texture(rng))
    world_from_static = rigid(rotation_from_axis_angle([0, 0, 1], 0.4), np.array([-0.15, 0.10, 0.05]))

    fraction = _ease(np.linspace(0.0, 1.0, num_frames))
    axis = rng.normal(size=3)
    start_rotation = rotation_from_axis_angle([0, 0, 1], rng.uniform(-0.5, 0.5))
    world_from_object = np.stack([
        rigid(rotation_from_axis_angle(axis, np.radians(object_rotation_deg) * f) @ start_rotation,
              np.array([0.0, 0.0, 0.03]) + f * np.asarray(object_translation)) for f in fraction])

    phase = np.linspace(0.0, 1.0, num_frames)
    sway = camera_motion * np.stack([0.04 * np.sin(2.1 * phase + 0.3), 0.03 * np.sin(3.3 * phase),
                                     0.02 * np.sin(2.7 * phase + 1.0)], axis=1)
    gaze = camera_motion * np.stack([0.05 * np.sin(1.7 * phase), 0.04 * np.sin(2.3 * phase + 0.5),
                                     np.zeros(num_frames)], axis=1)
    eye, target = np.array([0.05, -0.45, 0.40]), np.array([0.0, 0.02, 0.03])
    turn = np.radians(head_turn_deg) * phase
    sideways = np.stack([np.cos(turn), np.zeros(num_frames), np.zeros(num_frames)], axis=1)
    ahead = np.linalg.norm(target - eye)
    gaze = gaze + ahead * np.tan(turn)[:, None] * sideways
    world_from_camera = np.stack([look_at(eye + sway[i], target + gaze[i]) for i in range(num_frames)])

    occluder = Box(np.array([0.06, 0.06, 0.005]), smooth_texture(rng))
    if held_by_hand:
        hand = Box(np.array([0.055, 0.045, 0.012]), smooth_texture(rng))
        object_from_hand = _in_front(world_from_object[num_frames // 2], eye, 0.08)
    if reaching_arm:
        arm = Box(np.array([0.07, 0.02, 0.02]), smooth_texture(rng))
        object_from_arm = rigid(np.eye(3), np.array([moving.half_extents[0] + arm.half_extents[0], 0.0, 0.0]))
    frames, depth, masks, hands = [], [], [], []
    for i in range(num_frames):
        boxes = [(moving, world_from_object[i]), (static, world_from_static)]
        if held_by_hand:
            boxes.append((hand, world_from_object[i] @ object_from_hand))
        if reaching_arm:
            boxes.append((arm, world_from_object[i] @ object_from_arm))
        if occluded_frames is not None and occluded_frames[0] <= i <= occluded_frames[1]:
            # Facing the camera, halfway to the box, sliding 1 cm per frame across the view.
            camera_from_plate = rigid(np.eye(3), np.zeros(3))
            object_camera = transform_points(np.linalg.inv(world_from_camera[i]), world_from_object[i][:3, 3][None])[0]
            camera_from_plate[:3, 3] = 0.5 * object_camera + np.array([0.01 * (i - occluded_frames[0]) - 0.01, 0, 0])
            boxes.append((occluder, world_from_camera[i] @ camera_from_plate))
        rgb, z, surface = render(world_from_camera[i], intrinsics, size, table_texture, boxes)
        frames.append(rgb), depth.append(z), masks.append(surface == 0), hands.append(surface == 2)
    frames, depth, masks, hands = np.stack(frames), np.stack(depth), np.stack(masks), np.stack(hands)

    clip = ClipInput(clip_id=clip_id, object_name="box", frames=frames, timestamps=np.arange(num_frames) / fps,
                     intrinsics=intrinsics, depth=depth, masks=masks, world_from_camera=world_from_camera,
                     dataset="toy", hand_masks=hands if occluded_frames is not None or held_by_hand else None)
    if reaching_arm:
        earlier_camera = look_at(eye + sway[0] + np.array([0.01, 0.0, 0.005]), target + gaze[0])
        reaching = rigid(np.eye(3), np.array([0.0, -0.15, 0.02])) @ world_from_object[0] @ object_from_arm
        rgb, z, surface = render(earlier_camera, intrinsics, size, table_texture,
                                 [(moving, world_from_object[0]), (static, world_from_static), (arm, reaching)])
        clip.lead_in = ClipInput(clip_id=clip_id, object_name="box", frames=np.stack([rgb, frames[0]]),
                                 timestamps=np.array([-0.5, 0.0]), intrinsics=intrinsics, depth=np.stack([z, depth[0]]),
                                 masks=np.stack([surface == 0, masks[0]]),
                                 world_from_camera=np.stack([earlier_camera, world_from_camera[0]]), dataset="toy")
    start_positions, start_rotations = ground_truth(clip, world_from_object)
    return ToyClip(clip, world_from_object, start_positions, start_rotations)


def ground_truth(clip: ClipInput, world_from_object: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """DESIGN.md's ground truth: the centroid of the object's surface visible in frame 0, moved rigidly with the
    object, in the start camera; and the relative rotation R0 R_obj(t) R_obj(0)^T R0^T."""
    v, u = np.nonzero(clip.masks[0])
    surface_cam0 = backproject(np.stack([u, v], axis=1).astype(np.float64), clip.depth[0][v, u], clip.intrinsics)
    cam0_from_world = np.linalg.inv(clip.world_from_camera[0])
    object0_from_cam0 = np.linalg.inv(world_from_object[0]) @ clip.world_from_camera[0]
    centroid_object = transform_points(object0_from_cam0, surface_cam0).mean(axis=0)
    positions = np.stack([transform_points(cam0_from_world @ pose, centroid_object[None])[0]
                          for pose in world_from_object])
    r0 = cam0_from_world[:3, :3]
    rotations = np.stack([r0 @ pose[:3, :3] @ world_from_object[0][:3, :3].T @ r0.T for pose in world_from_object])
    return positions, rotations
