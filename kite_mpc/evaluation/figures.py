# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
PNG figures of the evaluation (matplotlib's Agg canvas, no pyplot, no display).

Each function takes plain arrays / :class:`~kite_mpc.evaluation.metrics.Trajectory`
objects, writes one PNG and returns its path.
"""

import math

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
import numpy as np

#: One colour per controller, the same in every figure.
COLORS = {
    'guidance': 'tab:blue',
    'mpc': 'tab:red',
    'mpc_quadratic': 'tab:orange',
    'mpc_strict': 'tab:purple',
    'fixed_l1': 'tab:green',
}
LABELS = {
    'guidance': 'guidance law K_GL',
    'mpc': 'MPC (Lyapunov cost)',
    'mpc_quadratic': 'MPC (quadratic cost)',
    'mpc_strict': 'MPC (strict Lyapunov cost V_eps)',
    'fixed_l1': 'fixed-L1 (Park et al.)',
}


def _color(name, index=0):
    return COLORS.get(name, f'C{index % 10}')


def _label(name):
    return LABELS.get(name, name)


def _new_figure(width, height):
    fig = Figure(figsize=(width, height), dpi=110, layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def _save(fig, filename):
    fig.savefig(filename)
    return str(filename)


def sphere_xyz(phi, beta, radius):
    """Return Cartesian (x, y, z) [m] of (azimuth, elevation) on a sphere of ``radius``."""
    phi = np.asarray(phi, dtype=float)
    beta = np.asarray(beta, dtype=float)
    return (radius * np.cos(beta) * np.cos(phi), radius * np.cos(beta) * np.sin(phi),
            radius * np.sin(beta))


def sphere_figure(filename, path_phi, path_beta, radius, trajectories, title=''):
    """
    Draw the path on the sphere and the kite trajectories in 3D (the paper's Fig. 1).

    ``trajectories`` maps a controller name to (phi, beta) arrays [rad].
    """
    fig = _new_figure(7.0, 6.0)
    ax = fig.add_subplot(projection='3d')
    phis = [np.asarray(path_phi)] + [np.asarray(p) for p, _ in trajectories.values()]
    betas = [np.asarray(path_beta)] + [np.asarray(b) for _, b in trajectories.values()]
    lo_p = min(float(np.min(p)) for p in phis) - 0.1
    hi_p = max(float(np.max(p)) for p in phis) + 0.1
    lo_b = max(-math.pi / 2, min(float(np.min(b)) for b in betas) - 0.1)
    hi_b = min(math.pi / 2, max(float(np.max(b)) for b in betas) + 0.1)
    gp, gb = np.meshgrid(np.linspace(lo_p, hi_p, 25), np.linspace(lo_b, hi_b, 15))
    ax.plot_wireframe(*sphere_xyz(gp, gb, radius), color='0.8', linewidth=0.4)
    ax.plot(*sphere_xyz(path_phi, path_beta, radius), color='tab:blue', linewidth=2.5,
            label='path')
    for i, (name, (phi, beta)) in enumerate(trajectories.items()):
        color = _color(name, i + 1)
        if color == 'tab:blue':
            color = 'navy'
        ax.plot(*sphere_xyz(phi, beta, radius), color=color, linewidth=1.2,
                label=_label(name))
        x, y, z = sphere_xyz(phi[:1], beta[:1], radius)
        ax.scatter(x, y, z, color=color, marker='o', s=25)
    lims = [ax.get_xlim(), ax.get_ylim(), ax.get_zlim()]
    ax.set_box_aspect([hi - lo for lo, hi in lims])   # metres equal on all axes
    ax.set_xlabel('x (downwind) [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z (up) [m]')
    ax.set_title(title or 'Path on the sphere and kite trajectories (o: start)')
    ax.legend(loc='upper left', fontsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(3))
    ax.view_init(elev=18, azim=-135)
    return _save(fig, filename)


def domain_of_attraction_figure(filename, d_values, eta_values, capture, lookahead,
                                fixed_l1=None, eta_bar=None, t_max=None):
    """
    Map which controller captures the path from where over a (d, eta) grid (Fig. 4).

    ``capture`` maps a controller name to a (len(eta_values), len(d_values)) array of
    capture times [s], NaN where it did not capture. ``eta_bar(d)`` (optional) gives
    the S1 boundary; ``fixed_l1`` [m] draws |d| = L1 on the fixed-L1 panel.
    """
    names = list(capture)
    cols = min(2, len(names))
    rows = int(math.ceil(len(names) / cols))
    fig = _new_figure(5.2 * cols + 0.8, 4.0 * rows)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True)
    d = np.asarray(d_values, dtype=float)
    e = np.degrees(np.asarray(eta_values, dtype=float))
    finite = [np.nanmax(c) for c in capture.values() if np.any(np.isfinite(c))]
    vmax = t_max if t_max else (max(finite) if finite else 1.0)
    mesh = None
    for ax, name in zip(axes.flat, names):
        t = np.asarray(capture[name], dtype=float)
        failed = np.where(np.isfinite(t), np.nan, 1.0)
        ax.pcolormesh(d, e, failed, cmap=ListedColormap(['black']), shading='nearest',
                      vmin=0, vmax=1)
        mesh = ax.pcolormesh(d, e, t, cmap='viridis', shading='nearest', vmin=0.0,
                             vmax=vmax)
        if eta_bar is not None:
            dd = np.linspace(d.min(), d.max(), 200)
            eb = np.degrees(np.asarray([eta_bar(x) for x in dd]))
            ax.plot(dd, eb, 'w--', linewidth=1.2)
            ax.plot(dd, -eb, 'w--', linewidth=1.2, label='S1 boundary |eta| = eta_bar')
        if fixed_l1 is not None and name == 'fixed_l1':
            for s in (-1, 1):
                ax.axvline(s * fixed_l1, color='magenta', linewidth=1.5,
                           label='|d| = L1' if s > 0 else None)
        n_ok = int(np.sum(np.isfinite(t)))
        ax.set_title(f'{_label(name)}: captured {n_ok}/{t.size}')
        ax.set_xlabel('initial cross-track distance d [m]')
        ax.set_ylabel('initial heading angle eta [deg]')
        ax.legend(loc='lower left', fontsize=7, framealpha=0.7)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    if mesh is not None:
        fig.colorbar(mesh, ax=axes, label='time to capture [s] (black: not captured)')
    fig.suptitle(f'Domain of attraction over S (L0 = {lookahead:g} m)')
    return _save(fig, filename)


def time_series_figure(filename, trajectories, title='', capture=None):
    """
    Plot d(t), eta2(t) and roll(t) of several runs from the same start.

    ``trajectories`` maps a controller name to a Trajectory; ``capture`` (optional,
    CaptureParams) draws the capture band.
    """
    fig = _new_figure(8.0, 7.5)
    axes = fig.subplots(3, 1, sharex=True)
    for i, (name, tr) in enumerate(trajectories.items()):
        color = _color(name, i)
        axes[0].plot(tr.time, tr.track_d, color=color, label=_label(name))
        axes[1].plot(tr.time, np.degrees(tr.track_eta2), color=color)
        axes[2].plot(tr.time, np.degrees(tr.roll_cmd), color=color)
    if capture is not None:
        axes[0].axhspan(-capture.d_cap, capture.d_cap, color='0.9', zorder=0,
                        label=f'|d| < {capture.d_cap:g} m')
        cap = math.degrees(capture.eta_cap)
        axes[1].axhspan(-cap, cap, color='0.9', zorder=0)
    axes[0].set_ylabel('cross-track distance d [m]')
    axes[1].set_ylabel('heading error eta2 [deg]')
    axes[2].set_ylabel('roll command [deg]')
    axes[2].set_xlabel('time [s]')
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title(title, fontsize=9)
    return _save(fig, filename)


def step_time_histogram(filename, step_times, deadline, title=''):
    """Histogram of MPC step times [s] per controller against the deadline [s]."""
    fig = _new_figure(7.0, 4.0)
    ax = fig.add_subplot()
    data = {k: np.asarray(v, dtype=float) for k, v in step_times.items()}
    data = {k: v[np.isfinite(v)] * 1e3 for k, v in data.items()}
    every = np.concatenate([v for v in data.values()] + [np.array([deadline * 1e3])])
    hi = max(float(np.max(every)) * 1.05, deadline * 1e3 * 1.2)
    bins = np.linspace(0.0, hi, 60)
    for i, (name, v) in enumerate(data.items()):
        if v.size:
            late = 100.0 * float(np.mean(v > deadline * 1e3))
            ax.hist(v, bins=bins, alpha=0.55, color=_color(name, i),
                    label=f'{_label(name)}: median {np.median(v):.1f} ms, '
                          f'p99 {np.percentile(v, 99):.1f} ms, > deadline {late:.1f} %')
    ax.axvline(deadline * 1e3, color='black', linestyle='--',
               label=f'deadline {deadline * 1e3:.0f} ms')
    ax.set_yscale('log')
    ax.set_xlabel('MPC step time (wall clock) [ms]')
    ax.set_ylabel('ticks')
    ax.set_title(title or 'MPC step time against the deadline')
    ax.legend(fontsize=8)
    return _save(fig, filename)


def run_report_figure(filename, trajectory, capture=None, title=''):
    """Plot one recorded run: d(t), eta2(t), roll(t) (command and K_GL) and the path view."""
    tr = trajectory
    fig = _new_figure(9.0, 10.5)
    grid = fig.add_gridspec(4, 1, height_ratios=(1.3, 1.0, 1.0, 1.0))
    ax_p = fig.add_subplot(grid[0])
    ax_d = fig.add_subplot(grid[1])
    ax_e = fig.add_subplot(grid[2], sharex=ax_d)
    ax_r = fig.add_subplot(grid[3], sharex=ax_d)
    mpc = np.asarray(tr.law) == 'mpc'
    ax_d.plot(tr.time, tr.track_d, color='tab:blue')
    ax_e.plot(tr.time, np.degrees(tr.track_eta2), color='tab:blue')
    ax_r.plot(tr.time, np.degrees(tr.roll_cmd), color='tab:red', label='roll_cmd (sent)')
    if np.any(np.isfinite(tr.k_gl)):
        ax_r.plot(tr.time, np.degrees(tr.k_gl), color='tab:blue', linewidth=0.8,
                  label='K_GL (guidance law)')
    if capture is not None:
        ax_d.axhspan(-capture.d_cap, capture.d_cap, color='0.9', zorder=0)
        cap = math.degrees(capture.eta_cap)
        ax_e.axhspan(-cap, cap, color='0.9', zorder=0)
    ax_d.set_ylabel('d [m]')
    ax_e.set_ylabel('eta2 [deg]')
    ax_r.set_ylabel('roll [deg]')
    ax_r.set_xlabel('time [s]')
    ax_r.legend(fontsize=8)
    for ax in (ax_d, ax_e, ax_r):
        ax.grid(True, alpha=0.3)
    phi, beta = np.degrees(tr.track_phi), np.degrees(tr.track_beta)
    ax_p.plot(phi, beta, color='0.6', linewidth=0.6)
    ax_p.scatter(phi[mpc], beta[mpc], s=3, color='tab:red', label='MPC command out')
    ax_p.scatter(phi[~mpc], beta[~mpc], s=3, color='tab:blue', label='guidance command out')
    ax_p.plot(phi[:1], beta[:1], 'ko', label='start')
    ax_p.set_xlabel('azimuth phi [deg] (path view to scale, seen from outside the sphere)')
    ax_p.set_ylabel('elevation beta [deg]')
    finite = np.isfinite(beta)
    mean_beta = math.radians(float(np.mean(beta[finite]))) if finite.any() else 0.0
    ax_p.set_aspect(1.0 / max(math.cos(mean_beta), 0.05), adjustable='box')  # to scale
    ax_p.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    ax_p.grid(True, alpha=0.3)
    ax_p.set_title(title or 'Closed-loop run', fontsize=9)
    return _save(fig, filename)


def learning_curve_figure(filename, curves, baseline=None, title=''):
    """
    Plot the RMS cross-track distance per lap (the learning curve; docs/learning.md).

    ``curves``: {label: (seeds, laps) array of per-lap RMS d [m]} (mean and spread over the
    seeds drawn); ``baseline``: {label: same} drawn dashed (K_GL).
    """
    fig = _new_figure(6.4, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    for i, (group, style) in enumerate(((curves, '-'), (baseline or {}, '--'))):
        for j, (label, laps) in enumerate(group.items()):
            laps = np.atleast_2d(np.asarray(laps, dtype=float))
            x = np.arange(1, laps.shape[1] + 1)
            mean, std = np.nanmean(laps, axis=0), np.nanstd(laps, axis=0)
            color = f'C{(j + 3 * i) % 10}'
            ax.plot(x, mean, style, marker='o', color=color, label=label)
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.15)
    ax.axvline(2.5, color='0.6', lw=0.8)
    ax.set_xlabel('lap')
    ax.set_ylabel('RMS d per lap [m]')
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(title or 'learning curve (mean +- std over seeds; steady from lap 3)')
    ax.legend(fontsize=8)
    return _save(fig, filename)
