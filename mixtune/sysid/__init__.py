"""System identification with uncertainty: FIR/ARX/ARMAX/OE/BJ by PEM and kernel-based PEM."""

from ._polynomial import ModelSamples, Orders, PolynomialModel, from_transfer_function
from .base import PolynomialEstimator, sample_gaussian
from .hammerstein import ActuatorSearch, SaturationSearch, find_input_nonlinearity, find_input_saturation, nonlinearity_p
from .io import ESTIMATORS, make_estimator, read_io_csv
from .kernels import DC, DI, KERNELS, SS, TC, Kernel, get_kernel
from .linear import ARX, FIR, MarginalLikelihood, regressors
from .pem import ARMAX, BJ, OE, prediction_errors
from .validation import gain_check, simulation_check

__all__ = [
    "ARMAX", "ARX", "ActuatorSearch", "BJ", "DC", "DI", "ESTIMATORS", "FIR", "KERNELS", "Kernel", "MarginalLikelihood",
    "ModelSamples", "OE", "Orders", "PolynomialEstimator", "PolynomialModel", "SS", "SaturationSearch", "TC",
    "find_input_nonlinearity", "find_input_saturation", "from_transfer_function", "gain_check", "get_kernel", "make_estimator", "nonlinearity_p",
    "prediction_errors", "read_io_csv", "regressors", "sample_gaussian", "simulation_check",
]
