"""A picture of a recorded run as the live view shows it: the rig from the URDF and the layout's plots.

    python -m flm_tools.live_picture runs/a.mcap docs/live_view.png

Left, the rig seen from above at a few instants, drawn from ``share/flm_description/urdf/flm.urdf``
with the joint states of the bag (:mod:`flm_tools.live_scene`: the same kinematics the live view
sends to Foxglove's 3D panel); the deflection is small (a few hundredths of a radian), so a second
view draws the link in the hub's frame with the bend magnified. Right, the plots of the shipped
Foxglove layout: theta and y_d, the error, alpha, commanded and applied voltage.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from flm_core.errors import FlmError
from flm_tools.analysis import analyze_bag
from flm_tools.live_scene import RobotDescription, description_path

__all__ = ['render', 'main']

_SEGMENTS = [f'link_segment_{k}' for k in range(1, 5)]


def _link_outline(description: RobotDescription, theta: float, alpha: float, frame: str = 'base_link'):
    """x, y of the hub axis and the four segment ends, in ``frame`` (base_link or hub_link)."""
    poses = description.link_poses({'hub': theta, 'link': alpha})
    to_frame = np.linalg.inv(poses[frame])
    length = next(v.size[0] for v in description.visuals if v.link == _SEGMENTS[0])
    points = [(to_frame @ poses[_SEGMENTS[0]])[:2, 3]]
    for name in _SEGMENTS:
        points.append((to_frame @ poses[name] @ np.array([length, 0.0, 0.0, 1.0]))[:2])
    return np.array(points)


def render(bag: str | Path, out: str | Path, instants: int = 6, magnify: float = 10.0,
           description: RobotDescription | None = None) -> Path:
    """Draw the run of ``bag`` into the PNG ``out``; returns its path.

    Parameters
    ----------
    bag : path
        An flm MCAP bag.
    out : path
        The PNG to write.
    instants : int
        How many instants of the rig to draw, evenly over the run.
    magnify : float
        Scale of the deflection in the hub-frame view.
    description : RobotDescription, optional
        By default the installed ``flm_description`` URDF.
    """
    record = analyze_bag(bag)
    description = description or RobotDescription.from_file(description_path())
    t = record.time
    theta, alpha = record.states[:, 0], record.states[:, 1]
    picks = np.linspace(0, len(t) - 1, instants).round().astype(int)
    colors = matplotlib.colormaps['viridis'](np.linspace(0.0, 0.9, instants))
    figure = Figure(figsize=(13, 7.5), layout='constrained')
    FigureCanvasAgg(figure)
    grid = figure.add_gridspec(4, 2, width_ratios=[1.0, 1.35])
    top = figure.add_subplot(grid[0:2, 0])
    bent = figure.add_subplot(grid[2:4, 0])
    base = next(v for v in description.visuals if v.link == 'base_link')
    hub = next(v for v in description.visuals if v.link == 'hub_link')
    half = base.size[0] / 2
    top.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, color=base.rgba[:3], alpha=0.35))
    top.add_patch(Circle((0, 0), hub.size[0], color=hub.rgba[:3]))
    for color, index in zip(colors, picks):
        points = _link_outline(description, theta[index], alpha[index])
        top.plot(points[:, 0], points[:, 1], '-', color=color, lw=2.5, label=f't = {t[index]:.1f} s')
    # The bend through one swing: around the largest deflection of the run.
    peak = int(np.argmax(np.abs(alpha)))
    swing = np.flatnonzero((t >= t[peak] - 0.15) & (t <= t[peak] + 0.2))
    bends = swing[np.linspace(0, len(swing) - 1, instants).round().astype(int)]
    bend_colors = matplotlib.colormaps['plasma'](np.linspace(0.0, 0.85, instants))
    for color, index in zip(bend_colors, bends):
        bent_points = _link_outline(description, 0.0, magnify * alpha[index], frame='hub_link')
        bent.plot(bent_points[:, 0], bent_points[:, 1], '-o', color=color, ms=3, lw=2,
                  label=f't = {t[index]:.2f} s, alpha = {alpha[index]:+.4f}')
    top.set_aspect('equal')
    top.set_title('the rig from above (URDF geometry, joint states of the bag)')
    top.set_xlabel('x (m)')
    top.set_ylabel('y (m)')
    top.legend(fontsize=7, loc='lower left')
    bent.set_title(f'one swing of the link in the hub frame, deflection x {magnify:g}\n'
                   '(the URDF\'s 4 segments, mimic joints sharing alpha)', fontsize=10)
    bent.legend(fontsize=7, loc='upper left')
    bent.set_xlabel('along the link (m)')
    bent.set_ylabel(f'across (m, x {magnify:g})')
    bent.axhline(0.0, color='0.6', lw=0.8)
    plots = [
        ('theta and y_d (rad)', [(theta, 'theta'), (record.reference[:, 0], 'y_d')]),
        ('error (rad)', [(record.error, 'error')]),
        ('alpha (rad)', [(alpha, 'alpha')]),
        ('voltage (V)', [(record.command, 'commanded'), (record.voltage, 'applied')]),
    ]
    for row, (title, series) in enumerate(plots):
        axes = figure.add_subplot(grid[row, 1])
        for values, label in series:
            axes.plot(t, values, lw=1, label=label)
        for color, index in zip(colors, picks):
            axes.axvline(t[index], color=color, lw=0.8, ls=':')
        axes.axvspan(t[bends[0]], t[bends[-1]], color='orange', alpha=0.25)
        axes.set_ylabel(title, fontsize=8)
        axes.legend(fontsize=7, loc='upper right')
        axes.grid(alpha=0.3)
        if row == len(plots) - 1:
            axes.set_xlabel('sim time (s)')
    figure.suptitle(f'{record.label}: {Path(bag).name} (the plots of share/flm_description/foxglove/'
                    'flm_layout.json)', fontsize=10)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=90)
    return out


def main(argv=None) -> int:
    """``python -m flm_tools.live_picture BAG OUT.png``."""
    parser = argparse.ArgumentParser(prog='live_picture', description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path)
    parser.add_argument('out', type=Path)
    parser.add_argument('--instants', type=int, default=6)
    parser.add_argument('--magnify', type=float, default=10.0)
    args = parser.parse_args(argv)
    if args.instants < 1:
        parser.error('--instants must be at least 1')
    try:
        print(render(args.bag, args.out, args.instants, args.magnify))
    except (FlmError, LookupError, OSError) as error:
        print(f'live_picture: error: {error}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
