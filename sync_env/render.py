"""Matplotlib rendering of the arms (matplotlib is imported only when a frame is drawn)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from sync_env.extras import MissingExtraError, install_hint

RENDER_MODES = ("rgb_array", "human")


def _pyplot(human: bool) -> Any:
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MissingExtraError(f"rendering needs matplotlib: {install_hint('plot')}") from exc
    if not human:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


class ArmRenderer:
    """Draws one env of a core (env 0 by default): each follower's arm side by side, the
    leader's pose dashed."""

    def __init__(self, core: Any, human: bool = False) -> None:  # a sync_env.core.SyncCore
        self.core = core
        self.human = human
        plt = _pyplot(human)
        self._plt = plt
        m = core.m
        reach = float(np.max(core.model.reach(core.plant_params)))
        self.spacing = 2.2 * reach
        width = max(4.0, 1.6 * m)
        if human:
            plt.ion()
            self.fig = plt.figure(figsize=(width, 3.2))
        else:
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(width, 3.2), dpi=80)
        self.ax = self.fig.add_subplot(1, 1, 1)
        self.colors = [plt.get_cmap("tab10")(i % 10) for i in range(m)]

    def draw(self, env_index: int = 0) -> NDArray[np.uint8] | None:
        core, ax, b = self.core, self.ax, env_index
        ax.clear()
        q0 = core.leader()[0][b]  # (n,)
        # (m, P), or (B, m, P) when the plant's parameters are drawn per env
        params = core.plant_params if core.plant_params.ndim == 2 else core.plant_params[b]
        joints = core.model.forward_kinematics(core.q[b], params)  # (m, n+1, 2)
        ghost = core.model.forward_kinematics(np.broadcast_to(q0, core.q[b].shape), params)
        for i in range(core.m):
            dx = i * self.spacing
            ax.plot(ghost[i, :, 0] + dx, ghost[i, :, 1], "--", color="0.6", lw=1.5)
            ax.plot(
                joints[i, :, 0] + dx,
                joints[i, :, 1],
                "-o",
                color=self.colors[i],
                lw=3,
                ms=4,
                label=f"follower_{i + 1}",
            )
        r = self.spacing / 2.2
        ax.set_xlim(-1.1 * r, (core.m - 1) * self.spacing + 1.1 * r)
        ax.set_ylim(-1.1 * r, 1.1 * r)
        ax.set_aspect("equal")
        # a model drawn in a projection (a URDF robot's x–z plane) names its two world axes
        horizontal, vertical = ("xyz"[a] for a in getattr(core.model, "plane", (0, 1)))
        ax.set_xlabel(f"{horizontal} [m]")
        ax.set_ylabel(f"{vertical} [m]")
        ax.set_title(f"t = {core.t[b]:.3f} s   (dashed: leader pose)")
        ax.legend(loc="upper right", fontsize="small", ncol=min(core.m, 4))
        if self.human:
            self.fig.canvas.draw_idle()
            self._plt.pause(1e-3)
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        canvas = FigureCanvasAgg(self.fig)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)


class LazyRenderer:
    """What a front holds to render: checks the mode up front, builds the figure on the
    first frame, and drops it when pickled (figures do not pickle)."""

    def __init__(self, core: Any, render_mode: str | None) -> None:  # a sync_env.core.SyncCore
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
        self.core, self.render_mode = core, render_mode
        self._arms: ArmRenderer | None = None

    def draw(self, env_index: int = 0) -> NDArray[np.uint8] | None:
        """An RGB frame (H, W, 3) of env ``env_index`` in "rgb_array" mode; None in "human"
        mode or without a mode."""
        if self.render_mode is None:
            return None
        if self._arms is None:
            self._arms = ArmRenderer(self.core, human=self.render_mode == "human")
        return self._arms.draw(env_index)

    def close(self) -> None:
        if self._arms is not None:
            self._arms.close()
            self._arms = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_arms": None}
