"""Datasets, DeepONet models and training of the parameter-to-kernel operator.

Importing this room does not import torch; the modules that need it import it themselves.
"""

from ._data import DatasetError as DatasetError
from ._data import KernelData as KernelData
