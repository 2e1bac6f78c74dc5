"""Rendering: frames, PNG and GIF files of a battle (headless, Agg)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from PIL import Image

from torchrl_marl_attack.envs.battle import Battle
from torchrl_marl_attack.envs.render import BattleRecorder, default_title, draw_battle, render_frame, save_png

N_STEPS = 15


def _random_actions(battle: Battle, generator: torch.Generator) -> torch.Tensor:
    mask = battle.action_mask().flatten(0, 1).float()
    return torch.multinomial(mask, 1, generator=generator).view(battle.batch_size, battle.n_agents)


@pytest.fixture(scope="module")
def fought():
    """A seeded 2s3z battle pair stepped with legal random actions, captured each step."""
    torch.manual_seed(0)
    battle = Battle("2s3z", batch_size=2, seed=0)
    battle.reset()
    gen = torch.Generator().manual_seed(0)
    recorder = BattleRecorder(battle, env_index=1, victim=0)
    for _ in range(N_STEPS):
        battle.step(_random_actions(battle, gen))
        recorder.capture()
    return battle, recorder


def _colour_pixels(rgb: np.ndarray):
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    blue = (b > 150) & (b - r > 80) & (b - g > 40)
    red = (r > 150) & (r - g > 80) & (r - b > 80)
    return blue, red


def test_render_frame_shape_dtype(fought):
    battle, _ = fought
    frame = render_frame(battle, env_index=0, victim=1)
    assert frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[:2] == (544, 512)
    assert render_frame(battle, dpi=40).shape[:2] == (272, 256)
    # every view gives the same frame size, so frames stack
    assert render_frame(battle, view="field").shape == frame.shape
    blue, red = _colour_pixels(frame)
    assert blue.sum() > 50 and red.sum() > 50


def test_save_png(fought, tmp_path):
    battle, _ = fought
    path = tmp_path / "sub" / "frame.png"
    save_png(battle, path, env_index=1, victim=0)
    assert path.is_file()
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".tmp-")]  # no temp file left
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.mode == "RGB"
        rgb = np.asarray(image)
    assert rgb.shape == (544, 512, 3)
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 20
    blue, red = _colour_pixels(rgb)
    assert blue.sum() > 50, "no ally (blue) pixels"
    assert red.sum() > 50, "no enemy (red) pixels"
    # overwriting an existing file works (os.replace)
    save_png(battle, path, env_index=0)
    assert path.is_file()


def test_gif_has_one_frame_per_capture(fought, tmp_path):
    _, recorder = fought
    assert len(recorder) == N_STEPS
    path = tmp_path / "battle.gif"
    recorder.save_gif(path, fps=5)
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == N_STEPS
        assert gif.info.get("loop") == 0
        assert gif.info.get("duration") == 200
    frames = recorder.frames
    assert len(frames) == N_STEPS and len({f.shape for f in frames}) == 1


def test_save_gif_without_frames_raises(tmp_path):
    battle = Battle("2s3z", batch_size=1, seed=0)
    battle.reset()
    recorder = BattleRecorder(battle)
    with pytest.raises(ValueError, match="no frame"):
        recorder.save_gif(tmp_path / "empty.gif")
    assert not (tmp_path / "empty.gif").exists()
    recorder.capture()
    with pytest.raises(ValueError, match="fps"):
        recorder.save_gif(tmp_path / "bad.gif", fps=0)


def test_draw_battle_axes_and_title(fought):
    battle, _ = fought
    ax = draw_battle(battle, env_index=1, victim=2)
    title = ax.get_title()
    assert title == default_title(battle, 1)
    assert title.startswith(f"2s3z  step {N_STEPS}  allies alive ")
    assert "enemies alive " in title and title.endswith("/5")
    assert any(t.get_text() == "victim" for t in ax.texts)
    assert draw_battle(battle, title="custom").get_title() == "custom"


def test_bad_arguments(fought):
    battle, _ = fought
    with pytest.raises(IndexError):
        render_frame(battle, env_index=2)
    with pytest.raises(ValueError, match="victim"):
        render_frame(battle, victim=battle.n_agents)  # an enemy index is not a victim
    with pytest.raises(ValueError, match="view"):
        render_frame(battle, view="zoom")


def test_rendering_from_threads(fought):
    battle, _ = fought
    out, errors = [None] * 4, []

    def work(i):
        try:
            out[i] = render_frame(battle, env_index=i % 2)
        except Exception as err:  # pragma: no cover - reported below
            errors.append(err)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert np.array_equal(out[0], out[2]) and np.array_equal(out[1], out[3])
