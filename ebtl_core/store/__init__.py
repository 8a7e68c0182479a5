"""The results database (see docs/database.md), a package of small rooms (docs/architecture.md):
``urls`` (where a database and its files are), ``engine`` (connections), ``migrate`` (the schema),
``convert`` (numpy <-> SQL <-> pandas), ``names`` (naming rules), ``liveness`` (owners, heartbeats,
claims), ``blocks`` (the step-block codec) and ``store`` (the :class:`Store`, whose methods live in
``lifecycle``, ``records`` and ``queries``).

    from ebtl_core.store import Store, StoreError, resolve_db_url, default_artifacts_dir

    with Store.open(url) as store:          # url None -> EBTL_DB -> ./ebtl.db; migrates to head
        run_id = store.create_run(kind="teacher", name=..., env=..., seed=0, recipe_text=...,
                                  recipe_hash=..., total_steps=..., unique=True)
        ckpt_dir = store.run_dir(run_id)    # <artifacts base>/<database UUID>/run-<id>
        store.add_steps(run_id, {"global_step": ..., "env_index": ..., ...})
"""

from . import models
from .engine import make_engine
from .errors import StoreError
from .liveness import stale_after_s
from .migrate import DB_DIR, alembic_config
from .names import check_note, check_tag, parse_tag
from .store import Store, default_artifacts_dir
from .urls import artifacts_base_dir, resolve_db_url, sha256_file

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
