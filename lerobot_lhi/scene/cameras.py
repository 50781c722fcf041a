"""The stereo rig (a ZED mini: 63 mm baseline) and its cropped region of interest, rendered offscreen.

The paper crops both camera images around the hole (§3.3). A crop of a pinhole image is exactly a pinhole camera
with a shifted principal point, so both cameras keep parallel optical axes (true stereo parallax) and each gets the
principal-point shift that centres the hole in its own crop.

Default rig: 220 mm from the hole, front-left-above, a 36 mm ROI centred 7 mm in front of the hole (it holds the
whole approach: start tips are <= 14 mm in front and <= 8 mm to the side). f = 782 px at 128 px, close to a
ZED mini's 720p focal length, so a 128 px ROI is about native resolution. The 0.8 mm wire is then ~2.8 px wide at
128 px and ~1.4 px at 64 px: images are rendered at ``render_size`` (128) and area-averaged down to ``image_size``
(64 default), which keeps the wire visible without aliasing (rendering 64 px directly drops wire pixels).
"""

from __future__ import annotations

import contextlib

import cv2
import mujoco
import numpy as np

BASELINE_M = 0.063
RIG_DISTANCE_M = 0.22
# direction from the hole to the rig centre: in front (-x), to the left (-y, where the yawed face turns to), above
RIG_DIRECTION = np.array([-0.60, -0.55, 0.58])
RIG_TARGET = np.array([-0.007, 0.0, -0.0015])  # centre of both crops
ROI_M = 0.036  # width of the cropped field of view at the target (hole and the approach in front of it)
WIRE_GROUP = 2  # flex group of the wire in the MJCF; hidden for the no-wire reference images


class SensorModel:
    """What the camera adds to the rendered light: exposure gain, white balance, per-frame sensor noise.

    Applied at render size (about the sensor's native resolution at the ROI) before area-averaging, as a real
    camera's noise is. Noise is Gaussian with ``noise_std`` 8-bit levels before the gain (a dim scene with the gain
    turned up is noisier), drawn from ``rng``: the same episode seed gives the same frames.
    """

    def __init__(
        self, exposure: float, white_balance: np.ndarray, noise_std: float, rng: np.random.Generator
    ):
        self.gain = (float(exposure) * np.asarray(white_balance, np.float32)).astype(np.float32)
        self.noise_std = float(noise_std) * float(exposure)
        self.rng = rng

    def capture(self, img: np.ndarray) -> np.ndarray:
        out = img.astype(np.float32) * self.gain
        if self.noise_std > 0:
            out += self.rng.standard_normal(img.shape, dtype=np.float32) * self.noise_std
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def skip(self, shape: tuple[int, ...]) -> None:
        """Draw, and drop, the noise of a frame of ``shape`` that is not captured: the frames after it are those
        they would have been had it been."""
        if self.noise_std > 0:
            self.rng.standard_normal(shape, dtype=np.float32)


def _look_frame(forward: np.ndarray) -> np.ndarray:
    """Rotation matrix whose columns are the camera axes x (right), y (up), z (backward) in world coordinates."""
    f = forward / np.linalg.norm(forward)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return np.stack([right, up, -f], axis=1)


def configure_stereo_rig(model: mujoco.MjModel, target: np.ndarray | None = None) -> None:
    """Place the "left"/"right" cameras (parallel axes, 63 mm apart) and centre ``target`` in both crops."""
    target = RIG_TARGET if target is None else np.asarray(target, float)
    d = RIG_DIRECTION / np.linalg.norm(RIG_DIRECTION)
    centre = target + RIG_DISTANCE_M * d
    rot = _look_frame(-d)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    for name, side in (("left", -1.0), ("right", 1.0)):
        cam = model.camera(name)
        pos = centre + side * 0.5 * BASELINE_M * rot[:, 0]
        cam.pos[:] = pos
        cam.quat[:] = quat
        # focal length from the ROI: sensor width spans ROI_M at RIG_DISTANCE_M
        sensor = model.cam_sensorsize[cam.id]
        focal = sensor[0] * RIG_DISTANCE_M / ROI_M
        p_cam = rot.T @ (target - pos)  # target in camera coordinates (z < 0 in front)
        depth = -p_cam[2]
        # principal point (from the sensor centre, length units) = where the target projects
        model.cam_intrinsic[cam.id] = [focal, focal, focal * p_cam[0] / depth, focal * p_cam[1] / depth]


def in_view(points: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
    """Where world ``points`` (n, 3) fall in both eyes' crops at the nominal rig: (n, 2 eyes, 2) in units of the
    crop's half-width from its centre (+x right, +y up; within [-1, 1] is in the image). Geometry only, no model."""
    target = RIG_TARGET if target is None else np.asarray(target, float)
    d = RIG_DIRECTION / np.linalg.norm(RIG_DIRECTION)
    centre = target + RIG_DISTANCE_M * d
    rot = _look_frame(-d)
    out = []
    for side in (-1.0, 1.0):
        pos = centre + side * 0.5 * BASELINE_M * rot[:, 0]
        t = rot.T @ (target - pos)
        p = (np.atleast_2d(points) - pos) @ rot  # camera coordinates (z < 0 in front)
        scale = 2.0 * RIG_DISTANCE_M / ROI_M
        out.append(scale * (p[:, :2] / -p[:, 2:3] - t[:2] / -t[2]))
    return np.stack(out, axis=1)


def move_rig(model: mujoco.MjModel, nominal: np.ndarray, shift_m, turn: np.ndarray) -> None:
    """Move the stereo rig as one rigid body: ``nominal`` is (2, 7), each eye's pos and quat as
    ``configure_stereo_rig`` left them; ``shift_m`` (3,) and the rotation matrix ``turn`` are in the rig's frame
    (x along the baseline, y up, z back along the optical axis), about the rig's centre. The intrinsics (the crop)
    stay: a knocked camera keeps its crop on the sensor."""
    rot0 = np.zeros(9)
    mujoco.mju_quat2Mat(rot0, nominal[0, 3:])
    rot0 = rot0.reshape(3, 3)
    centre = nominal[:, :3].mean(axis=0)
    rot = rot0 @ turn
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    for i, name in enumerate(("left", "right")):
        cam = model.camera(name)
        cam.pos[:] = centre + rot0 @ np.asarray(shift_m, float) + rot @ (rot0.T @ (nominal[i, :3] - centre))
        cam.quat[:] = quat


class StereoCamera:
    """Renders the stereo pair (and the no-wire pair) as HWC uint8 at ``image_size``.

    Both eyes are drawn side by side into one offscreen framebuffer and read back with one ``mjr_readPixels``
    (on llvmpipe the read-back, which waits for the rasteriser, is most of the cost): pixel-identical to two
    ``mujoco.Renderer`` calls and ~6 % cheaper (2.2 vs 2.4 ms CPU per 128 px pair, measured side by side).
    """

    def __init__(self, model: mujoco.MjModel, image_size: int = 64, render_size: int = 128):
        if image_size > render_size:
            raise ValueError(f"image_size={image_size} must be <= render_size={render_size}")
        if 2 * render_size > model.vis.global_.offwidth or render_size > model.vis.global_.offheight:
            raise ValueError(
                f"render_size={render_size} exceeds the MJCF's offscreen buffer (<global offwidth>)"
            )
        self.image_size, self.render_size = image_size, render_size
        self._model = model
        self._gl = mujoco.GLContext(2 * render_size, render_size)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        self.sensor: SensorModel | None = None
        # the image_corruption factor (a perturbations.FrameCorruption), or None: the frames as captured
        self.corruption = None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._pert = mujoco.MjvPerturb()
        self._eyes = [
            (model.camera(n).id, mujoco.MjrRect(i * render_size, 0, render_size, render_size))
            for i, n in enumerate(("left", "right"))
        ]
        self._full = mujoco.MjrRect(0, 0, 2 * render_size, render_size)
        self._buf = np.empty((render_size, 2 * render_size, 3), np.uint8)
        self.frame_shape = self._buf.shape  # one render of the pair, what the sensor captures at a time
        self._with_wire = mujoco.MjvOption()
        self._no_wire = mujoco.MjvOption()
        self._no_wire.flexgroup[WIRE_GROUP] = 0

    def downsample(self, img: np.ndarray, size: int | None = None) -> np.ndarray:
        size = self.image_size if size is None else size
        if img.shape[0] == size:
            return img
        return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)

    def render_pair(
        self, data: mujoco.MjData, wire: bool = True, size: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) images; ``wire=False`` hides the wire (the paper's L^-1, R^-1 reference images)."""
        option = self._with_wire if wire else self._no_wire
        size = self.image_size if size is None else size
        self._gl.make_current()
        for cam_id, viewport in self._eyes:
            self._cam.fixedcamid = cam_id
            mujoco.mjv_updateScene(
                self._model, data, option, self._pert, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
            )
            mujoco.mjr_render(viewport, self._scene, self._con)
        mujoco.mjr_readPixels(self._buf, None, self._full, self._con)
        pair = self._buf[::-1]  # OpenGL rows run bottom-up
        r = self.render_size
        if self.corruption is not None:
            pair = self.corruption.blur(pair, r)
        if self.sensor is not None:
            pair = self.sensor.capture(pair)
        if self.corruption is not None:
            pair = self.corruption.degrade(pair)
        return self.downsample(pair[:, :r].copy(), size), self.downsample(pair[:, r:].copy(), size)

    def upload_textures(self, texture_ids) -> None:
        """Send textures whose ``model.tex_data`` changed (the appearance factor) to this camera's GL context."""
        self._gl.make_current()
        for tex in texture_ids:
            mujoco.mjr_uploadTexture(self._model, self._con, int(tex))

    def close(self) -> None:
        # bind OUR context before freeing: GL object ids are per context, so freeing while another camera's context
        # is current deletes that camera's framebuffer (it then renders black)
        if getattr(self, "_con", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._con = self._gl = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: GL may already be gone
            self.close()
