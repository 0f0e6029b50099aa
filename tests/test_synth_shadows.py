"""Shadow maps: a ball between the light and the back darkens exactly the skin the analytic
ray test puts in its shadow, to the ambient term, and leaves the rest of the back as it was."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.synth import make_capture
from spinemocap.synth.body import BackSurface, BodyShape, TorsoMesh
from spinemocap.synth.render import ID_SKIN, Lighting, RenderCamera, SceneRenderer, ShadowTile
from spinemocap.synth.tape import rest_pose

pytestmark = pytest.mark.render

SKIN = (0.8, 0.6, 0.5)
AMBIENT = 0.15
LIGHT_DIR = np.array([0.35, -0.75, 0.55]) / np.linalg.norm([0.35, -0.75, 0.55])
LIGHT_RGB = 0.7


def _camera(centre: np.ndarray, target: np.ndarray, size: tuple[int, int] = (320, 320), f: float = 700.0
            ) -> RenderCamera:
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    return RenderCamera(rotation=rot, translation_m=-rot @ centre, intrinsics=(f, f, size[0] / 2 - 0.5,
                                                                                 size[1] / 2 - 0.5), size_px=size)


def _render(shadows: bool, body_v: np.ndarray, body_n: np.ndarray, faces: np.ndarray, ball_c: np.ndarray,
            ball_r: float, camera: RenderCamera) -> tuple[np.ndarray, np.ndarray, SceneRenderer]:
    tri = np.array([[0.0, 5.0, 0.0], [0.001, 5.0, 0.0], [0.0, 5.0, 0.001]])  # a tape far behind the camera
    r = SceneRenderer(n_body_vertices=len(body_v), body_faces=faces, n_tape_vertices=3,
                      tape_faces=np.array([[0, 1, 2]], np.int32), tape_uv_mm=np.zeros((3, 2)),
                      hole_uv_mm=np.zeros((1, 2)), hole_radius_mm=1.0, skin_rgb=SKIN, tape_rgb=(0, 0, 1),
                      ball_rgb=(0.5, 0.5, 0.5), max_balls=1, shadows=shadows, shadow_map_px=1024,
                      lighting=Lighting(directions=(tuple(LIGHT_DIR),), colours=((LIGHT_RGB,) * 3,),
                                        ambient=(AMBIENT,) * 3))
    r.set_body(body_v, body_n)
    r.set_tape(tri, np.tile([0.0, -1.0, 0.0], (3, 1)))
    r.set_balls(ball_c[None], np.array([ball_r]))
    out = r.render(camera, (0.0, 0.0, 0.0))
    return out.colour.astype(float), out.ids, r


def test_ball_shadow_on_the_back_matches_the_analytic_ray_test() -> None:
    shape = BodyShape.from_seed(1)
    mesh = TorsoMesh.build(120, 160)
    surface = BackSurface(shape, rest_pose(shape))
    verts, normals = mesh.evaluate(surface)
    # a point in the middle of the back, a ball 25 cm from it towards the light
    p0 = surface.points(np.array([0.55]), np.array([0.1]))[0]
    ball_c, ball_r = p0 + 0.25 * LIGHT_DIR, 0.05
    camera = _camera(p0 + np.array([0.0, -1.6, 0.1]), p0)
    lit_on, ids, renderer = _render(True, verts, normals, mesh.faces, ball_c, ball_r, camera)
    with renderer:
        tile = renderer.shadow_tiles[0]
        assert tile.texel_m < 0.0012  # 1024 texels over the torso's ~0.7 m
    lit_off, ids_off, renderer_off = _render(False, verts, normals, mesh.faces, ball_c, ball_r, camera)
    renderer_off.release()
    assert np.array_equal(ids, ids_off)  # shadows change colours, not what is seen

    # skin points facing the camera and the light, where the camera sees skin
    ring = ~np.isnan(mesh.a)
    p, n = verts[ring], normals[ring]
    view = camera.centre_m - p
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    lambert = n @ LIGHT_DIR
    ok = (np.sum(view * n, axis=1) > 0.5) & (lambert > 0.3)
    pc = p @ camera.rotation.T + camera.translation_m
    fx, fy, cx, cy = camera.intrinsics
    u = np.rint(fx * pc[:, 0] / pc[:, 2] + cx).astype(int)
    v = np.rint(fy * pc[:, 1] / pc[:, 2] + cy).astype(int)
    w, h = camera.size_px
    ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    ok &= ids[v, u] == ID_SKIN
    # analytic shadow: does the ray from the point towards the light pass through the ball?
    rel = ball_c - p
    along = rel @ LIGHT_DIR
    miss_m = np.linalg.norm(rel - along[:, None] * LIGHT_DIR, axis=1)
    inside = ok & (along > 0) & (miss_m < ball_r - 0.005)
    outside = ok & ((along <= 0) | (miss_m > ball_r + 0.005))
    assert inside.sum() > 50 and outside.sum() > 500, (inside.sum(), outside.sum())

    # in the shadow only the ambient term is left: 255·ambient·albedo (±3 DN; 8-bit rounding)
    ambient_dn = 255.0 * AMBIENT * np.array(SKIN)
    on_in = lit_on[v[inside], u[inside]]
    assert np.abs(on_in - ambient_dn).max() < 3.0, np.abs(on_in - ambient_dn).max()
    # without shadows the same pixels get the light: Lambert of the surface normal (±3 %)
    off_in = lit_off[v[inside], u[inside]]
    predicted = 255.0 * (AMBIENT + LIGHT_RGB * lambert[inside])[:, None] * np.array(SKIN)
    assert np.median(np.abs(off_in - predicted) / predicted) < 0.03
    assert (off_in.mean(axis=1) - on_in.mean(axis=1)).min() > 20.0
    # outside the shadow nothing changes (no self-shadowing acne): ≥ 99 % within 1 DN
    diff = np.abs(lit_on[v[outside], u[outside]] - lit_off[v[outside], u[outside]]).max(axis=1)
    assert np.mean(diff <= 1.0) > 0.99, np.mean(diff <= 1.0)
    # and the dark region seen by the camera is the shadow, not the ball
    print(f"shadow test: {inside.sum()} points in the shadow at {on_in.mean():.1f} DN (ambient "
          f"{ambient_dn.mean():.1f}), {off_in.mean():.1f} DN without shadows; {outside.sum()} lit points, "
          f"{np.mean(diff <= 1.0):.4f} unchanged")


def test_shadow_tile_maps_the_box_to_the_unit_cube() -> None:
    pts = np.random.default_rng(0).normal(size=(200, 3))
    tile = ShadowTile.fit(LIGHT_DIR, pts, size_px=512, margin_m=0.0, reach_m=0.0)
    q = tile.unit(pts)
    assert q.min() == pytest.approx(0.0, abs=1e-12) and q.max() == pytest.approx(1.0, abs=1e-12)
    # depth grows away from the light
    near, far = tile.unit(np.array([LIGHT_DIR, -LIGHT_DIR]))[:, 2]
    assert near < far
    basis = tile.basis
    assert np.allclose(basis @ basis.T, np.eye(3)) and np.allclose(np.cross(basis[0], basis[1]), basis[2])


def test_shadows_option_is_deterministic_and_recorded(tmp_path: Path) -> None:
    kwargs = dict(n_frames=1, seed=2, lighting="single", noise=False, occluders=1500)
    a = make_capture(tmp_path / "a", shadows=True, **kwargs)
    b = make_capture(tmp_path / "b", shadows=True, **kwargs)
    c = make_capture(tmp_path / "c", shadows=False, **kwargs)
    assert load_ground_truth(a.session_dir).meta.capture["shadows"] is True
    names = sorted(p.relative_to(a.session_dir / "images") for p in (a.session_dir / "images").rglob("*.png"))
    assert names
    same = all((a.session_dir / "images" / n).read_bytes() == (b.session_dir / "images" / n).read_bytes()
               for n in names)
    differ = any((a.session_dir / "images" / n).read_bytes() != (c.session_dir / "images" / n).read_bytes()
                 for n in names)
    assert same and differ
    darker = 0
    for n in names:  # a shadow only takes light away
        on = cv2.imread(str(a.session_dir / "images" / n)).astype(int)
        off = cv2.imread(str(c.session_dir / "images" / n)).astype(int)
        assert (on <= off + 1).all()
        darker += int(((off - on).max(axis=2) > 8).sum())
    print("pixels darkened by shadows:", darker)
    assert darker > 20
