"""Batched MuJoCo MJX (Warp) evaluation and demonstrations for GAM.

A Franka Panda tabletop with ten LIBERO-style tasks (:mod:`.tasks`), an end-effector
delta controller (:mod:`.controller`), both cameras and depth rendered by MJX's Warp ray
tracer (:mod:`.render`), vectorised scripted experts (:mod:`.experts`), seven
LIBERO-Plus-style perturbation axes (:mod:`.perturb`), the batched environment
(:mod:`.env`), the evaluator and policy adapters (:mod:`.evaluator`, :mod:`.policies`)
and the demonstration writer (:mod:`.demos`). Example::

    from gam_jax.sim import env, evaluator, policies

    e = env.BatchedEnv(env.EnvConfig(image_size=224), num_envs=64)
    cfg = evaluator.EvalConfig(suite="all", episodes=10, perturb=("camera:1,3,5",))
    results = evaluator.run(e, policies.RandomPolicy(), cfg)
    print(evaluator.summarize(results)["per_task"])

Submodules are imported on use: ``gam_jax.sim.tasks`` and friends do not load MJX.
"""

import os

# MuJoCo picks its OpenGL backend at first import (MuJoCo C rendering in the benchmarks and
# video tools): headless EGL unless the caller chose one. Same default as the converters.
os.environ.setdefault("MUJOCO_GL", "egl")
