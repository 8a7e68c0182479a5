"""Probe (not a benchmark): does the Locked Room energy teacher fail to separate familiar from
unfamiliar target states because every target observation shows the two doorway cells that differ
from the source (the door at the Room 2-3 doorway, a wall in the Room 4-1 doorway)?

For each finished Locked Room teacher named: rebuild its fixed OOD set (random-policy target states,
labelled familiar = key carried), score it, then score it again with those two cells set to what
the teacher saw there in its source task (the most common code over its kept training states), and
print the AUROC of phi (familiar vs unfamiliar) both ways. Reads the database only.

    python benchmarks/probes/locked_room_doorways.py --db runs/paper.db RUN [RUN ...]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from ebtl_core.analysis.stats import auroc
from ebtl_core.energy import score_states
from ebtl_core.envs.fourrooms import doorways
from ebtl_core.errors import RunError
from ebtl_core.runs import teacher_checkpoint
from ebtl_core.states import ood_set
from ebtl_core.store import Store, StoreError


def source_code(states: np.ndarray, x: int, y: int) -> np.ndarray:
    """The most common (object, colour, state) code of cell (x, y) over source observations."""
    codes, counts = np.unique(states[:, x, y, :].reshape(-1, states.shape[-1]), axis=0, return_counts=True)
    return codes[counts.argmax()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="teacher run ids or names (Locked Room)")
    ap.add_argument("--db", required=True, help="results database (path or SQLAlchemy URL)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    url = args.db if "://" in args.db else f"sqlite:///{args.db}"
    with Store.open(url, readonly=True) as store:
        print("| teacher | AUROC, OOD set | AUROC, doorway cells as in the source | mean phi: source / familiar / unfamiliar | "
              "the same, doorway cells as in the source | familiar / unfamiliar states |")
        print("|---|---|---|---|---|---|")
        for ref in args.runs:
            ck = teacher_checkpoint(store, ref)
            run, recipe, kept = ck.run, ck.recipe, np.asarray(ck.state["states"])
            states, familiar = ood_set(recipe)
            phi = score_states(ck.net, states, recipe.energy.temperature, "cpu")
            edited = states.copy()
            for key in ("2-3", "4-1"):
                x, y = doorways(recipe.env.room_size)[key]
                edited[:, x, y, :] = source_code(kept, x, y)
            phi_edit = score_states(ck.net, edited, recipe.energy.temperature, "cpu")
            phi_source = score_states(ck.net, kept, recipe.energy.temperature, "cpu")
            means = lambda p: f"{phi_source.mean():.2f} / {p[familiar].mean():.2f} / {p[~familiar].mean():.2f}"
            print(f"| {run['name']} | {auroc(phi[familiar], phi[~familiar]):.3f} | "
                  f"{auroc(phi_edit[familiar], phi_edit[~familiar]):.3f} | {means(phi)} | {means(phi_edit)} | "
                  f"{int(familiar.sum())} / {int((~familiar).sum())} |")


if __name__ == "__main__":
    try:
        main()
    except (RunError, StoreError) as exc:   # a run that is not there, or not a finished teacher
        sys.exit(f"error: {exc}")
