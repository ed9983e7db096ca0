"""The trainer's config: one ``TrainConfig`` holding model, data, optimizer, mesh,
checkpoint and logging settings, validated at construction and saved with every
checkpoint.

Geometry has one source, the model config: history H, chunk C and image side S are
copied into the data window and augmentation when a ``TrainConfig`` is built (and handed
to the evaluator); views and action / proprio dims must match the data's sample layout. On
the command line a data geometry value that disagrees with the model is an error naming
both fields (:func:`check_geometry_overrides`).

Presets (:func:`get_config`): ``gam-giant-pretrain`` (the paper), ``gam-giant-posttrain``
(the reference's post-training recipe; both on :func:`giant_model`), ``demo`` (gam-small,
minutes on a CPU, ending in a simulator evaluation), ``first-hour-gpu`` (the demo loop from
scratch on one GPU) and ``tiny`` (gam-tiny on synthetic batches: seconds to compile; the
tests and notebooks start from it).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.window import WindowConfig
from gam_jax.models import gam
from gam_jax.models.gam.config import GAMConfig

REMAT = ("none", "dots_saveable", "full")
# The data pipeline's fixed sample layout (gam_jax/batch.py): two views, 7-d action/proprio.
DATA_VIEWS, DATA_ACTION_DIM, DATA_PROPRIO_DIM = 2, 7, 7


def _bad(obj, field: str, why: str):
    raise ValueError(f"{type(obj).__name__}.{field}: {why} (got {getattr(obj, field)!r})")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """AdamW with three learning-rate groups and a schedule.

    The learning rate of a group is ``lr * lr_mult_<group> * schedule(step)``. Groups:
    ``backbone`` (DA3 blocks after the trainability boundary), ``predictor`` and
    ``action_head``; frozen parameters get no optimizer state at all.
    """

    lr: float = 5.16e-5
    """Base learning rate (the backbone's in the paper)."""
    lr_mult_backbone: float = 1.0
    """Multiplier of the trained DA3 blocks."""
    lr_mult_predictor: float = 10.0
    """Multiplier of the causal future predictor (paper: 5.16e-4 = 10x)."""
    lr_mult_action_head: float = 10.0
    """Multiplier of the action head (paper: 10x)."""
    schedule: Literal["constant", "cosine"] = "constant"
    """``constant`` (paper pretraining) or ``cosine`` decay after warm-up."""
    warmup_steps: int = 0
    """Linear warm-up from 0 over this many steps."""
    final_lr_fraction: float = 0.01
    """Cosine schedule: the learning rate at the last step as a fraction of the peak."""
    weight_decay: float = 0.0
    """Decoupled weight decay (AdamW)."""
    b1: float = 0.9
    """Adam beta 1."""
    b2: float = 0.999
    """Adam beta 2."""
    eps: float = 1e-6
    """Adam epsilon (paper: 1e-6)."""
    clip_norm: float = 1.0
    """Global gradient-norm clip; 0 disables it."""

    def __post_init__(self):
        for f in ("lr", "lr_mult_backbone", "lr_mult_predictor", "lr_mult_action_head"):
            if not getattr(self, f) >= 0:
                _bad(self, f, "must be >= 0")
        if self.schedule not in ("constant", "cosine"):
            _bad(self, "schedule", "must be 'constant' or 'cosine'")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            _bad(self, "warmup_steps", "must be an int >= 0")
        if not 0 <= self.final_lr_fraction <= 1:
            _bad(self, "final_lr_fraction", "must be in [0, 1]")
        for f in ("weight_decay", "clip_norm"):
            if getattr(self, f) < 0:
                _bad(self, f, "must be >= 0")
        for f in ("b1", "b2"):
            if not 0 <= getattr(self, f) < 1:
                _bad(self, f, "must be in [0, 1)")
        if self.eps <= 0:
            _bad(self, "eps", "must be > 0")


@dataclasses.dataclass(frozen=True)
class MeshConfig:
    """The device mesh (axes ``data`` x ``fsdp``) and the parameter sharding rules."""

    data: int = -1
    """Data-parallel axis size; -1 fills the devices left after ``fsdp``."""
    fsdp: int = 1
    """FSDP axis size (params and optimizer state sharded over it); -1 fills."""
    rules: tuple[str, ...] = ()
    """Extra sharding rules ``"REGEX=SPEC"`` tried in order before the default, over
    ``/``-joined parameter paths; SPEC is ``fsdp`` (largest divisible dimension),
    ``replicate`` or a comma list per dimension like ``None,fsdp``."""
    min_shard_mb: float = 4.0
    """Arrays smaller than this are replicated by the default ``fsdp`` rule."""

    def __post_init__(self):
        for f in ("data", "fsdp"):
            v = getattr(self, f)
            if not isinstance(v, int) or (v < 1 and v != -1):
                _bad(self, f, "must be a positive int or -1 (fill)")
        if self.data == -1 and self.fsdp == -1:
            _bad(self, "fsdp", "only one of data and fsdp may be -1")
        for i, r in enumerate(self.rules):
            if "=" not in r:
                raise ValueError(f"MeshConfig.rules[{i}]: expected 'REGEX=SPEC', got {r!r}")
        if self.min_shard_mb < 0:
            _bad(self, "min_shard_mb", "must be >= 0")


@dataclasses.dataclass(frozen=True)
class CheckpointConfig:
    """orbax checkpoints of the whole training state."""

    every: int = 1000
    """Save every this many steps (and at the end, and on SIGTERM / SIGINT)."""
    keep: int = 3
    """Keep the newest this many checkpoints ..."""
    keep_period: int = 0
    """... plus every checkpoint whose step is a multiple of this (0: none)."""
    async_save: bool = True
    """Write in a background thread while training goes on."""
    policy: bool = True
    """Write a params-only policy directory (``policy_STEP``) beside every checkpoint."""
    resume: bool = True
    """Continue from the newest complete checkpoint in the work directory."""

    def __post_init__(self):
        for f in ("every", "keep"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 1:
                _bad(self, f, "must be an int >= 1")
        if not isinstance(self.keep_period, int) or self.keep_period < 0:
            _bad(self, "keep_period", "must be an int >= 0")


@dataclasses.dataclass(frozen=True)
class LogConfig:
    """Console, TensorBoard and (optionally) W&B."""

    every: int = 10
    """Log scalars every this many steps."""
    tensorboard: bool = True
    """Write TensorBoard event files under ``WORKDIR/tb``."""
    depth_image_every: int = 0
    """Every this many steps log an image of predicted vs true future depth (0: off)."""
    wandb: bool = False
    """Also log to Weights & Biases (needs ``wandb`` installed)."""
    wandb_project: str = "gam_jax"
    """W&B project name."""
    progress: bool = True
    """Show a progress bar on the console (process 0 only)."""
    holdout_every: int = 500
    """With ``data.holdout``: every this many steps (and at the last) log the loss of the
    held-out episodes' windows (``holdout/*``; :mod:`gam_jax.train.holdout`)."""
    holdout_batches: int = 4
    """Batches of held-out windows per such loss (the same ones each time)."""

    def __post_init__(self):
        if not isinstance(self.every, int) or self.every < 1:
            _bad(self, "every", "must be an int >= 1")
        for f in ("holdout_every", "holdout_batches"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 1:
                _bad(self, f, "must be an int >= 1")
        if not isinstance(self.depth_image_every, int) or self.depth_image_every < 0:
            _bad(self, "depth_image_every", "must be an int >= 0")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """MJX evaluation on the training accelerators: periodic (during training) and final
    (``launch/pretrain.py``, after the last checkpoint)."""

    every: int = 0
    """Periodic: every this many steps (0: off)."""
    suite: str = "all"
    """Periodic: task suite or comma-separated task names."""
    episodes: int = 2
    """Periodic: nominal episodes per task."""
    num_envs: int = 20
    """Worlds simulated together (periodic and final; never more than there are episodes)."""
    final: bool = False
    """After training, evaluate the newest policy directory on ``final_suite`` (nominal
    and ``final_perturb``), write ``WORKDIR/eval/`` and print the success table
    (``launch/pretrain.py`` only; skipped when the run stopped early)."""
    final_suite: str = "all"
    """Final: task suite or comma-separated task names."""
    final_episodes: int = 2
    """Final: episodes per task and per suite (nominal, each level of ``final_perturb``)."""
    final_perturb: tuple[str, ...] = ("camera:3",)
    """Final: perturbation suites beside the nominal one, ``axis:L[,L...]`` (``()``: only
    nominal)."""
    final_video_envs: int = 8
    """Final: episodes of the first batch filmed into ``rollouts.mp4`` (0: no video)."""
    final_video_size: int = 128
    """Final: side of each filmed tile in pixels (rendered apart from the policy's
    cameras: on a CPU it costs about as much per pixel)."""
    final_seed: int = 1
    """Final: base seed of the episodes' scenes (the demonstrations use seed 0; keep it
    different so the policy is judged on scenes it was not trained on)."""

    def __post_init__(self):
        for f in ("every", "final_video_envs"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 0:
                _bad(self, f, "must be an int >= 0")
        for f in ("episodes", "num_envs", "final_episodes", "final_video_size"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 1:
                _bad(self, f, "must be an int >= 1")
        if not (self.every or self.final):
            return  # no simulator needed (it imports MuJoCo; clusters may not have it)
        # The simulator's own checks (task and axis names, levels 1..5), here so that a
        # typo fails before training, not after it. Imports MuJoCo, not MJX-Warp.
        from gam_jax.sim import evaluator

        for f in ("suite", "final_suite"):
            try:
                evaluator.EvalConfig(suite=getattr(self, f))
            except ValueError as e:
                raise ValueError(f"EvalConfig.{f}: {e}") from None
        try:
            evaluator.parse_perturbations(tuple(self.final_perturb))
        except ValueError as e:
            raise ValueError(f"EvalConfig.final_perturb: {e}") from None


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The simulator's scripted-expert demonstrations that ``launch/pretrain.py`` writes
    into ``data.data_dir`` first when the mixture is ``gam_sim`` alone and that dataset is
    missing (``launch/make_demos.py``, in a subprocess)."""

    episodes: int = 6
    """Attempts per task (failed expert attempts are not written)."""
    num_envs: int = 30
    """Worlds simulated together."""
    image_size: int = 64
    """Rendered camera side; the model's image size when that is larger (the data
    pipeline crops and resizes to the model's)."""
    suite: str = "all"
    """Task suite or comma-separated task names to demonstrate (``all``: the ten tasks;
    fewer make smoke tests and rehearsals short)."""
    action_noise: float = 0.0
    """Noise injection: the experts execute their actions plus Gaussian noise of this
    standard deviation (action units, the six motion dimensions) while the recorded
    actions stay their own, so the demonstrations show corrections from off-course states
    (``make_demos.py --action-noise``). 0: clean execution."""
    noise_hold: int = 1
    """Control steps each noise draw is held for (1: white; 8: a chunk-long drift)."""

    def __post_init__(self):
        for f in ("episodes", "num_envs", "noise_hold"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 1:
                _bad(self, f, "must be an int >= 1")
        if not isinstance(self.image_size, int) or self.image_size < 8:
            _bad(self, "image_size", "must be an int >= 8")
        if not isinstance(self.action_noise, int | float) or not 0 <= self.action_noise <= 1:
            _bad(self, "action_noise", "must be a number in [0, 1]")


def demo_image_size(cfg: TrainConfig) -> int:
    """The camera side ``launch/pretrain.py`` renders the run's demonstrations at: the
    larger of ``demos.image_size`` and the model's (the data pipeline resizes them to the
    model's). The run's simulator evaluations render at it too and resize the same way
    (:mod:`gam_jax.train.evaluation`): frames rendered at the model's side directly are
    not what the policy was trained on."""
    return max(cfg.demos.image_size, cfg.model.image_size)


@dataclasses.dataclass(frozen=True)
class InitConfig:
    """Where the weights come from (default: random initialisation)."""

    da3: str | None = None
    """Converted DA3 weights (hub dir / file / .pth / params file) for the backbone."""
    gam: str | None = None
    """An official GAM checkpoint (``.pt``) or a gam_jax policy directory to start from."""
    allow_pickle: bool = False
    """Allow reading pickled torch files (only for files you trust)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything one training run needs."""

    name: str = "demo"
    """Run name (a label in logs and checkpoint metadata)."""
    workdir: str = "runs/demo"
    """Checkpoints, policy directories, TensorBoard logs and the saved config go here."""
    model: GAMConfig = dataclasses.field(default_factory=lambda: gam.get_config("gam-small"))
    """The GAM model; its geometry (H, C, image side, views) is the one source."""
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    """The RLDS mixture (``source='rlds'``)."""
    source: Literal["rlds", "synthetic"] = "rlds"
    """``rlds``: the data pipeline; ``synthetic``: random batches (benchmarks, tests)."""
    batch_size: int = 8
    """Global batch (all processes); each process loads batch_size / process_count."""
    steps: int = 100
    """Training steps."""
    time_limit_s: float | None = None
    """Wall-clock seconds after which training ends early as it would at its last step
    (checkpoint, policy directory, then the final evaluation), counted from the process's
    start (``launch/pretrain.py``: demonstrations, data start-up and compile included; a
    resumed run counts from its own start). For a job with a time limit: that limit less
    the final evaluation. The learning-rate schedule still spans ``steps``. None: none."""
    seed: int = 0
    """Seed of the parameter init and of the step RNG."""
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    mesh: MeshConfig = dataclasses.field(default_factory=MeshConfig)
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)
    log: LogConfig = dataclasses.field(default_factory=LogConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    demos: DemoConfig = dataclasses.field(default_factory=DemoConfig)
    init: InitConfig = dataclasses.field(default_factory=InitConfig)
    t5: str = "random"
    """Instruction encoder: a HF T5 directory or hub id (paper: google-t5/t5-base), or
    ``random`` for a small randomly initialised T5 with the byte tokenizer (offline demo)."""
    frozen_dtype: Literal["auto", "float32", "bfloat16"] = "auto"
    """Storage dtype of frozen params; ``auto`` = the backbone's compute dtype."""
    on_nonfinite: Literal["stop", "skip"] = "stop"
    """A non-finite loss or gradient: stop with a message, or skip the update (counted)."""
    eval_dataset: str | None = None
    """Dataset whose normalisation statistics go into the policy directories (default:
    the first of the mixture)."""
    verbose: bool = False
    """Show the libraries' own messages (TensorFlow, absl, orbax, Warp, MJX); quiet by
    default (``gam_jax.utils.console``)."""

    def __post_init__(self):
        m = self.model
        if not isinstance(self.batch_size, int) or self.batch_size < 1:
            _bad(self, "batch_size", "must be an int >= 1")
        if not isinstance(self.steps, int) or self.steps < 0:
            _bad(self, "steps", "must be an int >= 0")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            _bad(self, "time_limit_s", "must be > 0 seconds (or None: no limit)")
        if self.source not in ("rlds", "synthetic"):
            _bad(self, "source", "must be 'rlds' or 'synthetic'")
        if self.on_nonfinite not in ("stop", "skip"):
            _bad(self, "on_nonfinite", "must be 'stop' or 'skip'")
        if self.frozen_dtype not in ("auto", "float32", "bfloat16"):
            _bad(self, "frozen_dtype", "must be 'auto', 'float32' or 'bfloat16'")
        for field, want in (
            ("views", DATA_VIEWS),
            ("action_dim", DATA_ACTION_DIM),
            ("proprio_dim", DATA_PROPRIO_DIM),
        ):
            if getattr(m, field) != want:
                raise ValueError(
                    f"TrainConfig.model.{field}={getattr(m, field)} but the data pipeline's "
                    f"sample layout has {want} (gam_jax/batch.py)"
                )
        # One source of geometry: the data's window and augmentation follow the model.
        object.__setattr__(self, "data", with_model_geometry(self.data, m))
        if self.init.da3 and self.init.gam:
            raise ValueError("TrainConfig.init: give init.da3 or init.gam, not both")

    @property
    def frozen_storage_dtype(self) -> str:
        if self.frozen_dtype != "auto":
            return self.frozen_dtype
        return self.model.backbone.dtype

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)


def geometry_pairs(cfg: TrainConfig) -> list[tuple[str, str, object]]:
    """(model field, data field path, data value) for every geometry value the data copies."""
    d = cfg.data
    return [
        ("history", "data.window.H", d.window.H),
        ("chunk", "data.window.C", d.window.C),
        ("image_size", "data.augment.image_size", d.augment.image_size),
    ]


def with_model_geometry(data: DataConfig, model: GAMConfig) -> DataConfig:
    """``data`` with the window and augmentation geometry of ``model``."""
    return dataclasses.replace(
        data,
        window=dataclasses.replace(data.window, H=model.history, C=model.chunk),
        augment=dataclasses.replace(data.augment, image_size=model.image_size),
    )


def check_geometry_overrides(cfg: TrainConfig, overrides: dict[str, object]) -> None:
    """Errors when a data geometry value the user gave disagrees with the model's.

    Args:
      cfg: the built config (its data geometry already follows the model).
      overrides: data field path -> the value the user asked for, e.g.
        ``{"data.window.H": 4}`` from ``--data.window.H 4`` on the command line.
    """
    for mf, df, _ in geometry_pairs(cfg):
        if df in overrides:
            mv = getattr(cfg.model, mf)
            if overrides[df] != mv:
                raise ValueError(
                    f"--{df}={overrides[df]} disagrees with --model.{mf}={mv}: geometry comes "
                    f"from the model config; set --model.{mf} only (the data follows)"
                )


# ----------------------------------------------------------------------------- presets
def _demo() -> TrainConfig:
    """gam-small at 56 px, H 2, C 8, on the simulator's expert demonstrations (CPU)."""
    model = gam.get_config("gam-small", image_size=56, history=2, chunk=8)
    model = model.replace(
        predictor=dataclasses.replace(model.predictor, language_len=32, language_dim=64),
        # No teacher or real-world depth needed: the demos render depth in the simulator.
    )
    # The demo stays on the tf.data backend (RLDS demonstrations): on this project's CPU,
    # where TensorFlow is installed, its XLA-compiled augmentation costs 0.44x the grain
    # path's numpy per frame (docs/data.md), which matters on 2 cores; the RLDS copy is also
    # what the tfds-reading presets (gam-giant-posttrain on gam_sim) and launch/demo.py's
    # next steps take, and the measured 12.5 minutes (docs/training.md) are of this path.
    # `--data.backend grain` runs it without TensorFlow (demonstrations as episode records).
    data = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        data_dir="runs/demo_data",
        shuffle_buffer=500,
        episode_buffer=8,
        interleave=4,
        parallel=2,
        resume="exact",
        deterministic=True,
    )
    cfg = TrainConfig(
        name="demo",
        workdir="runs/demo",
        model=model,
        data=with_model_geometry(data, model),
        batch_size=8,
        steps=100,
        optim=OptimConfig(lr=1e-4, lr_mult_predictor=3.0, lr_mult_action_head=3.0),
        checkpoint=CheckpointConfig(every=50, keep=2),
        log=LogConfig(every=10, depth_image_every=50),
        # The first-hour loop ends in the simulator: 1 episode per task, nominal and with
        # the camera moved (level 3), all 20 in one batch (on a CPU the physics of a control
        # step costs about the same for 1 and 40 worlds; rendering grows with the worlds).
        # Sized, like steps and demos, for <= 15 minutes on 2 cores (docs/training.md).
        eval=EvalConfig(final=True, final_episodes=1, num_envs=20, final_video_size=96),
        demos=DemoConfig(episodes=3, num_envs=30, image_size=56),
        t5="random",
        on_nonfinite="stop",
    )
    return cfg


def _first_hour_gpu() -> TrainConfig:
    """The demo loop sized for one GPU and one 10-minute call, from scratch (no DA3
    weights): everything but DA3's patch embedding and block 0 trains (split layer 0), 84
    px in bf16, the images as the predictor's only observation, 800 demonstrations decoded
    into the accelerator's memory (the device data backend), batch 256, 4000 steps at lr
    1e-3, 10 evaluation episodes per task and suite.
    docs/training.md ("The first hour") says why."""
    demo = _demo()
    model = gam.get_config("gam-small", image_size=84, history=2, chunk=8)
    bb = dataclasses.replace(model.backbone, split_layer=0)
    # Neither the proprio nor the previous chunk feeds the predictor: with them the scripted
    # expert's chunk follows from the history alone (an MLP on it reaches an L1 of 0.037 on
    # held-out episodes), the policy fit its demonstrations without locating the objects
    # and went to the same place in every layout: 10 % success on an H200, 18 % with both
    # off (bench/NOTES.md, "The history predicts the chunk").
    # bf16 compute (fp32 masters, fp32 depth head): batch 256 took 68 ms a step on an H100,
    # 3,750 samples/s against ~2,200 at batch 64 in fp32 (bench/NOTES.md, 2026-12-24, sixth).
    bb = dataclasses.replace(bb, dtype="bfloat16")
    model = model.replace(
        backbone=bb,
        predictor=dataclasses.replace(demo.model.predictor, dtype="bfloat16"),
        proprio_input=False,
        prev_action_input=False,
    )
    # The device backend: the GPU image has no TensorFlow, so the demonstrations are
    # written as episode records (make_demos --no-rlds --arrayrecord); their ~60k steps
    # (~5.5 GB decoded with depth) are decoded once into the GPU's memory and each batch is
    # cropped and resized there (gam_jax/data/device_loader.py). With the grain backend's
    # host decoding (~9 CPU ms a sample here) an H200 trained at 405-430 samples/s with 8
    # workers (bench/NOTES.md, 2026-12-24), data-bound; `--data.backend grain` still runs
    # this preset that way (12 workers, rotation and colour jitter in the jitted step).
    data = dataclasses.replace(
        demo.data,
        data_dir="runs/first_hour_records",
        backend="device",
        grain_workers=12,
        augment=dataclasses.replace(demo.data.augment, on_device=True),
        shuffle_buffer=5000,
        episode_buffer=32,
        interleave=16,
        parallel=2,
        deterministic=False,
        resume="reseed",
    )
    return demo.replace(
        name="first-hour-gpu",
        workdir="runs/first-hour-gpu",
        model=model,
        data=with_model_geometry(data, model),
        # Batch 256: 4000 steps of 64 (5 epochs of the ~50k windows) underfit; 4000 of 256
        # halved the held-out action loss (0.206 -> 0.098) and gave 24 % success against
        # 18 % (bench/NOTES.md, 2026-12-24, sixth). That run took two calls; one should now
        # hold it: the compile runs beside the demonstrations, their frames are encoded in
        # processes and the records decoded in processes (not yet timed on a GPU; the time
        # limit of bench/device_first_hour.sh ends training early if not).
        batch_size=256,
        steps=4000,
        # One learning rate for everything: all of it starts from random weights. 1e-3: on
        # the CPU's shrunk recipe it led 3e-4 at every step of 300 (action loss 0.328 vs
        # 0.370 at step 250), and 1600 steps at 1e-3 gave the first success on the GPU.
        optim=dataclasses.replace(
            demo.optim,
            lr=1e-3,
            lr_mult_predictor=1.0,
            lr_mult_action_head=1.0,
            schedule="cosine",
            warmup_steps=200,
            final_lr_fraction=0.05,
            weight_decay=0.01,
        ),
        # Only the last step (or a signal's) is saved: a periodic checkpoint + policy
        # directory cost ~30 s of the call's training time.
        checkpoint=CheckpointConfig(every=4000, keep=1),
        # No depth image: its one-sample forward compiled for ~25 s inside the training
        # time of a 10-minute call (`--log.depth-image-every N` turns it on).
        log=LogConfig(every=50, depth_image_every=0),
        eval=EvalConfig(
            final=True, final_episodes=10, num_envs=200, final_video_envs=16, final_video_size=128
        ),
        # 80 attempts a task (~800 episodes, ~50k windows): with the history inputs off the
        # held-out loss equals the training loss, so more scenes, not fewer, is the way.
        demos=DemoConfig(episodes=80, num_envs=200, image_size=96),
    )


def _tiny() -> TrainConfig:
    """gam-tiny (28 px, H 2, C 4) on synthetic batches: 4 steps, a checkpoint every 2, a
    log line every step; it compiles in seconds on a CPU. The trainer's tests and the
    notebooks start from it; a quick look at the loop: ``--preset tiny``."""
    model = gam.get_config("gam-tiny")
    return TrainConfig(
        name="tiny",
        workdir="runs/tiny",
        model=model,
        data=with_model_geometry(DataConfig(), model),
        source="synthetic",
        batch_size=8,
        steps=4,
        # Adam eps 1e-3: its first update is ~lr * sign(g), so an eps far below the
        # gradients' round-off (|g| ~ 1e-7 on some entries) would turn reduction-order noise
        # into lr-sized differences between meshes (the tests compare meshes).
        optim=OptimConfig(lr=1e-3, eps=1e-3),
        checkpoint=CheckpointConfig(every=2, keep=3),
        log=LogConfig(every=1),
    )


def giant_model(history: int = 4) -> GAMConfig:
    """The giant presets' model: gam-giant at bf16 compute with fp32 masters, cuDNN flash
    attention where it runs (else the chunked exact path: CPU / TPU, fp32), every block
    rematerialised (the step fits at batch 8+) and lax.scan over the DA3 blocks (with full
    remat the FSDP-8 step at 16 per device compiles to 40.2 GiB per device, 124.9 GiB
    unrolled: bench/results/train_memory_fsdp8_cpu.json)."""
    model = gam.get_config("gam-giant", history=history)
    bb = dataclasses.replace(
        model.backbone, dtype="bfloat16", attn_impl="auto", remat="full", scan=True
    )
    pred = dataclasses.replace(model.predictor, dtype="bfloat16", attn_impl="auto", remat="full")
    return model.replace(backbone=bb, predictor=pred)


def _giant_pretrain() -> TrainConfig:
    """The paper: DA3-giant (converted weights), L_s 12, H 4, C 8, batch 1024, AdamW."""
    model = giant_model()
    data = DataConfig(resume="reseed", shuffle_buffer=50_000)
    return TrainConfig(
        name="gam-giant-pretrain",
        workdir="runs/gam-giant-pretrain",
        model=model,
        data=with_model_geometry(data, model),
        batch_size=1024,
        steps=200_000,
        optim=OptimConfig(
            lr=5.16e-5,
            lr_mult_backbone=1.0,
            lr_mult_predictor=10.0,
            lr_mult_action_head=10.0,
            schedule="constant",
            eps=1e-6,
            weight_decay=0.0,
            clip_norm=1.0,
        ),
        mesh=MeshConfig(data=-1, fsdp=8),
        checkpoint=CheckpointConfig(every=2000, keep=3, keep_period=20_000),
        log=LogConfig(every=20, depth_image_every=2000),
        t5="google-t5/t5-base",
        init=InitConfig(da3="/ckpt/track4world_da3.pth"),
    )


def _giant_posttrain() -> TrainConfig:
    """The reference's post-training recipe: H 1, LR 5e-5 (head x10, predictor x0.2),
    warm-up 500, cosine to 1%, wd 0, clip 1.0, from a pretrained / imported GAM."""
    pre = _giant_pretrain()
    model = giant_model(history=1)
    # One benchmark dataset; our simulator's demonstrations by default. A LIBERO /
    # robomimic HDF5 set converted with launch/convert_mimicgen.py is named the same way:
    # --data.mixture.datasets mimicgen_libero10@/data/rlds/mimicgen_libero10/1.0.0
    data = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        resume="reseed",
        shuffle_buffer=20_000,
    )
    return pre.replace(
        name="gam-giant-posttrain",
        workdir="runs/gam-giant-posttrain",
        model=model,
        data=with_model_geometry(data, model),
        batch_size=24,
        steps=150_000,
        # The pretraining optimiser (AdamW, no weight decay, clip 1.0, eps 1e-6, action
        # head x10) with the post-training schedule and a slower predictor.
        optim=dataclasses.replace(
            pre.optim,
            lr=5e-5,
            lr_mult_predictor=0.2,
            schedule="cosine",
            warmup_steps=500,
            final_lr_fraction=0.01,
        ),
        mesh=MeshConfig(data=-1, fsdp=1),
        init=InitConfig(gam="/ckpt/gam_pretrained.pt", allow_pickle=True),
    )


_PRESETS = {
    "tiny": _tiny,
    "demo": _demo,
    "first-hour-gpu": _first_hour_gpu,
    "gam-giant-pretrain": _giant_pretrain,
    "gam-giant-posttrain": _giant_posttrain,
}
PRESET_NAMES: tuple[str, ...] = tuple(_PRESETS)


def get_config(name: str) -> TrainConfig:
    """The preset ``name`` (one of :data:`PRESET_NAMES`)."""
    if name not in _PRESETS:
        raise ValueError(f"unknown training preset {name!r}; choose one of {list(PRESET_NAMES)}")
    return _PRESETS[name]()


__all__ = [
    "REMAT",
    "AugmentConfig",
    "CheckpointConfig",
    "DemoConfig",
    "EvalConfig",
    "InitConfig",
    "LogConfig",
    "MeshConfig",
    "OptimConfig",
    "PRESET_NAMES",
    "TrainConfig",
    "WindowConfig",
    "get_config",
    "giant_model",
    "check_geometry_overrides",
    "demo_image_size",
    "with_model_geometry",
]
