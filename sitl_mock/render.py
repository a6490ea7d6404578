"""The simulated downward camera: perspective warp of the world, plus camera effects.

The ground is a plane, so the view of it from any pose is one homography of
the world's images: :func:`render` warps the orthophoto (bilinear) and the
label image (nearest) with it. Effects – sensor noise, motion blur along
the ground velocity, exposure, JPEG – are drawn from a generator seeded per
frame, so a frame repeats exactly for the same seed and index.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose, ground_to_image_homography
from companion.core.sitemap import World

U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class CameraEffects:
    """Attributes: noise std (0..255 units), exposure time s (blur), exposure gain
    range, JPEG quality (None = no compression)."""

    noise_std: float = 3.0
    exposure_s: float = 0.01
    gain_range: tuple[float, float] = (0.9, 1.1)
    jpeg_quality: int | None = 85

    @classmethod
    def none(cls) -> CameraEffects:
        return cls(0.0, 0.0, (1.0, 1.0), None)


@dataclass(frozen=True)
class Frame:
    """One rendered view: RGB image and the label image of what it shows (0 off-world)."""

    rgb: U8
    labels: U8
    pose: Pose


def world_pixel_to_ground(world: World) -> npt.NDArray[np.float64]:
    """A (3x3): ground (north, east, 1) = A @ (col, row, 1) at pixel centres."""
    return world.grid.north_up_pixel_to_ground()


def view_homography(world: World, pose: Pose, camera: CameraModel) -> npt.NDArray[np.float64]:
    """Homography from world image pixels to camera pixels."""
    return ground_to_image_homography(pose, camera) @ world_pixel_to_ground(world)


def render_clean(world: World, pose: Pose, camera: CameraModel) -> Frame:
    """The view without camera effects."""
    m = view_homography(world, pose, camera)
    size = (camera.width_px, camera.height_px)
    rgb = cv2.warpPerspective(
        world.ortho,
        m,
        size,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
    labels = cv2.warpPerspective(
        world.labels,
        m,
        size,
        flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return Frame(np.asarray(rgb, np.uint8), np.asarray(labels, np.uint8), pose)


def motion_blur(
    rgb: U8,
    velocity_ne_m_s: tuple[float, float],
    pose: Pose,
    camera: CameraModel,
    exposure_s: float,
) -> U8:
    """Blur along the image-plane motion of the ground during the exposure."""
    gsd = max(pose.altitude_m, 0.5) / camera.fx_px  # metres per pixel at the centre
    vn, ve = velocity_ne_m_s
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    forward, right = c * vn + s * ve, -s * vn + c * ve
    du, dv = right * exposure_s / gsd, -forward * exposure_s / gsd
    length = math.hypot(du, dv)
    if length < 1.0:
        return rgb
    k = int(min(31, math.ceil(length))) | 1
    kernel = np.zeros((k, k), np.float32)
    centre = k // 2
    ux, uy = du / length, dv / length
    for t in np.linspace(-centre, centre, 2 * k):
        kernel[round(centre + uy * t), round(centre + ux * t)] = 1.0
    kernel /= kernel.sum()
    return np.asarray(cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REPLICATE), np.uint8)


@functools.lru_cache(maxsize=8)
def _noise_bank(height: int, width: int, std: float, seed: int) -> npt.NDArray[np.int16]:
    """Gaussian noise, rounded, with ``_NOISE_MARGIN`` spare rows to slide over.

    Drawing 640x480x3 normals costs more than the whole warp; a frame takes a
    seeded slice of this bank instead, which is as noisy and as repeatable.
    """
    rng = np.random.default_rng([seed, height, width])
    return np.round(rng.normal(0.0, std, (height + _NOISE_MARGIN, width, 3))).astype(np.int16)


_NOISE_MARGIN = 64


def _sensor_effects(
    frame: Frame,
    velocity_ne_m_s: tuple[float, float],
    camera: CameraModel,
    effects: CameraEffects,
    rng: np.random.Generator,
    seed: int,
) -> U8:
    rgb = motion_blur(frame.rgb, velocity_ne_m_s, frame.pose, camera, effects.exposure_s)
    gain = float(rng.uniform(*effects.gain_range))
    img = np.asarray(cv2.convertScaleAbs(rgb, alpha=gain), np.uint8)
    if effects.noise_std > 0:
        h, w = img.shape[:2]
        bank = _noise_bank(h, w, float(effects.noise_std), seed)
        row = int(rng.integers(0, _NOISE_MARGIN + 1))
        img = np.asarray(cv2.add(img, bank[row : row + h], dtype=cv2.CV_8U), np.uint8)
    return img


def encode_jpeg(rgb: U8, quality: int) -> bytes:
    """RGB image to JPEG bytes."""
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise ValueError("encode_jpeg: OpenCV could not encode the image")
    return bytes(buf)


def apply_effects(
    frame: Frame,
    velocity_ne_m_s: tuple[float, float],
    camera: CameraModel,
    effects: CameraEffects,
    seed: int,
    index: int,
) -> Frame:
    """Noise, blur, exposure and JPEG, deterministic for (seed, index)."""
    rng = np.random.default_rng([seed, index])
    img = _sensor_effects(frame, velocity_ne_m_s, camera, effects, rng, seed)
    if effects.jpeg_quality is not None:
        decoded = cv2.imdecode(
            np.frombuffer(encode_jpeg(img, effects.jpeg_quality), np.uint8), cv2.IMREAD_COLOR
        )
        if decoded is not None:
            img = np.asarray(cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB), np.uint8)
    return Frame(img, frame.labels, frame.pose)


def render_jpeg(
    world: World,
    pose: Pose,
    camera: CameraModel,
    effects: CameraEffects,
    velocity_ne_m_s: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
    index: int = 0,
) -> tuple[bytes, Frame]:
    """What a camera sends: the view with effects as JPEG bytes (quality 85 when the
    effects give none), and the clean frame with its labels."""
    frame = render_clean(world, pose, camera)
    rng = np.random.default_rng([seed, index])
    img = _sensor_effects(frame, velocity_ne_m_s, camera, effects, rng, seed)
    return encode_jpeg(img, effects.jpeg_quality or 85), frame


def render(
    world: World,
    pose: Pose,
    camera: CameraModel,
    effects: CameraEffects | None = None,
    velocity_ne_m_s: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
    index: int = 0,
) -> Frame:
    """The camera's view from ``pose``, with ``effects`` (None: none)."""
    frame = render_clean(world, pose, camera)
    if effects is None:
        return frame
    return apply_effects(frame, velocity_ne_m_s, camera, effects, seed, index)
