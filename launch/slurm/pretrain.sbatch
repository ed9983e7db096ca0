#!/bin/bash
# GAM pretraining on SLURM: one task per node, every GPU of the node in that one process.
#
#   sbatch launch/slurm/pretrain.sbatch                       # gam-giant-pretrain, 8 x 8 GPUs
#   WORKDIR=/shared/runs/try sbatch --nodes 2 launch/slurm/pretrain.sbatch --steps 1000
#   PRESET=gam-giant-posttrain sbatch --nodes 1 launch/slurm/pretrain.sbatch --init.gam X.pt \
#       --init.allow-pickle
#
# Arguments after the script name go to launch/pretrain.py (every TrainConfig field; see
# docs/training.md), except the preset and the work directory: set PRESET and WORKDIR (the
# script reads WORKDIR/summary.json). WORKDIR must be on a shared file system: every node
# writes its share of each orbax checkpoint there, and a restart resumes from the newest
# complete one.
#
# Preemption and time limits: SLURM sends SIGTERM to every task 120 s before the time
# limit (--signal=TERM@120); the trainer then finishes its step, saves a checkpoint (and
# the policy directory beside it) and returns. If the run stopped early this way (its
# summary.json says "stopped") and exited 0, the script requeues the job itself; the
# requeued job (same job id, same WORKDIR) resumes from that checkpoint. A job preempted by
# the scheduler is requeued by SLURM (--requeue; the cluster's PreemptMode must be REQUEUE).
# Raise the 120 s if a save of your model takes longer (a giant checkpoint: params,
# two Adam moments and the frozen blocks, written by every node at once).
#
#SBATCH --job-name=gam-pretrain
#SBATCH --nodes=8
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=64
#SBATCH --mem=0
#SBATCH --time=24:00:00
#SBATCH --signal=TERM@120
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=slurm-%x-%j.out

set -uo pipefail

PRESET=${PRESET:-gam-giant-pretrain}
WORKDIR=${WORKDIR:-runs/$PRESET}
REPO=${REPO:-$SLURM_SUBMIT_DIR}
cd "$REPO" || exit 1

# jax.distributed: launch/pretrain.py initialises it when SLURM_NTASKS > 1; jax reads the
# coordinator (first node of SLURM_STEP_NODELIST, a port derived from SLURM_JOB_ID), the
# process count (SLURM_NTASKS) and index (SLURM_PROCID) itself. Nothing to set here.
export PYTHONUNBUFFERED=1
export TF_CPP_MIN_LOG_LEVEL=2
# (The tf.data pipeline hides the GPUs from TensorFlow itself: gam_jax/data/tf_setup.py.)
# NCCL (site-specific: uncomment and adapt to your fabric).
# export NCCL_DEBUG=WARN                 # INFO once, to check rings/trees and the transport
# export NCCL_SOCKET_IFNAME=ib0          # the interface of the bootstrap sockets
# export NCCL_IB_HCA=mlx5                # the InfiniBand adapters to use
# export NCCL_CROSS_NIC=0
# XLA on GPU: overlapping FSDP all-gathers with compute is worth trying on multi-node runs.
# export XLA_FLAGS="--xla_gpu_enable_latency_hiding_scheduler=true"

echo "job $SLURM_JOB_ID (restart ${SLURM_RESTART_COUNT:-0}) on $SLURM_JOB_NUM_NODES nodes:" \
  "$SLURM_JOB_NODELIST; preset $PRESET, workdir $WORKDIR"

srun --kill-on-bad-exit=1 \
  python launch/pretrain.py --preset "$PRESET" --workdir "$WORKDIR" "$@"
rc=$?

# Stopped by SIGTERM (time limit) with a checkpoint written: go on in a new allocation.
if [ "$rc" -eq 0 ] && python - "$WORKDIR/summary.json" <<'PY'
import json, sys
sys.exit(0 if json.load(open(sys.argv[1])).get("stopped") else 1)
PY
then
  echo "stopped before the last step; requeueing job $SLURM_JOB_ID"
  scontrol requeue "$SLURM_JOB_ID"
fi
exit "$rc"
