"""Random motion over a sequence: smooth walks, walks on the field, the rolling ball and the robot's
head-camera path."""

from __future__ import annotations

import math

import cv2
import numpy as np

from dflow.data.synthetic.spl.camera import _camera_rotation, _image_motion
from dflow.data.synthetic.spl.geometry import BALL_RADIUS_M, CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M
from dflow.data.synthetic.spl.objects import _Ball
from dflow.data.synthetic.spl.table import SequenceSpec


def _smooth_walk(rng: np.random.Generator, frames: int, step_std: float, smooth_frames: float) -> np.ndarray:
    """A zero-mean smooth random process, (frames,); step_std sets its frame-to-frame change."""
    half = 20
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / smooth_frames) ** 2)
    walk = np.cumsum(rng.standard_normal(frames + 2 * half) * step_std)
    smooth = np.convolve(walk, kernel / kernel.sum(), mode="valid")
    return smooth - smooth.mean()


def _walk_on_field(
    rng: np.random.Generator,
    frames: int,
    start_xy_m: np.ndarray,
    heading_rad: float,
    speed_m_per_frame: float,
    turn_rad_per_frame: float,
    limit_xy_m: tuple[float, float],
    *,
    wobble_rad: float,
    target_xy_m: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (F, 2) and headings (F,) of a slow walk that turns back before leaving `limit_xy_m`, or
    heads for target_xy_m (F, 2) (the ball) and stops close to it; wobble_rad scales the heading jitter."""
    positions = np.empty((frames, 2))
    headings = np.empty(frames)
    x, y, heading = float(start_xy_m[0]), float(start_xy_m[1]), heading_rad
    wobble = _smooth_walk(rng, frames, 1.0, 3.0) * wobble_rad
    for i in range(frames):
        positions[i], headings[i] = (x, y), heading + wobble[i]
        if speed_m_per_frame <= 0:
            continue  # standing: the body keeps its heading
        step = speed_m_per_frame
        if target_xy_m is not None:
            to_x, to_y = target_xy_m[i, 0] - x, target_xy_m[i, 1] - y
            if math.hypot(to_x, to_y) < 0.35:
                step = 0.0
            else:
                heading += 0.2 * math.remainder(math.atan2(to_y, to_x) - heading, 2 * math.pi)
        elif abs(x + 0.5 * math.cos(heading)) > limit_xy_m[0] or abs(y + 0.5 * math.sin(heading)) > limit_xy_m[1]:
            # Half a metre ahead is past the limit: steer smoothly to the centre, not bounce (keeps frames coherent).
            heading += 0.25 * math.remainder(math.atan2(-y, -x) - heading, 2 * math.pi)
        else:
            heading += turn_rad_per_frame
        x = min(max(x + step * math.cos(heading), -limit_xy_m[0]), limit_xy_m[0])
        y = min(max(y + step * math.sin(heading), -limit_xy_m[1]), limit_xy_m[1])
    return positions, headings


def _ball_motion(rng: np.random.Generator, frames: int, *, kicks: bool) -> _Ball:
    """A ball rolling with friction, bouncing off the carpet edge, spinning; in a game kicked now and then."""
    position = np.array([rng.uniform(-4.2, 4.2), rng.uniform(-2.8, 2.8)])
    angle = rng.uniform(-math.pi, math.pi)
    velocity = rng.uniform(0.0, 0.12 if kicks else 0.06) * np.array([math.cos(angle), math.sin(angle)])
    orientation = _camera_rotation(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3))
    centres, orientations = np.empty((frames, 3)), np.empty((frames, 3, 3))
    limit = np.array([CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M]) - BALL_RADIUS_M
    for i in range(frames):
        centres[i] = (position[0], position[1], BALL_RADIUS_M)
        orientations[i] = orientation
        if kicks and rng.random() < 0.05:
            angle = rng.uniform(-math.pi, math.pi)
            velocity = rng.uniform(0.05, 0.18) * np.array([math.cos(angle), math.sin(angle)])
        position = position + velocity
        bounced = np.abs(position) > limit  # past the carpet edge: back onto it, rebounding
        position = np.clip(position, -limit, limit)
        velocity[bounced] *= -1
        distance = float(np.linalg.norm(velocity))
        if distance > 1e-6:
            axis = np.array([-velocity[1], velocity[0], 0.0]) / distance
            orientation = cv2.Rodrigues(axis * distance / BALL_RADIUS_M)[0] @ orientation
        velocity = velocity * 0.96
    return _Ball(centres, orientations)


def _walk_path(
    rng: np.random.Generator, frames: int, ball: _Ball | None, spec: SequenceSpec, static: bool
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Where the robot stands or walks: positions (F, 2), headings (F,), its speed and whether it
    walks after the ball (only in a game)."""
    limit = (CARPET_HALF_LENGTH_M - 0.25, CARPET_HALF_WIDTH_M - 0.25)
    start = rng.uniform(-1, 1, size=2) * limit
    heading0 = rng.uniform(-math.pi, math.pi)
    speed_m_per_frame = 0.0 if static else rng.uniform(0.015, 0.05)
    chase = spec.recording == "Game" and ball is not None and not static and rng.random() < 0.6
    turn = 0.0 if static else rng.normal(0, 0.02)
    target = ball.centre_m[:, :2] if chase else None
    wobble = 0.004 if static else 0.05
    xy, heading = _walk_on_field(
        rng, frames, start, heading0, speed_m_per_frame, turn, limit, wobble_rad=wobble, target_xy_m=target
    )
    return xy, heading, speed_m_per_frame, chase


def _scan_head(rng: np.random.Generator, frames: int, static: bool) -> tuple[np.ndarray, np.ndarray]:
    """Head yaw and pitch down (F,) of a head panning and tilting in slow sinusoids, faster while walking."""
    t = np.arange(frames)
    if static:
        pan_deg, pan_period, tilt_deg, tilt_period = (15, 50), (100, 260), (0, 5), (90, 220)
    else:
        pan_deg, pan_period, tilt_deg, tilt_period = (25, 65), (50, 120), (0, 12), (30, 100)
    pan_amp = math.radians(rng.uniform(*pan_deg))
    head_yaw = pan_amp * np.sin(2 * np.pi * t / rng.uniform(*pan_period) + rng.uniform(0, 2 * np.pi))
    head_yaw += math.radians(rng.uniform(-25, 25))
    tilt_amp = math.radians(rng.uniform(*tilt_deg))
    pitch = math.radians(rng.uniform(2, 32)) + tilt_amp * np.sin(
        2 * np.pi * t / rng.uniform(*tilt_period) + rng.uniform(0, 6.3)
    )
    return head_yaw, pitch


def _track_ball(
    rng: np.random.Generator, ball: _Ball, xy: np.ndarray, heading: np.ndarray, camera_height_m: float, static: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Head yaw and pitch down (F,) looking at the ball within the head's joint limits, low-pass
    filtered like a tracking controller."""
    offset = ball.centre_m[:, :2] - xy
    head_yaw = np.clip(np.unwrap(np.arctan2(offset[:, 1], offset[:, 0]) - heading), -2.0, 2.0)
    pitch = np.clip(np.arctan2(camera_height_m, np.linalg.norm(offset, axis=1)), math.radians(2), math.radians(34))
    follow = 0.2 if static else 0.5
    for i in range(1, len(xy)):
        head_yaw[i] = head_yaw[i - 1] + follow * (head_yaw[i] - head_yaw[i - 1])
        pitch[i] = pitch[i - 1] + follow * (pitch[i] - pitch[i - 1])
    return head_yaw + _smooth_walk(rng, len(xy), 0.01 if static else 0.04, 2.0), pitch


def _body_motion(
    rng: np.random.Generator, frames: int, static: bool, pitch: np.ndarray, camera_height_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, camera height and pitch (F,): a standing robot keeps still but for servo jitter; walking
    sways the torso sideways, bobs it and nods the head at the step frequency (aliased by the frame rate)."""
    step_phase = rng.uniform(0, 2 * np.pi) + np.arange(frames) * rng.uniform(1.5, 2.8)
    height = camera_height_m + rng.uniform(-0.02, 0.02)
    if static:
        roll = _smooth_walk(rng, frames, 0.001, 2.0)
        return roll, height + 0.001 * np.sin(0.1 * step_phase), pitch
    roll = math.radians(rng.uniform(1.5, 3.5)) * np.sin(step_phase) + _smooth_walk(rng, frames, 0.004, 2.0)
    height = height + rng.uniform(0.008, 0.014) * np.cos(2 * step_phase)
    return roll, height, pitch + math.radians(rng.uniform(0.5, 1.2)) * np.sin(2 * step_phase + 0.5)


def _plan_camera(
    rng: np.random.Generator, frames: int, ball: _Ball | None, spec: SequenceSpec, camera_height_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """The robot's head camera: positions (F, 3), rotations (F, 3, 3), image motion (F, 2) and a description.

    A Static robot stands while its head scans slowly or follows the ball sluggishly; a Dynamic one
    walks (in a game often after the ball) while its head scans faster or tracks the ball.
    """
    static = spec.motion == "Static"
    xy, heading, speed_m_per_frame, chase = _walk_path(rng, frames, ball, spec, static)
    mode = "track ball" if ball is not None and rng.random() < (0.7 if spec.recording == "Game" else 0.25) else "scan"
    if mode == "scan":
        head_yaw, pitch = _scan_head(rng, frames, static)
    else:
        head_yaw, pitch = _track_ball(rng, ball, xy, heading, camera_height_m, static)
    pitch = pitch + _smooth_walk(rng, frames, 0.003 if static else 0.01, 2.0)
    roll, height, pitch = _body_motion(rng, frames, static, pitch, camera_height_m)
    yaw = heading + head_yaw
    positions = np.column_stack([xy, np.broadcast_to(height, (frames,))])
    rotations = np.stack([_camera_rotation(y, p, r) for y, p, r in zip(yaw, pitch, roll, strict=True)])
    description = {
        "head_motion": mode,
        "walk_speed_m_per_frame": round(float(speed_m_per_frame), 4),
        "walks_to_ball": chase,
    }
    return positions, rotations, _image_motion(rotations), description
