"""Backgrounds: what the cameras see behind the subject.

``dark``
    The original dark, uniform studio backdrop (RGB 0.09, 0.09, 0.10).
``bright``
    A bright, uniform wall (RGB 0.78, 0.77, 0.74): the tape's silhouette against light.
``cluttered``
    A lab: a mid-grey wall plus, behind the subject as seen from every camera, boxes of bright,
    saturated colours (some close to the tape colours: blue, pink, white, beige) and another
    person (a simple figure: shirt-coloured torso, skin-coloured head, arms and legs), all static
    geometry drawn with id ``ID_SCENERY``, so they are occluded by the subject and occlude it.

Objects are placed beyond the subject on the far side of each camera's line of sight (1–2.5 m
behind the tape's centre, ±0.5 m aside), never within 0.6 m of the body axis; the layout is a
function of the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError

FloatArray = NDArray[np.float64]
Mesh = tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int32]]

BACKGROUNDS: tuple[str, ...] = ("dark", "bright", "cluttered")
_CLEAR_RGB = {"dark": (0.09, 0.09, 0.1), "bright": (0.78, 0.77, 0.74), "cluttered": (0.42, 0.42, 0.40)}
_PROP_COLOURS = np.array([(0.95, 0.95, 0.92), (0.95, 0.85, 0.10), (0.10, 0.30, 0.70), (0.90, 0.40, 0.60),
                          (0.95, 0.45, 0.05), (0.15, 0.60, 0.25), (0.80, 0.66, 0.52), (0.85, 0.10, 0.10)])


@dataclass(frozen=True, slots=True, eq=False)
class Scenery:
    """A background: the clear colour and an optional static mesh (see :data:`Mesh`)."""

    name: str
    clear_rgb: tuple[float, float, float]
    mesh: Mesh | None


def _box(centre: FloatArray, half: FloatArray, yaw: float, colour: FloatArray) -> Mesh:
    """A cuboid with flat normals: 24 vertices, 12 triangles, counter-clockwise seen from outside."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    verts, norms, faces = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            if sign < 0:
                u, v = v, u
            base = len(verts)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(rot @ ((n + a * u + b * v) * half) + centre)
                norms.append(rot @ n)
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return (np.array(verts), np.array(norms), np.tile(colour, (24, 1)), np.array(faces, np.int32))


def _ellipsoid(centre: FloatArray, radii: FloatArray, colour: FloatArray, n: int = 16) -> Mesh:
    """A UV ellipsoid (outward normals, counter-clockwise seen from outside)."""
    th, ph = np.meshgrid(np.linspace(0, np.pi, n + 1), np.linspace(0, 2 * np.pi, 2 * n + 1), indexing="ij")
    unit = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    verts = centre + unit * radii
    norms = unit / radii
    norms /= np.linalg.norm(norms, axis=1, keepdims=True)
    idx = np.arange(len(unit)).reshape(n + 1, 2 * n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return verts, norms, np.tile(colour, (len(verts), 1)), faces.astype(np.int32)


def _merge(parts: list[Mesh]) -> Mesh:
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    return (np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts]), np.vstack([p[2] for p in parts]),
            np.vstack([p[3] + o for p, o in zip(parts, offsets, strict=True)]).astype(np.int32))


def _person(foot_m: FloatArray, facing: float, skin: FloatArray, shirt: FloatArray) -> list[Mesh]:
    """A standing figure 1.75 m tall at ``foot_m`` (x, y, floor z) facing angle ``facing`` (rad)."""
    x, y, z0 = foot_m
    side = np.array([np.cos(facing), np.sin(facing), 0.0])
    trousers = np.array([0.15, 0.17, 0.25])
    parts = [_ellipsoid(np.array([x, y, z0 + 1.25]), np.array([0.19, 0.13, 0.30]), shirt),
             _ellipsoid(np.array([x, y, z0 + 1.66]), np.array([0.09, 0.10, 0.12]), skin)]
    for sign in (-1.0, 1.0):
        parts.append(_ellipsoid(np.array([x, y, z0 + 0.47]) + sign * 0.10 * side, np.array([0.08, 0.08, 0.47]),
                                trousers))
        parts.append(_ellipsoid(np.array([x, y, z0 + 1.18]) + sign * 0.26 * side, np.array([0.05, 0.05, 0.32]),
                                skin))
    return parts


def build_scenery(name: str, *, target_m: FloatArray, camera_centres_m: FloatArray, seed: int,
                  n_objects: int = 14) -> Scenery:
    """The background ``name`` around a subject whose tape centre is ``target_m`` (3,)."""
    if name not in BACKGROUNDS:
        raise UsageError(f"unknown background {name!r}; choose one of: {', '.join(BACKGROUNDS)}")
    if name != "cluttered":
        return Scenery(name, _CLEAR_RGB[name], None)
    rng = np.random.default_rng([seed, 0x5CE7E])
    target = np.asarray(target_m, dtype=float)
    cams = np.asarray(camera_centres_m, dtype=float)
    parts: list[Mesh] = []
    for i in range(n_objects):
        cam = cams[i % len(cams)]
        ray = target - cam
        ray[2] = 0.0
        ray /= np.linalg.norm(ray)
        aside = np.array([-ray[1], ray[0], 0.0])
        for _ in range(20):
            pos = target + ray * rng.uniform(1.0, 2.5) + aside * rng.uniform(-0.5, 0.5)
            if np.hypot(*(pos - target)[:2]) > 0.6:
                break
        half = rng.uniform(0.06, 0.3, 3)
        pos[2] = rng.uniform(0.2, 1.9)
        parts.append(_box(pos, half, rng.uniform(0, np.pi), _PROP_COLOURS[rng.integers(len(_PROP_COLOURS))]))
    mid = cams[len(cams) // 2]
    ray = target - mid
    ray[2] = 0.0
    ray /= np.linalg.norm(ray)
    aside = np.array([-ray[1], ray[0], 0.0])
    foot = target + ray * 1.7 + aside * 0.55
    foot[2] = 0.0
    parts += _person(foot, float(np.arctan2(aside[1], aside[0])), np.array((0.80, 0.58, 0.45)),
                     np.array((0.20, 0.35, 0.75)))
    return Scenery(name, _CLEAR_RGB[name], _merge(parts))
