"""pybullet: the scene, the quadcopter and its body-mounted camera and lidar.

Headless (``DIRECT``), the client id on every call, a fixed time step. The vehicle is
one rigid body driven by a collective thrust along its body z axis and body torques,
computed by a cascaded controller like an autopilot's: altitude and velocity loops
give an acceleration, limited by the tilt and thrust limits, which sets a thrust
vector and so an attitude; a geometric attitude controller turns the attitude error
into torques; the thrust has a first-order motor lag. A velocity + yaw command so
produces lag, tilt and overshoot as on a real vehicle.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import pkgutil
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from foam_common.setpoints import VelocityTargetEnu
from sim.worlds import Box, World

log = logging.getLogger(__name__)
G = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """A 500-class quadcopter like the paper's (TBS 500, 3S, Pixhawk 4)."""

    mass_kg: float = 1.5
    radius_m: float = 0.3  # collision radius
    inertia_kg_m2: tuple[float, float, float] = (0.029, 0.029, 0.055)
    thrust_to_weight: float = 2.0
    tilt_max_rad: float = math.radians(35.0)
    motor_tau_s: float = 0.05  # first-order thrust lag
    drag_n_per_m_s: float = 0.25  # linear airframe drag
    # velocity loop (PX4 MPC_XY_VEL_P_ACC / I / D, MPC_Z_VEL_P_ACC, MPC_Z_P)
    vel_p: float = 1.8
    vel_i: float = 0.4
    vel_d: float = 0.2
    z_p: float = 1.5
    vz_p: float = 4.0
    vz_max_m_s: float = 2.0
    # attitude loop natural frequencies [rad/s] and damping
    att_wn: float = 14.0
    yaw_wn: float = 6.0
    att_zeta: float = 0.85
    yaw_rate_max_rad_s: float = math.radians(150.0)
    camera_offset_m: float = 0.12  # ahead of the centre
    lidar_offset_z_m: float = 0.08  # above the centre


# ---------------------------------------------------------------- textures


def _texture_image(kind: str, rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Procedural RGB textures with corners for Shi-Tomasi to find."""
    if kind == "bark":
        img = np.full((size, size, 3), (70, 50, 35), np.uint8)
        for _ in range(60):  # dark and light blotches of bark
            x, y = rng.integers(0, size, 2)
            w, h = rng.integers(12, 60), rng.integers(8, 40)
            shade = int(rng.integers(15, 170))
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)),
                          (shade, int(shade * 0.8), int(shade * 0.6)), -1)
        return img
    if kind == "stripes":  # a survey pole's checkerboard
        img = np.full((size, size, 3), 235, np.uint8)
        step = size // 8
        for i in range(8):
            for j in range(8):
                if (i + j) % 2:
                    img[i * step:(i + 1) * step, j * step:(j + 1) * step] = (200, 40, 20)
        return img
    if kind == "brick":
        img = np.full((size, size, 3), (150, 150, 150), np.uint8)
        bh = size // 8
        for row in range(8):
            off = (row % 2) * bh
            for col in range(-1, 5):
                x0 = col * 2 * bh + off
                c = int(rng.integers(90, 200))
                cv2.rectangle(img, (x0 + 2, row * bh + 2), (x0 + 2 * bh - 2, (row + 1) * bh - 2),
                              (c, int(c * 0.45), int(c * 0.3)), -1)
        return img
    if kind == "ground":
        base = rng.integers(60, 140, (size // 8, size // 8)).astype(np.uint8)
        g = cv2.resize(base, (size, size), interpolation=cv2.INTER_NEAREST)
        g = cv2.GaussianBlur(g, (0, 0), 2)
        return np.stack([g * 0.55, g, g * 0.45], axis=2).astype(np.uint8)
    if kind == "glass":  # bird-safe glass: a pale pane with a dot grid and mullions
        img = np.full((size, size, 3), (170, 190, 200), np.uint8)
        step = size // 8
        for i in range(8):
            for j in range(8):
                jitter = rng.integers(-4, 5, 2)
                cv2.circle(img, (int(j * step + step // 2 + jitter[0]),
                                 int(i * step + step // 2 + jitter[1])), 5,
                           (40, 50, 60), -1)
        cv2.rectangle(img, (0, 0), (size - 1, size - 1), (30, 30, 30), 6)
        return img
    raise ValueError(f"texture {kind!r}: not bark, stripes, brick, ground, glass or plain")


# ---------------------------------------------------------------- the scene


def _cylinder_mesh(radius: float, height: float, segments: int = 16, caps: bool = False,
                   cell_m: float | None = None, copies_around: int = 4
                   ) -> tuple[list, list, list, list]:
    """A vertical cylinder centred on the origin, in textured cells.

    Rings every ``cell_m`` (``CELL_M``) up the trunk; around it, the texture repeats
    ``copies_around`` times. With ``caps`` its ends are closed by discs (a limb's ends
    show; a trunk's never do).
    """
    verts, uvs, normals, idx = [], [], [], []
    radius = radius / math.cos(math.pi / segments) + VISUAL_OUTSET_M  # circumscribed
    rings = max(1, round(height / (cell_m or CELL_M)))
    per_copy = segments // copies_around
    for r in range(rings):
        z0, z1 = height * r / rings - height / 2, height * (r + 1) / rings - height / 2
        for k in range(segments):
            a0, a1 = 2 * math.pi * k / segments, 2 * math.pi * (k + 1) / segments
            u0, u1 = (k % per_copy) / per_copy, (k % per_copy + 1) / per_copy
            base = len(verts)
            for (a, u) in ((a0, u0), (a1, u1)):
                for z, v in ((z0, 0.0), (z1, 1.0)):
                    verts.append([radius * math.cos(a), radius * math.sin(a), z])
                    uvs.append([u, v])
                    normals.append([math.cos(a), math.sin(a), 0.0])
            # vertices: 0 (a0, z0), 1 (a0, z1), 2 (a1, z0), 3 (a1, z1); outward-facing
            idx += [base, base + 2, base + 1, base + 1, base + 2, base + 3]
    for z, nz in ((-height / 2, -1.0), (height / 2, 1.0)) if caps else ():
        centre = len(verts)
        verts.append([0.0, 0.0, z])
        uvs.append([0.5, 0.5])
        normals.append([0.0, 0.0, nz])
        for k in range(segments):
            a = 2 * math.pi * k / segments
            verts.append([radius * math.cos(a), radius * math.sin(a), z])
            uvs.append([0.5 + 0.5 * math.cos(a), 0.5 + 0.5 * math.sin(a)])
            normals.append([0.0, 0.0, nz])
        for k in range(segments):
            a, b = centre + 1 + k, centre + 1 + (k + 1) % segments
            idx += [centre, a, b] if nz > 0 else [centre, b, a]  # facing out
    return verts, idx, uvs, normals


GROUND_TILE_M = 8.0  # the ground's texture repeats every this many metres
CHUNK_M = 10.0  # obstacle visuals are merged per texture and square of ground this size


def _chunk(x_m: float, y_m: float) -> tuple[int, int]:
    return math.floor(x_m / CHUNK_M), math.floor(y_m / CHUNK_M)


CELL_M = 2.0  # surfaces are split into cells this size, each carrying the whole texture
# pybullet draws a body's collision shape when it has no visual shape, so the textured
# mesh was put just outside the collision geometry (or the two z-fight); the collision
# shapes are hidden now, the outset stays so that the frames stay as they were
VISUAL_OUTSET_M = 0.01
LIMB_BARK_ASPECT = 2.0  # a limb's texture cell: this many times longer than wide


def _quad_grid(origin: np.ndarray, du: np.ndarray, dv: np.ndarray, normal: list[float],
               mesh: tuple[list, list, list, list]) -> None:
    """Add a planar rectangle ``origin + s*du + t*dv`` as a grid of textured cells.

    pybullet clamps UVs (no wrap) and TinyRenderer smears textures over large
    triangles close to the camera, so every cell is small and maps [0, 1] once.
    """
    verts, idx, uvs, normals = mesh
    nu = max(1, round(float(np.linalg.norm(du)) / CELL_M))
    nv = max(1, round(float(np.linalg.norm(dv)) / CELL_M))
    for i in range(nu):
        for j in range(nv):
            p0 = origin + du * (i / nu) + dv * (j / nv)
            a, b = du / nu, dv / nv
            base = len(verts)
            verts += [list(p0), list(p0 + a), list(p0 + a + b), list(p0 + b)]
            uvs += [[0, 0], [1, 0], [1, 1], [0, 1]]
            normals += [normal] * 4
            idx += [base, base + 1, base + 2, base, base + 2, base + 3]


def _box_mesh(b: Box) -> tuple[list, list, list, list]:
    """The four walls and the roof of a yawed box."""
    c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
    hx, hy = b.size_x_m / 2 + VISUAL_OUTSET_M, b.size_y_m / 2 + VISUAL_OUTSET_M
    h = b.height_m + VISUAL_OUTSET_M

    def world(lx: float, ly: float, z: float) -> np.ndarray:
        return np.array([b.x_m + c * lx - s * ly, b.y_m + s * lx + c * ly, z])

    mesh: tuple[list, list, list, list] = ([], [], [], [])
    corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    for k in range(4):
        (x0, y0), (x1, y1) = corners[k], corners[(k + 1) % 4]
        length = math.hypot(x1 - x0, y1 - y0)
        nx, ny = (y1 - y0) / length, -(x1 - x0) / length
        p0, p1 = world(x0, y0, 0), world(x1, y1, 0)
        _quad_grid(p0, p1 - p0, np.array([0, 0, h]), [c * nx - s * ny, s * nx + c * ny, 0.0],
                   mesh)
    p0 = world(-hx, -hy, h)
    _quad_grid(p0, world(hx, -hy, h) - p0, world(-hx, hy, h) - p0, [0, 0, 1], mesh)
    return mesh


def _write_obj(path: Path, verts: list, idx: list, uvs: list, normals: list) -> str:
    """An OBJ file with UVs: both renderers (TinyRenderer and EGL) load these."""
    lines = [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in verts]
    lines += [f"vt {u:.5f} {v:.5f}" for u, v in uvs]
    lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in normals]
    for k in range(0, len(idx), 3):
        a, b, c = (i + 1 for i in idx[k:k + 3])
        lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence what pybullet's C code prints to stdout (the EGL plugin is chatty)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class Scene:
    """A pybullet client holding one world's ground and obstacles."""

    def __init__(self, world: World, textureless: bool = False, use_egl: bool = True) -> None:
        with quiet_stdout():
            self.cid = pb.connect(pb.DIRECT)
        # pybullet caches every OBJ it loads in a process-wide table keyed by path and
        # never frees it; each scene writes its meshes to new paths, so the cache only
        # grew (2.3 MB a scene: benchmarks/sim_memory.py --scenes) and never hit
        pb.setPhysicsEngineParameter(enableFileCaching=0, physicsClientId=self.cid)
        self.world = world
        self.renderer = pb.ER_TINY_RENDERER
        self.renderer_name = "tiny"
        if use_egl:
            self._try_egl()
        pb.setGravity(0, 0, -G, physicsClientId=self.cid)
        rng = np.random.default_rng(world.seed + 7)
        self._tex_dir = tempfile.TemporaryDirectory(prefix="foam-tex-")
        self._textures: dict[str, int] = {}
        self._texture_rgb: dict[str, np.ndarray] = {}
        self.textureless = textureless
        self.obstacle_ids: dict[int, str] = {}
        self.lidar_transparent: set[int] = set()  # bodies the lidar's beams pass through
        # (body, bounding-sphere centre, radius): what cull_to_view may hide
        self._cullable: list[tuple[int, np.ndarray, float]] = []
        self._build_ground(rng)
        self._build_obstacles(rng)
        self._cull_centres = np.array([c for _, c, _ in self._cullable]).reshape(-1, 3)
        self._cull_radii = np.array([r for _, _, r in self._cullable])
        self._cull_rgba = [pb.getVisualShapeData(b, physicsClientId=self.cid)[0][7]
                           for b, _, _ in self._cullable]
        self._cull_shown = np.ones(len(self._cullable), bool)

    def cull_to_view(self, eye: np.ndarray, rot: np.ndarray, hfov_rad: float,
                     vfov_rad: float, far_m: float) -> None:
        """Hide (alpha 0, which TinyRenderer skips) the obstacle meshes whose bounding
        sphere lies wholly outside the camera's frustum, show the others: the same
        pixels, without the triangles that cannot reach the image. ``rot``'s columns are
        the camera's forward, left and up axes in the world."""
        if self.renderer != pb.ER_TINY_RENDERER or not self._cullable:
            return  # measured with TinyRenderer only
        c = (self._cull_centres - eye) @ rot  # centres in camera axes
        sh, ch = math.sin(hfov_rad / 2), math.cos(hfov_rad / 2)
        sv, cv = math.sin(vfov_rad / 2), math.cos(vfov_rad / 2)
        # signed distances to the four side planes (inward normals), the near and far
        dist = np.stack([sh * c[:, 0] - ch * c[:, 1], sh * c[:, 0] + ch * c[:, 1],
                         sv * c[:, 0] - cv * c[:, 2], sv * c[:, 0] + cv * c[:, 2],
                         c[:, 0], far_m - c[:, 0]], axis=1)
        shown = (dist >= -self._cull_radii[:, None]).all(axis=1)
        for k in np.flatnonzero(shown != self._cull_shown):
            rgba = [*self._cull_rgba[k][:3], self._cull_rgba[k][3] if shown[k] else 0.0]
            pb.changeVisualShape(self._cullable[k][0], -1, rgbaColor=rgba,
                                 physicsClientId=self.cid)
        self._cull_shown = shown

    def _try_egl(self) -> None:
        loader = pkgutil.get_loader("eglRenderer")
        if loader is None:
            log.info("renderer: TinyRenderer (pybullet has no eglRenderer plugin)")
            return
        try:
            with quiet_stdout():
                plugin = pb.loadPlugin(loader.get_filename(),  # type: ignore[union-attr]
                                       "_eglRendererPlugin", physicsClientId=self.cid)
        except Exception as exc:  # no libEGL on this machine
            plugin = -1
            log.debug("EGL plugin failed: %s", exc)
        if plugin >= 0:
            self.renderer, self.renderer_name = pb.ER_BULLET_HARDWARE_OPENGL, "egl"
        log.info("renderer: %s", "OpenGL through EGL" if plugin >= 0 else
                 "TinyRenderer (no EGL: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)")

    def _texture(self, kind: str, rng: np.random.Generator) -> int:
        if kind not in self._textures:
            path = Path(self._tex_dir.name) / f"{kind}.png"
            self._texture_rgb[kind] = _texture_image(kind, rng)
            cv2.imwrite(str(path), cv2.cvtColor(self._texture_rgb[kind], cv2.COLOR_RGB2BGR))
            self._textures[kind] = pb.loadTexture(str(path), physicsClientId=self.cid)
        return self._textures[kind]

    def _finish_visual(self, body: int, texture: str, rgba: list[float],
                       rng: np.random.Generator) -> None:
        kw: dict = {"specularColor": [0.05, 0.05, 0.05], "rgbaColor": rgba}
        if not self.textureless and texture != "plain":
            kw["textureUniqueId"] = self._texture(texture, rng)
            kw["rgbaColor"] = [1, 1, 1, 1]
        pb.changeVisualShape(body, -1, physicsClientId=self.cid, **kw)

    def _build_ground(self, rng: np.random.Generator) -> None:
        cid = self.cid
        col = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        x0, y0, x1, y1 = self.world.bounds_m
        half = max(abs(x0), abs(x1), abs(y0), abs(y1)) + 60.0
        # a grid of tiles, each carrying the whole texture once (UVs are clamped)
        tile = GROUND_TILE_M
        n = math.ceil(2 * half / tile)
        verts, idx, uvs = [], [], []
        for i in range(n):
            for j in range(n):
                x, y = -half + i * tile, -half + j * tile
                base = len(verts)
                verts += [[x, y, 0], [x + tile, y, 0], [x + tile, y + tile, 0], [x, y + tile, 0]]
                uvs += [[0, 0], [1, 0], [1, 1], [0, 1]]
                idx += [base, base + 1, base + 2, base, base + 2, base + 3]
        obj = _write_obj(Path(self._tex_dir.name) / "ground.obj", verts, idx, uvs,
                         [[0, 0, 1]] * len(verts))
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj, physicsClientId=cid)
        self.ground_id = pb.createMultiBody(0, col, vis, physicsClientId=cid)
        rgba = [0.35, 0.5, 0.3, 1]
        self._finish_visual(self.ground_id, "ground", rgba, rng)
        # what the camera draws itself (GroundPlane) when TinyRenderer would draw the ground
        self.ground_origin_m = -half
        self.ground_rgb = self._texture_rgb.get("ground", np.full(
            (1, 1, 3), np.round(np.array(rgba[:3]) * 255), np.uint8))
        self.ground_drawn_by_camera = self.renderer == pb.ER_TINY_RENDERER
        if self.ground_drawn_by_camera:
            pb.changeVisualShape(self.ground_id, -1, rgbaColor=[0, 0, 0, 0], physicsClientId=cid)

    def _build_obstacles(self, rng: np.random.Generator) -> None:
        """Collision bodies one per obstacle; visuals merged into one mesh per texture and
        ``CHUNK_M`` square of ground.

        The renderers pay a fixed cost per visual body and frame (about 0.1 ms each with
        EGL), so a forest of 200 trunks drawn as a few meshes renders several times faster;
        TinyRenderer also pays for every triangle it is given, seen or not (a forest's trunks
        cost ~6 ms a frame with none in view: benchmarks/render_cost.py), so the chunks out
        of view are not given (:meth:`cull_to_view`).
        """
        cid = self.cid
        meshes: dict[tuple[tuple[int, int], str], tuple[list, list, list, list]] = {}

        def add(key: tuple[tuple[int, int], str], v: list, i: list, uv: list, n: list
                ) -> None:
            mv, mi, muv, mn = meshes.setdefault(key, ([], [], [], []))
            base = len(mv)
            mv += v
            mi += [base + k for k in i]
            muv += uv
            mn += n

        def unseen(body: int) -> None:
            # pybullet draws a body without a visual shape as its collision shape: a
            # second trunk inside the textured one, a third of a frame's cost, no pixel
            pb.changeVisualShape(body, -1, rgbaColor=[0, 0, 0, 0], physicsClientId=cid)

        for k, c in enumerate(self.world.cylinders):
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=c.radius_m,
                                          height=c.height_m, physicsClientId=cid)
            body = pb.createMultiBody(0, col, -1, [c.x_m, c.y_m, c.height_m / 2],
                                      physicsClientId=cid)
            unseen(body)
            self.obstacle_ids[body] = f"cylinder {k}"
            v, i, uv, n = _cylinder_mesh(c.radius_m, c.height_m)
            add((_chunk(c.x_m, c.y_m), c.texture),
                [[x + c.x_m, y + c.y_m, z + c.height_m / 2] for x, y, z in v], i, uv, n)
        for k, limb in enumerate(self.world.limbs):
            # pybullet's cylinder runs along z: pitch it onto x, then yaw it
            q = pb.getQuaternionFromEuler([0, math.pi / 2, limb.yaw_rad])
            ux, uy = math.cos(limb.yaw_rad), math.sin(limb.yaw_rad)
            centre = [limb.x_m + ux * limb.length_m / 2, limb.y_m + uy * limb.length_m / 2,
                      limb.z_m]
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=limb.radius_m,
                                          height=limb.length_m, physicsClientId=cid)
            body = pb.createMultiBody(0, col, -1, centre, q, physicsClientId=cid)
            unseen(body)
            self.obstacle_ids[body] = f"limb {k}"
            rot = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
            # the bark once around the limb and twice as long along it, blotches the
            # trunks' size: with the trunks' cells (2 m, four copies around) a 0.16 m
            # limb's texture was stretched 16:1 into streaks along it, no corner a tracker
            # could follow along its length
            v, i, uv, n = _cylinder_mesh(limb.radius_m, limb.length_m, segments=8, caps=True,
                                         cell_m=LIMB_BARK_ASPECT * 2 * math.pi * limb.radius_m,
                                         copies_around=1)
            add((_chunk(limb.x_m, limb.y_m), limb.texture),
                [list(rot @ np.array(p) + centre) for p in v], i, uv,
                [list(rot @ np.array(x)) for x in n])
        for k, b in enumerate(self.world.boxes):
            half = [b.size_x_m / 2, b.size_y_m / 2, b.height_m / 2]
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            q = pb.getQuaternionFromEuler([0, 0, b.yaw_rad])
            body = pb.createMultiBody(0, col, -1, [b.x_m, b.y_m, b.height_m / 2], q,
                                      physicsClientId=cid)
            unseen(body)
            self.obstacle_ids[body] = f"box {k}"
            if b.lidar_transparent:
                self.lidar_transparent.add(body)
            add((_chunk(b.x_m, b.y_m), b.texture), *_box_mesh(b))
        # in insertion order: each texture is still made (drawing on rng) at its first use
        for (chunk, texture), (v, i, uv, n) in meshes.items():
            name = f"obstacles_{texture}_{chunk[0]}_{chunk[1]}.obj"
            obj = _write_obj(Path(self._tex_dir.name) / name, v, i, uv, n)
            vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj, physicsClientId=cid)
            body = pb.createMultiBody(0, -1, vis, [0, 0, 0], physicsClientId=cid)
            self._finish_visual(body, texture, [0.45, 0.35, 0.25, 1], rng)
            pts = np.asarray(v)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            self._cullable.append((body, (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2))

    def close(self) -> None:
        try:
            with quiet_stdout():
                pb.disconnect(self.cid)
        except pb.error:
            pass
        self._tex_dir.cleanup()


# ---------------------------------------------------------------- the vehicle


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


# np.cross and np.clip on 3-vectors and scalars cost more in argument handling than in
# arithmetic: these do the same arithmetic in the same order, 240 times a sim second
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _clip(x: float, lo: float, hi: float) -> float:
    return float(min(max(x, lo), hi))


class Quadcopter:
    """The rigid body and its autopilot-like cascaded controller."""

    def __init__(self, scene: Scene, params: VehicleParams, x: float, y: float, z: float,
                 yaw: float, physics_dt_s: float) -> None:
        self.scene, self.p, self.dt = scene, params, physics_dt_s
        cid = scene.cid
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=params.radius_m,
                                      physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=0.05, rgbaColor=[0, 0, 0, 0],
                                   physicsClientId=cid)
        q = pb.getQuaternionFromEuler([0, 0, yaw])
        self.body = pb.createMultiBody(params.mass_kg, col, vis, [x, y, z], q,
                                       physicsClientId=cid)
        pb.changeDynamics(self.body, -1, localInertiaDiagonal=list(params.inertia_kg_m2),
                          linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        self.inertia = np.array(params.inertia_kg_m2)
        self.thrust_n = params.mass_kg * G
        self.motors_on = True  # disarmed on the ground: no thrust, no torque
        self.vel_integral = np.zeros(2)
        self.prev_vel_error = np.zeros(2)
        self.yaw_sp = yaw
        self.setpoint = VelocityTargetEnu(0.0, 0.0, yaw, z)
        self.read()

    def read(self) -> None:
        cid = self.scene.cid
        pos, quat = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        lin, ang = pb.getBaseVelocity(self.body, physicsClientId=cid)
        self.pos = np.array(pos)
        self.quat = quat
        self.R = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        self.vel = np.array(lin)
        self.omega_world = np.array(ang)
        self.roll, self.pitch, self.yaw = pb.getEulerFromQuaternion(quat)

    def step(self) -> None:
        """One physics step: controller, forces, integration."""
        p, sp, dt, cid = self.p, self.setpoint, self.dt, self.scene.cid
        # velocity and altitude loops -> desired acceleration (world)
        err = np.array([sp.vx_enu_m_s, sp.vy_enu_m_s]) - self.vel[:2]
        self.vel_integral = np.clip(self.vel_integral + err * dt, -2.0, 2.0)
        d_err = (err - self.prev_vel_error) / dt
        self.prev_vel_error = err
        a_xy = p.vel_p * err + p.vel_i * self.vel_integral + p.vel_d * np.clip(d_err, -20, 20)
        vz_sp = _clip(p.z_p * (sp.altitude_m - self.pos[2]) if sp.vz_enu_m_s is None
                      else sp.vz_enu_m_s, -p.vz_max_m_s, p.vz_max_m_s)
        a_z = p.vz_p * (vz_sp - self.vel[2])
        # thrust vector with the tilt and thrust limits (vertical has priority)
        f_max = p.thrust_to_weight * p.mass_kg * G
        f_z = _clip(p.mass_kg * (G + a_z), 0.1 * p.mass_kg * G, f_max)
        f_xy = p.mass_kg * a_xy
        lim = min(f_z * math.tan(p.tilt_max_rad), math.sqrt(max(f_max**2 - f_z**2, 0.0)))
        n = float(np.hypot(*f_xy))
        if n > lim:
            f_xy = f_xy * (lim / n)
        f = np.array([f_xy[0], f_xy[1], f_z])
        # yaw setpoint moves at a bounded rate
        dyaw = (sp.yaw_enu_rad - self.yaw_sp + math.pi) % (2 * math.pi) - math.pi
        self.yaw_sp += _clip(dyaw, -p.yaw_rate_max_rad_s * dt, p.yaw_rate_max_rad_s * dt)
        # desired attitude: body z along f, heading yaw_sp
        zb = f / np.linalg.norm(f)
        xc = np.array([math.cos(self.yaw_sp), math.sin(self.yaw_sp), 0.0])
        yb = _cross(zb, xc)
        yb /= np.linalg.norm(yb)
        xb = _cross(yb, zb)
        r_des = np.stack([xb, yb, zb], axis=1)
        # geometric attitude control (Lee et al.) in the body frame
        r = self.R
        e_r = 0.5 * _vee(r_des.T @ r - r.T @ r_des)
        omega_b = r.T @ self.omega_world
        wn = np.array([p.att_wn, p.att_wn, p.yaw_wn])
        kr, kw = wn**2, 2 * p.att_zeta * wn
        tau_b = self.inertia * (-kr * e_r - kw * omega_b) + _cross(omega_b,
                                                                   self.inertia * omega_b)
        # collective thrust along the current body z, with motor lag
        want = float(np.dot(f, r[:, 2]))
        alpha = dt / (p.motor_tau_s + dt)
        if not self.motors_on:
            want, tau_b = 0.0, np.zeros(3)
            self.vel_integral[:] = 0.0
            self.yaw_sp = self.yaw
        self.thrust_n += alpha * (_clip(want, 0.0, f_max) - self.thrust_n)
        force = r[:, 2] * self.thrust_n - p.drag_n_per_m_s * self.vel
        pb.applyExternalForce(self.body, -1, force.tolist(), self.pos.tolist(), pb.WORLD_FRAME,
                              physicsClientId=cid)
        pb.applyExternalTorque(self.body, -1, (r @ tau_b).tolist(), pb.WORLD_FRAME,
                               physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)
        self.read()

    def contacts(self) -> list[int]:
        """Bodies the vehicle touches now."""
        pts = pb.getContactPoints(bodyA=self.body, physicsClientId=self.scene.cid)
        return sorted({c[2] for c in pts})

    @property
    def yaw_rate_rad_s(self) -> float:
        return float(self.omega_world[2])


# ---------------------------------------------------------------- the sensors


NEAR_M, FAR_M = 0.05, 80.0  # the camera's clipping planes
# mostly ambient light: lit faces must not wash out to white (no corners there)
LIGHT_DIRECTION = (0.4, 0.3, 1.0)
LIGHT_AMBIENT, LIGHT_DIFFUSE = 0.5, 0.35


class GroundPlane:
    """The textured ground as the camera sees it, drawn exactly and cheaply.

    TinyRenderer shades each ground pixel at about 0.2 us, half the image: 7 ms of a
    320x240 frame (benchmarks/render_cost.py). The ground is a plane tiled with one
    texture, so the image of it is one homography of that texture (``cv2.warpPerspective``,
    wrapping), lit as TinyRenderer lights it (ambient + diffuse, its normal straight up),
    and its depth per pixel is ``-eye_z / ray_z``. Unlike TinyRenderer it maps the texture
    perspective-correctly (TinyRenderer shears it along each triangle's diagonal), as
    OpenGL does, and it does not end 60 m beyond the world's bounds.
    """

    def __init__(self, scene: Scene, width: int, height: int, hfov_rad: float,
                 vfov_rad: float) -> None:
        self.w, self.h = width, height
        self.tan_h, self.tan_v = math.tan(hfov_rad / 2), math.tan(vfov_rad / 2)
        light = np.array(LIGHT_DIRECTION) / np.linalg.norm(LIGHT_DIRECTION)
        lit = np.floor(scene.ground_rgb * (LIGHT_AMBIENT + LIGHT_DIFFUSE * light[2]))
        self.texture = cv2.cvtColor(lit.astype(np.uint8), cv2.COLOR_RGB2GRAY)
        self.origin_m, self.texels_per_m = scene.ground_origin_m, \
            self.texture.shape[1] / GROUND_TILE_M
        self.u = np.arange(width, dtype=np.float32)[None, :]
        self.v = np.arange(height, dtype=np.float32)[:, None]

    def paint(self, gray: np.ndarray, depth_m: np.ndarray, eye: np.ndarray,
              rot: np.ndarray) -> np.ndarray:
        """``gray`` with the ground drawn where it is nearer than ``depth_m`` (the rest of
        the scene's depth along the optical axis, ``FAR_M`` where there is nothing)."""
        fwd, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
        # the ray through pixel (u, v) is a @ (u, v, 1), its forward component 1
        a = np.stack([-left * 2 * self.tan_h / self.w, -up * 2 * self.tan_v / self.h,
                      fwd + left * self.tan_h * (1 - 1 / self.w)
                      + up * self.tan_v * (1 - 1 / self.h)], axis=1)
        ex, ey, ez = eye
        # where the ray meets z = 0: x = (ex * dz - ez * dx) / dz; then in texels
        k, o = self.texels_per_m, self.origin_m
        hom = np.stack([(ex - o) * a[2] - ez * a[0], (ey - o) * a[2] - ez * a[1], a[2]]) * \
            np.array([[k], [-k], [1.0]])
        # row 0 of the texture is the tile's far edge in y (OBJ's v points up the image)
        hom[1] += (self.texture.shape[0] - 1) * hom[2]
        ground = cv2.warpPerspective(self.texture, hom, (self.w, self.h),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_WRAP)
        dz = np.float32(a[2, 0]) * self.u + np.float32(a[2, 1]) * self.v + np.float32(a[2, 2])
        with np.errstate(divide="ignore"):
            ground_m = np.float32(-ez) / dz  # negative or infinite: the ray misses the ground
        return np.where((ground_m >= NEAR_M) & (ground_m < depth_m), ground, gray)


class Camera:
    """A forward camera rigidly on the body: 90 deg horizontal FOV, grayscale."""

    def __init__(self, scene: Scene, width: int, height: int, hfov_rad: float,
                 pixel_noise: float, blur: bool, rng: np.random.Generator) -> None:
        self.scene, self.w, self.h, self.hfov = scene, width, height, hfov_rad
        vfov = 2 * math.atan(math.tan(hfov_rad / 2) * height / width)
        self.vfov = vfov
        self.proj = pb.computeProjectionMatrixFOV(math.degrees(vfov), width / height, NEAR_M,
                                                  FAR_M, physicsClientId=scene.cid)
        self.noise, self.blur, self.rng = pixel_noise, blur, rng
        self.ground = GroundPlane(scene, width, height, hfov_rad, vfov) \
            if scene.ground_drawn_by_camera else None

    def render(self, quad: Quadcopter) -> np.ndarray:
        r = quad.R
        eye = quad.pos + r[:, 0] * quad.p.camera_offset_m
        view = pb.computeViewMatrix(eye.tolist(), (eye + r[:, 0]).tolist(), r[:, 2].tolist(),
                                    physicsClientId=self.scene.cid)
        self.scene.cull_to_view(eye, r, self.hfov, self.vfov, FAR_M)
        _, _, rgba, depth_buffer, _ = pb.getCameraImage(
            self.w, self.h, view, self.proj, renderer=self.scene.renderer,
            flags=pb.ER_NO_SEGMENTATION_MASK, shadow=0, lightDirection=list(LIGHT_DIRECTION),
            lightAmbientCoeff=LIGHT_AMBIENT, lightDiffuseCoeff=LIGHT_DIFFUSE,
            lightSpecularCoeff=0.0, physicsClientId=self.scene.cid)
        rgba = np.asarray(rgba, np.uint8).reshape(self.h, self.w, 4)
        gray = cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
        if self.ground is not None:
            d = np.asarray(depth_buffer, np.float32).reshape(self.h, self.w)
            # the buffer holds OpenGL's depth, hyperbolic in the distance
            depth_m = np.float32(FAR_M * NEAR_M) / (np.float32(FAR_M)
                                                     - np.float32(FAR_M - NEAR_M) * d)
            gray = self.ground.paint(gray, depth_m, eye, r)
        if self.blur:
            gray = cv2.GaussianBlur(gray, (3, 3), 0.6)
        if self.noise > 0:
            noise = self.rng.normal(0.0, self.noise, gray.shape)
            gray = np.clip(gray + noise, 0, 255).astype(np.uint8)
        return gray


GLASS_PASSES = 4  # panes a beam may pass through
GLASS_STEP_M = 0.2  # past a pane's front face (thicker than any pane) before casting on


class Lidar:
    """A 360 deg planar lidar rigidly on the body (it tilts with the vehicle)."""

    def __init__(self, scene: Scene, beams: int, range_m: float, noise_m: float,
                 dropout: float, rng: np.random.Generator, start_offset_m: float) -> None:
        self.scene, self.beams, self.range_m = scene, beams, range_m
        self.angle_min = -math.pi
        self.increment = 2 * math.pi / beams
        ang = self.angle_min + self.increment * np.arange(beams)
        self.dirs_body = np.stack([np.cos(ang), np.sin(ang), np.zeros(beams)], axis=1)
        self.noise, self.dropout, self.rng = noise_m, dropout, rng
        self.start = start_offset_m  # rays start outside the vehicle's own collision sphere

    def _cast(self, frm: np.ndarray, to: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Ranges from the sensor (``frm`` is ``start`` out along ``dirs``); a beam that
        meets a lidar-transparent body (glass) goes on through it."""
        cid, glass = self.scene.cid, self.scene.lidar_transparent
        hits = pb.rayTestBatch(frm.tolist(), to.tolist(), physicsClientId=cid)
        ranges = np.array([self.start + h[2] * (self.range_m - self.start) if h[0] >= 0
                           else np.inf for h in hits])
        for _ in range(GLASS_PASSES):
            through = [k for k, h in enumerate(hits) if h[0] in glass]
            if not through:
                break
            idx = np.array(through)
            again = frm[idx] + dirs[idx] * (ranges[idx] - self.start + GLASS_STEP_M)[:, None]
            hits_again = pb.rayTestBatch(again.tolist(), to[idx].tolist(), physicsClientId=cid)
            hits = [(-1,)] * len(hits)
            for k, h in zip(idx, hits_again, strict=True):
                hits[k] = h
                start = ranges[k] + GLASS_STEP_M
                ranges[k] = start + h[2] * (self.range_m - start) if h[0] >= 0 else np.inf
        return ranges

    def scan(self, quad: Quadcopter) -> np.ndarray:
        origin = quad.pos + quad.R[:, 2] * quad.p.lidar_offset_z_m
        dirs = self.dirs_body @ quad.R.T
        frm = origin + dirs * self.start
        to = origin + dirs * self.range_m
        ranges = self._cast(frm, to, dirs)
        if self.noise > 0:
            ranges = ranges + self.rng.normal(0.0, self.noise, ranges.shape)
        if self.dropout > 0:
            ranges[self.rng.random(ranges.shape) < self.dropout] = 0.0
        return ranges.astype(np.float32)
