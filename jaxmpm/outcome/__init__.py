"""What an impact leaves: surfaces, the control run, the trench and the ejecta (pure and
differentiable)."""

from ._control import Control as Control
from ._control import control_final as control_final
from ._control import control_run as control_run
from ._control import control_surfaces as control_surfaces
from ._ejecta import Ejecta as Ejecta
from ._ejecta import ejecta as ejecta
from ._ejecta import flight_chunk as flight_chunk
from ._surface import smooth_surface as smooth_surface
from ._surface import surface as surface
from ._surface import temperature as temperature
from ._surface import trench_bins as trench_bins
from ._surface import trench_threshold as trench_threshold
from ._trench import Trench as Trench
from ._trench import elongation as elongation
from ._trench import smooth_depth as smooth_depth
from ._trench import trench as trench
