"""Example videos: ``python -m experiments.video``.

Flies one episode of the tanh expert (the paper's barrier-function adaptive NTSMC with the
``tanh`` switching) and, if a shipped residual run is given, of that residual policy on
``paper-abrupt`` with ``render_mode="rgb_array"``, and writes each as an animated GIF that
plays in real time:

* ``results/video/<scenario>_expert-tanh.gif`` and ``..._<run>.gif`` -- every ``every``-th
  control step is one frame shown ``every * control_dt`` seconds (GIF delays are whole
  centiseconds, so that product must be one: 5 x 10 ms -> 20 frames per second);
* ``results/video/<scenario>.md`` -- what each file shows, with the provenance section.

The GIFs are written with Pillow (no moviepy/ffmpeg needed).  For an MP4 use
``gymnasium.wrappers.RecordVideo`` (needs ``moviepy``), whose ``render_fps`` metadata is the
control rate, so its videos play in real time too.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments._provenance import (
    _atomic,
    command_line,
    provenance,
    provenance_markdown,
    resolve_out,
    run_cli,
    write_text_atomic,
)

MODULE = "experiments.video"


@dataclass
class VideoArgs:
    """Arguments of ``python -m experiments.video``."""

    scenario: str = "paper-abrupt"
    """Scenario flown."""
    seconds: float = 20.0
    """Length of the clip [s] of simulated time (at most the episode)."""
    every: int = 5
    """One frame every this many control steps (5 at 10 ms: 20 frames per second)."""
    scale: float = 0.6
    """Frame size relative to the env's 800 x 480 frames (keeps the GIF small)."""
    residual_run: str = "results/models/ppo-resid-s0"
    """Shipped residual run folder (``model.zip``, ``config.json``, ``vecnormalize.pkl``);
    empty: the expert only."""
    seed: int = 0
    """Reset seed of the episodes."""
    out_dir: str = "results/video"
    """Folder of the GIFs and their Markdown note."""
    quiet: bool = False
    """Print nothing but errors (no progress lines, no list of the files written)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.seconds, (int, float)) and self.seconds > 0):
            raise ValueError(f"seconds must be > 0, got {self.seconds!r}")
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ValueError(f"every must be an int >= 1, got {self.every!r}")
        if not (isinstance(self.scale, (int, float)) and 0.1 <= self.scale <= 1.0):
            raise ValueError(f"scale must be in [0.1, 1], got {self.scale!r}")


def _frame_ms(every: int, control_dt: float) -> int:
    ms = every * control_dt * 1000.0
    if abs(ms / 10.0 - round(ms / 10.0)) > 1e-6 or ms < 20.0:
        raise ValueError(f"every * control_dt = {ms:g} ms must be a whole number of "
                         "centiseconds >= 20 ms (GIF frame delays; browsers slow shorter ones)")
    return int(round(ms))


def expert_policy(env):
    """The registered tanh expert (:mod:`baselines.registry`) as a ``predict`` policy of ``env``."""
    from baselines import ControllerPolicy, make_controller

    sc = env.unwrapped.scenario
    return ControllerPolicy(make_controller("expert-tanh", sc.params, sc.control_dt), env)


def residual_policy(run_dir: Path):
    """A shipped residual run through :func:`baselines.load_policy` (SB3's ``predict`` on its
    env with the run's frozen observation normalisation); ``ValueError`` for a pure run."""
    import torch

    from baselines import load_policy

    torch.set_num_threads(1)
    policy = load_policy(run_dir)
    if policy.kind != "residual":
        raise ValueError(f"{run_dir / 'config.json'}: env_id is {policy.env_id!r}, not a "
                         "residual run (QuadSMC-Residual-v0)")
    return policy


def _frame(env, caption: str, scale: float):
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(env.render())
    ImageDraw.Draw(img).text((img.width // 2, 6), caption, fill=(0, 0, 0),
                             font=ImageFont.load_default(size=16), anchor="ma")
    if scale != 1.0:
        size = (int(img.width * scale) // 2 * 2, int(img.height * scale) // 2 * 2)
        img = img.resize(size, Image.LANCZOS)
    return img


def record(env, policy, steps: int, every: int, scale: float, seed: int,
           caption: str = "") -> list:
    """Fly ``steps`` control steps; the frames (PIL images, ``caption`` on top) of every
    ``every``-th step (and of the last one if the episode ends early)."""
    obs, _ = env.reset(seed=seed)
    frames = []
    for k in range(steps + 1):
        if k % every == 0:
            frames.append(_frame(env, caption, scale))
        if k == steps:
            break
        action, _ = policy.predict(obs[None], episode_start=np.array([k == 0]))
        obs, _, term, trunc, _ = env.step(np.asarray(action)[0])
        if term or trunc:
            frames.append(_frame(env, caption, scale))
            break
    return frames


def save_gif(frames: list, path: Path, frame_ms: int, comment: str) -> Path:
    """Write ``frames`` as a looping GIF atomically (a shared adaptive palette)."""
    from PIL import Image

    pal = frames[len(frames) // 2].convert("P", palette=Image.ADAPTIVE, colors=64)
    quant = [f.quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]

    def write(tmp: str) -> None:
        quant[0].save(tmp, format="GIF", save_all=True, append_images=quant[1:],
                      duration=frame_ms, loop=0, optimize=False, comment=comment.encode())

    return _atomic(path, write)


def main(args: VideoArgs | Sequence[str] | None = None) -> list[Path]:
    """Record the clips; return the written GIF paths."""
    return run_cli(VideoArgs, _study, args)


def _study(args: VideoArgs) -> list[Path]:
    import gymnasium as gym

    import quadsmc_gym  # noqa: F401  (registers the envs)

    prov = provenance(command_line(MODULE, args), [args.seed])
    out_dir = resolve_out(args.out_dir)
    jobs = [("expert-tanh", lambda **kw: gym.make("QuadSMC-v0", **kw), None)]
    if args.residual_run:
        res = residual_policy(resolve_out(args.residual_run))
        jobs.append((res.run, res.make_env, res))
    written, lines = [], []
    for name, make_env, policy in jobs:
        env = make_env(scenario=args.scenario, render_mode="rgb_array")
        sc = env.unwrapped.scenario
        ms = _frame_ms(args.every, sc.control_dt)
        steps = int(round(min(args.seconds, sc.duration) / sc.control_dt))
        t0 = time.perf_counter()
        frames = record(env, policy or expert_policy(env), steps, args.every, args.scale,
                        args.seed, caption=name)
        env.close()
        path = save_gif(frames, out_dir / f"{args.scenario}_{name}.gif", ms,
                        f"{name} on {args.scenario}; {prov['command']} @ {prov['commit']}")
        written.append(path)
        lines.append(f"- `{path.name}`: {name} on `{args.scenario}`, {len(frames)} frames of "
                     f"{frames[0].width} x {frames[0].height} px, one per {args.every} control "
                     f"steps shown {ms} ms (real time), {path.stat().st_size / 1e6:.1f} MB")
        if not args.quiet:
            print(f"{path.name}: {len(frames)} frames in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
    text = (f"# Example videos: {args.scenario}\n\n" + "\n".join(lines) + "\n\n"
            + provenance_markdown(prov))
    write_text_atomic(out_dir / f"{args.scenario}.md", text)
    return written


if __name__ == "__main__":
    main()
