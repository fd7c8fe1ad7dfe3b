"""Datasets, DeepONet models and training of the parameter-to-kernel operator.

Importing this room does not import torch; the modules that need it import it themselves.
"""

from ._data import DatasetError as DatasetError
from ._data import KernelData as KernelData
from ._dataset import DatasetSpec as DatasetSpec
from ._dataset import generate_dataset as generate_dataset
from ._dataset import load_dataset as load_dataset
from ._dataset import read_manifest as read_manifest
from ._sampling import ArzSet as ArzSet
from ._sampling import PaperSet as PaperSet
from ._sampling import TheoremSet as TheoremSet
