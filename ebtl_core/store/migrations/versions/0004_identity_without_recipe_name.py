"""runs.recipe_hash without the recipe's name: a run's identity is its configuration

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15

A data migration; the tables do not change. Until now the recipe hash (``Recipe.hash``, a run's
identity, which studies find runs by) included the recipe's ``name:``, a label for people: two recipe
files that differed only in it made different runs. ``name`` is now a LABEL key, never part of the
hash, and this revision rewrites the stored hash of every run whose stored hash is reproducible from
its stored recipe with the old rule (the recipe's identity dump with its ``name``): such a run gets
``Recipe.hash()`` of that recipe, what a study now plans for it. A run whose stored hash is not
reproducible (a recipe from an older release whose keys were renamed since, a hand-made row) keeps
its hash, so it can never start to stand for a configuration it was not trained with.

Runs at once with every other writer stopped: a process running older ebtl (which refuses this
revision once it is applied, as an unknown one) would still plan by the old hashes. The downgrade
restores the old hashes by the same rule.
"""
import hashlib
from typing import Sequence, Union

import sqlalchemy as sa
import yaml
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0004"
down_revision: Union[str, Sequence[str], None] = "0003"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

RUNS = sa.table("runs", sa.column("id", sa.Integer), sa.column("recipe_text", sa.Text),
                sa.column("recipe_hash", sa.String(128)))


def _digest(dump) -> str:
    return hashlib.sha256(yaml.safe_dump(dump, sort_keys=False).encode()).hexdigest()[:16]


def hashes(recipe) -> tuple[str, str]:
    """(the old hash, with the recipe's name, the new one, without) of a validated Recipe."""
    from ebtl_core.recipe import Recipe, identity_dump
    dump = identity_dump(recipe)
    old = {}
    for key in Recipe.model_fields:   # the old dump: the same keys in field order, name included
        if key == "name":
            old["name"] = recipe.name
        elif key in dump:
            old[key] = dump[key]
    return _digest(old), _digest(dump)


def _rehash(forward: bool) -> None:
    from ebtl_core.recipe import stored_recipe
    conn = op.get_bind()
    for run_id, text, stored in conn.execute(sa.select(RUNS.c.id, RUNS.c.recipe_text, RUNS.c.recipe_hash)).all():
        try:
            old, new = hashes(stored_recipe({"id": run_id, "recipe_text": text}))
        except Exception:  # noqa: BLE001 - not a recipe this ebtl reads: its hash stays as it is
            continue
        before, after = (old, new) if forward else (new, old)
        if stored == before and before != after:
            conn.execute(sa.update(RUNS).where(RUNS.c.id == run_id).values(recipe_hash=after))


def upgrade() -> None:
    _rehash(forward=True)


def downgrade() -> None:
    _rehash(forward=False)
