"""Animations (GIF) and the gait summary (PNG): frames, atomic writes, shapes drawn."""

import dataclasses

import numpy as np
import pytest
import trimesh
from PIL import Image

import newtonjax
from newtonjax._animate import animate, frame_indices, plot_gait_summary, shape_quads
from newtonjax._io import load_model_spec, loads_model_spec
from newtonjax._output import OutputExistsError
from newtonjax._spec import ShapeSpec
from newtonjax.models import example_path

DT = 1e-3


@pytest.fixture(scope="module")
def ball():
    """The bouncing ball falling for 0.2 s (it drops 0.2 m; terrain: a floor)."""
    model = newtonjax.load_model("bouncing_ball")
    _, traj = newtonjax.rollout(model, newtonjax.init_state(model), 200, DT)
    return model, traj


@pytest.fixture(scope="module")
def tree():
    """The floating 9-body tree for 0.2 s: spherical, universal and revolute joints."""
    model = newtonjax.load_model("tree9")
    _, traj = newtonjax.rollout(model, newtonjax.init_state(model), 200, DT)
    return model, traj


def _frames(path):
    with Image.open(path) as im:
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB"), dtype=int))
        return frames


def _changed(a, b):
    """Pixels that differ clearly between two frames."""
    return int(np.count_nonzero(np.abs(a - b).sum(-1) > 30))


def test_frame_indices():
    t = np.arange(201) * DT
    idx, times = frame_indices(t, fps=25, speed=0.25)  # a frame every 0.01 s simulated
    assert len(idx) == 21
    np.testing.assert_allclose(times, np.arange(21) * 0.01)
    np.testing.assert_array_equal(idx, np.arange(21) * 10)
    assert len(frame_indices(t, fps=25)[0]) == 6  # 0, 0.04, ..., 0.2
    assert len(frame_indices(t, fps=25, speed=0.25, seconds=0.1)[0]) == 11
    with pytest.raises(ValueError, match="positive"):
        frame_indices(t, fps=0)


def test_gif_frames_progress_and_motion(ball, tmp_path):
    model, traj = ball
    calls, notes = [], []
    path = animate(model, traj, tmp_path / "ball.gif", speed=0.25, follow=False, title="ball",
                   progress=lambda i, n: calls.append((i, n)),
                   overlay=lambda i, t: notes.append((i, t)) or f"sample {i}")
    assert path == tmp_path / "ball.gif" and path.stat().st_size > 5_000
    frames = _frames(path)
    assert len(frames) == 21
    assert frames[0].shape == (360, 480, 3)  # size (6, 4.5) at 80 dpi
    assert calls == [(i, 21) for i in range(21)]
    assert [i for i, _ in notes] == list(range(0, 201, 10))
    assert [p.name for p in tmp_path.iterdir()] == ["ball.gif"]  # no temporary file left

    # The same picture held still: only the clock changes between first and last frame.
    pos = np.repeat(np.asarray(traj.pos)[:1], len(traj.t), 0)
    quat = np.repeat(np.asarray(traj.quat)[:1], len(traj.t), 0)
    still = {"t": np.asarray(traj.t), "pos": pos, "quat": quat}
    still_frames = _frames(animate(model, still, tmp_path / "still.gif", speed=0.25, follow=False))
    clock_only = _changed(still_frames[0], still_frames[-1])
    moved = _changed(frames[0], frames[-1])
    assert clock_only > 0
    assert moved > clock_only + 300


def test_refuses_to_overwrite(ball, tmp_path):
    model, traj = ball
    path = tmp_path / "out.gif"
    path.write_bytes(b"keep")
    with pytest.raises(OutputExistsError):
        animate(model, traj, path, fps=10)
    assert path.read_bytes() == b"keep"
    animate(model, traj, path, fps=10, force=True)
    assert len(_frames(path)) == 3  # 0, 0.1, 0.2 s
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.gif"]

    def fail(i, t):
        if i > 0:
            raise KeyError("overlay broke")
        return ""

    with pytest.raises(KeyError, match="overlay broke"):  # a failed render leaves nothing
        animate(model, traj, tmp_path / "failed.gif", fps=10, overlay=fail)
    with pytest.raises(KeyError, match="overlay broke"):
        animate(model, traj, path, fps=10, overlay=fail, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.gif"]
    assert len(_frames(path)) == 3


def test_trajectory_from_npz_and_follow(tree, tmp_path):
    model, traj = tree
    newtonjax.save_trajectory(tmp_path / "tree.npz", model, traj)
    with np.load(tmp_path / "tree.npz") as data:
        path = animate(model, data, tmp_path / "tree.gif", fps=25, follow=True, seconds=0.1)
    frames = _frames(path)
    assert len(frames) == 3  # 0, 0.04, 0.08 s
    # Following the figure, the reference grid under it slides: the picture changes.
    assert _changed(frames[0], frames[-1]) > 100
    with pytest.raises(ValueError, match="pos"):
        animate(model, {"t": np.zeros(2)}, tmp_path / "bad.gif")
    with pytest.raises(ValueError, match="bodies"):
        animate(newtonjax.load_model("bouncing_ball"), {"t": np.asarray(traj.t), "pos": np.asarray(traj.pos),
                                                        "quat": np.asarray(traj.quat)}, tmp_path / "bad.gif")


def test_video_formats(ball, tmp_path):
    model, traj = ball
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        animate(model, traj, tmp_path / "ball.avi")
    from matplotlib import animation

    if animation.writers.is_available("ffmpeg"):
        path = animate(model, traj, tmp_path / "ball.mp4", fps=10)
        assert path.stat().st_size > 1_000
    else:
        with pytest.raises(RuntimeError, match=r"ffmpeg.*\.gif"):
            animate(model, traj, tmp_path / "ball.mp4")
        assert not any(tmp_path.iterdir())


def test_terrain_boxes_and_tilted_plane(tmp_path):
    """Table, stairs and an incline drawn from still poses (no simulation needed)."""
    for name in ("table_push", "stairs", "incline"):
        model = newtonjax.load_model(name)
        t = np.arange(11) * 0.05
        pos = np.repeat(np.asarray(model.init_pos)[None], len(t), 0)
        pos[:, :, 0] += t[:, None]  # slide along +x
        quat = np.repeat(np.asarray(model.init_quat)[None], len(t), 0)
        path = animate(model, {"t": t, "pos": pos, "quat": quat}, tmp_path / f"{name}.gif", fps=20)
        frames = _frames(path)
        assert len(frames) == 11
        assert _changed(frames[0], frames[-1]) > 100


@pytest.mark.parametrize("shape", [
    ShapeSpec("box", size=(0.2, 0.3, 0.5)),
    ShapeSpec("sphere", radius=0.1),
    ShapeSpec("capsule", radius=0.05, length=0.3),
    ShapeSpec("cylinder", radius=0.05, length=0.3),
    None,
])
def test_shape_quads_closed_and_outward(shape):
    quads = shape_quads(shape)
    assert quads.shape[1:] == (4, 3) and 6 <= len(quads) <= 400
    centroid = quads.mean(axis=1)
    normal = np.cross(quads[:, 2] - quads[:, 0], quads[:, 3] - quads[:, 1])
    assert np.all(np.sum(centroid * normal, axis=1) > 0)  # convex, centred: all face out
    np.testing.assert_allclose(normal.sum(axis=0), 0.0, atol=1e-9)  # closed surface


def test_mesh_shape_is_drawn(tmp_path):
    box = trimesh.creation.box(extents=(0.2, 0.3, 0.4))
    box.apply_translation((1.0, 2.0, 3.0))  # the loader moves the mesh's COM to the body's
    box.export(tmp_path / "box.stl")
    text = ('name = "m"\n[[bodies]]\nname = "b"\nposition = [0, 0, 1]\n'
            'shape = { kind = "mesh", file = "box.stl" }\ndensity = 500.0\n')
    spec = loads_model_spec(text, source=str(tmp_path / "m.toml"))
    quads = shape_quads(spec.bodies[0].shape)
    assert len(quads) == 12
    np.testing.assert_allclose(quads.reshape(-1, 3).min(0), [-0.1, -0.15, -0.2], atol=1e-6)
    model = newtonjax.build_model(spec)
    t = np.array([0.0, 0.04])
    path = animate(model, {"t": t, "pos": np.asarray(model.init_pos)[None].repeat(2, 0),
                           "quat": np.asarray(model.init_quat)[None].repeat(2, 0)}, tmp_path / "m.gif")
    assert len(_frames(path)) == 2


def test_gait_summary(tree, tmp_path):
    model, traj = tree
    n = len(traj.t)
    phases = {"left": (np.arange(n) // 70) % 2, "right": 1 - (np.arange(n - 1) // 70) % 2}
    names = {"left": ["stance", "swing"], "right": ["stance", "swing"]}
    path = plot_gait_summary(model, traj, tmp_path / "summary.png", phases=phases, phase_names=names)
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > 800 and im.size[1] > 800
    assert path.stat().st_size > 20_000
    with pytest.raises(OutputExistsError):
        plot_gait_summary(model, traj, path)
    plot_gait_summary(model, traj, path, force=True)  # no phases: four panels
    with pytest.raises(ValueError, match="phases"):
        plot_gait_summary(model, traj, tmp_path / "bad.png", phases={"left": np.zeros(5, int)})
    with pytest.raises(ValueError, match="no body"):
        plot_gait_summary(model, traj, tmp_path / "bad.png", torso="pelvis")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.png"]


def test_gait_summary_contacts(ball, tmp_path):
    """Vertical contact forces per body, from a model with contact; torso falls back."""
    model, traj = ball
    spec = load_model_spec(example_path("bouncing_ball"))
    assert spec.bodies[0].name == "ball"
    data = {k: getattr(traj, k) for k in ("t", "pos", "quat", "joint_q", "contact_force")}
    path = plot_gait_summary(model, data, tmp_path / "summary.png")
    assert path.stat().st_size > 10_000
    # A model whose body is called "torso" uses it.
    renamed = dataclasses.replace(spec, bodies=(dataclasses.replace(spec.bodies[0], name="torso"),))
    plot_gait_summary(newtonjax.build_model(renamed), data, tmp_path / "torso.png")
