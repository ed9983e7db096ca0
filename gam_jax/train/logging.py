"""Where training reports go: a console progress bar, TensorBoard, optionally W&B.

Only process 0 writes. Scalars arrive as a flat ``{name: float}`` dict per logged step;
images as uint8 (H, W, 3) arrays.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from gam_jax.train.config import LogConfig

log = logging.getLogger(__name__)

# The console line shows these (when present), in this order.
CONSOLE = ("loss", "loss_action", "loss_feat", "loss_depth", "grad_norm")


class Reporter:
    """Console + TensorBoard (+ W&B) writer of one run."""

    def __init__(
        self,
        cfg: LogConfig,
        workdir: Path,
        *,
        total_steps: int,
        start_step: int,
        enabled: bool = True,
        run_name: str = "",
        config_dict: dict | None = None,
    ):
        self.cfg = cfg
        self.enabled = enabled
        self.total = total_steps
        self.start = start_step
        self.t0 = time.time()
        self._bar = None
        self._tb = None
        self._wandb = None
        if not enabled:
            return
        if cfg.progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=total_steps, initial=start_step, desc="train", unit="step", dynamic_ncols=True
            )
        if cfg.tensorboard:
            from tensorboardX import SummaryWriter

            # A resumed run's events replace those an earlier call wrote after start_step
            # (steps it redoes), not add to them: TensorBoard drops the older files' events
            # at or after a purge step.
            purge = start_step + 1 if start_step else None
            self._tb = SummaryWriter(str(workdir / "tb"), purge_step=purge)
        if cfg.wandb:
            try:
                import wandb
            except ImportError:
                raise ImportError(
                    "LogConfig.wandb=True needs the wandb package (pip install wandb)"
                ) from None
            self._wandb = wandb.init(
                project=cfg.wandb_project, name=run_name, config=config_dict, dir=str(workdir)
            )

    def scalars(self, step: int, values: dict[str, float], console: bool = True) -> None:
        """Logs ``values`` at ``step`` to TensorBoard / W&B and, with ``console``, the
        progress bar's (or log line's) metrics; False keeps the console as it is (values
        the bar does not show, announced by :meth:`message`)."""
        if not self.enabled:
            return
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(k, float(v), step)
            self._tb.flush()
        if self._wandb is not None:
            self._wandb.log(values, step=step)
        if not console:
            return
        shown = console_values(values)
        if self._bar is not None:
            self._bar.set_postfix(shown, refresh=False)
            self._bar.n = step
            self._bar.refresh()
        else:  # a line per log step (shown by gam_jax.utils.console's handler)
            parts = " ".join(f"{k}={v}" for k, v in shown.items())
            log.info("step %d/%d %s", step, self.total, parts)

    def image(self, step: int, tag: str, image: np.ndarray) -> None:
        if not self.enabled:
            return
        if self._tb is not None:
            self._tb.add_image(tag, image, step, dataformats="HWC")
            self._tb.flush()
        if self._wandb is not None:
            import wandb

            self._wandb.log({tag: wandb.Image(image)}, step=step)

    def message(self, text: str) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(text)
        else:
            print(text, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()


def console_values(values: dict[str, float]) -> dict[str, str]:
    """The scalars the console shows, formatted: losses (4 digits) then speed (3)."""
    shown = {k: f"{values[k]:.4g}" for k in CONSOLE if k in values}
    for k in ("samples_per_s", "step_ms", "data_wait_ms", "mfu"):
        if k in values:
            shown[k] = f"{values[k]:.3g}"
    return shown


def depth_panel(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Predicted vs true depth maps (V, S, S) side by side as one uint8 (2S, V S, 3) image
    (top row prediction, bottom row truth), each map normalised by the truth's range."""
    rows = []
    v = true.shape[0]
    lo = [
        np.nanpercentile(true[i][mask[i]] if mask is not None and mask[i].any() else true[i], 2)
        for i in range(v)
    ]
    hi = [
        np.nanpercentile(true[i][mask[i]] if mask is not None and mask[i].any() else true[i], 98)
        for i in range(v)
    ]
    for maps in (pred, true):
        row = [np.clip((maps[i] - lo[i]) / max(hi[i] - lo[i], 1e-6), 0, 1) for i in range(v)]
        rows.append(np.concatenate(row, axis=1))
    grey = (np.concatenate(rows, axis=0) * 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=-1)
