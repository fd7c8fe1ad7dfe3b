"""Closed-form kernels for the ARZ-type plant, an independent check of the kernel solvers."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def arz_type_kernels(
    x: NDArray[np.float64], xi: NDArray[np.float64], *, lam: float, mu: float, r: float,
    C: float, b: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Exact kernels for :math:`c_3(x) = C e^{-b x}`, :math:`c_1 = c_2 = c_4 = 0`.

    With :math:`c_2 = c_4 = 0` the kernel :math:`K^m` is constant along diagonals,
    :math:`K^m(x, \xi) = \tfrac{\lambda r}{\mu} K^u(x - \xi, 0)`, and :math:`K^u(\cdot, 0)`
    solves a convolution Volterra equation whose Laplace transform is rational. The result is

    .. math::

        K^u(x, \xi) = -\frac{C}{\lambda+\mu}
            \exp\Big(-b\,\frac{\lambda x + \mu \xi}{\lambda + \mu}
                     + \frac{\lambda r C}{\mu}\,\frac{x - \xi}{\lambda + \mu}\Big),

        K^m(x, \xi) = -\frac{\lambda r}{\mu}\frac{C}{\lambda+\mu}
            \exp\Big(-\Big(\frac{b \lambda}{\lambda+\mu}
                     - \frac{\lambda r C}{\mu(\lambda+\mu)}\Big)(x - \xi)\Big).

    For the linearised ARZ model, :math:`C = -1/\tau` and :math:`b = 1/(\tau v^*)` (in the
    plant's length unit).

    Parameters
    ----------
    x, xi : ndarray
        Points with ``xi <= x`` (broadcast together).
    lam, mu, r, C, b : float

    Returns
    -------
    (Ku, Km) : ndarrays of the broadcast shape
    """
    s = lam + mu
    omega = lam * r * C / (mu * s)
    Ku = -C / s * np.exp(-b * (lam * x + mu * xi) / s + omega * (x - xi))
    Km = -lam * r / mu * C / s * np.exp(-(b * lam / s - omega) * (x - xi))
    return Ku, Km
