"""Images of ArUco markers at known places, for the camera's tests: each marker a square in
3D (the camera frame: x right, y down, z forward), drawn through an ideal pinhole and then
through OpenCV's distortion model exactly (every output pixel looks up where it was
before distortion), with optional blur and noise."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from companion.adapters.camera import Intrinsics

#: the quiet zone around a marker, as a fraction of its side
QUIET = 0.25


@dataclass(frozen=True)
class Marker:
    beacon_id: int
    bearing_deg: float        # of its centre, clockwise from the optical axis
    range_m: float            # to its centre, horizontally
    side_m: float = 0.4
    height_m: float = 0.0     # below the axis: +
    turn_deg: float = 0.0     # its plane turned about the vertical (0: facing the camera)

    @property
    def centre(self) -> np.ndarray:
        b = math.radians(self.bearing_deg)
        return np.array([self.range_m * math.sin(b), self.height_m, self.range_m * math.cos(b)])

    def corners(self, with_quiet: bool) -> np.ndarray:
        """Its corners in 3D (top-left, top-right, bottom-right, bottom-left, as seen)."""
        h = 0.5 * self.side_m * (1.0 + 2.0 * QUIET if with_quiet else 1.0)
        b = math.radians(self.bearing_deg + self.turn_deg)
        right = np.array([math.cos(b), 0.0, -math.sin(b)])      # in its plane, horizontal
        down = np.array([0.0, 1.0, 0.0])
        c = self.centre
        return np.array([c - h * right - h * down, c + h * right - h * down,
                         c + h * right + h * down, c - h * right + h * down])


def render(intr: Intrinsics, markers, size=(640, 480), dictionary="DICT_4X4_50",
           blur_px: float = 0.0, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """Markers given by bearing and range (:class:`Marker`)."""
    quads = [(m.beacon_id, m.corners(with_quiet=True)) for m in
             sorted(markers, key=lambda m: -m.range_m)]
    return render_quads(intr, quads, size, dictionary, blur_px, noise, seed)


def render_quads(intr: Intrinsics, quads, size=(640, 480), dictionary="DICT_4X4_50",
                 blur_px: float = 0.0, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """Markers given by the 3D corners (camera frame) of their quiet zones, far first."""
    w, h = size
    k = intr.matrix
    ideal = np.full((h, w), 170, np.uint8)                     # a grey wall
    for beacon_id, pts in quads:
        if np.any(pts[:, 2] <= 0.05):
            continue
        img = _marker_image(dictionary, beacon_id)
        uv = (k @ (pts / pts[:, 2:3]).T).T[:, :2].astype(np.float32)
        lo = np.maximum(np.floor(uv.min(axis=0)) - 2, 0).astype(int)
        hi = np.minimum(np.ceil(uv.max(axis=0)) + 2, (w, h)).astype(int)
        if np.any(hi <= lo):
            continue                                           # out of the ideal image
        src = np.float32([[0, 0], [img.shape[1], 0], [img.shape[1], img.shape[0]],
                          [0, img.shape[0]]])
        hom = cv2.getPerspectiveTransform(src, uv - lo.astype(np.float32))
        box = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))         # warp only the marker's box
        layer = cv2.warpPerspective(img, hom, box, flags=cv2.INTER_AREA,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mask = cv2.warpPerspective(np.full(img.shape, 255, np.uint8), hom, box,
                                   flags=cv2.INTER_AREA)
        a = mask.astype(float) / 255.0
        sub = ideal[lo[1]:hi[1], lo[0]:hi[0]]
        ideal[lo[1]:hi[1], lo[0]:hi[0]] = (sub * (1.0 - a) + layer * a).astype(np.uint8)
    out = ideal
    if any(intr.distortion):
        und = _distortion_map(intr, w, h)
        out = cv2.remap(ideal, und[..., 0], und[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=170)
    if blur_px:
        out = cv2.GaussianBlur(out, (0, 0), blur_px)
    if noise:
        rng = np.random.default_rng(seed)
        out = np.clip(out + noise * rng.standard_normal(out.shape, dtype=np.float32), 0,
                      255).astype(np.uint8)
    return out


@functools.lru_cache(maxsize=64)
def _marker_image(dictionary: str, beacon_id: int, px: int = 200) -> np.ndarray:
    """The marker with its white quiet zone, ``px`` pixels across the black square."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    q = int(round(QUIET * px))
    img = np.full((px + 2 * q, px + 2 * q), 255, np.uint8)
    img[q:q + px, q:q + px] = cv2.aruco.generateImageMarker(d, beacon_id, px)
    return img


@functools.lru_cache(maxsize=8)
def _distortion_map(intr: Intrinsics, w: int, h: int) -> np.ndarray:
    """Each distorted pixel's place in the ideal image (where its undistorted ray falls)."""
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float32),
                                np.arange(h, dtype=np.float32)), axis=-1).reshape(-1, 1, 2)
    return cv2.undistortPoints(grid, intr.matrix, intr.coefficients, P=intr.matrix).reshape(
        h, w, 2)


def apparent_side_px(intr: Intrinsics, m: Marker) -> float:
    """The marker's mean edge in an ideal image, px."""
    pts = m.corners(with_quiet=False)
    uv = (intr.matrix @ (pts / pts[:, 2:3]).T).T[:, :2]
    return float(np.mean(np.hypot(*(np.roll(uv, -1, axis=0) - uv).T)))


def wall_marker_quad(centre_ned, side_m: float, cam_ned, cam_yaw_rad: float,
                     facing_deg: float = 270.0) -> np.ndarray:
    """A vertical marker centred at ``centre_ned`` whose face looks toward the NED azimuth
    ``facing_deg`` (270: west), in the frame of a level camera at ``cam_ned`` looking along
    ``cam_yaw_rad``: its quiet zone's corners (top-left, top-right, bottom-right,
    bottom-left as seen by someone it faces)."""
    h = 0.5 * side_m * (1.0 + 2.0 * QUIET)
    c = np.asarray(centre_ned, dtype=float)
    a = math.radians(facing_deg - 90.0)               # the viewer's right
    right, down = np.array([math.cos(a), math.sin(a), 0.0]), np.array([0.0, 0.0, 1.0])
    corners = [c - h * right - h * down, c + h * right - h * down,
               c + h * right + h * down, c - h * right + h * down]
    f = np.array([math.cos(cam_yaw_rad), math.sin(cam_yaw_rad), 0.0])
    r = np.array([-math.sin(cam_yaw_rad), math.cos(cam_yaw_rad), 0.0])
    out = []
    for p in corners:
        v = p - np.asarray(cam_ned, dtype=float)
        out.append((float(v @ r), float(v[2]), float(v @ f)))
    return np.array(out)
