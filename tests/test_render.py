"""Rendering: rgb_array frames, the reference drawn, real-time render_fps, the human mode."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

import quadsmc_gym  # noqa: F401  (registers the envs)
from quadsmc_gym import render as qrender

ENV_ID = "QuadSMC-v0"


def _hover_steps(env, n):
    a = env.unwrapped.physical_to_action(np.array([0.0, 0.0, env.unwrapped.plant_params.hover_thrust,
                                                   0.0, 0.0, 0.0]))
    for _ in range(n):
        env.step(a)


def test_rgb_frames_have_a_stable_shape_and_dtype():
    env = gym.make(ENV_ID, render_mode="rgb_array", duration=1.0)
    env.reset(seed=0)
    shapes = set()
    first = env.render()
    for k in range(60):
        _hover_steps(env, 1)
        f = env.render()
        shapes.add((f.shape, f.dtype))
        if k == 59:
            assert not np.array_equal(f, first)  # the traces moved on
    env.reset(seed=1)
    shapes.add((env.render().shape, env.render().dtype))
    assert shapes == {((qrender.FRAME_SIZE[1], qrender.FRAME_SIZE[0], 3), np.dtype(np.uint8))}
    env.close()


def test_diverging_run_rescales_without_changing_the_frame():
    env = gym.make(ENV_ID, render_mode="rgb_array", duration=3.0)
    env.reset(seed=0)
    f0 = env.render()
    u = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # no thrust: free fall
    a = env.unwrapped.physical_to_action(u).clip(-1, 1)
    for _ in range(200):
        _, _, term, trunc, _ = env.step(a)
        f = env.render()
        assert f.shape == f0.shape and f.dtype == np.uint8
        if term or trunc:
            break
    assert env.unwrapped._renderer.n_backgrounds > 1  # the limits grew
    env.close()


def _map(env, key):
    return env.unwrapped._renderer._maps[key]


def test_fixed_point_reference_is_a_marker():
    env = gym.make(ENV_ID, scenario="paper-abrupt", render_mode="rgb_array")
    env.reset(seed=0)
    f = env.render()
    assert env.unwrapped._renderer.fixed_point
    x, y = _map(env, "xy")(np.array([0.25]), np.array([0.25]))[0]  # paper reference (x, y)
    patch = f[int(y) - 2 : int(y) + 3, int(x) - 2 : int(x) + 3].astype(int)
    assert patch.sum(axis=-1).max() < 150  # the black star sits at the reference
    x0, y0 = _map(env, "xy")(np.array([0.5]), np.array([0.5]))[0]  # the start: the quadrotor
    r, g, b = f[int(round(y0)), int(round(x0))].astype(int)
    assert r > 150 and g < 100 and b < 100


def test_moving_reference_is_its_path_and_a_ring():
    env = gym.make(ENV_ID, scenario="circle-abrupt", render_mode="rgb_array")
    env.reset(seed=0)
    _hover_steps(env, 150)
    f = env.render()
    rend = env.unwrapped._renderer
    assert not rend.fixed_point
    ref = env.unwrapped._history[-1][4:6]
    cx, cy = _map(env, "xy")(ref[:1], ref[1:])[0]
    ring = [f[int(round(cy + 6 * np.sin(a))), int(round(cx + 6 * np.cos(a)))].astype(int).sum()
            for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
    assert np.median(ring) < 300  # dark ring of the current reference point
    # the dashed path of the reference is in the background: dark pixels near (x_d, y_d)(t=pi)
    t = np.pi / 0.5 / 2  # quarter turn: (0, 1)
    px, py = _map(env, "xy")(np.array([np.cos(0.5 * t)]), np.array([np.sin(0.5 * t)]))[0]
    near = f[int(py) - 3 : int(py) + 4, int(px) - 3 : int(px) + 4].astype(int).sum(axis=-1)
    assert near.min() < 200


@pytest.mark.parametrize(("control_dt", "fps"), [(None, 100), (0.02, 50), (0.005, 200)])
def test_render_fps_is_the_control_rate(control_dt, fps):
    env = gym.make(ENV_ID, render_mode="rgb_array", control_dt=control_dt)
    assert env.metadata["render_fps"] == fps  # one frame per step plays in real time
    assert env.unwrapped.metadata["render_fps"] == fps
    assert qrender.render_fps(0.03) == pytest.approx(1 / 0.03)
    env.close()


def test_human_mode_without_a_display_runs_paced_and_says_why(monkeypatch, caplog):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(gym.error.DependencyNotInstalled, match="no display.*rgb_array.*no-render"):
        qrender.check_human()
    monkeypatch.setattr(qrender, "_WARNED_HEADLESS", False)
    env = gym.make(ENV_ID, render_mode="human", duration=0.2)
    assert "human" in env.metadata["render_modes"]
    t0 = time.perf_counter()
    with caplog.at_level("WARNING", logger="quadsmc_gym"):
        env.reset(seed=0)
        _hover_steps(env, 20)
    assert time.perf_counter() - t0 >= 0.15  # still paced to real time
    assert env.render() is None and env.unwrapped._window.headless
    assert "no display" in caplog.text and "rgb_array" in caplog.text
    env.close()
    monkeypatch.setenv("DISPLAY", ":0")
    import matplotlib

    monkeypatch.setattr(matplotlib, "get_backend", lambda: "agg")
    with pytest.raises(gym.error.DependencyNotInstalled, match="non-interactive"):
        qrender.check_human()


def test_human_mode_shows_frames_in_real_time(monkeypatch):
    import matplotlib

    matplotlib.use("Agg")  # plt.pause then only sleeps: the pacing logic is what is tested
    monkeypatch.setattr(qrender, "check_human", lambda: None)
    env = gym.make(ENV_ID, render_mode="human", duration=0.4)
    t0 = time.perf_counter()
    env.reset(seed=0)
    for _ in range(40):
        _hover_steps(env, 1)
    wall = time.perf_counter() - t0
    assert env.render() is None
    win = env.unwrapped._window
    assert not win.headless and win._fig is not None
    assert 0.4 * qrender.HUMAN_MAX_FPS <= win.n_shown <= 0.4 * qrender.HUMAN_MAX_FPS + 2
    assert wall >= 0.35  # paced: 0.4 s of simulated time took about 0.4 s
    env.close()
    assert env.unwrapped._window is None


def test_render_rgb_one_shot_from_history():
    rows = np.zeros((50, 13))
    rows[:, 0] = np.arange(50) * 0.01
    rows[:, 1:4] = rows[:, 4:7] = [0.0, 0.0, 1.0]
    img = qrender.render_rgb(rows, title="x")
    assert img.shape == (qrender.FRAME_SIZE[1], qrender.FRAME_SIZE[0], 3) and img.dtype == np.uint8


def test_video_script_writes_a_real_time_gif(tmp_path):
    from PIL import Image

    from experiments import video

    (path,) = video.main(["--seconds", "0.3", "--residual-run", "", "--out-dir", str(tmp_path)])
    with Image.open(path) as im:
        assert im.n_frames == 7  # every 5th of 30 steps, both ends
        assert im.info["duration"] == 50  # 5 x 10 ms: plays in real time
        assert b"expert-tanh" in im.info["comment"]
    assert "## Provenance" in (tmp_path / "paper-abrupt.md").read_text()
    with pytest.raises(ValueError, match="centiseconds"):
        video._frame_ms(5, 0.005)  # 25 ms
    with pytest.raises(ValueError, match="every"):
        video.VideoArgs(every=0)
