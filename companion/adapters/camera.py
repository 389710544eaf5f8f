# Charter: the marker camera: frames from a V4L2 device, a video file, a folder of
# images or a stream of PGM/PPM frames on stdin; ArUco markers found with OpenCV (marker
# id = beacon id); each marker's centre undistorted with the camera's intrinsics and
# turned into a bearing in the body frame (clockwise from the nose, the mounting yaw
# added). Needs the `camera` extra.
"""ArUco marker beacons: detection and bearings (``beacon-camera``)."""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.errors import ConfigError

#: image files a folder source reads, in name order
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: a marker with a corner nearer the image border than this (px) is cut off: dropped
BORDER_PX = 3.0


def cv2():
    """OpenCV, or a ConfigError naming the extra."""
    try:
        import cv2 as _cv2
    except ImportError:
        raise ConfigError("beacon-camera", "needs OpenCV: pip install -e '.[camera]'") from None
    return _cv2


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Intrinsics (px) and OpenCV's distortion: a ``pinhole`` lens (k1, k2, p1, p2, k3; the
    model of ``cv2.calibrateCamera``) or a ``fisheye`` (k1..k4, ``cv2.fisheye``: the angle
    from the axis mapped to a radius, which sees 70 deg and more off the axis, where a
    pinhole's image plane runs out)."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    lens: str = "pinhole"

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def coefficients(self) -> np.ndarray:
        return np.array(self.distortion, dtype=float)


def load_intrinsics(path, lens: str = "pinhole") -> Intrinsics:
    """OpenCV's calibration file (YAML, XML or JSON, as ``calibrateCamera`` or
    ``cv2.fisheye.calibrate`` samples write it: ``camera_matrix`` and
    ``distortion_coefficients``; ``K``/``D`` also read), for a ``lens`` of that model.

    The file is read as a scenario is (a regular UTF-8 text file of at most
    ``MAX_SCENARIO_BYTES``) and handed to OpenCV from memory; whatever is wrong with it,
    or with the numbers in it, is one ConfigError naming the file."""
    from companion.adapters import files

    key = "camera.intrinsics_file"
    where = f"{key} {str(path)!r}"
    text = files.read_text(path, key, files.MAX_SCENARIO_BYTES)
    cv = cv2()
    try:
        fs = cv.FileStorage(text, cv.FILE_STORAGE_READ | cv.FILE_STORAGE_MEMORY)
    except (cv.error, SystemError):    # OpenCV's parser raises, the binding wraps it
        fs = None
    if fs is None or not fs.isOpened():
        raise ConfigError(where, "is not valid OpenCV YAML, XML or JSON")
    try:
        k = next((fs.getNode(n).mat() for n in ("camera_matrix", "K", "cameraMatrix")
                  if not fs.getNode(n).empty()), None)
        d = next((fs.getNode(n).mat() for n in ("distortion_coefficients", "D",
                                                  "dist_coeffs", "distCoeffs")
                  if not fs.getNode(n).empty()), None)
    except (cv.error, SystemError):
        raise ConfigError(where, "is not valid OpenCV YAML, XML or JSON") from None
    finally:
        fs.release()
    if not isinstance(k, np.ndarray) or k.shape != (3, 3):
        raise ConfigError(where, "has no 3x3 camera_matrix")
    n = 4 if lens == "fisheye" else 5
    dist = tuple(float(x) for x in (d.ravel() if isinstance(d, np.ndarray) else ()))[:n]
    fx, fy, cx, cy = (float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy, *dist)):
        raise ConfigError(where, "has a camera_matrix or distortion value that is not finite")
    if not (fx > 0.0 and fy > 0.0 and cx >= 0.0 and cy >= 0.0):
        raise ConfigError(where, "camera_matrix needs fx, fy > 0 and cx, cy >= 0",
                          (fx, fy, cx, cy))
    return Intrinsics(fx, fy, cx, cy, dist + (0.0,) * (n - len(dist)), lens)


def camera_intrinsics(cam) -> Intrinsics:
    """The intrinsics of a scenario's ``camera:`` section (inline or from its file)."""
    if cam.intrinsics:
        return Intrinsics(*cam.intrinsics[:4], cam.intrinsics[4], cam.lens)
    return load_intrinsics(cam.intrinsics_file, cam.lens)


@dataclass(frozen=True, slots=True)
class Detection:
    """One marker in one frame."""

    beacon_id: int
    bearing_rad: float        # horizontal, clockwise from the nose (right +)
    elevation_rad: float      # below the optical axis: +
    centre_px: tuple[float, float]
    side_px: float            # mean edge length in the image


#: a fisheye frame is searched in virtual pinhole views with their axes this far right of
#: the lens's axis, deg, each this wide to either side (neighbours overlap by 20 deg: a
#: marker narrower than that is whole in one of them)
FISHEYE_VIEWS_DEG = (-50.0, 0.0, 50.0)
FISHEYE_VIEW_HALF_DEG = 35.0


def _diagonals_cross(n: np.ndarray) -> tuple[float, float]:
    """Where the diagonals of the quad ``n`` (4 x 2, normalised image plane) cross: the
    square's centre, exact under perspective (unlike the corners' mean)."""
    (x1, y1), (x2, y2), (x3, y3), (x4, y4) = n
    den = (x1 - x3) * (y2 - y4) - (y1 - y3) * (x2 - x4)
    if abs(den) < 1e-12:
        return float(n[:, 0].mean()), float(n[:, 1].mean())
    a = x1 * y3 - y1 * x3
    b = x2 * y4 - y2 * x4
    return (float((a * (x2 - x4) - (x1 - x3) * b) / den),
            float((a * (y2 - y4) - (y1 - y3) * b) / den))


class MarkerCamera:
    """Find markers and give their bearings.

    Parameters
    ----------
    intrinsics : Intrinsics
    mount_yaw_rad : float
        The camera's optical axis from the vehicle's nose, clockwise +.
    dictionary : str
        An ``cv2.aruco`` predefined dictionary name (``DICT_4X4_50``).
    min_marker_px : float
        Markers smaller than this (mean edge, px) are dropped.
    """

    def __init__(self, intrinsics: Intrinsics, mount_yaw_rad: float = 0.0,
                 dictionary: str = "DICT_4X4_50", min_marker_px: float = 30.0):
        cv = self.cv = cv2()
        self.intrinsics = intrinsics
        self.mount_yaw_rad = mount_yaw_rad
        self.min_marker_px = min_marker_px
        self._k, self._d = intrinsics.matrix, intrinsics.coefficients
        self._fisheye = intrinsics.lens == "fisheye"
        self._views = None            # a fisheye's virtual views, made on first use
        params = cv.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv.aruco.ArucoDetector(
            cv.aruco.getPredefinedDictionary(getattr(cv.aruco, dictionary)), params)

    def detect(self, image) -> list[Detection]:
        """The markers fully in view, big enough, in one frame (BGR or grey)."""
        cv = self.cv
        grey = image if image.ndim == 2 else cv.cvtColor(image, cv.COLOR_BGR2GRAY)
        if self._fisheye:
            return self._detect_fisheye(grey)
        return [self._bearing(bid, q, side) for bid, q, side in self._quads(grey)]

    def _quads(self, grey):
        """(id, corners px, mean edge px) of the markers whole in ``grey`` and big enough."""
        corners, ids, _rejected = self._detector.detectMarkers(grey)
        if ids is None:
            return []
        h, w = grey.shape[:2]
        out = []
        for quad, bid in zip(corners, ids.ravel(), strict=True):
            q = quad.reshape(4, 2).astype(float)
            if (q[:, 0].min() < BORDER_PX or q[:, 1].min() < BORDER_PX
                    or q[:, 0].max() > w - 1 - BORDER_PX or q[:, 1].max() > h - 1 - BORDER_PX):
                continue                          # partly out of the frame: not guessed
            side = float(np.mean(np.hypot(*(np.roll(q, -1, axis=0) - q).T)))
            if side < self.min_marker_px:
                continue
            out.append((int(bid), q, side))
        return out

    def _detect_fisheye(self, grey) -> list[Detection]:
        """A fisheye frame seen through virtual pinhole views (``FISHEYE_VIEWS_DEG``, each
        ``FISHEYE_VIEW_HALF_DEG`` wide each way, at the lens's focal length): the markers
        are found where they are squares in perspective, not curved as at a fisheye's edge
        (where the detector's straight edges miss the corners by tenths of a degree, and
        beyond 60 deg do not decode). A marker whole in two views is taken from the one
        whose axis is nearer."""
        cv = self.cv
        if self._views is None:
            self._views = self._fisheye_views()
        best: dict[int, tuple[float, Detection]] = {}
        for yaw, (m1, m2), k_inv in self._views:
            view = cv.remap(grey, m1, m2, cv.INTER_LINEAR, borderMode=cv.BORDER_CONSTANT,
                            borderValue=0)
            for bid, q, side in self._quads(view):
                n = np.column_stack((q, np.ones(4))) @ k_inv.T      # normalised, this view
                x, y = _diagonals_cross(n[:, :2])
                d = self._detection(bid, x, y, yaw, q.mean(axis=0), side)
                off = abs(math.atan2(x, 1.0))
                if bid not in best or off < best[bid][0]:
                    best[bid] = (off, d)
        return [d for _off, d in best.values()]

    def _fisheye_views(self):
        """The virtual views: (yaw from the axis, remap maps, inverse camera matrix)."""
        cv = self.cv
        f = float(self.intrinsics.fx)
        half = math.radians(FISHEYE_VIEW_HALF_DEG)
        size = int(math.ceil(2.0 * f * math.tan(half)))
        k = np.array([[f, 0.0, (size - 1) / 2.0], [0.0, f, (size - 1) / 2.0], [0.0, 0.0, 1.0]])
        views = []
        for yaw_deg in FISHEYE_VIEWS_DEG:
            a = math.radians(yaw_deg)
            # the view's axis turned right by a about the camera's y (down): R maps a ray of
            # the lens's frame into the view's
            r = np.array([[math.cos(a), 0.0, -math.sin(a)], [0.0, 1.0, 0.0],
                          [math.sin(a), 0.0, math.cos(a)]])
            maps = cv.fisheye.initUndistortRectifyMap(self._k, self._d, r, k, (size, size),
                                                      cv.CV_16SC2)
            views.append((a, maps, np.linalg.inv(k)))
        return views

    def _bearing(self, bid: int, quad_px: np.ndarray, side_px: float) -> Detection:
        """The ray to the marker's centre: its corners undistorted to the normalised image
        plane, where the square's centre is where its diagonals cross (exact under
        perspective, unlike the corners' mean)."""
        n = self.cv.undistortPoints(quad_px.reshape(-1, 1, 2), self._k, self._d).reshape(4, 2)
        x, y = _diagonals_cross(n)
        return self._detection(bid, x, y, 0.0, quad_px.mean(axis=0), side_px)

    def _detection(self, bid, x, y, view_yaw_rad, centre_px, side_px) -> Detection:
        """The bearing and elevation of the ray (x, y, 1) of a view turned ``view_yaw_rad``
        right of the optical axis."""
        c, s = math.cos(view_yaw_rad), math.sin(view_yaw_rad)
        rx, rz = c * x + s, -s * x + c          # the ray in the lens's frame (y unchanged)
        bearing = math.atan2(rx, rz) + self.mount_yaw_rad
        bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
        return Detection(bid, bearing, math.atan2(y, math.hypot(rx, rz)),
                         (float(centre_px[0]), float(centre_px[1])), side_px)

    def annotate(self, image, detections) -> np.ndarray:
        """A copy of the frame with each marker outlined and its bearing written."""
        cv = self.cv
        out = image.copy() if image.ndim == 3 else cv.cvtColor(image, cv.COLOR_GRAY2BGR)
        for d in detections:
            x, y = (int(round(v)) for v in d.centre_px)
            cv.circle(out, (x, y), 4, (0, 0, 255), -1)
            cv.putText(out, f"{d.beacon_id}: {math.degrees(d.bearing_rad):+.2f} deg",
                       (x + 6, y - 6), cv.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1)
        return out


def read_netpbm(stream):
    """One binary PGM (P5) or PPM (P6) image of 8 bits from ``stream`` (a binary file) as
    a grey numpy image; None at the end of the stream. The format of ``ffmpeg -f image2pipe
    -c:v pgm -`` and of any program that writes raw frames one after another.

    Raises
    ------
    ConfigError
        A header that is not 8-bit P5/P6, or a frame cut off.
    """
    fields: list[bytes] = []
    while len(fields) < 4:
        line = stream.readline()
        if not line:
            if fields:
                raise ConfigError("--source", "the frame stream ended inside a header", "-")
            return None
        fields += line.split(b"#", 1)[0].split()
    magic, w, h, maxval = fields[:4]
    if magic not in (b"P5", b"P6") or maxval != b"255" or not (w.isdigit() and h.isdigit()):
        raise ConfigError("--source", "stdin frames must be 8-bit binary PGM (P5) or PPM (P6)",
                          b" ".join(fields[:4]).decode("ascii", "replace"))
    width, height, depth = int(w), int(h), 1 if magic == b"P5" else 3
    if not (0 < width <= 1 << 14 and 0 < height <= 1 << 14):
        raise ConfigError("--source", "stdin frame size out of range", f"{width}x{height}")
    data = stream.read(width * height * depth)
    if len(data) < width * height * depth:
        raise ConfigError("--source", "the frame stream ended inside a frame", "-")
    image = np.frombuffer(data, dtype=np.uint8).reshape(height, width, depth)
    if depth == 1:
        return image[:, :, 0]
    return cv2().cvtColor(image, cv2().COLOR_RGB2GRAY)


class FrameSource:
    """Frames with their capture time (s): a V4L2 device (``/dev/video0`` or ``0``), a
    video file, a folder of images (in name order), or ``-``: a stream of binary PGM/PPM
    frames on stdin (a renderer, a camera tool or ``ffmpeg -f image2pipe -c:v pgm -``).
    Files are timed by frame index over their frame rate; a device and stdin by the wall
    clock at capture (arrival)."""

    def __init__(self, source: str, fps: float | None = None):
        cv = self.cv = cv2()
        self._files: list[Path] | None = None
        self._cap = None
        self._pipe = None
        self._k = 0
        path = Path(source)
        self.live = False
        if source == "-":
            self._pipe = sys.stdin.buffer
            self.live = True
            self.fps = fps or 30.0
        elif path.is_dir():
            self._files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._files:
                raise ConfigError("--source", "no images in this folder", source)
            self.fps = fps or 30.0
        else:
            device = source.isdigit() or source.startswith("/dev/video")
            self._cap = (cv.VideoCapture(int(source) if source.isdigit() else source,
                                         cv.CAP_V4L2) if device else cv.VideoCapture(source))
            if not self._cap.isOpened():
                raise ConfigError("--source", "cannot open it as a camera or a video", source)
            self.live = device
            self.fps = fps or (self._cap.get(cv.CAP_PROP_FPS) or 30.0)

    def __iter__(self):
        return self

    def __next__(self):
        k = self._k
        if self._pipe is not None:
            image = read_netpbm(self._pipe)
            if image is None:
                raise StopIteration
        elif self._files is not None:
            if k >= len(self._files):
                raise StopIteration
            image = self.cv.imread(str(self._files[k]), self.cv.IMREAD_GRAYSCALE)
            if image is None:
                raise ConfigError("--source", "cannot read this image", str(self._files[k]))
        else:
            ok, image = self._cap.read()
            if not ok:
                raise StopIteration
        self._k += 1
        t_s = time.time() if self.live else k / self.fps
        return t_s, image

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
