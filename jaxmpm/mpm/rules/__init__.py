"""Derivative rules of the MPM step, as objects the model holds (``MPM(rule=...)``)."""

from ._adjoint import FusedAdjoint as FusedAdjoint
from ._base import AbstractRule as AbstractRule
from ._base import Autodiff as Autodiff
from ._forward import FusedForward as FusedForward
