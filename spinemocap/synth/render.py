"""OpenGL rendering (moderngl, standalone EGL; Mesa llvmpipe on CPU-only machines).

One pass renders, for one pinhole camera, a float colour image and an exact per-pixel id image
(multiple render targets) with a depth buffer. Ids:

=====================  ===========================================
``0``                  background
``1``                  skin (torso)
``2``                  tape (outside the holes)
``3``                  scenery (background objects, another person)
``HOLE_BASE + k``      hole ``k`` of the layout (pixel centre inside the hole)
``BALL_BASE + i``      occluding ball ``i``
=====================  ===========================================

Holes are analytic: the tape mesh carries its tape-plane coordinates ``uv`` (mm), and the
fragment shader finds the nearest hole centre and blends tape and skin colour with an
anti-aliased coverage ``clamp(0.5 − (‖uv − h‖ − r) / ‖∇‖uv − h‖‖, 0, 1)`` (``∇`` in pixels), so
hole edges are sub-pixel accurate whatever the tessellation. The projection reproduces the
OpenCV pinhole model exactly: pixel ``(u, v)`` (origin at the centre of the top-left pixel) maps
to NDC ``(2(u + ½)/W − 1, 2(v + ½)/H − 1)``, so framebuffer row ``j`` is image row ``j``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import RenderError

FloatArray = NDArray[np.float64]

HOLE_BASE = 1 << 16
BALL_BASE = 1 << 24
ID_BACKGROUND, ID_SKIN, ID_TAPE, ID_SCENERY = 0, 1, 2, 3
MAX_HOLES = 4096
MAX_LIGHTS = 6
EGL_PACKAGES = "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgbm1"

_CAMERA = """
#version 330
uniform mat3 rot;
uniform vec3 trans;
uniform vec4 intr;      // fx, fy, cx, cy of the render canvas
uniform vec2 size;      // W, H of the render canvas
uniform vec2 clip;      // near, far
vec4 project(vec3 pc) {  // camera coordinates → clip space of the pinhole canvas
    float n = clip.x, f = clip.y;
    return vec4(2.0 * intr.x / size.x * pc.x + (2.0 * (intr.z + 0.5) / size.x - 1.0) * pc.z,
                2.0 * intr.y / size.y * pc.y + (2.0 * (intr.w + 0.5) / size.y - 1.0) * pc.z,
                ((f + n) * pc.z - 2.0 * f * n) / (f - n),
                pc.z);
}
"""

_VERTEX = _CAMERA + """
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
void main() {
    vec3 pc = rot * in_pos + trans;
    gl_Position = project(pc);
    v_world = in_pos;
    v_normal = in_normal;
    v_uv = in_uv;
}
"""

_BALL_VERTEX = _CAMERA + """
in vec3 in_pos;
in vec4 in_ball;        // centre xyz, radius
flat out int v_instance;
out vec3 v_world;
out vec3 v_normal;
void main() {
    vec3 world = in_ball.xyz + in_ball.w * in_pos;
    vec3 pc = rot * world + trans;
    gl_Position = project(pc);
    v_world = world;
    v_normal = in_pos;
    v_instance = gl_InstanceID;
}
"""

_LIGHTING = """
uniform vec3 light_dir[MAX_LIGHTS];
uniform vec3 light_col[MAX_LIGHTS];
uniform int n_lights;
uniform vec3 ambient;
uniform vec3 eye;
uniform int shadows;                    // 0: no shadow maps
uniform sampler2DShadow shadow_atlas;   // one depth tile per light, side by side
uniform mat4 shadow_mat[MAX_LIGHTS];    // world → (u, v, depth) in 0..1 of light i's tile
uniform float shadow_bias[MAX_LIGHTS];  // depth units
uniform float shadow_offset[MAX_LIGHTS];  // normal offset of the receiver (m)
float light_visible(int i, vec3 world, vec3 n) {
    if (shadows == 0) return 1.0;
    vec4 q = shadow_mat[i] * vec4(world + shadow_offset[i] * n, 1.0);
    if (q.x <= 0.0 || q.x >= 1.0 || q.y <= 0.0 || q.y >= 1.0) return 1.0;
    vec2 texel = 1.0 / vec2(textureSize(shadow_atlas, 0));
    float tiles = float(n_lights);
    float ref = min(q.z, 1.0) - shadow_bias[i];
    float sum = 0.0;
    for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx)
            sum += texture(shadow_atlas, vec3((float(i) + q.x) / tiles + float(dx) * texel.x,
                                              q.y + float(dy) * texel.y, ref));
    return sum / 9.0;
}
vec3 shade_phong(vec3 albedo, vec3 normal, vec3 world, float specular, float shininess) {
    vec3 n = normalize(normal);
    vec3 view = normalize(eye - world);
    if (dot(n, view) < 0.0) n = -n;
    vec3 c = ambient * albedo;
    for (int i = 0; i < n_lights; ++i) {
        float lambert = max(dot(n, light_dir[i]), 0.0);
        vec3 h = normalize(light_dir[i] + view);
        c += light_visible(i, world, n) * light_col[i]
             * (albedo * lambert + specular * pow(max(dot(n, h), 0.0), shininess));
    }
    return c;
}
vec3 shade(vec3 albedo, vec3 normal, vec3 world, float specular) {
    return shade_phong(albedo, normal, world, specular, 40.0);
}
"""

_SKIN_FRAGMENT = """
#version 330
uniform vec3 skin_albedo;
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out uint out_id;
""" + _LIGHTING.replace("MAX_LIGHTS", str(MAX_LIGHTS)) + """
void main() {
    out_colour = vec4(shade(skin_albedo, v_normal, v_world, 0.06), 1.0);
    out_id = 1u;
}
"""

_TAPE_FRAGMENT = """
#version 330
uniform vec3 skin_albedo;
uniform vec3 tape_albedo;
uniform vec3 pattern_albedo;
uniform int pattern;        // 0 plain, 1 diagonal stripes, 2 camouflage blotches
uniform float tape_specular;
uniform float tape_shininess;
uniform int n_holes;
uniform float hole_radius;
uniform sampler2D holes;    // (n_holes, 1) RG32F: hole centres in tape mm
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out uint out_id;
""" + _LIGHTING.replace("MAX_LIGHTS", str(MAX_LIGHTS)) + """
void main() {
    float best = 1e30;
    int k = 0;
    for (int i = 0; i < n_holes; ++i) {
        vec2 d = v_uv - texelFetch(holes, ivec2(i, 0), 0).rg;
        float q = dot(d, d);
        if (q < best) { best = q; k = i; }
    }
    float dist = sqrt(best);
    vec2 grad = vec2(dFdx(dist), dFdy(dist));
    float g = max(length(grad), 1e-6);
    float cover = clamp(0.5 - (dist - hole_radius) / g, 0.0, 1.0);
    vec3 albedo = tape_albedo;
    if (pattern == 1) {
        float phase = fract((v_uv.x + v_uv.y) / 8.0);
        float w = fwidth((v_uv.x + v_uv.y) / 8.0);
        float on = smoothstep(0.5 - w, 0.5 + w, phase) - smoothstep(1.0 - w, 1.0 + w, phase)
                   + 1.0 - smoothstep(-w, w, phase);
        albedo = mix(tape_albedo, pattern_albedo, clamp(on, 0.0, 1.0));
    } else if (pattern == 2) {
        float q = sin(v_uv.x * 0.21 + 1.3 * sin(v_uv.y * 0.09)) + sin(v_uv.y * 0.17 + 0.7 * cos(v_uv.x * 0.13));
        float w = max(fwidth(q), 1e-4);
        albedo = mix(tape_albedo, pattern_albedo, smoothstep(0.35 - w, 0.35 + w, q));
    }
    vec3 tape = shade_phong(albedo, v_normal, v_world, tape_specular, tape_shininess);
    vec3 skin = shade(skin_albedo, v_normal, v_world, 0.06);
    out_colour = vec4(mix(tape, skin, cover), 1.0);
    out_id = (dist < hole_radius) ? uint(HOLE_BASE + k) : 2u;
}
""".replace("HOLE_BASE", str(HOLE_BASE))

_PROP_VERTEX = _CAMERA + """
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_colour;
out vec3 v_world;
out vec3 v_normal;
out vec3 v_colour;
void main() {
    vec3 pc = rot * in_pos + trans;
    gl_Position = project(pc);
    v_world = in_pos;
    v_normal = in_normal;
    v_colour = in_colour;
}
"""

_PROP_FRAGMENT = """
#version 330
in vec3 v_world;
in vec3 v_normal;
in vec3 v_colour;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out uint out_id;
""" + _LIGHTING.replace("MAX_LIGHTS", str(MAX_LIGHTS)) + """
void main() {
    out_colour = vec4(shade(v_colour, v_normal, v_world, 0.08), 1.0);
    out_id = 3u;
}
"""

_BALL_FRAGMENT = """
#version 330
uniform vec3 ball_albedo;
uniform int id_offset;
flat in int v_instance;
in vec3 v_world;
in vec3 v_normal;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out uint out_id;
""" + _LIGHTING.replace("MAX_LIGHTS", str(MAX_LIGHTS)) + """
void main() {
    out_colour = vec4(shade(ball_albedo, v_normal, v_world, 0.05), 1.0);
    out_id = uint(BALL_BASE + id_offset + v_instance);
}
""".replace("BALL_BASE", str(BALL_BASE))


_SHADOW_VERTEX = """
#version 330
uniform mat4 light_clip;   // world → clip space of one light's orthographic tile
in vec3 in_pos;
void main() {
    gl_Position = light_clip * vec4(in_pos, 1.0);
}
"""

_SHADOW_BALL_VERTEX = """
#version 330
uniform mat4 light_clip;
in vec3 in_pos;
in vec4 in_ball;
void main() {
    gl_Position = light_clip * vec4(in_ball.xyz + in_ball.w * in_pos, 1.0);
}
"""

_SHADOW_FRAGMENT = """
#version 330
void main() {}
"""


def light_basis(direction: FloatArray) -> FloatArray:
    """Rows ``(r, u, l)``: a right-handed orthonormal basis whose third axis ``l`` points towards the
    light (``r × u = l``); light-space coordinates of a world point ``p`` are ``basis @ p``."""
    lvec = np.asarray(direction, dtype=float)
    lvec = lvec / np.linalg.norm(lvec)
    helper = np.array([0.0, 0.0, 1.0]) if abs(lvec[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    r = np.cross(helper, lvec)
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(lvec, r), lvec])


@dataclass(frozen=True, slots=True)
class ShadowTile:
    """One directional light's orthographic shadow map: light-space box of the casters.

    ``basis (3, 3)`` from :func:`light_basis`; ``lo``/``hi`` the box corners in light space (m),
    the third coordinate growing towards the light. ``unit`` maps a world point to tile
    coordinates ``(u, v, depth)`` in 0..1 (depth 0 nearest the light).
    """

    basis: FloatArray
    lo: FloatArray
    hi: FloatArray
    size_px: int

    @classmethod
    def fit(cls, direction: FloatArray, casters_m: FloatArray, *, size_px: int, margin_m: float = 0.05,
            reach_m: float = 3.0) -> ShadowTile:
        """The box around ``casters_m (N, 3)`` seen from the light, ``margin_m`` wider on every side
        and ``reach_m`` deeper towards the light (casters that far in front still cast)."""
        basis = light_basis(direction)
        q = np.asarray(casters_m, dtype=float) @ basis.T
        lo, hi = q.min(axis=0) - margin_m, q.max(axis=0) + margin_m
        hi[2] += reach_m
        return cls(basis=basis, lo=lo, hi=hi, size_px=size_px)

    @property
    def texel_m(self) -> float:
        return float(np.max(self.hi[:2] - self.lo[:2]) / self.size_px)

    def unit_matrix(self) -> FloatArray:
        """4×4: world → ``(u, v, depth, 1)``."""
        span = self.hi - self.lo
        m = np.zeros((4, 4))
        m[0, :3], m[0, 3] = self.basis[0] / span[0], -self.lo[0] / span[0]
        m[1, :3], m[1, 3] = self.basis[1] / span[1], -self.lo[1] / span[1]
        m[2, :3], m[2, 3] = -self.basis[2] / span[2], self.hi[2] / span[2]
        m[3, 3] = 1.0
        return m

    def clip_matrix(self) -> FloatArray:
        """4×4: world → clip space of the tile (``2·unit − 1``)."""
        to_clip = np.diag([2.0, 2.0, 2.0, 1.0])
        to_clip[:3, 3] = -1.0
        return to_clip @ self.unit_matrix()

    def unit(self, points_m: FloatArray) -> FloatArray:
        p = np.asarray(points_m, dtype=float)
        m = self.unit_matrix()
        return p @ m[:3, :3].T + m[:3, 3]


def create_context() -> Any:
    """A standalone EGL moderngl context, or :class:`RenderError` naming the packages to install."""
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - moderngl is a dependency
        raise RenderError(f"moderngl is not installed ({exc}); pip install moderngl") from None
    try:
        return moderngl.create_context(standalone=True, backend="egl", require=330)  # type: ignore[arg-type]
    except Exception as exc:  # moderngl raises plain Exception for EGL failures
        raise RenderError(
            f"cannot create an OpenGL context with EGL ({exc}). Synthetic captures need Mesa's EGL "
            f"and OpenGL libraries; on Debian/Ubuntu: apt-get install {EGL_PACKAGES}") from None


def icosphere(subdivisions: int = 2) -> tuple[FloatArray, NDArray[np.int32]]:
    """Unit icosphere vertices (V, 3) and faces (F, 3)."""
    p = (1 + 5**0.5) / 2
    verts = [(-1, p, 0), (1, p, 0), (-1, -p, 0), (1, -p, 0), (0, -1, p), (0, 1, p), (0, -1, -p), (0, 1, -p),
             (p, 0, -1), (p, 0, 1), (-p, 0, -1), (-p, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
             (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    v = [np.array(x, float) / np.linalg.norm(x) for x in verts]
    f = faces

    def mid(i: int, j: int, cache: dict[tuple[int, int], int]) -> int:
        key = (min(i, j), max(i, j))
        if key not in cache:
            m = v[i] + v[j]
            v.append(m / np.linalg.norm(m))
            cache[key] = len(v) - 1
        return cache[key]

    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}
        nf = []
        for a, b, c in f:
            ab, bc, ca = mid(a, b, cache), mid(b, c, cache), mid(c, a, cache)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = nf
    return np.array(v), np.array(f, dtype=np.int32)


@dataclass(frozen=True, slots=True)
class Lighting:
    """Directional lights (unit directions towards the light, RGB intensities; at most
    ``MAX_LIGHTS``) and ambient. The default is the three-light studio."""

    directions: tuple[tuple[float, float, float], ...] = ((0.0, -0.8, 0.6), (0.8, -0.5, 0.2), (-0.8, -0.5, 0.1))
    colours: tuple[tuple[float, float, float], ...] = ((0.55, 0.55, 0.55), (0.2, 0.2, 0.2), (0.2, 0.2, 0.2))
    ambient: tuple[float, float, float] = (0.3, 0.3, 0.3)


LIGHTING_PRESETS: dict[str, Lighting] = {
    # key light above the cameras plus two side fills (the original renders)
    "studio": Lighting(),
    # one light high and to the subject's left, little ambient: strong shading across the back
    "single": Lighting(directions=((-0.6, -0.5, 0.6),), colours=((0.85, 0.85, 0.82),), ambient=(0.12, 0.12, 0.12)),
    # five lights of a lab ceiling and walls, warm and cold, flat shading
    "many": Lighting(directions=((0.0, -0.5, 0.9), (0.7, -0.6, 0.3), (-0.7, -0.6, 0.3), (0.3, 0.4, 0.9),
                                 (-0.3, -0.9, -0.2)),
                     colours=((0.30, 0.30, 0.32), (0.22, 0.20, 0.17), (0.17, 0.19, 0.22), (0.15, 0.15, 0.15),
                              (0.08, 0.08, 0.08)), ambient=(0.25, 0.25, 0.25)),
}


@dataclass(frozen=True, slots=True, eq=False)
class RenderCamera:
    """A pinhole render camera: world→camera ``rotation (3, 3)``, ``translation_m (3,)``,
    ``intrinsics (fx, fy, cx, cy)`` of a canvas of ``size_px (W, H)``."""

    rotation: FloatArray
    translation_m: FloatArray
    intrinsics: tuple[float, float, float, float]
    size_px: tuple[int, int]

    @property
    def centre_m(self) -> FloatArray:
        return np.asarray(-self.rotation.T @ self.translation_m)


@dataclass(frozen=True, slots=True, eq=False)
class RenderOutput:
    """``colour (H, W, 3) uint8`` (RGB, saturating at 255) and ``ids (H, W) uint32``."""

    colour: NDArray[np.uint8]
    ids: NDArray[np.uint32]


class SceneRenderer:
    """Renders the torso, the tape and balls into pinhole canvases. Holds GL resources.

    Use as a context manager, or call :meth:`release`.
    """

    def __init__(self, *, n_body_vertices: int, body_faces: NDArray[np.int32], n_tape_vertices: int,
                 tape_faces: NDArray[np.int32], tape_uv_mm: FloatArray, hole_uv_mm: FloatArray,
                 hole_radius_mm: float, skin_rgb: tuple[float, float, float],
                 tape_rgb: tuple[float, float, float], ball_rgb: tuple[float, float, float],
                 lighting: Lighting | None = None, max_balls: int = 0, clip_m: tuple[float, float] = (0.2, 30.0),
                 coarse_ball_radius_m: float = 0.006, tape_pattern: int = 0,
                 pattern_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0), tape_specular: float = 0.03,
                 tape_shininess: float = 40.0, scenery: tuple[FloatArray, FloatArray, FloatArray,
                                                              NDArray[np.int32]] | None = None,
                 shadows: bool = False, shadow_map_px: int = 2048) -> None:
        """``scenery``: a static mesh ``(vertices (V, 3), normals (V, 3), colours (V, 3), faces (F, 3))``
        drawn with id ``ID_SCENERY`` (background objects, another person).

        ``shadows``: every light casts shadows through an orthographic shadow map of
        ``shadow_map_px``² texels fitted around the body (see :meth:`_render_shadow_maps`)."""
        if len(hole_uv_mm) > MAX_HOLES:
            raise RenderError(f"the renderer draws at most {MAX_HOLES} holes, the layout has {len(hole_uv_mm)}")
        self.ctx = create_context()
        ctx = self.ctx
        self._fbos: dict[tuple[int, int], Any] = {}
        self.clip_m = clip_m
        self.skin_prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=_SKIN_FRAGMENT)
        self.tape_prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=_TAPE_FRAGMENT)
        self.ball_prog = ctx.program(vertex_shader=_BALL_VERTEX, fragment_shader=_BALL_FRAGMENT)
        self.prop_prog = ctx.program(vertex_shader=_PROP_VERTEX, fragment_shader=_PROP_FRAGMENT)
        self._programs = (self.skin_prog, self.tape_prog, self.ball_prog, self.prop_prog)
        light = lighting or Lighting()
        self.lighting = light
        n_lights = len(light.directions)
        if not 1 <= n_lights <= MAX_LIGHTS or len(light.colours) != n_lights:
            raise RenderError(f"lighting needs 1..{MAX_LIGHTS} lights with one colour each, got "
                              f"{n_lights} directions and {len(light.colours)} colours")
        dirs = np.zeros((MAX_LIGHTS, 3))
        dirs[:n_lights] = np.array(light.directions, float)
        dirs[:n_lights] /= np.linalg.norm(dirs[:n_lights], axis=1, keepdims=True)
        cols = np.zeros((MAX_LIGHTS, 3))
        cols[:n_lights] = light.colours
        for prog in self._programs:
            prog["light_dir"].write(dirs.astype("f4").tobytes())
            prog["light_col"].write(cols.astype("f4").tobytes())
            prog["n_lights"].value = n_lights
            prog["ambient"].value = tuple(light.ambient)
            prog["clip"].value = clip_m
        self.skin_prog["skin_albedo"].value = tuple(skin_rgb)
        self.tape_prog["skin_albedo"].value = tuple(skin_rgb)
        self.tape_prog["tape_albedo"].value = tuple(tape_rgb)
        self.tape_prog["pattern_albedo"].value = tuple(pattern_rgb)
        self.tape_prog["pattern"].value = int(tape_pattern)
        self.tape_prog["tape_specular"].value = float(tape_specular)
        self.tape_prog["tape_shininess"].value = float(tape_shininess)
        self.tape_prog["n_holes"].value = len(hole_uv_mm)
        self.tape_prog["hole_radius"].value = float(hole_radius_mm)
        self.ball_prog["ball_albedo"].value = tuple(ball_rgb)
        holes = np.zeros((1, max(len(hole_uv_mm), 1), 2), "f4")
        holes[0, : len(hole_uv_mm)] = hole_uv_mm
        self.hole_tex = ctx.texture((holes.shape[1], 1), 2, holes.tobytes(), dtype="f4")
        self.hole_tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self.tape_prog["holes"].value = 0
        # shadow maps: one depth tile per light in one atlas (a 1-texel dummy without shadows)
        self.shadows = bool(shadows)
        self.shadow_map_px = int(shadow_map_px) if shadows else 1
        if shadows and not 64 <= shadow_map_px <= 4096:
            raise RenderError(f"shadow maps must have 64..4096 texels a side, got {shadow_map_px}")
        self.shadow_atlas = ctx.depth_texture((self.shadow_map_px * n_lights, self.shadow_map_px))
        self.shadow_atlas.compare_func = "<="
        self.shadow_atlas.filter = (ctx.LINEAR, ctx.LINEAR)
        self.shadow_atlas.repeat_x = self.shadow_atlas.repeat_y = False
        self.shadow_fbo = ctx.framebuffer(depth_attachment=self.shadow_atlas)
        self.shadow_tiles: tuple[ShadowTile, ...] = ()
        self._shadow_dirty = True
        self._body_vertices: FloatArray | None = None
        for prog in self._programs:
            prog["shadows"].value = int(self.shadows)
            prog["shadow_atlas"].value = 1
        self.shadow_prog = ctx.program(vertex_shader=_SHADOW_VERTEX, fragment_shader=_SHADOW_FRAGMENT)
        self.shadow_ball_prog = ctx.program(vertex_shader=_SHADOW_BALL_VERTEX, fragment_shader=_SHADOW_FRAGMENT)

        self.n_body, self.n_tape = n_body_vertices, n_tape_vertices
        self.body_vbo = ctx.buffer(reserve=n_body_vertices * 6 * 4, dynamic=True)
        self.body_ibo = ctx.buffer(np.ascontiguousarray(body_faces, "i4").tobytes())
        self.body_vao = ctx.vertex_array(self.skin_prog, [(self.body_vbo, "3f 3f", "in_pos", "in_normal")],
                                         self.body_ibo)
        self.body_shadow_vao = ctx.vertex_array(self.shadow_prog, [(self.body_vbo, "3f 12x", "in_pos")],
                                                self.body_ibo)
        self.tape_vbo = ctx.buffer(reserve=n_tape_vertices * 6 * 4, dynamic=True)
        self.tape_uv = ctx.buffer(np.ascontiguousarray(tape_uv_mm, "f4").tobytes())
        self.tape_ibo = ctx.buffer(np.ascontiguousarray(tape_faces, "i4").tobytes())
        self.tape_vao = ctx.vertex_array(self.tape_prog, [(self.tape_vbo, "3f 3f", "in_pos", "in_normal"),
                                                            (self.tape_uv, "2f", "in_uv")], self.tape_ibo)
        # Balls up to ``coarse_ball_radius_m`` use an 80-face icosphere scaled so its silhouette
        # error is ±3 % of the radius; larger ones a 1280-face one (±0.2 %).
        self.coarse_ball_radius_m = coarse_ball_radius_m
        self.max_balls = max_balls
        self._ball_parts: list[tuple[Any, Any, int]] = []  # (vao, instance buffer, count)
        self._ball_shadow_vaos: list[Any] = []
        if max_balls:
            for subdivisions in (1, 3):
                sphere_v, sphere_f = icosphere(subdivisions)
                centroid_r = np.linalg.norm(sphere_v[sphere_f].mean(axis=1), axis=1).mean()
                sphere_v = sphere_v * (2.0 / (1.0 + centroid_r))
                vbo = ctx.buffer(sphere_v.astype("f4").tobytes())
                ibo = ctx.buffer(sphere_f.astype("i4").tobytes())
                buf = ctx.buffer(reserve=max_balls * 16, dynamic=True)
                vao = ctx.vertex_array(self.ball_prog, [(vbo, "3f", "in_pos"), (buf, "4f/i", "in_ball")], ibo)
                self._ball_parts.append((vao, buf, 0))
                self._ball_shadow_vaos.append(ctx.vertex_array(
                    self.shadow_ball_prog, [(vbo, "3f", "in_pos"), (buf, "4f/i", "in_ball")], ibo))
        self._ball_order = np.zeros(0, dtype=np.int64)
        self.prop_vao: Any = None
        if scenery is not None and len(scenery[3]):
            pv, pn, pc, pf = scenery
            data = np.hstack([pv, pn, pc]).astype("f4")
            self.prop_vao = ctx.vertex_array(self.prop_prog, [(ctx.buffer(data.tobytes()), "3f 3f 3f", "in_pos",
                                                                "in_normal", "in_colour")],
                                             ctx.buffer(np.ascontiguousarray(pf, "i4").tobytes()))

    # --- scene updates ------------------------------------------------------------------
    def set_body(self, vertices_m: FloatArray, normals: FloatArray) -> None:
        self.body_vbo.write(np.hstack([vertices_m, normals]).astype("f4").tobytes())
        self._body_vertices = np.asarray(vertices_m, dtype=float)
        self._shadow_dirty = True

    def set_tape(self, vertices_m: FloatArray, normals: FloatArray) -> None:
        self.tape_vbo.write(np.hstack([vertices_m, normals]).astype("f4").tobytes())

    def set_balls(self, centres_m: FloatArray, radii_m: FloatArray) -> None:
        """Balls (B, 3), (B,); ids follow this order (``BALL_BASE + i``). Small ones must come first."""
        n = len(centres_m)
        if n > self.max_balls:
            raise ValueError(f"{n} balls > max_balls {self.max_balls}")
        self._shadow_dirty = True
        if n == 0:
            self._ball_parts = [(vao, buf, 0) for vao, buf, _ in self._ball_parts]
            return
        data = np.hstack([centres_m, radii_m[:, None]]).astype("f4")
        small = radii_m <= self.coarse_ball_radius_m
        n_small = int(small.sum())
        if not np.all(small[:n_small]):
            raise ValueError("balls must be ordered: small (coarse) ones first")
        (vao0, buf0, _), (vao1, buf1, _) = self._ball_parts
        if n_small:
            buf0.write(data[:n_small].tobytes())
        if n > n_small:
            buf1.write(data[n_small:].tobytes())
        self._ball_parts = [(vao0, buf0, n_small), (vao1, buf1, n - n_small)]

    # --- rendering ----------------------------------------------------------------------
    def _fbo(self, size: tuple[int, int]) -> Any:
        if size not in self._fbos:
            ctx = self.ctx
            colour = ctx.texture(size, 4, dtype="f1")
            ids = ctx.texture(size, 1, dtype="u4")
            depth = ctx.depth_renderbuffer(size)
            self._fbos[size] = (ctx.framebuffer(color_attachments=[colour, ids], depth_attachment=depth),
                                ctx.framebuffer(color_attachments=[colour]))
        return self._fbos[size]

    def _render_shadow_maps(self) -> None:
        """One depth pass per light into its tile of the atlas.

        Each light looks along ``−direction`` with an orthographic box fitted around the body's
        vertices (5 cm margin, 3 m deeper towards the light): the casters are the body and the
        balls inside that box (the tape lies on the skin; the scenery neither casts nor, outside
        the box, receives). Only faces turned away from the light are drawn (closed meshes'
        far sides), so lit surfaces do not shadow themselves; receivers are compared with a bias
        of 1 mm plus an offset of 1.5 texels along their normal, and 3×3 bilinear comparisons
        (percentage-closer filtering) soften the edge over about 3 texels.
        """
        ctx = self.ctx
        if self._body_vertices is None:
            raise RenderError("set_body before rendering with shadows")
        light = self.lighting
        size = self.shadow_map_px
        self.shadow_tiles = tuple(ShadowTile.fit(np.asarray(d, float), self._body_vertices, size_px=size)
                                  for d in light.directions)
        self.shadow_fbo.use()
        self.shadow_fbo.clear(depth=1.0)
        ctx.enable(ctx.DEPTH_TEST | ctx.CULL_FACE)
        ctx.front_face = "ccw"  # light space is right-handed with y up: outward faces are CCW
        ctx.cull_face = "front"
        mats = np.zeros((MAX_LIGHTS, 4, 4))
        bias = np.zeros(MAX_LIGHTS)
        offset = np.zeros(MAX_LIGHTS)
        for i, tile in enumerate(self.shadow_tiles):
            ctx.viewport = (i * size, 0, size, size)
            clip = np.ascontiguousarray(tile.clip_matrix().T, "f4").tobytes()  # column-major
            self.shadow_prog["light_clip"].write(clip)
            self.body_shadow_vao.render()
            if self._ball_shadow_vaos:
                self.shadow_ball_prog["light_clip"].write(clip)
                for vao, (_, _, count) in zip(self._ball_shadow_vaos, self._ball_parts, strict=True):
                    if count:
                        vao.render(instances=count)
            mats[i] = tile.unit_matrix()
            bias[i] = 0.001 / float(tile.hi[2] - tile.lo[2])
            offset[i] = 1.5 * tile.texel_m
        ctx.cull_face = "back"
        for prog in self._programs:
            prog["shadow_mat"].write(np.ascontiguousarray(mats.transpose(0, 2, 1), "f4").tobytes())
            prog["shadow_bias"].write(bias.astype("f4").tobytes())
            prog["shadow_offset"].write(offset.astype("f4").tobytes())
        self._shadow_dirty = False

    def render(self, camera: RenderCamera, background_rgb: tuple[float, float, float]) -> RenderOutput:
        """Render the current scene into ``camera``'s canvas."""
        ctx = self.ctx
        if self.shadows and self._shadow_dirty:
            self._render_shadow_maps()
        w, h = camera.size_px
        fbo, colour_only = self._fbo((w, h))
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)  # zeroes the id attachment too (bit pattern of 0.0)
        colour_only.clear(*background_rgb, 1.0)
        fbo.use()
        ctx.enable(ctx.DEPTH_TEST)
        # Outward faces are counter-clockwise seen from outside; with image rows = window rows
        # (y down) they appear clockwise on screen, so the front face is CW.
        ctx.enable(ctx.CULL_FACE)
        ctx.front_face = "cw"
        for prog in self._programs:
            prog["rot"].write(np.ascontiguousarray(camera.rotation.T, "f4").tobytes())  # column-major
            prog["trans"].value = tuple(float(x) for x in camera.translation_m)
            prog["intr"].value = tuple(float(x) for x in camera.intrinsics)
            prog["size"].value = (float(w), float(h))
            prog["eye"].value = tuple(float(x) for x in camera.centre_m)
        self.hole_tex.use(0)
        self.shadow_atlas.use(1)
        self.body_vao.render()
        self.tape_vao.render()
        if self.prop_vao is not None:
            self.prop_vao.render()
        offset = 0
        for vao, _, count in self._ball_parts:
            if count:
                self.ball_prog["id_offset"].value = offset
                vao.render(instances=count)
            offset += count
        colour = np.frombuffer(fbo.read(components=3, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 3)
        ids = np.frombuffer(fbo.read(components=1, attachment=1, dtype="u4"), np.uint32).reshape(h, w)
        return RenderOutput(colour=colour, ids=ids)

    def release(self) -> None:
        self.ctx.release()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
