"""The Overcooked recipe suite (recipes/overcooked/) is consistent with the paper and with itself.

tests/test_recipe.py already checks that every shipped recipe validates; here: each transfer setup
has a teacher recipe whose network fits the student (same observation shape, same action count,
same architecture), the familiar labels of the target are the teacher's recipes, the energy variant's
OOD set is the target kitchen, and the numbers are the paper's appendix tables.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ebtl_core.envs import make_env
from ebtl_core.envs.overcooked import INGREDIENTS, obs_size, obs_slices
from ebtl_core.nets import build_actor_critic
from ebtl_core.recipe import Recipe, load_recipe

ROOT = Path(__file__).resolve().parents[1]
OC = ROOT / "recipes" / "overcooked"

OTF = ["onion", "tomato", "fish"]
OT = ["onion", "tomato"]
TF = ["tomato", "fish"]

# (layout, transfer file, teacher file, target ingredients, target recipes, familiar recipes,
#  student steps, target shaping horizon, q, paper's teacher checkpoint = teacher train.steps)
SETUPS = [
    ("simple", "recipe_2to3", "teacher_ot", OTF, OTF, OT, 20_000_000, 25_000_000, 0.5, 19_008_000),
    ("simple", "recipe_1to3", "teacher_o", OTF, OTF, ["onion"], 20_000_000, 25_000_000, 0.5, 9_004_800),
    ("simple", "layout_2to2", "teacher_rl_ot", TF, TF, OT, 12_000_000, 10_000_000, 0.2, 12_000_000),
    ("ring", "recipe_2to3", "teacher_ot", OTF, OTF, OT, 35_000_000, 30_000_000, 0.5, 2_400_000),
    ("ring", "recipe_1to3", "teacher_o", OTF, OTF, ["onion"], 35_000_000, 30_000_000, 0.5, 10_003_200),
    ("ring", "layout_2to2", "teacher_rl_ot", TF, TF, OT, 20_000_000, 15_000_000, 0.2, 18_000_000),
]
# teacher file -> (ingredients, recipes, shaping horizon by layout)
TEACHERS = {
    "teacher_o": (OTF, ["onion"], {"simple": 8_000_000, "ring": 10_000_000}),
    "teacher_ot": (OTF, OT, {"simple": 15_000_000, "ring": 20_000_000}),
    "teacher_rl_ot": (OT, OT, {"simple": 10_000_000, "ring": 15_000_000}),
}
LR = {"simple": 0.001, "ring": 0.0006}
IDS = [f"{s[0]}/{s[1]}" for s in SETUPS]


def build_net(recipe: Recipe, obs_shape, num_actions):
    """As ebtl_core.runner.build_net (not imported: the runner pulls in torchrl, seconds of import)."""
    m = recipe.model
    return build_actor_critic(m.arch, tuple(obs_shape), num_actions, m.hidden, tuple(m.trunk_hidden))


def load(layout: str, stem: str) -> Recipe:
    return load_recipe(OC / layout / f"{stem}.yaml")


def all_recipes() -> list[Path]:
    return sorted(p for p in OC.rglob("*.yaml") if not p.name.startswith("_"))


def test_the_suite_is_complete():
    names = {str(p.relative_to(OC)) for p in all_recipes()}
    expected = {f"{layout}/{stem}.yaml" for layout in ("simple", "ring")
                for stem in ("recipe_2to3", "recipe_1to3", "layout_2to2",
                             *TEACHERS, *(f"{t}_energy" for t in TEACHERS))}
    assert names == expected


@pytest.mark.parametrize("path", all_recipes(), ids=lambda p: str(p.relative_to(OC)))
def test_shared_hyperparameters_are_the_appendix_table(path):
    r = load_recipe(path)
    p = r.ppo
    assert (p.gamma, p.gae_lambda, p.clip_epsilon, p.vf_clip, p.vf_coef, p.entropy_coef) == (0.99, 0.6, 0.2, 10.0, 0.5, 0.1)
    assert (p.batch_size, p.minibatch_size, p.epochs, p.normalize_advantage) == (9600, 1600, 8, False)
    assert r.env.family == "overcooked" and r.env.num_envs == 24 and r.env.cook_time == 20
    assert p.lr == LR[r.env.layout] and path.parent.name == r.env.layout
    assert (r.energy.m_in, r.energy.m_out) == (12.0, 14.0)
    assert r.model.arch == "overcooked"
    # an evaluation is eval_episodes x 400 forward-only steps: under 10% of the training frames
    # between two evaluations, which are 9 forward/backward passes each (docs/overcooked.md)
    assert r.train.eval_episodes * r.env.episode_length <= 0.1 * r.train.eval_every
    # JSRL's curriculum needs >= stages x patience evaluations to hand the whole episode over
    assert r.train.steps // r.train.eval_every >= 20 or r.kind == "teacher"


@pytest.mark.parametrize("layout", ["simple", "ring"])
@pytest.mark.parametrize("stem", list(TEACHERS))
def test_teacher_recipes(layout, stem):
    ingredients, recipes, horizons = TEACHERS[stem]
    plain, energy = load(layout, stem), load(layout, f"{stem}_energy")
    for r in (plain, energy):
        assert r.kind == "teacher" and r.transfer is None
        assert (r.env.ingredients, r.env.recipes, r.env.source_recipes) == (ingredients, recipes, None)
        assert r.env.shaping_horizon == horizons[layout]
    assert not plain.energy.regularize and energy.energy.regularize
    # the energy variant differs only in the energy loss (and its name)
    a, b = plain.model_dump(), energy.model_dump()
    for d in (a, b):
        d.pop("name")
        d["energy"].pop("regularize")
    assert a == b


@pytest.mark.parametrize("setup", SETUPS, ids=IDS)
def test_transfer_setup_matches_its_teacher(setup):
    layout, stem, teacher_stem, ingredients, recipes, familiar, steps, shaping, q, ckpt = setup
    student = load(layout, stem)
    assert student.kind == "transfer" and student.transfer.method == "ebtl"
    env = student.env
    assert (env.layout, env.ingredients, env.recipes, env.source_recipes) == (layout, ingredients, recipes, familiar)
    assert env.shaping_horizon == shaping and student.train.steps == steps
    assert student.transfer.options.q == q and student.transfer.teacher_step is None
    for teacher in (load(layout, teacher_stem), load(layout, f"{teacher_stem}_energy")):
        # the familiar label of the target is "the active recipe is one the teacher cooked"
        assert teacher.env.recipes == env.source_recipes
        # the shipped teacher budget ends at the paper's selected checkpoint (teacher_step null = final)
        assert teacher.train.steps == ckpt and ckpt % teacher.ppo.batch_size == 0
        # the energy loss's OOD set is drawn in the student's kitchen
        ood = teacher.env.model_copy(update=teacher.energy.ood_env or {})
        assert (ood.ingredients, ood.recipes) == (env.ingredients, env.recipes)
        # the teacher's network fits the student: same observation, actions and architecture
        t_env, s_env = make_env(teacher.env, 0, num_envs=1), make_env(env, 0, num_envs=1)
        assert t_env.obs_shape == s_env.obs_shape == (obs_size(layout),)
        assert t_env.num_actions == s_env.num_actions
        t_net = build_net(teacher, t_env.obs_shape, t_env.num_actions)
        s_net = build_net(student, s_env.obs_shape, s_env.num_actions)
        s_net.load_state_dict(t_net.state_dict())  # what fine-tuning does; raises on any mismatch
        assert teacher.model == student.model


@pytest.mark.parametrize("setup", SETUPS, ids=IDS)
def test_familiar_label_is_the_active_recipe_in_the_source_recipes(setup):
    layout, stem, teacher_stem, *_ = setup
    student, teacher = load(layout, stem), load(layout, teacher_stem)
    recipe = obs_slices(layout)["recipe"]
    rng = np.random.default_rng(0)
    env = make_env(student.env, seed=1, num_envs=64)
    obs, info = env.reset(seed=1)
    seen = []
    for _ in range(5):
        active = np.array(INGREDIENTS)[obs[:, recipe].argmax(1)]
        assert set(active) <= set(student.env.recipes)
        np.testing.assert_array_equal(info["familiar"], np.isin(active, student.env.source_recipes))
        seen.append(info["familiar"])
        obs, _, _, _, info = env.step(rng.integers(0, env.num_actions, env.num_envs))
    seen = np.concatenate(seen)
    assert seen.any() and not seen.all()  # both kinds of state occur in every target
    # in the teacher's own task every state is familiar
    t_env = make_env(teacher.env, seed=1, num_envs=64)
    _, t_info = t_env.reset(seed=1)
    assert t_info["familiar"].all()


@pytest.mark.parametrize("layout", ["simple", "ring"])
def test_overcooked_trunk_features_are_where_the_stations_are(layout):
    """model.arch 'overcooked': the offsets to each station and the faced cell, checked against the env."""
    import torch
    from ebtl_core.envs.overcooked import DIRECTIONS, STATION_NAMES, get_layout

    r = load(layout, "recipe_2to3")
    assert r.model.arch == "overcooked"
    env = make_env(r.env, seed=2, num_envs=32)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=2)
    net = build_net(r, env.obs_shape, env.num_actions)
    lay = get_layout(layout)
    scale = max(lay.height, lay.width)
    deltas = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1)}
    faced_seen = 0
    for _ in range(30):
        feats = net.trunk.relational(torch.as_tensor(obs)).numpy()
        for i in range(env.num_envs):
            s = env.copy_state(i)
            (ar, ac) = s["agent"]
            offsets, present = feats[i, :14].reshape(7, 2) * scale, feats[i, 14:21]
            for k, name in enumerate(STATION_NAMES):  # channels 0..5: the six stations
                if name in s["stations"]:
                    sr, sc = s["stations"][name]
                    np.testing.assert_allclose(offsets[k], (sr - ar, sc - ac), atol=1e-5)
                    assert present[k] == 1
                else:
                    assert present[k] == 0 and not offsets[k].any()
            dr, dc = deltas[s["facing"]]
            cell = (ar + dr, ac + dc)
            faced, faces = feats[i, 21:28], feats[i, 28]
            assert faces == (cell in lay.counters)
            if cell in lay.counters:
                q = lay.counters.index(cell)
                np.testing.assert_array_equal(faced, obs[i, obs_slices(layout)["counters"]][7 * q:7 * q + 7])
                faced_seen += int(faced.any())
            else:
                assert not faced.any()
        obs, *_ = env.step(rng.integers(0, env.num_actions, env.num_envs))
    assert faced_seen > 0
    assert DIRECTIONS == tuple(deltas)


def test_setup_names_and_their_order_by_covariate_shift():
    """The setups figure's columns: the paper's names, ordered Recipe 2→3, 1→3, Recipe+Layout 2→2 per room."""
    from ebtl_core.envs.overcooked.family import FAMILY
    targets = [name for name, fields in FAMILY.tasks.items() if fields.get("source_recipes")]
    named = sorted((FAMILY.setup(name) for name in targets), key=lambda s: (s[0], s[2]))
    assert [(room, name) for room, name, _ in named] == [
        (room, name) for room in ("Ring Room", "Simple Room") for name in ("Recipe 2→3", "Recipe 1→3", "Recipe+Layout 2→2")]
    assert FAMILY.setup("overcooked-simple-O")[2] == ()   # a teacher's task is no setup
