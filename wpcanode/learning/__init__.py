"""Learning the context-aware dynamics (paper section IV) for any robot: the models (State Net,
environment encoder, adaptive module), integrators, the dataset format (``wpcanode.collect`` writes
datasets), two-phase training with the horizon curriculum, the model-based baselines' end-to-end
training (CaDM, meta-learning: baselines), checkpoints and online fine-tuning."""

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .dataset import Dataset, DatasetError, load_dataset
from .models import ContextDynamics, ModelConfig
from .train_job import load_train_config, run_training

__all__ = [
    "CheckpointError",
    "ContextDynamics",
    "Dataset",
    "DatasetError",
    "ModelConfig",
    "load_checkpoint",
    "load_dataset",
    "load_train_config",
    "run_training",
    "save_checkpoint",
]
