"""Pictures of the envs' state for gymnasium's ``render_mode``: ``None``, ``"rgb_array"``, ``"human"``.

Rendering is kept out of the env classes: an env only stores what it last applied (the voltage) and
asks this module for a frame. Nothing is drawn, and no figure exists, unless the env was made with a
render mode; rendering reads the state and never touches the env's random generator, so an episode
steps identically with and without it.

- ``"rgb_array"``: ``render()`` returns an RGB ``uint8`` array (H, W, 3) — what gymnasium's
  ``RecordVideo`` and stable-baselines3's video recorder take.
- ``"human"``: the same picture in a matplotlib window, redrawn on every ``reset``/``step``. Under a
  non-interactive backend (Agg, as in tests and on a headless machine) it is drawn without a window.

Each env keeps one matplotlib figure, created at its first frame, re-used for every frame (the
artists' data are updated, nothing is re-created) and closed by the env's ``close()``.

The QUBE picture (:class:`QubeDrawing`, 800 × 400 px) shows, with :mod:`rl_hil.plants.qube`'s
conventions: **from above**, the arm at θ (θ = 0 the encoder home, drawn pointing up; θ positive
counter-clockwise), the forbidden sector beyond the ±150° travel (``ARM_TRAVEL_DEG``) shaded red, and
the pendulum tip's horizontal projection L_p sin α along the direction the arm tip moves for θ̇ > 0
(the tip dot is filled while the pendulum is above the pivot, cos α > 0, hollow below it);
**from the side**, looking along the arm from beyond its tip towards the motor, the pendulum at α
(α = 0 straight up, ±π hanging down, α > 0 to the right, the way the arm tip moves for θ̇ > 0);
below both, the applied voltage as a bar over ±voltage_limit_v. 10.5 ms per frame (Agg, blitted;
300 frames of random actions on the shared 2-core development machine): ~95 frames/s, about the
env's 100 steps/s; a whole-figure redraw took 45 ms.

The motor picture (:class:`MotorDrawing`, 600 × 300 px) shows the rotor disc with a mark at the
angle the env integrates from the speed (trapezoidal, starting at 0 at reset; positive
counter-clockwise), and the speed against the reference as bars in rad/s; 8 ms per frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rl_hil.plants.qube import ARM_TRAVEL_DEG, QubeParameters

# matplotlib is imported where a figure is made, not here: importing the envs (the policy node, the
# trainer) must not pay for it when nothing renders.

RENDER_MODES = ("rgb_array", "human")
"""The render modes every rl_hil env accepts (besides ``None``)."""
VECTOR_RENDER_MODES = ("rgb_array",)
"""The render modes of :class:`~rl_hil.envs.qube.QubeSwingUpVectorEnv` (besides ``None``)."""
QUBE_FRAME_PX = (800, 400)
"""Width and height of the QUBE picture [px]."""
MOTOR_FRAME_PX = (600, 300)
"""Width and height of the motor picture [px]."""

_DPI = 100


def render_metadata(sample_time_s: float, modes: tuple[str, ...] = RENDER_MODES) -> dict[str, Any]:
    """gymnasium ``metadata`` entries: the modes, and ``render_fps`` = 1 / the env's sample time."""
    return {"render_modes": list(modes), "render_fps": 1.0 / sample_time_s}


def check_render_mode(env_name: str, render_mode: str | None, modes: tuple[str, ...] = RENDER_MODES) -> str | None:
    """``render_mode`` if it is ``None`` or one of ``modes``; a ValueError naming the accepted ones otherwise."""
    if render_mode is None or render_mode in modes:
        return render_mode
    accepted = ", ".join(repr(m) for m in (None, *modes))
    raise ValueError(f"{env_name}: render_mode must be one of {accepted}; got {render_mode!r}")


def _backend_is_interactive() -> bool:
    import matplotlib

    backend = matplotlib.get_backend().lower()
    try:
        from matplotlib.backends import BackendFilter, backend_registry

        return backend in backend_registry.list_builtin(BackendFilter.INTERACTIVE)
    except ImportError:  # matplotlib < 3.9
        from matplotlib import rcsetup

        return backend in (b.lower() for b in rcsetup.interactive_bk)


class Picture:
    """One matplotlib figure of ``width_px`` × ``height_px``, drawn into numpy or shown in a window.

    ``"human"`` under an interactive backend opens a pyplot window and redraws it whole; otherwise
    the figure lives on an Agg canvas of its own, outside pyplot, and is blitted: the static parts
    (axes, ticks, limits, titles) are drawn once and kept as a background, and each frame restores
    it and draws only the artists registered with :meth:`animate` — what makes video affordable.
    """

    def __init__(self, render_mode: str, width_px: int, height_px: int) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        size = (width_px / _DPI, height_px / _DPI)
        self.render_mode = render_mode
        self._window = render_mode == "human" and _backend_is_interactive()
        self._animated: list[Any] = []
        self._background: Any = None
        if self._window:
            import matplotlib.pyplot as plt

            self.figure = plt.figure(figsize=size, dpi=_DPI)
            plt.show(block=False)
        else:
            self.figure = Figure(figsize=size, dpi=_DPI)
            FigureCanvasAgg(self.figure)

    def animate(self, *artists: Any) -> None:
        """Register the artists that change from frame to frame (all others must not change)."""
        for artist in artists:
            artist.set_animated(not self._window)  # animated artists are left out of a full draw
            self._animated.append(artist)

    def frame(self) -> np.ndarray:
        """The figure drawn now, as an RGB uint8 array (H, W, 3) (a copy)."""
        canvas = self.figure.canvas
        if self._window:
            canvas.draw()
        else:
            if self._background is None:
                canvas.draw()
                self._background = canvas.copy_from_bbox(self.figure.bbox)
            else:
                canvas.restore_region(self._background)
            for artist in self._animated:
                self.figure.draw_artist(artist)
        return np.array(canvas.buffer_rgba())[..., :3]

    def present(self) -> np.ndarray | None:
        """What an env's ``render()`` returns: :meth:`frame` under ``"rgb_array"``; under ``"human"``
        the figure is shown (:meth:`show`) and None returned."""
        if self.render_mode == "rgb_array":
            return self.frame()
        self.show()
        return None

    def show(self) -> None:
        """Draw the figure; in a window, let the GUI show it."""
        if self._window:
            self.figure.canvas.draw_idle()
            self.figure.canvas.flush_events()
        else:
            self.frame()

    def close(self) -> None:
        if self._window:
            import matplotlib.pyplot as plt

            plt.close(self.figure)
        self.figure.clear()
        self._animated.clear()
        self._background = None


def _view_axes(picture: Picture, rect: list[float], half_width_m: float, title: str) -> Any:
    ax = picture.figure.add_axes(rect)
    ax.set_xlim(-half_width_m, half_width_m)
    ax.set_ylim(-half_width_m, half_width_m)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    return ax


class QubeDrawing:
    """The QUBE seen from above and from the side, and the applied voltage (module docstring)."""

    def __init__(self, picture: Picture, params: QubeParameters) -> None:
        from matplotlib.patches import Circle, Rectangle, Wedge

        self.picture = picture
        self.arm_m = params.arm_length_m
        self.pendulum_m = params.pendulum_length_m
        self.voltage_limit_v = params.voltage_limit_v
        reach = 1.15 * math.hypot(self.arm_m, self.pendulum_m)
        top = _view_axes(picture, [0.02, 0.2, 0.46, 0.72], reach, "from above (θ > 0 counter-clockwise)")
        travel = ARM_TRAVEL_DEG
        # θ = 0 is drawn pointing up, i.e. at 90° in matplotlib's angles (counted from +x).
        top.add_patch(Wedge((0, 0), reach * 1.5, 90 + travel, 450 - travel, color="tab:red", alpha=0.15))
        for limit in (-travel, travel):
            x, y = self._arm_tip(math.radians(limit), reach)
            top.plot([0, x], [0, y], color="tab:red", lw=1, ls="--")
        top.plot([0, 0], [0, reach], color="0.6", lw=0.8, ls=":")
        top.text(0.02, 0.02, f"±{travel:.0f}° travel", color="tab:red", fontsize=8, transform=top.transAxes)
        top.add_patch(Circle((0, 0), 0.18 * self.arm_m, color="0.3"))
        (self._arm,) = top.plot([], [], color="0.15", lw=5, solid_capstyle="round")
        (self._top_pendulum,) = top.plot([], [], color="tab:blue", lw=3)
        (self._top_tip,) = top.plot([], [], "o", color="tab:blue", ms=8, mec="tab:blue")
        self._theta_text = top.text(0.02, 0.92, "", fontsize=9, transform=top.transAxes)

        side = _view_axes(
            picture, [0.52, 0.2, 0.46, 0.72], 1.2 * self.pendulum_m, "from the side, along the arm (α = 0 up, > 0 →)"
        )
        side.plot([0, 0], [0, 1.2 * self.pendulum_m], color="0.6", lw=0.8, ls=":")
        side.axhline(0, color="0.85", lw=0.8)
        (self._side_pendulum,) = side.plot([], [], color="tab:blue", lw=4, solid_capstyle="round")
        side.add_patch(Circle((0, 0), 0.06 * self.pendulum_m, color="0.15"))
        self._alpha_text = side.text(0.02, 0.92, "", fontsize=9, transform=side.transAxes)

        bar = picture.figure.add_axes([0.1, 0.05, 0.8, 0.07])
        bar.set_xlim(-self.voltage_limit_v, self.voltage_limit_v)
        bar.set_ylim(0, 1)
        bar.set_yticks([])
        bar.tick_params(labelsize=7)
        bar.axvline(0, color="0.3", lw=0.8)
        self._voltage_bar = bar.add_patch(Rectangle((0, 0.15), 0, 0.7, color="tab:orange"))
        self._voltage_text = bar.text(1.01, 0.2, "", fontsize=9, transform=bar.transAxes)
        picture.animate(
            self._arm, self._top_pendulum, self._top_tip, self._theta_text, self._side_pendulum,
            self._alpha_text, self._voltage_bar, self._voltage_text,
        )  # fmt: skip

    @staticmethod
    def _arm_tip(theta: float, length: float) -> tuple[float, float]:
        # θ = 0 up, counter-clockwise positive: the unit vector (0, 1) turned by θ.
        return -length * math.sin(theta), length * math.cos(theta)

    def draw(self, state: Any, voltage_v: float) -> None:
        """Update the artists to ``state`` = (θ, α, θ̇, α̇) [rad, rad/s] and the applied voltage [V]."""
        theta, alpha = float(state[0]), float(state[1])
        px, py = self._arm_tip(theta, self.arm_m)
        # The arm tip moves along (−cos θ, −sin θ) for θ̇ > 0; α > 0 leans the pendulum that way.
        lean = self.pendulum_m * math.sin(alpha)
        tx, ty = px - lean * math.cos(theta), py - lean * math.sin(theta)
        self._arm.set_data([0, px], [0, py])
        self._top_pendulum.set_data([px, tx], [py, ty])
        self._top_tip.set_data([tx], [ty])
        self._top_tip.set_markerfacecolor("tab:blue" if math.cos(alpha) > 0 else "white")
        self._side_pendulum.set_data([0, lean], [0, self.pendulum_m * math.cos(alpha)])
        wrapped = (alpha + math.pi) % (2 * math.pi) - math.pi
        # Short texts: glyph rendering is most of a frame's time.
        self._theta_text.set_text(f"θ {math.degrees(theta):+.1f}°")
        self._alpha_text.set_text(f"α {math.degrees(wrapped):+.1f}°")
        self._voltage_bar.set_width(voltage_v)
        self._voltage_text.set_text(f"{voltage_v:+.1f} V")


class MotorDrawing:
    """The motor's rotor disc with an angle mark, and its speed against the reference [rad/s]."""

    def __init__(self, picture: Picture, speed_max_rad_s: float) -> None:
        from matplotlib.patches import Circle, Rectangle

        self.picture = picture
        disc = _view_axes(picture, [0.02, 0.05, 0.4, 0.82], 1.2, "rotor (mark at the integrated angle)")
        disc.add_patch(Circle((0, 0), 1.0, color="0.8"))
        (self._mark,) = disc.plot([], [], color="tab:red", lw=4, solid_capstyle="round")
        bars = picture.figure.add_axes([0.5, 0.2, 0.45, 0.6])
        bars.set_ylim(-0.5, 1.5)
        bars.set_yticks([0, 1], ["reference", "speed"], fontsize=8)
        bars.set_xlabel("rad/s", fontsize=8)
        bars.tick_params(labelsize=7)
        bars.axvline(0, color="0.3", lw=0.8)
        self._speed_bar = bars.add_patch(Rectangle((0, 0.7), 0, 0.6, color="tab:blue"))
        self._reference_bar = bars.add_patch(Rectangle((0, -0.3), 0, 0.6, color="tab:green"))
        # Fixed limits (the background is drawn once): up to 1.1 × the speed at the upper voltage
        # limit, which no steady state exceeds; a bar beyond is clipped, the text gives the number.
        bars.set_xlim(-0.05 * speed_max_rad_s, 1.1 * speed_max_rad_s)
        self._text = bars.text(0.0, 1.05, "", fontsize=9, transform=bars.transAxes)
        picture.animate(self._mark, self._speed_bar, self._reference_bar, self._text)

    def draw(self, angle_rad: float, speed_rad_s: float, reference_rad_s: float, voltage_v: float) -> None:
        """Update the artists: rotor angle [rad], speed and reference [rad/s], applied voltage [V]."""
        self._mark.set_data([0, math.cos(angle_rad)], [0, math.sin(angle_rad)])
        self._speed_bar.set_width(speed_rad_s)
        self._reference_bar.set_width(reference_rad_s)
        self._text.set_text(f"ω {speed_rad_s:.2f}  ref {reference_rad_s:.2f} rad/s  {voltage_v:.1f} V")
