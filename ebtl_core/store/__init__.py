"""The results database (see docs/database.md).

    from ebtl_core.store import Store, StoreError, resolve_db_url, default_artifacts_dir

    with Store.open(url) as store:          # url None -> EBTL_DB -> ./ebtl.db; migrates to head
        run_id = store.create_run(kind="teacher", name=..., env=..., seed=0, recipe_text=...,
                                  recipe_hash=..., total_steps=..., unique=True)
        ckpt_dir = store.run_dir(run_id)    # <artifacts base>/<database UUID>/run-<id>
        store.add_steps(run_id, {"global_step": ..., "env_index": ..., ...})
"""

from . import models
from .store import (
    DB_DIR,
    Store,
    StoreError,
    alembic_config,
    artifacts_base_dir,
    check_note,
    check_tag,
    default_artifacts_dir,
    make_engine,
    parse_tag,
    resolve_db_url,
    sha256_file,
    stale_after_s,
)

__all__ = [
    "DB_DIR",
    "Store",
    "StoreError",
    "alembic_config",
    "artifacts_base_dir",
    "check_note",
    "check_tag",
    "default_artifacts_dir",
    "make_engine",
    "models",
    "parse_tag",
    "resolve_db_url",
    "sha256_file",
    "stale_after_s",
]
