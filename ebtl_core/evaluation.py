"""Evaluation: the policy acting alone (sampled or greedy actions), one episode per env copy."""
from __future__ import annotations

import numpy as np
import torch

from ebtl_core.envs import make_env
from ebtl_core.nets import ActorCritic, masked_log_probs
from ebtl_core.rollout import sample

#: seed offset of evaluation envs and draws (apart from training and OOD seeds)
EVAL_SEED_OFFSET = 1_000_003
#: ``train.eval_actions``: how an evaluated policy picks its action
EVAL_ACTIONS = ("sample", "greedy")


def act(logits: torch.Tensor, mask: torch.Tensor, actions: str, gen: torch.Generator) -> torch.Tensor:
    """One action per row: drawn from the masked policy (``sample``) or its most likely valid action
    (``greedy``: argmax of the masked logits; ties go to the lowest index, and no draw is taken)."""
    logp = masked_log_probs(logits, mask)
    return logp.argmax(-1) if actions == "greedy" else sample(logp, gen)


def evaluate(net: ActorCritic, env_config, episodes: int, seed: int, device: torch.device, global_step: int = 0,
             teacher: ActorCritic | None = None, guide=None, actions: str = "sample") -> dict:
    """The policy acting alone for exactly one episode in each of ``episodes`` copies, its actions
    sampled or greedy (``actions``, the recipe's ``train.eval_actions``). With ``teacher`` and
    ``guide`` (episode steps -> bool mask), the combined policy: the teacher's action (picked the
    same way) where the mask is true (JSRL's guide for the first h steps), the policy's elsewhere.

    The env's clock is set to ``global_step``, so a decaying reward shaping (Overcooked) pays what
    training pays at that point; ``extra.sparse_return`` holds the undecayed task reward."""
    if actions not in EVAL_ACTIONS:
        raise ValueError(f"evaluation actions must be one of {', '.join(EVAL_ACTIONS)}, got {actions!r}")
    env = make_env(env_config, seed, num_envs=episodes)
    env.set_global_step(global_step)
    gen = torch.Generator().manual_seed(seed)
    obs, info = env.reset(seed=seed)
    finished = np.zeros(episodes, dtype=bool)
    results: dict[str, np.ndarray] = {}
    with torch.no_grad():
        while not finished.all():
            obs_t, mask_t = torch.as_tensor(obs, device=device), torch.tensor(info["action_mask"], device=device)
            logits, _ = net(obs_t)
            action = act(logits, mask_t, actions, gen)
            if guide is not None:
                guided = torch.as_tensor(guide(info["episode_step"]), device=device)
                if guided.any():
                    action = torch.where(guided, act(teacher.logits(obs_t), mask_t, actions, gen), action)
            obs, _, term, trunc, info = env.step(action.cpu().numpy())
            newly = (term | trunc) & ~finished
            for key, values in info["episode"].items():
                results.setdefault(key, np.zeros(episodes))[newly] = values[newly]
            finished |= newly
    env.close()
    out = {"episodes": episodes, "mean_return": float(results["return"].mean()), "std_return": float(results["return"].std())}
    out["success_rate"] = float(results["success"].mean()) if "success" in results else None
    out["extra"] = {k: float(v.mean()) for k, v in results.items() if k not in ("return", "success")}
    return out
