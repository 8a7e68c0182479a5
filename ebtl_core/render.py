"""Watch a checkpoint's policy: roll it out in its run's env and keep a picture of every state.

``rollout(store, run, step=None, episodes=1)`` loads the run's checkpoint the way training does
(sha256-verified against its row, read tensors-only: :func:`ebtl_core.checkpoints.load`), builds the
network from the run's stored recipe and plays ``episodes`` episodes of the policy acting alone (as
an evaluation does: the recipe's ``train.eval_actions``, sampled or greedy), in the gymnasium view of
the run's env (``EnvFamily.gym_entry_point``). Pictures come from the env's own renderer: an RGB
array where the env offers ``render_mode="rgb_array"`` (MiniGrid through minigrid, Overcooked's flat
colours), else the family's text picture (``EnvFamily.render_text``). ``write_frames`` saves them as
PNG files (or text files) in a folder, ``write_gif`` as one animated GIF.

A transfer run's checkpoint is the student's network: the teacher never acts here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ebtl_core.errors import RunError, lookup_run

#: frames smaller than this (pixels, the longer side) are scaled up by a whole factor (Overcooked's
#: 16-pixel tiles make a ~100-pixel kitchen)
MIN_SIDE = 256
CAPTION_H = 18


@dataclass
class Frame:
    episode: int                 # 0-based
    t: int                       # the state after t actions of the episode
    ret: float                   # the episode's return so far
    action: int | None = None    # the action taken in this state (None: the episode's last state)
    action_name: str | None = None
    rgb: np.ndarray | None = None   # (H, W, 3) uint8, where the env renders RGB
    text: str | None = None         # the family's text picture otherwise


@dataclass
class Rollout:
    run: dict
    step: int                    # the checkpoint's step
    env: str                     # the run's env label
    mode: str                    # "rgb" or "text": what the env can render
    frames: list[Frame] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)   # one per episode
    note: str | None = None      # what could not be rendered, in one line


def _checkpoint_row(store, run: dict, step: int | None):
    ckpts = store.checkpoints(run["id"])
    if ckpts.empty:
        raise RunError(f"run {run['id']} ({run['name']}) has no checkpoints to render"
                       + ("" if run["status"] == "finished" else f"; it is {run['status']}"))
    if step is None:
        return ckpts.sort_values("step").iloc[-1]
    match = ckpts[ckpts["step"] == int(step)]
    if match.empty:
        raise RunError(f"run {run['id']} ({run['name']}) has no checkpoint at step {step}; "
                       f"it has {', '.join(map(str, ckpts['step']))}")
    return match.iloc[0]


def _gym_env(recipe, render_mode: str | None):
    """The run's env as one gymnasium env (the family's entry point with the recipe's env fields)."""
    from gymnasium.envs.registration import load_env_creator

    from ebtl_core.envs import family
    fam = family(recipe.env)
    if fam.gym_entry_point is None:
        raise RunError(f"env family {fam.name!r} has no gymnasium view (EnvFamily.gym_entry_point), so it cannot be rendered")
    return fam, load_env_creator(fam.gym_entry_point)(render_mode=render_mode, **recipe.env.model_dump())


def rollout(store, ref, step: int | None = None, episodes: int = 1, seed: int = 0,
            actions: str | None = None, max_frames: int = 5000, need_rgb: bool = False) -> Rollout:
    """Play ``episodes`` episodes (reset seeds ``seed``, ``seed + 1``, ...) of run ``ref``'s policy at
    checkpoint ``step`` (None: its newest) and keep a picture of every state, the last one included
    where the env can show it. ``actions``: ``sample`` or ``greedy`` (None: the recipe's
    ``train.eval_actions``). At most ``max_frames`` pictures in all. ``need_rgb``: refuse (before
    playing) an env that renders text only."""
    import torch

    from ebtl_core import checkpoints
    from ebtl_core.evaluation import EVAL_ACTIONS, act
    from ebtl_core.recipe import stored_recipe
    from ebtl_core.runner import build_net

    if episodes < 1:
        raise RunError("--episodes must be at least 1")
    run = lookup_run(store, ref)
    recipe = stored_recipe(run)
    actions = actions or recipe.train.eval_actions
    if actions not in EVAL_ACTIONS:
        raise RunError(f"actions must be one of {', '.join(EVAL_ACTIONS)}, got {actions!r}")
    row = _checkpoint_row(store, run, step)
    state = checkpoints.load(store, row, "cpu", f"checkpoint (run {run['id']}, step {row['step']})")
    net = build_net(recipe, state["obs_shape"], state["num_actions"])
    net.load_state_dict(state["net"])
    net.eval()

    fam, probe = _gym_env(recipe, None)
    modes = list((getattr(probe, "metadata", None) or {}).get("render_modes", []))
    probe.close()
    rgb = "rgb_array" in modes
    if need_rgb and not rgb:
        raise RunError(f"{run['env']} renders text only (env family {fam.name!r} has no render_mode 'rgb_array'), "
                       "so no GIF can be made; pass a folder to --out for text frames")
    if rgb:
        _, env = _gym_env(recipe, "rgb_array")
    elif fam.render_text is not None:
        env = _gym_env(recipe, "ansi" if "ansi" in modes else None)[1]
    else:
        raise RunError(f"env family {fam.name!r} renders neither RGB pictures nor text; nothing to show")
    out = Rollout(run=run, step=int(row["step"]), env=run["env"], mode="rgb" if rgb else "text")
    if not rgb:
        out.note = f"env family {fam.name!r} has no RGB rendering (render_mode 'rgb_array'): frames are its text pictures"
    if hasattr(env, "set_global_step"):
        env.set_global_step(int(row["step"]))   # a decaying reward shaping pays what training paid there
    # whether render() after the episode's last step still shows that episode (a view that has already
    # drawn the next episode, as Overcooked's, says False): else the last picture is the state before
    # the last action
    shows_end = getattr(env, "renders_final_state", True)
    names = _action_names(env)

    def picture() -> dict[str, Any]:
        return {"rgb": np.asarray(env.render(), dtype=np.uint8)} if rgb else {"text": fam.render_text(env)}

    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for ep in range(episodes):
            obs, info = env.reset(seed=seed + ep)
            ret, t, done = 0.0, 0, False
            while not done and len(out.frames) < max_frames:
                frame = Frame(ep, t, ret, **picture())
                obs_t = torch.as_tensor(np.asarray(obs))[None]
                mask = torch.as_tensor(np.asarray(info["action_mask"], dtype=bool))[None]
                logits, _ = net(obs_t)
                a = int(act(logits, mask, actions, gen)[0])
                frame.action = a
                frame.action_name = names[a] if a < len(names) else None
                out.frames.append(frame)
                obs, reward, term, trunc, info = env.step(a)
                ret += float(reward)
                t += 1
                done = bool(term or trunc)
            if done and shows_end and len(out.frames) < max_frames:
                out.frames.append(Frame(ep, t, ret, **picture()))
            out.returns.append(ret)
            if len(out.frames) >= max_frames:
                out.note = (out.note + "; " if out.note else "") + f"stopped at {max_frames} frames"
                break
    env.close()
    return out


def _action_names(env) -> list[str]:
    """What the env calls its actions: its ``action_names``, or minigrid's ``actions`` enum; else none."""
    names = getattr(env, "action_names", None)
    if names is None:
        enum = getattr(env, "actions", None)
        try:
            names = [a.name for a in enum]
        except TypeError:
            names = []
    return [str(n) for n in names]


# ---------------------------------------------------------------- pictures out

def _caption(frame: Frame, n_episodes: int) -> str:
    ep = f"episode {frame.episode + 1}/{n_episodes}  " if n_episodes > 1 else ""
    act = ("  (end)" if frame.action is None else
           f"  next: {frame.action_name}" if frame.action_name else f"  next: action {frame.action}")
    return f"{ep}t={frame.t}  return {frame.ret:.2f}{act}"


def frame_image(frame: Frame, n_episodes: int = 1, scale: int | None = None):
    """A frame as a PIL image: the picture (scaled up by a whole factor if small) with a caption strip."""
    from PIL import Image, ImageDraw
    if frame.rgb is None:
        raise ValueError("a text frame has no image")
    img = Image.fromarray(frame.rgb)
    if scale is None:
        scale = max(1, -(-MIN_SIDE // max(img.size)))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    canvas = Image.new("RGB", (img.width, img.height + CAPTION_H), (255, 255, 255))
    canvas.paste(img, (0, 0))
    ImageDraw.Draw(canvas).text((4, img.height + 3), _caption(frame, n_episodes), fill=(0, 0, 0))
    return canvas


def _scale(r: Rollout) -> int:
    side = max(max(f.rgb.shape[:2]) for f in r.frames)
    return max(1, -(-MIN_SIDE // side))


def write_frames(r: Rollout, out: Path) -> list[Path]:
    """One file per frame in folder ``out``: ``ep1-t0000.png`` ... (``.txt`` for text pictures)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    n = len(r.returns)
    scale = _scale(r) if r.mode == "rgb" and r.frames else 1
    for f in r.frames:
        stem = f"ep{f.episode + 1}-t{f.t:04d}"
        if r.mode == "rgb":
            p = out / f"{stem}.png"
            frame_image(f, n, scale).save(p)
        else:
            p = out / f"{stem}.txt"
            p.write_text(f"{f.text}\n{_caption(f, n)}\n")
        paths.append(p)
    return paths


def write_gif(r: Rollout, out: Path, fps: float = 6.0) -> Path:
    """All frames as one looping animated GIF (RGB frames only); the last frame of each episode held longer."""
    if r.mode != "rgb":
        raise RunError(f"{r.env} renders text only, so no GIF can be made; pass a folder to --out for text frames")
    if not r.frames:
        raise RunError("the rollout produced no frames")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    scale = _scale(r)
    from PIL import Image
    # flat-colour pictures: a fast octree palette per frame (PIL's default quantizer takes ~4x as long)
    images = [frame_image(f, len(r.returns), scale).quantize(colors=128, method=Image.Quantize.FASTOCTREE)
              for f in r.frames]
    ms = int(round(1000 / fps))
    durations = [ms * 4 if (i + 1 == len(r.frames) or r.frames[i + 1].episode != f.episode) else ms
                 for i, f in enumerate(r.frames)]
    tmp = out.with_name(f".{out.name}.tmp")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0)
    tmp.replace(out)
    return out


def env_pictures(runs: list[dict], seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """One RGB picture per env of ``runs`` (teachers' source tasks, students' target tasks), in their
    order: the env's own renderer after its first reset with ``seed`` (the report's Fig. 2). An env
    without an RGB view (or a recipe that no longer validates) is left out."""
    from ebtl_core.recipe import stored_recipe
    pictures: dict[str, np.ndarray] = {}
    for run in runs:
        if run["env"] in pictures:
            continue
        try:
            _, env = _gym_env(stored_recipe(run), "rgb_array")
            env.reset(seed=seed)
            rgb = env.render()
            env.close()
        except Exception:  # noqa: BLE001 - a picture is an illustration; the report builds without it
            continue
        if isinstance(rgb, np.ndarray) and rgb.ndim == 3:
            pictures[run["env"]] = rgb
    return list(pictures.items())


def _layer_text(module) -> str:
    """One layer as the networks figure names it (``conv 3→16, 2x2``, ``linear 64→7``, ``ReLU``)."""
    from torch import nn
    if isinstance(module, nn.Conv2d):
        k = "x".join(map(str, module.kernel_size))
        return f"conv {module.in_channels}→{module.out_channels}, {k}"
    if isinstance(module, nn.Linear):
        return f"linear {module.in_features}→{module.out_features}"
    if isinstance(module, nn.MaxPool2d):
        k = module.kernel_size
        return "max-pool " + "x".join(map(str, (k, k) if isinstance(k, int) else k))
    if isinstance(module, nn.Flatten):
        return "flatten"
    return type(module).__name__   # ReLU, Tanh, a parameter-free layout (GridInput: NHWC -> NCHW floats)


def network_layers(runs: list[dict]) -> list[tuple[str, list[dict]]]:
    """Every distinct network of ``runs`` (the paper's appendix Fig. 8), in their order: a label
    (``model.arch``, observation, actions, parameters) and its layers as one forward pass of a zero
    observation runs them: part (trunk / policy head / value head), layer, output shape, parameters.
    Built from each run's stored recipe and its env's shapes; no checkpoint is read (the weights do not
    change the layout). A run whose network cannot be built is left out, as in ``env_pictures``."""
    from ebtl_core.envs import make_env
    from ebtl_core.recipe import stored_recipe
    from ebtl_core.runner import build_net
    tried: set[tuple] = set()                            # (env, model section): built once
    seen: dict[tuple, tuple[str, list[dict]]] = {}       # the layers themselves: one entry per network
    for run in runs:
        try:
            recipe = stored_recipe(run)
            where = (run["env"], repr(recipe.model.model_dump()))
            if where in tried:
                continue
            tried.add(where)
            probe = make_env(recipe.env, seed=0, num_envs=1)
            shape, actions = tuple(probe.obs_shape), int(probe.num_actions)
            probe.close()
            label, rows = _forward_layers(build_net(recipe, shape, actions), shape, actions)
        except Exception:  # noqa: BLE001 - a picture is an illustration; the report builds without it
            continue
        seen.setdefault(tuple((r["part"], r["layer"], r["shape"]) for r in rows), (label, rows))
    return list(seen.values())


def _forward_layers(net, shape: tuple, actions: int) -> tuple[str, list[dict]]:
    """One forward pass of a zero observation through ``net``: its label and its leaf layers in the
    order they ran (forward hooks, removed whatever happens)."""
    import math

    import torch
    rows: list[dict] = [{"part": "input", "layer": "observation", "shape": shape, "params": 0}]
    obs = torch.zeros((1, *shape))
    hooks = []
    try:
        with torch.no_grad():
            prepared = net.inputs(obs)
            if tuple(prepared.shape[1:]) != shape:   # parameter-free features added (Overcooked's trunk)
                added = math.prod(prepared.shape[1:]) - math.prod(shape)
                rows.append({"part": "trunk", "layer": f"{type(net.trunk).__name__}: {added} features added",
                             "shape": tuple(prepared.shape[1:]), "params": 0})
            for name, module in net.named_modules():
                if name and not list(module.children()):
                    part = name.split(".")[0].replace("_", " ")
                    hooks.append(module.register_forward_hook(
                        lambda m, _i, out, part=part: rows.append({"part": part, "layer": _layer_text(m),
                                                                   "shape": tuple(out.shape[1:]),
                                                                   "params": sum(p.numel() for p in m.parameters())})))
            net(obs)
    finally:
        for h in hooks:
            h.remove()
    total = sum(p.numel() for p in net.parameters())
    return f"{net.arch}: {'x'.join(map(str, shape))} observation, {actions} actions, {total:,} parameters", rows
