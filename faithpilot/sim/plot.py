"""The PNG of one closed-loop flight: top view of path and pole, flight mode over time, FOE and TTC over time."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # files only: the simulator runs headless in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MODE_ORDER = ("MANUAL", "FAILSAFE", "CRUISE", "RECOVER", "AVOID")


def mode_steps(transitions: Sequence[dict], t0_us: int, t1_us: int, initial: str) -> tuple[np.ndarray, list[str]]:
    """Transitions -> (times in s, modes) as a step function from t0 to t1."""
    times, modes = [t0_us], [initial]
    for tr in transitions:
        times.append(tr["t_us"])
        modes.append(tr["target"])
    times.append(t1_us)
    modes.append(modes[-1])
    return (np.asarray(times, dtype=np.float64) - t0_us) * 1e-6, modes


def plot_flight(
    path: str | Path,
    *,
    states: np.ndarray,
    poles: Sequence,
    batches: np.ndarray,
    transitions: Sequence[dict],
    initial_mode: str,
    ttc_threshold_s: float,
    image_width_px: int,
    title: str,
    walls: Sequence[tuple[tuple[float, float], tuple[float, float]]] = (),
) -> Path:
    """Write the flight figure. `states` VEHICLE_STATE_DTYPE, `batches` BATCH_LOG_DTYPE, `transitions` dicts with
    t_us / target keys, poles with x_m, y_m, radius_m, walls as top-view segments (Scene.wall_segments_xy)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(13, 7))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.3))
    top = fig.add_subplot(grid[:, 0])
    ax_mode = fig.add_subplot(grid[0, 1])
    ax_foe = fig.add_subplot(grid[1, 1], sharex=ax_mode)
    ax_ttc = fig.add_subplot(grid[2, 1], sharex=ax_mode)
    t0_us = int(states["t_us"][0])
    t1_us = int(states["t_us"][-1])

    top.plot(states["x_m"], states["y_m"], color="tab:blue", lw=1.5, label="path")
    top.plot(states["x_m"][0], states["y_m"][0], "o", color="tab:blue", label="start")
    for tr in transitions:
        if tr["target"] == "AVOID":
            i = min(int(np.searchsorted(states["t_us"], tr["t_us"])), states.size - 1)
            top.plot(states["x_m"][i], states["y_m"][i], "v", color="tab:red", ms=9, label="avoid starts")
    for i, pole in enumerate(poles):
        top.add_patch(plt.Circle((pole.x_m, pole.y_m), pole.radius_m, color="0.3", label="pole" if i == 0 else None))
    for i, ((x0, y0), (x1, y1)) in enumerate(walls):
        top.plot([x0, x1], [y0, y1], color="tab:brown", lw=2.5, label="arena walls" if i == 0 else None)
    top.set_aspect("equal")
    top.set_xlabel("world x (m)")
    top.set_ylabel("world y (m)")
    top.set_title("top view")
    top.legend(loc="best", fontsize=8)
    top.grid(alpha=0.3)

    times_s, modes = mode_steps(transitions, t0_us, t1_us, initial_mode)
    levels = [MODE_ORDER.index(m) if m in MODE_ORDER else -1 for m in modes]
    ax_mode.step(times_s, levels, where="post", color="k")
    ax_mode.set_yticks(range(len(MODE_ORDER)), MODE_ORDER)
    ax_mode.set_title(title, fontsize=10)
    ax_mode.set_xlabel("time (s)")
    ax_mode.grid(alpha=0.3)

    # While the vehicle rolls away and levels again its course leaves the view: FAITH's FOE is unbounded (a recorded
    # default flight: side "left" in every AVOID batch after 2.1 s), pinned to the image border or the middle row
    # (y 0 / 90), and TTCs measured from it come out near 0 s. The flight core uses no decision then.
    rolling = [(t, t_next) for t, t_next, m in zip(times_s, times_s[1:], modes) if m in ("AVOID", "RECOVER")]
    span_labels = {ax_foe: "AVOID / RECOVER: course out of view, FOE unbounded:\npinned to the border / middle row "
                           "(not used)", ax_ttc: "AVOID / RECOVER: TTC from an unbounded FOE\n(near 0 s, not used)"}
    for ax, label in span_labels.items():
        for i, (t, t_next) in enumerate(rolling):
            ax.axvspan(t, t_next, color="tab:orange", alpha=0.12, lw=0, label=label if i == 0 else None)

    bt_s = (batches["t_us"].astype(np.float64) - t0_us) * 1e-6
    ax_foe.plot(bt_s, batches["foe_x_px"], ".", ms=3, label="FOE x")
    ax_foe.plot(bt_s, batches["foe_y_px"], ".", ms=3, label="FOE y")
    ax_foe.axhline(image_width_px / 2, color="0.6", lw=0.8, ls="--", label=f"image centre x ({image_width_px / 2:g} px)")
    ax_foe.set_ylabel("FOE (undistorted px)")
    ax_foe.set_xlabel("time (s)")
    ax_foe.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    ax_foe.grid(alpha=0.3)

    ax_ttc.plot(bt_s, batches["ttc_s"], ".", ms=3, color="tab:purple", label="priority obstacle TTC")
    hits = batches["collision"].astype(bool)
    ax_ttc.plot(bt_s[hits], batches["ttc_s"][hits], "x", color="tab:red", label="collision decided")
    # Only in CRUISE does a batch under the threshold without a decision matter (elsewhere none is acted on).
    in_cruise = np.zeros(bt_s.size, bool)
    for t, t_next, m in zip(times_s, times_s[1:], modes):
        in_cruise |= (m == "CRUISE") & (bt_s >= t) & (bt_s < t_next)
    undecided = in_cruise & ~hits & (batches["ttc_s"] < ttc_threshold_s)
    ax_ttc.plot(bt_s[undecided], batches["ttc_s"][undecided], "o", mfc="none", ms=5, color="tab:gray",
                label="in CRUISE under the threshold, not decided\n(the check that failed: `faithpilot sim` output)")
    ax_ttc.axhline(ttc_threshold_s, color="tab:red", lw=0.8, ls="--", label="threshold")
    ax_ttc.set_ylabel("TTC (s)")
    ax_ttc.set_xlabel("time (s)")
    finite = batches["ttc_s"][np.isfinite(batches["ttc_s"])]
    ax_ttc.set_ylim(0.0, max(2.0 * ttc_threshold_s, float(np.percentile(finite, 90)) if finite.size else 0.0))
    ax_ttc.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    ax_ttc.grid(alpha=0.3)

    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # the legends stand right of their panels
    plt.close(fig)
    return path
