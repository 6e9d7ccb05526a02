"""Everything random about one video: the weather and its colours, the vessel's roll, pitch and
heading, the coast, the boats, and the wave and cloud textures."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dflow.data.synthetic.smd.textures import (
    _CLOUD_LEVELS,
    _SEA_LEVELS,
    CLOUD_TEXELS,
    SEA_TEXELS,
    _levels,
    _mip_atlas,
    _periodic_noise,
    _smoothstep,
)

FPS = 15.0
FIRST_VIDEO_NUMBER = 788  # MVI_0788, as the on-board videos of SMD start
WEATHERS = ("bright", "overcast", "dusk")


@dataclass
class _Boat:
    x_m: float  # lateral position (right of the initial heading) at t = 0
    z_m: float  # range ahead
    speed_m_s: float  # lateral drift
    length_m: float
    freeboard_m: float
    cabin: tuple[float, float, float]  # (start, end) as fractions of the length, height in metres
    mast_m: float
    hull_rgb: tuple[float, float, float]
    cabin_rgb: tuple[float, float, float]


@dataclass
class _Video:
    name: str
    gt_name: str
    weather: str
    hfov_deg: float
    camera_height_m: float
    horizon_row_fraction: float
    roll_deg: np.ndarray  # (frames,)
    pitch_deg: np.ndarray
    yaw_rad: np.ndarray
    zenith_rgb: np.ndarray
    horizon_rgb: np.ndarray
    haze_rgb: np.ndarray
    sea_deep_rgb: np.ndarray
    sea_far_rgb: np.ndarray
    cloud_rgb: np.ndarray
    cloud_shadow_rgb: np.ndarray
    sun_rgb: np.ndarray
    sun_azimuth_rad: float
    sun_elevation_rad: float
    sun_strength: float
    glint_strength: float
    cloud_cover: float
    haze_elevation_rad: float
    wave_contrast: float
    wind_m_s: tuple[float, float]
    wave_velocity_texels: tuple[tuple[float, float], tuple[float, float]]
    exposure: float
    noise_sigma: float
    blur_px_at_640: float
    vignette: float
    coast: np.ndarray | None  # (COAST_SAMPLES,) elevation of the land's top in radians, by azimuth
    coast_rgb: np.ndarray
    boats: list[_Boat]
    coast_haze: float
    swell_levels: np.ndarray | None = None  # (_SEA_LEVELS, SEA_TEXELS, SEA_TEXELS) wave height, per level
    chop_levels: np.ndarray | None = None  # the same for the chop, which moves on its own
    cloud_atlas: np.ndarray | None = None  # cloud density in [0, 1], every level (see _mip_atlas)


COAST_SAMPLES = 4096


def _jitter(rng: np.random.Generator, rgb, amount: float) -> np.ndarray:
    """A colour varied by up to +-amount per channel, (3, 1, 1) float32 RGB (planar, see render.py)."""
    colour = np.asarray(rgb, np.float32) * (1 + rng.uniform(-amount, amount, 3).astype(np.float32))
    return np.clip(colour, 0.0, 1.0).reshape(3, 1, 1)


def _motion(rng: np.random.Generator, frames: int, periods_s: tuple[float, float]) -> np.ndarray:
    """A smooth (frames,) signal within +-1: two sinusoids with random periods and phases."""
    t = np.arange(frames) / FPS
    return sum(
        share * np.sin(2 * np.pi * t / rng.uniform(*periods_s) + rng.uniform(0, 2 * np.pi)) for share in (0.75, 0.25)
    )


def _coast_profile(rng: np.random.Generator, hfov_rad: float) -> np.ndarray:
    """Elevation (radians) of the coast's top by azimuth over the full circle; 0 where there is open sea."""
    hills = _periodic_noise(rng, (1, COAST_SAMPLES), 1.6, (1.0, 1.0), low_cut=2.0)[0]
    hills = (hills - hills.min()) / max(float(np.ptp(hills)), 1e-6)
    profile = (
        rng.uniform(0.004, 0.012) * (0.35 + hills)
        + 0.0015 * _periodic_noise(rng, (1, COAST_SAMPLES), 0.6, (1, 1), 40)[0]
    )
    azimuth = np.linspace(-np.pi, np.pi, COAST_SAMPLES, endpoint=False)
    # The land spans one stretch of the horizon, starting somewhere near the view.
    start = rng.uniform(-0.8, 0.2) * hfov_rad
    span = rng.uniform(0.6, 1.6) * hfov_rad
    ramp = 0.04 * hfov_rad
    inside = _smoothstep(start, start + ramp, azimuth) * (1 - _smoothstep(start + span - ramp, start + span, azimuth))
    profile = profile * inside
    if rng.random() < 0.5:  # a city: blocks of buildings on part of the coast
        x = start + rng.uniform(0.1, 0.5) * span
        end = x + rng.uniform(0.15, 0.4) * span
        while x < end:
            width = rng.uniform(0.004, 0.02) * hfov_rad
            tall = rng.uniform(0.004, 0.02) * (2.5 if rng.random() < 0.15 else 1.0)
            block = (azimuth >= x) & (azimuth < x + width)
            profile[block] = np.maximum(profile[block], tall)
            x += width * rng.uniform(0.8, 1.5)
    return np.maximum(profile, 0).astype(np.float32)


def _sample_boats(rng: np.random.Generator, hfov_rad: float, camera_height_m: float, frames: int) -> list[_Boat]:
    boats = []
    duration = frames / FPS
    for k in range(int(rng.integers(2, 6))):
        big = k == 0 or rng.random() < 0.4  # at least one ship that rises above the horizon
        z_m = float(rng.uniform(400, 2500) if big else rng.uniform(120, 900))
        length = float(rng.uniform(60, 180) if big else rng.uniform(6, 25))
        bearing = rng.uniform(-0.45, 0.45) * hfov_rad
        speed = float(rng.uniform(-1, 1) * (8 if big else 5))
        x_m = math.tan(bearing) * z_m - speed * duration / 2  # in view around mid-video
        if big:
            height = float(rng.uniform(1.3, 3.0) * camera_height_m)
            start = rng.uniform(0.0, 0.65)
            cabin = (start, start + rng.uniform(0.12, 0.3), height)
            freeboard = float(rng.uniform(0.06, 0.12) * length)
        else:
            start = rng.uniform(0.2, 0.5)
            cabin = (start, start + rng.uniform(0.2, 0.4), float(rng.uniform(0.1, 0.2) * length))
            freeboard = float(rng.uniform(0.06, 0.1) * length)
        hull = (rng.uniform(0.05, 0.2),) * 3 if rng.random() < 0.6 else tuple(rng.uniform(0.1, 0.5, 3) * [1, 0.5, 0.4])
        cabin_rgb = tuple(rng.uniform(0.75, 0.95, 3)) if rng.random() < 0.7 else tuple(rng.uniform(0.3, 0.7, 3))
        mast = float(cabin[2] * rng.uniform(1.2, 1.6)) if rng.random() < 0.6 else 0.0
        boats.append(_Boat(x_m, z_m, speed, length, freeboard, cabin, mast, hull, cabin_rgb))
    return boats


def _weather(rng: np.random.Generator, weather: str) -> tuple[dict, dict]:
    """The weather's colours as {_Video field: (base colour, jitter)}, and the _Video fields of its
    sun, cloud cover, haze and exposure."""
    if weather == "bright":
        zenith, horizon, haze = (0.16, 0.36, 0.72), (0.62, 0.76, 0.9), (0.8, 0.85, 0.9)
        sea_deep, sea_far = (0.03, 0.12, 0.22), (0.35, 0.5, 0.62)
        cloud, shadow = (0.97, 0.97, 0.97), (0.62, 0.66, 0.74)
        sun, sun_elev, sun_strength, glint = (1.0, 0.97, 0.88), rng.uniform(0.08, 0.35), 1.0, rng.uniform(0.5, 1.0)
        cover, haze_elev, exposure = rng.uniform(0.1, 0.45), rng.uniform(0.02, 0.05), rng.uniform(0.95, 1.1)
    elif weather == "overcast":
        grey = rng.uniform(0.55, 0.75)
        zenith, horizon, haze = (grey * 0.85, grey * 0.88, grey * 0.92), (grey, grey * 1.02, grey * 1.04), (grey,) * 3
        sea_deep, sea_far = (0.12, 0.16, 0.17), (grey * 0.7, grey * 0.75, grey * 0.76)
        cloud, shadow = (grey * 1.1,) * 3, (grey * 0.7,) * 3
        sun, sun_elev, sun_strength, glint = (1.0, 1.0, 1.0), rng.uniform(0.1, 0.4), 0.15, rng.uniform(0.0, 0.15)
        cover, haze_elev, exposure = rng.uniform(0.6, 0.9), rng.uniform(0.04, 0.09), rng.uniform(0.9, 1.05)
    else:  # dusk
        zenith, horizon, haze = (0.12, 0.16, 0.34), (0.95, 0.58, 0.34), (0.85, 0.56, 0.42)
        sea_deep, sea_far = (0.03, 0.04, 0.09), (0.5, 0.32, 0.26)
        cloud, shadow = (0.9, 0.55, 0.45), (0.3, 0.22, 0.3)
        sun, sun_elev, sun_strength, glint = (1.0, 0.75, 0.4), rng.uniform(0.01, 0.06), 1.0, rng.uniform(0.7, 1.0)
        cover, haze_elev, exposure = rng.uniform(0.2, 0.6), rng.uniform(0.02, 0.05), rng.uniform(0.85, 1.0)
    colours = {
        "zenith_rgb": (zenith, 0.08),
        "horizon_rgb": (horizon, 0.06),
        "haze_rgb": (haze, 0.05),
        "sea_deep_rgb": (sea_deep, 0.2),
        "sea_far_rgb": (sea_far, 0.1),
        "cloud_rgb": (cloud, 0.03),
        "cloud_shadow_rgb": (shadow, 0.08),
    }
    return colours, {
        "sun_rgb": np.asarray(sun, np.float32).reshape(3, 1, 1),
        "sun_elevation_rad": float(sun_elev),
        "sun_strength": float(sun_strength),
        "glint_strength": float(glint),
        "cloud_cover": float(cover),
        "haze_elevation_rad": float(haze_elev),
        "exposure": float(exposure),
    }


def _vessel_motion(
    rng: np.random.Generator, frames: int, sea_state: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll and pitch in degrees of a vessel in a swell, and its drifting heading in radians; (frames,) each."""
    roll = rng.uniform(1.0, 4.5) * sea_state * _motion(rng, frames, (6.0, 12.0)) + rng.uniform(-1.5, 1.5)
    pitch = rng.uniform(0.3, 1.2) * sea_state * _motion(rng, frames, (4.0, 8.0))
    yaw = rng.uniform(-0.3, 0.3) + rng.uniform(-0.01, 0.01) * np.arange(frames) / FPS
    yaw = yaw + math.radians(rng.uniform(0.3, 1.5)) * _motion(rng, frames, (8.0, 16.0))
    return roll, pitch, yaw


def _wave_velocity(rng: np.random.Generator, sea_state: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Texels per frame of the swell and of the chop, which runs slower and a little across it."""
    wave_speed = 0.6 + 1.6 * sea_state
    angle = rng.uniform(0, 2 * np.pi)
    return tuple((s * math.cos(a), s * math.sin(a)) for s, a in ((wave_speed, angle), (0.6 * wave_speed, angle + 0.8)))


def _sea_and_cloud_textures(rng: np.random.Generator, cloud_cover: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The swell's and the chop's pre-filtered levels and the cloud atlas (see _Video)."""
    # Swell (long crests across the view) and chop; both tile, so the water can scroll forever.
    swell = _periodic_noise(rng, (SEA_TEXELS, SEA_TEXELS), 1.4, (1.0, 2.5), low_cut=3.0)
    chop = _periodic_noise(rng, (SEA_TEXELS, SEA_TEXELS), 0.9, (1.0, 1.5), low_cut=10.0)
    density = _periodic_noise(rng, CLOUD_TEXELS, 1.6, (1.0, 1.8), low_cut=1.5)
    density += 0.25 * _periodic_noise(rng, CLOUD_TEXELS, 0.8, (1.0, 1.0), low_cut=20.0)
    # Cover c leaves the cloud-free fraction 1 - c of the sky, with soft edges.
    threshold = float(np.quantile(density, 1 - cloud_cover))
    clouds = _smoothstep(threshold - 0.4, threshold + 0.9, density)
    return _levels(swell, _SEA_LEVELS), _levels(0.6 * chop, _SEA_LEVELS), _mip_atlas(_levels(clouds, _CLOUD_LEVELS))


def _sample_video(seed: int, index: int, frames: int) -> _Video:
    """Everything random about video `index`, independent of the frame size and of other videos."""
    rng = np.random.default_rng([seed, index, 0])
    weather = WEATHERS[int(rng.integers(len(WEATHERS)))] if index >= len(WEATHERS) else WEATHERS[index]
    hfov_deg = float(rng.uniform(45, 65))
    hfov_rad = math.radians(hfov_deg)
    camera_height_m = float(rng.uniform(6, 16))
    sea_state = float(rng.uniform(0.4, 1.0))
    colours, sun_and_sky = _weather(rng, weather)
    roll, pitch, yaw = _vessel_motion(rng, frames, sea_state)
    wave_velocity = _wave_velocity(rng, sea_state)
    horizon_row_fraction = float(rng.uniform(0.35, 0.6))
    jittered = {name: _jitter(rng, rgb, amount) for name, (rgb, amount) in colours.items()}
    # The arguments below are evaluated, and so drawn, in the order they are written.
    video = _Video(
        name=f"MVI_{FIRST_VIDEO_NUMBER + index:04d}_VIS_OB",
        gt_name=f"MVI_{FIRST_VIDEO_NUMBER + index:04d}_VIS_OB{'_' if index % 2 == 0 else ''}HorizonGT",
        weather=weather,
        hfov_deg=hfov_deg,
        camera_height_m=camera_height_m,
        horizon_row_fraction=horizon_row_fraction,
        roll_deg=roll,
        pitch_deg=pitch,
        yaw_rad=yaw,
        **jittered,
        **sun_and_sky,
        sun_azimuth_rad=float(rng.uniform(-0.4, 0.4) * hfov_rad),
        wave_contrast=float(0.25 + 0.35 * sea_state),
        wind_m_s=(float(rng.uniform(-15, 15)), float(rng.uniform(-5, 5))),
        wave_velocity_texels=wave_velocity,
        noise_sigma=float(rng.uniform(0.008, 0.02) * (1.6 if weather == "dusk" else 1.0)),
        blur_px_at_640=float(rng.uniform(0.4, 0.9)),
        vignette=float(rng.uniform(0.1, 0.3)),
        coast=_coast_profile(rng, hfov_rad) if rng.random() < 0.5 else None,
        coast_rgb=_jitter(rng, (0.22, 0.26, 0.24) if weather != "dusk" else (0.12, 0.1, 0.14), 0.2),
        boats=_sample_boats(rng, hfov_rad, camera_height_m, frames),
        coast_haze=float(rng.uniform(0.35, 0.65)),
    )
    video.swell_levels, video.chop_levels, video.cloud_atlas = _sea_and_cloud_textures(rng, video.cloud_cover)
    return video
