"""What the tests share: the repository's root and the tiny training budgets that end-to-end tests pass
to the CLI (``from conftest import tiny``; the tests folder is on ``sys.path`` for every test module).

A tiny run trains a few hundred steps with a few evaluation episodes: enough for every table a run
writes to hold rows, short enough for the suite. ``tiny()`` gives the CLI arguments; each test module
names its own budget with it (``TINY = tiny(768, checkpoint_every=512)``), so the arguments a test
passes are the ones it always passed. tests/test_golden.py keeps its own literal budgets: its recorded
numbers depend on them.
"""
from __future__ import annotations

import signal
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# A shell starts a background job (`cmd &`, `nohup ... &`) with SIGINT ignored, and an ignored signal
# stays ignored across exec: the CLI subprocesses the tests Ctrl-C would never see it (a Python
# started with SIGINT ignored installs no KeyboardInterrupt handler). Restore it for the suite.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

#: what makes an Overcooked run tiny: 4 copies, one 400-step batch a rollout, one epoch
OVERCOOKED_TINY = ("env.num_envs=4", "ppo.batch_size=400", "ppo.minibatch_size=200", "ppo.epochs=1")


def tiny(steps: int = 512, *, eval_episodes: int = 4, eval_every: int | None = 256, checkpoint_every: int | None = None,
         record_steps: bool = False, overcooked: bool = False) -> list[str]:
    """CLI arguments of a tiny run: ``--steps N`` and ``--set`` overrides, in this order: the Overcooked
    settings (``overcooked``), train.eval_episodes, train.eval_every (None: the recipe's),
    train.checkpoint_every (None: the recipe's), train.record_steps=true (``record_steps``)."""
    sets = [*(OVERCOOKED_TINY if overcooked else ()), f"train.eval_episodes={eval_episodes}"]
    if eval_every is not None:
        sets.append(f"train.eval_every={eval_every}")
    if checkpoint_every is not None:
        sets.append(f"train.checkpoint_every={checkpoint_every}")
    if record_steps:
        sets.append("train.record_steps=true")
    return ["--steps", str(steps), *[arg for s in sets for arg in ("--set", s)]]


#: the most common budget: 512 steps, 4 evaluation episodes every 256 steps
TINY = tiny()
