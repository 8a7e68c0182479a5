"""The Overcooked network's first layer, dense against sparse: is the 95%-zero observation worth a
sparse product? (docs/benchmarks.md, "The update against its GEMM floor".)

    .venv/bin/python benchmarks/sparse_first_layer.py                 # Simple Room, 1,600 rows, best of 5
    .venv/bin/python benchmarks/sparse_first_layer.py --layout ring --repeats 9

What one PPO minibatch asks of the first layer: its forward and its weight gradient (the input needs
no gradient), on 1,600 real rows of ``OvercookedTrunk.prepare`` (random-action observations of the
batched kitchen plus the 29 relational features). Three forms, interleaved, one torch thread, CPU
seconds per minibatch, best of ``--repeats`` blocks of ``--calls`` calls:

- ``dense``: ``addmm`` over the whole row, what ``nn.Linear`` runs;
- ``csr``: the raw observation columns as a CSR matrix (``torch.sparse.mm``, converted in every call,
  since a minibatch is a fresh draw of rows) plus ``addmm`` over the 29 dense feature columns;
- ``embedding_bag``: the same split, the sparse part as a weighted ``F.embedding_bag`` sum.
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np

import harness as h


def observations(layout: str, rows: int):
    """``rows`` prepared rows of the default Overcooked network's first layer input."""
    import torch

    from ebtl_core.envs.overcooked import OvercookedConfig, make_batched
    from ebtl_core.nets import OvercookedTrunk
    copies = 24
    env = make_batched(OvercookedConfig(layout=layout, ingredients=["onion", "tomato", "fish"],
                                        recipes=["onion", "tomato", "fish"], num_envs=copies,
                                        shaping_horizon=25_000_000), seed=0)
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    batch = [obs]
    while sum(len(o) for o in batch) < rows:
        batch.append(env.step(rng.integers(0, 6, size=copies))[0])
    raw = torch.as_tensor(np.concatenate(batch)[:rows])
    trunk = OvercookedTrunk(raw.shape[1])
    return trunk.prepare(raw), raw.shape[1]


def forms(x, raw_cols: int, width: int = 256):
    """The three forms of forward + weight gradient, each a no-argument callable."""
    import torch
    import torch.nn.functional as F
    g = torch.Generator().manual_seed(0)
    w = torch.randn(width, x.shape[1], generator=g).mul_(0.05).requires_grad_()
    w_raw = w.detach()[:, :raw_cols].clone().requires_grad_()
    w_feat = w.detach()[:, raw_cols:].clone().requires_grad_()
    b = torch.zeros(width, requires_grad=True)
    grad = torch.randn(x.shape[0], width, generator=g)
    x_raw, x_feat = x[:, :raw_cols].contiguous(), x[:, raw_cols:].contiguous()

    def dense():
        torch.addmm(b, x, w.t()).backward(grad)

    def csr():
        (torch.sparse.mm(x_raw.to_sparse_csr(), w_raw.t()) + torch.addmm(b, x_feat, w_feat.t())).backward(grad)

    def embedding_bag():
        rows, cols = x_raw.nonzero(as_tuple=True)
        offsets = torch.searchsorted(rows, torch.arange(x.shape[0]))
        sparse = F.embedding_bag(cols, w_raw.t(), offsets, mode="sum", per_sample_weights=x_raw[rows, cols])
        (sparse + torch.addmm(b, x_feat, w_feat.t())).backward(grad)

    # the three compute the same numbers (to float rounding): a benchmark of a wrong product is no benchmark
    outs = []
    for name, fn in (("dense", dense), ("csr", csr), ("embedding_bag", embedding_bag)):
        for p in (w, w_raw, w_feat, b):
            p.grad = None
        fn()
        outs.append(torch.cat([w.grad, b.grad[:, None]], 1) if name == "dense"
                    else torch.cat([w_raw.grad, w_feat.grad, b.grad[:, None]], 1))
    for o in outs[1:]:
        torch.testing.assert_close(o, outs[0], rtol=1e-4, atol=1e-4)
    return {"dense": dense, "csr": csr, "embedding_bag": embedding_bag}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--layout", choices=["simple", "ring"], default="simple")
    p.add_argument("--rows", type=int, default=1_600, help="rows per minibatch (the paper's Overcooked: 1,600)")
    p.add_argument("--calls", type=int, default=100, help="calls per timed block")
    p.add_argument("--repeats", type=int, default=5, help="timed blocks per form, interleaved")
    args = p.parse_args()
    import warnings

    import torch
    warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
    torch.set_num_threads(1)
    x, raw_cols = observations(args.layout, args.rows)
    nonzero = float((x[:, :raw_cols] != 0).sum(1).float().mean())
    fns = forms(x, raw_cols)
    best = {name: float("inf") for name in fns}
    for _ in range(args.repeats):
        for name, fn in fns.items():
            for _ in range(5):
                fn()
            t0 = time.process_time()
            for _ in range(args.calls):
                fn()
            best[name] = min(best[name], (time.process_time() - t0) / args.calls)
    print(f"{h.cpu_model()}, torch {torch.__version__}, python {platform.python_version()}, load {h.loadavg()}")
    print(f"{args.layout} room: {args.rows} rows x {x.shape[1]} inputs ({raw_cols} observation columns, "
          f"{nonzero:.1f} non-zero per row), 256 outputs; CPU ms per forward + weight gradient, best of {args.repeats}")
    for name, s in best.items():
        print(f"  {name:<14}{s * 1e3:8.2f} ms   {best['dense'] / s:5.2f}x dense")


if __name__ == "__main__":
    main()
