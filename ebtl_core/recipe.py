"""Recipes: YAML files composed with ``extends:`` and dotted ``--set`` overrides, validated by a schema.

A recipe maps one-to-one onto the parts the runner builds: ``env`` (the env the run trains in),
``model``, ``ppo``, ``train``, ``energy`` (scores, regularisation) and, for students, ``transfer``.
Every error names the key path and what is accepted, in one line (``RecipeError``).
"""
from __future__ import annotations

import copy
import functools
import hashlib
import warnings
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (BaseModel, ConfigDict, Field, PlainSerializer, PlainValidator, ValidationError, field_validator,
                      model_serializer, model_validator)

from ebtl_core import shipped
from ebtl_core.errors import RecipeError, did_you_mean  # noqa: F401  (raised here; its torch-free home serves the CLI)


class _Nested(ValueError):
    """A section validated by a plugin's own model; the message is already described with its key path."""


def _validate_section(model: type[BaseModel], data: Any, where: str) -> BaseModel:
    if isinstance(data, model):
        return data
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise _Nested(f"'{where}' must be a mapping, got {data!r}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        prefix = tuple(where.split("."))
        for e in errors:
            e["loc"] = (*prefix, *e["loc"])
        raise _Nested(_describe(errors[0], model, len(prefix))) from None


def _env_section(data: Any) -> BaseModel:
    """``env:`` is validated by its family's own config model (``env.family`` picks the family)."""
    from ebtl_core.envs import FAMILIES
    if isinstance(data, BaseModel):
        return data
    if not isinstance(data, dict):
        raise _Nested(f"'env' must be a mapping with a `family`, got {data!r}")
    fam = data.get("family")
    if fam is None:
        raise _Nested(f"missing required key 'env.family' (one of: {', '.join(FAMILIES)})")
    if fam not in FAMILIES:
        raise _Nested(f"'env.family': unknown family {fam!r}{did_you_mean(fam, FAMILIES)}; accepted: {', '.join(FAMILIES)}")
    return _validate_section(FAMILIES[fam].config, data, "env")


def _dump(model: BaseModel) -> dict:
    return model.model_dump(mode="json")


EnvConfig = Annotated[Any, PlainValidator(_env_section), PlainSerializer(_dump)]


class _Section(BaseModel):
    # every float is finite: .inf / .nan in a recipe are refused with the key path
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


#: ``Field(..., json_schema_extra=ADDED_LATER)`` (or the literal ``{"added_later": True}`` in a module
#: that does not import this one) marks a key added after runs already existed: at its
#: default it stays out of the recipe hash, so a new knob does not change the identity of the runs
#: made before it (studies still find them); set to anything else, it is part of the hash as usual.
ADDED_LATER = {"added_later": True}

#: ``Field(..., json_schema_extra=EXECUTION)`` marks how a run is executed, not what it computes
#: (``train.population``: how many seeds share one process): never part of the recipe hash, at any
#: value, so a seed trained in a population is the same run identity as that seed trained alone.
#: The stored recipe keeps the key (a run still says how it was trained).
EXECUTION = {"execution": True}

#: ``Field(..., json_schema_extra=LABEL)`` marks a name for people (the recipe's ``name``, the base of
#: run names): never part of the recipe hash, so two recipe files that differ only in it make the same
#: runs. (Until schema revision 0004 it was; that revision rehashed the stored runs.)
LABEL = {"label": True}


def identity_dump(model: BaseModel) -> Any:
    """``model_dump(mode="json")`` without the ADDED_LATER fields that hold their default, the
    EXECUTION fields and the LABEL fields: what the recipe hash is taken over."""
    data = model.model_dump(mode="json")

    def prune(obj: Any, dumped: Any) -> Any:
        if isinstance(obj, BaseModel) and isinstance(dumped, dict):
            out = {}
            for name, value in dumped.items():
                info = type(obj).model_fields.get(name)
                extra = info.json_schema_extra if info is not None else None
                if isinstance(extra, dict) and extra.get("added_later") and getattr(obj, name) == info.get_default(call_default_factory=True):
                    continue
                if isinstance(extra, dict) and (extra.get("execution") or extra.get("label")):
                    continue
                # the active method's section is serialised under its name from the excluded `options`
                child = getattr(obj, name, None) if info is not None else (
                    getattr(obj, "options", None) if name == getattr(obj, "method", None) else None)
                out[name] = prune(child, value)
            return out
        if isinstance(obj, dict) and isinstance(dumped, dict):
            return {k: prune(obj.get(k), v) for k, v in dumped.items()}
        if isinstance(obj, (list, tuple)) and isinstance(dumped, list):
            return [prune(o, d) for o, d in zip(obj, dumped)]
        return dumped

    return prune(model, data)


#: sizes past these are refused before anything is allocated (a typo, not an experiment)
MAX_NUM_ENVS = 65_536
MAX_BATCH_SIZE = 4_000_000
#: seeds are below 2**32 (numpy's and the envs' seeding take 32-bit seeds)
SEED_LIMIT = 1 << 32
#: a budget, stored as a 64-bit step counter, rounded up to whole updates
MAX_STEPS = 1 << 62


#: the networks ebtl_core.nets builds itself (``nets.ARCHS``); env families may bring more (``EnvFamily.networks``)
BUILTIN_ARCHS = ("auto", "grid_conv", "towers", "mlp", "overcooked")


class ModelConfig(_Section):
    arch: str = Field("auto", description="auto: grid_conv for (H,W,C) grids, mlp for flat vectors; grid_conv: one 16-32-64 conv trunk shared by two `hidden`-wide tanh heads (43,960 parameters on the 9x9x3 MiniGrid grid); towers: the paper's GridWorld net, separate actor and critic conv towers with linear heads (23,144 parameters on 9x9x3, 25,704 on 11x11x3; `hidden` unused); overcooked: mlp + agent-relative station offsets (Overcooked only); or a network an env family brings (EnvFamily.networks)")
    hidden: int = Field(64, ge=1, description="width of the policy and value heads")
    trunk_hidden: list[int] = Field([256, 256], description="layer widths of the mlp trunk")

    @field_validator("arch")
    @classmethod
    def _known_arch(cls, v: str) -> str:
        if v in BUILTIN_ARCHS:
            return v
        from ebtl_core.envs import networks
        known = [*BUILTIN_ARCHS, *networks()]
        if v not in known:
            raise ValueError(f"unknown network {v!r}{did_you_mean(v, known)}; accepted: {', '.join(known)}")
        return v


class PPOConfig(_Section):
    lr: float = Field(5e-4, gt=0, le=1, description="Adam learning rate")
    gamma: float = Field(0.9, ge=0, le=1, description="discount factor")
    gae_lambda: float = Field(0.8, ge=0, le=1, description="GAE lambda")
    clip_epsilon: float = Field(0.2, gt=0, le=10, description="policy ratio clip")
    vf_clip: float | None = Field(10.0, gt=0, description="value-prediction clip around the rollout value (None: off)")
    vf_coef: float = Field(0.5, ge=0, description="value loss coefficient")
    entropy_coef: float = Field(0.01, ge=0, description="entropy bonus coefficient")
    batch_size: int = Field(256, ge=1, le=MAX_BATCH_SIZE, description="env steps per update (all copies together)")
    minibatch_size: int = Field(128, ge=1, description="SGD minibatch size")
    epochs: int = Field(4, ge=1, description="SGD passes over each batch")
    normalize_advantage: bool = Field(False, description="normalise advantages per minibatch")
    max_grad_norm: float | None = Field(None, gt=0, description="gradient-norm clip (None: off, as in the paper's RLlib setup)")
    value_ratio_max: float = Field(10.0, gt=0, description="cap on the detached importance ratio that weights the value loss")


class TrainConfig(_Section):
    steps: int = Field(200_000, ge=1, le=MAX_STEPS, description="training budget in env steps (at most 2**62)")
    eval_every: int = Field(10_000, ge=1, description="env steps between evaluations")
    eval_episodes: int = Field(32, ge=1, le=MAX_NUM_ENVS, description="episodes per evaluation (the policy acting alone)")
    checkpoint_every: int = Field(50_000, ge=1, description="env steps between checkpoints (the final step is always saved)")
    record_steps: bool = Field(True, description="write a row per env step (phi, guidance, action, reward, ...)")
    record_flush: int = Field(8192, ge=1, description="step rows per stored block (a run's per-rollout blocks are merged into blocks of this size)")
    score_states: int = Field(10_000, ge=1, le=1_000_000, description="recent training states kept to score the final teacher (tau)")
    threads: int = Field(1, ge=1, le=1024, description="torch CPU threads")
    eval_actions: Literal["sample", "greedy"] = Field("sample", json_schema_extra=ADDED_LATER, description="evaluation actions: sample from the masked policy, or greedy = argmax of the masked logits")
    stop_at: int | None = Field(None, ge=1, json_schema_extra=EXECUTION,
                                description="stop training at this env step, before train.steps: the run is a prefix of the "
                                            "full one (every schedule keeps train.steps as its horizon); not part of the run "
                                            "identity, so `ebtl resume RUN --stop-at N` (or a study with a larger stop_at) "
                                            "continues the same run")
    population: int = Field(1, ge=1, le=256, json_schema_extra=EXECUTION, description="seeds seed, seed+1, ... trained in one process in lockstep, their network work batched (each its own run; not part of the run identity)")

    @property
    def budget(self) -> int:
        """The env steps this run trains: ``stop_at`` when set (a prefix), else ``steps``."""
        return self.steps if self.stop_at is None else min(self.stop_at, self.steps)


class EnergyConfig(_Section):
    temperature: float = Field(1.0, ge=1e-3, le=1e3, description="T in phi = T logsumexp(f/T)")
    masked: bool = Field(False, description="phi over valid actions only: not supported (tau's stored scores are unmasked); phi uses the raw logits")
    regularize: bool = Field(False, description="train the teacher with the energy loss (Liu et al. 2020)")
    weight: float = Field(0.1, ge=0, le=1e4, description="lambda in L_RL + lambda L_energy")
    m_in: float = Field(10.0, description="in-distribution margin")
    m_out: float = Field(15.0, description="out-of-distribution margin")
    in_frames: int = Field(3000, ge=1, le=1_000_000, description="in-distribution set: the teacher's most recent frames")
    ood_episodes: int = Field(100, ge=1, le=100_000, description="OOD set: random-policy episodes in ood_env")
    ood_env: dict[str, Any] | None = Field(None, description="overrides of `env` that build the OOD env (the target task)")
    batch: int = Field(128, ge=1, description="ID and OOD states sampled per minibatch for the energy loss")

    @field_validator("masked")
    @classmethod
    def _unmasked_only(cls, masked: bool) -> bool:
        # A teacher's stored scores (tau's quantile, the OOD set) and its energy loss are over all
        # actions: the states are kept without their masks, so a masked phi would meet an unmasked tau.
        if masked:
            raise ValueError("true is not supported: tau and the stored energy scores are computed over all "
                             "actions (the kept states carry no action masks); leave energy.masked false")
        return masked


#: flat keys of the first release's ``transfer:`` section -> the method sections that own them now
LEGACY_TRANSFER_KEYS = {"q": ("ebtl",), "delta0": ("ebtl", "aa"), "decay_fraction": ("ebtl", "aa"),
                        "freeze_trunk": ("finetune",)}


def migrate_legacy_transfer(data: dict, warn: bool = True) -> dict:
    """Move the first release's flat keys (``transfer.q``, ``delta0``, ``decay_fraction``,
    ``freeze_trunk``) into the method sections that own them (``transfer.ebtl.q`` ...), with a
    deprecation warning. A flat key wins over the section (``--set transfer.q=0.5`` on a recipe
    with ``transfer.ebtl`` must not be ignored)."""
    flat = {k: data[k] for k in LEGACY_TRANSFER_KEYS if k in data}
    if not flat:
        return data
    out = {k: v for k, v in data.items() if k not in flat}
    for key, value in flat.items():
        for section in LEGACY_TRANSFER_KEYS[key]:
            sec = out.get(section)
            sec = dict(sec) if isinstance(sec, dict) else {}
            sec[key] = value
            out[section] = sec
    if warn:
        moved = ", ".join(f"transfer.{k} -> transfer.{LEGACY_TRANSFER_KEYS[k][0]}.{k}" for k in flat)
        warnings.warn(f"deprecated recipe keys ({moved}); the flat keys go in the next release", DeprecationWarning,
                      stacklevel=2)
    return out


class TransferConfig(_Section):
    """``transfer:``: which method, which teacher, and the method's own section ``transfer.<method>``
    (validated by that method's ``Config``). Sections of other methods may be present (so one
    recipe serves every ``--method``); they are validated too, but the resolved recipe keeps only
    the active method's, so a run's identity does not depend on settings it never used."""

    method: str = Field("ebtl", description="a registered transfer method (`ebtl transfer --help` lists them)")
    teacher: str | None = Field(None, description="teacher run id or name (the CLI's --teacher wins)")
    teacher_step: int | None = Field(None, ge=0, description="teacher checkpoint step (None: the final one)")
    teacher_envs: list[str] | None = Field(None, description="source tasks a teacher must come from: canonical env names or shell patterns (None: any); --allow-teacher-mismatch overrides")
    options: Any = Field(None, exclude=True, description="the active method's section, validated")

    @model_validator(mode="before")
    @classmethod
    def _sections(cls, data: Any):
        from ebtl_core.methods import methods
        if not isinstance(data, dict):
            return data
        data = dict(data)
        stored = data.pop("_stored", False)
        data = migrate_legacy_transfer(data, warn=not stored)
        registered = methods()
        method = data.get("method", "ebtl")
        if method not in registered:
            raise _Nested(f"'transfer.method': unknown method {method!r}{did_you_mean(method, registered)}; "
                          f"accepted: {', '.join(registered)}")
        common = {k: data[k] for k in ("method", "teacher", "teacher_step", "teacher_envs") if k in data}
        unknown = [k for k in data if k not in common and k not in registered]
        if unknown:
            hint = did_you_mean(unknown[0], [*cls.model_fields.keys() - {"options"}, *registered], n=1)
            raise _Nested(f"unknown key 'transfer.{unknown[0]}'{hint.replace(chr(39), chr(39) + 'transfer.', 1)} "
                          f"(a transfer section holds method, teacher, teacher_step, teacher_envs and one section "
                          f"per method: {', '.join(registered)})")
        for name, cls_ in registered.items():
            if name in data:
                section = _validate_section(cls_.Config, data[name], f"transfer.{name}")
                if name == method:
                    common["options"] = section
        if "options" not in common:
            common["options"] = _validate_section(registered[method].Config, {}, f"transfer.{method}")
        return common

    @field_validator("teacher", mode="before")
    @classmethod
    def _teacher_ref(cls, v):
        return str(v) if isinstance(v, int) else v

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        out = handler(self)
        out[self.method] = self.options.model_dump(mode="json")
        return out


class Recipe(_Section):
    kind: Literal["teacher", "transfer"] = Field(description="teacher: PPO on a source task; transfer: a student on a target task")
    name: str | None = Field(None, json_schema_extra=LABEL, description="base name of runs made from this recipe (not part of their identity)")
    seed: int = Field(0, ge=0, lt=SEED_LIMIT, description="seed of everything (envs, networks, guidance draws); below 2**32")
    env: EnvConfig
    model: ModelConfig = ModelConfig()
    ppo: PPOConfig = PPOConfig()
    train: TrainConfig = TrainConfig()
    energy: EnergyConfig = EnergyConfig()
    transfer: TransferConfig | None = None

    @model_validator(mode="after")
    def _consistent(self):
        n = self.env.num_envs
        if n > MAX_NUM_ENVS:
            raise ValueError(f"env.num_envs ({n}) is more than {MAX_NUM_ENVS:,} copies in one process; use fewer")
        if self.ppo.batch_size % n:
            raise ValueError(f"ppo.batch_size ({self.ppo.batch_size}) must be a multiple of env.num_envs ({n})")
        if self.ppo.minibatch_size > self.ppo.batch_size:
            raise ValueError(f"ppo.minibatch_size ({self.ppo.minibatch_size}) must not exceed ppo.batch_size ({self.ppo.batch_size})")
        if self.kind == "transfer" and self.transfer is None:
            raise ValueError("a transfer recipe needs a `transfer:` section")
        if self.train.stop_at is not None and self.train.stop_at > self.train.steps:
            raise ValueError(f"train.stop_at ({self.train.stop_at:,}) is past train.steps ({self.train.steps:,}): "
                             f"stop_at ends a run early; raise train.steps for a longer run")
        if self.energy.ood_env:
            try:
                ood_env_config(self)
            except ValidationError as exc:
                err = exc.errors()[0]
                loc = ".".join(str(p) for p in err["loc"])
                raise ValueError(f"energy.ood_env.{loc}: {err['msg']}") from None
        return self

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)

    def hash(self) -> str:
        """Run identity: the resolved recipe, less the keys added later that hold their default, the
        execution keys and the recipe's name."""
        return hashlib.sha256(yaml.safe_dump(identity_dump(self), sort_keys=False).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def marked_keys(family: str | None) -> tuple[dict[str, Any], frozenset[str]]:
    """The dotted keys of the ADDED_LATER fields (with their defaults) and of the EXECUTION fields of
    a recipe whose env is of ``family``. A recipe stored before an added-later key existed lacks it: it held the
    default, and that is how analysis reads it; execution keys never make two runs different."""
    import typing
    from ebtl_core.envs import FAMILIES
    defaults: dict[str, Any] = {}
    execution: set[str] = set()

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, info in model.model_fields.items():
            extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
            if extra.get("added_later"):
                defaults[prefix + name] = info.get_default(call_default_factory=True)
            if extra.get("execution"):
                execution.add(prefix + name)
            for sub in (info.annotation, *typing.get_args(info.annotation)):
                if isinstance(sub, type) and issubclass(sub, BaseModel):
                    walk(sub, f"{prefix}{name}.")

    walk(Recipe, "")
    if family in FAMILIES:
        walk(FAMILIES[family].config, "env.")
    return defaults, frozenset(execution)


# ---------------------------------------------------------------- loading and composition

def deep_merge(base: dict, over: dict) -> dict:
    """Merge ``over`` into a copy of ``base``; mappings merge key by key, anything else is replaced."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


#: input limits (docs/database.md, "Input limits"): a recipe or study file larger than this is refused
#: unread, and one whose values, aliases (``*name``) expanded, hold more than MAX_YAML_NODES nodes is
#: refused before anything copies, validates or prints it (a 1 KB alias bomb expands to gigabytes)
MAX_YAML_BYTES = 1 << 20
MAX_YAML_NODES = 100_000
#: a value quoted in an error message is cut to about this many characters
MAX_SHOWN = 80


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (PyYAML keeps the last one
    silently); merge keys (``<<: *base``) still override as YAML says."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    if key in seen:
                        raise _DuplicateKey(key, seen[key], line)
                    seen[key] = line
                except TypeError:   # an unhashable key: construct_mapping itself refuses it
                    continue
        return super().construct_mapping(node, deep)


class _DuplicateKey(Exception):
    def __init__(self, key, first: int, again: int):
        super().__init__(key)
        self.key, self.first, self.again = key, first, again


def shown(value: Any, limit: int = MAX_SHOWN) -> str:
    """``repr(value)`` for an error message, bounded: nested containers and long strings are cut
    (``reprlib``, which never expands more than it prints), and the result is at most ~``limit``
    characters."""
    import reprlib
    r = reprlib.Repr()
    r.maxlevel, r.maxdict, r.maxlist, r.maxtuple, r.maxset = 3, 4, 6, 6, 6
    r.maxstring, r.maxother, r.maxlong = limit, limit, 40
    text = r.repr(value)
    return text if len(text) <= limit + 3 else text[:limit] + "..."


def _expanded_nodes(value: Any, limit: int) -> int:
    """How many nodes ``value`` has with every shared object (a YAML alias) counted each time it is
    used, as copying, validating or printing it would meet them; counting stops past ``limit``."""
    sizes: dict[int, int] = {}

    def size(v: Any) -> int:
        if not isinstance(v, (dict, list)):
            return 1
        known = sizes.get(id(v))
        if known is not None:
            return known
        sizes[id(v)] = limit + 1   # a cycle (a recursive alias) is as big as it gets
        children = list(v.items()) if isinstance(v, dict) else [(None, x) for x in v]
        total = 1
        for k, x in children:
            total += size(x) + (1 if k is not None else 0)
            if total > limit:
                break
        sizes[id(v)] = total
        return total
    return size(value)


def load_yaml_text(text: str, where: str) -> Any:
    """YAML text (a file's, an override's value) as Python values, within the input limits: a key
    given twice, more than MAX_YAML_NODES expanded nodes or malformed YAML is one RecipeError line
    naming ``where``."""
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as exc:
        raise RecipeError(f"{where}: key {shown(exc.key)} is given twice (lines {exc.first} and {exc.again}); "
                          f"keep one") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise RecipeError(f"malformed YAML in {where}{at}: {problem}") from None
    except RecursionError:
        raise RecipeError(f"{where}: nested too deeply to read") from None
    if _expanded_nodes(data, MAX_YAML_NODES) > MAX_YAML_NODES:
        raise RecipeError(f"{where}: holds more than {MAX_YAML_NODES:,} values once its aliases (*name) are "
                          f"expanded; a recipe or study is far smaller (an alias bomb?)")
    return data


def read_yaml_file(path: Path, what: str = "recipe") -> Any:
    """A recipe or study file read within the input limits: at most MAX_YAML_BYTES, UTF-8 text, then
    ``load_yaml_text``; every way of failing is one RecipeError line."""
    try:
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            raise RecipeError(f"{path}: {size:,} bytes is too large for a {what} file (the limit is "
                              f"{MAX_YAML_BYTES:,} bytes)")
        with open(path, "rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)
    except OSError as exc:
        raise RecipeError(f"cannot read {what} file {path}: {exc.strerror or exc}") from None
    if len(raw) > MAX_YAML_BYTES:   # grew while it was read, or not a regular file
        raise RecipeError(f"{path}: more than {MAX_YAML_BYTES:,} bytes is too large for a {what} file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise RecipeError(f"{path} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}); save it "
                          f"as UTF-8") from None
    return load_yaml_text(text, str(path))


#: recipe files already read, by (path, mtime, size): a study validates every grid cell from the same
#: few files, and parsing them again per cell was most of its planning time
_READ: dict[tuple, dict] = {}


def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise RecipeError(f"recipe file not found: {path}")
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _READ:
        data = read_yaml_file(path, "recipe")
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise RecipeError(f"{path}: a recipe must be a mapping of sections, got {type(data).__name__}")
        if len(_READ) > 256:
            _READ.clear()
        _READ[key] = data
    return copy.deepcopy(_READ[key])


def resolved(path: str | Path) -> Path:
    """``path`` made absolute with its symlinks followed; a symlink loop is one RecipeError line."""
    try:
        return Path(path).resolve()
    except (RuntimeError, OSError) as exc:  # RuntimeError: "Symlink loop from ..." (Python 3.11)
        raise RecipeError(f"cannot follow {path}: {exc}") from None


def load_raw(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """Read a recipe and everything it ``extends:`` (a path or list of paths, relative to the file)."""
    path = resolved(path)
    if path in _seen:
        raise RecipeError(f"recipe cycle: {' -> '.join(str(p) for p in (*_seen, path))}")
    data = _read_yaml(path)
    parents = data.pop("extends", None) or []
    if isinstance(parents, str):
        parents = [parents]
    if not isinstance(parents, list) or not all(isinstance(p, str) for p in parents):
        raise RecipeError(f"{path}: `extends` must be a path or a list of paths")
    merged: dict = {}
    for parent in parents:
        target = path.parent / parent
        if not target.is_file():
            near = {p.stem: p.name for p in target.parent.glob("*.yaml")} if target.parent.is_dir() else {}
            hint = did_you_mean(Path(parent).stem, near, n=1)   # by stem: '.yaml' alone is no likeness
            for stem, name in near.items():
                hint = hint.replace(f"'{stem}'", f"'{name}'")
            raise RecipeError(f"{path}: `extends: {parent}`: no such file {target}{hint}")
        merged = deep_merge(merged, load_raw(target, (*_seen, path)))
    return deep_merge(merged, data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``ppo.lr=0.001`` -> (["ppo", "lr"], 0.001); the value is read as YAML (numbers, bools, lists, null)."""
    if "=" not in text:
        raise RecipeError(f"override {text!r} must look like key.path=value (e.g. ppo.lr=0.001)")
    key, _, raw = text.partition("=")
    parts = key.strip().split(".")
    if not all(parts):
        raise RecipeError(f"override {text!r} has an empty key segment")
    try:
        value = load_yaml_text(raw, f"override {key.strip()}") if raw.strip() else None
    except RecipeError as exc:
        if "malformed YAML" not in str(exc):
            raise
        value = raw   # not YAML: the text itself
    return parts, value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        node = data
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise RecipeError(f"override {text!r}: {part!r} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return data


def _fields_at(model: type[BaseModel] | None, path: tuple) -> list[str]:
    """The keys a recipe section accepts: the fields of the model reached from ``model`` along ``path``
    (an Optional / union field: its model), or [] where that is not a model."""
    import typing
    for part in path:
        info = model.model_fields.get(str(part)) if model is not None else None
        if info is None:
            return []
        subs = [t for t in (info.annotation, *typing.get_args(info.annotation)) if isinstance(t, type) and issubclass(t, BaseModel)]
        model = subs[0] if subs else None
    return [n for n, f in model.model_fields.items() if not f.exclude] if model is not None else []


def _describe(error: dict, model: type[BaseModel] | None = None, skip: int = 0) -> str:
    """One line for a validation error; ``model``: the model validated (``skip``: the leading parts of
    the key path above it), whose fields an unknown key is matched against (did you mean ...?)."""
    nested = (error.get("ctx") or {}).get("error")
    if isinstance(nested, _Nested):
        return str(nested)
    loc = ".".join(str(p) for p in error["loc"])
    kind, msg = error["type"], error["msg"]
    if kind == "extra_forbidden":
        parent = tuple(error["loc"][:-1])
        hint = did_you_mean(error["loc"][-1], _fields_at(model, parent[skip:]), n=1)
        prefix = ".".join(str(p) for p in parent)
        return f"unknown key '{loc}'" + (hint.replace("'", f"'{prefix}.", 1) if hint and prefix else hint)
    if kind == "literal_error":
        return f"'{loc}': {msg.lower()}, got {shown(error.get('input'))}"
    if kind == "missing":
        return f"missing required key '{loc}'"
    if kind == "union_tag_invalid":
        return f"'{loc}.family': {msg.split(':', 1)[-1].strip()}"
    return f"'{loc}': {msg.removeprefix('Value error, ')}, got {shown(error.get('input'))}" if loc else msg.removeprefix("Value error, ")


def validate(data: dict, source: str = "recipe") -> Recipe:
    try:
        return Recipe.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        first = _describe(errors[0], Recipe)
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise RecipeError(f"{source}: {first}{more}") from None


def load_recipe(path: str | Path, overrides: list[str] | None = None) -> Recipe:
    """A recipe file, or a shipped recipe by name (``minigrid/demo``; ``ebtl_core.shipped``), resolved
    and validated; ``overrides`` are ``--set`` texts."""
    data = apply_overrides(load_raw(shipped.resolve(path, "recipe")), overrides or [])
    return validate(data, str(path))


def ood_env_config(recipe: "Recipe"):
    """The env of the teacher's OOD set: the run's env with ``energy.ood_env`` applied."""
    return type(recipe.env).model_validate({**recipe.env.model_dump(), **(recipe.energy.ood_env or {})})


def stored_recipe(run: dict) -> Recipe:
    """The resolved recipe a run stored (old flat transfer keys are read without a warning)."""
    data = yaml.safe_load(run["recipe_text"])
    if isinstance(data, dict) and isinstance(data.get("transfer"), dict):
        data["transfer"] = {**data["transfer"], "_stored": True}
    return validate(data, f"recipe of run {run['id']}")


def env_label(env: BaseModel) -> str:
    """The canonical name of an env config (see ``ebtl_core.envs.env_label``)."""
    from ebtl_core.envs import env_label as label
    return label(env)
