from pathlib import Path

import pytest

import yaml

from ebtl_core.recipe import RecipeError, apply_overrides, deep_merge, load_recipe, parse_override, validate

ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_deep_merge_later_wins_and_merges_sections():
    base = {"ppo": {"lr": 1, "gamma": 0.9}, "env": {"family": "minigrid"}}
    over = {"ppo": {"lr": 2}, "seed": 3}
    assert deep_merge(base, over) == {"ppo": {"lr": 2, "gamma": 0.9}, "env": {"family": "minigrid"}, "seed": 3}
    assert base["ppo"]["lr"] == 1  # no aliasing


def test_overrides_parse_yaml_values():
    assert parse_override("ppo.lr=0.001") == (["ppo", "lr"], 0.001)
    assert parse_override("train.record_steps=false") == (["train", "record_steps"], False)
    assert parse_override("env.start_rooms=[1,2]") == (["env", "start_rooms"], [1, 2])
    assert apply_overrides({"a": {"b": 1}}, ["a.c=2", "d.e=x"]) == {"a": {"b": 1, "c": 2}, "d": {"e": "x"}}
    with pytest.raises(RecipeError, match="key.path=value"):
        parse_override("ppo.lr")
    with pytest.raises(RecipeError, match="is a value, not a section"):
        apply_overrides({"seed": 1}, ["seed.x=2"])


def test_extends_chain_and_overrides(tmp_path):
    write(tmp_path, "base.yaml", "env: {family: minigrid, task: alt_goal}\nppo: {lr: 0.01, gamma: 0.5}\n")
    child = write(tmp_path, "child.yaml", "extends: base.yaml\nkind: teacher\nppo: {lr: 0.02}\n")
    r = load_recipe(child, ["ppo.gamma=0.7", "seed=4"])
    assert (r.ppo.lr, r.ppo.gamma, r.seed, r.env.task) == (0.02, 0.7, 4, "alt_goal")


@pytest.mark.parametrize("text, message", [
    ("kind: teacher\nenv: {family: minigrid, task: alt_goal}\nppo: {lrr: 1}\n", "unknown key 'ppo.lrr'"),
    ("kind: teacher\nenv: {family: minigrid, task: alt_goal}\nppo: {lr: fast}\n", "'ppo.lr'"),
    ("kind: teacher\nenv: {family: minigrid, task: alt_goal}\nppo: {gamma: 1.5}\n", "'ppo.gamma': input should be less than or equal to 1"),
    ("kind: teacher\nenv: {family: minigrid, task: maze}\n", "'env.task'"),
    ("kind: teacher\nenv: {family: atari}\n", "'env.family'"),
    ("kind: student\nenv: {family: minigrid, task: alt_goal}\n", "'kind'"),
    ("kind: teacher\n", "missing required key 'env'"),
    ("kind: teacher\nenv: {family: minigrid, task: alt_goal, num_envs: 7}\n", "multiple of env.num_envs"),
    ("kind: transfer\nenv: {family: minigrid, task: alt_goal}\ntransfer: {q: 3}\n", "q must be in [0, 1] or -1"),
    ("kind: transfer\nenv: {family: minigrid, task: alt_goal}\ntransfer: {method: magic}\n", "'transfer.method'"),
    # tau's stored scores are unmasked: a masked phi would be gated against another scale
    ("kind: teacher\nenv: {family: minigrid, task: alt_goal}\nenergy: {masked: true}\n", "'energy.masked': true is not supported"),
])
def test_bad_recipes_give_one_line_errors_naming_the_key(tmp_path, text, message):
    p = write(tmp_path, "bad.yaml", text)
    with pytest.raises(RecipeError) as info:
        load_recipe(p)
    assert message.lower() in str(info.value).lower()
    assert "\n" not in str(info.value)


def test_malformed_yaml_missing_file_and_cycles(tmp_path):
    p = write(tmp_path, "broken.yaml", "kind: teacher\nenv: {family: [\n")
    with pytest.raises(RecipeError, match="malformed YAML .* line"):
        load_recipe(p)
    with pytest.raises(RecipeError, match="not found"):
        load_recipe(tmp_path / "nope.yaml")
    write(tmp_path, "a.yaml", "extends: b.yaml\n")
    write(tmp_path, "b.yaml", "extends: a.yaml\n")
    with pytest.raises(RecipeError, match="cycle"):
        load_recipe(tmp_path / "a.yaml")
    p = write(tmp_path, "list.yaml", "- 1\n- 2\n")
    with pytest.raises(RecipeError, match="mapping"):
        load_recipe(p)


@pytest.mark.parametrize("path", sorted(str(p.relative_to(ROOT)) for p in (ROOT / "recipes").rglob("*.yaml")
                                        if not p.name.startswith("_")))
def test_shipped_recipes_validate(path):
    r = load_recipe(ROOT / path)
    assert r.to_yaml()
    assert r.hash() == load_recipe(ROOT / path).hash()


def test_resolved_recipe_round_trips():
    import yaml
    from ebtl_core.recipe import validate
    r = load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
    again = validate(yaml.safe_load(r.to_yaml()))
    assert again == r and again.hash() == r.hash()


def test_bad_ood_env_is_refused_at_load_time(tmp_path):
    p = write(tmp_path, "t.yaml", "kind: teacher\nenv: {family: minigrid, task: alt_goal}\n"
                                  "energy: {regularize: true, ood_env: {variant: sideways}}\n")
    with pytest.raises(RecipeError, match="energy.ood_env.variant"):
        load_recipe(p)


TRANSFER = Path(__file__).resolve().parents[1] / "recipes/minigrid/alt_goal/transfer.yaml"


def test_each_method_owns_its_section_and_only_the_active_one_is_resolved():
    ebtl = load_recipe(TRANSFER)
    assert ebtl.transfer.options.q == 0.2 and "jsrl:" not in ebtl.to_yaml() and "  ebtl:" in ebtl.to_yaml()
    jsrl = load_recipe(TRANSFER, ["transfer.method=jsrl", "transfer.jsrl.h0=7"])
    assert jsrl.transfer.options.h0 == 7 and "ebtl:" not in jsrl.to_yaml()
    # a setting the run never uses does not change its identity
    assert load_recipe(TRANSFER, ["transfer.ksrl.weight0=3"]).hash() == ebtl.hash()
    assert load_recipe(TRANSFER, ["transfer.ebtl.q=0.5"]).hash() != ebtl.hash()
    # the resolved recipe reads back to the same recipe
    from ebtl_core.recipe import stored_recipe
    assert stored_recipe({"id": 1, "recipe_text": jsrl.to_yaml()}).hash() == jsrl.hash()


def test_first_release_flat_transfer_keys_still_work_with_a_deprecation_warning():
    import warnings
    old = {"kind": "transfer", "env": {"family": "minigrid", "task": "alt_goal", "variant": "target"},
           "transfer": {"method": "ebtl", "q": 0.4, "delta0": 0.9, "freeze_trunk": False}}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = validate(old)
    assert r.transfer.options.q == 0.4 and r.transfer.options.delta0 == 0.9
    assert any("transfer.q -> transfer.ebtl.q" in str(w.message) for w in caught)
    ft = validate({**old, "transfer": {**old["transfer"], "method": "finetune"}})
    assert ft.transfer.options.freeze_trunk is False
    # a stored recipe of the first release reads back silently
    from ebtl_core.recipe import stored_recipe
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert stored_recipe({"id": 3, "recipe_text": yaml.safe_dump(old)}).transfer.options.q == 0.4


@pytest.mark.parametrize("override,key", [
    ("ppo.lr=.inf", "ppo.lr"), ("ppo.clip_epsilon=.inf", "ppo.clip_epsilon"), ("energy.weight=.inf", "energy.weight"),
    ("energy.temperature=.inf", "energy.temperature"), ("energy.m_in=.nan", "energy.m_in"),
    ("energy.temperature=1.0e-300", "energy.temperature"), ("transfer.ebtl.q=.nan", "transfer.ebtl.q"),
    ("transfer.q=3", "transfer.ebtl.q"), ("env.num_envs=4000000", "env.num_envs"),
])
def test_non_finite_and_absurd_values_are_refused_naming_the_key(override, key):
    with pytest.raises(RecipeError) as err:
        load_recipe(TRANSFER, [override])
    msg = str(err.value)
    assert key in msg and "\n" not in msg and "method=" not in msg   # names the key, not the whole section


def test_python_yaml_tags_are_refused_in_one_line(tmp_path):
    evil = tmp_path / "evil.yaml"
    evil.write_text(f"extends: {TRANSFER}\nseed: !!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(RecipeError, match="malformed YAML"):
        load_recipe(evil)


def test_keys_added_later_stay_out_of_the_hash_at_their_default(monkeypatch):
    """A knob added after runs exist must not change their identity at its default (studies find
    them), and must change it when set."""
    from pydantic import Field, create_model
    from ebtl_core import recipe as rmod
    base = rmod.load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
    before = base.hash()
    Extended = create_model("PPOExtended", __base__=rmod.PPOConfig,
                            new_knob=(int, Field(3, json_schema_extra=rmod.ADDED_LATER)))
    RecipeX = create_model("RecipeX", __base__=rmod.Recipe, ppo=(Extended, Extended()))
    data = base.model_dump(mode="json")
    with_default = RecipeX.model_validate(data)
    assert "new_knob" in with_default.to_yaml()          # the stored recipe still shows it
    assert with_default.hash() == before
    changed = RecipeX.model_validate({**data, "ppo": {**data["ppo"], "new_knob": 4}})
    assert changed.hash() != before
