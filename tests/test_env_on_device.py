"""Training with the env on the device (``Runner(env_on_device=True)``, the default off the CPU): the
native four-rooms engine on torch tensors (FourRoomsTorch), the rollout on them, the records copied
out once per rollout. On CPU tensors every row must equal the numpy engine's: the same teacher (with
the energy loss and phi records), the same transfer, through time limits, episodes, checkpoints and a
resume. Only the CUDA test needs a GPU (skipped here without one)."""
from pathlib import Path

import pytest
import torch

from ebtl_core.population import Population
from ebtl_core.recipe import load_recipe
from ebtl_core.runner import Runner
from ebtl_core.runs import create_run, load_teacher, new_teacher, new_transfer
from ebtl_core.store import Store
from test_population import assert_same_rows, rows

ROOT = Path(__file__).resolve().parents[1]
MG = ROOT / "recipes/minigrid"
# short episodes (time limits cut many: the final-observation bootstrap runs), records on
TINY = ["train.steps=1024", "train.eval_every=512", "train.eval_episodes=4", "train.checkpoint_every=512",
        "train.record_steps=true", "env.max_steps=20"]


def _train(store, tmp_path, recipe_path, overrides, on_device, name, teacher=None, stop_at=None):
    recipe = load_recipe(recipe_path, overrides)
    if recipe.kind == "teacher":
        job = new_teacher(store, recipe, name=name)
    else:
        recipe = load_recipe(recipe_path, overrides + [f"transfer.teacher={teacher}"])
        job = new_transfer(store, recipe, name=name)
    runner = Runner(job.recipe, store, job.run_id, tmp_path / "art", "cpu", job.teacher, env_on_device=on_device)
    if stop_at is not None:  # a stop request after the update that reaches stop_at: checkpoint, then out
        runner.on_progress = lambda p: setattr(runner, "stop_requested", p.step >= stop_at)
        with pytest.raises(KeyboardInterrupt):
            runner.run()
        runner = Runner(job.recipe, store, job.run_id, tmp_path / "art", "cpu", job.teacher, env_on_device=on_device)
        runner.run(resume=True)
    else:
        runner.run()
    if on_device:
        assert isinstance(runner.cursor.obs, torch.Tensor), "the env did not run on torch tensors"
    else:
        assert not isinstance(runner.cursor.obs, torch.Tensor)
    return job.run_id


@pytest.mark.parametrize("task, teacher_recipe", [
    ("alt_goal", "teacher_energy.yaml"),   # the energy loss, phi of its own states recorded
    ("locked_room", "teacher.yaml"),       # keys, doors, pickup/drop/toggle
])
def test_a_teacher_on_device_records_the_numpy_engines_rows(tmp_path, task, teacher_recipe):
    store = Store.open(f"sqlite:///{tmp_path / 'd.db'}")
    extra = ["energy.ood_episodes=4", "energy.in_frames=300"] if "energy" in teacher_recipe else []
    path = MG / task / teacher_recipe
    host = _train(store, tmp_path, path, TINY + extra, False, "host")
    dev = _train(store, tmp_path, path, TINY + extra, True, "device")
    a, b = rows(store, host), rows(store, dev)
    assert len(a["steps"]) == 1024 and a["steps"]["done"].sum() > 20 and len(a["checkpoints"]) == 2
    assert_same_rows(a, b)


@pytest.mark.parametrize("method", ["ebtl", "jsrl"])
def test_a_transfer_on_device_records_the_numpy_engines_rows_and_resumes_to_them(tmp_path, method):
    store = Store.open(f"sqlite:///{tmp_path / 'd.db'}")
    _train(store, tmp_path, MG / "alt_goal/teacher_energy.yaml", TINY + ["energy.ood_episodes=4", "energy.in_frames=300"],
           False, "teacher")
    over = TINY + [f"transfer.method={method}"]
    host = _train(store, tmp_path, MG / "alt_goal/transfer.yaml", over, False, "host", teacher="teacher")
    dev = _train(store, tmp_path, MG / "alt_goal/transfer.yaml", over, True, "device", teacher="teacher")
    resumed = _train(store, tmp_path, MG / "alt_goal/transfer.yaml", over, True, "resumed", teacher="teacher", stop_at=512)
    a = rows(store, host)
    assert a["steps"]["guided"].any()
    assert_same_rows(a, rows(store, dev))
    assert_same_rows(a, rows(store, resumed))


def test_a_population_on_device_records_the_numpy_populations_rows(tmp_path):
    store = Store.open(f"sqlite:///{tmp_path / 'd.db'}")
    runs = {}
    for on_device in (False, True):
        members = []
        for seed in (0, 1):
            recipe = load_recipe(MG / "locked_room/teacher.yaml", TINY + [f"seed={seed}"])
            run_id = create_run(store, recipe, name=f"{on_device}-{seed}", recipe_path=None, command=None)
            members.append(Runner(recipe, store, run_id, tmp_path / "art", "cpu", env_on_device=on_device))
        Population(members).run()
        assert isinstance(members[0].cursor.obs, torch.Tensor) == on_device
        runs[on_device] = [m.run_id for m in members]
    for host, dev in zip(runs[False], runs[True]):
        assert_same_rows(rows(store, host), rows(store, dev))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_a_teacher_trains_with_its_env_on_the_gpu(tmp_path):  # pragma: no cover - no GPU in CI
    store = Store.open(f"sqlite:///{tmp_path / 'd.db'}")
    recipe = load_recipe(MG / "alt_goal/teacher.yaml", TINY)
    job = new_teacher(store, recipe, name="gpu")
    runner = Runner(job.recipe, store, job.run_id, tmp_path / "art", "cuda", None)
    runner.run()
    assert runner.cursor.obs.device.type == "cuda"
    assert len(store.steps(job.run_id)) == 1024 and store.get_run(job.run_id)["status"] == "finished"
    load_teacher(store, job.run_id, device="cuda")  # the checkpoint loads back onto the device
