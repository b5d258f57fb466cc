"""One training engine for every method, loss and protocol: :func:`train` runs a method card's
recipe on a training set, with checkpoints and an exact resume (design notes: docs/training.md).

``recipe`` (the checked recipe and its schedules), ``step`` (one optimiser step, the validation
loss), ``checkpoint`` (the files, and the networks built from cards and checkpoints),
``distributed`` (process group, signals), ``records`` (what a run returns and records, typed),
``engine`` (the loop), ``logs`` (the run's log file).
"""

from .checkpoint import (CHECKPOINT_FORMAT, CheckpointError, calibrate_batch_norms, initial_model,
                         latest_checkpoint, load_checkpoint, read_checkpoint, save_checkpoint)
from .engine import train
from .records import CURVE_STEPS, TrainingDiverged, TrainingInterrupted, TrainResult
from .recipe import (Recipe, bn_decay, card_loss, check_card, learning_rate, loss_spec, miner_spec, model_hash,
                     weights_digest)
from .step import split_descriptors, train_step

__all__ = [
    "train", "TrainResult", "Recipe", "check_card", "card_loss", "loss_spec", "miner_spec", "load_checkpoint", "read_checkpoint",
    "save_checkpoint", "latest_checkpoint", "learning_rate", "bn_decay", "TrainingDiverged",
    "TrainingInterrupted", "CheckpointError", "CHECKPOINT_FORMAT", "train_step", "split_descriptors",
    "model_hash", "weights_digest", "initial_model", "calibrate_batch_norms", "CURVE_STEPS",
]
