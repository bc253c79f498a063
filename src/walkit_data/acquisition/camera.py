"""The walker's lower RGB-D camera: renders legs, feet and the striped floor of a TrialScenario.

Geometry (walker frame: x forward, y left, z up, origin on the floor under the wheel axle): the
camera sits at the back of the walker, `CAMERA_POSITION_M`, looks backwards at the user's legs and
is pitched down by `CAMERA_PITCH_DEG`. The floor pattern is fixed in the world and projected
through the walker's pose, so the stripes move in the image whenever the walker moves (the
background motion the reference study found its model leaning on). Everything that does not
change from frame to frame (pixel rays, floor coordinates and depth, texture, lighting maps,
noise banks) is computed once per trial, so a frame costs well under a millisecond.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from walkit_data.acquisition.body import BodyDimensions, body_pose
from walkit_data.acquisition.scenario import FloatArray, TrialScenario
from walkit_data.errors import WalkitError

U8Array = npt.NDArray[np.uint8]
U16Array = npt.NDArray[np.uint16]
BoolArray = npt.NDArray[np.bool_]

CAMERA_POSITION_M = (-0.05, 0.0, 0.40)
CAMERA_PITCH_DEG = 45.0
CAMERA_HFOV_DEG = 75.0
DEPTH_SATURATED_MM = 65535
TEXTURE_METRES = 4.0
TEXTURE_PIXELS = 500  # 8 mm per texel: small enough to stay in cache while remapping
STRIPE_PERIOD_M = 0.4
FLOOR_FAR_M = 4.5  # rays meeting the floor further away see it at this distance
# The periodic texture is stored padded by more than the farthest floor point on every side, so
# remapping never leaves the array (cv2's out-of-range path is three times slower).
_TEXTURE_PAD = math.ceil((FLOOR_FAR_M + 0.3) * TEXTURE_PIXELS / TEXTURE_METRES)
_SUBPIXEL_SHIFT = 4
_SUBPIXEL = 1 << _SUBPIXEL_SHIFT


class CameraError(WalkitError):
    """The camera model cannot render a trial (e.g. an unknown lighting name)."""


@dataclass(frozen=True)
class Lighting:
    """How a lighting condition shows in the RGB image."""

    gain: float  # overall brightness
    cast: tuple[float, float, float]  # RGB multipliers (colour temperature)
    noise_sd: float  # sensor noise, 8-bit levels
    gradient: float  # brightness change across the image (window light from one side)
    flicker: float  # relative brightness wobble between frames (mains lighting)


LIGHTING: dict[str, Lighting] = {
    "daylight": Lighting(1.05, (1.0, 1.0, 1.03), 2.0, 0.15, 0.0),
    "artificial": Lighting(0.95, (1.08, 1.0, 0.86), 3.0, 0.05, 0.03),
    "dim": Lighting(0.55, (1.0, 0.97, 0.92), 6.0, 0.05, 0.01),
    "window-backlit": Lighting(0.8, (0.97, 1.0, 1.06), 3.5, 0.6, 0.0),
    "default": Lighting(1.0, (1.0, 1.0, 1.0), 2.5, 0.1, 0.0),
}


@dataclass(frozen=True)
class CameraFrame:
    """One rendered frame: RGB (H, W, 3) uint8 in RGB order, depth (H, W) uint16 mm, mask bool."""

    rgb: U8Array
    depth: U16Array
    mask: BoolArray


@functools.lru_cache(maxsize=2)
def floor_texture(seed: int = 7) -> U8Array:
    """The lab floor: grey speckled tiles with light stripes every STRIPE_PERIOD_M (periodic)."""
    rng = np.random.default_rng(seed)
    n = TEXTURE_PIXELS
    texel = TEXTURE_METRES / n
    coarse = rng.normal(0.0, 1.0, (n // 10, n // 10)).astype(np.float32)
    grain = cv2.resize(coarse, (n, n), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0.0, 1.0, (n, n)).astype(np.float32)
    fine = _blur_periodic(fine, 0.8)
    base = 118.0 + 10.0 * grain + 9.0 * fine
    x = (np.arange(n) * texel) % STRIPE_PERIOD_M
    stripe_x = (x < 0.05).astype(np.float32)  # 5 cm stripes across the walking direction
    y = (np.arange(n) * texel) % (2 * STRIPE_PERIOD_M)
    stripe_y = (y < 0.02).astype(np.float32)  # thin lines along it
    lines = np.maximum(stripe_x[None, :], 0.6 * stripe_y[:, None])
    value = base + 85.0 * lines
    texture = np.stack([value * 0.98, value * 1.0, value * 0.94], axis=-1)
    texture = _blur_periodic(texture.astype(np.float32), 0.6)
    return np.clip(texture, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=1)
def padded_replacement_floor() -> U8Array:
    """Another floor for the counterfactual renders: 0.3 m checkerboard tiles, no stripes."""
    n = TEXTURE_PIXELS
    rng = np.random.default_rng(11)
    tile = (np.arange(n) * TEXTURE_METRES / n // 0.25).astype(np.int64)  # 16 tiles: periodic
    board = ((tile[:, None] + tile[None, :]) % 2).astype(np.float32)
    value = 150.0 + 45.0 * board + rng.normal(0.0, 6.0, (n, n)).astype(np.float32)
    texture = np.stack([value * 0.92, value * 0.97, value * 1.02], axis=-1)
    texture = np.clip(_blur_periodic(texture.astype(np.float32), 0.6), 0, 255).astype(np.uint8)
    pad = _TEXTURE_PAD
    return np.ascontiguousarray(np.pad(texture, ((pad, pad), (pad, pad), (0, 0)), mode="wrap"))


@functools.lru_cache(maxsize=2)
def padded_floor_texture(seed: int = 7) -> U8Array:
    """floor_texture() tiled by _TEXTURE_PAD texels on every side (see _TEXTURE_PAD)."""
    texture = floor_texture(seed)
    pad = _TEXTURE_PAD
    return np.ascontiguousarray(np.pad(texture, ((pad, pad), (pad, pad), (0, 0)), mode="wrap"))


def _blur_periodic(image: npt.NDArray[np.float32], sigma: float) -> npt.NDArray[np.float32]:
    # cv2 blurs do not wrap; pad periodically so the tiled texture has no seams.
    pad = int(4 * sigma) + 1
    widths = ((pad, pad), (pad, pad)) + ((0, 0),) * (image.ndim - 2)
    padded = np.pad(image, widths, mode="wrap")
    blurred = cv2.GaussianBlur(padded, (0, 0), sigma)
    return np.asarray(blurred[pad:-pad, pad:-pad], dtype=np.float32)


def _camera_rotation(pitch_deg: float) -> FloatArray:
    """Rows: the camera's x (image right), y (image down), z (optical axis) in the walker frame."""
    pitch = math.radians(pitch_deg)
    optical = np.array([-math.cos(pitch), 0.0, -math.sin(pitch)])
    right = np.array([0.0, 1.0, 0.0])
    down = np.cross(optical, right)
    return np.stack([right, down, optical])


# polygon (fixed point), sort depth (mm), colour, visible plane (normal, d) or None (constant)
_PartSpec = tuple[
    npt.NDArray[np.int32], float, tuple[int, int, int], tuple[FloatArray, float] | None
]


@dataclass(frozen=True)
class _Geometry:
    """Projected body points of a batch of frames: 2 x (8 foot corners + 4 shank axis points)."""

    image: FloatArray  # (n, 24, 2) fixed-point pixel coordinates
    depth_mm: FloatArray  # (n, 24)
    foot_plane_normal: FloatArray  # (n, 2, 3) camera frame
    foot_plane_offset: FloatArray  # (n, 2): normal . X = offset on the foot's top face
    shank_radius_px: FloatArray  # (n, 2, 4) fixed-point
    walker_x: FloatArray
    walker_y: FloatArray
    heading: FloatArray


FLOOR_MODES = ("world", "still", "replaced")


class CameraModel:
    """Renders the lower camera for one trial; `render(t_ns)` gives RGB, depth and the true mask.

    Args:
        scenario: the trial's truth (walker pose, person's body).
        width: image width (protocol [camera].width).
        height: image height.
        seed: seeds the trial's appearance (floor placement, clothes, noise, depth corruption).
        floor: counterfactual switch for what a decoder may read off the floor. "world" (the
            recording): the pattern is fixed in the world and moves in the image with the walker;
            "still": the floor is drawn as at the walker's first pose, in every frame;
            "replaced": another floor (checkerboard tiles of another size and tone, no stripes),
            fixed in the world.
        person: False renders the floor alone (no legs, an empty mask): the person removed.

    Raises:
        CameraError: the scenario's lighting name or the floor mode is unknown.
    """

    def __init__(
        self,
        scenario: TrialScenario,
        *,
        width: int,
        height: int,
        seed: int,
        floor: str = "world",
        person: bool = True,
    ) -> None:
        if floor not in FLOOR_MODES:
            raise CameraError(
                f"unknown floor mode {floor!r} (known: {', '.join(FLOOR_MODES)})",
                trial=scenario.spec.trial,
            )
        self.floor_mode = floor
        self.person = person
        if scenario.lighting not in LIGHTING:
            known = ", ".join(sorted(LIGHTING))
            raise CameraError(
                f"unknown lighting {scenario.lighting!r} (known: {known})",
                trial=scenario.spec.trial,
            )
        self.scenario = scenario
        self.width = width
        self.height = height
        rng = np.random.default_rng(seed)
        self._dims = BodyDimensions(scenario.subject.height_cm / 100.0)
        self._focal = (width / 2) / math.tan(math.radians(CAMERA_HFOV_DEG / 2))
        self._centre = np.array([(width - 1) / 2, (height - 1) / 2])
        self._rotation = _camera_rotation(CAMERA_PITCH_DEG)
        self._position = np.array(CAMERA_POSITION_M)
        self._precompute_floor(rng)
        self._precompute_appearance()
        self._precompute_lighting(rng)
        self._precompute_depth_noise(rng)
        self._corruption = (
            _DepthCorruption(scenario, width, height, rng) if scenario.depth_corrupted else None
        )

    # -- precomputation -------------------------------------------------------------------
    def _precompute_floor(self, rng: np.random.Generator) -> None:
        cols, rows = np.meshgrid(np.arange(self.width), np.arange(self.height))
        rays_cam = np.stack(
            [
                (cols - self._centre[0]) / self._focal,
                (rows - self._centre[1]) / self._focal,
                np.ones_like(cols, dtype=np.float64),
            ],
            axis=-1,
        )
        rays = rays_cam @ self._rotation  # camera -> walker frame (rotation is orthonormal)
        down = np.minimum(rays[..., 2], -1e-3)  # rays above the horizon meet a far floor
        scale = -self._position[2] / down
        horizontal = np.maximum(np.hypot(rays[..., 0], rays[..., 1]), 1e-6)
        scale = np.minimum(scale, FLOOR_FAR_M / horizontal)
        self._ray_x = rays_cam[..., 0].astype(np.float32)
        self._ray_y = rays_cam[..., 1].astype(np.float32)
        self._floor_xy = np.stack(
            [self._position[0] + scale * rays[..., 0], self._position[1] + scale * rays[..., 1]],
            axis=-1,
        ).astype(np.float32)
        self._floor_depth_mm = np.round(scale * 1000.0).astype(np.float32)  # z-depth: ray z=1
        # The walker is put down at a slightly different place on the floor for every trial.
        self._floor_offset = rng.uniform(0.0, TEXTURE_METRES, 2)
        self._floor_angle = math.radians(rng.normal(0.0, 2.0))
        self._texture = (
            padded_replacement_floor() if self.floor_mode == "replaced" else padded_floor_texture()
        )

    def _precompute_appearance(self) -> None:
        # Clothes are the subject's: the same in every trial of that subject.
        subject_rng = np.random.default_rng(
            [int("".join(ch for ch in self.scenario.subject.subject if ch.isdigit()) or 0), 99]
        )
        trousers = [
            (40, 48, 70),
            (30, 30, 34),
            (95, 90, 82),
            (70, 45, 40),
            (55, 75, 60),
            (150, 150, 155),
        ]
        shoes = [(225, 225, 230), (35, 35, 40), (180, 60, 50), (60, 90, 170), (200, 190, 160)]
        self._trouser_colour = trousers[int(subject_rng.integers(len(trousers)))]
        self._shoe_colour = shoes[int(subject_rng.integers(len(shoes)))]
        sock = int(subject_rng.integers(3))
        self._sock_colour = [(230, 230, 230), (40, 40, 45), (190, 150, 120)][sock]
        self._shank_radius = 0.045 * self._dims.height_m / 1.7

    def _precompute_lighting(self, rng: np.random.Generator) -> None:
        light = LIGHTING[self.scenario.lighting]
        gain = light.gain * rng.uniform(0.92, 1.08)
        cast = np.array(light.cast) * rng.uniform(0.97, 1.03, 3)
        side = rng.choice([-1.0, 1.0])
        ramp = np.linspace(-1.0, 1.0, self.width) * side
        spatial = 1.0 + light.gradient * 0.5 * ramp[None, :] * np.ones((self.height, 1))
        vignette_r = np.hypot(
            *np.meshgrid(
                np.linspace(-1, 1, self.width), np.linspace(-1, 1, self.height), indexing="xy"
            )
        )
        spatial = spatial * (1.0 - 0.18 * vignette_r**2)
        self._gain_map = (gain * spatial[..., None] * cast[None, None, :]).astype(np.float32)
        self._flicker = light.flicker
        bank = rng.normal(0.0, light.noise_sd, (8, self.height, self.width, 1))
        self._noise_bank = np.ascontiguousarray(np.repeat(bank.astype(np.float32), 3, axis=-1))

    def _precompute_depth_noise(self, rng: np.random.Generator) -> None:
        # Stereo depth noise is blotchy (spatially correlated), which also keeps PNGs small.
        white = rng.normal(0.0, 1.0, (8, self.height, self.width)).astype(np.float32)
        smooth = np.stack([cv2.GaussianBlur(plane, (0, 0), 1.5) for plane in white])
        self._depth_noise = (smooth / max(float(smooth.std()), 1e-6)).astype(np.float32)
        speckle = rng.random((8, self.height, self.width)) < 0.002
        self._depth_speckle = speckle

    # -- rendering ------------------------------------------------------------------------
    def render(self, t_ns: int) -> CameraFrame:
        """The frame the camera captures at walker time `t_ns`."""
        return next(self.frames([t_ns]))

    def frames(self, times_ns: Sequence[int] | npt.NDArray[np.int64]) -> Iterator[CameraFrame]:
        """Render frames at the given capture times, lazily (one frame in memory at a time).

        The body geometry of all requested times is computed at once (vectorised); the images
        are drawn one by one as the iterator is consumed.
        """
        batch = self.prepare(times_ns)
        for index in range(len(batch)):
            yield batch.render(index)

    def prepare(self, times_ns: Sequence[int] | npt.NDArray[np.int64]) -> FrameBatch:
        """Precompute the body geometry of many capture times; render any of them on demand."""
        times = np.asarray(times_ns, dtype=np.int64)
        return FrameBatch(self, self._geometry(times) if len(times) else None, times)

    def _geometry(self, times: npt.NDArray[np.int64]) -> _Geometry:
        source_t = self.scenario.t_ns.astype(np.float64)
        t_float = times.astype(np.float64)
        pose = body_pose(self.scenario, t_float)
        walker_x = np.interp(t_float, source_t, self.scenario.walker_xy[:, 0])
        walker_y = np.interp(t_float, source_t, self.scenario.walker_xy[:, 1])
        heading = np.interp(t_float, source_t, self.scenario.walker_heading)
        n = len(times)
        dims = self._dims
        scale = dims.height_m / 1.7
        length = dims.foot_length_m
        heel, toe = -0.22 * length, 0.78 * length
        half_width = 0.05 * scale
        sole = -dims.ankle_height_m
        corners = np.array(
            [
                [x, y, z]
                for x in (heel, toe)
                for y in (-half_width, half_width)
                for z in (sole, sole + (0.085 if x == heel else 0.045) * scale)
            ]
        )  # (8, 3) in the foot frame, origin at the ankle
        axis = np.linspace(0.0, 1.0, 4)
        world_points = []
        for side in (0, 1):
            pitch = pose.foot_pitch[side][:, None]
            cp, sp = np.cos(pitch), np.sin(pitch)
            px = cp * corners[None, :, 0] - sp * corners[None, :, 2]
            pz = sp * corners[None, :, 0] + cp * corners[None, :, 2]
            py = np.broadcast_to(corners[None, :, 1], px.shape)
            yaw = pose.foot_yaw[side][:, None]
            cy, sy = np.cos(yaw), np.sin(yaw)
            ankle = pose.ankles[side]
            foot = np.stack(
                [
                    ankle[:, 0:1] + cy * px - sy * py,
                    ankle[:, 1:2] + sy * px + cy * py,
                    ankle[:, 2:3] + pz,
                ],
                axis=-1,
            )  # (n, 8, 3)
            knee = pose.knees[side]
            shank = ankle[:, None, :] + axis[None, :, None] * (knee - ankle)[:, None, :]
            world_points.append(np.concatenate([foot, shank], axis=1))  # (n, 12, 3)
        points = np.concatenate(world_points, axis=1)  # (n, 24, 3)
        cos, sin = np.cos(heading)[:, None], np.sin(heading)[:, None]
        dx = points[..., 0] - walker_x[:, None]
        dy = points[..., 1] - walker_y[:, None]
        local = np.stack([cos * dx + sin * dy, -sin * dx + cos * dy, points[..., 2]], axis=-1)
        cam = (local - self._position) @ self._rotation.T
        z = np.maximum(cam[..., 2], 0.05)
        image = cam[..., :2] / z[..., None] * self._focal + self._centre
        radii = self._shank_radius * (0.8 + 0.35 * axis)
        # Each foot's visible surface: the plane of its top face (corners 1, 3, 5).
        feet = cam.reshape(n, 2, 12, 3)[:, :, :8]
        normals = np.cross(feet[:, :, 5] - feet[:, :, 1], feet[:, :, 3] - feet[:, :, 1])
        offsets = np.sum(normals * feet[:, :, 1], axis=-1)
        return _Geometry(
            foot_plane_normal=normals,
            foot_plane_offset=offsets,
            image=image * _SUBPIXEL,
            depth_mm=z * 1000.0,
            shank_radius_px=(radii[None, None, :] * self._focal / z.reshape(n, 2, 12)[:, :, 8:])
            * _SUBPIXEL,
            walker_x=walker_x,
            walker_y=walker_y,
            heading=heading,
        )

    def _render_one(self, geometry: _Geometry, index: int, t_ns: int) -> CameraFrame:
        if self.floor_mode == "still":
            # The walker's pose at the trial's start, whatever frames this batch holds.
            walker = (
                float(self.scenario.walker_xy[0, 0]),
                float(self.scenario.walker_xy[0, 1]),
                float(self.scenario.walker_heading[0]),
            )
        else:
            walker = (
                float(geometry.walker_x[index]),
                float(geometry.walker_y[index]),
                float(geometry.heading[index]),
            )
        rgb = self._floor(*walker)
        depth = self._floor_depth_mm.copy()
        mask = np.zeros((self.height, self.width), dtype=np.uint8)
        parts = self._parts(geometry, index) if self.person else []
        for polygon, depth_mm, colour, plane in sorted(parts, key=lambda part: -part[1]):
            cv2.fillConvexPoly(rgb, polygon, colour, cv2.LINE_8, _SUBPIXEL_SHIFT)
            cv2.fillConvexPoly(mask, polygon, 255, cv2.LINE_8, _SUBPIXEL_SHIFT)
            if plane is None:
                cv2.fillConvexPoly(depth, polygon, depth_mm, cv2.LINE_8, _SUBPIXEL_SHIFT)
            else:
                self._fill_plane_depth(depth, polygon, plane)
        return CameraFrame(
            rgb=self._light(rgb, t_ns), depth=self._depth(depth, t_ns), mask=mask > 0
        )

    def _fill_plane_depth(
        self,
        depth: npt.NDArray[np.float32],
        polygon: npt.NDArray[np.int32],
        plane: tuple[FloatArray, float],
    ) -> None:
        """Per-pixel depth of a planar surface (n . X = d, camera frame) inside a polygon."""
        points = polygon.reshape(-1, 2) >> _SUBPIXEL_SHIFT
        xs = points[:, 0].tolist()
        ys = points[:, 1].tolist()
        x0 = min(max(min(xs), 0), self.width - 1)
        x1 = min(max(max(xs) + 2, 1), self.width)
        y0 = min(max(min(ys), 0), self.height - 1)
        y1 = min(max(max(ys) + 2, 1), self.height)
        if x1 <= x0 or y1 <= y0:
            return
        local = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        offset = np.array([x0, y0], dtype=np.int32) * _SUBPIXEL
        shifted = (polygon.reshape(-1, 2) - offset).astype(np.int32)
        cv2.fillConvexPoly(local, shifted, 1, cv2.LINE_8, _SUBPIXEL_SHIFT)
        normal, distance = plane
        along = (
            normal[0] * self._ray_x[y0:y1, x0:x1]
            + normal[1] * self._ray_y[y0:y1, x0:x1]
            + normal[2]
        )
        z_mm = 1000.0 * distance / np.where(np.abs(along) < 1e-6, 1e-6, along)
        z_mm = np.clip(z_mm, 100.0, 10_000.0).astype(np.float32)
        np.copyto(depth[y0:y1, x0:x1], z_mm, where=local > 0)

    def _floor(self, walker_x: float, walker_y: float, heading: float) -> U8Array:
        angle = heading + self._floor_angle
        cos, sin = math.cos(angle), math.sin(angle)
        texel = TEXTURE_PIXELS / TEXTURE_METRES
        ox = ((walker_x + self._floor_offset[0]) * texel) % TEXTURE_PIXELS
        oy = ((walker_y + self._floor_offset[1]) * texel) % TEXTURE_PIXELS
        affine = np.array(
            [[cos * texel, -sin * texel, ox], [sin * texel, cos * texel, oy]], dtype=np.float32
        )
        affine[:, 2] += _TEXTURE_PAD
        coords = cv2.transform(self._floor_xy, affine)
        floor = cv2.remap(
            self._texture, coords, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
        return np.ascontiguousarray(floor)

    def _parts(self, geometry: _Geometry, index: int) -> list[_PartSpec]:
        parts: list[_PartSpec] = []
        image = geometry.image[index]
        depth = geometry.depth_mm[index]
        for side in (0, 1):
            base = 12 * side
            foot = image[base : base + 8]
            hull = cv2.convexHull(foot.astype(np.int32))
            plane = (
                geometry.foot_plane_normal[index, side],
                float(geometry.foot_plane_offset[index, side]),
            )
            parts.append((hull, float(depth[base : base + 8].mean()), self._shoe_colour, plane))
            axis = image[base + 8 : base + 12]
            radii = geometry.shank_radius_px[index, side]
            direction = axis[-1] - axis[0]
            norm = math.hypot(float(direction[0]), float(direction[1])) or 1.0
            normal = np.array([-direction[1], direction[0]]) / norm
            offsets = normal[None, :] * radii[:, None]
            left = axis + offsets
            right = axis - offsets
            axis_depth = depth[base + 8 : base + 12]
            for k in range(3):
                quad = np.stack([left[k], left[k + 1], right[k + 1], right[k]]).astype(np.int32)
                colour = self._sock_colour if k == 0 else self._trouser_colour
                shade = 1.0 - 0.06 * k
                # The shank's front surface is a radius nearer than its axis.
                front = float(axis_depth[k] + axis_depth[k + 1]) / 2 - 1000.0 * self._shank_radius
                parts.append(
                    (
                        quad,
                        front,
                        (int(colour[0] * shade), int(colour[1] * shade), int(colour[2] * shade)),
                        None,
                    )
                )
        return parts

    def _light(self, rgb: U8Array, t_ns: int) -> U8Array:
        gain = self._gain_map
        if self._flicker:
            gain = gain * (1.0 + self._flicker * math.sin(t_ns * 6.3e-8))
        noise = self._noise_bank[_noise_index(t_ns, len(self._noise_bank))]
        lit = cv2.add(cv2.multiply(rgb, gain, dtype=cv2.CV_32F), noise)
        return np.asarray(cv2.convertScaleAbs(lit), dtype=np.uint8)

    def _depth(self, depth_mm: npt.NDArray[np.float32], t_ns: int) -> U16Array:
        k = _noise_index(t_ns + 1, len(self._depth_noise))
        sigma = 0.5 + 1.5e-6 * depth_mm * depth_mm
        noisy = depth_mm + sigma * self._depth_noise[k]
        noisy[self._depth_speckle[k]] = 0.0
        out = np.asarray(np.clip(noisy, 0, DEPTH_SATURATED_MM - 1), dtype=np.uint16)
        if self._corruption is not None:
            holes, saturated = self._corruption.regions(t_ns)
            out[holes] = 0
            out[saturated] = DEPTH_SATURATED_MM
        return out


class FrameBatch:
    """Capture times whose geometry is precomputed; `render(i)` draws frame i."""

    def __init__(
        self, model: CameraModel, geometry: _Geometry | None, times: npt.NDArray[np.int64]
    ) -> None:
        self._model = model
        self._geometry = geometry
        self.times_ns = times

    def __len__(self) -> int:
        return len(self.times_ns)

    def render(self, index: int) -> CameraFrame:
        """The frame captured at `times_ns[index]`."""
        if self._geometry is None:
            raise IndexError(index)
        return self._model._render_one(self._geometry, index, int(self.times_ns[index]))


def _noise_index(t_ns: int, count: int) -> int:
    # Noise depends on the capture time only, so render(t) is a pure function of t.
    return int(((t_ns // 1_000_000) * 2_654_435_761) % 4_294_967_296) % count


class _DepthCorruption:
    """Sun-corrupted depth: large zero (holes) and saturated regions drifting slowly."""

    def __init__(
        self, scenario: TrialScenario, width: int, height: int, rng: np.random.Generator
    ) -> None:
        self.width = width
        self.height = height
        self.start_ns = scenario.start_ns
        self.step_ns = 700_000_000
        count = int((scenario.end_ns - scenario.start_ns) // self.step_ns) + 2
        self.keys = rng.normal(0.0, 1.0, (count, 5, 5)).astype(np.float32)
        # Sunlight enters from one side: bias that side towards corruption.
        bias = np.linspace(-0.8, 0.8, 5) * rng.choice([-1.0, 1.0])
        self.keys += bias[None, None, :].astype(np.float32)
        self.hole_level = float(np.quantile(self.keys, 0.68))
        self.saturated_level = float(np.quantile(self.keys, 0.1))

    def regions(self, t_ns: int) -> tuple[BoolArray, BoolArray]:
        position = (t_ns - self.start_ns) / self.step_ns
        k = int(np.clip(math.floor(position), 0, len(self.keys) - 2))
        frac = float(np.clip(position - k, 0.0, 1.0))
        field = (1 - frac) * self.keys[k] + frac * self.keys[k + 1]
        full = cv2.resize(field, (self.width, self.height), interpolation=cv2.INTER_CUBIC)
        return full > self.hole_level, full < self.saturated_level


def encode_jpeg(rgb: U8Array, quality: int = 90) -> bytes:
    """JPEG bytes of an RGB image (cv2 expects BGR)."""
    ok, buffer = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise CameraError("JPEG encoding failed")
    return bytes(buffer)


def encode_png16(depth: U16Array, compression: int = 1) -> bytes:
    """PNG bytes of a 16-bit depth image."""
    params = [
        cv2.IMWRITE_PNG_COMPRESSION,
        compression,
        cv2.IMWRITE_PNG_STRATEGY,
        cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,  # fastest here, and no larger on noisy depth
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_SUB,  # one filter instead of trying all: 40 % faster, as small
    ]
    ok, buffer = cv2.imencode(".png", depth, params)
    if not ok:
        raise CameraError("PNG encoding failed")
    return bytes(buffer)
