"""Figures of runs (matplotlib's object API: the library selects no backend).

Each figure function draws into Axes its caller gives (``ax=``, or ``axes=`` for several
panels) and returns their figure; without them it makes its own figure. The ``plot_*``
functions draw arrays (what :func:`jaxmpm.simulate` returns, or a file's datasets); the
``*_figure`` functions read an open run file (``jaxmpm.io.read``) and call them;
:func:`plot_run` writes a run file's figures as PNGs.
"""

from ._canvas import subplots as subplots
from ._converge import convergence_figure as convergence_figure
from ._fit import fit_trench_figure as fit_trench_figure
from ._fit import plot_trench_fit as plot_trench_fit
from ._grazing import ejecta_budget_figure as ejecta_budget_figure
from ._grazing import grazing_configuration_figure as grazing_configuration_figure
from ._grazing import plot_configuration as plot_configuration
from ._grazing import plot_ejecta_budget as plot_ejecta_budget
from ._grazing import plot_trench as plot_trench
from ._grazing import trench_figure as trench_figure
from ._mpm import energy_figure as energy_figure
from ._mpm import momentum_figure as momentum_figure
from ._mpm import plot_body_velocities as plot_body_velocities
from ._mpm import plot_energy as plot_energy
from ._mpm import plot_snapshots as plot_snapshots
from ._mpm import snapshot_figure as snapshot_figure
from ._mpm import von_mises as von_mises
from ._orbits import elements_figure as elements_figure
from ._orbits import grazing_orbits_figure as grazing_orbits_figure
from ._orbits import orbits_figure as orbits_figure
from ._orbits import plot_captured_orbits as plot_captured_orbits
from ._orbits import plot_elements as plot_elements
from ._orbits import plot_orbits as plot_orbits
from ._run import plot_run as plot_run
