"""Training: one run (``run``), the :class:`~gwcnet.training.trainer.Trainer` and its parts,
and the process group of a distributed run (``distributed``).

The parts of a run:

* ``build``: the checked options, the network (new, resumed or from ``--loadckpt``; DDP) and
  the data (training set, resumable sampler and loader, validation set);
* ``step``: one optimizer step over micro-batches (AMP, non-finite steps undone) and the
  limits on non-finite steps and bad samples;
* ``schedule``: the learning-rate schedule and the step a run ends at;
* ``state``: checkpoints, resume and the RNG states;
* ``logs``: the log, ``steps.csv``, TensorBoard scalars and the progress bar;
* ``summary``: ``summary.json`` (throughput, peak memory);
* ``validation``: validation during the run and TensorBoard images;
* ``stop``: SIGINT / SIGTERM as a stop at a step boundary.
"""

from .logs import STEP_FIELDS
from .run import run_training
from .state import LATEST, TrainingError
from .trainer import Trainer

__all__ = ["Trainer", "TrainingError", "LATEST", "STEP_FIELDS", "run_training"]
