"""Constitutive models: an abstract pointwise stress update and the models that implement it
(linear elasticity; elasticity with Drucker-Prager strength), with Voigt helpers."""

from ._base import AbstractConstitutiveModel as AbstractConstitutiveModel
from ._drucker_prager import STRENGTH_RANGES as STRENGTH_RANGES
from ._drucker_prager import DruckerPrager as DruckerPrager
from ._drucker_prager import ElasticPlastic as ElasticPlastic
from ._elastic import ELASTIC_RANGES as ELASTIC_RANGES
from ._elastic import LinearElastic as LinearElastic
from ._voigt import VOIGT as VOIGT
from ._voigt import lame as lame
from ._voigt import strain_to_voigt as strain_to_voigt
from ._voigt import voigt_dim as voigt_dim
from ._voigt import voigt_stiffness as voigt_stiffness
from ._voigt import voigt_to_tensor as voigt_to_tensor
from ._voigt import von_mises as von_mises
