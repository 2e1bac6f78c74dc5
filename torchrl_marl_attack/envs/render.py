"""Pictures of a battle: one frame as a matplotlib Axes, an RGB array, a PNG or a GIF.

Everything here draws on :class:`matplotlib.figure.Figure` objects with the Agg
canvas and never touches ``pyplot``'s global state, so it runs headless and from
several threads at once.

What a frame shows, for one battle of a batched :class:`~torchrl_marl_attack.envs.battle.Battle`:

* the field (``battle.map.size``) with a light 2-unit grid, its border where in view;
* each live unit as a circle of its footprint radius, allies blue and enemies red,
  with the first letter of its unit type (``S`` stalker, ``Z`` zealot, ``M`` marine);
* a bar above each live unit: hit points in green then shields in cyan, over grey
  for what has been lost (fractions of the unit's full hit points + shields);
* the last step's attacks (``battle.fired_at``) as thin lines from attacker to
  target in the attacker's colour, with a dot at the target's end;
* dead units as a small faded ``x`` where they fell;
* optionally the attacked agent (``victim``, an ally index) in a black square.

Units are small against a 32 x 32 field, so by default the view frames the units
(``view="units"``); ``view="field"`` shows the whole field and a tuple
``(x0, x1, y0, y1)`` any window. :class:`BattleRecorder` uses one window for every
frame of a GIF, the one that frames the units over the whole recording.

Example:
    >>> import torch
    >>> from torchrl_marl_attack.envs.battle import Battle, BattleConfig
    >>> from torchrl_marl_attack.envs.render import BattleRecorder, render_frame, save_png
    >>> battle = Battle("2s3z", batch_size=1, seed=0, config=BattleConfig(scripted_allies=True))
    >>> battle.reset()
    >>> recorder = BattleRecorder(battle, victim=0)
    >>> for _ in range(30):
    ...     _ = battle.step(torch.zeros(1, battle.n_agents, dtype=torch.long))
    ...     recorder.capture()
    >>> render_frame(battle, victim=0).shape
    (544, 512, 3)
    >>> recorder.save_gif("outputs/battle.gif", fps=5)      # doctest: +SKIP
    >>> save_png(battle, "outputs/last_frame.png", victim=0)  # doctest: +SKIP
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle
from matplotlib.ticker import MultipleLocator

__all__ = ["draw_battle", "render_frame", "save_png", "BattleRecorder", "default_title"]

ALLY_COLOUR = "#1f5fd1"
ENEMY_COLOUR = "#d62728"
HEALTH_COLOUR = "#2ca02c"
SHIELD_COLOUR = "#17becf"
BAR_BACKGROUND = "#a0a0a0"
FIELD_COLOUR = "#f4f1e8"
OUTSIDE_COLOUR = "#d9d9d9"
FIGSIZE = (6.4, 6.8)  # inches: 512 x 544 pixels at the default 80 dpi
_AXES_RECT = (0.06, 0.04, 0.92, 0.86)  # room for tick labels, title and legend

_BAR_HEIGHT = 0.22    # map units
_BAR_GAP = 0.15       # between the top of a unit and its bar
_BAR_MIN_WIDTH = 1.2  # map units, so that small units still get a readable bar
_VIEW_PAD = 1.6       # map units around the units in the "units" view
_VIEW_MIN = 8.0       # smallest side of the "units" view, map units


@dataclass(frozen=True)
class _Snapshot:
    """What a frame needs from one battle, copied to numpy at one moment."""

    map_name: str
    size: tuple[float, float]
    unit_types: tuple[str, ...]
    n_agents: int
    pos: np.ndarray
    health: np.ndarray
    shield: np.ndarray
    max_health: np.ndarray
    max_shield: np.ndarray
    alive: np.ndarray
    radius: np.ndarray
    fired_at: np.ndarray
    type_index: np.ndarray
    steps: int

    @property
    def n_units(self) -> int:
        return len(self.radius)

    def title(self) -> str:
        A = self.n_agents
        return (f"{self.map_name}  step {self.steps}  "
                f"allies alive {int(self.alive[:A].sum())}/{A}  "
                f"enemies alive {int(self.alive[A:].sum())}/{self.n_units - A}")


def _check_indices(battle, env_index: int, victim: int | None) -> int:
    if isinstance(env_index, bool) or not isinstance(env_index, (int, np.integer)) \
            or not 0 <= int(env_index) < battle.batch_size:
        raise IndexError(f"env_index must be an integer in [0, {battle.batch_size}), got {env_index!r}")
    if victim is not None and (isinstance(victim, bool) or not isinstance(victim, (int, np.integer))
                               or not 0 <= int(victim) < battle.n_agents):
        raise ValueError(f"victim must be an ally index in [0, {battle.n_agents}) or None, got {victim!r}")
    return int(env_index)


def _snapshot(battle, env_index: int) -> _Snapshot:
    def get(t):
        return t.detach().cpu().numpy().copy()

    e = env_index
    return _Snapshot(
        map_name=battle.map.name, size=tuple(float(v) for v in battle.map.size),
        unit_types=tuple(battle.map.unit_types), n_agents=battle.n_agents,
        pos=get(battle.pos[e]).astype(float), health=get(battle.health[e]), shield=get(battle.shield[e]),
        max_health=get(battle.max_health), max_shield=get(battle.max_shield),
        alive=get(battle.alive[e]).astype(bool), radius=get(battle.radius), fired_at=get(battle.fired_at[e]),
        type_index=get(battle.type_index), steps=int(battle.steps[e]),
    )


def default_title(battle, env_index: int = 0) -> str:
    """``"{map}  step {t}  allies alive a/n  enemies alive e/m"`` for battle ``env_index``."""
    return _snapshot(battle, _check_indices(battle, env_index, None)).title()


def _units_view(snapshots, aspect: float = 1.0) -> tuple[float, float, float, float]:
    """A window ``(x0, x1, y0, y1)`` framing every unit of ``snapshots``, within the field.

    ``aspect`` is the window's height / width.
    """
    pos = np.concatenate([s.pos for s in snapshots])
    radius = np.concatenate([s.radius for s in snapshots])
    width, height = snapshots[0].size
    lo = (pos - radius[:, None]).min(0) - _VIEW_PAD
    hi = (pos + radius[:, None]).max(0) + _VIEW_PAD
    hi[1] += 0.6  # the bars above the top units
    lo[1] -= 0.5  # the victim label below
    side_w = max(hi[0] - lo[0], (hi[1] - lo[1]) / aspect, _VIEW_MIN)
    side_h = side_w * aspect
    margin = 0.03 * max(width, height)
    centre = (lo + hi) / 2
    window = []
    for c, side, full in ((centre[0], side_w, width), (centre[1], side_h, height)):
        if side >= full + 2 * margin:  # the whole field fits: centre it
            window.append((full / 2 - side / 2, full / 2 + side / 2))
        else:  # slide the window inside the field (plus margin)
            a = min(max(c - side / 2, -margin), full + margin - side)
            window.append((a, a + side))
    return window[0][0], window[0][1], window[1][0], window[1][1]


def _resolve_view(view, snapshots, aspect: float = 1.0):
    if isinstance(view, str):
        if view == "units":
            return _units_view(snapshots, aspect)
        if view == "field":
            width, height = snapshots[0].size
            margin = 0.03 * max(width, height)
            return -margin, width + margin, -margin, height + margin
        raise ValueError(f"view must be 'units', 'field' or (x0, x1, y0, y1), got {view!r}")
    try:
        x0, x1, y0, y1 = (float(v) for v in view)
    except (TypeError, ValueError):
        raise ValueError(f"view must be 'units', 'field' or (x0, x1, y0, y1), got {view!r}") from None
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"view (x0, x1, y0, y1) needs x1 > x0 and y1 > y0, got {view!r}")
    return x0, x1, y0, y1


def _bar_heights(s: _Snapshot) -> np.ndarray:
    """Bottom edge of each live unit's bar, [U]: just above the unit, raised where it
    would overlap the bar of a unit drawn before it (units may stand on each other)."""
    placed: list[tuple[float, float, float]] = []  # (x0, x1, y)
    out = np.zeros(s.n_units)
    for u in np.flatnonzero(s.alive):
        x, y = s.pos[u]
        r = float(s.radius[u])
        half = max(2 * r, _BAR_MIN_WIDTH) / 2
        by = y + r + _BAR_GAP
        moved = True
        while moved:
            moved = False
            for px0, px1, py in placed:
                if x - half < px1 and x + half > px0 and abs(by - py) < _BAR_HEIGHT + 0.05:
                    by = py + _BAR_HEIGHT + 0.08
                    moved = True
        placed.append((x - half, x + half, by))
        out[u] = by
    return out


def _stacks(s: _Snapshot) -> list[tuple[int, int]]:
    """(first unit, size) of each group of 2+ live same-team units whose centres nearly coincide."""
    left = [int(u) for u in np.flatnonzero(s.alive)]
    groups = []
    while left:
        lead = left.pop(0)
        team = lead < s.n_agents
        close = [v for v in left if (v < s.n_agents) == team
                 and np.hypot(*(s.pos[v] - s.pos[lead])) < 0.5 * min(s.radius[v], s.radius[lead])]
        left = [v for v in left if v not in close]
        if close:
            groups.append((lead, 1 + len(close)))
    return groups


def _draw(s: _Snapshot, ax: Axes, victim: int | None, title: str | None, window) -> Axes:
    """Draws snapshot ``s`` on ``ax`` over ``window`` = (x0, x1, y0, y1).

    Patches go in with ``add_artist``: the limits are set here, and ``add_patch``'s
    update of the data limits costs more than the rest of the drawing.
    """
    ax.clear()
    A, U = s.n_agents, s.n_units
    width, height = s.size
    colours = [ALLY_COLOUR if u < A else ENEMY_COLOUR for u in range(U)]
    x0, x1, y0, y1 = window

    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_facecolor(OUTSIDE_COLOUR)
    ax.add_artist(Rectangle((0, 0), width, height, facecolor=FIELD_COLOUR, edgecolor="#444444",
                           linewidth=1.5, zorder=0))
    step = 2.0 if max(x1 - x0, y1 - y0) <= 24 else 4.0
    ax.xaxis.set_major_locator(MultipleLocator(step))
    ax.yaxis.set_major_locator(MultipleLocator(step))
    ax.tick_params(labelsize=7, length=2, colors="#555555")
    ax.grid(True, color="#ddd8c8", linewidth=0.6, zorder=0.5)
    ax.set_axisbelow(True)
    for spine in ax.spines.values():
        spine.set_color("#888888")

    # Sizes follow the scale of the window: points per map unit on this Axes.
    fig = ax.figure
    box = ax.get_position()
    px_w = box.width * fig.get_figwidth() * fig.dpi / (x1 - x0)
    px_h = box.height * fig.get_figheight() * fig.dpi / (y1 - y0)
    pt_per_unit = min(px_w, px_h) * 72.0 / fig.dpi

    pos, alive = s.pos, s.alive
    # the last step's attacks: attacker's edge to target's edge, a dot at the target
    for u in range(U):
        t = int(s.fired_at[u])
        if t < 0 or t >= U:
            continue
        a, b = pos[u], pos[t]
        d = float(np.hypot(*(b - a)))
        ra, rb = float(s.radius[u]), float(s.radius[t])
        if d > ra + rb:
            direction = (b - a) / d
            a, b = a + direction * ra * 0.8, b - direction * rb
        else:  # touching (melee) or overlapping: meet halfway
            b = (a + b) / 2
        ax.plot([a[0], b[0]], [a[1], b[1]], color=colours[u], linewidth=1.4, alpha=0.9, zorder=3,
                solid_capstyle="round")
        ax.plot([b[0]], [b[1]], marker="o", markersize=float(np.clip(0.2 * pt_per_unit, 2.5, 6.0)),
                color=colours[u], markeredgecolor="white", markeredgewidth=0.6, zorder=4.5)

    bar_y = _bar_heights(s)
    for u in range(U):
        x, y = pos[u]
        r = float(s.radius[u])
        if not alive[u]:
            ax.plot([x], [y], marker="x", markersize=float(np.clip(1.2 * r * pt_per_unit, 3.0, 14.0)),
                    color=colours[u], alpha=0.4, markeredgewidth=1.5, zorder=1)
            continue
        ax.add_artist(Circle((x, y), r, facecolor=colours[u], edgecolor="black", linewidth=0.7,
                            alpha=0.9, zorder=2))
        letter = s.unit_types[int(s.type_index[u])][:1].upper()
        ax.text(x, y, letter, ha="center", va="center_baseline", color="white", fontweight="bold",
                fontsize=float(np.clip(1.1 * r * pt_per_unit, 4.0, 16.0)), zorder=4)
        # bar: health then shield, over grey, as fractions of the unit's full pool
        pool = float(s.max_health[u] + s.max_shield[u])
        bar_w = max(2 * r, _BAR_MIN_WIDTH)
        bx, by = x - bar_w / 2, bar_y[u]
        h_frac = float(s.health[u]) / pool if pool > 0 else 0.0
        s_frac = float(s.shield[u]) / pool if pool > 0 else 0.0
        ax.add_artist(Rectangle((bx, by), bar_w, _BAR_HEIGHT, facecolor=BAR_BACKGROUND,
                               edgecolor="none", zorder=5))
        ax.add_artist(Rectangle((bx, by), bar_w * h_frac, _BAR_HEIGHT, facecolor=HEALTH_COLOUR,
                               edgecolor="none", zorder=5.1))
        ax.add_artist(Rectangle((bx + bar_w * h_frac, by), bar_w * s_frac, _BAR_HEIGHT,
                               facecolor=SHIELD_COLOUR, edgecolor="none", zorder=5.1))
        ax.add_artist(Rectangle((bx, by), bar_w, _BAR_HEIGHT, fill=False, edgecolor="#333333",
                               linewidth=0.5, zorder=5.2))

    # units standing on each other (they do not collide): "xN" beside the stack
    for lead, count in _stacks(s):
        x, y = pos[lead]
        r = float(s.radius[lead])
        ax.text(x + r * 0.75, y - r * 0.75, f"\u00d7{count}", ha="left", va="top", color=colours[lead],
                fontweight="bold", fontsize=float(np.clip(0.42 * pt_per_unit, 5.0, 10.0)), zorder=6,
                bbox=dict(boxstyle="round,pad=0.1", facecolor="white", edgecolor="none", alpha=0.75))

    if victim is not None:
        x, y = pos[victim]
        r = float(s.radius[victim])
        half_w = max(r, _BAR_MIN_WIDTH / 2) + 0.15
        top = bar_y[victim] + _BAR_HEIGHT + 0.12 if alive[victim] else y + r + 0.15
        bottom = y - r - 0.15
        ax.add_artist(Rectangle((x - half_w, bottom), 2 * half_w, top - bottom, fill=False, edgecolor="black",
                               linewidth=1.6, zorder=6))
        ax.text(x, bottom - 0.08, "victim", ha="center", va="top", color="black", fontweight="bold",
                fontsize=float(np.clip(0.45 * pt_per_unit, 5.0, 10.0)), zorder=6,
                bbox=dict(boxstyle="round,pad=0.12", facecolor="white", edgecolor="none", alpha=0.8))

    handles = [
        Line2D([], [], marker="o", linestyle="none", color=ALLY_COLOUR, label="allies"),
        Line2D([], [], marker="o", linestyle="none", color=ENEMY_COLOUR, label="enemies"),
        Rectangle((0, 0), 1, 1, facecolor=HEALTH_COLOUR, label="health"),
        Rectangle((0, 0), 1, 1, facecolor=SHIELD_COLOUR, label="shield"),
        Line2D([], [], color="#555555", linewidth=1.4, marker="o", markevery=[1], label="attack"),
        Line2D([], [], marker="x", linestyle="none", color="#555555", alpha=0.5, label="dead"),
    ]
    ax.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=6, fontsize=8,
              frameon=False, handlelength=1.3, columnspacing=1.0, handletextpad=0.4, borderaxespad=0.2)
    ax.set_title(s.title() if title is None else title, fontsize=10, pad=20)
    return ax


def draw_battle(battle, env_index: int = 0, ax: Axes | None = None, victim: int | None = None,
                title: str | None = None, *, view="units") -> Axes:
    """Draws battle ``env_index`` of ``battle`` on ``ax`` (a new Agg figure if None).

    Args:
        battle: a :class:`~torchrl_marl_attack.envs.battle.Battle` (``CombatEnv.battle``).
        env_index: which battle of the batch to draw.
        ax: the Axes to draw on; it is cleared first. None makes a new
            :class:`~matplotlib.figure.Figure` with an Agg canvas.
        victim: an ally index to mark with a black square labelled "victim".
        title: the axes title; defaults to :func:`default_title`.
        view: ``"units"`` (frame the units), ``"field"`` (the whole field) or a
            window ``(x0, x1, y0, y1)`` in map units.

    Returns:
        the Axes drawn on.
    """
    e = _check_indices(battle, env_index, victim)
    if ax is None:
        fig = Figure(figsize=FIGSIZE, dpi=80)
        FigureCanvasAgg(fig)
        ax = fig.add_axes(_AXES_RECT)
    s = _snapshot(battle, e)
    return _draw(s, ax, victim, title, _resolve_view(view, [s], _axes_aspect(ax)))


def _axes_aspect(ax: Axes) -> float:
    """Height / width of ``ax`` on its figure."""
    box = ax.get_position()
    fig = ax.figure
    return (box.height * fig.get_figheight()) / (box.width * fig.get_figwidth())


def _render(snapshots, victim, dpi: int, view) -> list[np.ndarray]:
    """RGB frames of ``snapshots``, all over the window ``view`` resolves to for all of them."""
    fig = Figure(figsize=FIGSIZE, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes(_AXES_RECT)
    window = _resolve_view(view, snapshots, _axes_aspect(ax))
    frames = []
    for snapshot in snapshots:
        _draw(snapshot, ax, victim, None, window)
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return frames


def render_frame(battle, env_index: int = 0, victim: int | None = None, dpi: int = 80, *,
                 view="units") -> np.ndarray:
    """One frame of battle ``env_index`` as an RGB ``uint8`` array ``[H, W, 3]``.

    The size depends only on ``dpi`` (544 x 512 pixels at 80 dpi), so frames stack.
    ``view`` is as in :func:`draw_battle`.
    """
    e = _check_indices(battle, env_index, victim)
    return _render([_snapshot(battle, e)], victim, dpi, view)[0]


def _atomic_write(path, write) -> None:
    """Calls ``write(tmp_path)`` on a temporary file next to ``path``, then renames it over ``path``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.splitext(path)[1], dir=folder)
    os.close(fd)
    try:
        write(tmp)
        # mkstemp makes the file private (0600); give it the usual mode, or the old file's
        os.chmod(tmp, os.stat(path).st_mode & 0o777 if os.path.exists(path) else 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_png(battle, path, env_index: int = 0, victim: int | None = None, *, dpi: int = 80,
             view="units") -> None:
    """Writes one frame of battle ``env_index`` to ``path`` as an RGB PNG, atomically.

    Missing parent folders are created.
    """
    from PIL import Image

    image = Image.fromarray(render_frame(battle, env_index=env_index, victim=victim, dpi=dpi, view=view))
    _atomic_write(path, lambda tmp: image.save(tmp, format="PNG"))


class BattleRecorder:
    """Collects frames of one battle and writes them as an animated GIF.

    Args:
        battle: the battle to film; its state is read at each :meth:`capture`.
        env_index: which battle of the batch.
        victim: an ally index to mark in every frame, or None.
        view: ``"units"`` (default: one window framing the units over the whole
            recording, so the picture does not jump), ``"field"`` or
            ``(x0, x1, y0, y1)``.
        dpi: resolution of the frames (80: 544 x 512 pixels).

    :meth:`capture` copies the battle's state (a few hundred bytes); the pictures
    are drawn when needed (:attr:`frames`, :meth:`save_gif`), all over the same window.
    """

    def __init__(self, battle, env_index: int = 0, victim: int | None = None, *, view="units",
                 dpi: int = 80):
        self.env_index = _check_indices(battle, env_index, victim)
        self.battle = battle
        self.victim = victim
        self.view = view
        self.dpi = dpi
        self._snapshots: list[_Snapshot] = []
        self._frames: list[np.ndarray] | None = None  # drawn on demand, dropped on capture

    def __len__(self) -> int:
        """Number of frames captured."""
        return len(self._snapshots)

    def capture(self) -> None:
        """Appends a frame of the battle as it is now."""
        self._snapshots.append(_snapshot(self.battle, self.env_index))
        self._frames = None

    def clear(self) -> None:
        """Drops every captured frame."""
        self._snapshots.clear()
        self._frames = None

    @property
    def frames(self) -> list[np.ndarray]:
        """The captured frames as RGB ``uint8`` arrays ``[H, W, 3]``, over one common window."""
        if self._frames is None or len(self._frames) != len(self._snapshots):
            self._frames = _render(self._snapshots, self.victim, self.dpi, self.view) if self._snapshots else []
        return list(self._frames)

    def save_gif(self, path, fps: float = 5) -> None:
        """Writes the captured frames to ``path`` as a looping GIF at ``fps``, atomically.

        Pillow merges consecutive identical frames (their durations add up), so
        capture once per step to get one GIF frame per capture.

        Raises:
            ValueError: if no frame was captured or ``fps`` is not positive.
        """
        if not self._snapshots:
            raise ValueError("BattleRecorder.save_gif: no frame was captured; call capture() at least once first")
        if not (isinstance(fps, (int, float)) and fps > 0):
            raise ValueError(f"fps must be a number > 0, got {fps!r}")
        from PIL import Image

        images = [Image.fromarray(f) for f in self.frames]
        duration = max(1, int(round(1000.0 / fps)))
        _atomic_write(path, lambda tmp: images[0].save(
            tmp, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0))
