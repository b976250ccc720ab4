"""Pictures of the scene: one frame (:func:`frame`) or an animation (:func:`animate`) of the
bodies drawn from :func:`geometry` (rigid bodies as segments joint -> child joints and named
points with a marker at the centre of mass; beams and plates deformed, their modal deflection
optionally exaggerated). matplotlib is imported inside the functions (an optional dependency).

Views: ``"auto"`` draws a 2-D projection when the motion stays in a coordinate plane (``"xy"``,
``"xz"``, ``"yz"``) and 3-D axes otherwise; or name one (``"3d"``, ``"xy"``, ...; a pair
``(elev, azim)`` for 3-D at that camera). Axes are equally scaled. The view limits hold every
drawn point of every frame; ``follow`` centres the view on a body instead (by default when the
scene travels far compared with its own size, e.g. on an orbit).
"""

from __future__ import annotations

import numpy as np

from .._simulate import Trajectory
from ..model import State
from ..scene import SceneError
from ._geometry import Geometry, frame_indices, geometry, nearest_index

#: per-body colours (matplotlib's tab10, body by body)
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
          "#bcbd22", "#17becf")
POINT_COLOR = "#d62728"
#: a view follows the scene (``follow="auto"``) when the scene is smaller than this fraction of
#: the region it travels over
FOLLOW_RATIO = 0.05
#: an axis is flat (``view="auto"`` projects it away) when its extent is below this fraction of
#: the largest one
FLAT = 1e-6
AXES = "xyz"


def _plane(view, geom: Geometry, extent):
    """``None`` for 3-D, else the indices ``(h, v)`` of the horizontal and vertical axes."""
    if isinstance(view, (tuple, list)):
        if len(view) != 2:
            raise SceneError(f"flexmb.plot: view (elev, azim) needs two angles, got {view!r}")
        return None
    if view == "3d":
        return None
    if view == "auto":
        big = float(np.max(extent)) if np.size(extent) else 0.0
        flat = [k for k in range(3) if extent[k] <= FLAT * big]
        if big == 0.0 or flat:
            gone = flat[0] if flat else 1
            return tuple(k for k in range(3) if k != gone)
        return None
    if isinstance(view, str) and len(view) == 2 and set(view) <= set(AXES) and view[0] != view[1]:
        return AXES.index(view[0]), AXES.index(view[1])
    raise SceneError(f"flexmb.plot: view must be 'auto', '3d', two of 'xyz' (e.g. 'xz') or (elev, azim), "
                     f"got {view!r}")


def _centres(geom: Geometry, follow, model_names):
    """Per-frame centre ``[F, 3]`` the view follows, and what it is (``None``: a fixed view)."""
    allp = geom.all_points()
    if follow is None or follow is False:
        return None, None
    if isinstance(follow, str) and follow != "auto":
        if follow not in model_names:
            raise SceneError(f"flexmb.plot: follow names no body: '{follow}' (bodies: {list(model_names)})")
        if follow not in geom.joints:
            raise SceneError(f"flexmb.plot: follow body '{follow}' is not drawn (bodies={list(geom.bodies)})")
        return geom.joints[follow], follow
    if follow != "auto":
        raise SceneError(f"flexmb.plot: follow must be 'auto', a body name or None, got {follow!r}")
    if allp.shape[1] == 0:
        return None, None
    size = np.nanmax(np.nanmax(allp, 1) - np.nanmin(allp, 1))  # of the scene at one time
    travel = np.nanmax(np.nanmax(allp, (0, 1)) - np.nanmin(allp, (0, 1)))  # over all frames
    far = np.nanmax(np.abs(np.nanmean(allp, 1)))  # from the origin
    if max(travel, far) > 0 and size < FOLLOW_RATIO * max(travel, far):
        b = geom.bodies[0]
        return geom.joints[b], b
    return None, None


def _limits(allp, centre, plane):
    """Axis limits ``[3, 2]`` holding every drawn point (relative to ``centre`` if following),
    padded; equal scaling is left to the axes."""
    rel = allp - centre[:, None] if centre is not None else allp
    lo, hi = np.nanmin(rel, (0, 1)), np.nanmax(rel, (0, 1))
    span = hi - lo
    axes = list(plane) if plane is not None else [0, 1, 2]
    big = float(np.max(span[axes])) if np.isfinite(span[axes]).all() else 1.0
    big = big if big > 0 else 1.0
    # 3-D: thin axes get at least a sixth of the largest span, so the box is not flat
    least = big / 6
    if plane is not None:  # 2-D: no side shorter than half the other (a usable box)
        least = 0.5 * big
    mid = 0.5 * (lo + hi)
    half = 0.5 * np.maximum(span, least) + 0.06 * big
    return np.stack([mid - half, mid + half], -1)


class _Painter:
    """The artists of one picture of ``geom`` on ``ax``, updated frame by frame."""

    def __init__(self, ax, geom: Geometry, plane, centre, centre_name, *, points=True, labels=None,
                 trail=True, legend=True, title=None, time_format="{:.3f}"):
        from matplotlib.collections import LineCollection
        from matplotlib.lines import Line2D

        self.ax, self.geom, self.plane, self.centre = ax, geom, plane, centre
        self.three = plane is None
        self.title, self.time_format = title, time_format
        self.trail = trail and geom.n_frames > 1
        flex = [b for b in geom.bodies if geom.kind[b] != "rigid"]
        self.has_flex = bool(flex)
        color = {b: COLORS[i % len(COLORS)] for i, b in enumerate(geom.bodies)}
        self.color = color
        if self.three:
            from mpl_toolkits.mplot3d.art3d import Line3DCollection
            Coll = Line3DCollection
        else:
            Coll = LineCollection
        # bodies: one collection of rigid segments and one of flexible lines
        self.rigid_keys = [(b, k) for b in geom.bodies if geom.kind[b] == "rigid" for k in range(len(geom.lines[b]))]
        self.flex_keys = [(b, k) for b in flex for k in range(len(geom.lines[b]))]
        self.rigid = Coll(self._segments(self.rigid_keys, 0), colors=[color[b] for b, _ in self.rigid_keys],
                          linewidths=2.2, zorder=2, capstyle="round")
        self.flex = Coll(self._segments(self.flex_keys, 0), colors=[color[b] for b, _ in self.flex_keys],
                         linewidths=[2.6 if geom.kind[b] == "beam" else 1.2 for b, _ in self.flex_keys],
                         zorder=3, capstyle="round")
        self.travel = Coll(self._travel(0), colors="0.45", linewidths=1.0, linestyles="--", zorder=1)
        for c, gid in ((self.rigid, "flexmb.rigid"), (self.flex, "flexmb.flexible"), (self.travel, "flexmb.travel")):
            c.set_gid(gid)
            (ax.add_collection3d if self.three else ax.add_collection)(c)
        self.samples = {b: self._marker(color[b], ".", 3, None) for b in geom.samples}
        self.joint = self._marker("white", "o", 5, "0.15", zorder=4)
        self.com = self._marker("0.1", "o", 3.5, "0.1", zorder=5)
        self.point_names = list(geom.points) if points else []
        self.point = self._marker(POINT_COLOR, "D", 4, "white", zorder=6, mew=0.5)
        for art, gid in ((self.joint, "flexmb.joints"), (self.com, "flexmb.com"), (self.point, "flexmb.points")):
            art.set_gid(gid)
        self.trails = {p: self._marker(POINT_COLOR, None, 0, None, ls="-", lw=0.9, alpha=0.45, zorder=1)
                       for p in (self.point_names if self.trail else [])}
        if len(geom.anchors):
            a = self._rel(geom.anchors[None], 0)[0]
            self._plot(a, marker="^", ms=9, mfc="0.3", mec="0.1", ls="none", zorder=0)
        show = self.point_names if labels is None else [p for p in self.point_names if p in labels]
        if labels is None and len(show) > 6:
            show = []
        self.labels = {p: self._text(p) for p in show}
        self.title_artist = ax.set_title("", fontsize=10)
        if legend:
            handles = [Line2D([], [], color=color[b], lw=2.6 if geom.kind[b] != "rigid" else 2.2,
                              label=f"{b} ({geom.kind[b]})" if geom.kind[b] != "rigid" else b)
                       for b in [b for b in geom.bodies if geom.lines[b] or b in geom.samples][:10]]
            if len(geom.bodies) > 10:
                handles.append(Line2D([], [], color="none", label=f"... {len(geom.bodies) - 10} more bodies"))
            handles += [Line2D([], [], marker="o", mfc="white", mec="0.15", ls="none", label="joint"),
                        Line2D([], [], marker="o", mfc="0.1", mec="0.1", ms=3.5, ls="none", label="centre of mass")]
            if self.point_names:
                handles.append(Line2D([], [], marker="D", mfc=POINT_COLOR, mec="white", ms=4, ls="none",
                                      label="named point" + (" (and path)" if self.trail else "")))
            if len(geom.anchors):
                handles.append(Line2D([], [], marker="^", mfc="0.3", mec="0.1", ms=7, ls="none", label="ground"))
            ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.12 if self.three else 1.02, 1.0),
                      borderaxespad=0.0, frameon=False)
        self._axes(centre_name)

    # -- helpers -------------------------------------------------------------------------------
    def _rel(self, p, i):
        return p - self.centre[i] if self.centre is not None else p

    def _proj(self, p):
        """``[K, 3]`` -> the drawn coordinates ``[K, 3]`` (3-D) or ``[K, 2]``."""
        return p if self.three else p[..., list(self.plane)]

    def _segments(self, keys, i):
        return [self._proj(self._rel(self.geom.lines[b][k][i], i)) for b, k in keys] or [self._empty()]

    def _travel(self, i):
        return [self._proj(self._rel(seg[i], i)) for _, seg in self.geom.travel] or [self._empty()]

    def _empty(self):
        return np.full((2, 3 if self.three else 2), np.nan)

    def _plot(self, p, **kw):
        q = self._proj(p)
        args = (q[:, 0], q[:, 1], q[:, 2]) if self.three else (q[:, 0], q[:, 1])
        return self.ax.plot(*args, **kw)[0]

    def _marker(self, face, marker, size, edge, zorder=4, ls="none", lw=1.0, alpha=1.0, mew=1.0):
        kw = dict(ls=ls, lw=lw, alpha=alpha, zorder=zorder)
        if marker:
            kw.update(marker=marker, ms=size, mfc=face, mec=edge or face, mew=mew)
        else:
            kw.update(color=face)
        return self._plot(np.full((1, 3), np.nan), **kw)

    def _text(self, name):
        p = np.zeros(3)
        if self.three:
            return self.ax.text(*p, f" {name}", fontsize=7, color=POINT_COLOR, zorder=7)
        return self.ax.text(*p[:2], f" {name}", fontsize=7, color=POINT_COLOR, zorder=7,
                            ha="left", va="bottom", clip_on=True)

    def _set(self, artist, p):
        q = self._proj(p)
        if self.three:
            artist.set_data_3d(q[:, 0], q[:, 1], q[:, 2])
        else:
            artist.set_data(q[:, 0], q[:, 1])

    def _axes(self, centre_name):
        ax, g = self.ax, self.geom
        lim = _limits(g.all_points(), self.centre, self.plane)
        rel = f" (from {centre_name})" if centre_name else ""
        if self.three:
            ax.set_xlim(*lim[0])
            ax.set_ylim(*lim[1])
            ax.set_zlim(*lim[2])
            ax.set_box_aspect(tuple(lim[:, 1] - lim[:, 0]))
            from matplotlib.ticker import MaxNLocator
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
                axis.set_major_locator(MaxNLocator(5))
            ax.zaxis.set_major_locator(MaxNLocator(max(2, int(5 * (lim[2, 1] - lim[2, 0]) / np.ptp(lim, 1).max()))))
            for k, setter in enumerate((ax.set_xlabel, ax.set_ylabel, ax.set_zlabel)):
                setter(f"{AXES[k]} [m]{rel if k == 0 else ''}", fontsize=8)
            ax.tick_params(labelsize=7)
        else:
            h, v = self.plane
            ax.set_xlim(*lim[h])
            ax.set_ylim(*lim[v])
            ax.set_aspect("equal", adjustable="box")
            ax.set_xlabel(f"{AXES[h]} [m]{rel}", fontsize=9)
            ax.set_ylabel(f"{AXES[v]} [m]", fontsize=9)
            ax.tick_params(labelsize=8)
            ax.grid(True, lw=0.4, alpha=0.4)
        ax.autoscale(False)

    # -- one frame -----------------------------------------------------------------------------
    def draw(self, i):
        g = self.geom
        self.rigid.set_segments(self._segments(self.rigid_keys, i))
        self.flex.set_segments(self._segments(self.flex_keys, i))
        self.travel.set_segments(self._travel(i))
        for b, art in self.samples.items():
            self._set(art, self._rel(g.samples[b][i], i))
        self._set(self.joint, self._rel(np.stack([g.joints[b][i] for b in g.bodies]), i))
        com = [g.com[b][i] for b in g.bodies if b in g.com]
        self._set(self.com, self._rel(np.stack(com), i) if com else np.full((1, 3), np.nan))
        if self.point_names:
            self._set(self.point, self._rel(np.stack([g.points[p][i] for p in self.point_names]), i))
        for p, art in self.trails.items():
            path = g.points[p][:i + 1]
            self._set(art, path - self.centre[:i + 1] if self.centre is not None else path)
        for p, txt in self.labels.items():
            q = self._proj(self._rel(g.points[p][i], i))
            if self.three:
                txt.set_position_3d(q)
            else:
                txt.set_position(q)
        self.title_artist.set_text(self._title(i))
        if self.three and getattr(self.ax, "M", None) is not None:  # blitting: project the lines now
            for c in (self.rigid, self.flex, self.travel):
                c.do_3d_projection()
        return self.animated

    @property
    def animated(self):
        """The artists that change from frame to frame."""
        return ([self.travel, self.rigid, self.flex] + list(self.samples.values()) + list(self.trails.values())
                + [self.joint, self.com, self.point] + list(self.labels.values()) + [self.title_artist])

    def images(self, fig):
        """Every frame as a PIL image: the static part (axes, ticks, legend) drawn once, then per
        frame only the artists that move (blitting)."""
        from PIL import Image

        canvas = fig.canvas
        for a in self.animated:
            a.set_animated(True)
        canvas.draw()
        background = canvas.copy_from_bbox(fig.bbox)
        renderer = canvas.get_renderer()
        out = []
        for i in range(self.geom.n_frames):
            canvas.restore_region(background)
            for a in self.draw(i):
                a.draw(renderer)
            w, h = canvas.get_width_height(physical=True)
            out.append(Image.frombuffer("RGBA", (w, h), bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1).convert("RGB"))
        return out

    def _title(self, i):
        g = self.geom
        parts = [f"t = {self.time_format.format(g.t[i])} s"]
        if self.has_flex:
            s = g.scale_deflection
            parts.append("deflection to scale" if s == 1 else f"deflection \u00d7{s:g}")
        head = f"{self.title}\n" if self.title else ""
        text = head + ", ".join(parts)
        if g.failed_at is not None:
            text += f"\nsolve failed at t = {g.failed_at:.4g} s"
        return text


def _shared_palette(images):
    """The frames in one 255-colour palette (from the first, middle and last frames; no
    dithering): Pillow would otherwise quantise every frame on its own, the slowest step."""
    from PIL import Image

    picks = sorted({0, len(images) // 2, len(images) - 1})
    w, h = images[0].size
    sheet = Image.new("RGB", (w, h * len(picks)))
    for k, i in enumerate(picks):
        sheet.paste(images[i], (0, h * k))
    palette = sheet.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    return [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]


#: figure margins (inches): left, right without / with the legend, bottom, top (the title)
MARGINS = (0.65, 0.3, 1.75, 0.5, 0.75)


def _fit(figsize, geom, centre, plane, legend):
    """``figsize`` with, in 2-D, the height fitted to the drawing's aspect (within 2.6 to 1.3
    times the width), so that an equally scaled axes fills the figure."""
    if plane is None:
        return figsize
    w, h = figsize
    lim = _limits(geom.all_points(), centre, plane)
    spans = lim[:, 1] - lim[:, 0]
    aspect = spans[plane[1]] / spans[plane[0]]
    left, right0, right1, bottom, top = MARGINS
    width = w - left - (right1 if legend else right0)
    return w, float(np.clip(width * aspect + bottom + top, 2.6, 1.3 * w))


def _margins(fig, legend):
    w, h = fig.get_size_inches()
    left, right0, right1, bottom, top = MARGINS
    fig.subplots_adjust(left=left / w, right=1 - (right1 if legend else right0) / w, bottom=bottom / h, top=1 - top / h)


def _new_figure(three, figsize, pyplot=True):
    if pyplot:
        import matplotlib.pyplot as plt
        fig = plt.figure(figsize=figsize)
    else:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        fig = Figure(figsize=figsize)
        FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d") if three else fig.add_subplot()
    return fig, ax


def _prepare(model, source, index_or_t, frames, view, bodies, follow, scale_deflection, stations):
    geom = geometry(model, source, index_or_t, frames=frames, bodies=bodies,
                    scale_deflection=scale_deflection, stations=stations)
    centre, centre_name = _centres(geom, follow, model.body_names)
    allp = geom.all_points()
    rel = allp - centre[:, None] if centre is not None else allp
    extent = np.nanmax(rel, (0, 1)) - np.nanmin(rel, (0, 1)) if rel.shape[1] else np.zeros(3)
    return geom, centre, centre_name, _plane(view, geom, np.nan_to_num(extent))


def frame(model, source, index_or_t=None, ax=None, *, view="auto", scale_deflection=1.0, bodies=None,
          follow="auto", points=True, labels=None, trail=True, legend=True, title=None,
          stations: int = 25, figsize=(6.4, 4.8)):
    """Draw the scene at one time; returns the matplotlib axes.

    Args:
        model: the compiled model.
        source: a :class:`flexmb.Trajectory` (then ``index_or_t`` is a saved index, default the
            last one reached, or a time: the nearest saved one) or a :class:`flexmb.State`
            (``index_or_t``: its time, default 0, for prescribed motions).
        ax: axes to draw on (3-D axes draw in 3-D; 2-D axes take the view's projection, or the
            plane of the largest extents); default a new figure.
        view: ``"auto"`` (a 2-D projection for planar motion, else 3-D), ``"3d"``, two of
            ``"xyz"`` (``"xz"``: x across, z up) or ``(elev, azim)`` for 3-D.
        scale_deflection: factor on modal deflections (stated in the title), or ``"auto"``.
        bodies: the bodies to draw (default all); follow: ``"auto"``: centre the view on the
            first drawn body when the scene is small compared with how far it travels or how
            far it is from the origin (an orbit); a body name; or None (a fixed view).
        points, labels, trail: draw the named points, label them (``None``: when at most six;
            or a list of names), draw their paths up to this time (trajectories).
        title: a line above the time.
    """
    is_traj = isinstance(source, Trajectory)
    if not is_traj and not isinstance(source, State):
        raise SceneError(f"flexmb.plot.frame: expected a flexmb.Trajectory or flexmb.State, got {type(source).__name__}")
    if is_traj:
        # default: the last state reached (the last saved one, or the last before a failure)
        i = int(frame_indices(source)[-1]) if index_or_t is None else nearest_index(source, index_or_t)
        frames = np.arange(i + 1) if trail else np.array([i])
        geom, centre, cname, plane = _prepare(model, source, None, frames, view, bodies, follow,
                                              scale_deflection, stations)
    else:
        geom, centre, cname, plane = _prepare(model, source, index_or_t, None, view, bodies, follow,
                                              scale_deflection, stations)
    if ax is None:
        fig, ax = _new_figure(plane is None, _fit(figsize, geom, centre, plane, legend))
        _margins(fig, legend)
    else:
        three = getattr(ax, "name", "") == "3d"
        if three:
            plane = None
        elif plane is None:  # 2-D axes for a 3-D scene: the plane of its two largest extents
            ext = np.nan_to_num(np.ptp(geom.all_points().reshape(-1, 3), axis=0))
            keep = sorted(np.argsort(ext)[-2:])
            plane = (int(keep[0]), int(keep[1]))
    painter = _Painter(ax, geom, plane, centre, cname, points=points, labels=labels, trail=trail,
                       legend=legend, title=title)
    if plane is None and isinstance(view, (tuple, list)):
        ax.view_init(elev=float(view[0]), azim=float(view[1]))
    painter.draw(geom.n_frames - 1)
    return ax


def animate(model, traj: Trajectory, path=None, *, fps: float = 20, frames=None, view="auto",
            scale_deflection=1.0, bodies=None, follow="auto", points=True, labels=None, trail=True,
            legend=True, title=None, stations: int = 25, figsize=(6.4, 4.8), dpi: int = 80):
    """An animation of a trajectory: a GIF written to ``path`` (returns ``path``), or, with
    ``path=None``, a ``matplotlib.animation.FuncAnimation`` (on a pyplot figure; blitted).

    The GIF is written by Pillow from frames drawn by blitting: the axes, ticks and legend are
    drawn once and only the moving artists per frame.

    Args:
        frames: ``None``: every saved time up to a failure; an ``int``: that many evenly spaced
            saved times (at most one frame per saved time); or a sequence of saved indices.
        fps: frames per second of the GIF; dpi: its resolution (``figsize`` in inches).
        The others as :func:`frame`. The geometry of all frames is computed at once (NumPy on
        the saved poses), so drawing dominates.
    """
    from matplotlib.animation import FuncAnimation

    if not isinstance(traj, Trajectory):
        raise SceneError(f"flexmb.plot.animate: expected a flexmb.Trajectory, got {type(traj).__name__}")
    geom, centre, cname, plane = _prepare(model, traj, None, frames, view, bodies, follow,
                                          scale_deflection, stations)
    fig, ax = _new_figure(plane is None, _fit(figsize, geom, centre, plane, legend), pyplot=path is None)
    painter = _Painter(ax, geom, plane, centre, cname, points=points, labels=labels, trail=trail,
                       legend=legend, title=title)
    if plane is None and isinstance(view, (tuple, list)):
        ax.view_init(elev=float(view[0]), azim=float(view[1]))
    _margins(fig, legend)
    if path is None:
        return FuncAnimation(fig, painter.draw, frames=geom.n_frames, interval=1000.0 / fps, blit=True,
                             init_func=lambda: painter.animated, repeat=True)
    fig.set_dpi(dpi)
    images = _shared_palette(painter.images(fig))
    images[0].save(str(path), format="GIF", save_all=True, append_images=images[1:],
                   duration=max(int(round(1000.0 / fps)), 10), loop=0)
    return path
