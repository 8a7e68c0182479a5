"""`ebtl render`: a checkpoint's policy played out in its env, as PNG frames or an animated GIF."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from _tiny_runs import STUDENT_NAME, TEACHER_NAME, ebtl, tiny_db  # noqa: F401 - the fixture


def _error_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert "Traceback" not in res.output
    return lines[0]


def test_render_writes_one_png_per_state_of_the_episode(tiny_db, tmp_path):
    url, _ = tiny_db
    out = tmp_path / "frames"
    res = ebtl("render", TEACHER_NAME, "--out", out, "--db", url)
    assert res.exit_code == 0, res.output
    frames = sorted(out.glob("ep1-t*.png"))
    # MiniGrid: the state before every action and the episode's last state (an episode is <= 100 steps)
    assert 2 <= len(frames) <= 101
    assert [f.name for f in frames] == [f"ep1-t{t:04d}.png" for t in range(len(frames))]
    sizes = {Image.open(f).size for f in frames}
    assert len(sizes) == 1
    w, h = sizes.pop()
    assert w >= 200 and h > w   # the grid picture (9 cells of 32 px) and a caption strip under it
    first = np.asarray(Image.open(frames[0]).convert("RGB")).reshape(-1, 3)
    assert len(np.unique(first, axis=0)) > 3   # a picture, not a blank
    assert f"wrote {len(frames)} PNG frames" in res.output and "checkpoint step 512" in res.output


def test_render_gif_of_two_episodes_and_a_named_checkpoint(tiny_db, tmp_path):
    url, _ = tiny_db
    gif = tmp_path / "student.gif"
    res = ebtl("render", STUDENT_NAME, "--step", "512", "--episodes", "2", "--actions", "greedy", "--out", gif, "--db", url)
    assert res.exit_code == 0, res.output
    im = Image.open(gif)
    assert im.format == "GIF" and im.is_animated and im.n_frames >= 4
    assert "2 episodes" in res.output and f"({im.n_frames} frames)" in res.output
    # the same rollout again gives the same frames (seeded resets and draws)
    res = ebtl("render", STUDENT_NAME, "--episodes", "2", "--actions", "greedy", "--out", gif, "--force", "--db", url)
    assert res.exit_code == 0 and f"({im.n_frames} frames)" in res.output


def test_render_frames_are_reproducible_and_sample_by_seed(tiny_db):
    from ebtl_core.render import rollout
    from ebtl_core.store import Store
    url, _ = tiny_db
    with Store.open(url, readonly=True) as store:
        a = rollout(store, STUDENT_NAME, seed=3)
        b = rollout(store, STUDENT_NAME, seed=3)
    assert a.mode == "rgb" and a.note is None
    assert [f.action for f in a.frames] == [f.action for f in b.frames]
    assert all((fa.rgb == fb.rgb).all() for fa, fb in zip(a.frames, b.frames))
    assert a.frames[-1].action is None and a.frames[0].action_name in ("left", "right", "forward", "pickup", "drop", "toggle", "done")


@pytest.fixture(scope="module")
def overcooked_db(tmp_path_factory):
    """A tiny Overcooked teacher 'oc' (8-step episodes)."""
    url = f"sqlite:///{tmp_path_factory.mktemp('oc') / 'oc.db'}"
    res = ebtl("teacher", "train", "overcooked/simple/teacher_o", "--steps", "64", "--set", "env.num_envs=2",
               "--set", "env.episode_length=8", "--set", "ppo.batch_size=64", "--set", "ppo.minibatch_size=32",
               "--set", "ppo.epochs=1", "--set", "train.eval_episodes=1", "--set", "energy.ood_episodes=1",
               "--set", "train.score_states=64", "--name", "oc", "--db", url)
    assert res.exit_code == 0, res.output
    return url


def test_render_overcooked_frames(overcooked_db, tmp_path):
    """Overcooked renders RGB too (flat colours); its gymnasium view has already drawn the next episode
    after the last step, so the frames are the states the policy acted in."""
    url = overcooked_db
    out = tmp_path / "oc-frames"
    res = ebtl("render", "oc", "--out", out, "--db", url)
    assert res.exit_code == 0, res.output
    frames = sorted(out.glob("*.png"))
    assert len(frames) == 8
    assert min(Image.open(frames[0]).size) >= 100


def test_an_env_without_rgb_pictures_gives_text_frames_and_no_gif(overcooked_db, tmp_path, monkeypatch):
    """What an env family cannot draw is said: without render_mode 'rgb_array' the frames are its text
    pictures (.txt), with a note, and a GIF is refused in one line."""
    from ebtl_core.envs.overcooked.gym_env import OvercookedGymEnv
    monkeypatch.setattr(OvercookedGymEnv, "metadata", {"render_modes": ["ansi"], "render_fps": 8})
    out = tmp_path / "text"
    res = ebtl("render", "oc", "--out", out, "--db", overcooked_db)
    assert res.exit_code == 0, res.output
    assert "note: env family 'overcooked' has no RGB rendering" in res.output and "8 text frames" in res.output
    first = (out / "ep1-t0000.txt").read_text()
    assert "recipe: onion soup" in first and "t=0  return 0.00  next: " in first
    assert "renders text only" in _error_line(ebtl("render", "oc", "--out", tmp_path / "x.gif", "--db", overcooked_db))


def test_render_refuses_bad_input_in_one_line(tiny_db, tmp_path):
    url, _ = tiny_db
    assert "no checkpoint at step 7; it has 512" in _error_line(ebtl("render", STUDENT_NAME, "--step", "7", "--out", tmp_path / "a.gif", "--db", url))
    assert "ending in .gif" in _error_line(ebtl("render", STUDENT_NAME, "--out", tmp_path / "a.png", "--db", url))
    assert "no run 'nope'" in _error_line(ebtl("render", "nope", "--out", tmp_path / "a.gif", "--db", url))
    assert "sample or greedy" in _error_line(ebtl("render", STUDENT_NAME, "--actions", "best", "--out", tmp_path / "a.gif", "--db", url))
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("x")
    assert "not empty" in _error_line(ebtl("render", STUDENT_NAME, "--out", full, "--db", url))
    gif = tmp_path / "b.gif"
    gif.write_bytes(b"GIF89a")
    assert "--force" in _error_line(ebtl("render", STUDENT_NAME, "--out", gif, "--db", url))
    assert "no database at" in _error_line(ebtl("render", STUDENT_NAME, "--out", tmp_path / "c.gif", "--db", tmp_path / "none.db"))


def test_render_refuses_a_checkpoint_whose_file_changed(tiny_db, tmp_path):
    """Loaded as training loads: the file must match its recorded sha256 (and is read tensors-only)."""
    from ebtl_core.store import Store
    url, _ = tiny_db
    with Store.open(url, readonly=True) as store:
        path = store.latest_checkpoint(store.get_run(STUDENT_NAME)["id"])["path"]
    original = open(path, "rb").read()
    try:
        with open(path, "ab") as f:
            f.write(b"tampered")
        line = _error_line(ebtl("render", STUDENT_NAME, "--out", tmp_path / "t.gif", "--db", url))
        assert "sha256" in line
    finally:
        open(path, "wb").write(original)
