"""quadjax.report.render: kinematic playback of the MJCF vehicle, frames, GIF/MP4, the no-OpenGL path, eval --video.

These tests render for real (MUJOCO_GL=egl: Mesa's EGL works on a CPU-only machine); only the
no-OpenGL path is simulated, by making the GL context creation raise.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco for rendering

from pathlib import Path  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from quadjax.cli import render as render_cli  # noqa: E402
from quadjax.report import render  # noqa: E402
from quadjax.sim.dynamics import quat_to_rotation, rotor_positions  # noqa: E402
from quadjax.sim.params import make_params  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "policies" / "paper_hover.npz"
SMALL = dict(width=96, height=72, fps=5.0)


def _quat_z(angle: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], axis=-1)


def _flight(seconds: float = 2.0, dt: float = 0.01) -> dict[str, np.ndarray]:
    """A synthetic one-vehicle record: flying north at 0.5 m/s while yawing at 3 rad/s; goal on a circle."""
    t = np.arange(int(round(seconds / dt)) + 1) * dt
    position = np.stack([0.5 * t, 0 * t, -0.2 + 0 * t], axis=-1)
    goal = np.stack([np.sin(t), 1 - np.cos(t), 0 * t], axis=-1)
    return {"time": t, "position": position, "quaternion": _quat_z(3.0 * t), "goal": goal,
            "active": np.ones_like(t)}


def _orange(frames: np.ndarray) -> int:
    r, g, b = (frames[..., i].astype(int) for i in range(3))
    return int(((r > 190) & (g > 90) & (g < 190) & (b < 80)).sum())


def test_playback_puts_the_mjcf_vehicle_at_the_recorded_pose():
    """qpos = [p, q] places the body and rotor 1 where quadjax's own kinematics say (NED, scalar first)."""
    params = make_params("paper")
    model = render._model(np.zeros((1, 3)), failed_rotor=1)
    data = mujoco.MjData(model)
    p = np.array([0.3, -0.7, -1.1])
    q = np.array([0.9, 0.2, -0.3, 0.25])
    q /= np.linalg.norm(q)
    data.qpos[:3], data.qpos[3:7] = p, q
    mujoco.mj_forward(model, data)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "quadrotor")
    np.testing.assert_allclose(data.xpos[body], p, atol=1e-12)
    np.testing.assert_allclose(data.xquat[body], q, atol=1e-12)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "rotor1")
    r1 = np.append(np.asarray(rotor_positions(params))[0, :2], -float(params.motor_height))
    want = p + np.asarray(quat_to_rotation(jnp.asarray(q, jnp.float32))) @ r1
    np.testing.assert_allclose(data.site_xpos[site], want, atol=1e-6)
    # The failed rotor's disk is dark, the others keep their colours.
    rgba = {i: model.geom_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"rotor{i}")] for i in (1, 2)}
    np.testing.assert_allclose(rgba[1], render.FAILED_ROTOR_RGBA, atol=1e-6)
    assert rgba[2][1] > 0.5


def test_frames_show_the_motion_and_the_goal_path(tmp_path):
    flight = _flight()
    frames = render.render_frames(flight, render.VideoConfig(**SMALL, label="test"), failed_rotor=1)
    assert frames.shape == (11, 72, 96, 3) and frames.dtype == np.uint8  # 0, 0.2, ..., 2.0 s
    assert frames.std() > 10  # a picture, not a blank buffer
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0  # the vehicle moved
    assert _orange(frames[0]) > 20  # the goal path is drawn ...
    bare = render.render_frames(flight, render.VideoConfig(**SMALL, goal_path=False, trail_s=0.0))
    assert _orange(bare) == 0  # ... and is the only orange thing
    part = render.render_frames(flight, render.VideoConfig(**SMALL, start=1.0, end=1.4))
    assert len(part) == 3

    gif = render.write_video(frames, tmp_path / "clip.gif", fps=5.0)
    with Image.open(gif) as im:
        assert im.n_frames == 11 and im.size == (96, 72)
        assert im.info["duration"] == 200
        im.seek(10)
        last = np.asarray(im.convert("RGB")).astype(int)
    assert np.abs(last - frames[-1]).mean() < 12  # palette error only


def test_a_rollout_is_rendered_to_its_end(tmp_path):
    """A `Rollout` (arrays (T+1, N, ...)): vehicle `index`; frames stop where its episode ended."""
    from quadjax.rollout.engine import Rollout

    a, b = _flight(0.6), _flight(0.6)
    b["position"] = b["position"] + np.array([0.0, 1.0, 0.0])
    b["active"] = (np.arange(61) <= 25).astype(float)  # vehicle 1 crashed at row 25; its rows freeze
    both = {k: np.stack([a[k], b[k]], axis=1) for k in ("position", "quaternion", "goal", "active")}
    zeros = np.zeros((61, 2, 3))
    run = Rollout(time=a["time"].astype(np.float32), velocity=zeros, body_rates=zeros, pwm=np.zeros((61, 2, 4)),
                  rotor_speed=np.zeros((61, 2, 4)), wind=zeros, reward=np.zeros((61, 2)), crashed=np.zeros((61, 2)),
                  failed_rotor=np.array([1, 3]), **both)
    assert len(render.render_frames(run, render.VideoConfig(**SMALL), index=0)) == 4  # 0, 0.2, 0.4, 0.6 s
    one = render.render_frames(run, render.VideoConfig(**SMALL), index=1)
    assert len(one) == 2  # 0, 0.2 s: the episode ended at 0.25 s
    alone = render.render_frames({k: v[:, 1] for k, v in both.items()} | {"time": a["time"]},
                                 render.VideoConfig(**SMALL), failed_rotor=3)
    np.testing.assert_array_equal(one, alone)  # the run's failed rotor (3) is taken from the Rollout
    path = render.render_rollout(run, tmp_path / "run.gif", render.VideoConfig(**SMALL), index=0)
    assert path.stat().st_size > 1000


def test_mp4(tmp_path, monkeypatch):
    frames = render.render_frames(_flight(0.4), render.VideoConfig(**SMALL))
    path = render.write_video(frames, tmp_path / "clip.mp4", fps=5.0)
    assert path.read_bytes()[4:8] == b"ftyp"
    monkeypatch.setattr(render, "_ffmpeg", lambda: None)
    with pytest.raises(render.RenderUnavailable, match="imageio-ffmpeg"):
        render.write_video(frames, tmp_path / "again.mp4")
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        render.write_video(frames, tmp_path / "clip.avi")


def _no_egl(monkeypatch):
    """Simulate a machine without OpenGL: EGL context creation fails as it does without libEGL."""
    import mujoco.egl

    class Broken:
        def __init__(self, *args, **kwargs):
            raise RuntimeError("eglInitialize() failed (simulated)")

    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setattr(mujoco.egl, "GLContext", Broken)


def test_without_opengl_a_clear_error(monkeypatch):
    _no_egl(monkeypatch)
    with pytest.raises(render.RenderUnavailable, match=r"MUJOCO_GL=egl.*eglInitialize.*apt-get install libegl1"):
        render.render_frames(_flight(0.4), render.VideoConfig(**SMALL))
    monkeypatch.setenv("MUJOCO_GL", "vulkan")
    with pytest.raises(render.RenderUnavailable, match="not an OpenGL backend"):
        render.render_frames(_flight(0.4), render.VideoConfig(**SMALL))


def test_bad_requests():
    with pytest.raises(ValueError, match="video size"):
        render.VideoConfig(width=4000)
    with pytest.raises(ValueError, match="camera"):
        render.VideoConfig(camera="top")
    with pytest.raises(ValueError, match="after start"):
        render.VideoConfig(start=3.0, end=2.0)
    with pytest.raises(ValueError, match="after the recorded flight"):
        render.render_frames(_flight(1.0), render.VideoConfig(**SMALL, start=5.0))
    no_quat = {k: v for k, v in _flight(0.4).items() if k != "quaternion"}
    with pytest.raises(ValueError, match="quaternion"):
        render.render_frames(no_quat, render.VideoConfig(**SMALL))


def test_cli_names_a_bad_rotor_or_duration(tmp_path, capsys):
    out = str(tmp_path / "v.gif")
    assert render_cli.main(["--policy", "baseline", "--failed-rotor", "5", "--out", out]) == 2
    assert "--failed-rotor must be 1..4" in capsys.readouterr().err
    assert render_cli.main(["--policy", "baseline", "--duration", "-1", "--out", out]) == 2
    assert "--duration must be > 0" in capsys.readouterr().err


EVAL_TINY = ["--policy", str(POLICY), "--seeds", "1", "--duration", "0.6", "--no-sweep", "--maneuvers", "saddle",
             "--wind", "0", "--no-baseline", "--video"]


def test_eval_video(tmp_path, monkeypatch, capsys):
    """`python -m quadjax.eval --video` writes the video beside the report; without OpenGL it says so,
    writes no video and the rest of the evaluation runs (exit 0)."""
    from quadjax.cli.eval import main

    assert main(EVAL_TINY + ["--out", str(tmp_path / "ok")]) == 0
    gif = tmp_path / "ok" / "saddle_policy.gif"
    assert "video: " + str(gif) in capsys.readouterr().out
    with Image.open(gif) as im:
        assert im.n_frames == 7 and im.size == (320, 240)

    _no_egl(monkeypatch)
    assert main(EVAL_TINY + ["--out", str(tmp_path / "nogl")]) == 0
    captured = capsys.readouterr()
    assert "warning: no video:" in captured.err and "OpenGL" in captured.err
    assert "note: the flights end at 0.6 s, before the metric window opens at 5 s" in captured.err
    assert (tmp_path / "nogl" / "report.md").is_file() and (tmp_path / "nogl" / "summary.json").is_file()
    assert not list((tmp_path / "nogl").glob("*.gif"))

    assert main(EVAL_TINY + ["--out", str(tmp_path / "bad"), "--video-case", "hover"]) == 2
    assert "--video-case 'hover' is not one of --maneuvers" in capsys.readouterr().err
