"""Figures of run files (matplotlib's object API: the library selects no backend)."""

from ._canvas import subplots as subplots
from ._figures import plot_run as plot_run
from ._figures import von_mises as von_mises
