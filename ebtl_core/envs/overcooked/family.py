"""The Overcooked family record (found by ``ebtl_core.envs``): canonical names, the named tasks of
the paper's setups, the gymnasium face."""
from __future__ import annotations

from ebtl_core.envs import EnvFamily
from ebtl_core.envs.overcooked.config import OvercookedConfig
from ebtl_core.envs.overcooked.engine import make_batched
from ebtl_core.envs.overcooked.render import render_text

_ALL = ["onion", "tomato", "fish"]


def _initials(names) -> str:
    return "".join(n[0].upper() for n in names)


def label(config: OvercookedConfig) -> str:
    """``overcooked-<layout>-<recipes>``, then ``-only<ingredients>`` for a kitchen without every
    dispenser and ``-from<source recipes>`` for a target task: e.g. ``overcooked-simple-O`` (a
    teacher's onion-soup task), ``overcooked-simple-OTF-fromO`` (Recipe 1 -> 3),
    ``overcooked-simple-TF-onlyTF-fromOT`` (Recipe + Layout 2 -> 2)."""
    name = f"overcooked-{config.layout}-{_initials(config.recipes)}"
    if sorted(config.ingredients) != sorted(_ALL):
        name += f"-only{_initials(config.ingredients)}"
    if config.source_recipes is not None and sorted(config.source_recipes) != sorted(config.recipes):
        name += f"-from{_initials(config.source_recipes)}"
    return name


def grid_shape(config: OvercookedConfig) -> tuple[int, int]:
    """(height, width) of the kitchen's grid."""
    from ebtl_core.envs.overcooked.layouts import LAYOUTS
    rows = LAYOUTS[config.layout]
    return len(rows), len(rows[0])


def gym_env(seed: int | None = None, render_mode: str | None = None, **fields):
    """One kitchen as a gymnasium env (what the registered ids build; fields are OvercookedConfig's)."""
    from ebtl_core.envs.overcooked.gym_env import OvercookedGymEnv
    return OvercookedGymEnv(OvercookedConfig(**{"num_envs": 1, **fields}), seed=seed, render_mode=render_mode)


def make_on_device(config: OvercookedConfig, seed: int, device):
    """The engine on torch tensors on ``device`` (:class:`~.torch_engine.OvercookedTorch`: the same
    data as ``make_batched``; imported here so that the family record needs no torch)."""
    from ebtl_core.envs.overcooked.torch_engine import OvercookedTorch
    return OvercookedTorch(config, seed=seed, device=device)


def _tasks() -> dict[str, dict]:
    """The teachers' source tasks and the three transfer setups of the paper, per layout. Shaping is
    off (shaping_horizon 0: the sparse delivery reward only); pass shaping_horizon to gymnasium.make."""
    kitchens = [
        dict(ingredients=_ALL, recipes=["onion"]),                                        # teacher O
        dict(ingredients=_ALL, recipes=["onion", "tomato"]),                              # teacher OT
        dict(ingredients=["onion", "tomato"], recipes=["onion", "tomato"]),               # teacher RL-OT
        dict(ingredients=_ALL, recipes=_ALL, source_recipes=["onion"]),                   # Recipe 1 -> 3
        dict(ingredients=_ALL, recipes=_ALL, source_recipes=["onion", "tomato"]),         # Recipe 2 -> 3
        dict(ingredients=["tomato", "fish"], recipes=["tomato", "fish"], source_recipes=["onion", "tomato"]),  # R+L 2 -> 2
    ]
    out = {}
    for layout in ("simple", "ring"):
        for k in kitchens:
            fields = {"layout": layout, "shaping_horizon": 0, **k}
            out[label(OvercookedConfig(**fields))] = fields
    return out


def setup(label: str) -> tuple[str, str, tuple]:
    """(room, the paper's setup name, shift key) of a target task's label: ``overcooked-simple-OTF-fromO``
    is ("Simple Room", "Recipe 1→3", ...). The key orders the paper's setups by covariate shift:
    Recipe 2→3, Recipe 1→3, Recipe+Layout 2→2 (a kitchen without every dispenser)."""
    parts = label.split("-")
    room = f"{parts[1].capitalize()} Room" if len(parts) > 1 else label
    source = next((p[4:] for p in parts if p.startswith("from")), None)
    layout = any(p.startswith("only") for p in parts)
    if source is None or len(parts) < 3:
        return room, label, ()
    target = parts[2]
    name = f"Recipe{'+Layout' if layout else ''} {len(source)}→{len(target)}"
    return room, name, (int(layout), len(target) - len(source))


LEGEND = ("# counter  . floor  O/T/F onion/tomato/fish dispenser  P pot  D dish dispenser  S serving station  "
          "d dish on a counter  ^ v < > the agent")


def describe(fields: dict) -> str:
    """One line of what a named task is (`ebtl env list`)."""
    recipes, source = fields["recipes"], fields.get("source_recipes")
    text = f"Overcooked, {fields['layout']} kitchen: {' / '.join(recipes)} soup"
    if sorted(fields["ingredients"]) != sorted(_ALL):
        text += f", only {' and '.join(fields['ingredients'])} dispensers"
    return text + (f"; a student's task, from a teacher of {' / '.join(source)} soup" if source else "; a teacher's task")


FAMILY = EnvFamily(
    name="overcooked", config=OvercookedConfig, make_batched=make_batched, episode_limit_field="episode_length",
    label=label, tasks=_tasks(), gym_entry_point="ebtl_core.envs.overcooked.family:gym_env",
    render_text=render_text, default_arch="mlp", legend=LEGEND, describe=describe, make_on_device=make_on_device,
    # the paper's Figs. 6-7: per setup, the energy scores (top) over the correct deliveries (bottom)
    report_items=("setups", "curves", "energy"),
    eval_labels={"mean_return": "shaped return", "sparse_return": "sparse return (deliveries only)",
                 "correct_deliveries": "correct deliveries per episode"},
    # every reward of the kitchen is >= 0 (rules.R_*), and so are the counts
    eval_bounds={key: (0.0, float("inf")) for key in ("mean_return", "sparse_return", "correct_deliveries")},
    paper_figures={"setups": "Figs. 6-7", "curves": "Fig. 7", "energy": "Fig. 6"},
    headline_eval="correct_deliveries", grid_shape=grid_shape, setup=setup,
)
