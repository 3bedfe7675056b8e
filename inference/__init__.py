"""Inference on top of jaxmpm: targets, losses, fitting and ensembles (to come).

Uses only jaxmpm's public API.
"""

import jaxmpm as _jaxmpm

__all__: list[str] = []
del _jaxmpm
