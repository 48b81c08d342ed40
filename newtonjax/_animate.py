"""Moving pictures of a trajectory: the bodies' shapes in 3D over a ground patch and the
terrain, written as a GIF or MP4, and a one-page gait summary (joint angles, vertical
contact forces, torso height and pitch, controller phases).

Drawing is plain matplotlib (`mpl_toolkits.mplot3d`): each body's shape becomes a small
triangle mesh once (trimesh primitives, or its mesh file), and each frame only moves the
vertices of one reused `Poly3DCollection` by the body poses. The view is orthographic,
so faces turned away from the camera are dropped before matplotlib's depth sort.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import matplotlib
import matplotlib.colors
import numpy as np
import trimesh
from matplotlib import animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from PIL import Image

from ._mass import shape_trimesh
from ._model import Model
from ._math import quat_to_matrix
from ._output import atomic_path, check_writable
from ._spec import JOINT_DOF, ShapeSpec

# Bodies without a shape are drawn as small balls of this radius (m).
MARKER_RADIUS = 0.03
# Light (towards the light, world axes) and how much of a colour is ambient.
LIGHT = np.array([-0.35, -0.55, 1.0]) / np.linalg.norm([-0.35, -0.55, 1.0])
AMBIENT = 0.45
TERRAIN_COLOR = np.array([0.72, 0.66, 0.56])
GROUND_COLORS = np.array([[0.78, 0.80, 0.82, 1.0], [0.90, 0.91, 0.92, 1.0]])
SIDE_COLORS = {"left": "#1f77b4", "right": "#d62728"}
OTHER_COLORS = ("#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#e377c2", "#7f7f7f")
VIDEO_SUFFIXES = (".gif", ".mp4")


# --- trajectory access ---

def _field(traj, name: str, required: bool = True):
    """`traj.name` of a `Trajectory`, or `traj[name]` of a dict / loaded npz, as numpy."""
    value = traj.get(name) if isinstance(traj, Mapping) else getattr(traj, name, None)
    if value is None:
        if required:
            raise ValueError(f"the trajectory has no '{name}' (a Trajectory, or a dict / npz "
                             "from save_trajectory with at least t, pos and quat)")
        return None
    return np.asarray(value)


def _poses(model: Model, traj):
    t = _field(traj, "t").astype(float).reshape(-1)
    pos = _field(traj, "pos").astype(float)
    quat = _field(traj, "quat").astype(float)
    n = model.n_bodies
    if pos.shape != (len(t), n, 3) or quat.shape != (len(t), n, 4):
        raise ValueError(f"trajectory arrays do not match model '{model.name}' ({n} bodies, "
                         f"{len(t)} times): pos {pos.shape}, quat {quat.shape}")
    return t, pos, quat


def frame_indices(t, fps: float = 25, speed: float = 1.0, seconds: float | None = None):
    """Which samples of a trajectory become video frames.

    **Arguments:**
    - `t`: the trajectory's times (T,), increasing.
    - `fps`: video frames per second.
    - `speed`: simulated seconds per video second.
    - `seconds`: show only the first `seconds` of simulated time (default: all).

    **Returns:** `(indices, times)`: for frame k at simulated time `t[0] + k speed / fps`
    (up to the end), the index of the nearest sample and that frame time.
    """
    t = np.asarray(t, float).reshape(-1)
    if fps <= 0 or speed <= 0:
        raise ValueError(f"fps and speed must be positive, not fps={fps}, speed={speed}")
    if len(t) == 0:
        raise ValueError("the trajectory is empty")
    end = t[-1] if seconds is None else min(t[-1], t[0] + float(seconds))
    step = speed / fps
    n = math.floor((end - t[0]) / step + 1e-9) + 1
    times = t[0] + step * np.arange(n)
    if len(t) == 1:
        return np.zeros(n, int), times
    i = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    nearer_left = np.abs(times - t[i - 1]) <= np.abs(t[i] - times)
    return np.where(nearer_left, i - 1, i), times


# --- geometry ---

def _quat_matrices(q):
    """(..., 3, 3) rotations of (..., 4) wxyz quaternions (normalised here), as numpy."""
    q = np.asarray(q, float)
    return np.asarray(quat_to_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True)))


def _box_quads(lo, hi, cell: float | None = None) -> np.ndarray:
    """Outward-facing quads (F, 4, 3) of the axis-aligned box [lo, hi]; faces split into
    cells of at most `cell` (so that the depth sort sees small pieces)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    quads = []
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3
        na = 1 if cell is None else max(1, math.ceil((hi[a] - lo[a]) / cell))
        nb = 1 if cell is None else max(1, math.ceil((hi[b] - lo[b]) / cell))
        ea, eb = np.linspace(lo[a], hi[a], na + 1), np.linspace(lo[b], hi[b], nb + 1)
        for side, level in ((-1, lo[axis]), (1, hi[axis])):
            for i in range(na):
                for j in range(nb):
                    corners = [(ea[i], eb[j]), (ea[i + 1], eb[j]), (ea[i + 1], eb[j + 1]), (ea[i], eb[j + 1])]
                    if side < 0:  # counter-clockwise seen from outside
                        corners = corners[::-1]
                    quad = np.empty((4, 3))
                    quad[:, axis] = level
                    quad[:, a] = [c[0] for c in corners]
                    quad[:, b] = [c[1] for c in corners]
                    quads.append(quad)
    return np.array(quads)


def _triangles_as_quads(mesh: trimesh.Trimesh) -> np.ndarray:
    tri = np.asarray(mesh.triangles, float)
    return np.concatenate([tri, tri[:, 2:3]], axis=1)


def shape_quads(shape: ShapeSpec | None) -> np.ndarray:
    """A shape's surface as (F, 4, 3) polygons in body coordinates, coarse enough to
    draw quickly (triangles repeat their last vertex).

    **Arguments:**
    - `shape`: a `ShapeSpec`, or None for a body without one (a small ball).

    **Returns:** the polygons, counter-clockwise seen from outside.
    """
    if shape is None:
        return _triangles_as_quads(trimesh.creation.icosphere(subdivisions=1, radius=MARKER_RADIUS))
    if shape.kind == "box":
        half = 0.5 * np.asarray(shape.size, float)
        return _box_quads(-half, half)
    if shape.kind == "sphere":
        return _triangles_as_quads(trimesh.creation.icosphere(subdivisions=2, radius=shape.radius))
    if shape.kind == "capsule":
        return _triangles_as_quads(trimesh.creation.capsule(height=shape.length, radius=shape.radius, count=[12, 10]))
    if shape.kind == "cylinder":
        return _triangles_as_quads(trimesh.creation.cylinder(radius=shape.radius, height=shape.length, sections=16))
    return _triangles_as_quads(shape_trimesh(shape))  # a mesh file, offset to the COM


def _normals(quads):
    n = np.cross(quads[..., 2, :] - quads[..., 0, :], quads[..., 3, :] - quads[..., 1, :])
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def _shade(base_rgb, normals):
    """Lambert shading of (F, 3) colours by (F, 3) world normals, as RGBA."""
    light = AMBIENT + (1 - AMBIENT) * np.clip(normals @ LIGHT, 0.0, 1.0)
    rgb = np.clip(base_rgb * light[:, None], 0.0, 1.0)
    return np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1)


def _side(name: str) -> tuple[str, str]:
    """`("left" | "right" | "", rest)`: the side a body or joint name starts with
    ("left..."/"l_...", "right..."/"r_...") and the name without it."""
    lower = name.lower()
    for side in SIDE_COLORS:
        for prefix in (side, side[0] + "_"):
            if lower.startswith(prefix):
                return side, name[len(prefix):].lstrip("_")
    return "", name


def _body_color(name: str, k: int) -> str:
    side = _side(name)[0]
    return SIDE_COLORS[side] if side else OTHER_COLORS[k % len(OTHER_COLORS)]


def _nice_tile(length: float) -> float:
    target = length / 8
    return min((0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0), key=lambda c: abs(math.log(c / target)))


def _plane_basis(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(u) < 1e-6:
        u = np.array([0.0, 1.0, 0.0]) - n[1] * n
    u /= np.linalg.norm(u)
    return n, u, np.cross(n, u)


def _plane_tiles(normal, offset, center, half, tile):
    """Checker tiles (quads, colour parity) of a plane over the view square around `center`."""
    n, u, v = _plane_basis(normal)
    origin = n * offset
    c = np.asarray(center, float) - origin
    cu, cv = c @ u, c @ v
    eu = np.arange(math.floor((cu - half) / tile), math.ceil((cu + half) / tile) + 1) * tile
    ev = np.arange(math.floor((cv - half) / tile), math.ceil((cv + half) / tile) + 1) * tile
    iu = np.round(eu[:-1] / tile).astype(int)
    iv = np.round(ev[:-1] / tile).astype(int)
    eu, ev = np.clip(eu, cu - half, cu + half), np.clip(ev, cv - half, cv + half)
    a0, b0 = np.meshgrid(eu[:-1], ev[:-1], indexing="ij")
    a1, b1 = np.meshgrid(eu[1:], ev[1:], indexing="ij")
    corners = np.stack([np.stack([a0, b0], -1), np.stack([a1, b0], -1), np.stack([a1, b1], -1),
                        np.stack([a0, b1], -1)], -2).reshape(-1, 4, 2)
    parity = (iu[:, None] + iv[None, :]).reshape(-1) % 2
    quads = origin + corners[..., :1] * u + corners[..., 1:] * v
    return quads, parity


# --- the animation ---

class _FrameWriter(animation.PillowWriter):
    """PillowWriter that keeps each frame as a palette image: a third of the memory of
    RGB, and the conversion GIF needs anyway, done as frames come with the fast octree
    quantizer (Pillow's default median cut takes most of a frame's time)."""

    def grab_frame(self, **savefig_kwargs):
        super().grab_frame(**savefig_kwargs)
        frame = self._frames[-1]
        if frame.mode == "RGB":
            self._frames[-1] = frame.quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)


class _Scene:
    """The figure, its artists and the per-frame geometry of one animation."""

    def __init__(self, model: Model, pos, quat, frames, *, follow, extent, view, size, dpi, title, window=1):
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.pos, self.quat = pos, quat
        quads = [shape_quads(s) for s in model.shapes]
        self.local = np.concatenate(quads)
        self.owner = np.concatenate([np.full(len(q), i) for i, q in enumerate(quads)])
        self.local_normals = _normals(self.local)
        colors = [matplotlib.colors.to_rgb(_body_color(n, k)) for k, n in enumerate(model.body_names)]
        self.base = np.array(colors)[self.owner]
        for b, shape in enumerate(model.shapes):
            if shape is not None and shape.kind == "sphere":  # octants, so that spin shows
                faces = self.owner == b
                c = self.local[faces, :3].mean(axis=1)
                self.base[faces] *= np.where(np.prod(c, axis=1) > 0, 1.0, 0.72)[:, None]
        radius = np.array([np.linalg.norm(q.reshape(-1, 3), axis=1).max() for q in quads])

        # View: a cube of side `extent` around the figure (follow) or around everything.
        mass = np.asarray(model.mass, float)
        weights = mass / mass.sum() if mass.sum() > 0 else np.full(len(mass), 1 / len(mass))
        com = np.einsum("b,tbi->ti", weights, pos[frames])
        terrain = model.terrain
        self.planes = [(np.asarray(terrain.plane_normal[i], float), float(terrain.plane_offset[i]))
                       for i in range(terrain.n_planes)]
        self.reference_floor = not self.planes
        if self.reference_floor:  # no ground: a faint grid under the lowest point reached
            floor = float((pos[frames, :, 2] - radius).min())
            self.planes = [(np.array([0.0, 0.0, 1.0]), floor)]
        self.boxes = [(np.asarray(terrain.box_center[i], float) - np.asarray(terrain.box_half[i], float),
                       np.asarray(terrain.box_center[i], float) + np.asarray(terrain.box_half[i], float))
                      for i in range(terrain.n_boxes)]

        if follow:
            spread = np.max(np.linalg.norm(pos[frames] - com[:, None], axis=-1) + radius)
            self.extent = float(extent) if extent else float(np.clip(2 * spread + 0.6, 2.5, 8.0))
            centers = com.copy()
            # Height: midway between the ground under the figure and its top, or lower
            # than the top by 0.4 extent when the figure is higher; smoothed over
            # `window` frames (about a simulated second) so that bounces show.
            low = (pos[frames, :, 2] - radius).min(axis=1)
            top = (pos[frames, :, 2] + radius).max(axis=1)
            ground = low.copy()
            for normal, offset in self.planes:
                if normal[2] > 0.2:  # height of the plane under the COM
                    ground = np.minimum(ground, (offset - com[:, :2] @ normal[:2]) / normal[2])
            centers[:, 2] = _smooth(np.maximum(0.5 * (ground + top), top - 0.4 * self.extent), window)
        else:
            lo = (pos[frames] - radius[:, None]).min(axis=(0, 1))
            hi = (pos[frames] + radius[:, None]).max(axis=(0, 1))
            self.extent = float(extent) if extent else float(max(2.0, (hi - lo).max() + 0.5))
            centers = np.broadcast_to(0.5 * (lo + hi), com.shape)
        self.centers = centers
        self.tile = _nice_tile(self.extent)

        elev, azim = view
        e, a = math.radians(elev), math.radians(azim)
        self.eye = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])

        self.fig = Figure(figsize=size, dpi=dpi)
        FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0.0, 0.0, 1.0, 0.93 if title else 1.0), projection="3d")
        ax.set_proj_type("ortho")
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect((1, 1, 1), zoom=1.6)
        ax.set_axis_off()
        ax.computed_zorder = False
        self.ax = ax
        empty = np.zeros((0, 4, 3))
        alpha = 0.45 if self.reference_floor else 1.0
        self.ground = Poly3DCollection(empty, linewidths=0, zorder=1, alpha=alpha)
        self.solids = Poly3DCollection(empty, linewidths=0.4, zorder=2)
        ax.add_collection3d(self.ground)
        ax.add_collection3d(self.solids)
        if title:
            self.fig.suptitle(title, fontsize=10, y=0.985)
        self.clock = self.fig.text(0.02, 0.02, "", fontsize=9, family="monospace", va="bottom")
        self.note = self.fig.text(0.02, 0.98 - (0.06 if title else 0.0), "", fontsize=8,
                                  family="monospace", va="top")

    def draw(self, k: int, i: int, t: float, note: str | None):
        center = self.centers[k]
        half = 0.5 * self.extent
        ax = self.ax
        ax.set_xlim(center[0] - half, center[0] + half)
        ax.set_ylim(center[1] - half, center[1] + half)
        ax.set_zlim(center[2] - half, center[2] + half)

        tiles, parity = [], []
        for normal, offset in self.planes:
            q, p = _plane_tiles(normal, offset, center, half, self.tile)
            tiles.append(q)
            parity.append(p)
        if tiles:
            self.ground.set_verts(np.concatenate(tiles))
            self.ground.set_facecolor(GROUND_COLORS[np.concatenate(parity)])

        rot = _quat_matrices(self.quat[i])
        r = rot[self.owner]
        verts = np.einsum("fij,fkj->fki", r, self.local) + self.pos[i][self.owner][:, None]
        normals = np.einsum("fij,fj->fi", r, self.local_normals)
        colors = self.base
        pieces = [(verts, normals, colors)]
        lo, hi = center - half, center + half
        for blo, bhi in self.boxes:
            clo, chi = np.maximum(blo, lo), np.minimum(bhi, hi)
            if np.all(chi - clo > 1e-9):
                q = _box_quads(clo, chi, cell=self.tile)
                pieces.append((q, _normals(q), np.broadcast_to(TERRAIN_COLOR, (len(q), 3))))
        verts = np.concatenate([p[0] for p in pieces])
        normals = np.concatenate([p[1] for p in pieces])
        colors = np.concatenate([p[2] for p in pieces])
        front = normals @ self.eye > -1e-9
        shaded = _shade(colors[front], normals[front])
        self.solids.set_verts(verts[front])
        self.solids.set_facecolor(shaded)
        self.solids.set_edgecolor(shaded)
        self.clock.set_text(f"t = {t:6.2f} s")
        self.note.set_text(note or "")


def _smooth(x, width: int):
    """Centred moving average over `width` samples (edges padded with the end values)."""
    width = max(1, int(width))
    if width == 1 or len(x) < 2:
        return np.asarray(x, float)
    pad = width // 2
    padded = np.concatenate([np.full(pad, x[0]), x, np.full(width - 1 - pad, x[-1])])
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def _video_writer(path, fps):
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"cannot write '{path}': give a .gif or .mp4 file")
    if suffix == ".gif":
        return _FrameWriter(fps=fps)
    if not animation.writers.is_available("ffmpeg"):
        raise RuntimeError(f"cannot write '{path}': .mp4 needs ffmpeg, which was not found "
                           "on PATH; install ffmpeg or write a .gif instead")
    return animation.FFMpegWriter(fps=fps, bitrate=1800)


def animate(model: Model, traj, path, *, fps: float = 25, follow: bool = True, speed: float = 1.0,
            seconds: float | None = None, size=(6, 4.5), dpi: int = 80, title: str | None = None,
            overlay: Callable[[int, float], str] | None = None,
            progress: Callable[[int, int], None] | None = None, force: bool = False,
            view=(20.0, -60.0), extent: float | None = None):
    """Draw a trajectory as a moving 3D picture of the bodies' shapes and write it as a
    GIF or MP4, atomically.

    Each body is its shape (box, sphere, capsule, cylinder, mesh; a small ball if it has
    none), flat-shaded, in a colour of its own (bodies named `left...` blue, `right...`
    red). Planes are drawn as a light checker patch around the view, terrain boxes
    (tables, stair steps) as solid boxes cut to the view; without a plane a faint grid
    lies under the lowest point the bodies reach. A clock shows the simulated time.

    **Arguments:**
    - `model`: the simulated `Model` (its shapes and terrain are drawn).
    - `traj`: a `Trajectory`, or a dict of arrays / the npz loaded from `save_trajectory`
        (needs `t`, `pos`, `quat`).
    - `path`: the `.gif` (matplotlib's PillowWriter) or `.mp4` file (FFMpegWriter; needs
        ffmpeg, otherwise a `RuntimeError` suggests a .gif).
    - `fps`: frames per video second.
    - `follow`: the view (a cube of `extent` metres) follows the figure's centre of mass
        (height smoothed over about a simulated second); False: a fixed view that holds
        the whole motion.
    - `speed`: simulated seconds per video second (0.25: four times slower).
    - `seconds`: show only the first `seconds` of simulated time (default: all).
    - `size`, `dpi`: figure size (inches) and resolution.
    - `title`: text above the picture (default none).
    - `overlay`: `overlay(frame_index, t) -> str`, extra text per frame (e.g. a controller's
        state; `frame_index` indexes the trajectory's samples, `t` the simulated time).
    - `progress`: `progress(i, n)` called after frame i of n is drawn.
    - `force`: overwrite an existing file (otherwise `OutputExistsError`).
    - `view`: `(elevation, azimuth)` of the camera in degrees (orthographic).
    - `extent`: side of the view cube in metres (default: following, from the figure's
        size, 2.5 to 8; fixed, what holds the whole motion, at least 2).

    **Returns:** the path written. Frames are the samples nearest to
    `t[0] + k speed / fps` (`frame_indices`).
    """
    import pathlib

    path = pathlib.Path(path)
    writer = _video_writer(path, fps)
    check_writable(path, force)
    t, pos, quat = _poses(model, traj)
    frames, times = frame_indices(t, fps, speed, seconds)
    scene = _Scene(model, pos, quat, frames, follow=follow, extent=extent, view=view,
                   size=size, dpi=dpi, title=title, window=round(fps / speed))
    n = len(frames)
    try:
        with atomic_path(path, force) as tmp, writer.saving(scene.fig, str(tmp), dpi):
            for k, (i, ti) in enumerate(zip(frames, times)):
                note = overlay(int(i), float(t[i])) if overlay is not None else None
                scene.draw(k, int(i), float(ti), note)
                writer.grab_frame()
                if progress is not None:
                    progress(k, n)
    finally:
        scene.fig.clear()
    return path


# --- the gait summary ---

def _min_span(ax, values, span: float):
    """Keep an axis from magnifying rounding noise: show at least `span` around the data."""
    lo, hi = float(np.min(values)), float(np.max(values))
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * span, mid + 0.5 * span)


def _phase_edges(t, length: int, name: str):
    if length == len(t) - 1:
        return t
    if length == len(t):
        dt = t[-1] - t[-2] if len(t) > 1 else 0.0
        return np.concatenate([t, [t[-1] + dt]])
    raise ValueError(f"phases['{name}'] has {length} values; give one per trajectory sample "
                     f"({len(t)}) or one per step ({len(t) - 1})")


def _runs(values):
    """(start, stop, value) of each run of equal values."""
    change = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(values)]])
    return [(int(a), int(b), int(values[a])) for a, b in zip(starts, stops)]


def plot_gait_summary(model: Model, traj, path, *, phases: Mapping | None = None,
                      phase_names: Mapping | None = None, torso: str = "torso", force: bool = False):
    """One page on a gait: joint angles, vertical contact forces per body, torso height
    and pitch, and the controller's phases, over time; written as a PNG, atomically.

    **Arguments:**
    - `model`, `traj`: what was simulated and its record (a `Trajectory`, or a dict / the
        npz from `save_trajectory`; needs `t`, `pos`, `quat`, and `joint_q` and
        `contact_force` for those panels).
    - `path`: the image file (e.g. `summary.png`).
    - `phases`: `{machine: int array}`, each machine's state per trajectory sample (T
        values) or per step (T - 1, value i holding from t[i] to t[i+1]); drawn as
        coloured bands, one row per machine. None: no phase panel.
    - `phase_names`: `{machine: [name of state 0, name of state 1, ...]}`; states without
        a name are shown by number. A name has the same colour in every machine.
    - `torso`: the body whose height and pitch are shown (the first body if the default
        "torso" does not exist). Pitch is the lean of the body's z axis in the world x-z
        plane: the rotation about world y, positive leaning towards +x.
    - `force`: overwrite an existing file (otherwise `OutputExistsError`).

    **Returns:** the path written. Rotational joint coordinates are in degrees (spherical:
    rotation-vector components; universal: its two angles), prismatic ones in metres on
    the right axis. Contact forces are the z components acting on each body (a body-body
    contact counts on both bodies, opposite); impacts are impulses and do not show.
    """
    import pathlib

    path = pathlib.Path(path)
    check_writable(path, force)
    t, pos, quat = _poses(model, traj)
    if torso in model.body_names:
        ib = model.body_names.index(torso)
    elif torso == "torso":
        ib = 0
    else:
        model.body_index(torso)  # raises, listing the bodies
    joint_q = _field(traj, "joint_q", required=False)
    contact_force = _field(traj, "contact_force", required=False)
    phases = dict(phases or {})
    phase_names = dict(phase_names or {})

    rows, heights = ["joints", "contact", "height", "pitch"], [3, 2.4, 1.8, 1.8]
    if model.n_dof == 0:  # nothing to show in the joint panel
        rows, heights = rows[1:], heights[1:]
    if phases:
        rows, heights = rows + ["phases"], heights + [0.5 + 0.45 * len(phases)]
    fig = Figure(figsize=(11, sum(heights) * 1.05 + 0.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), 1, sharex=True, gridspec_kw={"height_ratios": heights})
    ax = dict(zip(rows, axes))
    legend = {"fontsize": 7, "loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0}

    # Joint coordinates.
    a = ax.get("joints")
    linear, palette = None, {}
    if a is None:
        pass
    elif joint_q is not None and joint_q.shape[:2] == (len(t), model.n_joints):
        for j, (name, kind) in enumerate(zip(model.joint_names, model.joint_kinds)):
            dof = JOINT_DOF[kind]
            for d in range(dof):
                label = name if dof == 1 else f"{name}[{'xyz'[d] if kind == 'spherical' else d}]"
                # Left and right joints of the same name share a colour; right is dashed.
                side, rest = _side(name)
                key = (rest, d)
                color = palette.setdefault(key, f"C{len(palette) % 10}")
                style = {"lw": 1, "color": color, "ls": "--" if side == "right" else "-"}
                if kind == "prismatic":
                    linear = linear if linear is not None else a.twinx()
                    linear.plot(t, joint_q[:, j, d], label=f"{label} (m)", **style)
                else:
                    a.plot(t, np.degrees(joint_q[:, j, d]), label=label, **style)
        if linear is not None:
            linear.set_ylabel("displacement (m)")
    if a is not None and (a.lines or linear is not None):
        handles, labels = a.get_legend_handles_labels()
        if linear is not None:
            h2, l2 = linear.get_legend_handles_labels()
            handles, labels = handles + h2, labels + l2
        a.legend(handles, labels, ncol=1 if len(labels) <= 14 else 2, **legend)
    elif a is not None:
        a.text(0.5, 0.5, "no joint_q in the trajectory", transform=a.transAxes, ha="center",
               va="center", color="0.5")
    if a is not None:
        a.set(ylabel="angle (deg)", title="joint coordinates")

    # Vertical contact forces per body.
    a = ax["contact"]
    k = model.n_contacts
    if contact_force is not None and k and contact_force.shape[:2] == (len(t), k):
        fz = contact_force[..., 2]
        on, other = model.contact_bodies
        per_body = np.zeros((len(t), model.n_bodies + 1))
        np.add.at(per_body.T, np.asarray(on), fz.T)
        np.add.at(per_body.T, np.asarray(other), -fz.T)
        for b, name in enumerate(model.body_names):
            if np.any(per_body[:, b] != 0):
                a.plot(t, per_body[:, b], lw=1, label=name)
        world = np.asarray(other) == model.n_bodies
        a.plot(t, fz[:, world].sum(axis=1), lw=1.2, color="k", ls="--", label="total from terrain")
        weight = float(np.sum(np.asarray(model.mass)) * -float(np.asarray(model.gravity)[2]))
        if weight > 0:
            a.axhline(weight, color="0.5", lw=0.8, ls=":", label="weight")
        a.legend(**legend)
    else:
        a.text(0.5, 0.5, "no contacts", transform=a.transAxes, ha="center", va="center", color="0.5")
    a.set(ylabel="f_z (N)", title="vertical contact forces on each body (impacts are impulses, not shown)")

    # Torso height and pitch.
    name = model.body_names[ib]
    ax["height"].plot(t, pos[:, ib, 2], lw=1.2, color="C0")
    ax["height"].set(ylabel="z (m)", title=f"{name} height (centre of mass)")
    rot = _quat_matrices(quat[:, ib])
    pitch = np.unwrap(np.arctan2(rot[:, 0, 2], rot[:, 2, 2]))
    ax["pitch"].plot(t, np.degrees(pitch), lw=1.2, color="C1")
    ax["pitch"].axhline(0.0, color="0.6", lw=0.6)
    ax["pitch"].set(ylabel="pitch (deg)", title=f"{name} pitch (rotation about world y, + leaning towards +x)")
    _min_span(ax["height"], pos[:, ib, 2], 0.01)
    _min_span(ax["pitch"], np.degrees(pitch), 1.0)

    # Phases as coloured bands.
    if phases:
        a = ax["phases"]
        colors: dict[str, str] = {}
        handles = []
        span = t[-1] - t[0] if t[-1] > t[0] else 1.0
        machines = list(phases)
        for row, machine in enumerate(machines):
            values = np.asarray(phases[machine])
            if values.ndim != 1 or len(values) == 0:
                raise ValueError(f"phases['{machine}'] must be a non-empty 1-D int array, not shape {values.shape}")
            values = values.astype(int)
            edges = _phase_edges(t, len(values), machine)
            names = list(phase_names.get(machine, ()))
            y = len(machines) - 1 - row
            for start, stop, value in _runs(values):
                label = names[value] if 0 <= value < len(names) else str(value)
                if label not in colors:
                    colors[label] = f"C{len(colors) % 10}"
                    handles.append(Patch(color=colors[label], label=label))
                x0, x1 = edges[start], edges[stop]
                a.broken_barh([(x0, x1 - x0)], (y - 0.4, 0.8), facecolors=colors[label], edgecolor="white", lw=0.5)
                if (x1 - x0) > 0.06 * span:
                    a.text(0.5 * (x0 + x1), y, label, ha="center", va="center", fontsize=7, clip_on=True)
        a.set_yticks(range(len(machines)), machines[::-1])
        a.set_ylim(-0.6, len(machines) - 0.4)
        a.legend(handles=handles, ncol=1 if len(handles) <= 12 else 2, **legend)
        a.set(title="phases")
    axes[-1].set_xlabel("t (s)")
    axes[-1].set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1e-3)
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(f"{model.name}: gait summary")
    try:
        with atomic_path(path, force) as tmp:
            fig.savefig(tmp, dpi=100, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        fig.clear()
    return path
