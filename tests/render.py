"""Images of ArUco markers at known places, for the camera's tests: each marker a square in
3D (the camera frame: x right, y down, z forward), drawn through an ideal pinhole and then
through OpenCV's distortion model exactly, a pinhole's or a fisheye's (every output pixel
looks up where its ray falls in the ideal image), with optional blur and noise."""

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
    """Markers given by the 3D corners (camera frame) of their quiet zones, far first. A
    fisheye frame is drawn at twice the size and shrunk (its warp is far from linear
    across a marker: drawn once, interpolation moved marker centres by 0.1-0.16 deg at
    40-50 deg off the axis; twice the size, under 0.07 deg)."""
    if intr.lens == "fisheye":
        s = FISHEYE_SUPERSAMPLE
        big = Intrinsics(intr.fx * s, intr.fy * s, (intr.cx + 0.5) * s - 0.5,
                         (intr.cy + 0.5) * s - 0.5, intr.distortion, intr.lens)
        out = cv2.resize(_draw(big, quads, (size[0] * s, size[1] * s), dictionary), size,
                         interpolation=cv2.INTER_AREA)
    else:
        out = _draw(intr, quads, size, dictionary)
    if blur_px:
        out = cv2.GaussianBlur(out, (0, 0), blur_px)
    if noise:
        rng = np.random.default_rng(seed)
        out = np.clip(out + noise * rng.standard_normal(out.shape, dtype=np.float32), 0,
                      255).astype(np.uint8)
    return out


def _draw(intr: Intrinsics, quads, size, dictionary) -> np.ndarray:
    """The markers through the lens, nothing else."""
    w, h = size
    k, (iw, ih), lens_map = _lens(intr, w, h)                  # the ideal image, drawn first
    ideal = np.full((ih, iw), 170, np.uint8)                   # a grey wall
    for beacon_id, pts in quads:
        if np.any(pts[:, 2] <= 0.05):
            continue
        img = _marker_image(dictionary, beacon_id)
        uv = (k @ (pts / pts[:, 2:3]).T).T[:, :2].astype(np.float32)
        lo = np.maximum(np.floor(uv.min(axis=0)) - 2, 0).astype(int)
        hi = np.minimum(np.ceil(uv.max(axis=0)) + 2, (iw, ih)).astype(int)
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
    if lens_map is None:
        return ideal
    return cv2.remap(ideal, lens_map[..., 0], lens_map[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=170)


@functools.lru_cache(maxsize=64)
def _marker_image(dictionary: str, beacon_id: int, px: int = 200) -> np.ndarray:
    """The marker with its white quiet zone, ``px`` pixels across the black square."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    q = int(round(QUIET * px))
    img = np.full((px + 2 * q, px + 2 * q), 255, np.uint8)
    img[q:q + px, q:q + px] = cv2.aruco.generateImageMarker(d, beacon_id, px)
    return img


#: a fisheye is rendered out to this angle from its axis (beyond: the grey wall), and at
#: this many times the frame's size
FISHEYE_MAX_DEG = 78.0
FISHEYE_SUPERSAMPLE = 2


@functools.lru_cache(maxsize=8)
def _lens(intr: Intrinsics, w: int, h: int):
    """The ideal pinhole image the markers are drawn in, and each output pixel's place in
    it: (its camera matrix, its (width, height), the map or None when the lens has no
    distortion). A pinhole's ideal image is the frame itself; a fisheye's is a wider
    pinhole of the same focal length, big enough for every ray the frame sees out to
    FISHEYE_MAX_DEG."""
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float32),
                                np.arange(h, dtype=np.float32)), axis=-1).reshape(-1, 1, 2)
    if intr.lens != "fisheye":
        if not any(intr.distortion):
            return intr.matrix, (w, h), None
        m = cv2.undistortPoints(grid, intr.matrix, intr.coefficients, P=intr.matrix)
        return intr.matrix, (w, h), m.reshape(h, w, 2)
    xy = cv2.fisheye.undistortPoints(grid, intr.matrix, intr.coefficients).reshape(-1, 2)
    inside = np.hypot(xy[:, 0], xy[:, 1]) <= math.tan(math.radians(FISHEYE_MAX_DEG))
    half = np.abs(xy[inside]).max(axis=0)
    iw, ih = (int(math.ceil(2 * f * e)) + 4 for f, e in zip((intr.fx, intr.fy), half,
                                                            strict=True))
    k = np.array([[intr.fx, 0.0, iw / 2.0], [0.0, intr.fy, ih / 2.0], [0.0, 0.0, 1.0]])
    m = np.column_stack((k[0, 0] * xy[:, 0] + k[0, 2], k[1, 1] * xy[:, 1] + k[1, 2]))
    m[~inside] = -1.0
    return k, (iw, ih), m.astype(np.float32).reshape(h, w, 2)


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
