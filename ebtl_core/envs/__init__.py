"""Environment families: each is one record (``EnvFamily``) that a module of this package exposes as
``FAMILY``; they are found by looking, so adding a family is adding one module.

One canonical name per task (``env_label``) serves `ebtl env list`, run labels, ``--env`` filters and
the gymnasium ids (``EBTL/<name>-v0``). Importing this package registers every task of every family
with gymnasium, so ``gymnasium.make("EBTL/minigrid-alt_goal-target-v0")`` works after
``import ebtl_core.envs``; from another project without that import, ``gymnasium.make(
"ebtl_core.envs:EBTL/minigrid-alt_goal-target-v0")`` imports it first (gymnasium's module prefix).
Nothing here imports torch.
"""
from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any, Callable

from pydantic import BaseModel

from ebtl_core.envs.base import BatchedEnv

GYM_NAMESPACE = "EBTL"


@dataclass(frozen=True)
class EnvFamily:
    """Everything the rest of ebtl knows about one env family."""

    name: str                                   # the ``env.family`` discriminator in recipes
    config: type[BaseModel]                     # the recipe section ``env:`` of this family
    make_batched: Callable[[Any, int], BatchedEnv]  # (config, seed) -> N copies; first reset seeds copy i with seed + i
    episode_limit_field: str                    # the config field that bounds an episode's length
    label: Callable[[Any], str]                 # canonical name of a config, e.g. minigrid-alt_goal-target
    tasks: dict[str, dict] = field(default_factory=dict)  # canonical name -> config fields (env list, gymnasium)
    gym_entry_point: str | None = None          # "module:callable" taking config fields -> one gymnasium.Env
    render_text: Callable[[Any], str] | None = None       # a text picture of one gymnasium env
    legend: str = ""                            # what render_text's characters mean (printed under it)
    describe: Callable[[dict], str] | None = None  # a task's config fields -> one line for `ebtl env list`
    default_arch: str = "mlp"                   # what model.arch 'auto' builds for this family
    # (config, seed, device) -> N copies whose state, step and outputs are torch tensors on the device
    # (the same data as make_batched's), or None where the config's engine has no such form
    make_on_device: Callable[[Any, int, Any], BatchedEnv | None] | None = None
    # networks this family brings: ``model.arch`` name -> builder(obs_shape, num_actions, hidden, trunk_hidden)
    # returning an ``ebtl_core.nets.ActorCritic`` (its raw logits are the energy's); a recipe may name one,
    # ``default_arch`` too. The builder imports torch itself (finding the family must not).
    networks: dict[str, Callable[..., Any]] = field(default_factory=dict)
    # what reports show of this family's runs (read by analysis; the defaults suit any family):
    report_items: tuple[str, ...] = ("curves", "energy")  # the `ebtl report paper` items for its transfer runs
    eval_labels: dict[str, str] = field(default_factory=lambda: {"mean_return": "evaluation return"})
    #                                            evaluation keys the curves plot (mean_return or an extra key) -> label
    # the range an evaluation key's values lie in (a share: (0, 1)); curve bands are cut to it, so a
    # t band over a few seeds never draws a success rate below 0
    eval_bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    paper_figures: dict[str, str] = field(default_factory=dict)  # report item -> the paper figure it reproduces
    headline_eval: str = "mean_return"          # the evaluation key (of eval_labels) the setups item compares
    # a target task's label -> (room, setup name, shift key: sorts setups from the smallest covariate shift)
    setup: Callable[[str], tuple[str, str, tuple]] | None = None
    grid_shape: Callable[[Any], tuple[int, int]] | None = None  # config -> (height, width) of its grid (heatmaps)

    def episode_limit(self, config) -> int:
        return int(getattr(config, self.episode_limit_field))


FAMILIES: dict[str, EnvFamily] = {}


def register_family(family: EnvFamily) -> None:
    FAMILIES[family.name] = family
    _register_gym(family)


def _discover() -> None:
    """Register the ``FAMILY`` of every module here (of a package: its ``family`` module)."""
    for info in pkgutil.iter_modules(__path__):
        if info.name == "base":
            continue
        module = importlib.import_module(f"{__name__}.{info.name}" + (".family" if info.ispkg else ""))
        fam = getattr(module, "FAMILY", None)
        if isinstance(fam, EnvFamily) and fam.name not in FAMILIES:
            register_family(fam)
    # families from outside the package: entry points of the group ``ebtl.envs`` and EBTL_PLUGINS
    # modules, each defining a ``FAMILY`` (or calling register_family itself)
    from importlib.metadata import entry_points

    from ebtl_core.methods.registry import PluginError, plugin_modules
    outside = [(f"the ebtl.envs entry point {ep.name!r}", ep.value.split(":")[0]) for ep in entry_points(group="ebtl.envs")]
    outside += [(f"EBTL_PLUGINS' {name!r}", name) for name in plugin_modules()]
    for what, name in outside:
        try:
            module = importlib.import_module(name)
        except ImportError as exc:
            raise PluginError(f"{what} cannot be imported ({exc}); put it on PYTHONPATH or fix the name") from None
        fam = getattr(module, "FAMILY", None)
        if isinstance(fam, EnvFamily) and fam.name not in FAMILIES:
            register_family(fam)


def _register_gym(family: EnvFamily) -> None:
    if family.gym_entry_point is None:
        return
    import gymnasium as gym
    for name, fields in family.tasks.items():
        env_id = gym_id(name)
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=family.gym_entry_point, kwargs=dict(fields),
                         max_episode_steps=None, disable_env_checker=False)


def gym_id(name: str) -> str:
    """The gymnasium id of a canonical task name."""
    return f"{GYM_NAMESPACE}/{name}-v0"


def family(name_or_config) -> EnvFamily:
    name = name_or_config if isinstance(name_or_config, str) else name_or_config.family
    found = FAMILIES.get(name)
    if found is None:
        raise ValueError(f"unknown env family {name!r}; known: {', '.join(FAMILIES)}")
    return found


def family_record(name: str | None) -> EnvFamily:
    """The family called ``name``, or where it is not installed here (a database written with a plugin
    family) a default record: what reports read of a family (its items, evaluation keys, figures)."""
    found = FAMILIES.get(name or "")
    return found if found is not None else EnvFamily(name=name or "?", config=BaseModel, make_batched=None,
                                                      episode_limit_field="", label=str)


def make_env(config, seed: int, num_envs: int | None = None, device=None) -> BatchedEnv:
    """Build the batched env a config describes (``num_envs`` overrides the config's copies). With a
    ``device`` (a torch device), the family's on-device form where it has one for this config (its
    arrays torch tensors there: training keeps env, rollout and update on the device), else the
    ordinary numpy env."""
    if num_envs is not None:
        config = config.model_copy(update={"num_envs": num_envs})
    fam = family(config)
    if device is not None and fam.make_on_device is not None:
        env = fam.make_on_device(config, seed, device)
        if env is not None:
            return env
    return fam.make_batched(config, seed)


def episode_limit(config) -> int:
    return family(config).episode_limit(config)


def env_label(config) -> str:
    """The canonical name of an env config (run labels, ``--env`` filters, gymnasium ids)."""
    return family(config).label(config)


def networks() -> dict[str, Callable[..., Any]]:
    """Every network the families bring: ``model.arch`` name -> builder (``EnvFamily.networks``)."""
    return {name: build for fam in FAMILIES.values() for name, build in fam.networks.items()}


def tasks() -> dict[str, tuple[EnvFamily, dict]]:
    """Every named task of every family: canonical name -> (family, config fields)."""
    return {name: (fam, fields) for fam in FAMILIES.values() for name, fields in fam.tasks.items()}


def make_task(name: str, seed: int | None = None, **overrides):
    """One gymnasium env of a named task (what `ebtl env show` looks at)."""
    import gymnasium as gym
    known = tasks()
    if name not in known:
        raise ValueError(f"unknown env {name!r}; choose one of: {', '.join(known)}")
    return gym.make(gym_id(name), **overrides).unwrapped


_discover()

__all__ = ["BatchedEnv", "EnvFamily", "FAMILIES", "register_family", "family", "family_record", "make_env", "episode_limit",
           "env_label", "networks", "tasks", "gym_id", "make_task"]
