"""A run's loss curve as a PNG, drawn with Pillow (no plotting library needed).

    loss_curve(summary["loss_steps"], summary["losses"], "runs/demo/plots/loss.png")

The raw per-step loss is drawn light, its exponential moving average dark, each named in
the legend with its last value (the console prints the raw one); the axes are labelled
(step, loss) and the y axis is logarithmic when the losses span more than a factor of 10.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

SIZE = (720, 440)  # pixels
MARGIN = (76, 20, 44, 44)  # left, right, top, bottom (room for the axis labels, legend)
RAW, SMOOTH, AXIS, GRID = (170, 200, 235), (20, 80, 170), (40, 40, 40), (225, 225, 225)


def ema(values: np.ndarray, span: int) -> np.ndarray:
    """(N,) exponential moving average with weight 2 / (span + 1), bias-corrected (as
    Adam's moments) so that the first values are not pulled towards the first one."""
    a = 2.0 / (span + 1)
    out = np.empty(len(values), np.float64)
    acc = 0.0
    for i, v in enumerate(values):
        acc = a * float(v) + (1 - a) * acc
        out[i] = acc / (1 - (1 - a) ** (i + 1))
    return out


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if hi <= lo:
        return [lo]
    step = 10 ** math.floor(math.log10((hi - lo) / n))
    for m in (1, 2, 5, 10):
        if (hi - lo) / (step * m) <= n:
            step *= m
            break
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _log_ticks(lo: float, hi: float) -> list[float]:
    """log10 positions of 1-2-5 values (all of 1..9 when that gives fewer than 3) in
    [10**lo, 10**hi]."""
    for mults in ((1, 2, 5), tuple(range(1, 10))):
        vals = [m * 10.0**k for k in range(math.floor(lo), math.ceil(hi) + 1) for m in mults]
        out = [math.log10(v) for v in vals if lo - 1e-9 <= math.log10(v) <= hi + 1e-9]
        if len(out) >= 3:
            return out
    return out


def legend(losses: np.ndarray, smooth: np.ndarray, span: int) -> tuple[str, str]:
    """The two curves' legend entries with their last values: the raw per-step loss as the
    console prints it (4 decimals) and its moving average, named as such (the two differ
    and should not be confused)."""
    raw = f"loss per step (first {losses[0]:.4f}, last {losses[-1]:.4f})"
    avg = f"moving average over ~{span} steps (last {smooth[-1]:.4f})"
    return raw, avg


def _vertical_text(img, text: str, center: tuple[int, int], fill) -> None:
    """``text`` rotated 90 degrees (reading upwards) centred at ``center`` on ``img``."""
    from PIL import Image, ImageDraw

    probe = ImageDraw.Draw(img)
    w, h = int(probe.textlength(text)) + 2, 12
    label = Image.new("RGB", (w, h), "white")
    ImageDraw.Draw(label).text((1, 0), text, fill=fill)
    label = label.rotate(90, expand=True)
    img.paste(label, (center[0], center[1] - label.height // 2))


def loss_curve(steps, losses, path: str | Path, title: str = "training loss") -> Path:
    """Writes the curve of ``losses`` (N,) over ``steps`` (N,) to ``path``; returns it.

    Non-finite losses are left out. Raises ValueError when no finite loss remains."""
    from PIL import Image, ImageDraw

    steps = np.asarray(steps, np.float64)
    losses = np.asarray(losses, np.float64)
    if steps.shape != losses.shape or steps.ndim != 1:
        raise ValueError(f"loss_curve: steps {steps.shape} and losses {losses.shape} differ")
    keep = np.isfinite(losses)
    steps, losses = steps[keep], losses[keep]
    if not len(losses):
        raise ValueError("loss_curve: no finite loss to plot")
    span = max(1, len(losses) // 20)
    smooth = ema(losses, span)
    log_y = losses.min() > 0 and losses.max() / losses.min() > 10
    f = np.log10 if log_y else (lambda x: np.asarray(x, np.float64))
    y_lo, y_hi = float(f(losses.min())), float(f(losses.max()))
    if y_hi - y_lo < 1e-12:
        y_lo, y_hi = y_lo - 0.5, y_hi + 0.5
    x_lo, x_hi = float(steps.min()), float(max(steps.max(), steps.min() + 1))
    W, H = SIZE
    left, right, top, bottom = MARGIN
    pw, ph = W - left - right, H - top - bottom

    def xy(x, y):
        px = left + (np.asarray(x) - x_lo) / (x_hi - x_lo) * pw
        py = top + (1 - (f(y) - y_lo) / (y_hi - y_lo)) * ph
        return list(zip(px.tolist(), py.tolist(), strict=True))

    img = Image.new("RGB", SIZE, "white")
    d = ImageDraw.Draw(img)
    y_ticks = _log_ticks(y_lo, y_hi) if log_y else _ticks(y_lo, y_hi)
    for t in y_ticks:
        py = top + (1 - (t - y_lo) / (y_hi - y_lo)) * ph
        d.line([(left, py), (left + pw, py)], fill=GRID)
        label = f"{10**t:.3g}" if log_y else f"{t:.3g}"
        d.text((left - 8 - d.textlength(label), py - 6), label, fill=AXIS)
    for t in _ticks(x_lo, x_hi):
        px = left + (t - x_lo) / (x_hi - x_lo) * pw
        d.line([(px, top + ph), (px, top + ph + 4)], fill=AXIS)
        d.text((px - 10, top + ph + 8), f"{t:.0f}", fill=AXIS)
    d.rectangle([left, top, left + pw, top + ph], outline=AXIS)
    if len(losses) > 1:
        d.line(xy(steps, losses), fill=RAW, width=1)
        d.line(xy(steps, smooth), fill=SMOOTH, width=2)
    else:
        (p,) = xy(steps, losses)
        d.ellipse([p[0] - 3, p[1] - 3, p[0] + 3, p[1] + 3], fill=SMOOTH)
    scale = " (log scale)" if log_y else ""
    d.text((left, 4), f"{title}{scale}", fill=AXIS)
    raw_text, smooth_text = legend(losses, smooth, span)
    d.line([(left, 24), (left + 18, 24)], fill=RAW, width=2)
    d.text((left + 24, 18), raw_text, fill=AXIS)
    x2 = left + 24 + int(d.textlength(raw_text)) + 24
    d.line([(x2, 24), (x2 + 18, 24)], fill=SMOOTH, width=2)
    d.text((x2 + 24, 18), smooth_text, fill=AXIS)
    d.text((left + pw // 2 - 12, H - 16), "step", fill=AXIS)
    _vertical_text(img, "loss" + (" (log)" if log_y else ""), (6, top + ph // 2), AXIS)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    img.save(tmp)
    tmp.replace(path)
    return path
