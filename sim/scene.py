"""The scene: one world's ground and obstacles as pybullet bodies, headless.

Collision bodies one per obstacle; the visuals merged into one mesh per texture and
square of ground (``sim/meshes.py``), and those out of the camera's view hidden before
each frame (:meth:`Scene.cull_to_view`).
"""

from __future__ import annotations

import logging
import math
import pkgutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from sim.meshes import (
    GROUND_TILE_M,
    LIMB_BARK_ASPECT,
    box_mesh,
    chunk_of,
    cylinder_mesh,
    quiet_stdout,
    texture_image,
    write_obj,
)
from sim.worlds import World

log = logging.getLogger(__name__)
G = 9.81
# near-infrared (905 nm) reflectivity of each surface, for a time-of-flight lidar's reach:
# bark and brick about a third, grass and soil a little less, painted stripes more
REFLECTIVITY = {"bark": 0.35, "brick": 0.35, "ground": 0.3, "stripes": 0.6, "plain": 0.5,
                "cloth": 0.4, "drone": 0.1}
DRONE_HEIGHT_M = 0.2  # a crossing drone's body and props, as a flat cylinder
DEFAULT_REFLECTIVITY = 0.3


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
        self.reflectivity: dict[int, float] = {}  # at the lidar's 905 nm, per body
        self.lidar_transparent: set[int] = set()  # bodies the lidar's beams pass through
        # (body, bounding-sphere centre, radius): what cull_to_view may hide
        self._cullable: list[tuple[int, np.ndarray, float]] = []
        self._build_ground(rng)
        self._build_obstacles(rng)
        # movers: bodies of their own, moved every physics step (textures from their own
        # generator: a world without movers is drawn as it always was)
        self.mover_ids: dict[int, int] = {}  # body -> index in world.movers
        self.peer_ids: dict[int, int] = {}  # a fleet's other vehicles (add_peers)
        self._build_movers(np.random.default_rng(world.seed + 11))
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
            self._texture_rgb[kind] = texture_image(kind, rng)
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
        obj = write_obj(Path(self._tex_dir.name) / "ground.obj", verts, idx, uvs,
                         [[0, 0, 1]] * len(verts))
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj, physicsClientId=cid)
        self.ground_id = pb.createMultiBody(0, col, vis, physicsClientId=cid)
        self.reflectivity[self.ground_id] = REFLECTIVITY["ground"]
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
            self.reflectivity[body] = REFLECTIVITY.get(c.texture, DEFAULT_REFLECTIVITY)
            v, i, uv, n = cylinder_mesh(c.radius_m, c.height_m)
            add((chunk_of(c.x_m, c.y_m), c.texture),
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
            self.reflectivity[body] = REFLECTIVITY.get(limb.texture, DEFAULT_REFLECTIVITY)
            rot = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
            # the bark once around the limb and twice as long along it, blotches the
            # trunks' size: with the trunks' cells (2 m, four copies around) a 0.16 m
            # limb's texture was stretched 16:1 into streaks along it, no corner a tracker
            # could follow along its length
            v, i, uv, n = cylinder_mesh(limb.radius_m, limb.length_m, segments=8, caps=True,
                                         cell_m=LIMB_BARK_ASPECT * 2 * math.pi * limb.radius_m,
                                         copies_around=1)
            add((chunk_of(limb.x_m, limb.y_m), limb.texture),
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
            self.reflectivity[body] = REFLECTIVITY.get(b.texture, DEFAULT_REFLECTIVITY)
            if b.lidar_transparent:
                self.lidar_transparent.add(body)
            add((chunk_of(b.x_m, b.y_m), b.texture), *box_mesh(b))
        # in insertion order: each texture is still made (drawing on rng) at its first use
        for (chunk, texture), (v, i, uv, n) in meshes.items():
            name = f"obstacles_{texture}_{chunk[0]}_{chunk[1]}.obj"
            obj = write_obj(Path(self._tex_dir.name) / name, v, i, uv, n)
            vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj, physicsClientId=cid)
            body = pb.createMultiBody(0, -1, vis, [0, 0, 0], physicsClientId=cid)
            self._finish_visual(body, texture, [0.45, 0.35, 0.25, 1], rng)
            pts = np.asarray(v)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            self._cullable.append((body, (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2))

    def _build_movers(self, rng: np.random.Generator) -> None:
        cid = self.cid
        for k, m in enumerate(self.world.movers):
            height = m.height_m if m.kind == "walker" else DRONE_HEIGHT_M
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=m.radius_m, height=height,
                                          physicsClientId=cid)
            v, i, uv, n = cylinder_mesh(m.radius_m, height, caps=True,
                                        cell_m=height if m.kind == "walker" else None)
            obj = write_obj(Path(self._tex_dir.name) / f"mover_{k}.obj", v, i, uv, n)
            vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj, physicsClientId=cid)
            body = pb.createMultiBody(0, col, vis, list(m.position(0.0)), physicsClientId=cid)
            texture = "cloth" if m.kind == "walker" else "drone"
            self._finish_visual(body, texture, [0.3, 0.3, 0.4, 1], rng)
            self.mover_ids[body] = k
            self.reflectivity[body] = REFLECTIVITY[texture]

    def add_peers(self, count: int, radius_m: float) -> None:
        """Bodies for the other vehicles of a fleet, each a flat disc of the vehicle's
        collision radius: the sensors see them, a touch is a collision; moved to where
        those vehicles are by :meth:`move_peers`."""
        cid, rng = self.cid, np.random.default_rng(self.world.seed + 13)
        v, i, uv, n = cylinder_mesh(radius_m, DRONE_HEIGHT_M, caps=True)
        obj = write_obj(Path(self._tex_dir.name) / "peer.obj", v, i, uv, n)
        for k in range(count):
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius_m,
                                          height=DRONE_HEIGHT_M, physicsClientId=cid)
            vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj, physicsClientId=cid)
            body = pb.createMultiBody(0, col, vis, [0.0, 0.0, -100.0], physicsClientId=cid)
            self._finish_visual(body, "drone", [0.3, 0.3, 0.4, 1], rng)
            self.peer_ids[body] = k
            self.reflectivity[body] = REFLECTIVITY["drone"]

    def move_peers(self, positions: list[tuple[float, float, float]]) -> None:
        """Each peer where its vehicle is (``positions`` in peer order)."""
        for body, k in self.peer_ids.items():
            pb.resetBasePositionAndOrientation(body, positions[k], (0, 0, 0, 1),
                                               physicsClientId=self.cid)

    def move_movers(self, t_s: float) -> None:
        """Every mover where it is at ``t_s``."""
        for body, k in self.mover_ids.items():
            pb.resetBasePositionAndOrientation(body, self.world.movers[k].position(t_s),
                                               (0, 0, 0, 1), physicsClientId=self.cid)

    def close(self) -> None:
        try:
            with quiet_stdout():
                pb.disconnect(self.cid)
        except pb.error:
            pass
        self._tex_dir.cleanup()

