"""`hopper-opt animate`: a GIF of a simulated case, from its result folder.

Reads ``trajectory.csv`` (and ``events.csv``, ``metrics.json`` when present)
as ``hopper-opt simulate`` writes them and draws, frame by frame, what the
thesis's snapshot figures (Figs 4.7, 4.13, 5.2) draw once:

* monopod: the ground, the body (a box of b_l x b_w rotated by alpha), the
  wheel (a circle at the body's centre with a mark at the absolute wheel angle
  alpha + beta), the leg as a spring zig-zag from the body to the toe, the toe,
  the time, phase and stride; the camera follows the body horizontally.
* pendulum: the pivot, the rod at theta (theta = pi upright), the wheel at the
  rod's end with a mark at theta + beta, the time and theta - pi.

A result folder does not hold the problem's drawing sizes b_l, b_w, r_rw (or
the pendulum's rho_rw).  They are read from ``metrics.json`` when it carries
them (top level or under ``parameters``); otherwise, or without a
metrics.json, they default to sizes scaled to the leg length at the start
(b_l = 0.95 rho, b_w = 0.2 rho, r_rw = 0.25 rho, the proportions of Tables 4.4,
4.5 and 5.1) and a pendulum of unit length.  A metrics.json that is not a JSON
object, or gives a size that is not a positive number, is refused (exit 2).  As
in hopper_opt.figures.draw_hopper, the wheel is drawn with radius r_rw/2.

Frames are sampled from the trajectory every ``speed/fps`` seconds of
simulated time (the state of the last row at or before the frame's time), so a
run of T seconds gives floor(T*fps/speed) + 1 frames, played at ``fps``.  The
GIF is drawn at 480 x 300 pixels and written whole (a temporary name in the
same folder, then renamed).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from .errors import ProblemFileError
from .results import atomic_path

MONOPOD_NEEDED = ("t", "phase", "y_b", "z_b", "y_t", "z_t", "beta", "alpha")
PENDULUM_NEEDED = ("t", "theta", "beta")
MAX_FRAMES = 3000
FIG_SIZE = (4.8, 3.0)  # inches
DPI = 100


def _read_csv(path: Path, needed: tuple[str, ...], text_cols: tuple[str, ...] = ()) -> dict:
    """The columns of a result CSV as arrays; ProblemFileError naming the
    file, the column and the line for anything missing or malformed."""
    src = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ProblemFileError(src, "", "no such file (expected a case folder written by "
                               "hopper-opt simulate)") from None  # fmt: skip
    except (OSError, UnicodeDecodeError) as e:
        raise ProblemFileError(src, "", f"cannot be read ({e.__class__.__name__}: {e})") from None
    if not rows:
        raise ProblemFileError(src, "", "is empty (expected a header line and rows)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in needed if c not in header]
    if missing:
        raise ProblemFileError(src, missing[0], f"missing column; expected the columns "
                               f"{', '.join(needed)}")  # fmt: skip
    idx = {c: header.index(c) for c in header}
    body = rows[1:]
    out: dict[str, np.ndarray] = {}
    for c in header:
        if c in text_cols:
            vals = []
            for ln, r in enumerate(body, start=2):
                if len(r) != len(header):
                    raise ProblemFileError(
                        src, f"line {ln}", f"has {len(r)} fields, the header {len(header)}"
                    )
                vals.append(r[idx[c]])
            out[c] = np.array(vals, dtype=object)
            continue
        if c not in needed:
            continue
        col = np.empty(len(body))
        for ln, r in enumerate(body, start=2):
            if len(r) != len(header):
                raise ProblemFileError(
                    src, f"line {ln}", f"has {len(r)} fields, the header {len(header)}"
                )
            try:
                col[ln - 2] = float(r[idx[c]])
            except ValueError:
                raise ProblemFileError(src, f"line {ln}, column {c}",
                                       f"{r[idx[c]]!r} is not a number") from None  # fmt: skip
            if not math.isfinite(col[ln - 2]):
                raise ProblemFileError(src, f"line {ln}, column {c}", "expected a finite number")
        out[c] = col
    return out


SIZE_KEYS = ("b_l", "b_w", "r_rw", "rho_rw")


def _read_metrics(path: Path) -> dict | None:
    """The object of a case's metrics.json, None if there is none; ProblemFileError
    naming the file (and the line, or the key) if it cannot be read, is not JSON or
    holds a drawing size that is not a positive number."""
    src = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as e:
        raise ProblemFileError(src, "", f"cannot be read ({e.__class__.__name__}: {e})") from None
    try:
        m = json.loads(text)
    except json.JSONDecodeError as e:
        raise ProblemFileError(src, f"line {e.lineno}, column {e.colno}", f"is not valid JSON "
                               f"({e.msg}); expected the metrics.json of hopper-opt simulate "
                               "(simulate the case again, or delete it to draw with the default sizes)") from None  # fmt: skip
    except (ValueError, RecursionError) as e:  # numbers too long, nesting too deep
        raise ProblemFileError(src, "", f"is not valid JSON ({e})") from None
    if not isinstance(m, dict):
        raise ProblemFileError(src, "", f"expected a JSON object (the metrics of a case), not "
                               f"a {type(m).__name__}")  # fmt: skip
    params = m.get("parameters", {})
    if not isinstance(params, dict):
        raise ProblemFileError(src, "parameters", f"expected an object of the case's values, "
                               f"not {params!r:.40}")  # fmt: skip
    for where, values in (("", m), ("parameters.", params)):
        for k in SIZE_KEYS:
            v = values.get(k)
            if k in values and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                    and math.isfinite(v) and v > 0):  # fmt: skip
                raise ProblemFileError(src, where + k, f"expected a drawing size in m (a "
                                       f"positive number), not {v!r:.40}")  # fmt: skip
    return m


def _sizes(folder: Path, model: str, leg: float) -> dict[str, float]:
    """Drawing sizes: from metrics.json if it holds them, else scaled defaults."""
    if model == "pendulum":
        sizes = {"rho_rw": 1.0, "r_rw": 0.15}
    else:
        sizes = {"b_l": 0.95 * leg, "b_w": 0.2 * leg, "r_rw": 0.25 * leg}
    m = _read_metrics(folder / "metrics.json")
    if m is not None:
        found = {}
        for src in (m, m.get("parameters", {})):
            found.update({k: float(src[k]) for k in SIZE_KEYS if k in src})
        if model == "pendulum" and "rho_rw" in found and "r_rw" not in found:
            found["r_rw"] = 0.15 * found["rho_rw"]
        sizes.update({k: v for k, v in found.items() if k in sizes})
    return sizes


def frame_count(t0: float, t1: float, fps: int, speed: float) -> int | float:
    """How many frames :func:`frame_times` gives: a whole number, or inf when the
    frame step speed/fps underflows; computed without making the frames."""
    step = speed / fps
    n = (t1 - t0) / step if step > 0 else math.inf
    return math.floor(n + 1e-9) + 1 if math.isfinite(n) else math.inf


def _count(n: int | float) -> str:
    """A frame count for a message: exact when small, else 3 digits."""
    return str(n) if isinstance(n, int) and n < 10**9 else f"{float(n):.3g}"


def frame_times(
    t0: float, t1: float, fps: int, speed: float, max_frames: int = MAX_FRAMES
) -> np.ndarray:
    """Simulated times of the frames: every speed/fps seconds from t0 to t1;
    ValueError for more than ``max_frames``."""
    n = frame_count(t0, t1, fps, speed)
    if n > max_frames:
        raise ValueError(f"{_count(n)} frames, more than {max_frames}")
    return t0 + (speed / fps) * np.arange(int(n))


def _rows_at(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the last trajectory row at or before each frame time (event
    rows hold the state after the reset, so they win at equal times)."""
    return np.clip(np.searchsorted(t, times + 1e-12, side="right") - 1, 0, len(t) - 1)


def _spring(yb, zb, yt, zt, amp, n=12):
    s = np.linspace(0.0, 1.0, n + 1)
    dy, dz = yt - yb, zt - zb
    L = math.hypot(dy, dz) or 1.0
    k = np.arange(n + 1)
    wig = np.where((k % 2 == 1) & (s > 0.15) & (s < 0.85), amp, 0.0) * np.where(k % 4 == 1, 1, -1)
    return yb + s * dy + wig * (-dz / L), zb + s * dz + wig * (dy / L)


def _time_fmt(step: float) -> str:
    decimals = max(2, int(math.ceil(-math.log10(step))) + 1) if step < 0.01 else 2
    return f"{{:.{decimals}f}}"


def _monopod_frames(fig, ax, tr, ev, sizes, times, rows):
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    yb, zb, yt, zt = tr["y_b"], tr["z_b"], tr["y_t"], tr["z_t"]
    alpha, beta, phase = tr["alpha"], tr["beta"], tr["phase"]
    leg = sizes["leg"]
    bl, bw, r = sizes["b_l"], sizes["b_w"], sizes["r_rw"]
    zlo = -0.12 * leg
    zhi = max(float(np.max(zb)), float(np.max(zt))) + 0.55 * leg
    height = zhi - zlo
    width = height * (FIG_SIZE[0] / FIG_SIZE[1]) * 0.92
    ax.set_ylim(zlo, zhi)
    ax.set_aspect("equal", adjustable="box")
    # ground: a line and hatch ticks fixed in the world, so the motion shows
    y_lo, y_hi = float(np.min(yb)) - width, float(np.max(yb)) + width
    gap = 0.25 * leg
    ticks = np.arange(math.floor(y_lo / gap) * gap, y_hi + gap, gap)
    ax.axhline(0.0, color="0.25", lw=1.4, zorder=1)
    hatch = LineCollection([[(y, 0.0), (y - 0.4 * gap, -0.4 * gap)] for y in ticks],
                           colors="0.55", lw=0.8, zorder=1)  # fmt: skip
    ax.add_collection(hatch)
    (box,) = ax.plot([], [], color="k", lw=1.4, zorder=3)
    wheel = plt.Circle((0, 0), 0.5 * r, fill=False, color="tab:red", lw=1.3, zorder=4)
    ax.add_patch(wheel)
    (mark,) = ax.plot([], [], color="tab:red", lw=1.3, zorder=4)
    (spring,) = ax.plot([], [], color="tab:blue", lw=1.2, zorder=2)
    (toe,) = ax.plot([], [], "o", color="tab:blue", ms=4, zorder=3)
    label = ax.text(
        0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize=8, family="monospace"
    )
    # the camera moves: no x ticks (the ground's hatch shows the motion, the text y_b)
    ax.set_xticks([])
    ax.set_ylabel("z [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    corners = np.array([[-bl / 2, -bw / 2], [bl / 2, -bw / 2], [bl / 2, bw / 2],
                        [-bl / 2, bw / 2], [-bl / 2, -bw / 2]])  # fmt: skip
    touchdowns = np.sort(ev.get("touchdown", np.zeros(0)))
    tf = _time_fmt(float(times[1] - times[0]) if len(times) > 1 else 1.0)
    amp = 0.05 * leg

    def draw(k: int) -> None:
        i = rows[k]
        ca_, sa_ = math.cos(alpha[i]), math.sin(alpha[i])
        pts = corners @ np.array([[ca_, -sa_], [sa_, ca_]]).T + (yb[i], zb[i])
        box.set_data(pts[:, 0], pts[:, 1])
        wheel.center = (yb[i], zb[i])
        ang = alpha[i] + beta[i]
        mark.set_data(
            [yb[i], yb[i] + 0.5 * r * math.cos(ang)], [zb[i], zb[i] + 0.5 * r * math.sin(ang)]
        )
        spring.set_data(*_spring(yb[i], zb[i], yt[i], zt[i], amp))
        toe.set_data([yt[i]], [zt[i]])
        ax.set_xlim(yb[i] - width / 2, yb[i] + width / 2)
        n_td = int(np.searchsorted(touchdowns, times[k] + 1e-12, side="right"))
        label.set_text(f"t = {tf.format(times[k])} s  {phase[i]:<7s} stride {n_td}\n"
                       f"y_b = {yb[i]:6.3f} m  alpha = {math.degrees(alpha[i]):+6.2f} deg")  # fmt: skip

    # what moves (the camera follows the body: the ground's hatch too), in drawing order
    return draw, [hatch, spring, box, toe, wheel, mark, label]


def _pendulum_frames(fig, ax, tr, sizes, times, rows):
    import matplotlib.pyplot as plt

    theta, beta = tr["theta"], tr["beta"]
    L, r = sizes["rho_rw"], sizes["r_rw"]
    cz = -L * np.cos(theta[rows])
    zlo = min(-0.25 * L, float(np.min(cz)) - 1.3 * r)
    zhi = max(0.25 * L, float(np.max(cz)) + 1.3 * r)
    half = 0.5 * (zhi - zlo) * FIG_SIZE[0] / FIG_SIZE[1] * 0.9
    ax.set_xlim(-half, half)
    ax.set_ylim(zlo, zhi)
    ax.set_aspect("equal", adjustable="box")
    # the pivot on its stand
    ax.plot([-0.08 * L, 0.0, 0.08 * L, -0.08 * L], [-0.08 * L, 0.0, -0.08 * L, -0.08 * L],
            color="0.3", lw=1.2, zorder=1)  # fmt: skip
    ax.plot([-0.2 * L, 0.2 * L], [-0.08 * L, -0.08 * L], color="0.25", lw=1.4, zorder=1)
    (rod,) = ax.plot([], [], color="k", lw=2.0, zorder=2)
    wheel = plt.Circle((0, 0), r, fill=False, color="tab:red", lw=1.5, zorder=3)
    ax.add_patch(wheel)
    (mark,) = ax.plot([], [], color="tab:red", lw=1.5, zorder=3)
    (pivot,) = ax.plot([0], [0], "o", color="k", ms=4, zorder=4)
    label = ax.text(
        0.98,
        0.04,
        "",
        transform=ax.transAxes,
        va="bottom",
        ha="right",
        fontsize=8,
        family="monospace",
    )
    ax.set_xlabel("y [m]", fontsize=8)
    ax.set_ylabel("z [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    tf = _time_fmt(float(times[1] - times[0]) if len(times) > 1 else 1.0)

    def draw(k: int) -> None:
        i = rows[k]
        cy, cz = L * math.sin(theta[i]), -L * math.cos(theta[i])
        rod.set_data([0.0, cy], [0.0, cz])
        wheel.center = (cy, cz)
        ang = theta[i] + beta[i]
        mark.set_data([cy, cy + r * math.sin(ang)], [cz, cz - r * math.cos(ang)])
        label.set_text(f"t = {tf.format(times[k])} s\n"
                       f"theta - pi = {math.degrees(theta[i] - math.pi):+6.2f} deg")  # fmt: skip

    # what moves, in drawing order (the pivot does not, but is drawn over the rod)
    return draw, [rod, wheel, mark, pivot, label]


def _frames(fig, ax, draw, moving: list, n: int) -> list:
    """The n frames as RGB images: what does not move (axes, ground line, labels, title)
    drawn once, then per frame only what moves, over a copy of that (blitting: a whole
    figure drawn per frame spent most of its time on the tick labels' text); the moving
    texts (the time and state label) are written by PIL with the same font, size, colour
    and place (matplotlib's glyph rendering took 18 ms a frame for two lines)."""
    from matplotlib.text import Text
    from PIL import Image, ImageDraw

    texts = [a for a in moving if isinstance(a, Text)]
    shapes = [a for a in moving if not isinstance(a, Text)]
    for a in moving:
        a.set_animated(True)
    canvas = fig.canvas
    draw(0)  # the limits of a frame (the camera's width: the axes' box, of equal aspect, is
    canvas.draw()  # the one of every frame)
    background = canvas.copy_from_bbox(fig.bbox)
    size = canvas.get_width_height()
    writers = [_TextWriter(t, fig) for t in texts]
    frames = []
    for k in range(n):
        draw(k)
        canvas.restore_region(background)
        for a in shapes:
            ax.draw_artist(a)
        for spine in ax.spines.values():  # over what moves, as in a whole drawing
            ax.draw_artist(spine)
        im = Image.frombuffer("RGBA", size, canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
        im = im.convert("RGB")
        if writers:
            pen = ImageDraw.Draw(im)
            for w in writers:
                w.write(pen)
        frames.append(im)
    return frames


class _TextWriter:
    """Writes a matplotlib Text's current string onto a PIL image: its font file and size
    in pixels, its colour, its anchor point and alignment (left/right, top/bottom), lines
    1.2 font sizes apart as matplotlib's."""

    def __init__(self, text, fig):
        from matplotlib import colors
        from matplotlib.font_manager import findfont
        from PIL import ImageFont

        self.text = text
        self.px = text.get_fontsize() * fig.dpi / 72.0
        self.font = ImageFont.truetype(findfont(text.get_fontproperties()), round(self.px))
        self.fill = tuple(round(255 * c) for c in colors.to_rgb(text.get_color()))
        x, y = text.get_transform().transform(text.get_position())
        self.x, self.y = float(x), fig.bbox.height - float(y)  # (PIL: from the top)
        self.ha, self.va = text.get_horizontalalignment(), text.get_verticalalignment()

    def write(self, pen) -> None:
        lines = self.text.get_text().split("\n")
        step = 1.2 * self.px
        top = self.y if self.va == "top" else self.y - step * (len(lines) - 1) - self.px
        for i, line in enumerate(lines):
            x = self.x
            if self.ha == "right":
                x -= pen.textlength(line, font=self.font)
            pen.text((x, top + i * step), line, font=self.font, fill=self.fill, anchor="la")


def _gif_frames(frames: list) -> list:
    """The RGB frames in one palette (white and black exactly, and the first frame's other
    main colours), each mapped to it without dithering: the GIF writer's own palette per
    frame took 24 ms a frame, 10 s of a 401-frame animation."""
    from PIL import Image

    first = frames[0].quantize(colors=254, method=Image.Quantize.MEDIANCUT)
    found = (first.getpalette() or [])[: 3 * 254]
    # white and black exactly; near-white and near-black entries left out (PIL maps to a
    # palette in buckets of a few levels: the background came out 252 grey with them)
    rgb = [tuple(found[i : i + 3]) for i in range(0, len(found), 3)]
    rgb = [c for c in rgb if not (min(c) >= 247 or max(c) <= 8)]
    colours = [255, 255, 255, 0, 0, 0] + [v for c in rgb for v in c]
    colours += [0, 0, 0] * (256 - len(colours) // 3)
    palette = Image.new("P", (1, 1))
    palette.putpalette(colours)
    return [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]


def animate_case(folder: Path, out: Path, fps: int = 25, speed: float = 0.5) -> dict:
    """Write the GIF of one case folder; returns frames, size and timing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    if not folder.is_dir():
        raise ProblemFileError(str(folder), "", "is not a folder (expected a case folder written "
                               "by hopper-opt simulate, e.g. results/standing/reaction_wheel)")  # fmt: skip
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= 100:
        raise ProblemFileError(
            "--fps", "", f"expected a whole number of frames per second from 1 to 100, got {fps!r}"
        )
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ProblemFileError(
            "--speed", "", f"expected a positive playback speed (1 = real time), got {speed!r}"
        )
    tpath = folder / "trajectory.csv"
    try:
        with open(tpath, encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().strip().split(",")]
    except FileNotFoundError:
        raise ProblemFileError(str(tpath), "", "no such file (expected a case folder written by "
                               "hopper-opt simulate with outputs.trajectory true)") from None  # fmt: skip
    except (OSError, UnicodeDecodeError) as e:
        raise ProblemFileError(
            str(tpath), "", f"cannot be read ({e.__class__.__name__}: {e})"
        ) from None
    model = "monopod" if "y_b" in header else "pendulum"
    if model == "monopod":
        tr = _read_csv(tpath, MONOPOD_NEEDED, text_cols=("phase",))
    elif "theta" in header:
        tr = _read_csv(tpath, PENDULUM_NEEDED)
    else:
        raise ProblemFileError(str(tpath), "header", "expected the monopod columns (t, phase, y_b, z_b, "
                               "y_t, z_t, beta, alpha, ...) or the pendulum's (t, theta, beta, ...)")  # fmt: skip
    t = tr["t"]
    if t.size < 1:
        raise ProblemFileError(str(tpath), "", "has no rows")
    if np.any(np.diff(t) < 0):
        bad = int(np.nonzero(np.diff(t) < 0)[0][0]) + 3
        raise ProblemFileError(str(tpath), f"line {bad}, column t", "time must not decrease")
    ev: dict[str, np.ndarray] = {}
    epath = folder / "events.csv"
    if model == "monopod" and epath.exists():
        e = _read_csv(epath, ("t",), text_cols=("event",))
        if "event" in e:
            ev = {name: e["t"][e["event"] == name] for name in set(e["event"])}
    if model == "monopod":
        leg = float(math.hypot(tr["y_t"][0] - tr["y_b"][0], tr["z_t"][0] - tr["z_b"][0])) or 0.2
        sizes = _sizes(folder, model, leg)
        sizes["leg"] = leg
    else:
        sizes = _sizes(folder, model, 1.0)
    n_frames = frame_count(float(t[0]), float(t[-1]), fps, speed)
    if n_frames > MAX_FRAMES:  # before the frame times are made: a tiny --speed makes ~1e300
        raise ProblemFileError("--speed", "", f"{t[-1] - t[0]:g} s at {fps} frames/s and speed {speed:g} "
                               f"makes {_count(n_frames)} frames, more than {MAX_FRAMES}; raise --speed or lower --fps")  # fmt: skip
    times = frame_times(float(t[0]), float(t[-1]), fps, speed)
    rows = _rows_at(t, times)
    t_start = time.perf_counter()
    fig, ax = plt.subplots(figsize=FIG_SIZE, dpi=DPI)
    try:
        if model == "monopod":
            draw, moving = _monopod_frames(fig, ax, tr, ev, sizes, times, rows)
        else:
            draw, moving = _pendulum_frames(fig, ax, tr, sizes, times, rows)
        where = folder.resolve()  # (a relative "case" folder has no parent name)
        ax.set_title(f"{where.parent.name}/{where.name}  ({speed:g} x real time)", fontsize=8)
        fig.subplots_adjust(
            left=0.12, right=0.98, bottom=0.14 if model == "pendulum" else 0.04, top=0.92
        )
        out = Path(out)
        frames = _gif_frames(_frames(fig, ax, draw, moving, times.size))
        with atomic_path(out, ".gif") as tmp:
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / fps), loop=0)  # fmt: skip
    finally:
        plt.close(fig)
    return {"frames": int(times.size), "bytes": out.stat().st_size, "model": model,
            "seconds_simulated": float(t[-1] - t[0]), "wall_time_s": time.perf_counter() - t_start}  # fmt: skip


def run_animate(args) -> int:
    """The CLI: ``hopper-opt animate RESULT_DIR [--out GIF] [--fps N] [--speed X]``."""
    folder = Path(args.result_dir)
    out = Path(args.out) if getattr(args, "out", None) else folder / "animation.gif"
    if out.suffix.lower() != ".gif":
        raise ProblemFileError(str(out), "--out", "expected a file name ending in .gif")
    info = animate_case(folder, out, fps=args.fps, speed=args.speed)
    if not getattr(args, "quiet", False):
        print(f"{folder}: {info['frames']} frames ({info['seconds_simulated']:.3g} s at {args.speed:g} x, "
              f"{args.fps} frames/s), {info['bytes'] / 1e6:.2f} MB in {info['wall_time_s']:.1f} s -> {out}")  # fmt: skip
    return 0
