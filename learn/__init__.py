"""Datasets, DeepONet models and training of the parameter-to-kernel operator.

Importing this room does not import torch; the modules that need it import it themselves, and
the torch-backed names below are resolved on first access (module ``__getattr__``).
"""

from hyperno._lazy import lazy_attributes

from ._data import DatasetError as DatasetError
from ._data import KernelData as KernelData
from ._data import drop_zero_gains as drop_zero_gains
from ._data import holdout_split as holdout_split
from ._dataset import DatasetSpec as DatasetSpec
from ._dataset import generate_dataset as generate_dataset
from ._dataset import load_dataset as load_dataset
from ._dataset import read_manifest as read_manifest
from ._pretrained import PretrainedError as PretrainedError
from ._pretrained import evaluate_pretrained as evaluate_pretrained
from ._pretrained import pretrained as pretrained
from ._pretrained import pretrained_info as pretrained_info
from ._pretrained import write_pretrained as write_pretrained
from ._sampling import ArzSet as ArzSet
from ._sampling import FamilySet as FamilySet
from ._sampling import LoopSet as LoopSet
from ._sampling import PaperSet as PaperSet
from ._sampling import TheoremSet as TheoremSet

# torch-backed names, imported lazily: ``import hyperno.learn`` stays free of torch
_LAZY = {
    # _deeponet: the presets
    "GainNetConfig": "_deeponet", "PaperNetConfig": "_deeponet", "ModelConfigError": "_deeponet",
    "KernelOperator": "_deeponet", "triangle_index": "_deeponet",
    # _presets: the registry of presets and what dispatches on it
    "build_model": "_presets", "make_config": "_presets", "fit_statistics": "_presets",
    # _scaled: the set-(b) preset (log-norm and shape over a coarse exact prior)
    "ScaledNetConfig": "_scaled", "sample_theorem_set": "_scaled", "CoarsePrior": "_scaled",
    # _train: training and checkpoints
    "Trainer": "_train", "TrainOptions": "_train", "TrainingError": "_train", "train": "_train",
    "Checkpoint": "_train", "CheckpointError": "_train", "load_checkpoint": "_train",
    "load_model": "_train", "gain_errors": "_train", "sample_paper_family": "_train",
    "resolve_device": "_train",
    # _export: the gain network as C
    "network_gain_function": "_export", "multiply_adds": "_export", "affine_maps": "_export",
    "casadi_activation": "_export", "INPUT_NAMES": "_export",
    # _provider: the network in the loop
    "NetworkKernels": "_provider", "OutOfDistributionError": "_provider",
    "OutOfDistributionWarning": "_provider",
}


__getattr__, __dir__ = lazy_attributes(__name__, {k: f".{v}" for k, v in _LAZY.items()})
