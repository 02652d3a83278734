"""Pictures of recorded Maze2D episodes: walls, goal, candidate plans, chosen plans, trajectory.

Axes are D4RL's frame drawn like the maze strings read: q1 (column) to the right, q0 (row)
downwards, so row 0 of the layout is the top line of the picture. Cell (i, j) covers
[i - 0.7, i + 0.3] × [j - 0.7, j + 0.3] (see ctp.envs.maze2d).
"""

from __future__ import annotations

from pathlib import Path

from ctp.envs.registry import get_task
from ctp.errors import CTPError
from ctp.eval.rollout import Recording

_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:red", "tab:brown")


def plot_maze2d(recording: Recording, env_id: str, out_png: Path) -> Path:
    """Draw one recorded episode of a Maze2D task to `out_png` (parents created); returns it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    from ctp.envs.maze2d import CENTER_OFFSET, GOAL_RADIUS, MAZE_OF_TASK, MAZES

    task = get_task(env_id)
    if task.name not in MAZE_OF_TASK:
        raise CTPError(f"plot_maze2d draws maze2d tasks only, not {env_id!r}")
    layout = MAZES[MAZE_OF_TASK[task.name]]
    q0_min, q0_max, q1_min, q1_max = layout.extent()

    # A bare Agg figure: no pyplot, so no global backend switch and nothing left open.
    fig = Figure(figsize=(0.7 * layout.width + 1.5, 0.7 * layout.height + 1.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    # Walls: one grey unit square per "#" cell, at (x, y) = (q1, q0) of its corner.
    for i, j in zip(*layout.walls.nonzero(), strict=True):
        corner = (j - 0.5 - CENTER_OFFSET, i - 0.5 - CENTER_OFFSET)
        ax.add_patch(Rectangle(corner, 1.0, 1.0, facecolor="0.6", edgecolor="0.45", lw=0.5))
    goal = layout.goal
    ax.add_patch(Circle((goal[1], goal[0]), GOAL_RADIUS, color="gold", alpha=0.35, lw=0))
    ax.plot(goal[1], goal[0], marker="*", ms=16, color="goldenrod", ls="", label="goal")

    # Plans: candidates thin and light, the chosen one thick, one colour per decision.
    for n, snap in enumerate(recording.snapshots):
        colour = _COLOURS[n % len(_COLOURS)]
        for plan in snap.candidates:  # (H, D)
            ax.plot(plan[:, 1], plan[:, 0], color=colour, lw=0.6, alpha=0.25)
        ax.plot(
            snap.chosen[:, 1],
            snap.chosen[:, 0],
            color=colour,
            lw=2.5,
            marker="o",
            ms=2.5,
            label=f"plan at t={snap.step}",
        )

    obs = recording.observations  # (T + 1, D)
    ax.plot(obs[:, 1], obs[:, 0], color="black", lw=1.2, label="executed")
    ax.plot(obs[0, 1], obs[0, 0], marker="o", ms=8, color="black", ls="", label="start")

    ax.set_xlim(q1_min, q1_max)
    ax.set_ylim(q0_max, q0_min)  # row 0 at the top
    ax.set_aspect("equal")
    ax.set_xlabel("q1 (column)")
    ax.set_ylabel("q0 (row)")
    steps = f"{recording.steps} step" + ("" if recording.steps == 1 else "s")
    ax.set_title(
        f"{task.name} · {recording.sampler} ({steps}) · episode {recording.episode}\n"
        f"return {recording.episode_return:g} · score {recording.normalized_score:.1f}",
        fontsize=9,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    return out_png
