"""Perturbation factors: named, seeded per-episode departures from the nominal scene, at levels 0 .. 3.

Level 0 is the nominal scene (bit for bit: nothing is drawn and nothing applied); level 1 is what a real lab sees on
an ordinary day (the camera mount knocked a millimetre, the sun moved, a part left on the bench); level 3 is a
deliberate stress. Units as in ``world.py``'s spec; "U[±r]" is uniform in [-r, r], each component on its own.

| factor | what moves | level 1 | level 2 | level 3 |
|---|---|---|---|---|
| `camera_pose` | the whole stereo rig as one rigid body about its centre, in the rig frame (x along the baseline, y up, z back along the optical axis); the crop stays where it is on the sensor | shift U[±1] mm, turn U[±0.5]° per axis | U[±2] mm, U[±1]° | U[±3] mm, U[±1.5]° |
| `lighting` | the key light's direction (azimuth about the vertical, elevation), every light's intensity (the headlight's too), the lights' colour (warm / cool and green / magenta) | azimuth U[±15]°, elevation U[±5]°, intensity ×[0.87, 1.15], colour U[±4] % | U[±40]°, U[±10]°, ×[0.74, 1.35], U[±10] % | U[±90]° (the mirrored side included), U[±20]°, ×[0.59, 1.7], U[±20] % |
| `distractors` | low parts lying on the bench in view of both eyes, near the hole but never on the block or under the approach (\\|y\\| < 6 mm in front of the face): an IC, a nut, a resistor, a terminal-block offcut, two offcuts of the copper wire itself | 2 parts (IC, nut), 20-35 mm from the hole's foot | 4 (+ resistor, offcut), 12-30 mm | 6 (+ two copper offcuts), 7-22 mm |
| `appearance` | bench and block colour (per-channel gain on their textures), the bench's texture (contrast of its marks, grain size) | colour U[±8] %, contrast and grain ×[0.83, 1.2] | U[±20] %, ×[0.67, 1.5] | U[±40] %, ×[0.5, 2] |
| `image_corruption` | the frames the camera delivers: defocus blur, extra sensor noise, JPEG compression of the side-by-side stream | blur σ U[0.3, 0.5] px, noise σ U[1, 2] levels, JPEG quality U[85, 95] | U[0.6, 1.0] px, U[3, 5], U[50, 70] | U[1.2, 1.8] px, U[7, 10], U[20, 35] |

Intensities, contrast and grain are drawn log-uniformly (×(1+a)^U[±1]); blur and noise act at the render size (128 px,
about the sensor's native resolution at the crop: area-averaging to 64 px then halves the noise, as a real camera's
downscale does). Blur is the optics' (before the sensor's exposure and noise), the extra noise and JPEG come after.

Paired by construction: a factor draws from its own generator, seeded by ``(episode seed, factor)``
(:func:`factor_rng`), never from the episode's generator, so a seed gives the same hole, wire posture, start,
lighting preset, exposure and sensor noise under every factor and level: a nominal and a perturbed episode differ by
the factor alone. The continuous draws are made once per episode on the unit scale and multiplied by the level's
range, so one seed's camera moves (light turns, colours shift) in the same direction at every level, further at
each: the levels of one seed are paired too. The distractors are placed by rejection sampling (their count and
distance band change with the level, so their places do not carry over between levels).

Training for robustness (``randomize``, Factor World's train / evaluation split): each named factor is drawn per
episode at a level chosen uniformly from ``TRAIN_LEVELS`` = 0, 1, 2, then at that level's ranges above, so a
randomized demonstration set spans the ranges of levels 0 .. 2 (a third of its episodes nominal in each factor) and
never reaches level 3, which stays an evaluation the policy was not trained on. Several factors are drawn at once,
each on its own. The draws come from a generator per ``(episode seed, "randomize/<factor>")``, never the episode's
nor the evaluation's per-factor one, so a seed gives the same episode, randomized alike, every time; unseeded
resets continue the stream.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from lerobot_lhi.contract import PERTURBATION_LEVELS, PERTURBATIONS
from lerobot_lhi.errors import UserError, one_of
from lerobot_lhi.scene.cameras import in_view

FACTORS = PERTURBATIONS
LEVELS = PERTURBATION_LEVELS
TOP_LEVEL = LEVELS[-1]
TRAIN_LEVELS = LEVELS[:-1]  # what ``randomize`` draws from: every level below the top one

# --- camera_pose: half-ranges per rig axis, by level
CAMERA_SHIFT_MM = (0.0, 1.0, 2.0, 3.0)
CAMERA_TURN_DEG = (0.0, 0.5, 1.0, 1.5)
# --- lighting
KEY_AZIMUTH_DEG = (0.0, 15.0, 40.0, 90.0)
KEY_ELEVATION_DEG = (0.0, 5.0, 10.0, 20.0)
KEY_ELEVATION_LIMITS_DEG = (10.0, 85.0)  # the key stays above the bench's horizon and short of overhead
LIGHT_INTENSITY = (0.0, 0.15, 0.35, 0.7)  # a: gain (1 + a) ** U[-1, 1]
# warm / cool w: rgb x (1 + w, 1, 1 - w); green / magenta g: g x (1 + g)
LIGHT_COLOUR = (0.0, 0.04, 0.10, 0.20)
# --- distractors
DISTRACTOR_COUNT = (0, 2, 4, 6)
# distance from the hole's foot on the bench
DISTRACTOR_DISTANCE_MM = ((0.0, 0.0), (20.0, 35.0), (12.0, 30.0), (7.0, 22.0))
DISTRACTOR_SPACING_MM = 6.0  # between part centres
DISTRACTOR_BLOCK_MARGIN_MM = 4.0  # around the block's base
# x range (world) and |y| half-width kept clear in front of the face: the approach
DISTRACTOR_CORRIDOR_MM = ((-60.0, 0.0), 6.0)
DISTRACTOR_VIEW = 0.9  # part centres within this fraction of both crops' half-width (at the nominal rig)
# the block's base in its own frame (x into the hole, origin the hole centre), mm: wire_insertion.xml's "base"
BLOCK_BASE_MM = ((-0.5, 10.8), (-5.2, 5.2))
BENCH_Z_M = -0.012  # the bench's surface (wire_insertion.xml's "table")
# --- appearance
# a: per-channel gain U[1 - a, 1 + a] on the bench's and the block's texture
MATERIAL_COLOUR = (0.0, 0.08, 0.20, 0.40)
BENCH_CONTRAST = (0.0, 0.2, 0.5, 1.0)  # a: contrast of the bench's marks x (1 + a) ** U[-1, 1]
BENCH_GRAIN = (0.0, 0.2, 0.5, 1.0)  # a: the bench texture's repeat x (1 + a) ** U[-1, 1]
# --- image_corruption: (low, high) per level; level 0 none
BLUR_SIGMA_PX = ((0.0, 0.0), (0.3, 0.5), (0.6, 1.0), (1.2, 1.8))
NOISE_STD = ((0.0, 0.0), (1.0, 2.0), (3.0, 5.0), (7.0, 10.0))
JPEG_QUALITY = ((100, 100), (85, 95), (50, 70), (20, 35))


@dataclass(frozen=True)
class Perturbation:
    """One episode's draw of one factor: ``values`` are the drawn quantities (mm, deg, factors; JSON-friendly)."""

    factor: str
    level: int
    values: dict = field(default_factory=dict)

    @property
    def active(self) -> bool:
        return self.level > 0

    def summary(self) -> dict:
        """What ``info["perturbation"]`` and the outcome log report: the factor, its level and the drawn values."""
        return {"factor": self.factor, "level": self.level, **self.values}


def check(
    factor, level, factor_name: str = "perturbation", level_name: str = "perturbation_level"
) -> int | None:
    """The level to use for ``factor`` (1 when a factor is named without one), or a UserError naming the argument.

    A level without a factor is an error too: it would silently measure the nominal scene."""
    if factor is None:
        if level is not None:
            raise UserError(
                level_name, level, f"no level without {factor_name}", f"name a factor: {', '.join(FACTORS)}"
            )
        return None
    one_of(factor_name, factor, FACTORS)
    level = 1 if level is None else level
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or int(level) not in LEVELS:
        raise UserError(level_name, level, "one of " + ", ".join(map(str, LEVELS)), "0 is the nominal scene")
    return int(level)


def check_randomize(value, name: str = "randomize") -> tuple[str, ...]:
    """The factors ``randomize`` names (a comma-separated string or a sequence of names; empty: none), or a
    UserError naming ``name``."""
    if value is None:
        return ()
    names = value.split(",") if isinstance(value, str) else value
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise UserError(name, value, "factor names, comma-separated: " + ", ".join(FACTORS))
    factors = tuple(dict.fromkeys(n.strip() for n in names if n.strip()))
    for f in factors:
        one_of(name, f, FACTORS, "name factors comma-separated, e.g. camera_pose,lighting")
    return factors


def factor_rng(seed: int | None, factor: str) -> np.random.Generator:
    """The factor's own generator for an episode seed: independent of the episode's (and of every other factor's);
    ``seed=None`` draws fresh entropy. ``crc32`` names the factor stably across processes (``hash`` does not)."""
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(factor.encode())]))


def sample(factor: str, level: int, rng: np.random.Generator, params) -> Perturbation:
    """Draw ``factor`` at ``level`` from ``rng`` (the factor's own); ``params``, the episode's ``world.EpisodeParams``
    (read, never changed), only keeps distractors off the block. Level 0 draws nothing."""
    if level == 0:
        return Perturbation(factor, 0)
    return Perturbation(factor, level, _SAMPLERS[factor](level, rng, params))


def sample_training(factor: str, rng: np.random.Generator, params) -> Perturbation:
    """``randomize``'s draw of ``factor``: a level uniform in ``TRAIN_LEVELS``, then the factor at that level."""
    return sample(factor, int(TRAIN_LEVELS[rng.integers(len(TRAIN_LEVELS))]), rng, params)


def training_rng(seed: int | None, factor: str) -> np.random.Generator:
    """``randomize``'s generator of ``factor`` for an episode seed: not the evaluation's (``factor_rng``)."""
    return factor_rng(seed, f"randomize/{factor}")


def draw_of(params, factor: str) -> Perturbation | None:
    """The episode's active draw of ``factor`` (``params``: a ``world.EpisodeParams``): the evaluation's
    ``perturbation`` or one of the ``randomized`` training draws; None when the factor is nominal."""
    for p in (params.perturbation, *params.randomized):
        if p is not None and p.factor == factor and p.active:
            return p
    return None


def _camera_pose(level: int, rng: np.random.Generator, params) -> dict:
    shift = rng.uniform(-1.0, 1.0, 3) * CAMERA_SHIFT_MM[level]
    turn = rng.uniform(-1.0, 1.0, 3) * CAMERA_TURN_DEG[level]
    return {"shift_mm": shift.tolist(), "turn_deg": turn.tolist()}


def _lighting(level: int, rng: np.random.Generator, params) -> dict:
    u = rng.uniform(-1.0, 1.0, 5)
    return {
        "key_azimuth_deg": float(u[0] * KEY_AZIMUTH_DEG[level]),
        "key_elevation_deg": float(u[1] * KEY_ELEVATION_DEG[level]),
        "intensity": float(np.exp(u[2] * np.log1p(LIGHT_INTENSITY[level]))),
        "warm": float(u[3] * LIGHT_COLOUR[level]),
        "green": float(u[4] * LIGHT_COLOUR[level]),
    }


def _appearance(level: int, rng: np.random.Generator, params) -> dict:
    colour = 1.0 + rng.uniform(-1.0, 1.0, (2, 3)) * MATERIAL_COLOUR[level]
    u = rng.uniform(-1.0, 1.0, 2)
    return {
        "bench_rgb": colour[0].tolist(),
        "block_rgb": colour[1].tolist(),
        "bench_contrast": float(np.exp(u[0] * np.log1p(BENCH_CONTRAST[level]))),
        "bench_grain": float(np.exp(u[1] * np.log1p(BENCH_GRAIN[level]))),
    }


def _image_corruption(level: int, rng: np.random.Generator, params) -> dict:
    u = rng.uniform(0.0, 1.0, 3)
    (b0, b1), (n0, n1), (q0, q1) = BLUR_SIGMA_PX[level], NOISE_STD[level], JPEG_QUALITY[level]
    return {
        "blur_sigma_px": float(b0 + u[0] * (b1 - b0)),
        "noise_std": float(n0 + u[1] * (n1 - n0)),
        "jpeg_quality": int(round(q1 - u[2] * (q1 - q0))),  # the same u: worse at every higher level
        "noise_seed": int(rng.integers(2**31)),
    }


def _distractors(level: int, rng: np.random.Generator, params) -> dict:
    """Part i (of the MJCF's ``distractor<i>``, in order) at (x, y) mm and yaw deg; rejection-sampled in the level's
    distance band around the hole's foot, in view of both eyes, off the block and the approach, apart."""
    lo, hi = DISTRACTOR_DISTANCE_MM[level]
    hole = np.asarray(params.hole_position())[:2] * 1e3
    c, s = np.cos(params.theta), np.sin(params.theta)
    (bx0, bx1), (by0, by1) = BLOCK_BASE_MM
    (cx0, cx1), half_y = DISTRACTOR_CORRIDOR_MM
    m = DISTRACTOR_BLOCK_MARGIN_MM
    parts: list[tuple[float, float, float]] = []
    for _ in range(10_000):
        if len(parts) == DISTRACTOR_COUNT[level]:
            break
        r, phi = rng.uniform(lo, hi), rng.uniform(0.0, 2 * np.pi)
        xy = hole + r * np.array([np.cos(phi), np.sin(phi)])
        yaw = rng.uniform(0.0, 180.0)
        d = xy - hole  # in the block frame (its origin is the hole centre, turned by theta)
        bx, by = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        if bx0 - m <= bx <= bx1 + m and by0 - m <= by <= by1 + m:
            continue
        if cx0 <= xy[0] <= cx1 and abs(xy[1]) < half_y:
            continue
        if any(np.hypot(xy[0] - p[0], xy[1] - p[1]) < DISTRACTOR_SPACING_MM for p in parts):
            continue
        where = in_view(np.array([[xy[0] * 1e-3, xy[1] * 1e-3, BENCH_Z_M]]))
        if not np.all(np.abs(where) <= DISTRACTOR_VIEW):
            continue
        parts.append((float(xy[0]), float(xy[1]), float(yaw)))
    else:  # pragma: no cover - the bands hold room for every part
        raise RuntimeError(f"distractors level {level}: no room for {DISTRACTOR_COUNT[level]} parts")
    return {"parts_mm_deg": [list(p) for p in parts]}


_SAMPLERS = {
    "camera_pose": _camera_pose,
    "lighting": _lighting,
    "distractors": _distractors,
    "appearance": _appearance,
    "image_corruption": _image_corruption,
}
assert tuple(_SAMPLERS) == FACTORS


# --- applying the draws (the world calls these; the camera applies image_corruption) --------------------------------
def relight(params):
    """``params`` (``world.EpisodeParams``) with the lighting factor applied to its light gains, tint and key direction (``params`` itself
    when the episode has no lighting perturbation)."""
    p = draw_of(params, "lighting")
    if p is None:
        return params
    v = p.values
    d = np.asarray(params.key_dir, float)
    azimuth = np.arctan2(d[1], d[0]) + np.radians(v["key_azimuth_deg"])
    elevation = np.arcsin(np.clip(-d[2] / np.linalg.norm(d), -1.0, 1.0)) + np.radians(v["key_elevation_deg"])
    elevation = np.clip(elevation, *np.radians(KEY_ELEVATION_LIMITS_DEG))
    key_dir = np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), -np.sin(elevation)]
    )
    tint = np.array([1.0 + v["warm"], 1.0 + v["green"], 1.0 - v["warm"]])
    return dataclasses.replace(
        params,
        light_gain=np.asarray(params.light_gain) * v["intensity"],
        light_tint=np.asarray(params.light_tint) * tint,
        key_dir=key_dir,
    )


def rotation(turn_deg) -> np.ndarray:
    """The rotation matrix of a rotation vector (deg): small turns about the rig's x, y and z axes."""
    v = np.radians(np.asarray(turn_deg, float))
    angle = float(np.linalg.norm(v))
    if angle == 0.0:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def retexture(tex0: np.ndarray, rgb, contrast: float = 1.0) -> np.ndarray:
    """A texture (h, w, 3 uint8) with its marks' contrast about the mean colour scaled and each channel gained."""
    t = tex0.astype(np.float32)
    mean = t.reshape(-1, 3).mean(axis=0)
    t = (mean + (t - mean) * np.float32(contrast)) * np.asarray(rgb, np.float32)
    return np.clip(t + 0.5, 0, 255).astype(np.uint8)


class FrameCorruption:
    """``image_corruption``'s effect on every frame the camera delivers (the eyes and the no-wire pair alike).

    ``blur`` acts on the rendered light (defocus, before the sensor), per eye; ``degrade`` after the sensor: extra
    Gaussian noise (``noise_std`` 8-bit levels, per frame from ``rng``) and a JPEG round trip of the side-by-side
    pair at ``jpeg_quality`` (one stream, as a ZED's; 8 x 8 blocks never straddle the eyes at even sizes)."""

    def __init__(self, blur_sigma_px: float, noise_std: float, jpeg_quality: int, rng: np.random.Generator):
        self.blur_sigma, self.noise_std, self.quality = blur_sigma_px, noise_std, int(jpeg_quality)
        self.rng = rng

    @staticmethod
    def of(p: Perturbation | None) -> FrameCorruption | None:
        if p is None or p.factor != "image_corruption" or not p.active:
            return None
        v = p.values
        return FrameCorruption(
            v["blur_sigma_px"], v["noise_std"], v["jpeg_quality"], np.random.default_rng(v["noise_seed"])
        )

    def blur(self, pair: np.ndarray, width: int) -> np.ndarray:
        if self.blur_sigma <= 0:
            return pair
        eyes = [
            cv2.GaussianBlur(np.ascontiguousarray(e), (0, 0), self.blur_sigma)
            for e in (pair[:, :width], pair[:, width:])
        ]
        return np.concatenate(eyes, axis=1)

    def degrade(self, pair: np.ndarray) -> np.ndarray:
        out = pair
        if self.noise_std > 0:
            noise = self.rng.standard_normal(pair.shape, dtype=np.float32) * np.float32(self.noise_std)
            out = np.clip(pair.astype(np.float32) + noise + 0.5, 0, 255).astype(np.uint8)
        if self.quality < 100:
            ok, buf = cv2.imencode(
                ".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.quality]
            )
            out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        return out

    def skip(self, shape: tuple[int, ...]) -> None:
        """Draw, and drop, a frame's noise (see ``SensorModel.skip``)."""
        if self.noise_std > 0:
            self.rng.standard_normal(shape, dtype=np.float32)
