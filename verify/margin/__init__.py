"""The loop's stability margin against gain error: the margin of one loop (complex and real
stability radii, certified by a Hamiltonian test), over the paper's parameter box, a sound
small-gain certificate over its cells, a verdict for a trained gain network (``hyperno
certify``) and a run-time monitor."""

from ._box import PAPER_BOX as PAPER_BOX
from ._box import BoxMargin as BoxMargin
from ._box import SetMargin as SetMargin
from ._box import margin_grid as margin_grid
from ._box import margin_over_box as margin_over_box
from ._box import margin_over_set as margin_over_set
from ._cell import CellCertificate as CellCertificate
from ._cell import cell_certificate as cell_certificate
from ._certify import Certificate as Certificate
from ._certify import CertifyError as CertifyError
from ._certify import certify_network as certify_network
from ._common import CommonMargin as CommonMargin
from ._common import common_margin as common_margin
from ._common import hull_obstruction as hull_obstruction
from ._common import switching_growth as switching_growth
from ._margin import DiscreteMargin as DiscreteMargin
from ._margin import StabilityMargin as StabilityMargin
from ._margin import UnstableLoopError as UnstableLoopError
from ._margin import stability_margin as stability_margin
from ._monitor import MonitoredKernels as MonitoredKernels
from ._monitor import MonitorRecord as MonitorRecord
