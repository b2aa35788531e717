"""The interactive 3-D view of a trace in the browser, on viser (the ``viz`` extra).

``view(trace)`` (or ``nudge view FILE``) starts a viser server and draws a trace
(:mod:`nudge.viz.trace`) in its scene; a browser at its address shows it, with sliders:

* a **chunk** trace: *denoising step* (which clean estimate: 1 = the first, K = the last)
  and *chunk step* (which of the H configurations the robot stands at); *before
  guidance* shows the estimate before the step's nudge; the final chunks unguided and
  guided, their TCP paths and swept spheres; every estimate's TCP path in a colour
  spectrum (:data:`SPECTRUM`: dark blue = first step, yellow = last), the paper's
  denoising figure in 3-D.
* an **episode** trace: *control step* (the robot and the obstacles at that step) and
  *plan step* (a configuration of the chunk planned at the replan in force), the planned
  chunk guided and unguided, and that replan's ESDF.
* both: *map distance*: the ESDF's voxels within that distance (m) of a surface.

The robot is drawn as its link meshes in :data:`MESH` grey (for the built-in ``panda``,
read from pybullet's package data, :mod:`nudge.viz.meshes`, placed at the link poses the
trace stores) and its collision spheres, coloured by clearance (:data:`CLEAR`,
:data:`NEAR` within ``d_safe``, :data:`HIT` penetrating), over its skeleton (link
origins joined, :data:`LINK`); checkboxes *meshes* and *spheres* show either. Without
pybullet, or for a trace without link poses, the GUI says why and draws spheres only.
Obstacles are :data:`WORLD` green, ESDF voxels :data:`MAP` blue-green. Everything is in the robot's base frame, z up.

:func:`export_html` writes the same scene (the sliders where they stand) as one
self-contained HTML file (viser's scene serializer and its bundled client).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from .browser import free_port
from .meshes import load_link_meshes
from .trace import RunTrace, load_trace

__all__ = ["view", "export_html", "Viewer", "require_viser", "CLEAR", "NEAR", "HIT", "WORLD", "LINK", "MESH",
           "SPECTRUM"]

CLEAR, NEAR, HIT = (40, 90, 220), (245, 150, 20), (220, 30, 30)  # robot spheres by clearance
UNGUIDED = (220, 60, 60)   # the unguided chunk's path and swept spheres
GUIDED = (40, 90, 220)     # the guided chunk's
WORLD = (40, 170, 70)      # obstacles
MAP = (20, 130, 170)       # ESDF voxels (lighter: farther from a surface)
LINK = (40, 40, 40)
MESH = (175, 175, 180)     # the robot's link meshes
#: The denoising spectrum (viridis anchors), first estimate to last.
SPECTRUM = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)], dtype=float)


def require_viser():
    """The ``viser`` module, or an ``ImportError`` naming the extra to install."""
    try:
        import viser
    except ImportError:
        raise ImportError("the viewer needs viser: pip install -e '.[viz]'") from None
    return viser


def spectrum(t: np.ndarray) -> np.ndarray:
    """Colours ``[..., 3]`` (0..255) of ``t`` in [0, 1] along :data:`SPECTRUM`."""
    x = np.clip(np.asarray(t, dtype=float), 0, 1) * (len(SPECTRUM) - 1)
    i = np.minimum(x.astype(int), len(SPECTRUM) - 2)
    f = (x - i)[..., None]
    return ((1 - f) * SPECTRUM[i] + f * SPECTRUM[i + 1]).astype(np.uint8)


def clearance_colors(clear: np.ndarray, d_safe: float) -> np.ndarray:
    """``[S, 3]`` uint8: :data:`HIT` below 0, :data:`NEAR` below ``d_safe``, else :data:`CLEAR`."""
    c = np.asarray(clear, dtype=float)
    out = np.empty((len(c), 3), dtype=np.uint8)
    out[:] = CLEAR
    out[c < d_safe] = NEAR
    out[c < 0] = HIT
    return out


def _path_segments(p: np.ndarray) -> np.ndarray:
    """Polyline ``[N, 3]`` -> segments ``[N - 1, 2, 3]``."""
    p = np.asarray(p, dtype=np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)


def _unit_sphere():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.uint32)


class Viewer:
    """A trace drawn in a viser server's scene, with its GUI (module doc).

    Attributes:
        server: the ``viser.ViserServer``.
        trace: the :class:`~nudge.viz.trace.RunTrace`.
        sliders: the GUI handles by name (sliders ``"denoising step"``, ``"chunk step"``,
            ``"control step"``, ``"plan step"``, ``"map distance"``; checkboxes ``"meshes"``,
            ``"spheres"``, ``"before guidance"``, ``"unguided chunk"``, ``"swept spheres"``,
            ``"denoising spectrum"``);
            setting a handle's ``value`` from Python (or :meth:`set`) redraws the scene as
            dragging it does.
        nodes: scene handles of what the controls move: ``"robot"`` (the robot's spheres),
            ``"meshes"`` (``{link: mesh handle}`` of the robot; empty without meshes),
            ``"ghost"`` (the unguided chunk's, or the planned chunk's, configuration), ``"map"``
            (the ESDF voxels shown).
        meshes: ``{link: (vertices, faces)}`` drawn at the trace's ``poses`` (empty: none),
            ``no_meshes``: why not (``""`` when drawn).
    """

    def __init__(self, trace: RunTrace, server) -> None:
        self.trace, self.server, self.sliders, self.nodes = trace, server, {}, {}
        self.meta, self.a = trace.meta, trace.arrays
        self.d_safe = float(self.meta.get("d_safe", 0.02))
        self.radii = self.a["radii"].astype(np.float32)
        self._vertices, self._faces = _unit_sphere()
        self._lock = threading.Lock()
        scene = server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, plane="xy")
        self._camera()
        self._gui_header()
        self._link_meshes()
        self._draw_primitives("/world", self.meta["world"].get("primitives", []))
        if trace.kind == "chunk":
            self._build_chunk()
        else:
            self._build_episode()

    # -- pieces -------------------------------------------------------------------------
    def _camera(self) -> None:
        key = "q_guided" if self.trace.kind == "chunk" else "q"
        pts = self.a[f"{key}__spheres"].reshape(-1, 3).astype(float)
        centre = pts.mean(0)
        prims = [p for p in self.meta["world"].get("primitives", []) if "center" in p]
        if prims:  # between the robot and its first obstacle, seen from beyond the obstacle
            centre = (centre + np.asarray(prims[0]["center"], dtype=float)) / 2
        cam = self.server.initial_camera
        cam.look_at = tuple(centre)
        cam.position = tuple(centre + np.array([0.25, -1.25, 0.4]))
        cam.up = (0.0, 0.0, 1.0)
        self.camera = (tuple(float(x) for x in cam.position), tuple(float(x) for x in cam.look_at))

    def _gui_header(self) -> None:
        title = self.meta.get("title") or self.trace.kind
        note = self.meta.get("note", "")
        self.server.gui.add_markdown(f"**{title}**" + (f"\n\n{note}" if note else ""))

    def _link_meshes(self) -> None:
        """Load the robot's meshes when the trace stores link poses; add the *meshes* and
        *spheres* checkboxes; say once in the GUI why there are no meshes."""
        key = "q_guided" if self.trace.kind == "chunk" else "q"
        self.pose_links = list(self.meta.get("pose_links", ()))
        if not self.pose_links or f"{key}__poses" not in self.a:
            self.meshes, self.no_meshes = {}, "this trace stores no link poses (written before they were)"
        else:
            self.meshes, self.no_meshes = load_link_meshes(self.meta["robot"])
        gui = self.server.gui
        if self.no_meshes:
            gui.add_markdown(f"robot drawn as spheres only: {self.no_meshes}")
        self.sliders["meshes"] = gui.add_checkbox("meshes", bool(self.meshes), disabled=not self.meshes)
        self.sliders["spheres"] = gui.add_checkbox("spheres", True)
        self.nodes["meshes"] = {}

    def _spheres(self, name: str, centers, colors, opacity: float | None = None, scale: float = 1.0):
        c = np.asarray(centers, dtype=np.float32).reshape(-1, 3)
        n = len(c)
        r = np.resize(self.radii, n) * scale
        return self.server.scene.add_batched_meshes_simple(
            name, self._vertices, self._faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
            batched_positions=c, batched_scales=r.astype(np.float32),
            batched_colors=np.broadcast_to(np.asarray(colors, dtype=np.uint8), (n, 3)).copy(),
            opacity=opacity, lod="off", cast_shadow=False, receive_shadow=False)

    def _robot(self, name: str, geom: dict, index, opacity: float | None = None):
        """Spheres, skeleton and link meshes (``{link: handle}``) of one configuration
        ``geom[...][index]``."""
        spheres = self._spheres(f"{name}/spheres", geom["spheres"][index],
                                clearance_colors(geom["clearance"][index], self.d_safe), opacity)
        links = self.server.scene.add_line_segments(f"{name}/links", self._link_points(geom["links"][index]), LINK,
                                                    thickness=0.025)
        meshes = {}
        if self.meshes:
            poses = np.asarray(geom["poses"][index], dtype=float)
            for link, pose in zip(self.pose_links, poses):
                v, f = self.meshes[link]
                meshes[link] = self.server.scene.add_mesh_simple(
                    f"{name}/meshes/{link}", v, f, color=MESH, opacity=opacity, cast_shadow=False,
                    receive_shadow=False, wxyz=pose[3:], position=pose[:3])
        return spheres, links, meshes

    def _link_points(self, pts) -> np.ndarray:
        pts = np.asarray(pts, dtype=np.float32)
        return pts[self.a["link_segments"]]

    def _set_robot(self, handles, geom: dict, index, visible: bool = True) -> None:
        """Move one robot's handles (:meth:`_robot`) to ``geom[...][index]``; show it where
        ``visible``, its spheres and meshes as their checkboxes say."""
        spheres, links, meshes = handles
        spheres.batched_positions = np.asarray(geom["spheres"][index], dtype=np.float32)
        spheres.batched_colors = clearance_colors(geom["clearance"][index], self.d_safe)
        spheres.visible = bool(visible and self.sliders["spheres"].value)
        links.points = self._link_points(geom["links"][index])
        links.visible = bool(visible)
        if meshes:
            poses = np.asarray(geom["poses"][index], dtype=float)
            for pose, handle in zip(poses, meshes.values()):
                handle.position, handle.wxyz = pose[:3], pose[3:]
                handle.visible = bool(visible and self.sliders["meshes"].value)

    def _draw_primitives(self, root: str, prims: list[dict]) -> list:
        import trimesh

        scene, out = self.server.scene, []
        for i, p in enumerate(prims):
            name, kind = f"{root}/{i}_{p['type']}", p["type"]
            if kind == "box":
                from viser import transforms as tf

                wxyz = tf.SO3.from_matrix(np.asarray(p.get("rotation", np.eye(3)), dtype=float)).wxyz
                out.append(scene.add_box(name, WORLD, tuple(2 * np.asarray(p["half_extents"])), wxyz=wxyz,
                                         position=tuple(p["center"])))
            elif kind == "sphere":
                out.append(scene.add_icosphere(name, float(p["radius"]), WORLD, position=tuple(p["center"]),
                                               opacity=0.85))
            elif kind in ("capsule", "cylinder"):
                if kind == "capsule":
                    a, b = np.asarray(p["a"], float), np.asarray(p["b"], float)
                    mesh = trimesh.creation.capsule(height=float(np.linalg.norm(b - a)), radius=float(p["radius"]))
                else:
                    axis, c = np.asarray(p["axis"], float), np.asarray(p["center"], float)
                    a, b = c - p["half_height"] * axis, c + p["half_height"] * axis
                    mesh = trimesh.creation.cylinder(radius=float(p["radius"]), height=2 * float(p["half_height"]))
                mesh.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], (b - a) / max(np.linalg.norm(b - a), 1e-9)))
                mesh.apply_translation((a + b) / 2)  # trimesh builds both centred on the origin, along z
                out.append(scene.add_mesh_simple(name, mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32),
                                                 color=WORLD, opacity=0.85))
            elif kind == "halfspace":
                n = np.asarray(p["normal"], float)
                R = trimesh.geometry.align_vectors([0, 0, 1], n)[:3, :3]
                from viser import transforms as tf

                out.append(scene.add_box(name, WORLD, (2.0, 2.0, 0.002), wxyz=tf.SO3.from_matrix(R).wxyz,
                                         position=tuple(n * float(p["offset"])), opacity=0.3))
        return out

    def _voxels(self, name: str, idx: np.ndarray, dist: np.ndarray, voxel_size: float, origin, max_d: float):
        keep = dist.astype(float) <= max_d
        centers = np.asarray(origin, dtype=np.float32) + (idx[keep].astype(np.float32) + 0.5) * voxel_size
        d = dist[keep].astype(float)
        t = np.clip(d / max(max_d, 1e-6), 0, 1)[:, None]
        colors = ((1 - t) * np.array(MAP) + t * np.array((190, 225, 235))).astype(np.uint8)
        if len(centers) == 0:
            centers, colors = np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint8)  # viser wants one point
        self.nodes["map"] = self.server.scene.add_point_cloud(name, centers, colors, point_size=float(voxel_size) * 0.9,
                                                              point_shape="square", visible=bool(keep.any()))
        return self.nodes["map"]

    # -- a chunk ------------------------------------------------------------------------
    def _build_chunk(self) -> None:
        gui, scene, a = self.server.gui, self.server.scene, self.a
        K, H = a["q_hat"].shape[:2]
        g_hat, g_tilde = self.trace.geometry("q_hat"), self.trace.geometry("q_tilde")
        g_plain, g_guided = self.trace.geometry("q_unguided"), self.trace.geometry("q_guided")
        c_plain = float(np.min(g_plain["clearance"].astype(float)))
        c_guided = float(np.min(g_guided["clearance"].astype(float)))
        gui.add_markdown(f"min sphere clearance: unguided **{1e3 * c_plain:.0f} mm**, "
                         f"guided **{1e3 * c_guided:.0f} mm** (d_safe {1e3 * self.d_safe:.0f} mm)")
        world = self.meta["world"]
        if "voxel_size" in world:
            self._map_slider(lambda d: self._voxels("/world/esdf", a["world_voxels"], a["world_voxel_distance"],
                                                   world["voxel_size"], world["origin"], d),
                             float(world["max_distance"]))
        k_slider = gui.add_slider("denoising step", min=1, max=K, step=1, initial_value=K)
        h_slider = gui.add_slider("chunk step", min=0, max=H - 1, step=1, initial_value=H - 1)
        before = gui.add_checkbox("before guidance", False)
        show_plain = gui.add_checkbox("unguided chunk", True)
        show_swept = gui.add_checkbox("swept spheres", False)
        show_spectrum = gui.add_checkbox("denoising spectrum", True)
        self.sliders.update({"denoising step": k_slider, "chunk step": h_slider, "before guidance": before,
                             "unguided chunk": show_plain, "swept spheres": show_swept,
                             "denoising spectrum": show_spectrum})
        # static pieces: final paths, swept spheres, the spectrum
        scene.add_line_segments("/chunk/guided/tcp", _path_segments(g_guided["tcp"]), GUIDED, thickness=0.008)
        plain = [scene.add_line_segments("/chunk/unguided/tcp", _path_segments(g_plain["tcp"]), UNGUIDED,
                                         thickness=0.008)]
        swept = [self._spheres("/chunk/guided/swept", g_guided["spheres"], GUIDED, opacity=0.08),
                 self._spheres("/chunk/unguided/swept", g_plain["spheres"], UNGUIDED, opacity=0.08)]
        segs = np.concatenate([_path_segments(g_tilde["tcp"][k]) for k in range(K)])
        cols = np.repeat(spectrum(np.arange(K) / max(K - 1, 1)), H - 1, axis=0)
        spec = scene.add_line_segments("/chunk/spectrum", segs, np.repeat(cols[:, None], 2, axis=1),
                                       thickness=0.004)
        ghost = self._robot("/chunk/unguided/robot", g_plain, H - 1, opacity=0.35)
        robot = self._robot("/chunk/robot", g_tilde, (K - 1, H - 1))
        self.nodes.update(robot=robot[0], ghost=ghost[0], meshes=robot[2])

        def redraw(_=None) -> None:
            with self._lock:
                k, h = int(k_slider.value) - 1, int(h_slider.value)
                self._set_robot(robot, g_hat if before.value else g_tilde, (k, h))
                self._set_robot(ghost, g_plain, h, visible=bool(show_plain.value))
                for hd in plain:
                    hd.visible = bool(show_plain.value)
                swept[0].visible = bool(show_swept.value)
                swept[1].visible = bool(show_swept.value and show_plain.value)
                spec.visible = bool(show_spectrum.value)

        for handle in (k_slider, h_slider, before, show_plain, show_swept, show_spectrum, self.sliders["meshes"],
                       self.sliders["spheres"]):
            handle.on_update(redraw)
        redraw()

    # -- an episode ---------------------------------------------------------------------
    def _build_episode(self) -> None:
        gui, scene, a = self.server.gui, self.server.scene, self.a
        T = a["q"].shape[0]
        R, H = a["plans"].shape[:2]
        steps = a["replan_steps"].astype(int)
        g_q, g_plan, g_plain = (self.trace.geometry(n) for n in ("q", "plans", "plans_unguided"))
        esdf = self.meta.get("esdf", {})
        offsets = a["esdf_offsets"].astype(int)
        t_slider = gui.add_slider("control step", min=0, max=T - 1, step=1, initial_value=0)
        h_slider = gui.add_slider("plan step", min=0, max=H - 1, step=1, initial_value=H - 1)
        d_max = float(esdf.get("max_distance", 0.0))
        d_slider = gui.add_slider("map distance", min=0.0, max=max(d_max, 0.01), step=0.005,
                                  initial_value=min(0.02, d_max) if d_max else 0.0)
        show_plain = gui.add_checkbox("unguided chunk", True)
        status = gui.add_markdown("")
        self.sliders.update({"control step": t_slider, "plan step": h_slider, "map distance": d_slider,
                             "unguided chunk": show_plain})
        robot = self._robot("/episode/robot", g_q, 0)
        ghost = self._robot("/episode/plan/robot", g_plan, (0, H - 1), opacity=0.35)
        self.nodes.update(robot=robot[0], ghost=ghost[0], meshes=robot[2])
        handles: dict[str, object] = {}

        def replan_at(t: int) -> int:
            return max(int(np.searchsorted(steps, t, side="right")) - 1, 0)

        def redraw(_=None) -> None:
            with self._lock:
                t, h = int(t_slider.value), int(h_slider.value)
                r = replan_at(t)
                self._set_robot(robot, g_q, t)
                self._set_robot(ghost, g_plan, (r, h))
                obs = a["obstacles"][t]
                obs = obs[obs[:, 3] > 0]
                handles["obstacles"] = self._spheres_of("/episode/obstacles", obs)
                handles["plan"] = scene.add_line_segments("/episode/plan/tcp", _path_segments(g_plan["tcp"][r]),
                                                          GUIDED, thickness=0.008)
                handles["plan_swept"] = self._spheres("/episode/plan/swept", g_plan["spheres"][r], GUIDED,
                                                      opacity=0.12)
                handles["plain"] = scene.add_line_segments("/episode/plain/tcp", _path_segments(g_plain["tcp"][r]),
                                                           UNGUIDED, thickness=0.008, visible=bool(show_plain.value))
                if esdf:
                    lo, hi = offsets[r], offsets[r + 1]
                    handles["esdf"] = self._voxels("/episode/esdf", a["esdf_voxels"][lo:hi], a["esdf_distance"][lo:hi],
                                                   esdf["voxel_size"], esdf["origin"], float(d_slider.value))
                clear = float(np.min(g_q["clearance"][t].astype(float)))
                status.content = (f"control step {t} of {T - 1}; replan {r} (planned at step {steps[r]}); "
                                  f"min sphere clearance to the obstacles {1e3 * clear:.0f} mm")

        for handle in (t_slider, h_slider, d_slider, show_plain, self.sliders["meshes"], self.sliders["spheres"]):
            handle.on_update(redraw)
        redraw()

    def _spheres_of(self, name: str, spheres: np.ndarray):
        """Obstacle spheres ``[M, 4]`` (centre, radius) as one batched mesh."""
        if len(spheres) == 0:
            spheres = np.array([[0.0, 0.0, -10.0, 1e-3]])
        return self.server.scene.add_batched_meshes_simple(
            name, self._vertices, self._faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(spheres), 1)),
            batched_positions=spheres[:, :3].astype(np.float32), batched_scales=spheres[:, 3].astype(np.float32),
            batched_colors=np.tile(np.asarray(WORLD, dtype=np.uint8), (len(spheres), 1)), opacity=0.85, lod="off")

    def _map_slider(self, draw, d_max: float) -> None:
        slider = self.server.gui.add_slider("map distance", min=0.0, max=max(d_max, 0.01), step=0.005,
                                            initial_value=min(0.02, d_max))
        self.sliders["map distance"] = slider
        slider.on_update(lambda _: draw(float(slider.value)))
        draw(float(slider.value))

    def set(self, name: str, value) -> None:
        """Move GUI control ``name`` (a slider or a checkbox) to ``value``, as dragging it does; a
        ``ValueError`` naming the controls of this trace for another name or a value out of range."""
        handle = self.sliders.get(name)
        if handle is None:
            raise ValueError(f"no control {name!r} in a {self.trace.kind} trace; controls: {', '.join(self.sliders)}")
        if isinstance(handle.value, bool):
            handle.value = bool(value)
            return
        lo, hi = handle.min, handle.max
        if not lo <= float(value) <= hi:
            raise ValueError(f"{name} must be in {lo:g}..{hi:g} for this trace, got {value:g}")
        handle.value = type(handle.value)(value)

    def set_all(self, values: dict) -> None:
        for name, value in values.items():
            self.set(name, value)

    # -- output -------------------------------------------------------------------------
    def export_html(self, path: str | Path) -> Path:
        """The scene as it stands now, as one self-contained HTML file (no server needed)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.server.get_scene_serializer().as_html(), encoding="utf-8")
        return path

    @property
    def url(self) -> str:
        """The page's address, the camera's start in its query (viser reads it from there)."""
        (px, py, pz), (lx, ly, lz) = self.camera
        return (f"http://{self.server.get_host()}:{self.server.get_port()}/?initialCameraPosition={px:.3f},{py:.3f},"
                f"{pz:.3f}&initialCameraLookAt={lx:.3f},{ly:.3f},{lz:.3f}&initialCameraUp=0,0,1")

    def close(self) -> None:
        self.server.stop()


def _as_trace(trace: RunTrace | str | Path) -> RunTrace:
    return trace if isinstance(trace, RunTrace) else load_trace(trace)


def view(trace: RunTrace | str | Path, *, host: str = "127.0.0.1", port: int = 8080, block: bool = True,
         open_browser: bool = False, sliders: dict | None = None) -> Viewer:
    """Serve ``trace`` (a :class:`~nudge.viz.trace.RunTrace` or a trace file) at
    ``http://host:port`` (module doc), the ``sliders`` (name -> value) set first. With
    ``block`` it serves until interrupted (Ctrl-C); otherwise it returns the
    :class:`Viewer` at once (``viewer.close()`` stops it)."""
    trace = _as_trace(trace)
    viser = require_viser()
    server = viser.ViserServer(host=host, port=port, verbose=False)
    viewer = Viewer(trace, server)
    try:
        viewer.set_all(sliders or {})
    except ValueError:
        server.stop()
        raise
    if open_browser:
        import webbrowser

        webbrowser.open(viewer.url)
    if block:
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            viewer.close()
    return viewer


def export_html(trace: RunTrace | str | Path, path: str | Path, sliders: dict | None = None) -> Path:
    """Write ``trace``'s scene as one self-contained HTML file at ``path`` (viser's static
    viewer: the scene as drawn, without the sliders' server), the ``sliders`` (name ->
    value, :meth:`Viewer.set`) set first."""
    trace = _as_trace(trace)
    viser = require_viser()
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        viewer = Viewer(trace, server)
        viewer.set_all(sliders or {})
        return viewer.export_html(path)
    finally:
        server.stop()
